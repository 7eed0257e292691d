# GRBL 1.1 diode or CO2 laser on USB-serial at 115200 baud (600 x 400 mm bed).
name: grbl_laser
description: GRBL 1.1 laser (diode or CO2), G-code over serial 115200, laser mode $32=1
dialect: gcode
units_per_mm: 1
bed: {width_mm: 600.0, height_mm: 400.0, margin_mm: 5.0, origin: bottom_left, x_axis: right, y_axis: up}
cut:   {speed_mm_s: 8, power_pct: 80, passes: 1}
score: {speed_mm_s: 25, power_pct: 20}
label: {speed_mm_s: 40, power_pct: 15}
travel_speed_mm_s: 100
kerf_mm: 0.15
air_assist: true
laser_mode_required: true
transport: {kind: serial, baudrate: 115200, flow_control: none, dtr_on_open: false}
