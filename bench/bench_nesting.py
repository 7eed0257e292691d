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
from pipeline.toolpath import order_paths, part_paths, travel_length

CASES = [
    # name, parts kwargs, sheet, margin, gap, rotations, budget
    ("40 strips + 10 rects, 12x12in mat", dict(count=40, rectangles=10, seed=11),
     (304.8, 304.8), 6.0, 2.0, [0.0, 90.0, 180.0, 270.0], 20.0),
    ("30 long strips, 600x400 laser bed, free rotation", dict(count=30, rectangles=0, seed=12, length=420.0,
                                                             width=30.0),
     (600.0, 400.0), 5.0, 2.5, None, 20.0),
    ("80 strips + 20 rects, 600x400 laser bed", dict(count=80, rectangles=20, seed=14, length=300.0),
     (600.0, 400.0), 5.0, 2.0, [0.0, 90.0, 180.0, 270.0], 30.0),
    ("24 strips, A4, grain 0/180", dict(count=24, rectangles=4, seed=13, length=200.0, width=20.0),
     (297.0, 210.0), 5.0, 2.0, [0.0, 180.0], 15.0),
]


_SCALE = 1000               # rectpack works in integers: micrometres
_ALGOS = ("MaxRectsBssf", "MaxRectsBaf", "MaxRectsBlsf", "SkylineMwf", "SkylineBl", "GuillotineBssfSas")


def _rects(parts, gap):
    import shapely
    rects = []
    for k, p in enumerate(parts):
        c = np.asarray(shapely.Polygon(p.outline).minimum_rotated_rectangle.exterior.coords)
        a, b = np.linalg.norm(c[1] - c[0]), np.linalg.norm(c[2] - c[1])
        rects.append((int(math.ceil((a + gap) * _SCALE)), int(math.ceil((b + gap) * _SCALE)), k))
    return rects


def _rectpack(rects, bin_w, bin_h, count):
    import rectpack
    results = []
    for name in _ALGOS:
        packer = rectpack.newPacker(mode=rectpack.PackingMode.Offline, bin_algo=rectpack.PackingBin.BFF,
                                    pack_algo=getattr(rectpack, name), rotation=True)
        for w, h, k in rects:
            packer.add_rect(w, h, rid=k)
        packer.add_bin(bin_w, bin_h, count=count)
        packer.pack()
        if len(packer.rect_list()) != len(rects):
            raise RuntimeError("rectpack left parts out")
        results.append(packer)
    return results


_STRIP_SECONDS = 8


def _rect_baseline(parts, sheet, margin, gap):
    """(fewest sheets, shortest strip length mm) over several rectpack heuristics, packing
    minimum rotated rectangles grown by the gap; a bin is the printable area plus one gap."""
    rects = _rects(parts, gap)
    bw = int((sheet[0] - 2 * margin + gap) * _SCALE)
    bh = int((sheet[1] - 2 * margin + gap) * _SCALE)
    sheets = min(len(p) for p in _rectpack(rects, bw, bh, float("inf")))
    strip = min(max(r[3] + r[1] for r in p.rect_list()) for p in _rectpack(rects, 100 * bw, bh, 1))
    return sheets, strip / _SCALE - gap


def _strip_length(parts, height, gap, rotations, seconds):
    """Our engine on one strip as high as the printable area: its length in mm."""
    from pipeline.nesting import _Solver, _item
    items = [_item(str(k), p, rotations) for k, p in enumerate(parts)]
    solver = _Solver(strip_height=height + 2 * gap, gap=gap, seed=0,
                     deadline=time.perf_counter() + seconds + 5, max_evaluations=None, workers=None)
    return solver.solve(items, int(seconds)).width - 2 * gap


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
        base_sheets, base_strip = _rect_baseline(parts, sheet, margin, gap)
        base_s = time.perf_counter() - t0
        sheet_area = sheet[0] * sheet[1]
        util = area / (len(sheets) * sheet_area)
        base_util = area / (base_sheets * sheet_area)
        # a continuous figure beside the sheet count: one strip as high as the printable area
        height = sheet[1] - 2 * margin
        strip = _strip_length(parts, height, gap, rotations, _STRIP_SECONDS)
        strip_util, base_strip_util = area / (strip * height), area / (base_strip * height)
        rows.append(row("nesting", name, ours_s, "rectpack min-rect", base_s,
                        sheets=len(sheets), baseline_sheets=base_sheets,
                        utilisation=round(util, 4), baseline_utilisation=round(base_util, 4),
                        utilisation_ratio=round(util / base_util, 3),
                        lower_bound_sheets=math.ceil(area / ((sheet[0] - 2 * margin) * height)),
                        per_sheet=",".join(f"{s.utilisation:.2f}" for s in sheets),
                        strip_utilisation=round(strip_util, 4),
                        baseline_strip_utilisation=round(base_strip_util, 4),
                        strip_ratio=round(strip_util / base_strip_util, 3)))

        ours_travel = vp_travel = vp2_travel = 0.0
        ours_t = vp_t = 0.0
        n_paths = 0
        for s in sheets:
            paths = [p for pp in s.placed for p in part_paths(pp.placed(), text_strokes=strokes)]
            n_paths += len(paths)
            t0 = time.perf_counter()
            ordered = order_paths(paths)           # the default 2 s limit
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
