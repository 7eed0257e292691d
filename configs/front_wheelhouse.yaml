# Front wheelhouse panel (paper Table 2: lambda_f 0.05, 73 patches), 1:5.
surface:
  kind: bspline
  file: surfaces/front_wheelhouse.json
  scale: 0.2
fairing:
  lambda_f: 0.05
net:
  rows: 8
  cols: 9
machine: graphtec_hpgl
