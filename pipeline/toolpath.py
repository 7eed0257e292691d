"""Toolpath types shared by nesting and the machine writers, and the cut-order optimiser.

Units: millimetres. Frame: a sheet's own, origin at its bottom-left corner, x to the right,
y up; angles in degrees, counter-clockwise. A part's geometry is in its own frame until it is
placed: the placed point is R(rotation_deg) @ p + (x, y), rotation about the part frame's origin.

`machines/` imports these types and nothing else from `pipeline/`; the label font lives in
`machines/font.py`, so `sheet_toolpath` takes the text-to-strokes function as an argument.

Cut order (`order_paths`): every inner feature of a part (holes, score lines, labels, marks)
comes before the outline that frees it; within that rule, travel is kept short by a nearest
neighbour tour (closed contours entered at their nearest vertex, open paths from either end)
improved by 2-opt segment reversals, or-opt block moves towards near neighbours and re-chosen
entry points, until a local optimum (or a time cap in proportion to the path count).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Sequence

import numpy as np

from .errors import GeometryError, PipelineError

LayerName = Literal["cut", "score", "label"]
Role = Literal["outline", "hole", "score", "label", "mark", ""]
LAYERS: tuple[str, ...] = ("cut", "score", "label")


@dataclass(frozen=True)
class Tolerances:
    """Every length tolerance of nesting, toolpaths and writers, in mm."""
    point_mm: float = 1e-9        # two vertices closer than this are the same vertex
    layout_mm: float = 1e-3       # slack when checking containment and gaps of a layout
    overlap_mm2: float = 1e-6     # intersection area counted as an overlap
    gap_margin_mm: float = 0.5    # added to the kerf or blade clearance for the minimum gap
    arc_step_deg: float = 10.0    # swivel arcs and kerf buffers are drawn in steps of this
    label_inset_mm: float = 0.2   # label strokes are kept this far inside their part


TOL = Tolerances()


class ToolpathError(PipelineError, ValueError):
    """A toolpath that cannot be made or written (path outside the bed, bad geometry...)."""


def _as_points(value: Any, *, min_points: int, what: str, closed: bool) -> np.ndarray:
    pts = np.asarray(value, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise GeometryError(f"{what}: expected an (n, 2) array, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise GeometryError(f"{what}: coordinates must be finite")
    if closed and len(pts) > 1 and np.allclose(pts[0], pts[-1], atol=TOL.point_mm, rtol=0):
        pts = pts[:-1]
    if len(pts) < min_points:
        raise GeometryError(f"{what}: needs at least {min_points} points, got {len(pts)}")
    pts = pts.copy()
    pts.setflags(write=False)
    return pts


def signed_area(points: np.ndarray) -> float:
    """Shoelace area of a closed (n, 2) polygon in mm^2, positive when counter-clockwise."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def rotate_translate(points: np.ndarray, rotation_deg: float, dx: float, dy: float) -> np.ndarray:
    """(n, 2) points rotated by `rotation_deg` about the origin, then moved by (dx, dy)."""
    a = math.radians(rotation_deg)
    c, s = math.cos(a), math.sin(a)
    pts = np.asarray(points, dtype=float)
    return np.column_stack([c * pts[:, 0] - s * pts[:, 1] + dx, s * pts[:, 0] + c * pts[:, 1] + dy])


@dataclass(frozen=True)
class Label:
    """Single-stroke text: (x, y) the centre of its box, height_mm its capital height."""
    text: str
    x: float
    y: float
    height_mm: float = 3.0
    angle_deg: float = 0.0

    def __post_init__(self) -> None:
        if not self.text:
            raise GeometryError("label: empty text")
        if not self.height_mm > 0:
            raise GeometryError(f"label {self.text!r}: height_mm must be > 0, got {self.height_mm}")

    def transformed(self, rotation_deg: float, dx: float, dy: float) -> "Label":
        (x, y), = rotate_translate(np.array([[self.x, self.y]]), rotation_deg, dx, dy)
        return Label(self.text, float(x), float(y), self.height_mm, self.angle_deg + rotation_deg)


# meta entries that hold polylines in the part's frame (they move with the part)
GEOMETRY_META_KEYS = ("split_candidates", "marks")


@dataclass(frozen=True, eq=False)
class Part:
    """One part to cut: a strip, or a piece of one.

    outline: (n, 2) closed polygon in mm (a repeated closing vertex is dropped; stored
    counter-clockwise); holes: closed (n, 2) polygons inside it; score: open (n, 2) polylines
    (fold and glue lines); labels: text drawn on the part; meta: free data, for example
    meta["split_candidates"] = [(2, 2) segments across the part] (quad edges where an over-long
    strip may be split).
    """
    id: str
    outline: np.ndarray
    holes: tuple[np.ndarray, ...] = ()
    score: tuple[np.ndarray, ...] = ()
    labels: tuple[Label, ...] = ()
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.id:
            raise GeometryError("part: empty id")
        outline = _as_points(self.outline, min_points=3, what=f"part {self.id} outline", closed=True)
        area = signed_area(outline)
        if abs(area) <= TOL.overlap_mm2:
            raise GeometryError(f"part {self.id}: outline has zero area")
        if area < 0:
            outline = outline[::-1].copy()
            outline.setflags(write=False)
        holes = tuple(_as_points(h, min_points=3, what=f"part {self.id} hole {i}", closed=True)
                      for i, h in enumerate(self.holes))
        score = tuple(_as_points(s, min_points=2, what=f"part {self.id} score {i}", closed=False)
                      for i, s in enumerate(self.score))
        object.__setattr__(self, "outline", outline)
        object.__setattr__(self, "holes", holes)
        object.__setattr__(self, "score", score)
        object.__setattr__(self, "labels", tuple(self.labels))

    @property
    def area(self) -> float:
        """Net area in mm^2: outline minus holes."""
        return signed_area(self.outline) - sum(abs(signed_area(h)) for h in self.holes)

    def polygon(self):
        """The part as a shapely Polygon (outline with holes)."""
        import shapely
        return shapely.Polygon(self.outline, [h for h in self.holes])

    def transformed(self, rotation_deg: float, dx: float, dy: float) -> "Part":
        """A copy rotated by `rotation_deg` about the origin, then moved by (dx, dy); the
        polylines of meta["split_candidates"] and meta["marks"] move with it."""
        def tf(p: np.ndarray) -> np.ndarray:
            return rotate_translate(p, rotation_deg, dx, dy)
        meta = dict(self.meta)
        for key in GEOMETRY_META_KEYS:
            if key in meta:
                meta[key] = [tf(np.asarray(s, float)) for s in meta[key]]
        return Part(self.id, tf(self.outline), tuple(tf(h) for h in self.holes),
                    tuple(tf(s) for s in self.score),
                    tuple(lb.transformed(rotation_deg, dx, dy) for lb in self.labels), meta)


@dataclass(frozen=True)
class PlacedPart:
    """A part on a sheet: its points p map to R(rotation_deg) @ p + (x, y) in the sheet frame."""
    part: Part
    sheet: int
    x: float
    y: float
    rotation_deg: float

    def placed(self) -> Part:
        """The part's geometry in the sheet frame."""
        return self.part.transformed(self.rotation_deg, self.x, self.y)


@dataclass(frozen=True)
class Sheet:
    """One sheet of material: size and margin in mm, the parts on it, and the fraction of the
    sheet's area they cover (`utilisation`, net part area / (width * height))."""
    index: int
    width: float
    height: float
    margin: float
    placed: tuple[PlacedPart, ...]

    @property
    def part_area(self) -> float:
        return sum(p.part.area for p in self.placed)

    @property
    def utilisation(self) -> float:
        return self.part_area / (self.width * self.height)

    @property
    def printable(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the area parts must lie in."""
        return (self.margin, self.margin, self.width - self.margin, self.height - self.margin)


@dataclass(frozen=True, eq=False)
class Path:
    """One stroke of the tool: (n, 2) points in mm in the sheet frame. A closed path returns to
    its first point (which is not repeated in `points`). `part_id` and `role` tell where it
    came from; the order optimiser keeps every path of a part before that part's outline."""
    layer: LayerName
    points: np.ndarray
    closed: bool = False
    part_id: str = ""
    role: Role = ""

    def __post_init__(self) -> None:
        if self.layer not in LAYERS:
            raise ToolpathError(f"path layer must be one of {', '.join(LAYERS)}; got {self.layer!r}")
        pts = _as_points(self.points, min_points=3 if self.closed else 2,
                         what=f"{self.layer} path of {self.part_id or 'sheet'}", closed=self.closed)
        object.__setattr__(self, "points", pts)

    @property
    def start(self) -> np.ndarray:
        return self.points[0]

    @property
    def end(self) -> np.ndarray:
        return self.points[0] if self.closed else self.points[-1]

    def drawn(self) -> np.ndarray:
        """The points in drawing order, the first repeated at the end for a closed path."""
        return np.vstack([self.points, self.points[:1]]) if self.closed else self.points

    @property
    def length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.drawn(), axis=0), axis=1)))


@dataclass(frozen=True)
class Toolpath:
    """The ordered paths of one sheet, drawn from `start` (mm, sheet frame)."""
    sheet_index: int
    width: float
    height: float
    margin: float
    paths: tuple[Path, ...]
    start: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class ToolpathStats:
    cut_length_mm: float      # tool down on the cut layer
    score_length_mm: float
    label_length_mm: float
    travel_mm: float          # tool up: from `start` to the first path and between paths
    paths: int

    @property
    def drawn_mm(self) -> float:
        return self.cut_length_mm + self.score_length_mm + self.label_length_mm


def travel_length(paths: Sequence[Path], start: Sequence[float] = (0.0, 0.0)) -> float:
    """Tool-up length in mm from `start` through `paths` in order (no return to start)."""
    if not paths:
        return 0.0
    starts = np.array([p.start for p in paths])
    ends = np.array([start] + [p.end for p in paths[:-1]], dtype=float)
    return float(np.sum(np.linalg.norm(starts - ends, axis=1)))


def toolpath_stats(toolpath: Toolpath) -> ToolpathStats:
    """Lengths in mm of a sheet's toolpath, per layer, and its travel."""
    per = {layer: 0.0 for layer in LAYERS}
    for p in toolpath.paths:
        per[p.layer] += p.length
    return ToolpathStats(per["cut"], per["score"], per["label"],
                         travel_length(toolpath.paths, toolpath.start), len(toolpath.paths))


# ------------------------------------------------------------------ sheet -> paths

TextStrokes = Callable[[Label], Sequence[np.ndarray]]


def part_paths(part: Part, *, text_strokes: TextStrokes | None = None) -> list[Path]:
    """The unordered paths of one (placed) part: holes, score lines, label strokes, outline.

    Label strokes are kept TOL.label_inset_mm inside the part (outside its holes): the part of
    a stroke beyond is dropped. A label too big for a small quad at a strip's tip would
    otherwise be drawn across the cut and onto the neighbouring part, a gap away."""
    paths = [Path("cut", h, True, part.id, "hole") for h in part.holes]
    for s in part.score:
        paths.append(Path("score", s, False, part.id, "score"))
    for mark in part.meta.get("marks", ()):
        paths.append(Path("score", mark, False, part.id, "mark"))
    if part.labels:
        if text_strokes is None:
            raise ToolpathError(f"part {part.id} has labels: pass text_strokes "
                                "(machines.font.label_strokes) to draw them")
        inside = _LabelClip(part)
        for label in part.labels:
            for stroke in text_strokes(label):
                for piece in inside.clip(stroke):
                    paths.append(Path("label", piece, False, part.id, "label"))
    paths.append(Path("cut", part.outline, True, part.id, "outline"))
    return paths


class _LabelClip:
    """Clips label strokes to a part shrunk by TOL.label_inset_mm (built on first need)."""

    def __init__(self, part: Part):
        self.part = part
        self.region = None

    def clip(self, stroke: np.ndarray) -> list[np.ndarray]:
        import shapely
        if self.region is None:
            self.region = self.part.polygon().buffer(-TOL.label_inset_mm)
            shapely.prepare(self.region)
        line = shapely.LineString(stroke)
        if self.region.contains(line):
            return [stroke]
        out = []
        cut = self.region.intersection(line)
        for g in getattr(cut, "geoms", [cut]):
            if g.geom_type == "LineString" and g.length > TOL.label_inset_mm:
                out.append(np.asarray(g.coords))
        return out


def sheet_toolpath(sheet: Sheet, *, text_strokes: TextStrokes | None = None,
                   start: tuple[float, float] = (0.0, 0.0), optimise: bool = True,
                   time_limit_s: float | None = None) -> Toolpath:
    """The ordered paths of a sheet: inner features before the outline that frees a part,
    travel kept short (nearest neighbour, then 2-opt and or-opt unless `optimise` is False;
    time_limit_s caps that, None: `time_limit_for` the path count)."""
    paths: list[Path] = []
    for pp in sheet.placed:
        paths.extend(part_paths(pp.placed(), text_strokes=text_strokes))
    ordered = order_paths(paths, start=start, two_opt=optimise, time_limit_s=time_limit_s)
    return Toolpath(sheet.index, sheet.width, sheet.height, sheet.margin, tuple(ordered), start)


# ------------------------------------------------------------------ ordering

def _precedence(paths: Sequence[Path]) -> tuple[np.ndarray, np.ndarray]:
    """(group, is_outline) per path: group g >= 0 for paths of a part that has an outline."""
    outline_of: dict[str, int] = {}
    for i, p in enumerate(paths):
        if p.role == "outline" and p.part_id:
            if p.part_id in outline_of:
                raise ToolpathError(f"part {p.part_id} has two outlines")
            outline_of[p.part_id] = i
    keys = {pid: g for g, pid in enumerate(outline_of)}
    group = np.array([keys.get(p.part_id, -1) for p in paths], dtype=int)
    is_outline = np.array([p.role == "outline" and bool(p.part_id) for p in paths], dtype=bool)
    return group, is_outline


def check_order(paths: Sequence[Path]) -> None:
    """Raise ToolpathError if a part's inner feature comes after the outline that frees it."""
    seen_outline: set[str] = set()
    for p in paths:
        if not p.part_id:
            continue
        if p.role == "outline":
            seen_outline.add(p.part_id)
        elif p.part_id in seen_outline:
            raise ToolpathError(f"part {p.part_id}: {p.role} path after its outline")


def order_paths(paths: Sequence[Path], *, start: Sequence[float] = (0.0, 0.0),
                two_opt: bool = True, time_limit_s: float | None = None) -> list[Path]:
    """Reorder (and re-enter or reverse) paths for short travel, inner features before outlines.

    Closed paths may start at any of their vertices and open paths may be reversed; the shape
    of every path is unchanged. Returns new Path objects.

    Method: a nearest neighbour tour from `start` (a part's outline becomes available once its
    inner features are done), then rounds of 2-opt (segment reversals, first improvement),
    or-opt (blocks of 1 to 3 paths moved next to one of their 10 nearest neighbours, either
    way round) and re-chosen entry points, every move keeping each feature before its outline,
    until a round gains nothing. two_opt False: the nearest neighbour tour only.
    time_limit_s: a cap on the improvement (default `time_limit_for(len(paths))`); the
    rounds usually end at a local optimum well before it.
    """
    paths = list(paths)
    n = len(paths)
    if n == 0:
        return []
    limit = time_limit_for(n) if time_limit_s is None else max(time_limit_s, 0.0)
    t_end = time.perf_counter() + limit
    start = np.asarray(start, dtype=float)
    group, is_outline = _precedence(paths)
    if two_opt:
        order, entry = _outlines_last(paths, start, group, is_outline, t_end)
    else:
        order, entry = _nearest_neighbour(paths, start, group, is_outline)
    out = []
    for i, e in zip(order, entry):
        p = paths[i]
        if p.closed:
            pts = np.roll(p.points, -int(e), axis=0)
        else:
            pts = p.points[::-1] if e else p.points
        out.append(Path(p.layer, pts, p.closed, p.part_id, p.role))
    return out


def time_limit_for(n_paths: int) -> float:
    """Default cap in seconds on improving the order of `n_paths` paths: 0.2 s + 2 ms a path
    (a 700-path sheet of hood strips reaches its local optimum in about 0.3 s)."""
    return 0.2 + 2e-3 * n_paths


def _nearest_neighbour(paths, start, group, is_outline):
    """Greedy tour: from the current point go to the nearest entry of an available path."""
    n = len(paths)
    pts_list, owner, code = [], [], []
    for i, p in enumerate(paths):
        if p.closed:
            pts_list.append(p.points)
            owner.append(np.full(len(p.points), i))
            code.append(np.arange(len(p.points)))
        else:
            pts_list.append(np.vstack([p.points[0], p.points[-1]]))
            owner.append(np.array([i, i]))
            code.append(np.array([0, 1]))          # 1: enter at the last point (reversed)
    V = np.vstack(pts_list)
    owner = np.concatenate(owner)
    code = np.concatenate(code)
    ngroups = int(group.max()) + 1 if (group >= 0).any() else 0
    pending = np.bincount(group[(group >= 0) & ~is_outline], minlength=ngroups)
    outline_of = np.full(ngroups, -1, dtype=int)
    outline_of[group[is_outline & (group >= 0)]] = np.flatnonzero(is_outline & (group >= 0))
    available = np.ones(n, dtype=bool)
    for g in range(ngroups):
        if pending[g] > 0:
            available[outline_of[g]] = False
    done = np.zeros(n, dtype=bool)
    live = np.arange(len(V))
    removed = 0
    cur = start
    order, entry = [], []
    for _ in range(n):
        if removed > len(live) // 2:
            live = live[~done[owner[live]]]
            removed = 0
        cand = live[available[owner[live]] & ~done[owner[live]]]
        diff = V[cand] - cur
        k = int(cand[int(np.argmin(np.einsum("ij,ij->i", diff, diff)))])
        i = int(owner[k])
        p = paths[i]
        order.append(i)
        entry.append(int(code[k]))
        done[i] = True
        removed += len(p.points) if p.closed else 2
        if p.closed:
            cur = p.points[code[k]]
        else:
            cur = p.points[0] if code[k] else p.points[-1]
        g = group[i]
        if g >= 0 and not is_outline[i]:
            pending[g] -= 1
            if pending[g] == 0:
                available[outline_of[g]] = True
    return np.array(order), np.array(entry)


def _outlines_last(paths, start, group, is_outline, t_end):
    """(order, entry): a tour of every path but the outlines, improved free of the precedence
    rule; each outline then put where it costs least after its part's last feature (entered
    at its best vertex); then the whole improved under the rule."""
    sc = complex(start[0], start[1])
    inner = np.flatnonzero(~is_outline)
    outl = np.flatnonzero(is_outline)
    if len(inner) == 0 or len(outl) == 0:
        order, entry = _nearest_neighbour(paths, start, group, is_outline)
        return _improve(_Geometry(paths), order, entry, sc, group, is_outline, t_end)
    sub = [paths[i] for i in inner]
    free = np.full(len(sub), -1, dtype=int)
    none = np.zeros(len(sub), dtype=bool)
    o, e = _nearest_neighbour(sub, start, free, none)
    o, e = _improve(_Geometry(sub), o, e, sc, free, none, t_end)
    order, entry = list(inner[o]), list(e)
    geo = _Geometry(paths)
    # outlines of parts whose last feature comes late first: they have the fewest gaps
    last_of = {}
    for k, i in enumerate(order):
        if group[i] >= 0:
            last_of[int(group[i])] = k
    for i in sorted(outl, key=lambda i: -last_of.get(int(group[i]), -1)):
        E, X = geo.ends(np.array(order), np.array(entry))
        pos_g = np.flatnonzero(group[np.array(order)] == group[i])
        lo = int(pos_g.max()) if len(pos_g) else -1        # gap a: after position a
        gaps = np.arange(lo, len(order))
        A = np.where(gaps < 0, sc, X[np.maximum(gaps, 0)])
        has_b = gaps + 1 < len(order)
        B = E[np.minimum(gaps + 1, len(order) - 1)]
        v = geo.vertices[geo.offset[i]:geo.offset[i] + geo.count[i]]
        cost = np.abs(A[:, None] - v[None, :]) + np.where(has_b[:, None], np.abs(v[None, :] - B[:, None]), 0.0) \
            - np.where(has_b, np.abs(A - B), 0.0)[:, None]
        g, vk = np.unravel_index(int(np.argmin(cost)), cost.shape)
        order.insert(int(gaps[g]) + 1, int(i))
        entry.insert(int(gaps[g]) + 1, int(vk))
    return _improve(geo, np.array(order), np.array(entry), sc, group, is_outline, t_end)


class _Geometry:
    """What the improvement moves read of the paths, as complex numbers x + iy (one ufunc
    call gives distances): first and last points, and the vertices of closed paths."""

    def __init__(self, paths: Sequence[Path]):
        self.closed = np.array([p.closed for p in paths], dtype=bool)
        first = np.array([p.points[0] for p in paths])
        last = np.array([p.points[-1] for p in paths])
        self.p0 = first[:, 0] + 1j * first[:, 1]
        self.p1 = last[:, 0] + 1j * last[:, 1]
        counts = np.array([len(p.points) if p.closed else 0 for p in paths])
        self.offset = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self.count = counts
        verts = [p.points for p in paths if p.closed]
        v = np.vstack(verts) if verts else np.zeros((1, 2))
        self.vertices = v[:, 0] + 1j * v[:, 1]
        self.paths = paths

    def ends(self, order: np.ndarray, entry: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(E, X): complex entry and exit point of each position of the tour."""
        c = self.closed[order]
        at = self.vertices[np.where(c, self.offset[order] + entry * c, 0)]
        rev = entry.astype(bool)
        E = np.where(c, at, np.where(rev, self.p1[order], self.p0[order]))
        X = np.where(c, at, np.where(rev, self.p0[order], self.p1[order]))
        return E, X


def _cost(E: np.ndarray, X: np.ndarray, start: complex) -> float:
    return float(abs(E[0] - start) + np.abs(E[1:] - X[:-1]).sum())


def _jmax(order, group, is_outline) -> np.ndarray:
    """For each position i, the last j such that reversing order[i..j] keeps every inner
    feature before its outline: j < o_P for each part P with a feature at or after i."""
    n = len(order)
    g = group[order]
    o = is_outline[order]
    ngroups = int(group.max()) + 1 if len(group) and group.max() >= 0 else 0
    if ngroups == 0:
        return np.full(n, n - 1)
    pos = np.arange(n)
    outline_pos = np.full(ngroups, n, dtype=int)
    outline_pos[g[o & (g >= 0)]] = pos[o & (g >= 0)]
    last_feature = np.full(ngroups, -1, dtype=int)
    feat = (~o) & (g >= 0)
    np.maximum.at(last_feature, g[feat], pos[feat])
    best = np.full(n + 1, n, dtype=int)
    has = last_feature >= 0
    np.minimum.at(best, last_feature[has], outline_pos[has])
    best = np.minimum.accumulate(best[::-1])[::-1][:n]   # min over parts with last feature >= i
    return best - 1


def _improve(geo: _Geometry, order, entry, start: complex, group, is_outline, t_end):
    order = order.copy()
    entry = entry.copy()
    best_cost = _cost(*geo.ends(order, entry), start)
    nbrs = _neighbours(geo.paths)
    for _round in range(12):
        order, entry = _two_opt(geo, order, entry, start, group, is_outline, t_end)
        order, entry = _or_opt(geo, order, entry, start, group, is_outline, t_end, nbrs)
        entry = _reenter(geo, order, entry, start)
        cost = _cost(*geo.ends(order, entry), start)
        if cost >= best_cost - 1e-9 or time.perf_counter() > t_end:
            break
        best_cost = cost
    return order, entry


def _two_opt(geo: _Geometry, order, entry, start: complex, group, is_outline, t_end):
    """Segment reversals that shorten travel and keep the precedence: for each i the best j
    (one vectorised row), taken when it gains; sweeps until none does or time is up."""
    n = len(order)
    if n < 2:
        return order, entry
    E, X = geo.ends(order, entry)
    closed = geo.closed[order]
    active = np.ones(len(geo.closed), dtype=bool)   # don't-look bits: a row with no gain
    improved = True                                 # is skipped until a move touches it
    while improved and time.perf_counter() < t_end:
        improved = False
        jmax = _jmax(order, group, is_outline)
        for i in range(n):
            jm = int(jmax[i])
            if jm < i or not active[order[i]]:
                continue
            P = start if i == 0 else X[i - 1]
            sx = X[i:jm + 1]                       # exits of the candidate segment ends j
            ne = E[i + 1:jm + 2]                   # entries after them (one fewer at the end)
            k = len(ne)
            delta = np.abs(P - sx) - abs(P - E[i])
            delta[:k] += np.abs(E[i] - ne) - np.abs(sx[:k] - ne)
            b = int(np.argmin(delta))
            if delta[b] >= -1e-9:
                active[order[i]] = False
            else:
                seg = slice(i, i + b + 1)
                active[order[[max(i - 1, 0), i, i + b, min(i + b + 1, n - 1)]]] = True
                order[seg] = order[seg][::-1].copy()
                c = closed[seg][::-1].copy()
                flip = entry[seg][::-1].copy()
                flip[~c] = 1 - flip[~c]
                entry[seg] = flip
                closed[seg] = c
                E[seg], X[seg] = X[seg][::-1].copy(), E[seg][::-1].copy()
                jmax = _jmax(order, group, is_outline)
                improved = True
            if (i & 63) == 0 and time.perf_counter() > t_end:
                break
    return order, entry


def _neighbours(paths, k: int = 10) -> list[np.ndarray]:
    """For each path, the indices of up to k other paths whose ends lie nearest its own
    (open: its two ends; closed: up to 16 of its vertices), nearest first: the candidates
    of or-opt moves."""
    from scipy.spatial import cKDTree
    ports, owner = [], []
    for i, p in enumerate(paths):
        pts = p.points if p.closed else p.points[[0, -1]]
        if len(pts) > 16:
            pts = pts[np.linspace(0, len(pts) - 1, 16).astype(int)]
        ports.append(pts)
        owner.append(np.full(len(pts), i))
    P = np.vstack(ports)
    owner = np.concatenate(owner)
    n = len(paths)
    kq = min(len(P), 3 * k + 17)
    dist, idx = cKDTree(P).query(P, k=kq)
    node = np.repeat(owner, kq)
    near = owner[idx.reshape(-1)]
    d = dist.reshape(-1)
    keep = near != node
    node, near, d = node[keep], near[keep], d[keep]
    o = np.lexsort((d, node))                       # by path, then distance
    node, near = node[o], near[o]
    _, first = np.unique(node * n + near, return_index=True)
    first = np.sort(first)                          # each pair at its smallest distance
    node, near = node[first], near[first]
    rank = np.arange(len(node)) - np.searchsorted(node, node)
    node, near = node[rank < k], near[rank < k]
    return np.split(near, np.searchsorted(node, np.arange(1, n)))


def _or_opt(geo: _Geometry, order, entry, start: complex, group, is_outline, t_end,
            nbrs: list[np.ndarray], max_block: int = 3):
    """Move blocks of 1..max_block consecutive paths next to one of the nearest neighbours of
    their first or last path (optionally reversed) where that shortens travel and keeps
    every inner feature before its part's outline; sweeps until no move helps or time is up."""
    n = len(order)
    if n < 3:
        return order, entry
    order, entry = order.copy(), entry.copy()
    E, X = geo.ends(order, entry)
    pos = np.empty(len(geo.closed), dtype=int)
    pos[order] = np.arange(n)
    precedence = bool((group >= 0).any())
    # don't-look bits per block length: a block start with no gain is skipped until a move
    # changes its surroundings
    active = np.ones((max_block + 1, len(geo.closed)), dtype=bool)
    improved = True
    steps = 0
    while improved and time.perf_counter() < t_end:
        improved = False
        for L in range(1, max_block + 1):
            i = 0
            while i + L <= n:
                steps += 1
                if (steps & 63) == 0 and time.perf_counter() > t_end:
                    return order, entry
                if not active[L, order[i]]:
                    i += 1
                    continue
                first, last = E[i], X[i + L - 1]
                prev = start if i == 0 else X[i - 1]
                gain = abs(prev - first)
                if i + L < n:
                    gain += abs(last - E[i + L]) - abs(prev - E[i + L])
                if gain <= 1e-9:
                    active[L, order[i]] = False
                    i += 1
                    continue
                pc = pos[np.concatenate([nbrs[order[i]], nbrs[order[i + L - 1]]])]
                # gap a: between positions a and a + 1 (a = -1: before the first); a in
                # [i - 1, i + L - 1] is the block's own place or inside it
                gaps = np.concatenate([pc - 1, pc])
                gaps = np.unique(gaps[(gaps < i - 1) | (gaps > i + L - 1)])
                if len(gaps) == 0:
                    active[L, order[i]] = False
                    i += 1
                    continue
                A = np.where(gaps < 0, start, X[np.maximum(gaps, 0)])
                has_b = gaps + 1 < n
                B = E[np.minimum(gaps + 1, n - 1)]
                ab = np.where(has_b, np.abs(A - B), 0.0)
                fwd = np.abs(A - first) + np.where(has_b, np.abs(last - B), 0.0) - ab
                rev = np.abs(A - last) + np.where(has_b, np.abs(first - B), 0.0) - ab
                if precedence:
                    lo, hi, can_rev = _block_window(order, pos, i, L, group, is_outline)
                    ok = (gaps >= lo) & (gaps <= hi)
                    fwd = np.where(ok, fwd, np.inf)
                    rev = np.where(ok & can_rev, rev, np.inf)
                kf, kr = int(np.argmin(fwd)), int(np.argmin(rev))
                reverse = bool(rev[kr] < fwd[kf])
                best, a = (rev[kr], int(gaps[kr])) if reverse else (fwd[kf], int(gaps[kf]))
                if best - gain >= -1e-9:
                    active[L, order[i]] = False
                    i += 1
                    continue
                touched = [order[max(i - 1, 0)], order[min(i + L, n - 1)], order[i], order[i + L - 1],
                           order[max(a, 0)], order[min(a + 1, n - 1)]]
                blk = slice(i, i + L)
                bo, be, bE, bX = order[blk], entry[blk].copy(), E[blk], X[blk]
                if reverse:
                    bo, be, bE, bX = bo[::-1], be[::-1].copy(), bX[::-1], bE[::-1]
                    flip = ~geo.closed[bo]
                    be[flip] = 1 - be[flip]
                rest = np.concatenate([np.arange(0, i), np.arange(i + L, n)])
                q = a + 1 if a < i else a + 1 - L          # where the block goes in `rest`
                head, tail = rest[:q], rest[q:]
                order = np.concatenate([order[head], bo, order[tail]])
                entry = np.concatenate([entry[head], be, entry[tail]])
                E = np.concatenate([E[head], bE, E[tail]])
                X = np.concatenate([X[head], bX, X[tail]])
                pos[order] = np.arange(n)
                for v in touched:                  # and the blocks that start just before
                    p = pos[v]
                    active[:, order[max(p - max_block, 0):p + 1]] = True
                improved = True
    return order, entry


def _block_window(order, pos, i, L, group, is_outline):
    """(lo, hi, can_reverse): the gaps a (between positions a and a + 1) where the block of
    positions [i, i + L) may go without an inner feature coming after its outline."""
    blk = order[i:i + L]
    blk_g, blk_o = group[blk], is_outline[blk]
    lo, hi = -1, len(order) - 1
    can_rev = True
    if not (blk_g >= 0).any():
        return lo, hi, can_rev
    g = group[order]
    o = is_outline[order]
    for gg in set(blk_g[blk_g >= 0].tolist()):
        feats_in = bool(np.any((blk_g == gg) & ~blk_o))
        outline_in = bool(np.any((blk_g == gg) & blk_o))
        if feats_in and outline_in:
            can_rev = False
        where = np.flatnonzero(g == gg)
        outside = where[(where < i) | (where >= i + L)]
        if feats_in and not outline_in:
            op = outside[o[outside]]
            if len(op):
                hi = min(hi, int(op[0]) - 1)        # stay before the outline
        if outline_in:
            fp = outside[~o[outside]]
            if len(fp):
                lo = max(lo, int(fp.max()))         # stay after the last feature
    return lo, hi, can_rev


def _reenter(geo: _Geometry, order, entry, start: complex):
    """Re-choose each closed path's entry vertex (and each open path's direction) for the
    neighbours it has now, minimising |prev exit - entry| + |exit - next entry|: all even
    positions at once (their neighbours are odd and stay put), then all odd ones; twice."""
    n = len(order)
    entry = entry.copy()
    closed = geo.closed[order]
    for _sweep in range(2):
        for parity in (0, 1):
            E, X = geo.ends(order, entry)
            ks = np.arange(parity, n, 2)
            prev = np.where(ks == 0, start, X[np.maximum(ks - 1, 0)])
            has_next = ks + 1 < n
            nxt = E[np.minimum(ks + 1, n - 1)]
            ko = ks[~closed[ks]]
            if len(ko):
                pv, nx, hn = prev[~closed[ks]], nxt[~closed[ks]], has_next[~closed[ks]]
                a, b = geo.p0[order[ko]], geo.p1[order[ko]]
                fwd = np.abs(pv - a) + np.where(hn, np.abs(b - nx), 0.0)
                rev = np.abs(pv - b) + np.where(hn, np.abs(a - nx), 0.0)
                entry[ko] = (rev < fwd - 1e-12).astype(entry.dtype)
            for k, pv, nx, hn in zip(ks[closed[ks]], prev[closed[ks]], nxt[closed[ks]], has_next[closed[ks]]):
                i = order[k]
                v = geo.vertices[geo.offset[i]:geo.offset[i] + geo.count[i]]
                d = np.abs(v - pv) + (np.abs(v - nx) if hn else 0.0)
                entry[k] = int(np.argmin(d))
    return entry
