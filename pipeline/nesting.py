"""Nesting: place parts true-shape on as few sheets as possible, then as densely as possible.

Units: mm; sheet frame with origin at the sheet's bottom-left corner, x right, y up; angles in
degrees, counter-clockwise (see `pipeline.toolpath`). Parts must lie inside the printable area
(the sheet less `margin_mm` on every side) and keep `gap_mm` from each other.

The engine is spyrrow (sparrow on jagua-rs), a strip packer for irregular, concave shapes with
a minimum separation, allowed orientations (free rotation for parts that fit the sheet at any
angle, else the 1-degree steps at which they do), a time budget and a seed. It packs a strip
of fixed height and minimises its length; a set of parts fits one sheet when its strip is no
longer than the sheet. Sheets come from a search on their count (`_pack`):
  1. all parts are packed in one strip as high as the printable area (25% of the budget);
     cut into sheet-long windows it is a first valid layout, and its length an estimate of
     the count;
  2. at a count k the strip's parts are cut into k slices of equal area along it (or dealt
     by area when that overflows less), each packed quickly on its own sheet (calls run in
     parallel threads); parts that stick out go into free room of another sheet, or to the
     emptiest sheet whose packing takes them, or last to new sheets;
  3. one more sheet after a failure; the emptiest sheet emptied onto the others; one sheet
     fewer while a layout on fewer sheets is plausible (`_SHEET_FILL_MIN`) and time is left.
spyrrow sees each outline grown by up to 0.5 mm and simplified (a tenth of the vertices: its
set-up time grows with them); the gaps between the true outlines are then at least the gap.
spyrrow keeps the separation from the strip's edges too, so the strip is the printable area
grown by the gap on each side. spyrrow ignores holes: no part is nested inside another.
Every layout is checked with shapely (`validate_sheets`): containment, no overlap, the gap.

A part that fits on no sheet in any allowed rotation is split, if it carries
meta["split_candidates"] (straight (2, 2) segments across it, the strip's quad edges), at the
candidate nearest its middle, recursively; the pieces are named S3a, S3b, ... along the
strip, and each seam gets matching tick marks (score layer) on both pieces: one tick at the
first seam, two at the second, and so on. Without candidates it is a NestingError naming it.
"""
from __future__ import annotations

import math
import string
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .errors import GeometryError
from .toolpath import TOL, Label, Part, PlacedPart, Sheet, rotate_translate

_STRIP_SHARE = 0.25          # of the time budget, for the first strip of all parts
# How much of a sheet's length the parts of a layout fill of a strip packed without sheet
# boundaries: the boundaries cost part of a part's length each. Measured on the hood's strips
# (about 250 mm long, a 292.8 mm mat): a strip 2.75 sheets long still took 4 sheets after a
# minute of search. _SHEET_FILL sets the first count tried, _SHEET_FILL_MIN the fewest worth trying.
_SHEET_FILL = 0.93
_SHEET_FILL_MIN = 0.97
_TRIES = 2                   # attempts at one sheet count before it is given up
_QUICK_EVALUATIONS = 30_000  # spyrrow evaluations of a quick packing (0.1-0.4 s for a sheet's parts)
_SHAPE_TOL_MM = 0.25         # outlines given to spyrrow: grown and simplified within this
# approximate advance of our single-stroke font per character, in capital heights (the font
# itself lives in machines/, which pipeline/ does not import)
_LABEL_ADVANCE = 0.95
_TICK_LEN_MM = 3.0
_TICK_PITCH_MM = 1.5


class NestingError(GeometryError):
    """Parts that cannot be nested; `part_id` names the part when one is at fault."""

    def __init__(self, message: str, part_id: str | None = None):
        super().__init__(message)
        self.part_id = part_id


# ------------------------------------------------------------------ fitting and splitting

def _angles(rotations: Sequence[float] | None, outline: np.ndarray) -> np.ndarray:
    if rotations is not None:
        return np.asarray(list(rotations) or [0.0], dtype=float)
    import shapely
    rect = np.asarray(shapely.Polygon(outline).minimum_rotated_rectangle.exterior.coords)
    edge = rect[1] - rect[0]
    base = math.degrees(math.atan2(edge[1], edge[0]))
    sweep = np.arange(0.0, 180.0, 0.5)
    return np.concatenate([[-base, 90.0 - base], sweep])


def fitting_rotation(outline: np.ndarray, width: float, height: float,
                     rotations: Sequence[float] | None) -> float | None:
    """An allowed rotation (degrees) at which `outline` fits in width x height, or None.
    rotations None: any angle (checked every 0.5 degree and at the minimum rectangle)."""
    for a in _angles(rotations, outline):
        pts = rotate_translate(outline, float(a), 0.0, 0.0)
        w, h = np.ptp(pts, axis=0)
        if w <= width + TOL.layout_mm and h <= height + TOL.layout_mm:
            return float(a)
    return None


def _long_axis(outline: np.ndarray) -> np.ndarray:
    import shapely
    rect = np.asarray(shapely.Polygon(outline).minimum_rotated_rectangle.exterior.coords)
    e1, e2 = rect[1] - rect[0], rect[2] - rect[1]
    e = e1 if np.linalg.norm(e1) >= np.linalg.norm(e2) else e2
    return e / np.linalg.norm(e)


def _split_once(part: Part, seg: np.ndarray):
    """Split `part` along the straight segment `seg` ((2, 2) mm); None unless exactly two
    polygons result."""
    import shapely
    from shapely.ops import split

    a, b = np.asarray(seg, dtype=float)
    d = b - a
    length = float(np.linalg.norm(d))
    if length <= TOL.point_mm:
        return None
    ext = d / length * (0.02 * length + 1e-3)
    cutter = shapely.LineString([a - ext, b + ext])
    poly = part.polygon()
    pieces = [g for g in split(poly, cutter).geoms if g.geom_type == "Polygon" and g.area > TOL.overlap_mm2]
    if len(pieces) != 2:
        return None
    return pieces


def _piece_part(part: Part, piece, others_segments: list[np.ndarray]) -> Part:
    """The features of `part` that fall inside the shapely polygon `piece`."""
    import shapely
    shell = np.asarray(piece.exterior.coords)
    holes = tuple(np.asarray(r.coords) for r in piece.interiors)
    inner = piece.buffer(-1e-4)

    def clip(lines) -> list[np.ndarray]:
        kept = []
        for s in lines:
            clipped = inner.intersection(shapely.LineString(s))
            for g in getattr(clipped, "geoms", [clipped]):
                if g.geom_type == "LineString" and g.length > 1e-3:
                    kept.append(np.asarray(g.coords))
        return kept

    labels = tuple(lb for lb in part.labels if piece.contains(shapely.Point(lb.x, lb.y)))
    cands = [s for s in others_segments
             if inner.contains(shapely.Point(*np.mean(np.asarray(s, float), axis=0)))]
    meta = {k: v for k, v in part.meta.items() if k != "split_candidates"}
    meta["split_candidates"] = cands
    if "marks" in meta:
        meta["marks"] = clip(meta["marks"])
    return Part(part.id, shell, holes, tuple(clip(part.score)), labels, meta)


def split_to_fit(part: Part, width: float, height: float,
                 rotations: Sequence[float] | None) -> list[Part]:
    """`part` itself if it fits in width x height in an allowed rotation, else its pieces split
    at quad edges (meta["split_candidates"]), nearest the middle first, recursively; pieces
    named <id>a, <id>b, ... in order along the strip, with matching tick marks at each seam.
    Raises NestingError naming the part when it cannot be made to fit."""
    if fitting_rotation(part.outline, width, height, rotations) is not None:
        return [part]
    w, h = np.ptp(part.outline, axis=0)
    rot_txt = "any rotation" if rotations is None else f"rotations {list(rotations)}"
    if not part.meta.get("split_candidates"):
        raise NestingError(f"part {part.id} ({w:.1f} x {h:.1f} mm) fits on no sheet with a printable "
                           f"area of {width:.1f} x {height:.1f} mm in {rot_txt}, and it has no split "
                           "candidates (quad edges)", part.id)
    axis = _long_axis(part.outline)
    todo = [part]
    done: list[Part] = []
    seams: list[np.ndarray] = []
    for _ in range(10_000):
        if not todo:
            break
        piece = todo.pop()
        if fitting_rotation(piece.outline, width, height, rotations) is not None:
            done.append(piece)
            continue
        cands = [np.asarray(s, float) for s in piece.meta.get("split_candidates", [])]
        t = piece.outline @ axis
        middle = 0.5 * (t.min() + t.max())
        best = None
        for k in np.argsort([abs(np.mean(c, axis=0) @ axis - middle) for c in cands]):
            halves = _split_once(piece, cands[k])
            if halves is not None:
                best = (int(k), halves)
                break
        if best is None:
            pw, ph = np.ptp(piece.outline, axis=0)
            raise NestingError(f"part {part.id}: a piece of {pw:.1f} x {ph:.1f} mm still fits on no "
                               f"sheet with a printable area of {width:.1f} x {height:.1f} mm in "
                               f"{rot_txt}, and no quad edge left splits it", part.id)
        k, halves = best
        rest = [c for i, c in enumerate(cands) if i != k]
        seams.append(cands[k])
        todo.extend(_piece_part(piece, hv, rest) for hv in halves)
    return _name_pieces(part, done, seams, axis)


def _suffix(i: int) -> str:
    letters = string.ascii_lowercase
    return letters[i] if i < 26 else _suffix(i // 26 - 1) + letters[i % 26]


def _name_pieces(part: Part, pieces: list[Part], seams: list[np.ndarray], axis: np.ndarray) -> list[Part]:
    import shapely
    order = sorted(pieces, key=lambda p: float(shapely.Polygon(p.outline).centroid.coords[0] @ axis))
    polys = [shapely.Polygon(p.outline, p.holes) for p in order]
    seam_order = sorted(range(len(seams)), key=lambda i: float(np.mean(seams[i], axis=0) @ axis))
    marks: list[list[np.ndarray]] = [[] for _ in order]
    for number, si in enumerate(seam_order, start=1):
        seg = seams[si]
        mid = np.mean(seg, axis=0)
        for j, poly in enumerate(polys):
            if poly.exterior.distance(shapely.Point(*mid)) < 1e-4:
                marks[j].extend(_ticks(seg, number, poly))
    base_label = next((lb for lb in part.labels if lb.text == part.id), None)
    out = []
    for i, (p, poly, mk) in enumerate(zip(order, polys, marks)):
        new_id = f"{part.id}{_suffix(i)}"
        labels = [Label(new_id, lb.x, lb.y, lb.height_mm, lb.angle_deg) if lb.text == part.id else lb
                  for lb in p.labels]
        lines = [shapely.LineString(s) for s in list(p.score) + mk]
        avoid = shapely.MultiLineString(lines) if lines else None
        labels = [lb if _label_fits(lb, poly) else _replace_label(lb, poly, axis, avoid)
                  for lb in labels]
        labels = [lb for lb in labels if lb is not None]
        if not any(lb.text == new_id for lb in labels):
            h = base_label.height_mm if base_label else 3.0
            lb = _replace_label(Label(new_id, 0.0, 0.0, h, 0.0), poly, axis, avoid)
            if lb is not None:
                labels.append(lb)
        meta = dict(p.meta)
        meta["split_from"] = part.id
        meta["marks"] = list(meta.get("marks", [])) + mk
        meta.pop("split_candidates", None)
        out.append(Part(new_id, p.outline, p.holes, p.score, tuple(labels), meta))
    return out


def _ticks(seg: np.ndarray, count: int, poly) -> list[np.ndarray]:
    """`count` short marks perpendicular to the seam, inside `poly`, near the seam's middle."""
    import shapely
    a, b = seg
    t = (b - a) / np.linalg.norm(b - a)
    n = np.array([-t[1], t[0]])
    mid = 0.5 * (a + b)
    if not poly.contains(shapely.Point(*(mid + n * 0.5))):
        n = -n
    seam_len = float(np.linalg.norm(b - a))
    pitch = min(_TICK_PITCH_MM, 0.6 * seam_len / max(count, 1))
    length = min(_TICK_LEN_MM, 0.3 * seam_len)
    out = []
    for j in range(count):
        c = mid + t * (j - (count - 1) / 2.0) * pitch
        out.append(np.array([c + n * 0.5, c + n * (0.5 + length)]))
    return out


def _label_rect(lb: Label) -> np.ndarray:
    w = _LABEL_ADVANCE * lb.height_mm * len(lb.text)
    h = lb.height_mm * 1.4
    box = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    return rotate_translate(box, lb.angle_deg, lb.x, lb.y)


def _label_fits(lb: Label, poly, avoid=None) -> bool:
    import shapely
    rect = shapely.Polygon(_label_rect(lb))
    if not poly.buffer(-0.5).contains(rect):
        return False
    return avoid is None or not rect.intersects(avoid)


def _label_spots(poly, axis: np.ndarray) -> list[np.ndarray]:
    """Candidate label centres: the middles of cross-sections of the piece, from its middle
    outwards, then its centroid and its pole of inaccessibility."""
    import shapely
    from shapely.ops import polylabel
    pts = np.asarray(poly.exterior.coords)
    t = pts @ axis
    normal = np.array([-axis[1], axis[0]])
    u = pts @ normal
    spots = []
    for f in (0.5, 0.42, 0.58, 0.34, 0.66, 0.26, 0.74, 0.18, 0.82):
        tt = t.min() + f * (t.max() - t.min())
        a = axis * tt + normal * (u.min() - 1.0)
        b = axis * tt + normal * (u.max() + 1.0)
        cut = poly.intersection(shapely.LineString([a, b]))
        for g in getattr(cut, "geoms", [cut]):
            if g.geom_type == "LineString" and g.length > 0:
                spots.append(np.asarray(g.interpolate(0.5, normalized=True).coords[0]))
    spots.append(np.asarray(poly.centroid.coords[0]))
    spots.append(np.asarray(polylabel(poly, tolerance=0.05).coords[0]))
    return spots


def _replace_label(lb: Label, poly, axis: np.ndarray, avoid=None) -> Label | None:
    """`lb` moved to a spot of the piece where it fits clear of `avoid` (score lines and
    marks), along the piece's long axis, shrunk down to 0.8 mm if it must; None if nowhere."""
    axis = _long_axis(np.asarray(poly.exterior.coords)[:-1])
    angle = math.degrees(math.atan2(axis[1], axis[0]))
    if angle > 90.0 or angle <= -90.0:
        angle -= math.copysign(180.0, angle)
    spots = _label_spots(poly, axis)
    h = lb.height_mm
    while h >= 0.8:
        for c in spots:
            cand = Label(lb.text, float(c[0]), float(c[1]), h, angle)
            if _label_fits(cand, poly, avoid):
                return cand
        h *= 0.8
    return None


# ------------------------------------------------------------------ packing with spyrrow

@dataclass(frozen=True)
class _Item:
    key: str
    part: Part
    shape: list[tuple[float, float]]      # outline about `centre`, grown and simplified (spyrrow's)
    centre: np.ndarray
    area: float
    rotations: tuple[float, ...] | None


def _nest_outline(outline: np.ndarray, tol: float) -> np.ndarray:
    """(m, 2) polygon containing `outline` ((n, 2) mm), grown by at most about 2 tol and
    simplified within tol: a real strip has hundreds of vertices and spyrrow's set-up time grows
    with them (a 24-strip hood: 2.3 s for 438 vertices a part, 0.7 s for 50), while the gap it
    keeps between the grown shapes only widens by up to 2 tol. The original when nothing
    simpler contains it."""
    import shapely
    poly = shapely.Polygon(outline)
    if tol <= 0 or len(outline) <= 16 or not poly.is_valid:
        return np.asarray(outline, dtype=float)
    for grow in (tol, 2 * tol):
        s = poly.buffer(grow, join_style="mitre").simplify(tol)
        if s.geom_type == "Polygon" and s.is_valid and s.contains(poly):
            pts = np.asarray(s.exterior.coords)[:-1]
            if len(pts) < len(outline):
                return pts
    return np.asarray(outline, dtype=float)


def _item(key: str, part: Part, rotations: Sequence[float] | None, tol: float = 0.0) -> _Item:
    centre = part.outline.mean(axis=0)
    shape = [(float(x), float(y)) for x, y in _nest_outline(part.outline, tol) - centre]
    rot = None if rotations is None else tuple(float(r) for r in (rotations or [0.0]))
    return _Item(key, part, shape, centre, float(abs(part.area)), rot)


def _sheet_rotations(part: Part, width: float, height: float,
                     rotations: Sequence[float] | None) -> tuple[float, ...] | None:
    """The allowed rotations at which `part` fits on a sheet: spyrrow only knows the strip's
    height, so a turn that fits the height but not the sheet's length must be ruled out.
    None (free) stays None when the part fits at every angle."""
    if rotations is None:
        import shapely
        hull = np.asarray(shapely.Polygon(part.outline).convex_hull.exterior.coords)
        diameter = float(np.max(np.linalg.norm(hull[:, None, :] - hull[None, :, :], axis=2)))
        if diameter <= min(width, height) + TOL.layout_mm:
            return None
        candidates = np.arange(0.0, 360.0, 1.0)
    else:
        candidates = np.asarray(list(rotations) or [0.0], dtype=float)
    ok = []
    for a in candidates:
        w, h = np.ptp(rotate_translate(part.outline, float(a), 0.0, 0.0), axis=0)
        if w <= width + TOL.layout_mm and h <= height + TOL.layout_mm:
            ok.append(float(a))
    if not ok:       # a diagonal fit between the 1-degree steps: the checked angle itself
        ok = [fitting_rotation(part.outline, width, height, rotations)]
    return tuple(ok)


@dataclass
class _Layout:
    items: list[_Item]
    poses: dict[str, tuple[float, float, float]]   # key -> (rotation, tx, ty) in spyrrow frame
    width: float

    @property
    def area(self) -> float:
        return sum(it.area for it in self.items)


class _Solver:
    """spyrrow calls on a shared deadline. Calls given together run in parallel threads
    (spyrrow releases the GIL), each with its own seed drawn in a fixed order, so a run with
    `max_evaluations` repeats whatever the threads' timing."""

    def __init__(self, *, strip_height: float, gap: float, seed: int, deadline: float,
                 max_evaluations: int | None, workers: int | None):
        import os
        self.strip_height = strip_height
        self.gap = gap
        self.seed = seed
        self.deadline = deadline
        self.max_evaluations = max_evaluations
        cpus = os.cpu_count() or 1
        self.workers = workers                              # spyrrow's threads per call
        self.parallel = max(1, cpus // (workers or 1)) if workers else max(1, min(cpus, 8))
        self.call_workers = workers if workers else max(1, cpus // self.parallel)
        self.calls = 0
        self.overhead_s = 0.05            # set-up seconds per item beyond the time given, learnt
        self.quick_s = 0.3                # wall seconds of a round of quick packings, learnt

    def left(self) -> float:
        return self.deadline - time.perf_counter()

    def cost(self, n_items: int, seconds: int) -> float:
        """Expected wall time of one call."""
        return seconds + self.overhead_s * n_items

    def solve(self, items: list[_Item], seconds: float) -> _Layout:
        return self.solve_many([items], seconds)[0]

    def solve_many(self, batches: list[list[_Item]], seconds: float, *,
                   quick: bool = False) -> list[_Layout]:
        """One strip layout per batch of items, `seconds` (whole) of search each, in parallel;
        quick: at most _QUICK_EVALUATIONS evaluations instead (a fraction of a second)."""
        try:
            import spyrrow
        except ImportError:      # a soft dependency: only nesting needs it
            raise NestingError("nesting needs the spyrrow package (pip install 'spyrrow>=0.10')") from None
        secs = 1 if quick else max(0, int(seconds))
        evaluations = self.max_evaluations
        if quick:
            evaluations = min(evaluations or _QUICK_EVALUATIONS, _QUICK_EVALUATIONS)
        seeds = []
        for _ in batches:
            self.calls += 1
            seeds.append(self.seed + self.calls)

        def run(job):
            items, seed = job
            if not items:
                return _Layout([], {}, 0.0)
            t0 = time.perf_counter()
            sp_items = [spyrrow.Item(it.key, it.shape, demand=1,
                                     allowed_orientations=None if it.rotations is None else list(it.rotations))
                        for it in items]
            inst = spyrrow.StripPackingInstance("sheet", strip_height=self.strip_height, items=sp_items)
            kwargs = dict(total_computation_time=secs, seed=seed,
                          min_items_separation=self.gap if self.gap > 0 else None,
                          num_workers=self.call_workers)
            if evaluations is not None:
                kwargs["max_evaluations"] = evaluations
            sol = inst.solve(spyrrow.StripPackingConfig(**kwargs))
            poses = {pi.id: (float(pi.rotation), float(pi.translation[0]), float(pi.translation[1]))
                     for pi in sol.placed_items}
            spent = time.perf_counter() - t0
            if spent > secs and not quick:
                self.overhead_s = max(0.8 * self.overhead_s, min((spent - secs) / len(items), 1.0))
            return _Layout(list(items), poses, float(sol.width))

        jobs = list(zip(batches, seeds))
        t0 = time.perf_counter()
        if len(jobs) == 1 or self.parallel == 1:
            out = [run(j) for j in jobs]
        else:
            from concurrent.futures import ThreadPoolExecutor
            with ThreadPoolExecutor(max_workers=min(self.parallel, len(jobs))) as pool:
                out = list(pool.map(run, jobs))
        if quick:
            rounds = math.ceil(len(jobs) / self.parallel)
            self.quick_s = 0.5 * self.quick_s + 0.5 * (time.perf_counter() - t0) / rounds
        return out


def _extent_x(it: _Item, pose: tuple[float, float, float]) -> float:
    rot, tx, ty = pose
    pts = rotate_translate(np.asarray(it.shape), rot, tx, ty)
    return float(pts[:, 0].max())


def _sub_layout(layout: _Layout, limit_x: float) -> _Layout:
    keep = [it for it in layout.items if _extent_x(it, layout.poses[it.key]) <= limit_x + TOL.layout_mm]
    return _Layout(keep, {it.key: layout.poses[it.key] for it in keep}, limit_x)


def _extent(it: _Item, pose: tuple[float, float, float]) -> tuple[float, float]:
    rot, tx, ty = pose
    xs = rotate_translate(np.asarray(it.shape), rot, tx, ty)[:, 0]
    return float(xs.min()), float(xs.max())


def _windows(strip: _Layout, *, limit: float, gap: float) -> list[_Layout]:
    """Cut a strip layout into sheets without moving a part relative to its neighbours: each
    sheet is the window [a, a + limit] that starts a gap before the leftmost part not yet
    taken and holds the parts lying wholly inside it."""
    ext = {it.key: _extent(it, strip.poses[it.key]) for it in strip.items}
    left = sorted(strip.items, key=lambda it: ext[it.key][0])
    out = []
    while left:
        a = ext[left[0].key][0] - gap
        inside = [it for it in left if ext[it.key][1] <= a + limit + TOL.layout_mm]
        if not inside:           # cannot happen: the leftmost part fits a sheet on its own
            inside = left[:1]
        keys = {it.key for it in inside}
        poses = {k: (r, tx - a, ty) for k, (r, tx, ty) in strip.poses.items() if k in keys}
        out.append(_Layout(inside, poses, limit + gap))
        left = [it for it in left if it.key not in keys]
    return out


def _fits_sheet(layout: _Layout, limit: float) -> bool:
    return all(_extent_x(it, layout.poses[it.key]) <= limit + TOL.layout_mm for it in layout.items)


@dataclass
class _Packing:
    """What the sheet-count search shares: the sheet in the spyrrow frame and the solver."""
    limit: float                 # right edge of the printable area (x), spyrrow frame
    sheet_area: float            # printable area, mm^2
    solver: _Solver

    def call_seconds(self, calls: int, items: int, share: float = 0.6) -> int:
        """Whole seconds (0 to 3) per call for `calls` calls of about `items` items each, run
        `solver.parallel` at a time, in `share` of the time left (the rest is for placing
        what did not fit); at least 1 when that fits in the time left, as 0 packs poorly."""
        rounds = max(math.ceil(calls / self.solver.parallel), 1)
        left = self.solver.left()
        per = share * left / rounds - self.solver.overhead_s * items
        floor = 1 if left > rounds * (1.0 + self.solver.overhead_s * items) else 0
        return max(floor, min(3, int(per)))


def _slices(order: list[_Item], groups: int) -> list[list[_Item]]:
    """`order` cut into `groups` consecutive runs of about equal part area."""
    areas = np.array([it.area for it in order])
    mid = (np.cumsum(areas) - 0.5 * areas) / areas.sum()
    runs = [[it for it, m in zip(order, mid) if k / groups <= m < (k + 1) / groups]
            for k in range(groups)]
    return [r for r in runs if r]


def _dealt(items: list[_Item], groups: int) -> list[list[_Item]]:
    """The parts dealt largest first, each to the group with the least area so far."""
    piles: list[list[_Item]] = [[] for _ in range(groups)]
    load = np.zeros(groups)
    for it in sorted(items, key=lambda it: -it.area):
        g = int(np.argmin(load))
        piles[g].append(it)
        load[g] += it.area
    return [p for p in piles if p]


def _attempt(groupings: list[list[list[_Item]]], pk: _Packing, seconds: int, *,
             worth: int) -> list[_Layout]:
    """Sheets for the parts, each group of a grouping packed on its own sheet (all in
    parallel); parts that do not fit their sheet then go to the emptiest sheet that takes
    them, and a last resort makes more sheets: the answer is always valid, and it has
    len(groups) sheets on success. worth: the most sheets an answer may have to be of use.

    Groups are packed quickly (`_QUICK_EVALUATIONS`): moving the parts that stick out of an
    overfull sheet to the others is cheaper, and on the hood and the ellipsoid more often
    right, than packing that sheet again for `seconds`. No grouping wins on every job, so
    while sheets overflow (and time is left) the next grouping is packed too, and the one
    that overflows least is kept."""
    best, best_over = None, math.inf
    for groups in groupings:
        if best is not None and (best_over == 0 or pk.solver.left() < 3 * pk.solver.quick_s):
            break
        layouts = pk.solver.solve_many(groups, seconds, quick=True)
        over = sum(max(0.0, _right(lay) - pk.limit) for lay in layouts)
        if over < best_over:
            best, best_over = layouts, over
    kept, spill = [], []
    for lay in best:
        if _fits_sheet(lay, pk.limit):
            kept.append(lay)
        else:
            sub = _sub_layout(lay, pk.limit)
            keys = {it.key for it in sub.items}
            spill.extend(it for it in lay.items if it.key not in keys)
            if sub.items:
                kept.append(sub)
    return _place_rest(kept, spill, pk, seconds=min(seconds, 1), worth=worth)


def _right(layout: _Layout) -> float:
    """The right-most x of the parts of a layout (spyrrow frame)."""
    return max((_extent_x(it, layout.poses[it.key]) for it in layout.items), default=0.0)


def _drop_in(layout: _Layout, it: _Item, pk: _Packing) -> _Layout | None:
    """`layout` with `it` put into free room without moving the others, or None.

    No search: the part is covered by discs of one radius r centred along it (bins of its
    mean width along its long axis); the centres where every disc keeps the gap from the
    placed parts and the edges are the free room eroded by r, moved by each disc's offset and
    intersected, one polygon per rotation tried (the allowed ones, or every 15 degrees when
    free). A point of it is then checked exactly (shapely distances) before it is taken."""
    import shapely
    import shapely.affinity
    gap = pk.solver.gap
    top = pk.solver.strip_height - gap
    shape = np.asarray(it.shape)
    placed = [shapely.Polygon(rotate_translate(np.asarray(o.shape), *layout.poses[o.key])) for o in layout.items]
    obstacles = shapely.unary_union(placed) if placed else shapely.Polygon()
    box = shapely.box(gap, gap, pk.limit, top)
    # the disc cover, in the part's frame
    centred = shape - shape.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    normal = np.array([-axis[1], axis[0]])
    t, u = shape @ axis, shape @ normal
    length = float(np.ptp(t))
    width = max(it.area / max(length, 1e-9), 1e-3)
    edges = np.linspace(t.min(), t.max(), max(1, math.ceil(length / width)) + 1)
    centres, radius = [], 0.0
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
        if not sel.any():
            continue
        u0, u1 = float(u[sel].min()), float(u[sel].max())
        centres.append(axis * 0.5 * (lo + hi) + normal * 0.5 * (u0 + u1))
        radius = max(radius, 0.5 * math.hypot(hi - lo, u1 - u0))
    room = box.buffer(-radius, join_style="mitre")
    if not obstacles.is_empty:
        room = room.difference(obstacles.buffer(gap + radius * 1.01 + 0.05, quad_segs=16))
    if room.is_empty:
        return None
    rotations = it.rotations if it.rotations is not None else tuple(np.arange(0.0, 360.0, 15.0))
    if len(rotations) > 24:
        rotations = tuple(rotations[int(k)] for k in np.linspace(0, len(rotations) - 1, 24))
    for rot in rotations:
        offsets = rotate_translate(np.asarray(centres), float(rot), 0.0, 0.0)
        valid = room
        for dx, dy in offsets:
            valid = valid.intersection(shapely.affinity.translate(room, -dx, -dy))
            if valid.is_empty:
                break
        if valid.is_empty:
            continue
        c = valid.representative_point()
        poly = shapely.Polygon(rotate_translate(shape, float(rot), c.x, c.y))
        if box.contains(poly) and (obstacles.is_empty or obstacles.distance(poly) >= gap + TOL.layout_mm):
            poses = dict(layout.poses)
            poses[it.key] = (float(rot), float(c.x), float(c.y))
            return _Layout(layout.items + [it], poses, layout.width)
    return None


def _place_rest(layouts: list[_Layout], rest: list[_Item], pk: _Packing, *, seconds: int,
                worth: int) -> list[_Layout]:
    """Add the parts of `rest` (largest first) to the sheets of `layouts`, each to the
    emptiest sheet that still takes it: dropped into free room (`_drop_in`) if it can be,
    else quick packings of the sheets with room for it, the
    emptiest first (`solver.parallel` at a time), then `seconds` on the sheets that came
    closest; what no sheet takes goes on new sheets (windows of one strip of it). Once that
    makes the answer longer than `worth` sheets the rest goes there untried."""
    layouts = list(layouts)
    left = sorted(rest, key=lambda it: -it.area)
    homeless: list[_Item] = []
    for it in left:
        if homeless and len(layouts) + 1 > worth:
            homeless.append(it)
            continue
        cands = sorted((i for i, lay in enumerate(layouts) if lay.area + it.area <= 0.95 * pk.sheet_area),
                       key=lambda i: layouts[i].area)
        placed = False
        for i in cands:                  # free room first: no packing needed
            dropped = _drop_in(layouts[i], it, pk)
            if dropped is not None:
                layouts[i] = dropped
                placed = True
                break
        tried, widths = [], []
        for b0 in range(0, len(cands), pk.solver.parallel):
            if placed or pk.solver.left() < pk.solver.quick_s:
                break
            batch = cands[b0:b0 + pk.solver.parallel]
            results = pk.solver.solve_many([layouts[i].items + [it] for i in batch], seconds, quick=True)
            for i, res in zip(batch, results):
                tried.append(i)
                widths.append(res.width)
                if _fits_sheet(res, pk.limit):
                    layouts[i] = res
                    placed = True
                    break
        if not placed and tried:
            closest = [tried[j] for j in np.argsort(widths)[:pk.solver.parallel]]
            if pk.solver.left() > pk.solver.cost(len(layouts[closest[0]].items) + 1, seconds):
                results = pk.solver.solve_many([layouts[i].items + [it] for i in closest], seconds)
                for i, res in zip(closest, results):
                    if _fits_sheet(res, pk.limit):
                        layouts[i] = res
                        placed = True
                        break
        if not placed:
            homeless.append(it)
    if homeless:
        strip = pk.solver.solve(homeless, 0)
        layouts.extend(_windows(strip, limit=pk.limit, gap=pk.solver.gap))
    return layouts


def _empty_one(layouts: list[_Layout], pk: _Packing) -> list[_Layout] | None:
    """One sheet fewer by moving the parts of the emptiest sheet onto the others, or None."""
    k = min(range(len(layouts)), key=lambda i: layouts[i].area)
    others = layouts[:k] + layouts[k + 1:]
    if layouts[k].area + sum(lay.area for lay in others) > 0.95 * pk.sheet_area * len(others):
        return None
    out = _place_rest(others, layouts[k].items, pk, seconds=1, worth=len(layouts) - 1)
    return out if len(out) < len(layouts) else None


def _pack(items: list[_Item], *, width: float, height: float, gap: float,
          solver: _Solver) -> list[_Layout]:
    """Sheets in the spyrrow frame: a strip of height + 2 gap; a sheet is width + 2 gap long.

    Fewest sheets first, by a search on the sheet count k:
      1. one strip of all parts (`_STRIP_SHARE` of the budget): an order of the parts that
         keeps neighbours together, and its length L in sheet lengths; its windows
         (`_windows`) are the first valid answer;
      2. `_attempt` at k = L / `_SHEET_FILL` (rounded up) unless the windows are as few;
         one more after a failure;
      3. the emptiest sheet's parts moved onto the others (`_empty_one`), while that works;
      4. one sheet fewer than the best while L <= (k - 1) `_SHEET_FILL_MIN` (a layout on
         fewer sheets is then unlikely) and time is left, `_TRIES` attempts at each count
         (the other grouping first on the second, and more time for its repairs).
    The search stops when it has nothing plausible left to try, often well inside the budget.
    """
    pk = _Packing(limit=width + gap, sheet_area=width * height, solver=solver)
    sheet_len = width + 2 * gap
    lower = max(math.ceil(sum(it.area for it in items) / pk.sheet_area - 1e-9), 1)
    strip_s = max(1 if solver.left() > 2.0 else 0,
                  int(_STRIP_SHARE * solver.left() - solver.overhead_s * len(items)))
    strip = solver.solve(items, strip_s)
    if strip.width <= sheet_len + TOL.layout_mm:
        return [strip]
    best = _windows(strip, limit=pk.limit, gap=gap)
    order = sorted(items, key=lambda it: float(np.mean(_extent(it, strip.poses[it.key]))))
    length = strip.width / sheet_len
    floor = max(lower, math.ceil(length / _SHEET_FILL_MIN - 1e-9))   # plausible fewest
    tries: dict[int, int] = {}

    def attempt(k: int) -> None:
        nonlocal best
        n = tries.get(k, 0)
        tries[k] = n + 1
        groupings = [_slices(order, k), _dealt(items, k)]
        if n % 2:
            groupings.reverse()
        result = _attempt(groupings, pk, pk.call_seconds(k, max(1, len(items) // k)) + n,
                          worth=len(best) - 1)
        if len(result) < len(best):
            best = result

    k = max(floor, math.ceil(length / _SHEET_FILL - 1e-9))
    while k < len(best) and solver.left() > 0 and tries.get(k, 0) == 0:
        attempt(k)
        k = k + 1 if len(best) > k else k
    while len(best) > floor and solver.left() > 0:
        fewer = _empty_one(best, pk)
        if fewer is None:
            break
        best = fewer
    while len(best) > floor and solver.left() > solver.cost(len(items), 1) \
            and tries.get(len(best) - 1, 0) < _TRIES:
        attempt(len(best) - 1)
    return sorted(best, key=lambda lay: -lay.area)


# ------------------------------------------------------------------ public API

def nest(parts: Sequence[Part], *, sheet_size: tuple[float, float], margin_mm: float,
         gap_mm: float, allowed_rotations_deg: Sequence[float] | None, time_budget_s: float,
         seed: int, strict: bool = False, clearance_mm: float = 0.0,
         max_evaluations: int | None = None, num_workers: int | None = None) -> list[Sheet]:
    """Place `parts` on sheets of `sheet_size` (width, height) mm, fewest sheets first.

    margin_mm: kept free on every side of a sheet. gap_mm: between parts; at least
    clearance_mm (the machine's kerf or blade clearance) + TOL.gap_margin_mm is used when
    clearance_mm > 0. allowed_rotations_deg: angles a part may be turned by (the material's
    grain), or None for any angle. time_budget_s: spyrrow's time in all (whole seconds per
    call; the budget is shared between calls). seed: makes runs repeatable together with
    max_evaluations (a machine-independent budget of spyrrow evaluations per call).
    strict: extra self-checks (every part placed once, rotations allowed, exact gap).
    Parts longer than every sheet are split (see `split_to_fit`). Returns the sheets in order.
    """
    t0 = time.perf_counter()
    sw, sh = map(float, sheet_size)
    width, height = sw - 2 * margin_mm, sh - 2 * margin_mm
    if width <= 0 or height <= 0:
        raise NestingError(f"sheet {sw:g} x {sh:g} mm has no printable area with a margin of {margin_mm:g} mm")
    gap = max(gap_mm, clearance_mm + TOL.gap_margin_mm) if clearance_mm > 0 else float(gap_mm)
    ids = [p.id for p in parts]
    dupes = sorted({i for i in ids if ids.count(i) > 1})
    if dupes:
        raise NestingError(f"part ids must be unique; repeated: {', '.join(dupes)}", dupes[0])
    pieces: list[Part] = []
    for p in parts:
        pieces.extend(split_to_fit(p, width, height, allowed_rotations_deg))
    if not pieces:
        return []
    items = [_item(f"{k}", p, _sheet_rotations(p, width, height, allowed_rotations_deg), _SHAPE_TOL_MM)
             for k, p in enumerate(pieces)]
    solver = _Solver(strip_height=height + 2 * gap, gap=gap, seed=seed,
                     deadline=t0 + time_budget_s, max_evaluations=max_evaluations, workers=num_workers)
    layouts = _pack(items, width=width, height=height, gap=gap, solver=solver)
    sheets = []
    for index, lay in enumerate(layouts):
        placed = []
        for it in sorted(lay.items, key=lambda it: int(it.key)):
            rot, tx, ty = lay.poses[it.key]
            c = rotate_translate(it.centre[None, :], rot, 0.0, 0.0)[0]
            placed.append(PlacedPart(it.part, index, tx - gap + margin_mm - c[0],
                                     ty - gap + margin_mm - c[1], rot % 360.0))
        sheets.append(Sheet(index, sw, sh, float(margin_mm), tuple(placed)))
    validate_sheets(sheets, gap_mm=gap, strict=strict,
                    allowed_rotations_deg=allowed_rotations_deg if strict else None,
                    expected_parts=pieces if strict else None)
    return sheets


def validate_sheets(sheets: Sequence[Sheet], *, gap_mm: float = 0.0, strict: bool = False,
                    allowed_rotations_deg: Sequence[float] | None = None,
                    expected_parts: Sequence[Part] | None = None) -> None:
    """Check layouts with shapely; raise NestingError on the first problem found.

    Always: every part inside its sheet's printable area, no two parts overlapping.
    strict: also the gap between every two parts, rotations within the allowed ones and every
    expected part placed exactly once."""
    import shapely
    from shapely.strtree import STRtree

    tol = TOL.layout_mm
    for sheet in sheets:
        x0, y0, x1, y1 = sheet.printable
        area = shapely.box(x0 - tol, y0 - tol, x1 + tol, y1 + tol)
        polys = [shapely.Polygon(pp.placed().outline) for pp in sheet.placed]
        for pp, poly in zip(sheet.placed, polys):
            if not poly.is_valid:
                raise NestingError(f"sheet {sheet.index + 1}: part {pp.part.id} has an invalid outline "
                                   f"({shapely.is_valid_reason(poly)})", pp.part.id)
            if not area.contains(poly):
                raise NestingError(f"sheet {sheet.index + 1}: part {pp.part.id} lies outside the "
                                   f"printable area", pp.part.id)
        tree = STRtree(polys)
        reach = max(gap_mm - tol, 0.0) if strict else 0.0
        a_idx, b_idx = tree.query(polys, predicate="dwithin", distance=reach) if reach > 0 \
            else tree.query(polys, predicate="intersects")
        for i, j in zip(a_idx, b_idx):
            if i >= j:
                continue
            pi, pj = sheet.placed[i].part.id, sheet.placed[j].part.id
            inter = polys[i].intersection(polys[j]).area
            if inter > TOL.overlap_mm2:
                raise NestingError(f"sheet {sheet.index + 1}: parts {pi} and {pj} overlap "
                                   f"({inter:.4g} mm^2)", pi)
            if strict:
                d = polys[i].distance(polys[j])
                if d < gap_mm - tol:
                    raise NestingError(f"sheet {sheet.index + 1}: parts {pi} and {pj} are {d:.4f} mm "
                                       f"apart, less than the gap {gap_mm:g} mm", pi)
        if strict and allowed_rotations_deg is not None:
            allowed = np.asarray(list(allowed_rotations_deg) or [0.0]) % 360.0
            for pp in sheet.placed:
                diff = np.abs((pp.rotation_deg - allowed + 180.0) % 360.0 - 180.0)
                if diff.min() > 1e-3:
                    raise NestingError(f"sheet {sheet.index + 1}: part {pp.part.id} turned by "
                                       f"{pp.rotation_deg:.3f} deg, not one of {list(allowed_rotations_deg)}",
                                       pp.part.id)
    if strict and expected_parts is not None:
        placed = [pp.part.id for s in sheets for pp in s.placed]
        want = sorted(p.id for p in expected_parts)
        if sorted(placed) != want:
            missing = sorted(set(want) - set(placed))
            extra = sorted({i for i in placed if placed.count(i) > 1})
            raise NestingError(f"parts placed do not match the parts given (missing {missing}, "
                               f"repeated {extra})", (missing or extra or [None])[0])


def layout_summary(sheets: Sequence[Sheet]) -> dict:
    """{"sheets": n, "utilisation": overall, "per_sheet": [...]} for report.json."""
    total = sum(s.part_area for s in sheets)
    area = sum(s.width * s.height for s in sheets)
    return {"sheets": len(sheets), "utilisation": total / area if area else 0.0,
            "per_sheet": [{"index": s.index + 1, "parts": len(s.placed), "utilisation": s.utilisation}
                          for s in sheets]}


# ------------------------------------------------------------------ synthetic parts

def synthetic_strip(part_id: str, *, quads: int = 8, length: float = 240.0, width: float = 24.0,
                    curvature: float = 1 / 300.0, wave: float = 0.0, taper: float = 0.15,
                    samples_per_quad: int = 4, score: bool = True, label_height: float = 4.0,
                    seed: int = 0) -> Part:
    """A strip shaped like the strips stage makes them, for tests and benchmarks until it exists:
    a chain of `quads` slightly curved quads along a centre line of curvature `curvature`
    (1/mm, plus `wave` * sin), half-width varying by `taper`. Quad edges are score lines (if
    `score`) and split candidates; a label with the id sits on the middle quad. mm."""
    rng = np.random.default_rng(seed)
    n = quads * samples_per_quad
    s = np.linspace(0.0, length, n + 1)
    phase = rng.uniform(0, 2 * np.pi)
    kappa = curvature + wave * np.sin(2 * np.pi * s / length + phase)
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s))])
    ds = np.diff(s)
    x = np.concatenate([[0.0], np.cumsum(np.cos(0.5 * (theta[1:] + theta[:-1])) * ds)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(0.5 * (theta[1:] + theta[:-1])) * ds)])
    centre = np.column_stack([x, y])
    normal = np.column_stack([-np.sin(theta), np.cos(theta)])
    half = 0.5 * width * (1.0 + taper * np.cos(np.pi * s / length + rng.uniform(0, np.pi)))
    left = centre + normal * half[:, None]
    right = centre - normal * half[:, None]
    outline = np.vstack([right, left[::-1]])
    edges = [np.array([right[k], left[k]]) for k in range(samples_per_quad, n, samples_per_quad)]
    score_lines = []
    if score:
        for e in edges:
            d = (e[1] - e[0]) / np.linalg.norm(e[1] - e[0])
            score_lines.append(np.array([e[0] + d, e[1] - d]))
    mid = (quads // 2) * samples_per_quad + samples_per_quad // 2
    angle = math.degrees(theta[mid])
    h = min(label_height, 0.35 * float(2 * half[mid]))
    label = Label(part_id, float(centre[mid, 0]), float(centre[mid, 1]), h, angle)
    return Part(part_id, outline, (), tuple(score_lines), (label,), {"split_candidates": edges})


def synthetic_rectangle(part_id: str, w: float, h: float, *, hole_radius: float = 0.0,
                        label_height: float = 3.0) -> Part:
    """A w x h mm rectangle with its lower-left corner at the origin, optional round hole."""
    outline = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=float)
    holes = ()
    if hole_radius > 0:
        t = np.linspace(0, 2 * np.pi, 33)[:-1]
        holes = (np.column_stack([w / 2 + hole_radius * np.cos(t), h / 4 + hole_radius * np.sin(t)]),)
    lh = min(label_height, 0.3 * min(w, h))
    labels = (Label(part_id, w / 2, 0.7 * h, lh, 0.0),)
    return Part(part_id, outline, holes, (), labels, {})


def synthetic_parts(count: int, *, seed: int = 0, rectangles: int = 0, length: float = 240.0,
                    width: float = 24.0) -> list[Part]:
    """`count` curved strips of varying length, curvature and width, plus some rectangles."""
    rng = np.random.default_rng(seed)
    parts = []
    for i in range(count):
        parts.append(synthetic_strip(
            f"S{i + 1}", quads=int(rng.integers(5, 10)), length=float(length * rng.uniform(0.6, 1.1)),
            width=float(width * rng.uniform(0.8, 1.2)), curvature=float(rng.uniform(-1, 1) / 250.0),
            wave=float(rng.uniform(0, 1) / 600.0), seed=int(rng.integers(1 << 30))))
    for j in range(rectangles):
        w, h = rng.uniform(20, 70, size=2)
        parts.append(synthetic_rectangle(f"R{j + 1}", float(w), float(h),
                                         hole_radius=float(min(w, h) / 8) if j % 2 else 0.0))
    return parts
