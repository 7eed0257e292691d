# Hyperbolic paraboloid z = x y / c, c = 200 mm, bounded by lines of curvature (paper Fig. 21,
# table 2: 112 patches, E_Ang ave 0.114, max 0.751 deg, E_Area 0.124 %; measured here: 112
# four-sided patches, 0.096 / 0.112 deg, 0.111 %).
#
# The paper gives no dimensions; this domain is our choice, not a derivation. It is the
# architectural layout of Fig. 21: in the principal parameters a, b = asinh(x/c) +- asinh(y/c)
# it is |a| <= 0.875, |b| <= 0.5, so its four edges are lines of curvature, every patch has four
# sides and the strips run its full length, "almost straight" (paper section 6). Its integral
# of |K| is 0.752 rad. By Gauss-Bonnet E_Ang ave >= (integral of |K|) / (number of corners), so
# the paper's 0.114 deg at 112 four-sided patches implies at most 0.89 rad: this domain is
# consistent with it (bound 0.096 deg here). The square |x|, |y| <= c bounded by rulings
# (configs/hyperbolic_paraboloid_square.yaml, the previous default) has 2.094 rad and cannot
# get below 0.27 deg on c = half_width. See docs/figures.md.
#
# rows x cols = 8 x 14 cells of the same parameter size (b across, a along): 112 patches.
# net.add / net.delete seeds are (u, v) = (a, b) here.
surface:
  kind: hyperbolic_paraboloid
  boundary: principal
  c: 200
  a_half: 0.875
  b_half: 0.5
net:
  rows: 8
  cols: 14
  spacing: parameter
strips:
  mode: woven
material: pet
machine: grbl_laser
