# Silhouette Cameo/Portrait hobby cutter speaking GPGL over USB (12 x 12 in mat).
name: silhouette_usb
description: Silhouette Cameo 3/4 or Portrait, GPGL over USB bulk endpoints (20 units per mm)
dialect: gpgl
units_per_mm: 20
bed: {width_mm: 304.8, height_mm: 304.8, margin_mm: 10.0, origin: top_left, x_axis: right, y_axis: down}
cut:   {speed_mm_s: 5, force_g: 140}     # GPGL speed 1..10 (cm/s) and force 1..33 are derived from these
score: {speed_mm_s: 5, force_g: 50}
label: {speed_mm_s: 5, force_g: 30}
travel_speed_mm_s: 100
blade_offset_mm: 0.18
swivel_angle_deg: 10
overcut_mm: 0.3
transport: {kind: usb, vendor_id: 0x0b4d, product_ids: [0x1121, 0x1123, 0x112b, 0x112f, 0x1137, 0x1138, 0x113a], interface: 0}
