# Hyperbolic paraboloid z = x y / c, c = 100 mm, over the square |x|, |y| <= 100 mm, bounded by
# its rulings (the previous default; configs/hyperbolic_paraboloid.yaml is the paper's layout).
#
# The lines of curvature run diagonally to the square's edges, so the boundary cuts them into
# irregular three- and five-sided patches: 109 patches (24 three-, 61 four-, 24 five-sided),
# E_Ang ave 0.275, max 0.577 deg, E_Area 0.348 %. The integral of |K| over this square is
# 4 atan(1/sqrt(3)) = 2.094 rad, so by Gauss-Bonnet E_Ang ave >= 2.094 rad / (number of corners),
# 0.27 deg at about 110 patches: the paper's 0.114 is out of reach on c = half_width
# (docs/figures.md). tests/test_figures.py checks that this net sits on that bound.
surface:
  kind: hyperbolic_paraboloid
  boundary: rulings
  c: 100
  half_width: 100
net:
  rows: 8
  cols: 7
  spacing: parameter   # measured best here (the lines run diagonally to the parameters)
strips:
  mode: woven
material: pet
machine: grbl_laser
