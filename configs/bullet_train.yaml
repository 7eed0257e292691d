# Nose of a bullet train (paper Table 2: lambda_f 0.004, 177 patches), 1:20.
surface:
  kind: bspline
  file: surfaces/bullet_train.json
  scale: 0.05
fairing:
  lambda_f: 0.004
net:
  rows: 12
  cols: 15
machine: graphtec_hpgl
