# Rear wheelhouse panel (paper Table 2: lambda_f 0.05, 58 patches), 1:5.
surface:
  kind: bspline
  file: surfaces/rear_wheelhouse.json
  scale: 0.2
fairing:
  lambda_f: 0.05
net:
  rows: 7
  cols: 8
machine: graphtec_hpgl
