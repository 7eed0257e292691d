"""Nesting and cut order against baselines, in the same process.

Nesting: our spyrrow-based `nest` against rectangle packing (rectpack, best of several
MaxRects/Skyline/Guillotine heuristics, 90-degree turns allowed) of each part's minimum rotated
rectangle grown by the gap, on the same sheets. A rectangle that fits no sheet at 0 or 90
degrees (a strip longer than the sheet, that only fits on the diagonal) gets a sheet of its
own in the baseline. Utilisation = part area / (sheets x sheet area); the goal is at least
1.2x the rectangle baseline's.

Cut order: travel (tool up, mm) of our `order_paths` (inner features before outlines) against
vpype's `linesort` (greedy, and with --two-opt) on the same paths of the same sheets, both
measured from the origin. vpype has no precedence rule (its order may free a part before its
labels are drawn) and cannot re-enter closed contours; the goal is travel no longer than its.

Parts: synthetic curved strips and rectangles (`pipeline.nesting.synthetic_parts`), and the
real strips of the hood and the ellipsoid jobs (configs/hood.yaml, configs/ellipsoid.yaml),
built by the chain's stages up to strips (cached in out/bench_cache/, keyed by the sources of
pipeline/ and configs/) and nested with the job's own sheet, margin, gap, clearance, rotations
and time budget.
"""
from __future__ import annotations

import hashlib
import math
import pickle
import time
from pathlib import Path

import numpy as np

from bench.common import row
from pipeline.nesting import nest, split_to_fit, synthetic_parts
from pipeline.toolpath import TOL, order_paths, part_paths, travel_length

ROOT = Path(__file__).resolve().parent.parent
CACHE = ROOT / "out" / "bench_cache"
REAL_JOBS = ("hood", "ellipsoid")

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


def _fits_bin(w: int, h: int, bw: int, bh: int) -> bool:
    return (w <= bw and h <= bh) or (h <= bw and w <= bh)


def _rect_baseline(parts, sheet, margin, gap):
    """(fewest sheets, shortest strip length mm or None) over several rectpack heuristics,
    packing minimum rotated rectangles grown by the gap; a bin is the printable area plus one
    gap. Rectangles that fit no bin at 0 or 90 degrees get a sheet each (and no strip)."""
    rects = _rects(parts, gap)
    bw = int((sheet[0] - 2 * margin + gap) * _SCALE)
    bh = int((sheet[1] - 2 * margin + gap) * _SCALE)
    fit = [r for r in rects if _fits_bin(r[0], r[1], bw, bh)]
    alone = len(rects) - len(fit)
    sheets = alone + (min(len(p) for p in _rectpack(fit, bw, bh, float("inf"))) if fit else 0)
    strip = None
    if not alone:
        strip = min(max(r[3] + r[1] for r in p.rect_list()) for p in _rectpack(rects, 100 * bw, bh, 1))
        strip = strip / _SCALE - gap
    return sheets, strip


def _strip_length(parts, width, height, gap, rotations, seconds):
    """Our engine on one strip as high as the printable area (the sheet's own rotations and
    shapes): its length in mm."""
    from pipeline.nesting import _SHAPE_TOL_MM, _item, _sheet_rotations, _Solver
    items = [_item(str(k), p, _sheet_rotations(p, width, height, rotations), _SHAPE_TOL_MM)
             for k, p in enumerate(parts)]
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


# ------------------------------------------------------------------ real strips

def _sources_key() -> str:
    """Hash of everything the strips of a job depend on: pipeline/ sources and configs/."""
    h = hashlib.sha1()
    for folder, pattern in (("pipeline", "**/*.py"), ("configs", "**/*")):
        for f in sorted((ROOT / folder).glob(pattern)):
            if f.is_file():
                h.update(str(f.relative_to(ROOT)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _build_real(name: str) -> dict:
    """The job's parts, as `fabricate` makes them (stages up to strips, no digital twin), and
    its nesting settings, as `pipeline.stages.nesting_step` resolves them."""
    from machines.profiles import load_profile
    from pipeline.config import load_config
    from pipeline.flatten import flatten_edges
    from pipeline.patches import build_patches
    from pipeline.strips import strips_stage
    from pipeline.surfaces import surface_stage
    from pipeline.tracing import build_net
    from pipeline.unfold import unfold

    cfg, _ = load_config(f"{name}.yaml")
    surface = surface_stage(cfg).surface
    patches = build_patches(surface, build_net(surface, cfg.net))
    flat = flatten_edges(surface, patches.unique_edges())
    quads = unfold(patches.patches, flat, max_iterations=cfg.unfold.max_iterations,
                   tolerance=cfg.unfold.tolerance, on_failure="report")
    strips = strips_stage(surface, patches, quads, mode=cfg.strips.mode, material=cfg.material,
                          visible=cfg.strips.visible, flat=flat, reconstruction=False)
    profile = load_profile(cfg.machine)
    sheet = (profile.bed.width_mm, profile.bed.height_mm) if cfg.nesting.sheet == "auto" else cfg.nesting.sheet
    return dict(parts=list(strips.parts), sheet=tuple(float(v) for v in sheet),
                margin=max(cfg.nesting.margin_mm, profile.bed.margin_mm), gap=cfg.nesting.gap_mm,
                rotations=strips.material.allowed_rotations_deg, budget=cfg.nesting.time_budget_s,
                clearance=max(profile.kerf_mm, profile.blade_offset_mm), seed=cfg.nesting.seed)


def real_job(name: str) -> dict:
    """`_build_real(name)`, from out/bench_cache/<name>-<sources key>.pkl when it is there."""
    path = CACHE / f"{name}-{_sources_key()}.pkl"
    if path.exists():
        with path.open("rb") as fh:
            return pickle.load(fh)
    job = _build_real(name)
    CACHE.mkdir(parents=True, exist_ok=True)
    for old in CACHE.glob(f"{name}-*.pkl"):
        old.unlink()
    tmp = path.with_suffix(".tmp")
    with tmp.open("wb") as fh:
        pickle.dump(job, fh)
    tmp.replace(path)
    return job


# ------------------------------------------------------------------ rows

def _jobs():
    for name, kw, sheet, margin, gap, rotations, budget in CASES:
        yield name, dict(parts=synthetic_parts(**kw), sheet=sheet, margin=margin, gap=gap,
                         rotations=rotations, budget=budget, clearance=0.0, seed=0)
    for name in REAL_JOBS:
        job = real_job(name)
        yield f"{name} strips (real, {len(job['parts'])} parts)", job


def run() -> list[dict]:
    rows = []
    strokes = _label_strokes()
    for name, job in _jobs():
        parts, sheet, margin, gap, rotations = (job[k] for k in ("parts", "sheet", "margin", "gap", "rotations"))
        t0 = time.perf_counter()
        sheets = nest(parts, sheet_size=sheet, margin_mm=margin, gap_mm=gap, clearance_mm=job["clearance"],
                      allowed_rotations_deg=rotations, time_budget_s=job["budget"], seed=job["seed"],
                      strict=True)
        ours_s = time.perf_counter() - t0
        # the gap nest() keeps: the machine's clearance plus a margin when that is wider
        used_gap = max(gap, job["clearance"] + TOL.gap_margin_mm) if job["clearance"] > 0 else gap
        width, height = sheet[0] - 2 * margin, sheet[1] - 2 * margin
        pieces = [q for p in parts for q in split_to_fit(p, width, height, rotations)]
        area = sum(p.area for p in pieces)
        t0 = time.perf_counter()
        base_sheets, base_strip = _rect_baseline(pieces, sheet, margin, used_gap)
        base_s = time.perf_counter() - t0
        sheet_area = sheet[0] * sheet[1]
        util = area / (len(sheets) * sheet_area)
        base_util = area / (base_sheets * sheet_area)
        # a continuous figure beside the sheet count: one strip as high as the printable area
        strip = _strip_length(pieces, width, height, used_gap, rotations, _STRIP_SECONDS)
        strip_util = area / (strip * height)
        base_strip_util = None if base_strip is None else area / (base_strip * height)
        rows.append(row("nesting", name, ours_s, "rectpack min-rect", base_s,
                        sheets=len(sheets), baseline_sheets=base_sheets,
                        utilisation=round(util, 4), baseline_utilisation=round(base_util, 4),
                        utilisation_ratio=round(util / base_util, 3),
                        lower_bound_sheets=math.ceil(area / (width * height)),
                        per_sheet=",".join(f"{s.utilisation:.2f}" for s in sheets),
                        strip_sheets=round(strip / (width + 2 * used_gap), 3),
                        strip_utilisation=round(strip_util, 4),
                        baseline_strip_utilisation=None if base_strip_util is None else round(base_strip_util, 4),
                        strip_ratio=None if base_strip_util is None else round(strip_util / base_strip_util, 3)))

        ours_travel = vp_travel = vp2_travel = 0.0
        ours_t = vp_t = 0.0
        n_paths = 0
        for s in sheets:
            paths = [p for pp in s.placed for p in part_paths(pp.placed(), text_strokes=strokes)]
            n_paths += len(paths)
            t0 = time.perf_counter()
            ordered = order_paths(paths)           # the default time cap (in proportion to the paths)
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
    import sys
    for r in run():
        print(r)
        sys.stdout.flush()
