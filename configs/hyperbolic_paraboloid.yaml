# Hyperbolic paraboloid z = x y / c, c = 100 mm, |x|, |y| <= 100 mm (paper Fig. 21, 112 patches).
surface:
  kind: hyperbolic_paraboloid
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
