# Aluminium sheet 0.1 mm (1100 or 3003 alloy, half hard), as sold for embossing and models.
name: aluminium
description: 0.1 mm aluminium sheet, 1100-H14 / 3003-H14
thickness_mm: 0.1
# Yield strength 1100-H14 about 117 MPa, 3003-H14 about 145 MPa, E = 69 GPa: 0.17-0.21 %.
# Annealed (-O) sheet yields at only 34-42 MPa (0.05-0.06 %): a woven strip of it needs
# three times the elongation. 0.17 % (1100-H14) is used.
yield_strain: 0.0017
colours:
  max: "#c9ccd1"     # bare aluminium, light
  min: "#8e949c"     # bare aluminium, darker (marker or anodised)
grain: [0, 180]      # keep the rolling direction along the strips
sources:
  - "ASM Handbook vol. 2, Properties and Selection: Nonferrous Alloys and Special-Purpose Materials, ASM International, 1990: 1100-O YS 34 MPa, 1100-H14 YS 117 MPa, 3003-O YS 42 MPa, 3003-H14 YS 145 MPa, E 69 GPa"
  - "Aluminum Association, Aluminum Standards and Data (typical mechanical properties of wrought alloys)"
