# Brass shim / sheet 0.1 mm, C26000 (cartridge brass 70/30), quarter hard.
name: brass
description: 0.1 mm brass shim, C26000 quarter hard
thickness_mm: 0.1
# C26000 yield strength: annealed about 75-150 MPa, quarter hard (H01) about 275 MPa, half
# hard (H02) about 355 MPa; E = 110 GPa: 0.1 % (annealed) to 0.25 % (H01) and 0.32 % (H02).
# 0.25 % (quarter hard) is used.
yield_strain: 0.0025
colours:
  max: "#d4af37"     # polished brass
  min: "#a67c38"     # darker (patinated) brass
grain: [0, 180]      # keep the rolling direction along the strips
sources:
  - "ASM Handbook vol. 2, Properties and Selection: Nonferrous Alloys and Special-Purpose Materials, ASM International, 1990, C26000 cartridge brass: YS by temper, E 110 GPa"
  - "Copper Development Association, C26000 alloy data sheet (mechanical properties by temper: OS050 to H04)"
