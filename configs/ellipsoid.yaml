# Ellipsoid a=80, b=60, c=40 mm (paper Fig. 13, Table 2: 182 patches, 4 two-sided).
surface:
  kind: ellipsoid
  a: 80
  b: 60
  c: 40
net:
  rows: 10
  cols: 20
strips:
  mode: woven
material: paper
machine: silhouette_usb
