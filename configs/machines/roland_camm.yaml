# Roland GX/CAMM-1 cutter speaking CAMM-GL (an HPGL dialect) over USB.
name: roland_camm
description: Roland CAMM-1 GX-24 class cutter, CAMM-GL III over USB (1016 units per inch)
dialect: camm_gl
units_per_mm: 40.0          # CAMM-GL III mode 2: 0.025 mm
bed: {width_mm: 584.0, height_mm: 1000.0, margin_mm: 10.0, origin: bottom_left, x_axis: right, y_axis: up}
cut:   {speed_mm_s: 20, force_g: 100}
score: {speed_mm_s: 30, force_g: 40}
label: {speed_mm_s: 30, force_g: 30}
travel_speed_mm_s: 200
blade_offset_mm: 0.25
swivel_angle_deg: 10
overcut_mm: 0.5
transport: {kind: usb, vendor_id: 0x0bd7, product_ids: [0x8009, 0x8023], interface: 0}
