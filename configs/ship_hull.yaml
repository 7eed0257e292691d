# One side of a ship hull (paper Fig. 2: fairing of a bumpy hull), 1:100.
surface:
  kind: bspline
  file: surfaces/ship_hull.json
  scale: 0.01
fairing:
  lambda_f: 0.01
net:
  rows: 10
  cols: 10
machine: graphtec_hpgl
