# Ring Dupin cyclide a=100, b=95, mu=60 (Pratt 1990; paper Fig. 20, 224 = 16 x 14 patches).
surface:
  kind: dupin_cyclide
  a: 100
  b: 95
  mu: 60
net:
  rows: 16
  cols: 14
strips:
  mode: woven
machine: grbl_laser
