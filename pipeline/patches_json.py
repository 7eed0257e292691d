"""Writer of `patches.json` (DESIGN.md, output contract of a fabricate run).

Units: mm and mm^2 in model space (3D) and on the sheet (2D), angles in degrees. The 2D
figures are in each quad's own frame (the unfolded patch, counter-clockwise, normal side up).

One record per patch, in patch order:

    {"id": int, "sides": int (as traced; 2 for a split lemon patch),
     "area_3d_mm2": float, "area_2d_mm2": float | null,
     "edges": [{"xyz": [[x, y, z], ...], "length_3d_mm": float, "length_2d_mm": float | null}, ...],
     "corners_2d": [[x, y], ...] | null, "angle_errors_deg": [float, ...] | null}

Edges are listed in the patch's order (counter-clockwise from the normal side), each with its
samples in traversal direction, so edge k starts at corner k. `length_3d_mm` is the arc length
of the smooth curve through the samples (`flatten.flatten_edges`, exact to round-off);
`length_2d_mm` is measured on the planar polyline of the unfolded outline (what is cut), so the
two differ by the chord error of the samples only. The 2D fields are null without an unfold
result, and for a patch whose unfolding failed. Non-finite numbers are written as null.
"""
from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

import numpy as np

from .files import atomic_open
from .geometry.surface import Surface
from .patch_types import Patch, unique_edges


def _num(x: float, decimals: int):
    x = float(x)
    return round(x, decimals) if math.isfinite(x) else None


def _nums(a, decimals: int):
    arr = np.asarray(a, float)
    if arr.ndim == 0:
        return _num(arr, decimals)
    return [_nums(r, decimals) for r in arr]


def patch_records(surface: Surface, patches: Sequence[Patch], *, flat=None, quads=None,
                  decimals: int = 4) -> list[dict]:
    """The JSON-ready records of `patches` (a `patches.Patches` or a sequence of `Patch`).

    flat: `flatten.FlatEdges` of their edges (computed here when None); quads: the
    `unfold.Quads` of the same patches, or None. decimals: rounding of coordinates (mm).
    """
    patches = list(patches)
    if flat is None:
        from .flatten import flatten_edges
        flat = flatten_edges(surface, unique_edges(patches))
    records = []
    for p in patches:
        q = None
        if quads is not None:
            q = quads.by_id(p.id)
            if not getattr(q, "converged", True):
                q = None
        uv_all = [e.uv[::-1] if rev else e.uv for e, rev in p.edges]
        sizes = [len(uv) for uv in uv_all]
        uv_cat = np.concatenate(uv_all)
        xyz_cat = surface.points(uv_cat[:, 0], uv_cat[:, 1])
        xyz_parts = np.split(xyz_cat, np.cumsum(sizes)[:-1])
        edges = []
        for k, ((e, _), xyz) in enumerate(zip(p.edges, xyz_parts)):
            length_2d = None
            if q is not None:
                a, b = int(q.edge_starts[k]), int(q.edge_starts[k + 1])
                pts = np.vstack([q.outline[a:b], q.outline[b % len(q.outline)]])
                length_2d = _num(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum(), 6)
            edges.append({"xyz": _nums(xyz, decimals),
                          "length_3d_mm": _num(flat.length[flat.row(e.id)], 6),
                          "length_2d_mm": length_2d})
        records.append({
            "id": int(p.id), "sides": int(p.sides),
            "area_3d_mm2": _num(p.area_3d_mm2, 6),
            "area_2d_mm2": None if q is None else _num(q.area_2d, 6),
            "edges": edges,
            "corners_2d": None if q is None else _nums(q.corners, decimals),
            "angle_errors_deg": None if q is None else _nums(q.angle_error_deg, 6),
        })
    return records


def write_patches_json(out: TextIO, surface: Surface, patches: Sequence[Patch], *, flat=None,
                       quads=None, decimals: int = 4) -> None:
    """Write the records (see `patch_records`) to a text stream as one JSON array."""
    json.dump(patch_records(surface, patches, flat=flat, quads=quads, decimals=decimals), out,
              separators=(",", ":"), allow_nan=False)
    out.write("\n")


def save_patches_json(path: str | Path, surface: Surface, patches: Sequence[Patch], *, flat=None,
                      quads=None, decimals: int = 4) -> Path:
    """Write `patches.json` atomically; returns the path."""
    path = Path(path)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        write_patches_json(fh, surface, patches, flat=flat, quads=quads, decimals=decimals)
    return path
