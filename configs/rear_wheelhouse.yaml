# Rear wheelhouse panel (paper Table 2: lambda_f 0.05, 58 patches), 1:5.
surface:
  kind: bspline
  file: surfaces/rear_wheelhouse.json
  scale: 0.2
fairing:
  lambda_f: 0.05
net:
  # 8 x 6 gives 60 patches (paper 58; 7 x 8 gave 65)
  rows: 8
  cols: 6
machine: graphtec_hpgl
