"""Machine corrections shared by the writers, and the map from sheet frame to device frame.

Units: mm. Input paths are in the sheet frame (origin bottom-left, y up, see
`pipeline.toolpath`); `to_machine` maps them to the device's frame (mm, origin and axis
directions of the profile's `bed`), which the writers then scale by `units_per_mm`.

Corrections, by dialect (`machine_strokes`):
- drag knife (hpgl, camm_gl): overcut on closed cut contours, then blade-offset compensation:
  the knife's axis runs `blade_offset_mm` ahead of the tip along each segment, and at a corner
  turning by more than `swivel_angle_deg` it swings on an arc about the corner so the tip stays
  on it. Applied to every layer, since every layer is drawn with the same knife.
- gpgl: overcut only; the device compensates the blade itself (FC, cutter offset, set per job).
- gcode (laser): kerf offset of closed cut contours by kerf/2 (shapely buffer, round joins):
  outlines outward, holes inward, so the part keeps its nominal size after the beam's burn.
Nothing is ever cropped: a stroke outside the bed raises `ToolpathError`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.toolpath import TOL, Path, Toolpath, ToolpathError, signed_area

from .profiles import MachineProfile

_DIRS = {"right": (1.0, 0.0), "left": (-1.0, 0.0), "up": (0.0, 1.0), "down": (0.0, -1.0)}


@dataclass(frozen=True, eq=False)
class Stroke:
    """One tool-down polyline in drawing order: (n, 2) mm, sheet frame. A closed contour
    repeats its first point (and may run on past it by the overcut)."""
    layer: str
    points: np.ndarray
    source: Path


# ------------------------------------------------------------------ geometry helpers

def _dedupe(points: np.ndarray) -> np.ndarray:
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > TOL.point_mm
    return points[keep]


def with_overcut(drawn: np.ndarray, overcut_mm: float) -> np.ndarray:
    """A closed contour's drawn points (first point repeated at the end) run on along its first
    segments for `overcut_mm`, so the cut's end overlaps its start."""
    pts = _dedupe(np.asarray(drawn, dtype=float))
    if overcut_mm <= 0 or len(pts) < 3:
        return pts
    extra = [pts]
    left = overcut_mm
    for a, b in zip(pts[:-1], pts[1:]):
        seg = float(np.linalg.norm(b - a))
        if seg >= left:
            extra.append((a + (b - a) * (left / seg))[None, :])
            break
        extra.append(b[None, :])
        left -= seg
    return np.vstack(extra)


def blade_offset(drawn: np.ndarray, offset_mm: float, swivel_angle_deg: float, *,
                 closed: bool = False, arc_step_deg: float = TOL.arc_step_deg) -> np.ndarray:
    """The path of a drag knife's axis that puts its trailing tip on `drawn` ((n, 2) mm).

    Each segment is shifted forward by `offset_mm` along its own direction; at a vertex where
    the direction turns by more than `swivel_angle_deg` an arc of radius offset_mm about the
    vertex swings the blade round. `closed`: the polyline started where a closed contour ends,
    so the blade first swings from the contour's last direction into its first one.
    """
    pts = _dedupe(np.asarray(drawn, dtype=float))
    if offset_mm <= 0 or len(pts) < 2:
        return pts
    seg = np.diff(pts, axis=0)
    d = seg / np.linalg.norm(seg, axis=1)[:, None]
    r = offset_mm
    out: list[np.ndarray] = []

    def corner(p: np.ndarray, d0: np.ndarray, d1: np.ndarray) -> None:
        turn = math.atan2(d0[0] * d1[1] - d0[1] * d1[0], float(np.dot(d0, d1)))
        if abs(math.degrees(turn)) > swivel_angle_deg:
            a0 = math.atan2(d0[1], d0[0])
            steps = max(1, math.ceil(abs(math.degrees(turn)) / arc_step_deg))
            for k in range(steps + 1):
                a = a0 + turn * k / steps
                out.append(p + r * np.array([math.cos(a), math.sin(a)]))
        else:
            out.append(p + r * d0)
            out.append(p + r * d1)

    if closed and len(pts) > 2:
        # the contour's closing direction arriving at pts[0] (the drawn input repeats pts[0]
        # at the closing point; with an overcut the closing vertex sits further back)
        closing = _closing_direction(pts)
        corner(pts[0], closing, d[0])
    else:
        out.append(pts[0] + r * d[0])
    for i in range(1, len(pts) - 1):
        out.append(pts[i] + r * d[i - 1])
        corner(pts[i], d[i - 1], d[i])
    out.append(pts[-1] + r * d[-1])
    return _dedupe(np.vstack(out))


def _closing_direction(pts: np.ndarray) -> np.ndarray:
    """Direction of the segment that arrives back at pts[0] in a drawn closed contour."""
    back = np.flatnonzero(np.linalg.norm(pts[1:] - pts[0], axis=1) <= TOL.point_mm)
    k = int(back[0]) + 1 if len(back) else len(pts) - 1
    v = pts[k] - pts[k - 1]
    return v / np.linalg.norm(v)


def kerf_offset(path: Path, kerf_mm: float, *, arc_step_deg: float = TOL.arc_step_deg) -> np.ndarray:
    """A closed cut contour offset by kerf/2 so the burn lands outside the part: outward for
    an outline, inward for a hole. Returns (n, 2) points (not repeated), starting at the vertex
    nearest the path's start and running in the same direction."""
    import shapely
    pts = path.points
    if kerf_mm <= 0 or not path.closed:
        return pts
    half = kerf_mm / 2.0
    poly = shapely.Polygon(pts)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    quad_segs = max(2, math.ceil(90.0 / arc_step_deg))
    grown = poly.buffer(-half if path.role == "hole" else half, quad_segs=quad_segs, join_style="round")
    if grown.is_empty:
        raise ToolpathError(f"part {path.part_id}: {path.role or 'contour'} is narrower than the "
                            f"kerf {kerf_mm} mm and vanishes when offset")
    if grown.geom_type != "Polygon":
        raise ToolpathError(f"part {path.part_id}: {path.role or 'contour'} splits into "
                            f"{len(grown.geoms)} pieces when offset by the kerf {kerf_mm} mm")
    ring = np.asarray(grown.exterior.coords)[:-1]
    if (signed_area(ring) > 0) != (signed_area(pts) > 0):
        ring = ring[::-1]
    k = int(np.argmin(np.linalg.norm(ring - pts[0], axis=1)))
    return np.roll(ring, -k, axis=0)


# ------------------------------------------------------------------ per dialect

def machine_strokes(toolpath: Toolpath, profile: MachineProfile) -> list[Stroke]:
    """The toolpath's paths, in order, with the corrections of the profile's dialect applied
    (see the module docstring); every stroke is checked against the bed."""
    strokes: list[Stroke] = []
    knife = profile.dialect in ("hpgl", "camm_gl")
    for p in toolpath.paths:
        if profile.dialect == "gcode":
            pts = p.points
            if p.layer == "cut" and p.closed:
                pts = kerf_offset(p, profile.kerf_mm)
            drawn = np.vstack([pts, pts[:1]]) if p.closed else pts
        else:
            drawn = p.drawn()
            if p.closed and p.layer == "cut":
                drawn = with_overcut(drawn, profile.overcut_mm)
            if knife:
                drawn = blade_offset(drawn, profile.blade_offset_mm, profile.swivel_angle_deg,
                                     closed=p.closed)
        strokes.append(Stroke(p.layer, _dedupe(np.asarray(drawn, dtype=float)), p))
    check_bed(strokes, toolpath, profile)
    return strokes


def _frame(toolpath: Toolpath, profile: MachineProfile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Origin (sheet frame, mm) and unit axes of the device frame."""
    bed = profile.bed
    ex, ey = np.array(_DIRS[bed.x_axis]), np.array(_DIRS[bed.y_axis])
    if abs(float(np.dot(ex, ey))) > 0.5:
        raise ToolpathError(f"{profile.name}: bed x_axis {bed.x_axis!r} and y_axis {bed.y_axis!r} "
                            "are not perpendicular")
    w, h = toolpath.width, toolpath.height
    corner = {"bottom_left": (0.0, 0.0), "top_left": (0.0, h), "bottom_right": (w, 0.0),
              "top_right": (w, h)}[bed.origin]
    origin = np.array(corner)
    # the axes must point into the sheet from the origin corner
    centre = np.array([w / 2.0, h / 2.0])
    if np.dot(centre - origin, ex) < 0 or np.dot(centre - origin, ey) < 0:
        raise ToolpathError(f"{profile.name}: bed axes x {bed.x_axis}, y {bed.y_axis} point away "
                            f"from the origin corner {bed.origin}")
    return origin, ex, ey


def to_machine(points: np.ndarray, toolpath: Toolpath, profile: MachineProfile) -> np.ndarray:
    """(n, 2) sheet-frame mm -> (n, 2) device-frame mm (profile's origin corner and axes).
    The sheet lies against the bed's origin corner."""
    origin, ex, ey = _frame(toolpath, profile)
    rel = np.asarray(points, dtype=float) - origin
    return np.column_stack([rel @ ex, rel @ ey])


def from_machine(points: np.ndarray, toolpath: Toolpath, profile: MachineProfile) -> np.ndarray:
    """Inverse of `to_machine`."""
    origin, ex, ey = _frame(toolpath, profile)
    pts = np.asarray(points, dtype=float)
    return origin + pts[:, :1] * ex + pts[:, 1:2] * ey


def bed_extent(profile: MachineProfile) -> tuple[float, float]:
    """The bed's extent (mm) along the device's x and y axes."""
    bed = profile.bed
    along_x = bed.width_mm if bed.x_axis in ("right", "left") else bed.height_mm
    along_y = bed.height_mm if bed.y_axis in ("up", "down") else bed.width_mm
    return along_x, along_y


def check_bed(strokes: list[Stroke], toolpath: Toolpath, profile: MachineProfile) -> None:
    """Raise ToolpathError if the sheet or any stroke lies outside the bed (never crops)."""
    bed = profile.bed
    if toolpath.width > bed.width_mm + TOL.layout_mm or toolpath.height > bed.height_mm + TOL.layout_mm:
        raise ToolpathError(f"sheet {toolpath.sheet_index + 1}: {toolpath.width:g} x {toolpath.height:g} mm "
                            f"is larger than the bed of {profile.name} "
                            f"({bed.width_mm:g} x {bed.height_mm:g} mm)")
    mx, my = bed_extent(profile)
    for s in strokes:
        m = to_machine(s.points, toolpath, profile)
        lo, hi = m.min(axis=0), m.max(axis=0)
        if lo[0] < -TOL.layout_mm or lo[1] < -TOL.layout_mm or hi[0] > mx + TOL.layout_mm \
                or hi[1] > my + TOL.layout_mm:
            raise ToolpathError(
                f"sheet {toolpath.sheet_index + 1}: {s.layer} path of part {s.source.part_id or '?'} "
                f"reaches ({lo[0]:.3f}, {lo[1]:.3f})-({hi[0]:.3f}, {hi[1]:.3f}) mm, outside the "
                f"bed of {profile.name} (0..{mx:g}, 0..{my:g} mm)")


def to_units(points_mm: np.ndarray, units_per_mm: float) -> np.ndarray:
    """Device-frame mm -> integer plotter units, consecutive repeats dropped."""
    q = np.rint(np.asarray(points_mm) * units_per_mm).astype(np.int64)
    if len(q) > 1:
        keep = np.ones(len(q), dtype=bool)
        keep[1:] = np.any(q[1:] != q[:-1], axis=1)
        q = q[keep]
    return q
