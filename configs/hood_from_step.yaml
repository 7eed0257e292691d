# The automobile hood of configs/hood.yaml, read from a STEP file as a CAD tool exchanges it
# (configs/surfaces/hood.step, written by tools/export_cad.py with OpenCascade's writer).
# A 1:5 craft model. IGES (surfaces/hood.igs, in inches) and Rhino (surfaces/hood.3dm) work the same way.
surface:
  kind: cad
  file: surfaces/hood.step
  scale: 0.2
  # face: 0          # index or name; needed when the file has more than one face
fairing:
  lambda_f: 0.01
net:
  rows: 9
  cols: 12
strips:
  mode: two_layer
material: paper
machine: graphtec_hpgl
