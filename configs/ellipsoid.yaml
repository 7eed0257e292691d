# Ellipsoid a=80, b=60, c=40 mm (paper Fig. 13, Table 2: 182 patches, 4 two-sided).
surface:
  kind: ellipsoid
  a: 80
  b: 60
  c: 40
net:
  rows: 10
  cols: 20
  # measured best for E_Area; curvature spacing lowers the max angle error but raises E_Area
  spacing: parameter
strips:
  mode: woven
material: paper
machine: silhouette_usb
