"""Principal strips: lines of curvature -> principal quads -> strips -> cut files.

Units: millimetres throughout (model space); angles in radians inside, degrees in reports.
"""
