# Paper / thin card for craft models (the paper's own models are paper strips, Fig. 13).
name: paper
description: 160 g/m2 coloured card, about 0.2 mm thick
thickness_mm: 0.2
# Paper has no sharp yield point; the end of the linear (elastic) part of the tensile curve
# lies at roughly 0.3-1 % strain and the strain at break at 1.5-3 % (machine direction) to
# 3-7 % (cross direction). 1 % is used as the strain a bent strip may take and still spring back.
yield_strain: 0.01
colours:
  max: "#f2c200"     # golden yellow (paper 5.1: yellow / golden yellow for the max strips)
  min: "#3d7cc9"     # blue (blue / light blue for the min strips)
grain: any           # strips are narrow; any rotation on the sheet
sources:
  - "K. Niskanen (ed.), Paper Physics, 2nd ed., Paperi ja Puu, 2008, ch. 5 (tensile curve: elastic limit well below 1 %, strain at break about 1.5-3 % MD, 3-7 % CD)"
  - "R. E. Mark, C. C. Habeger, J. Borch, M. B. Lyne (eds.), Handbook of Physical Testing of Paper, vol. 1, 2nd ed., Marcel Dekker, 2002 (tensile properties)"
  - "ISO 534 thickness of paper and board: 160 g/m2 card is typically 0.18-0.22 mm"
