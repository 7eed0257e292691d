# Ring Dupin cyclide a=100, b=95, mu=60 (Pratt 1990; paper Fig. 20, 224 = 16 x 14 patches).
surface:
  kind: dupin_cyclide
  a: 100
  b: 95
  mu: 60
net:
  # 16 circles u = const, 14 circles v = const, placed so that neighbouring circles enclose
  # equal curvature: the cyclide's parametric speed varies a lot (max angle error 4.7 -> 3.0 deg)
  rows: 14
  cols: 16
  spacing: curvature
strips:
  mode: woven
machine: grbl_laser
