# Car roof (paper Table 2: lambda_f 0.04, 100 patches), 1:5.
surface:
  kind: bspline
  file: surfaces/roof.json
  scale: 0.2
fairing:
  lambda_f: 0.04
net:
  rows: 10
  cols: 10
machine: graphtec_hpgl
