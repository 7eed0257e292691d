# Clear or coloured PET sheet, 0.35 mm (craft and packaging grade, amorphous APET / PETG).
name: pet
description: 0.35 mm PET (APET / PETG) sheet
thickness_mm: 0.35
# Amorphous PET and PETG sheet yield in tension at about 50-55 MPa with a modulus of about
# 2.0-2.4 GPa, i.e. at a strain of roughly 3-4 % (datasheets quote a tensile strain at
# yield of 3.5-5 %). 3.5 % is used.
yield_strain: 0.035
colours:
  max: "#f5d547"     # yellow tint
  min: "#5b9bd5"     # blue tint
grain: any           # isotropic (amorphous) sheet
sources:
  - "ISO 527-2 tensile data sheets of amorphous PET / PETG sheet (e.g. CAMPUS plastics database entries for APET and PETG extrusion grades): yield stress about 50-55 MPa, strain at yield about 3.5-5 %, tensile modulus about 2.0-2.4 GPa"
  - "J. E. Mark (ed.), Physical Properties of Polymers Handbook, 2nd ed., Springer, 2007, poly(ethylene terephthalate): E about 2-3 GPa, yield about 50-60 MPa"
