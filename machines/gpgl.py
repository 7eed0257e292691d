"""GPGL writer for Silhouette-style USB cutters (Graphtec Plotter Graphics Language).

Units: integer device units, `profile.units_per_mm` per mm (20, i.e. 0.05 mm); absolute
coordinates in the device frame of the profile's bed (Silhouette: origin top-left of the mat,
x to the right, y down the mat), written y before x: "M<y>,<x>" and "D<y>,<x>,<y>,<x>,...".
Every command ends with ETX (0x03); the job starts with ESC EOT (0x1b 0x04, initialise).

Per job: FN0 (portrait), FC<cutter offset in 0.01 mm> (the device compensates the blade, so
no software blade offset is applied here; overcut is). Per layer: !<speed 1..10> (cm/s) and
FX<force 1..33>. End: pen up home (M0,0 then H).

Force levels: Silhouette devices give about 7 gf per FX step (GPGL_GRAMS_PER_FORCE_STEP),
the profile's force_g is converted with it and clamped to 1..33.
"""
from __future__ import annotations

import math
from typing import BinaryIO

import numpy as np

from pipeline.toolpath import Toolpath, ToolpathError

from .dialects import machine_strokes, to_machine, to_units
from .profiles import Layer, MachineProfile

ETX = b"\x03"
INIT = b"\x1b\x04"
GPGL_GRAMS_PER_FORCE_STEP = 7.0
FORCE_RANGE = (1, 33)
SPEED_RANGE = (1, 10)
D_CHUNK = 64


def force_level(force_g: float) -> int:
    """FX level for a force in grams-force."""
    return int(min(max(round(force_g / GPGL_GRAMS_PER_FORCE_STEP), FORCE_RANGE[0]), FORCE_RANGE[1]))


def speed_level(speed_mm_s: float) -> int:
    """! level (cm/s) for a speed in mm/s."""
    return int(min(max(round(speed_mm_s / 10.0), SPEED_RANGE[0]), SPEED_RANGE[1]))


def _cmd(text: str) -> bytes:
    return text.encode("ascii") + ETX


def _layer_setup(layer: Layer) -> bytes:
    out = _cmd(f"!{speed_level(layer.speed_mm_s)}")
    if layer.force_g is not None:
        out += _cmd(f"FX{force_level(layer.force_g)}")
    return out


def write_gpgl(out: BinaryIO, toolpath: Toolpath, profile: MachineProfile) -> None:
    """Write one sheet's toolpath as a GPGL job (bytes)."""
    if profile.dialect != "gpgl":
        raise ToolpathError(f"{profile.name}: dialect {profile.dialect!r} is not gpgl")
    strokes = machine_strokes(toolpath, profile)
    out.write(INIT)
    out.write(_cmd("FN0"))
    out.write(_cmd(f"FC{math.floor(profile.blade_offset_mm * 100 + 0.5)}"))
    current = None
    for s in strokes:
        layer = getattr(profile, s.layer)
        if s.layer != current:
            out.write(_layer_setup(layer))
            current = s.layer
        q = to_units(to_machine(s.points, toolpath, profile), profile.units_per_mm)
        for _ in range(layer.passes):
            out.write(_cmd(f"M{q[0, 1]},{q[0, 0]}"))
            body = q[1:] if len(q) > 1 else q
            for k in range(0, len(body), D_CHUNK):
                chunk = body[k:k + D_CHUNK]
                out.write(_cmd("D" + ",".join(f"{y},{x}" for x, y in chunk)))
    out.write(_cmd("M0,0"))
    out.write(_cmd("H"))


def read_gpgl(data: bytes, units_per_mm: float) -> list[np.ndarray]:
    """Trace a GPGL job back to pen-down polylines, (n, 2) device-frame mm as (x, y). For tests:
    knows M, D, !, FX, FC, FN, H; other commands raise ValueError."""
    if not data.startswith(INIT):
        raise ValueError("gpgl: job does not start with ESC EOT")
    if not data.endswith(ETX):
        raise ValueError("gpgl: last command not ended by ETX")
    strokes: list[np.ndarray] = []
    pos = np.zeros(2)
    current: list[np.ndarray] | None = None
    for raw in data[len(INIT):].split(ETX)[:-1]:
        text = raw.decode("ascii")
        if text.startswith("M"):
            if current is not None and len(current) > 1:
                strokes.append(np.array(current))
            current = None
            y, x = map(float, text[1:].split(","))
            pos = np.array([x, y]) / units_per_mm
        elif text.startswith("D"):
            vals = list(map(float, text[1:].split(",")))
            if current is None:
                current = [pos.copy()]
            for k in range(0, len(vals), 2):
                pos = np.array([vals[k + 1], vals[k]]) / units_per_mm
                current.append(pos.copy())
        elif text[:2] in ("FX", "FC", "FN") or text.startswith("!") or text == "H":
            if text == "H":
                if current is not None and len(current) > 1:
                    strokes.append(np.array(current))
                current = None
                pos = np.zeros(2)
        else:
            raise ValueError(f"gpgl: unknown command {text!r}")
    if current is not None and len(current) > 1:
        strokes.append(np.array(current))
    return strokes
