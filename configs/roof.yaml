# Car roof (paper Table 2: lambda_f 0.04, 100 patches), 1:5.
surface:
  kind: bspline
  file: surfaces/roof.json
  scale: 0.2
fairing:
  lambda_f: 0.04
net:
  # 9 x 9 gives 101 patches (paper 100; 10 x 10 gave 110)
  rows: 9
  cols: 9
machine: graphtec_hpgl
