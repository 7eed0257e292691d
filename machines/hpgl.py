"""HPGL and CAMM-GL (Roland's HPGL dialect) writer for drag-knife plotter-cutters, and a small
HPGL reader used by the tests.

Units: integer plotter units, `profile.units_per_mm` per mm (nominally 40, 0.025 mm; 1021 per
inch on several devices); absolute coordinates (PA) in the device frame of the profile's bed
(see `machines.dialects.to_machine`). VS is in cm/s, FS in grams-force as the profile gives it.

Output shape (each command ends with ';', one line per group):
    IN;            (CAMM-GL: IN;PA;)
    SP1;
    VS2;FS120;     before the first stroke of each layer (again when the layer changes)
    PU x,y;
    PD x,y,x,y,...;
    PU;SP0;        clean end: pen up, no pen selected
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np

from pipeline.toolpath import Toolpath, ToolpathError

from .dialects import machine_strokes, to_machine, to_units
from .profiles import Layer, MachineProfile

PD_CHUNK = 64          # coordinate pairs per PD command (device input buffers are small)


def _speed_cm_s(layer: Layer) -> str:
    v = layer.speed_mm_s / 10.0
    return f"{v:.0f}" if abs(v - round(v)) < 1e-9 else f"{v:.1f}"


def _layer_setup(layer: Layer) -> str:
    out = f"VS{_speed_cm_s(layer)};"
    if layer.force_g is not None:
        out += f"FS{round(layer.force_g)};"
    return out


def write_hpgl(out: TextIO, toolpath: Toolpath, profile: MachineProfile) -> None:
    """Write one sheet's toolpath as HPGL (or CAMM-GL when profile.dialect is camm_gl)."""
    if profile.dialect not in ("hpgl", "camm_gl"):
        raise ToolpathError(f"{profile.name}: dialect {profile.dialect!r} is not hpgl or camm_gl")
    strokes = machine_strokes(toolpath, profile)
    out.write("IN;PA;\n" if profile.dialect == "camm_gl" else "IN;\n")
    out.write("SP1;\n")
    current = None
    for s in strokes:
        layer = getattr(profile, s.layer)
        if s.layer != current:
            out.write(_layer_setup(layer) + "\n")
            current = s.layer
        q = to_units(to_machine(s.points, toolpath, profile), profile.units_per_mm)
        for _ in range(layer.passes):
            out.write(f"PU{q[0, 0]},{q[0, 1]};\n")
            body = q[1:] if len(q) > 1 else q
            for k in range(0, len(body), PD_CHUNK):
                chunk = body[k:k + PD_CHUNK]
                out.write("PD" + ",".join(f"{x},{y}" for x, y in chunk) + ";\n")
    out.write("PU;SP0;\n")


# ------------------------------------------------------------------ reader

@dataclass
class HpglStroke:
    """A pen-down polyline: (n, 2) device-frame mm, with the pen, VS and FS in force."""
    points: np.ndarray
    pen: int
    speed: float | None
    force: float | None


@dataclass
class HpglTrace:
    strokes: list[HpglStroke] = field(default_factory=list)
    commands: list[str] = field(default_factory=list)
    travel_mm: float = 0.0
    final_pen_down: bool = False
    final_pen: int = 0


_TOKEN = re.compile(r"([A-Z]{2})([^A-Z;]*)")


def read_hpgl(text: str, units_per_mm: float) -> HpglTrace:
    """Trace an HPGL program: pen-down polylines in mm (device frame), absolute or relative
    coordinates, starting pen up at (0, 0). Knows IN, DF, SP, VS, FS, PA, PR, PU, PD; other
    commands raise ValueError (the tests want to know)."""
    trace = HpglTrace()
    pos = np.zeros(2)
    pen_down = False
    absolute = True
    pen, speed, force = 0, None, None
    current: list[np.ndarray] | None = None

    def flush() -> None:
        nonlocal current
        if current is not None and len(current) > 1:
            trace.strokes.append(HpglStroke(np.array(current) / units_per_mm, pen, speed, force))
        current = None

    for cmd, arg in _TOKEN.findall(text.replace("\n", "").replace("\r", "")):
        trace.commands.append(cmd)
        nums = [float(v) for v in re.split(r"[,\s]+", arg.strip()) if v]
        if cmd in ("IN", "DF"):
            flush()
            pen_down, absolute = False, True
            pos = np.zeros(2)
        elif cmd == "SP":
            flush()
            pen = int(nums[0]) if nums else 0
        elif cmd == "VS":
            flush()
            speed = nums[0] if nums else None
        elif cmd == "FS":
            flush()
            force = nums[0] if nums else None
        elif cmd in ("PA", "PR", "PU", "PD"):
            if cmd == "PA":
                absolute = True
            elif cmd == "PR":
                absolute = False
            if cmd == "PU":
                flush()
                pen_down = False
            elif cmd == "PD":
                if not pen_down:
                    current = [pos.copy()]
                pen_down = True
            if len(nums) % 2:
                raise ValueError(f"hpgl: {cmd} with an odd number of coordinates: {arg!r}")
            for k in range(0, len(nums), 2):
                target = np.array(nums[k:k + 2]) if absolute else pos + nums[k:k + 2]
                if pen_down:
                    if current is None:
                        current = [pos.copy()]
                    current.append(target)
                else:
                    trace.travel_mm += float(np.linalg.norm(target - pos)) / units_per_mm
                pos = target
        else:
            raise ValueError(f"hpgl: unknown command {cmd}")
    flush()
    trace.final_pen_down = pen_down
    trace.final_pen = pen
    return trace
