# Graphtec CE-series plotter-cutter speaking HPGL over RS-232 (12 x 12 in cutting mat).
name: graphtec_hpgl
description: Graphtec CE6000-class drag-knife cutter, HPGL, serial 9600 8N1 with XON/XOFF
dialect: hpgl
units_per_mm: 40            # HPGL plotter unit 0.025 mm
bed: {width_mm: 304.8, height_mm: 304.8, margin_mm: 6.0, origin: bottom_left, x_axis: right, y_axis: up}
cut:   {speed_mm_s: 20, force_g: 120}
score: {speed_mm_s: 30, force_g: 40}
label: {speed_mm_s: 30, force_g: 20}
travel_speed_mm_s: 200
blade_offset_mm: 0.25       # 45-degree blade
swivel_angle_deg: 10
overcut_mm: 0.5
transport: {kind: serial, baudrate: 9600, flow_control: xonxoff, chunk_bytes: 256, chunk_pause_s: 0.0}
