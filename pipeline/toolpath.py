"""Toolpath types shared by nesting and the machine writers, and the cut-order optimiser.

Units: millimetres. Frame: a sheet's own, origin at its bottom-left corner, x to the right,
y up; angles in degrees, counter-clockwise. A part's geometry is in its own frame until it is
placed: the placed point is R(rotation_deg) @ p + (x, y), rotation about the part frame's origin.

`machines/` imports these types and nothing else from `pipeline/`; the label font lives in
`machines/font.py`, so `sheet_toolpath` takes the text-to-strokes function as an argument.

Cut order (`order_paths`): every inner feature of a part (holes, score lines, labels, marks)
comes before the outline that frees it; within that rule, travel is kept short by a nearest
neighbour tour (closed contours entered at their nearest vertex, open paths from either end)
improved by 2-opt segment reversals and re-chosen entry points.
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
    """The unordered paths of one (placed) part: holes, score lines, label strokes, outline."""
    paths = [Path("cut", h, True, part.id, "hole") for h in part.holes]
    for s in part.score:
        paths.append(Path("score", s, False, part.id, "score"))
    for mark in part.meta.get("marks", ()):
        paths.append(Path("score", mark, False, part.id, "mark"))
    if part.labels:
        if text_strokes is None:
            raise ToolpathError(f"part {part.id} has labels: pass text_strokes "
                                "(machines.font.label_strokes) to draw them")
        for label in part.labels:
            for stroke in text_strokes(label):
                paths.append(Path("label", stroke, False, part.id, "label"))
    paths.append(Path("cut", part.outline, True, part.id, "outline"))
    return paths


def sheet_toolpath(sheet: Sheet, *, text_strokes: TextStrokes | None = None,
                   start: tuple[float, float] = (0.0, 0.0), optimise: bool = True,
                   time_limit_s: float = 2.0) -> Toolpath:
    """The ordered paths of a sheet: inner features before the outline that frees a part,
    travel kept short (nearest neighbour, then 2-opt unless `optimise` is False)."""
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
                two_opt: bool = True, time_limit_s: float = 2.0) -> list[Path]:
    """Reorder (and re-enter or reverse) paths for short travel, inner features before outlines.

    Closed paths may start at any of their vertices and open paths may be reversed; the shape
    of every path is unchanged. Returns new Path objects.
    """
    paths = list(paths)
    n = len(paths)
    if n == 0:
        return []
    t_end = time.perf_counter() + max(time_limit_s, 0.0)
    start = np.asarray(start, dtype=float)
    group, is_outline = _precedence(paths)
    order, entry = _nearest_neighbour(paths, start, group, is_outline)
    if two_opt:
        order, entry = _improve(paths, order, entry, start, group, is_outline, t_end)
    out = []
    for i, e in zip(order, entry):
        p = paths[i]
        if p.closed:
            pts = np.roll(p.points, -int(e), axis=0)
        else:
            pts = p.points[::-1] if e else p.points
        out.append(Path(p.layer, pts, p.closed, p.part_id, p.role))
    return out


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


def _endpoints(paths, order, entry):
    E = np.empty((len(order), 2))
    X = np.empty((len(order), 2))
    for k, (i, e) in enumerate(zip(order, entry)):
        p = paths[i]
        if p.closed:
            E[k] = X[k] = p.points[e]
        elif e:
            E[k], X[k] = p.points[-1], p.points[0]
        else:
            E[k], X[k] = p.points[0], p.points[-1]
    return E, X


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


def _tour_cost(E, X, start) -> float:
    prev = np.vstack([start, X[:-1]])
    return float(np.sum(np.linalg.norm(E - prev, axis=1)))


def _improve(paths, order, entry, start, group, is_outline, t_end):
    order = order.copy()
    entry = entry.copy()
    best_cost = _tour_cost(*_endpoints(paths, order, entry), start)
    for _round in range(8):
        order, entry = _two_opt(paths, order, entry, start, group, is_outline, t_end)
        order, entry = _or_opt(paths, order, entry, start, group, is_outline, t_end)
        entry = _reenter(paths, order, entry, start)
        cost = _tour_cost(*_endpoints(paths, order, entry), start)
        if cost >= best_cost - 1e-9 or time.perf_counter() > t_end:
            best_cost = min(cost, best_cost)
            break
        best_cost = cost
    return order, entry


def _two_opt(paths, order, entry, start, group, is_outline, t_end):
    """Segment reversals that shorten travel and keep the precedence (first improvement)."""
    n = len(order)
    if n < 2:
        return order, entry
    E, X = _endpoints(paths, order, entry)
    closed = np.array([paths[i].closed for i in order])
    improved = True
    while improved and time.perf_counter() < t_end:
        improved = False
        jmax = _jmax(order, group, is_outline)
        for i in range(n):
            jm = int(jmax[i])
            if jm < i:
                continue
            P = start if i == 0 else X[i - 1]
            js = np.arange(i, jm + 1)
            nxt_ok = js + 1 < n
            Enext = E[np.minimum(js + 1, n - 1)]
            old = np.linalg.norm(P - E[i]) + np.where(nxt_ok, np.linalg.norm(X[js] - Enext, axis=1), 0.0)
            new = np.linalg.norm(P - X[js], axis=1) + np.where(nxt_ok, np.linalg.norm(E[i] - Enext, axis=1), 0.0)
            delta = new - old
            k = int(np.argmin(delta))
            if delta[k] < -1e-9:
                j = int(js[k])
                seg = slice(i, j + 1)
                order[seg] = order[seg][::-1].copy()
                flip = entry[seg][::-1].copy()
                c = closed[seg][::-1].copy()
                flip[~c] = 1 - flip[~c]
                entry[seg] = flip
                closed[seg] = c
                E[seg], X[seg] = X[seg][::-1].copy(), E[seg][::-1].copy()
                jmax = _jmax(order, group, is_outline)
                improved = True
            if time.perf_counter() > t_end:
                break
    return order, entry


def _or_opt(paths, order, entry, start, group, is_outline, t_end, max_block: int = 3):
    """Move blocks of 1..max_block consecutive paths elsewhere (optionally reversed) where
    that shortens travel and keeps every inner feature before its part's outline."""
    n = len(order)
    if n < 3:
        return order, entry
    closed_of = np.array([p.closed for p in paths])
    E, X = _endpoints(paths, order, entry)
    improved = True
    while improved and time.perf_counter() < t_end:
        improved = False
        for L in range(1, max_block + 1):
            i = 0
            while i + L <= n:
                if time.perf_counter() > t_end:
                    return order, entry
                blk = slice(i, i + L)
                prev = start if i == 0 else X[i - 1]
                has_next = i + L < n
                gain = np.linalg.norm(prev - E[i])
                if has_next:
                    gain += np.linalg.norm(X[i + L - 1] - E[i + L]) - np.linalg.norm(prev - E[i + L])
                rest = np.concatenate([np.arange(0, i), np.arange(i + L, n)])
                m = len(rest)
                # gaps q = 0..m: between exit A[q] and entry B[q] of the sequence without the block
                A = np.vstack([start[None, :], X[rest]])
                B = np.vstack([E[rest], np.full((1, 2), np.nan)])
                has_b = np.arange(m + 1) < m
                ab = np.where(has_b, np.linalg.norm(A - np.nan_to_num(B), axis=1), 0.0)
                bE = np.where(has_b, np.linalg.norm(X[i + L - 1] - np.nan_to_num(B), axis=1), 0.0)
                fwd = np.linalg.norm(A - E[i], axis=1) + bE - ab
                bR = np.where(has_b, np.linalg.norm(E[i] - np.nan_to_num(B), axis=1), 0.0)
                rev = np.linalg.norm(A - X[i + L - 1], axis=1) + bR - ab
                qlo, qhi, can_rev = _insert_window(order, i, L, group, is_outline, m)
                q = np.arange(m + 1)
                ok = (q >= qlo) & (q <= qhi) & (q != i)
                fwd = np.where(ok, fwd, np.inf)
                rev = np.where(ok & can_rev, rev, np.inf)
                kf, kr = int(np.argmin(fwd)), int(np.argmin(rev))
                best, q_best, reverse = (fwd[kf], kf, False) if fwd[kf] <= rev[kr] else (rev[kr], kr, True)
                if best - gain < -1e-9:
                    block_o = order[blk].copy()
                    block_e = entry[blk].copy()
                    bE, bX = E[blk].copy(), X[blk].copy()
                    if reverse:
                        block_o = block_o[::-1]
                        block_e = block_e[::-1]
                        flip = ~closed_of[block_o]
                        block_e[flip] = 1 - block_e[flip]
                        bE, bX = bX[::-1], bE[::-1]
                    ro, re_, rE, rX = order[rest], entry[rest], E[rest], X[rest]
                    order = np.concatenate([ro[:q_best], block_o, ro[q_best:]])
                    entry = np.concatenate([re_[:q_best], block_e, re_[q_best:]])
                    E = np.concatenate([rE[:q_best], bE, rE[q_best:]])
                    X = np.concatenate([rX[:q_best], bX, rX[q_best:]])
                    improved = True
                else:
                    i += 1
    return order, entry


def _insert_window(order, i, L, group, is_outline, m):
    """Gaps q (in the sequence without block [i, i+L)) where the block may go, and whether it
    may go reversed, under the rule: a part's inner features before its outline."""
    g = group[order]
    o = is_outline[order]
    blk_g, blk_o = g[i:i + L], o[i:i + L]
    pos_r = np.concatenate([np.arange(0, i), np.full(L, -1), np.arange(i, m)])
    qlo, qhi = 0, m
    can_rev = True
    for gg in set(blk_g[blk_g >= 0].tolist()):
        feats_in = bool(np.any((blk_g == gg) & ~blk_o))
        outline_in = bool(np.any((blk_g == gg) & blk_o))
        if feats_in and outline_in:
            can_rev = False
        where = np.flatnonzero(g == gg)
        outside = where[(where < i) | (where >= i + L)]
        if feats_in and not outline_in:
            op = [k for k in outside if o[k]]
            if op:
                qhi = min(qhi, int(pos_r[op[0]]))
        if outline_in:
            fp = [k for k in outside if not o[k]]
            if fp:
                qlo = max(qlo, int(pos_r[max(fp)]) + 1)
    return qlo, qhi, can_rev


def _reenter(paths, order, entry, start):
    """Re-choose each closed path's entry vertex (and each open path's direction) for the
    neighbours it has now: minimise |prev exit - entry| + |exit - next entry|."""
    entry = entry.copy()
    for _sweep in range(2):
        E, X = _endpoints(paths, order, entry)
        for k, i in enumerate(order):
            p = paths[i]
            prev = start if k == 0 else X[k - 1]
            nxt = E[k + 1] if k + 1 < len(order) else None
            if p.closed:
                d = np.linalg.norm(p.points - prev, axis=1)
                if nxt is not None:
                    d = d + np.linalg.norm(p.points - nxt, axis=1)
                e = int(np.argmin(d))
                entry[k] = e
                E[k] = X[k] = p.points[e]
            else:
                a, b = p.points[0], p.points[-1]
                fwd = np.linalg.norm(prev - a) + (np.linalg.norm(b - nxt) if nxt is not None else 0.0)
                rev = np.linalg.norm(prev - b) + (np.linalg.norm(a - nxt) if nxt is not None else 0.0)
                entry[k] = 1 if rev < fwd - 1e-12 else 0
                E[k], X[k] = (b, a) if entry[k] else (a, b)
    return entry
