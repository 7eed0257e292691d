"""Strips stage on the ring Dupin cyclide a=100, b=95, mu=60 (16 x 14 iso-parameter net, 224
principal patches) and its digital twin, against a baseline in the same process:

baseline: the straightforward search for where to cut the closed strips: for every ring and
every cut, the quads are chained by the same Procrustes motions and every pair of quads is
tested with shapely (intersection area), no spatial index and no reuse between cuts.
Ours (as `build_strips` does it): one unrolled layout per ring, candidate pairs from an STRtree
once, and the overlaps reduced to a `reach` array so that every cut is evaluated in O(n). Both
find the same 30 pieces. Also timed: the whole build (outlines, bands, joints) and the stage
with parts and the digital twin.

Units: mm, seconds; E_D in % of the bounding-box diagonal.
"""
from __future__ import annotations

import numpy as np

from bench.common import median_seconds, row
from pipeline.flatten import flatten_edges
from pipeline.geometry.analytic import DupinCyclide
from pipeline.patch_types import iso_grid_patches, unique_edges
from pipeline.strips import (TOL, Motion, _c, _Layout, build_strips, edge_points, find_rows, procrustes,
                             strips_stage)
from pipeline.unfold import unfold

MODEL = "dupin_cyclide_16x14"


def _model():
    surface = DupinCyclide(100.0, 95.0, 60.0)
    us = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    vs = np.linspace(0, 2 * np.pi, 14, endpoint=False)
    patches = iso_grid_patches(surface, us, vs, samples=33, kinds=("min", "max"))
    flat = flatten_edges(surface, unique_edges(patches))
    return surface, patches, flat, unfold(patches, flat)


def _baseline_cuts(patches, quads, flat):
    """Every cut of every ring: chain the quads, test all pairs with shapely."""
    import shapely
    qs = list(quads.quads)
    lengths = {int(e): float(L) for e, L in zip(flat.ids, flat.length)}
    pieces = 0
    for fam in ("max", "min"):
        for r in find_rows(patches, fam, quads=qs, lengths=lengths):
            n = len(r.patches)
            rel = []
            for lk in r.links:
                dst = np.concatenate([_c(edge_points(qs[lk.a], k)) for k in lk.occ_a])
                src = np.concatenate([_c(edge_points(qs[lk.b], k))[::-1] for k in lk.occ_b])
                rel.append(procrustes(src, dst))
            best = None
            for c in range(n):
                m, polys = Motion(), []
                for j in range(n):
                    p = (c + 1 + j) % n
                    polys.append(shapely.Polygon(m.points(qs[r.patches[p]].outline)))
                    m = rel[p % len(rel)].then(m)
                clash = sum(polys[i].intersection(polys[j]).area > 1e-4
                            for i in range(n) for j in range(i + 2, n))
                best = clash if best is None else min(best, clash)
            pieces += 1 + (best > 0)
    return pieces


def _our_cuts(patches, quads, flat):
    """The same search as `build_strips` makes it: one layout per ring, every cut in O(n)."""
    qs = list(quads.quads)
    lengths = {int(e): float(L) for e, L in zip(flat.ids, flat.length)}
    pieces = 0
    for fam in ("max", "min"):
        for r in find_rows(patches, fam, quads=qs, lengths=lengths):
            layout = _Layout(r, qs, 0.0, TOL)
            n = len(r.patches)
            pieces += min(len(layout.split(c + 1, n)) for c in range(n))
    return pieces


def run() -> list[dict]:
    surface, patches, flat, quads = _model()
    assert _our_cuts(patches, quads, flat) == _baseline_cuts(patches, quads, flat) == 30
    ours = median_seconds(lambda: _our_cuts(patches, quads, flat), repeat=3)
    base = median_seconds(lambda: _baseline_cuts(patches, quads, flat), repeat=3)
    whole = median_seconds(lambda: [build_strips(patches, quads, flat, f, surface=surface) for f in ("max", "min")],
                           repeat=3)
    fams = [build_strips(patches, quads, flat, f, surface=surface) for f in ("max", "min")]
    rows = [row("strips: cut search", MODEL, ours, "all-pairs shapely per cut", base),
            row("strips: build", MODEL, whole, strips_max=len(fams[0].strips), strips_min=len(fams[1].strips),
                pieces=sum(len(f.pieces) for f in fams))]
    result = {}

    def stage():
        result["r"] = strips_stage(surface, patches, quads, mode="woven", material="paper", flat=flat)

    seconds = median_seconds(stage, repeat=1, warmup=0)
    rec = result["r"].reconstruction
    rows.append(row("strips+twin", MODEL, seconds, e_d_ave_pct=rec.e_d_ave_pct, e_d_max_pct=rec.e_d_max_pct,
                    corner_rms_mm=rec.corner_rms_mm, points=len(rec.points), parts=len(result["r"].parts)))
    return rows
