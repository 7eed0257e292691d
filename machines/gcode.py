"""G-code writer for GRBL 1.1 lasers.

Units: mm (G21), absolute coordinates (G90) in the device frame of the profile's bed
(see `machines.dialects.to_machine`), written with 3 decimals; feeds in mm/min.

GRBL's laser mode ($32=1) is expected when the profile says `laser_mode_required`: then G0
moves never fire the beam and M4 (dynamic power) scales the power with the actual speed, so
corners do not over-burn. Power is S = power_pct / 100 * `spindle_max` (GRBL's $30, 1000 by
default). Each layer (cut, score, label engraving) has its own feed and power; closed cut
contours are kerf-offset (`machines.dialects`). Air assist (M8) is switched on for the job
when the profile has it. The end is safe: M5 (beam off), M9 (air off), G0 to the origin, M2.
"""
from __future__ import annotations

from typing import TextIO

from pipeline.toolpath import Toolpath, ToolpathError

from .dialects import machine_strokes, to_machine
from .profiles import MachineProfile

DEFAULT_SPINDLE_MAX = 1000.0


def _f(v: float) -> str:
    s = f"{v:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def write_gcode(out: TextIO, toolpath: Toolpath, profile: MachineProfile, *,
                spindle_max: float = DEFAULT_SPINDLE_MAX) -> None:
    """Write one sheet's toolpath as GRBL laser G-code."""
    if profile.dialect != "gcode":
        raise ToolpathError(f"{profile.name}: dialect {profile.dialect!r} is not gcode")
    for name in ("cut", "score", "label"):
        if getattr(profile, name).power_pct is None:
            raise ToolpathError(f"{profile.name}: layer {name} has no power_pct for the laser")
    strokes = machine_strokes(toolpath, profile)
    w = out.write
    w(f"; principal-strips sheet {toolpath.sheet_index + 1}: {_f(toolpath.width)} x "
      f"{_f(toolpath.height)} mm, machine {profile.name}\n")
    if profile.laser_mode_required:
        w("; expects GRBL laser mode ($32=1)\n")
    w("G21 G90\n")
    w("M5 S0\n")
    if profile.air_assist:
        w("M8\n")
    w("M4 S0\n")
    current = None
    for s in strokes:
        layer = getattr(profile, s.layer)
        feed = _f(layer.speed_mm_s * 60.0)
        power = _f(layer.power_pct / 100.0 * spindle_max)
        if s.layer != current:
            w(f"; layer {s.layer}: F{feed} S{power}\n")
            current = s.layer
        m = to_machine(s.points, toolpath, profile)
        for _ in range(layer.passes):
            w(f"G0 X{_f(m[0, 0])} Y{_f(m[0, 1])}\n")
            first = True
            for x, y in m[1:]:
                if first:
                    w(f"G1 X{_f(x)} Y{_f(y)} F{feed} S{power}\n")
                    first = False
                else:
                    w(f"G1 X{_f(x)} Y{_f(y)}\n")
    w("M5 S0\n")
    if profile.air_assist:
        w("M9\n")
    w("G0 X0 Y0\n")
    w("M2\n")
