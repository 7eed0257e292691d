"""Single-stroke font for labels: cutters and lasers draw lines, not filled outlines.

Units: mm. Frame: the sheet's (origin bottom-left, y up); angles in degrees, counter-clockwise.
Glyphs are our own, drawn on a grid where the capital height is 6 units, the x-height 4, the
baseline 0 and descenders reach -2; one unit is height_mm / 6. A text's anchor (x, y) is the
centre of its box (advance width by capital height), as `pipeline.toolpath.Label` says.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pipeline.toolpath import Label

CAP = 6.0          # capital height in grid units
SPACING = 1.5      # gap between two glyphs in grid units

# Each glyph: strokes separated by "|", points "x,y" separated by spaces. A trailing
# "@w" sets the advance width when it is not the glyph's right-most x.
_TABLE: dict[str, str] = {
    "A": "0,0 2,6 4,0 | 0.7,2 3.3,2",
    "B": "0,0 0,6 3,6 4,5 4,4 3,3 0,3 | 3,3 4,2 4,1 3,0 0,0",
    "C": "4,5 3,6 1,6 0,5 0,1 1,0 3,0 4,1",
    "D": "0,0 0,6 2.5,6 4,4.5 4,1.5 2.5,0 0,0",
    "E": "4,6 0,6 0,0 4,0 | 0,3 3,3",
    "F": "4,6 0,6 0,0 | 0,3 3,3",
    "G": "4,5 3,6 1,6 0,5 0,1 1,0 3,0 4,1 4,3 2,3",
    "H": "0,0 0,6 | 4,0 4,6 | 0,3 4,3",
    "I": "1,6 3,6 | 2,6 2,0 | 1,0 3,0 @4",
    "J": "4,6 4,1 3,0 1,0 0,1",
    "K": "0,0 0,6 | 4,6 0,2 | 1.3,3.3 4,0",
    "L": "0,6 0,0 4,0",
    "M": "0,0 0,6 2,3 4,6 4,0",
    "N": "0,0 0,6 4,0 4,6",
    "O": "1,0 0,1 0,5 1,6 3,6 4,5 4,1 3,0 1,0",
    "P": "0,0 0,6 3,6 4,5 4,4 3,3 0,3",
    "Q": "1,0 0,1 0,5 1,6 3,6 4,5 4,1 3,0 1,0 | 2.5,1.5 4,0",
    "R": "0,0 0,6 3,6 4,5 4,4 3,3 0,3 | 2,3 4,0",
    "S": "4,5 3,6 1,6 0,5 0,4 1,3 3,3 4,2 4,1 3,0 1,0 0,1",
    "T": "0,6 4,6 | 2,6 2,0",
    "U": "0,6 0,1 1,0 3,0 4,1 4,6",
    "V": "0,6 2,0 4,6",
    "W": "0,6 1,0 2,4 3,0 4,6",
    "X": "0,0 4,6 | 0,6 4,0",
    "Y": "0,6 2,3 4,6 | 2,3 2,0",
    "Z": "0,6 4,6 0,0 4,0",
    "a": "3,4 3,0 | 3,3 2,4 1,4 0,3 0,1 1,0 2,0 3,1",
    "b": "0,6 0,0 | 0,3 1,4 2,4 3,3 3,1 2,0 1,0 0,1",
    "c": "3,3 2,4 1,4 0,3 0,1 1,0 2,0 3,1",
    "d": "3,6 3,0 | 3,3 2,4 1,4 0,3 0,1 1,0 2,0 3,1",
    "e": "0,2 3,2 3,3 2,4 1,4 0,3 0,1 1,0 2.5,0",
    "f": "3,6 2,6 1,5 1,0 | 0,4 2.5,4",
    "g": "3,4 3,-1 2,-2 0.5,-2 | 3,3 2,4 1,4 0,3 0,1 1,0 2,0 3,1",
    "h": "0,6 0,0 | 0,3 1,4 2,4 3,3 3,0",
    "i": "1,4 1,0 | 1,5.4 1,6 @2",
    "j": "2,4 2,-1 1,-2 0,-2 | 2,5.4 2,6",
    "k": "0,6 0,0 | 3,4 0,1.5 | 1,2.3 3,0",
    "l": "1,6 1,0 @2",
    "m": "0,0 0,4 | 0,3 1,4 2,3 2,0 | 2,3 3,4 4,3 4,0",
    "n": "0,0 0,4 | 0,3 1,4 2,4 3,3 3,0",
    "o": "1,0 0,1 0,3 1,4 2,4 3,3 3,1 2,0 1,0",
    "p": "0,4 0,-2 | 0,3 1,4 2,4 3,3 3,1 2,0 1,0 0,1",
    "q": "3,4 3,-2 | 3,3 2,4 1,4 0,3 0,1 1,0 2,0 3,1",
    "r": "0,0 0,4 | 0,3 1,4 2.5,4",
    "s": "3,3.5 2.5,4 0.5,4 0,3.5 0,2.5 0.5,2 2.5,2 3,1.5 3,0.5 2.5,0 0.5,0 0,0.5",
    "t": "1,6 1,1 2,0 3,0 | 0,4 2.5,4",
    "u": "0,4 0,1 1,0 2,0 3,1 | 3,4 3,0",
    "v": "0,4 1.5,0 3,4",
    "w": "0,4 1,0 2,3 3,0 4,4",
    "x": "0,0 3,4 | 0,4 3,0",
    "y": "0,4 1.5,0 | 3,4 1,-2",
    "z": "0,4 3,4 0,0 3,0",
    "0": "1,0 0,1 0,5 1,6 3,6 4,5 4,1 3,0 1,0 | 1,1.5 3,4.5",
    "1": "1,5 2,6 2,0 | 1,0 3,0 @4",
    "2": "0,5 1,6 3,6 4,5 4,4 0,0 4,0",
    "3": "0,5 1,6 3,6 4,5 4,4 3,3 1.5,3 | 3,3 4,2 4,1 3,0 1,0 0,1",
    "4": "3,0 3,6 0,2 4,2",
    "5": "4,6 0,6 0,3.5 3,3.5 4,2.5 4,1 3,0 1,0 0,1",
    "6": "4,5 3,6 1,6 0,5 0,1 1,0 3,0 4,1 4,2 3,3 1,3 0,2",
    "7": "0,6 4,6 1.5,0",
    "8": "1,3 0,4 0,5 1,6 3,6 4,5 4,4 3,3 1,3 0,2 0,1 1,0 3,0 4,1 4,2 3,3",
    "9": "0,1 1,0 3,0 4,1 4,5 3,6 1,6 0,5 0,4 1,3 3,3 4,4",
    " ": "@3",
    "-": "0.5,3 3.5,3 @4",
    "_": "0,0 4,0",
    ".": "0.5,0 0.5,0.4 @1",
    ",": "1,0.5 0.5,-1 @1.5",
    ":": "0.5,0.6 0.5,1 | 0.5,3.6 0.5,4 @1",
    "/": "0,0 4,6",
    "+": "2,1 2,5 | 0,3 4,3",
    "=": "0,2 4,2 | 0,4 4,4",
    "<": "4,6 0,3 4,0",
    ">": "0,6 4,3 0,0",
    "(": "2,6 1,5 0.5,3 1,1 2,0",
    ")": "0,6 1,5 1.5,3 1,1 0,0 @2",
    "*": "2,1 2,5 | 0.3,2 3.7,4 | 0.3,4 3.7,2",
    "#": "1,0 1.5,6 | 2.5,0 3,6 | 0,2 4,2 | 0,4 4,4",
    "!": "1,6 1,1.5 | 1,0.4 1,0 @2",
    "?": "0,5 1,6 3,6 4,5 4,4 2,3 2,1.5 | 2,0.4 2,0",
    "'": "0.5,6 0.5,4.5 @1",
    "°": "0.5,5.5 1,6 1.5,5.5 1,5 0.5,5.5 @2",
}


@dataclass(frozen=True)
class Glyph:
    """Strokes in grid units ((n, 2) each) and the advance width in grid units."""
    strokes: tuple[np.ndarray, ...]
    width: float


def _parse(spec: str) -> Glyph:
    width = None
    if "@" in spec:
        spec, w = spec.split("@")
        width = float(w)
    strokes = []
    for part in spec.split("|"):
        pts = [tuple(map(float, tok.split(","))) for tok in part.split()]
        if pts:
            arr = np.array(pts, dtype=float)
            arr.setflags(write=False)
            strokes.append(arr)
    if width is None:
        width = max(float(s[:, 0].max()) for s in strokes)
    return Glyph(tuple(strokes), width)


GLYPHS: dict[str, Glyph] = {ch: _parse(spec) for ch, spec in _TABLE.items()}


def _glyph(ch: str) -> Glyph:
    try:
        return GLYPHS[ch]
    except KeyError:
        raise ValueError(f"font: no glyph for {ch!r} (have A-Z, a-z, 0-9 and "
                         f"{''.join(c for c in GLYPHS if not c.isalnum())!r})") from None


def text_width(text: str, height_mm: float) -> float:
    """Width in mm of `text` set at capital height `height_mm`."""
    glyphs = [_glyph(ch) for ch in text]
    units = sum(g.width for g in glyphs) + SPACING * max(len(glyphs) - 1, 0)
    return units * height_mm / CAP


def text_strokes(text: str, *, x: float = 0.0, y: float = 0.0, height_mm: float = 3.0,
                 angle_deg: float = 0.0) -> list[np.ndarray]:
    """Strokes ((n, 2) mm, sheet frame) of `text` centred on (x, y), rotated by angle_deg."""
    if not height_mm > 0:
        raise ValueError(f"font: height_mm must be > 0, got {height_mm}")
    scale = height_mm / CAP
    width = text_width(text, height_mm)
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    offset = np.array([-width / 2.0, -height_mm / 2.0])
    out: list[np.ndarray] = []
    pen = 0.0
    for ch in text:
        g = _glyph(ch)
        for s in g.strokes:
            local = (s + [pen, 0.0]) * scale + offset
            out.append(local @ rot.T + [x, y])
        pen += g.width + SPACING
    return out


def label_strokes(label: Label) -> list[np.ndarray]:
    """The strokes of a `Label` (the `text_strokes` argument of `sheet_toolpath`)."""
    return text_strokes(label.text, x=label.x, y=label.y, height_mm=label.height_mm,
                        angle_deg=label.angle_deg)


def label_box(label: Label) -> np.ndarray:
    """(4, 2) corners in mm of the label's box, descenders included."""
    w = text_width(label.text, label.height_mm)
    h = label.height_mm
    d = h * 2.0 / CAP
    corners = np.array([[-w / 2, -h / 2 - d], [w / 2, -h / 2 - d], [w / 2, h / 2], [-w / 2, h / 2]])
    a = math.radians(label.angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return corners @ rot.T + [label.x, label.y]


def supported(text: str | Sequence[str]) -> bool:
    """True when every character of `text` has a glyph."""
    return all(ch in GLYPHS for ch in text)
