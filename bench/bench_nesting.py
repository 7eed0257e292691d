"""Nesting and cut order against baselines, in the same process.

Nesting: our spyrrow-based `nest` against rectangle packing (rectpack, best of several
MaxRects/Skyline/Guillotine heuristics, 90-degree turns allowed) of each part's minimum rotated
rectangle grown by the gap, on the same sheets. Utilisation = part area / (sheets x sheet
area); the goal is at least 1.2x the rectangle baseline's.

Cut order: travel (tool up, mm) of our `order_paths` (inner features before outlines, nearest
neighbour + 2-opt + or-opt) against vpype's `linesort` (greedy, and with --two-opt) on the same
paths of the same sheets, both measured from the origin. vpype has no precedence rule and
cannot re-enter closed contours; the goal is travel no longer than vpype's.

Parts are synthetic curved strips and rectangles (`pipeline.nesting.synthetic_parts`) until
the strips stage exists.
"""
from __future__ import annotations

import math
import time

import numpy as np

from bench.common import row
from pipeline.nesting import nest, synthetic_parts
from pipeline.toolpath import TOL, order_paths, part_paths, travel_length

CASES = [
    # name, parts kwargs, sheet, margin, gap, rotations, budget
    ("40 strips + 10 rects, 12x12in mat", dict(count=40, rectangles=10, seed=11),
     (304.8, 304.8), 6.0, 2.0, [0.0, 90.0, 180.0, 270.0], 20.0),
    ("30 long strips, 600x400 laser bed, free rotation", dict(count=30, rectangles=0, seed=12, length=420.0,
                                                             width=30.0),
     (600.0, 400.0), 5.0, 2.5, None, 20.0),
    ("24 strips, A4, grain 0/180", dict(count=24, rectangles=4, seed=13, length=200.0, width=20.0),
     (297.0, 210.0), 5.0, 2.0, [0.0, 180.0], 15.0),
]


def _rect_baseline(parts, sheet, margin, gap):
    """Fewest bins over several rectpack heuristics; minimum rotated rectangles + gap."""
    import rectpack
    import shapely

    scale = 1000
    rects = []
    for k, p in enumerate(parts):
        c = np.asarray(shapely.Polygon(p.outline).minimum_rotated_rectangle.exterior.coords)
        a, b = np.linalg.norm(c[1] - c[0]), np.linalg.norm(c[2] - c[1])
        rects.append((int(math.ceil((a + gap) * scale)), int(math.ceil((b + gap) * scale)), k))
    # a bin is the printable area plus one gap (each rectangle carries one gap)
    bw = int((sheet[0] - 2 * margin + gap) * scale)
    bh = int((sheet[1] - 2 * margin + gap) * scale)
    best = None
    for algo in (rectpack.MaxRectsBssf, rectpack.MaxRectsBaf, rectpack.MaxRectsBlsf,
                 rectpack.SkylineMwf, rectpack.SkylineBl, rectpack.GuillotineBssfSas):
        packer = rectpack.newPacker(mode=rectpack.PackingMode.Offline, bin_algo=rectpack.PackingBin.BFF,
                                    pack_algo=algo, rotation=True)
        for w, h, k in rects:
            packer.add_rect(w, h, rid=k)
        packer.add_bin(bw, bh, count=float("inf"))
        packer.pack()
        if len(packer.rect_list()) != len(rects):
            raise RuntimeError("rectpack left parts out")
        if best is None or len(packer) < best:
            best = len(packer)
    return best


def _vpype_travel(paths, two_opt: bool) -> float:
    import vpype as vp
    import vpype_cli

    lc = vp.LineCollection()
    for p in paths:
        d = p.drawn()
        lc.append(d[:, 0] + 1j * d[:, 1])
    doc = vp.Document()
    doc.add(lc, 1)
    out = vpype_cli.execute("linesort --two-opt" if two_opt else "linesort", doc)
    lines = list(next(iter(out.layers.values())))
    return float(abs(lines[0][0]) + sum(abs(b[0] - a[-1]) for a, b in zip(lines[:-1], lines[1:])))


def _label_strokes():
    from machines.font import label_strokes   # the bench may use both sides
    return label_strokes


def run() -> list[dict]:
    rows = []
    strokes = _label_strokes()
    for name, kw, sheet, margin, gap, rotations, budget in CASES:
        parts = synthetic_parts(**kw)
        area = sum(p.area for p in parts)
        t0 = time.perf_counter()
        sheets = nest(parts, sheet_size=sheet, margin_mm=margin, gap_mm=gap,
                      allowed_rotations_deg=rotations, time_budget_s=budget, seed=0, strict=True)
        ours_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        base_sheets = _rect_baseline(parts, sheet, margin, gap)
        base_s = time.perf_counter() - t0
        sheet_area = sheet[0] * sheet[1]
        util = area / (len(sheets) * sheet_area)
        base_util = area / (base_sheets * sheet_area)
        rows.append(row("nesting", name, ours_s, "rectpack min-rect", base_s,
                        sheets=len(sheets), baseline_sheets=base_sheets,
                        utilisation=round(util, 4), baseline_utilisation=round(base_util, 4),
                        utilisation_ratio=round(util / base_util, 3),
                        lower_bound_sheets=math.ceil(area / ((sheet[0] - 2 * margin) * (sheet[1] - 2 * margin))),
                        per_sheet=",".join(f"{s.utilisation:.2f}" for s in sheets)))

        ours_travel = vp_travel = vp2_travel = 0.0
        ours_t = vp_t = 0.0
        n_paths = 0
        for s in sheets:
            paths = [p for pp in s.placed for p in part_paths(pp.placed(), text_strokes=strokes)]
            n_paths += len(paths)
            t0 = time.perf_counter()
            ordered = order_paths(paths, time_limit_s=5.0)
            ours_t += time.perf_counter() - t0
            ours_travel += travel_length(ordered)
            t0 = time.perf_counter()
            vp_travel += _vpype_travel(paths, two_opt=False)
            vp_t += time.perf_counter() - t0
            vp2_travel += _vpype_travel(paths, two_opt=True)
        rows.append(row("cut order", name, ours_t, "vpype linesort", vp_t,
                        paths=n_paths, travel_mm=round(ours_travel, 1),
                        baseline_travel_mm=round(vp_travel, 1),
                        vpype_two_opt_travel_mm=round(vp2_travel, 1),
                        travel_ratio=round(ours_travel / vp_travel, 3),
                        travel_ratio_two_opt=round(ours_travel / vp2_travel, 3)))
    return rows


if __name__ == "__main__":
    for r in run():
        print(r)
