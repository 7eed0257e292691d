# Automobile hood (paper Fig. 19, Table 2: lambda_f 0.01, 118 patches), a 1:5 craft model.
surface:
  kind: bspline
  file: surfaces/hood.json
  scale: 0.2
fairing:
  lambda_f: 0.01
net:
  rows: 9
  cols: 12
  spacing: parameter   # the fitted spline's parametric speed is nearly even
strips:
  mode: two_layer
material: paper
machine: graphtec_hpgl
