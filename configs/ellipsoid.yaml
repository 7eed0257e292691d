# Ellipsoid a=80, b=60, c=40 mm (paper Fig. 13, Table 2: 182 patches, 4 two-sided).
#
# The net is placed by hand (paper 3.4), not by the automatic seeding: 7 lines circling the z
# axis (one of them the ellipse z = 0) and 14 circling the x axis, 198 patches (4 two-sided).
# Each unfolded patch loses about (integral of K) (w^2 + h^2) / (12 w h) of its area (w x h its
# sides; docs/figures.md), so E_Area is set by how square the patches are and how the curvature
# is shared among them. The seeds below are the line positions that minimise that predicted
# loss for this topology (Nelder-Mead over the lines' ellipsoidal coordinates), traced through
# as usual. No 182-patch net of lines of curvature gets below 1.29 % this way; the automatic
# seeding gives 1.369 % (rows 10, cols 20, 182 patches) or 1.178 % (rows 8, cols 28, 198).
# Seeds are (u, v) = (longitude, latitude) in radians on the z-pole chart.
surface:
  kind: ellipsoid
  a: 80
  b: 60
  c: 40
net:
  rows: 1          # no automatic lines: every line comes from `add`
  cols: 1
  add:
    # circling the z axis (the "min" family), from the equator up and down
    - {u: 0.785398, v: 0.000000, family: min}
    - {u: 0.762632, v: 0.320980, family: min}
    - {u: 0.762632, v: -0.320980, family: min}
    - {u: 0.667325, v: 0.645915, family: min}
    - {u: 0.667325, v: -0.645915, family: min}
    - {u: 0.343783, v: 0.940251, family: min}
    - {u: 0.343783, v: -0.940251, family: min}
    # circling the x axis (the "max" family), symmetric pairs about the plane x = 0
    - {u: 0.107875, v: 0.480501, family: max}
    - {u: 3.033718, v: 0.480501, family: max}
    - {u: 0.332733, v: 0.529026, family: max}
    - {u: 2.808860, v: 0.529026, family: max}
    - {u: 0.533708, v: 0.592848, family: max}
    - {u: 2.607884, v: 0.592848, family: max}
    - {u: 0.732814, v: 0.656180, family: max}
    - {u: 2.408779, v: 0.656180, family: max}
    - {u: 0.957520, v: 0.715669, family: max}
    - {u: 2.184072, v: 0.715669, family: max}
    - {u: 1.172988, v: 0.756117, family: max}
    - {u: 1.968605, v: 0.756117, family: max}
    - {u: 1.437127, v: 0.782105, family: max}
    - {u: 1.704466, v: 0.782105, family: max}
strips:
  mode: woven
material: paper
machine: silhouette_usb
