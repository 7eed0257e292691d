"""Principal strips: the quads of each row glued into planar strips (paper section 5).

Units: mm in the plane; (x, y) right-handed and seen from the surface's normal side
(n = r_u x r_v normalised), like the unfolded quads; angles in radians.

A maximum principal strip runs between two neighbouring max lines: its quads are glued along
their min edges; a minimum principal strip is glued along max edges (paper 5, Fig. 13 c, d).

Rows (topology, `find_rows`). For a family F let g be the other kind (the gluing kind).

- A *side* of a patch is a run of consecutive edges of kind g, continued only across corners
  whose target is pi (a T-junction's straight side, a two-sided patch's split point): a
  four-sided patch has two sides (its two g edges), a two-sided lens, a three-sided patch and
  a patch with a boundary edge opposite its g edge have one.
- A patch with one or two sides uses them all as its *ports*; with three or more sides (N-sided
  patches at junctions) the two most nearly opposite ones (outward normals of their chords in
  the unfolded quad closest to antiparallel).
- Across a port a patch chooses the neighbour with which it shares the most length (a side
  with several neighbours is the long side of a T-junction). Two patches are linked when each
  chooses the other over the same edges. Every patch then has at most two links, so the rows
  are paths and cycles; every patch is in exactly one row of each family (none is dropped:
  a patch without links is a one-quad strip).
- A path ends where a patch has no further port (two-sided lens, three-sided and boundary
  patches: reason "end"), where its port has no neighbour ("border"), or where the neighbour
  chose another patch ("junction": two strips merge into one at an N-sided patch). Its first
  quad is the end with the smaller patch id.
- A cycle (closed strips on the ellipsoid and the cyclide) is cut open at one link, chosen by
  (fewest pieces after the overlap splits below, then no seam vertex shared with a seam of a
  strip already cut, so neighbouring rings are cut at staggered places and the shell stays
  connected, then the shortest cut edge).

Gluing (geometry, per family on its own layer's quads). Consecutive quads are joined by the
rigid motion that best maps the shared edge samples of one quad onto the other's (2D Procrustes
without reflection). A shared edge is the same flattened curve in both quads, so for one edge
the motion is exact to round-off; a side made of the two halves of a split curve (two-sided
patches) is fitted in the least-squares sense. With an elongation delta > 0 (woven, paper 5.2)
each quad is lengthened by delta/2 across each of its two ports: between two glued quads a band
of width delta (the shared edge swept along the outward normal of its chord), and delta/2
beyond a free port at either end of a piece.

Self-overlap. A piece never overlaps itself in the plane (shapely intersection areas of any two
of its quads and bands that are not glued to each other; slivers where two quads meet at a
vertex do not count). A path is split into the fewest overlap-free runs of consecutive quads,
the longest run as short as possible (dynamic programming; a sub-run of a valid run is valid);
closed strips try every cut.
Pieces are named after the strip with a letter: X3a, X3b, ...; quad numbers run on across them.

Names: max strips "X<k>", min strips "N<k>", numbered by a walk over neighbouring strips of the
family; quads "X3.7" = strip X3, quad 7 along it.
"""
from __future__ import annotations

import math
import string
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Literal

import numpy as np

from .errors import GeometryError
from .flatten import FlatEdges
from .patch_types import Patch
from .unfold import Quad, Quads

if TYPE_CHECKING:
    from .assembly import Reconstruction
    from .materials import Material
    from .toolpath import Part

Family = Literal["max", "min"]
FAMILIES: tuple[str, ...] = ("max", "min")
GLUE_KIND = {"max": "min", "min": "max"}
PREFIX = {"max": "X", "min": "N"}
PI = math.pi


@dataclass(frozen=True)
class Tolerances:
    """Settings of strip building, in one place."""
    straight_corner_rad: float = 0.35     # consecutive g edges form one side across a corner this close to pi
    overlap_rel: float = 1e-6             # overlap area counted, relative to the smaller quad's area ...
    overlap_abs_mm2: float = 1e-4         # ... and at least this (mm^2)
    overlap_width_mm: float = 0.05        # ... and wider than this (2 area / perimeter): a sliver
                                          # where two quads meet at a vertex is no overlap
    vertex_merge_rel: float = 1e-7        # edge ends closer than this * model size are one vertex
    union_close_mm: float = 1e-3          # gaps this small between glued quads are closed in the outline
    outline_clean_mm: float = 1e-4        # outline vertices this close merge (far below any machine unit),
                                          # so a part stays a valid polygon when it is rotated and moved


TOL = Tolerances()


# ---------------------------------------------------------------- small complex-number helpers

def _c(points: np.ndarray) -> np.ndarray:
    return points[:, 0] + 1j * points[:, 1]


def _xy(z: np.ndarray) -> np.ndarray:
    return np.column_stack([z.real, z.imag])


@dataclass(frozen=True)
class Motion:
    """A rigid motion of the plane z -> rot z + shift (complex, |rot| = 1)."""
    rot: complex = 1.0 + 0.0j
    shift: complex = 0.0j

    def __call__(self, z):
        return self.rot * z + self.shift

    def then(self, outer: "Motion") -> "Motion":
        """outer after self."""
        return Motion(outer.rot * self.rot, outer.rot * self.shift + outer.shift)

    def inverse(self) -> "Motion":
        r = 1.0 / self.rot
        return Motion(r, -r * self.shift)

    def points(self, pts: np.ndarray) -> np.ndarray:
        """(n, 2) points moved."""
        return _xy(self(_c(np.asarray(pts, float))))

    def vector(self, v: np.ndarray) -> np.ndarray:
        """(n, 2) or (2,) directions turned (no shift)."""
        v = np.asarray(v, float)
        z = self.rot * (v[..., 0] + 1j * v[..., 1])
        return np.stack([z.real, z.imag], -1)

    @property
    def angle(self) -> float:
        return math.atan2(self.rot.imag, self.rot.real)


def procrustes(src: np.ndarray, dst: np.ndarray) -> Motion:
    """The rigid motion (no reflection) minimising sum |M(src) - dst|^2; src, dst complex (m,)."""
    cs, cd = src.mean(), dst.mean()
    h = np.sum(np.conj(src - cs) * (dst - cd))
    rot = h / abs(h) if abs(h) > 0 else 1.0 + 0.0j
    return Motion(rot, cd - rot * cs)


# ---------------------------------------------------------------- quad pieces

def edge_points(quad: Quad, k: int) -> np.ndarray:
    """(m, 2) samples of edge k of a quad in the patch's traversal order, both corners included."""
    es = quad.edge_starts
    n_out = len(quad.outline)
    idx = np.r_[np.arange(es[k], es[k + 1]), es[k + 1] % n_out]
    return quad.outline[idx]


def side_points(quad: Quad, occ: Sequence[int]) -> np.ndarray:
    """(m, 2) samples along consecutive edges `occ` of a quad, traversal order."""
    parts = [edge_points(quad, k) for k in occ]
    return np.vstack([parts[0]] + [p[1:] for p in parts[1:]])


def side_chord(quad: Quad, occ: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(start, end) corners (2,) of a side in traversal order."""
    n = len(quad.corners)
    return quad.corners[occ[0]], quad.corners[(occ[-1] + 1) % n]


def outward_normal(quad: Quad, occ: Sequence[int]) -> np.ndarray:
    """(2,) unit outward normal of a side's chord (quads are counter-clockwise)."""
    a, b = side_chord(quad, occ)
    d = b - a
    L = float(np.hypot(*d))
    if L <= 0:
        raise GeometryError(f"patch {quad.id}: side {tuple(occ)} has a zero chord")
    return np.array([d[1], -d[0]]) / L


# ---------------------------------------------------------------- topology

@dataclass(frozen=True)
class Link:
    """Two consecutive patches a -> b of a row glued across shared edges (indices into the
    patch list). occ_a, occ_b: occurrence indices of the shared edges in a and b (same order
    as edge_ids); side_a, side_b: the whole ports they belong to (traversal order)."""
    a: int
    b: int
    edge_ids: tuple[int, ...]
    occ_a: tuple[int, ...]
    occ_b: tuple[int, ...]
    side_a: tuple[int, ...]
    side_b: tuple[int, ...]
    length_mm: float

    def reversed(self) -> "Link":
        return Link(self.b, self.a, self.edge_ids, self.occ_b, self.occ_a, self.side_b, self.side_a,
                    self.length_mm)


@dataclass(frozen=True)
class Row:
    """A row of patches of one family: `patches` (indices) in order, links[k] joins patches[k]
    and patches[k + 1] (a closed row has one more, last -> first). head/tail: the free port
    (occurrence indices) of the first / last patch of an open row, or None; ends: why each
    end is there ("end" | "border" | "junction", "closed" for both ends of a cycle)."""
    family: str
    patches: tuple[int, ...]
    links: tuple[Link, ...]
    closed: bool
    head: tuple[int, ...] | None = None
    tail: tuple[int, ...] | None = None
    ends: tuple[str, str] = ("end", "end")


def patch_sides(patch: Patch, glue_kind: str, tol: Tolerances = TOL) -> list[tuple[int, ...]]:
    """Runs of consecutive edges of `glue_kind` (occurrence indices, traversal order), joined
    only across corners with target near pi."""
    n = patch.n
    g = [e.kind == glue_kind for e, _ in patch.edges]
    if not any(g):
        return []
    straight = np.abs(np.asarray(patch.corner_targets) - PI) < tol.straight_corner_rad
    joined = [g[k - 1] and g[k] and bool(straight[k]) for k in range(n)]   # corner k joins k-1 and k
    if all(joined):
        return [tuple(range(n))]
    start = next(k for k in range(n) if not joined[k])
    sides: list[tuple[int, ...]] = []
    cur: list[int] = []
    for j in range(n):
        k = (start + j) % n
        if not joined[k] and cur:
            sides.append(tuple(cur))
            cur = []
        if g[k]:
            cur.append(k)
    if cur:
        sides.append(tuple(cur))
    return sides


def _edge_users(patches: Sequence[Patch]) -> dict[int, list[tuple[int, int]]]:
    users: dict[int, list[tuple[int, int]]] = {}
    for i, p in enumerate(patches):
        for k, (e, _) in enumerate(p.edges):
            users.setdefault(e.id, []).append((i, k))
    return users


def _ports(patch: Patch, quad: Quad | None, glue_kind: str, tol: Tolerances) -> list[tuple[int, ...]]:
    sides = patch_sides(patch, glue_kind, tol)
    if len(sides) <= 2 or quad is None:
        return sides[:2]
    normals = [outward_normal(quad, s) for s in sides]
    best, pair = 2.0, (0, 1)
    for i in range(len(sides)):
        for j in range(i + 1, len(sides)):
            d = float(normals[i] @ normals[j])
            if d < best - 1e-12:
                best, pair = d, (i, j)
    return [sides[pair[0]], sides[pair[1]]]


def find_rows(patches: Sequence[Patch], family: Family, *, quads: Sequence[Quad | None],
              lengths: dict[int, float], tol: Tolerances = TOL) -> list[Row]:
    """The rows of `family` (module docstring). quads[i]: the unfolded quad of patches[i]
    (None where the unfolding failed: such a patch is a strip of its own and links to none);
    lengths: edge id -> flattened length (mm), to choose between neighbours."""
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    g = GLUE_KIND[family]
    users = _edge_users(patches)
    ports = [_ports(p, quads[i], g, tol) for i, p in enumerate(patches)]
    usable = [q is not None for q in quads]
    # choice across each port: (neighbour, edge ids, my occurrences, their occurrences)
    choice: dict[tuple[int, int], tuple[int, tuple[int, ...], tuple[int, ...], tuple[int, ...]]] = {}
    has_neighbour: dict[tuple[int, int], bool] = {}
    for i, p in enumerate(patches):
        for pi_, side in enumerate(ports[i]):
            cand: dict[int, list[tuple[int, int, int]]] = {}
            for k in side:
                e = p.edges[k][0]
                for j, kj in users.get(e.id, []):
                    if j != i:
                        cand.setdefault(j, []).append((e.id, k, kj))
            has_neighbour[i, pi_] = bool(cand)
            if not usable[i]:
                continue
            cand = {j: v for j, v in cand.items() if usable[j]}
            if not cand:
                continue
            j = max(cand, key=lambda j: (sum(lengths.get(eid, 0.0) for eid, _, _ in cand[j]), -j))
            items = sorted(cand[j])
            choice[i, pi_] = (j, tuple(t[0] for t in items), tuple(t[1] for t in items),
                              tuple(t[2] for t in items))
    # mutual choices become links: link_of[(i, port)] = (j, port_j, Link i -> j)
    link_of: dict[tuple[int, int], tuple[int, int, Link]] = {}
    for (i, pi_), (j, eids, occ_i, occ_j) in choice.items():
        for pj, side_j in enumerate(ports[j]):
            back = choice.get((j, pj))
            if back is not None and back[0] == i and set(back[1]) == set(eids):
                length = float(sum(lengths.get(eid, 0.0) for eid in eids))
                link_of[i, pi_] = (j, pj, Link(i, j, eids, occ_i, occ_j, ports[i][pi_], side_j, length))
                break

    def linked(i: int) -> list[int]:
        return [pi_ for pi_ in range(len(ports[i])) if (i, pi_) in link_of]

    def free_end(i: int, used: set[int]) -> tuple[tuple[int, ...] | None, str]:
        free = [pi_ for pi_ in range(len(ports[i])) if pi_ not in used]
        if not free:
            return None, "end"
        pi_ = free[0]
        return ports[i][pi_], ("junction" if has_neighbour.get((i, pi_)) else "border")

    rows: list[Row] = []
    seen = np.zeros(len(patches), bool)
    # open rows: start at every patch with fewer than two links
    for start in range(len(patches)):
        if seen[start] or len(linked(start)) == 2:
            continue
        seq, links = [start], []
        seen[start] = True
        out = linked(start)
        cur, port = start, (out[0] if out else None)
        used_first = {port} if port is not None else set()
        last_in = None
        while port is not None:
            j, pj, link = link_of[cur, port]
            seq.append(j)
            links.append(link)
            seen[j] = True
            others = [q for q in linked(j) if q != pj]
            last_in = pj
            cur, port = j, (others[0] if others else None)
        # free ports at both ends
        head, why_head = free_end(start, used_first)
        if len(seq) == 1:
            used_tail = set(used_first) | ({ports[start].index(head)} if head is not None else set())
            tail, why_tail = free_end(start, used_tail)
        else:
            tail, why_tail = free_end(cur, {last_in})
        row = Row(family, tuple(seq), tuple(links), False, head, tail, (why_head, why_tail))
        if len(seq) > 1 and seq[-1] < seq[0]:
            row = _reverse_open(row)
        rows.append(row)
    # the rest are cycles
    for start in range(len(patches)):
        if seen[start]:
            continue
        seq, links = [start], []
        seen[start] = True
        cur, port = start, linked(start)[0]
        while True:
            j, pj, link = link_of[cur, port]
            links.append(link)
            if j == start:
                break
            seq.append(j)
            seen[j] = True
            cur, port = j, [q for q in linked(j) if q != pj][0]
        row = Row(family, tuple(seq), tuple(links), True, None, None, ("closed", "closed"))
        if len(seq) > 2 and seq[-1] < seq[1]:
            row = _reverse_cycle(row)
        rows.append(row)
    return rows


def _reverse_open(row: Row) -> Row:
    return Row(row.family, row.patches[::-1], tuple(l.reversed() for l in row.links[::-1]), False,
               row.tail, row.head, (row.ends[1], row.ends[0]))


def _reverse_cycle(row: Row) -> Row:
    """The same cycle run the other way, still starting at patches[0]."""
    n = len(row.patches)
    pats = (row.patches[0],) + row.patches[1:][::-1]
    # old link k joins k -> k+1; new link m joins pats[m] -> pats[m+1] = old link (n-1-m) reversed
    links = tuple(row.links[(n - 1 - m) % n].reversed() for m in range(n))
    return Row(row.family, pats, links, True, None, None, row.ends)


def rotate_cycle(row: Row, start: int) -> Row:
    """A closed row starting at position `start` (the cut then lies between start-1 and start)."""
    n = len(row.patches)
    pats = tuple(row.patches[(start + m) % n] for m in range(n))
    links = tuple(row.links[(start + m) % n] for m in range(n))
    return Row(row.family, pats, links, True, None, None, row.ends)


# ---------------------------------------------------------------- results

@dataclass(frozen=True, eq=False)
class StripQuad:
    """One quad placed in its piece. patch: patch id; index: position in the patch list;
    number: 1, 2, ... along the whole strip; motion: unfold frame -> piece frame;
    outline (K, 2), corners (N, 2): placed; axis (2,): unit direction along the strip in the
    unfold frame; ports_in / ports_out: the sides glued to the previous / next quad or free at
    an end (occurrence indices), None where the quad has no such port; side_mm: the quad's
    share of the strip's centre line (half the length of its edges of the strip's own kind)."""
    patch: int
    index: int
    number: int
    motion: Motion
    outline: np.ndarray
    corners: np.ndarray
    axis: np.ndarray
    port_in: tuple[int, ...] | None
    port_out: tuple[int, ...] | None
    side_mm: float
    quad: Quad = field(repr=False)

    @property
    def direction(self) -> np.ndarray:
        """(2,) unit direction along the strip in the piece frame."""
        return self.motion.vector(self.axis)


@dataclass(frozen=True, eq=False)
class FreeSide:
    """A port of a piece's end quad that is not glued in the piece: quad position in the piece,
    the quad's side there (m, 2, piece frame; an end band lies beyond it), and the patch index
    across it (None: a free border)."""
    position: int
    occ: tuple[int, ...]
    points: np.ndarray
    neighbour: int | None
    reason: str        # "cut" | "split" | "junction" | "border" | "end"


@dataclass(frozen=True, eq=False)
class StripPiece:
    """One planar piece of a strip (a part to cut), in its own frame: long axis along +x,
    quad 1 on the left, bounding box from the origin. outline (n, 2) counter-clockwise, holes; quads in order;
    bands: elongation bands (closed (m, 2)); joints: the glue lines inside the piece ((m, 2)
    polylines, both copies where a band lies between two quads); splits: straight (2, 2)
    segments across the piece where it may be cut again (the joints' chords, or the bands'
    middles); free: ports at its two ends; centre_line_mm: length along the strip (quad
    shares + bands); elongation_mm: the bands' part of it."""
    id: str
    strip: str
    family: str
    quads: tuple[StripQuad, ...]
    bands: tuple[np.ndarray, ...]
    joints: tuple[np.ndarray, ...]
    splits: tuple[np.ndarray, ...]
    free: tuple[FreeSide, ...]
    outline: np.ndarray
    holes: tuple[np.ndarray, ...]
    centre_line_mm: float
    elongation_mm: float
    overlap_mm2: float = 0.0


@dataclass(frozen=True, eq=False)
class Strip:
    """A strip: a whole row of one family, in one or more pieces. cut: for a closed row, the
    patch ids either side of the cut (last, first); splits: how many extra pieces the overlap
    check made."""
    id: str
    family: str
    row: Row
    pieces: tuple[StripPiece, ...]
    closed: bool
    cut: tuple[int, int] | None
    splits: int

    @property
    def quads(self) -> tuple[StripQuad, ...]:
        return tuple(q for p in self.pieces for q in p.quads)

    @property
    def centre_line_mm(self) -> float:
        return float(sum(p.centre_line_mm for p in self.pieces))

    def __len__(self) -> int:
        return len(self.row.patches)


# ---------------------------------------------------------------- layout of a row

class _Layout:
    """Placements of a row's quads unrolled along the chain (twice round for a cycle, so that
    every run of n consecutive quads is one stretch of it) and the overlaps among them.

    Elements: quad p and band p (between quads p and p + 1, only with an elongation). A piece
    [s, e] holds quads s..e and bands s..e-1. Two elements that are not glued to each other
    and overlap forbid every piece holding both: s <= L and e >= H, L the lower and H the upper
    position they need. `reach[H]` keeps the largest such L, so a piece [s, e] is free of
    overlaps exactly when reach[q] < s for every q in (s, e].
    """

    def __init__(self, row: Row, quads: Sequence[Quad], delta: float, tol: Tolerances):
        import shapely
        self.row, self.quads, self.delta, self.tol = row, quads, float(delta), tol
        self.n = n = len(row.patches)
        self.rel: list[Motion] = []      # link k: frame of quad k+1 -> frame of quad k
        self.band_local: list[np.ndarray | None] = []
        for lk in row.links:
            qa, qb = quads[lk.a], quads[lk.b]
            dst = np.concatenate([_c(edge_points(qa, k)) for k in lk.occ_a])
            # the shared edge runs the other way in b: its samples match a's reversed, edge by edge
            src = np.concatenate([_c(edge_points(qb, k))[::-1] for k in lk.occ_b])
            m = procrustes(src, dst)
            band = None
            if self.delta > 0:
                nrm = outward_normal(qa, lk.side_a)
                m = m.then(Motion(1.0, self.delta * complex(nrm[0], nrm[1])))
                pts = side_points(qa, lk.side_a)
                band = np.vstack([pts, (pts + self.delta * nrm)[::-1]])
            self.rel.append(m)
            self.band_local.append(band)
        self.M = 2 * n if row.closed else n
        self._placed: list[Motion] = [Motion()]
        for k in range(self.M - 1):
            self._placed.append(self.rel[k % len(self.rel)].then(self._placed[k]))
        areas = [abs(quads[i].area_2d) for i in row.patches]
        self.min_area = float(min(areas)) if areas else 1.0
        # elements: (kind, position, lowest start L, highest end H, polygon)
        elems = []
        for p in range(self.M):
            m = self._placed[p]
            elems.append(("q", p, m.points(quads[self.patch_at(p)].outline)))
            if self.delta > 0 and p < self.M - 1:
                elems.append(("b", p, m.points(self.band_local[p % len(self.rel)])))
        polys = []
        for _, _, pts in elems:
            g = shapely.Polygon(pts)
            polys.append(g if g.is_valid else shapely.make_valid(g))
        self.reach = np.full(self.M, -1, int)
        if len(polys) > 1:
            tree = shapely.STRtree(polys)
            ia, ib = tree.query(polys, predicate="intersects")
            for x, y in zip(ia.tolist(), ib.tolist()):
                if y <= x:
                    continue
                (kx, px, _), (ky, py, _) = elems[x], elems[y]
                lo = min(px, py)
                hi = max(px + (kx == "b"), py + (ky == "b"))
                if hi - lo >= n or hi == lo:
                    continue
                if kx == ky == "q" and abs(px - py) == 1:
                    continue                       # consecutive quads are glued
                if kx != ky:
                    pb, pq = (px, py) if kx == "b" else (py, px)
                    if pq in (pb, pb + 1):
                        continue                   # a band and the two quads it joins
                if lo <= self.reach[hi]:
                    continue                       # nothing new to learn
                if _counts(polys[x].intersection(polys[y]), tol, self.min_area) > 0:
                    self.reach[hi] = max(self.reach[hi], lo)

    def patch_at(self, p: int) -> int:
        return self.row.patches[p % self.n]

    def link_at(self, p: int) -> Link:
        """The link from position p to p + 1."""
        return self.row.links[p % self.n] if self.row.closed else self.row.links[p]

    def placed(self, p: int) -> Motion:
        return self._placed[p]

    def split(self, start: int, count: int) -> list[tuple[int, int]]:
        """Pieces (first, last) covering positions start .. start + count - 1: the fewest
        pieces free of overlaps, and among those the one whose longest piece has the fewest
        quads (dynamic programming over the last piece's first position)."""
        end = start + count - 1
        # best[e - start + 1] = (pieces, longest, first of the last piece) for start .. e
        best: list[tuple[int, int, int]] = [(0, 0, start)]
        for e in range(start, end + 1):
            cand = None
            s_, worst = e, -1
            while True:        # pieces [s_, e] free of overlaps, s_ going down
                prev = best[s_ - start]
                c = (prev[0] + 1, max(prev[1], e - s_ + 1), s_)
                if cand is None or c[:2] < cand[:2]:
                    cand = c
                worst = max(worst, int(self.reach[s_]))     # max of reach over s_ .. e
                if s_ == start or worst >= s_ - 1:
                    break
                s_ -= 1
            best.append(cand)
        pieces, e = [], end
        while e >= start:
            s_ = best[e - start + 1][2]
            pieces.append((s_, e))
            e = s_ - 1
        return pieces[::-1]


# ---------------------------------------------------------------- building strips

def _quad_axis(quad: Quad, port_in, port_out, patch: Patch, family: str) -> np.ndarray:
    """(2,) unit direction along the strip in the quad's unfold frame."""
    n = len(quad.corners)

    def mid(occ):
        a, b = side_chord(quad, occ)
        return 0.5 * (a + b)

    if port_in is not None and port_out is not None:
        d = mid(port_out) - mid(port_in)
    elif port_out is not None:      # towards the only port, the exit
        d = outward_normal(quad, port_out)
    elif port_in is not None:       # away from the only port, the entry
        d = -outward_normal(quad, port_in)
    else:
        # no port: along the quad's edges of its own family, else its long axis
        own = [k for k, (e, _) in enumerate(patch.edges) if e.kind == family]
        if own:
            ref = None
            d = np.zeros(2)
            for k in own:
                c = quad.corners[(k + 1) % n] - quad.corners[k]
                if ref is None:
                    ref = c
                d += c if c @ ref >= 0 else -c
        else:
            pts = quad.outline - quad.outline.mean(0)
            d = np.linalg.svd(pts, full_matrices=False)[2][0]
    L = float(np.hypot(*d))
    return d / L if L > 0 else np.array([1.0, 0.0])


def _side_mm(patch: Patch, flat: FlatEdges, family: str) -> float:
    ids = [e.id for e, _ in patch.edges if e.kind == family]
    return 0.5 * float(flat.length[flat.rows(ids)].sum()) if ids else 0.0


def _normalise(points: np.ndarray) -> Motion:
    """The motion that puts a point set's principal axis along +x and its box at the origin."""
    c = points.mean(0)
    u = np.linalg.svd(points - c, full_matrices=False)[2][0]
    rot = complex(u[0], -u[1])                 # turn u onto +x
    m = Motion(rot / abs(rot), -rot / abs(rot) * complex(*c))
    moved = m.points(points)
    lo = moved.min(0)
    return m.then(Motion(1.0, -complex(lo[0], lo[1])))


def _union_outline(polys, tol: Tolerances, name: str, warnings: list[str]):
    import shapely
    u = shapely.unary_union(polys)
    if u.geom_type != "Polygon" or len(u.interiors):
        c = tol.union_close_mm
        u = u.buffer(c, join_style="mitre").buffer(-c, join_style="mitre")
    if u.geom_type != "Polygon":
        geoms = sorted(getattr(u, "geoms", [u]), key=lambda g: -g.area)
        warnings.append(f"{name}: outline falls apart into {len(geoms)} pieces; the largest is kept")
        u = geoms[0]
    # the union leaves duplicate and 1e-15-apart vertices: harmless here, but a rotation on the
    # sheet can turn them into self-intersections
    u = u.simplify(tol.outline_clean_mm, preserve_topology=True)
    if not u.is_valid:
        u = u.buffer(0)
    u = shapely.geometry.polygon.orient(u, 1)
    shell = np.asarray(u.exterior.coords)[:-1]
    holes = tuple(np.asarray(r.coords)[:-1] for r in u.interiors)
    return u, shell, holes


def _piece(layout: _Layout, first: int, last: int, *, pid: str, strip_id: str, family: str,
           patches: Sequence[Patch], flat: FlatEdges, number0: int, free_first, free_last,
           tol: Tolerances, warnings: list[str]) -> StripPiece:
    """Geometry of the piece covering positions first .. last of a layout."""
    import shapely
    quads, delta = layout.quads, layout.delta
    base = layout.placed(first).inverse()
    motions = [layout.placed(p).then(base) for p in range(first, last + 1)]
    pts = np.vstack([m.points(quads[layout.patch_at(p)].outline) for m, p in zip(motions, range(first, last + 1))])
    norm = _normalise(pts)
    c_first = norm(complex(*motions[0].points(quads[layout.patch_at(first)].outline).mean(0)))
    c_last = norm(complex(*motions[-1].points(quads[layout.patch_at(last)].outline).mean(0)))
    if last > first and c_first.real > c_last.real:     # read from quad 1 on the left
        w = np.ptp(norm.points(pts), axis=0)
        norm = norm.then(Motion(-1.0 + 0.0j, complex(w[0], w[1])))
    motions = [m.then(norm) for m in motions]
    count = last - first + 1
    sq: list[StripQuad] = []
    for j, p in enumerate(range(first, last + 1)):
        i = layout.patch_at(p)
        q = quads[i]
        port_in = layout.link_at(p - 1).side_b if j > 0 else (free_first[0] if free_first else None)
        port_out = layout.link_at(p).side_a if j < count - 1 else (free_last[0] if free_last else None)
        m = motions[j]
        sq.append(StripQuad(patch=patches[i].id, index=i, number=number0 + j, motion=m,
                            outline=m.points(q.outline), corners=m.points(q.corners),
                            axis=_quad_axis(q, port_in, port_out, patches[i], family),
                            port_in=port_in, port_out=port_out, side_mm=_side_mm(patches[i], flat, family),
                            quad=q))
    bands, joints, splits = [], [], []
    for j in range(count - 1):
        p = first + j
        lk = layout.link_at(p)
        qa = quads[lk.a]
        m = motions[j]
        line = m.points(side_points(qa, lk.side_a))
        a, b = (m.points(np.asarray(x)[None])[0] for x in side_chord(qa, lk.side_a))
        if delta > 0:
            nrm = m.vector(outward_normal(qa, lk.side_a))
            bands.append(m.points(layout.band_local[p % len(layout.rel)]))
            joints += [line, line + delta * nrm]
            splits.append(np.array([a, b]) + 0.5 * delta * nrm)
        else:
            joints.append(line)
            splits.append(np.array([a, b]))
    free: list[FreeSide] = []
    elong = delta * (count - 1)
    for j, spec in ((0, free_first), (count - 1, free_last)):
        if spec is None:
            continue
        occ, neighbour, reason = spec
        q = quads[layout.patch_at(first + j)]
        m = motions[j]
        side = m.points(side_points(q, occ))
        if delta > 0:
            nrm = m.vector(outward_normal(q, occ))
            half = 0.5 * delta
            bands.append(np.vstack([side, (side + half * nrm)[::-1]]))
            elong += half
        free.append(FreeSide(position=j, occ=tuple(occ), points=side, neighbour=neighbour, reason=reason))
    polys = [shapely.Polygon(s.outline) for s in sq] + [shapely.Polygon(b) for b in bands]
    polys = [p if p.is_valid else shapely.make_valid(p) for p in polys]
    _, shell, holes = _union_outline(polys, tol, pid, warnings)
    # final check, end bands included: any two elements not glued to each other
    overlap = _piece_overlap(sq, bands, delta, count, free_first is not None, tol, layout.min_area)
    if overlap > 0:
        warnings.append(f"{pid}: overlaps itself by {overlap:.3g} mm^2")
    centre = float(sum(s.side_mm for s in sq)) + elong
    return StripPiece(id=pid, strip=strip_id, family=family, quads=tuple(sq), bands=tuple(bands),
                      joints=tuple(joints), splits=tuple(splits), free=tuple(free), outline=shell,
                      holes=holes, centre_line_mm=centre, elongation_mm=elong, overlap_mm2=overlap)


def _piece_overlap(sq, bands, delta, count, head_band: bool, tol: Tolerances, min_area: float) -> float:
    """Total overlap area between elements of a piece that are not glued to each other."""
    import shapely
    # element chain positions: quad j at 2j+1, interior band j at 2j+2, head band 0, tail band 2count
    elems = [(2 * j + 1, shapely.Polygon(s.outline)) for j, s in enumerate(sq)]
    nb = 0
    if delta > 0:
        for j in range(count - 1):
            elems.append((2 * j + 2, shapely.Polygon(bands[j])))
        nb = count - 1
        rest = bands[nb:]
        ends = ([0] if head_band else []) + [2 * count] * (len(rest) - (1 if head_band else 0))
        for pos, b in zip(ends, rest):
            elems.append((pos, shapely.Polygon(b)))
    elems = [(pos, g if g.is_valid else shapely.make_valid(g)) for pos, g in elems]
    tree = shapely.STRtree([g for _, g in elems])
    total = 0.0
    for a, (pa, ga) in enumerate(elems):
        for b in tree.query(ga):
            pb, gb = elems[b]
            if b <= a:
                continue
            # glued neighbours: adjacent chain positions (quad-band), and consecutive quads without bands
            if abs(pa - pb) <= 1 or (delta == 0 and abs(pa - pb) == 2):
                continue
            total += _counts(ga.intersection(gb), tol, min_area)
    return total


def _counts(overlap, tol: Tolerances, min_area: float) -> float:
    """The area of an intersection if it counts as an overlap (Tolerances), else 0."""
    area = overlap.area
    if area <= max(tol.overlap_abs_mm2, tol.overlap_rel * min_area):
        return 0.0
    width = 2.0 * area / max(overlap.length, 1e-300)
    return area if width > tol.overlap_width_mm else 0.0


def _vertex_ids(patches: Sequence[Patch], surface, tol: Tolerances) -> dict[tuple[int, int], int]:
    """(edge id, 0 | 1) -> vertex id, merging edge ends that coincide in 3D."""
    from scipy.spatial import cKDTree
    keys, uv = [], []
    seen = set()
    for p in patches:
        for e, _ in p.edges:
            if e.id in seen:
                continue
            seen.add(e.id)
            keys += [(e.id, 0), (e.id, 1)]
            uv += [e.uv[0], e.uv[-1]]
    uv = np.asarray(uv)
    xyz = surface.points(uv[:, 0], uv[:, 1])
    scale = float(np.ptp(xyz, axis=0).max()) or 1.0
    parent = list(range(len(keys)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in cKDTree(xyz).query_pairs(tol.vertex_merge_rel * scale + 1e-12):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
    return {k: find(i) for i, k in enumerate(keys)}


def _link_vertices(patches, link: Link, vid) -> set[int]:
    out = set()
    for k in link.occ_a:
        e = patches[link.a].edges[k][0]
        out |= {vid[e.id, 0], vid[e.id, 1]}
    return out


def _suffix(i: int) -> str:
    letters = string.ascii_lowercase
    return letters[i] if i < 26 else _suffix(i // 26 - 1) + letters[i % 26]


def _order_rows(rows: list[Row], patches: Sequence[Patch], family: str) -> list[Row]:
    """Rows numbered by a depth-first walk over neighbouring rows (sharing an edge of the
    family's own kind), neighbours taken in order of their smallest patch index."""
    row_of = {}
    for r, row in enumerate(rows):
        for i in row.patches:
            row_of[i] = r
    users = _edge_users(patches)
    adj: list[set[int]] = [set() for _ in rows]
    for eid, us in users.items():
        if len(us) != 2:
            continue
        (i, ki), (j, _) = us
        if patches[i].edges[ki][0].kind != family:
            continue
        a, b = row_of[i], row_of[j]
        if a != b:
            adj[a].add(b)
            adj[b].add(a)
    key = [min(r.patches) for r in rows]
    order, seen = [], set()
    for s in sorted(range(len(rows)), key=lambda r: key[r]):
        if s in seen:
            continue
        stack = [s]
        while stack:
            r = stack.pop()
            if r in seen:
                continue
            seen.add(r)
            order.append(r)
            stack.extend(sorted(adj[r] - seen, key=lambda x: -key[x]))
    return [rows[r] for r in order]


@dataclass(frozen=True, eq=False)
class FamilyStrips:
    """The strips of one family on one layer, and what building them found."""
    family: str
    strips: tuple[Strip, ...]
    offset_mm: float
    elongation_mm: float
    warnings: tuple[str, ...]

    @property
    def pieces(self) -> tuple[StripPiece, ...]:
        return tuple(p for s in self.strips for p in s.pieces)

    def stats(self) -> dict:
        ends: dict[str, int] = {}
        for s in self.strips:
            for e in s.row.ends:
                if e != "closed":
                    ends[e] = ends.get(e, 0) + 1
        return {"strips": len(self.strips), "pieces": len(self.pieces),
                "closed_cut": sum(s.closed for s in self.strips),
                "overlap_splits": sum(s.splits for s in self.strips),
                "quads": sum(len(s) for s in self.strips),
                "single_quad": sum(len(s) == 1 for s in self.strips),
                "ends": dict(sorted(ends.items())),
                "centre_line_mm": float(sum(s.centre_line_mm for s in self.strips)),
                "elongation_total_mm": float(sum(p.elongation_mm for p in self.pieces))}


def build_strips(patches: Sequence[Patch], quads: Quads, flat: FlatEdges, family: Family, *,
                 surface=None, elongation_mm: float = 0.0, vertex_ids=None, fallback: Quads | None = None,
                 tol: Tolerances = TOL) -> FamilyStrips:
    """Every strip of `family` from the layer's quads and flattened edges (module docstring).

    patches: the patch list the quads were unfolded from (same order); elongation_mm: delta per
    quad (woven, paper 5.2), 0 for thin strips; surface or vertex_ids: to stagger the cuts of
    neighbouring closed strips (without them cuts are only the shortest edges); fallback:
    quads (same patches) used where `quads` failed to unfold, e.g. the offset-0 ones for an
    offset layer.
    """
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    patches = list(patches)
    if len(quads) != len(patches) or any(int(i) != p.id for i, p in zip(quads.ids, patches)):
        raise GeometryError("build_strips: quads must be unfolded from the same patches, in the same order")
    qs = list(quads.quads)
    warnings: list[str] = []
    if fallback is not None:
        for i, q in enumerate(qs):
            if not q.converged and fallback.converged[i]:
                qs[i] = fallback.quad(i)
                warnings.append(f"patch {patches[i].id}: {family} quad failed on the layer at {flat.offset:g} mm "
                                f"({q.reason}); its offset-0 quad is used")
    usable = [q if q.converged else None for q in qs]
    warnings += [f"patch {patches[i].id}: no quad (unfold failed: {q.reason}); left out of the strips"
                 for i, q in enumerate(qs) if not q.converged]
    lengths = {int(e): float(L) for e, L in zip(flat.ids, flat.length)}
    rows = _order_rows(find_rows(patches, family, quads=usable, lengths=lengths, tol=tol), patches, family)
    if vertex_ids is None and surface is not None:
        vertex_ids = _vertex_ids(patches, surface, tol)
    seam_vertices: set[int] = set()
    strips: list[Strip] = []
    for r, row in enumerate(rows, start=1):
        sid = f"{PREFIX[family]}{r}"
        if any(usable[i] is None for i in row.patches):
            strips.append(Strip(sid, family, row, (), row.closed, None, 0))
            continue
        layout = _Layout(row, qs, elongation_mm, tol)
        n = len(row.patches)
        if row.closed:
            best = None
            for c in range(n):
                pieces = layout.split(c + 1, n)
                seams = [layout.link_at(c)] + [layout.link_at(b) for _, b in pieces[:-1]]
                conflicts = 0
                if vertex_ids is not None:
                    for lk in seams:
                        conflicts += len(_link_vertices(patches, lk, vertex_ids) & seam_vertices)
                score = (len(pieces), conflicts, round(layout.link_at(c).length_mm, 9), c)
                if best is None or score < best[0]:
                    best = (score, c, pieces, seams)
            _, c, pieces, seams = best
            shift = c + 1
            row_c = rotate_cycle(row, shift % n)
            layout = _Layout(row_c, qs, elongation_mm, tol)
            pieces = [(a - shift, b - shift) for a, b in pieces]
            cut = (patches[row_c.patches[-1]].id, patches[row_c.patches[0]].id)
            row = row_c
        else:
            pieces = layout.split(0, n)
            seams = [layout.link_at(b) for _, b in pieces[:-1]]
            cut = None
        if vertex_ids is not None:
            for lk in seams:
                seam_vertices |= _link_vertices(patches, lk, vertex_ids)
        built = []
        for k, (a, b) in enumerate(pieces):
            pid = sid if len(pieces) == 1 else f"{sid}{_suffix(k)}"
            if a == 0 and not row.closed:
                ff = (row.head, _across(patches, row.patches[0], row.head), row.ends[0]) if row.head else None
            else:
                lk = layout.link_at(a - 1)
                ff = (lk.side_b, lk.a, "cut" if a == 0 else "split")
            if b == n - 1 and not row.closed:
                fl = (row.tail, _across(patches, row.patches[-1], row.tail), row.ends[1]) if row.tail else None
            else:
                lk = layout.link_at(b)
                fl = (lk.side_a, lk.b, "cut" if b == n - 1 else "split")
            built.append(_piece(layout, a, b, pid=pid, strip_id=sid, family=family, patches=patches,
                                flat=flat, number0=a + 1, free_first=ff, free_last=fl, tol=tol,
                                warnings=warnings))
        strips.append(Strip(sid, family, row, tuple(built), row.closed, cut, len(pieces) - 1))
    return FamilyStrips(family, tuple(strips), float(flat.offset), float(elongation_mm), tuple(warnings))


def _across(patches: Sequence[Patch], i: int, occ: Sequence[int] | None) -> int | None:
    """The patch index across the first shared edge of a side, or None."""
    if not occ:
        return None
    ids = {patches[i].edges[k][0].id for k in occ}
    for j, p in enumerate(patches):
        if j != i and any(e.id in ids for e, _ in p.edges):
            return j
    return None


# ---------------------------------------------------------------- the stage

Mode = Literal["two_layer", "woven"]


@dataclass(frozen=True, eq=False)
class StripsResult:
    """What `strips_stage` made. max / min: `FamilyStrips` of each family on its layer;
    parts: every piece as a `toolpath.Part` (ids "X3", "X3a", ...) for nesting; over: woven
    only, patch id -> True where the max strip passes over the min strip; weave_conflicts:
    glued neighbours that could not alternate (odd cycles of the weave); layers: family ->
    `thickness.Layer`; reconstruction: the digital twin, or None; report: the report.json
    `strips` section; warnings: one line per finding that did not stop the stage."""
    mode: str
    material: "Material"
    visible: str
    offsets_mm: dict[str, float]
    elongation_mm: float
    max: FamilyStrips
    min: FamilyStrips
    parts: tuple["Part", ...]
    over: dict[int, bool] | None
    weave_conflicts: int
    layers: dict
    reconstruction: "Reconstruction | None"
    report: dict
    warnings: tuple[str, ...]
    surface: object = field(repr=False, default=None)
    patches: tuple[Patch, ...] = field(repr=False, default=())

    @property
    def max_strips(self) -> tuple[Strip, ...]:
        return self.max.strips

    @property
    def min_strips(self) -> tuple[Strip, ...]:
        return self.min.strips

    def family(self, name: str) -> FamilyStrips:
        if name not in FAMILIES:
            raise ValueError(f"family must be one of {FAMILIES}, got {name!r}")
        return self.max if name == "max" else self.min

    def quad_label(self, family: str, patch_index: int) -> str | None:
        """'X3.7' of the quad of `family` at a patch (index into the patch list)."""
        return self._labels.get((family, patch_index))

    @property
    def _labels(self) -> dict:
        cached = self.__dict__.get("_label_cache")
        if cached is None:
            cached = quad_labels(self.max, self.min)
            object.__setattr__(self, "_label_cache", cached)
        return cached


def quad_labels(*families: FamilyStrips) -> dict[tuple[str, int], str]:
    """(family, patch index) -> 'X3.7' for every placed quad."""
    out = {}
    for fs in families:
        for s in fs.strips:
            for q in s.quads:
                out[fs.family, q.index] = f"{s.id}.{q.number}"
    return out


def weave_order(patch_count: int, *families: FamilyStrips) -> tuple[np.ndarray, int]:
    """over (P,) bool, True where the max strip is on top, alternating along every piece of
    every strip (a 2-colouring of the glued neighbours, breadth first from the lowest patch
    index); and the number of glued neighbours left equal (odd cycles)."""
    adj: list[list[int]] = [[] for _ in range(patch_count)]
    pairs = []
    for fs in families:
        for piece in fs.pieces:
            idx = [q.index for q in piece.quads]
            for a, b in zip(idx[:-1], idx[1:]):
                adj[a].append(b)
                adj[b].append(a)
                pairs.append((a, b))
    colour = np.full(patch_count, -1, int)
    for s in range(patch_count):
        if colour[s] >= 0:
            continue
        colour[s] = 1
        queue = [s]
        while queue:
            nxt = []
            for a in queue:
                for b in sorted(adj[a]):
                    if colour[b] < 0:
                        colour[b] = 1 - colour[a]
                        nxt.append(b)
            queue = nxt
    conflicts = sum(colour[a] == colour[b] for a, b in pairs)
    return colour == 1, int(conflicts)


def strips_stage(surface, patches, quads: Quads, *, mode: Mode, material, visible: str = "max",
                 flat: FlatEdges | None = None, reconstruction: bool = True,
                 reconstruction_points: int = 120_000, max_iterations: int = 30,
                 tolerance: float = 1e-12, tol: Tolerances = TOL) -> StripsResult:
    """Strips of both families, their parts and the reconstruction check (paper 5, 5.1-5.3).

    surface: the (faired) Surface; patches: the patch list or `Patches`; quads: `unfold` of
    them on the surface itself (offset 0); mode: "two_layer" | "woven"; material: a
    `materials.Material` or its name / path; visible: the family outside in two_layer ("max":
    paper Fig. 13 e, "min": Fig. 13 f); flat: the offset-0 `flatten_edges` of the patches'
    edges (recomputed when None). Layers and elongation: see `pipeline.thickness`.
    """
    from . import thickness
    from .materials import load_material
    from .parts import PieceText, piece_part
    from .patch_types import unique_edges
    from .flatten import flatten_edges

    if mode not in thickness.MODES:
        raise ValueError(f"mode must be one of {thickness.MODES}, got {mode!r}")
    if visible not in FAMILIES:
        raise ValueError(f"visible must be one of {FAMILIES}, got {visible!r}")
    mat = load_material(material)
    patches = tuple(getattr(patches, "patches", patches))
    t = float(mat.thickness_mm)
    if flat is None:
        flat = flatten_edges(surface, unique_edges(patches))
    base = thickness.Layer(0.0, flat, quads)
    offsets = thickness.layer_offsets(mode, t, visible)
    layers = {f: thickness.layer(surface, patches, offsets[f], base=base, max_iterations=max_iterations,
                                 tolerance=tolerance) for f in FAMILIES}
    delta = thickness.weave_elongation(t, mat.yield_strain) if mode == "woven" else 0.0
    vid = _vertex_ids(patches, surface, tol)
    fam = {f: build_strips(patches, layers[f].quads, layers[f].flat, f, elongation_mm=delta,
                           vertex_ids=vid, fallback=quads, tol=tol) for f in FAMILIES}
    warnings = [w for f in FAMILIES for w in fam[f].warnings]
    for f in FAMILIES:
        if not layers[f].quads.ok:
            warnings.append(f"{f} layer at {offsets[f]:g} mm: {len(layers[f].quads.failures)} quads failed to unfold")
    labels = quad_labels(fam["max"], fam["min"])
    over, conflicts = (None, 0)
    over_arr = None
    if mode == "woven":
        over_arr, conflicts = weave_order(len(patches), fam["max"], fam["min"])
        over = {patches[i].id: bool(over_arr[i]) for i in range(len(patches))}
        if conflicts:
            warnings.append(f"weave: {conflicts} glued neighbours cannot alternate over/under (odd cycles)")
    # parts
    outer = visible if mode == "two_layer" else None
    parts = []
    for f in FAMILIES:
        other = "min" if f == "max" else "max"
        mirrored = True if mode == "woven" else (f == outer)
        layer_name = "woven" if mode == "woven" else ("outer" if f == outer else "inner")
        for s in fam[f].strips:
            for piece in s.pieces:
                partner = []
                for q in piece.quads:
                    lab = labels.get((other, q.index))
                    if lab is None:
                        partner.append(None)
                    elif mode == "two_layer":
                        partner.append(f"on {lab}")
                    else:
                        on_top = bool(over_arr[q.index]) == (f == "max")
                        partner.append(f"{'over' if on_top else 'under'} {lab}")
                across = tuple(labels.get((f, fs_.neighbour)) if fs_.neighbour is not None else None
                               for fs_ in piece.free)
                meta = {"strip": s.id, "family": f, "layer": layer_name, "material": mat.name,
                        "colour": mat.colour(f), "offset_mm": layers[f].offset_mm,
                        "visible_side": "down (the labelled face is the back)",
                        "quads": [[q.number, q.patch] for q in piece.quads],
                        "centre_line_mm": piece.centre_line_mm, "elongation_mm": piece.elongation_mm}
                if over_arr is not None:
                    meta["over"] = [bool(over_arr[q.index]) == (f == "max") for q in piece.quads]
                parts.append(piece_part(piece, PieceText(tuple(partner), across), mirrored=mirrored,
                                        meta=meta, warnings=warnings))
    label_notes = [w for w in warnings if "label" in w]
    if label_notes:
        short = sum("room for" in w and "lines" in w for w in label_notes)
        side = len(label_notes) - short
        warnings = [w for w in warnings if "label" not in w]
        warnings.append(f"labels: {short} quads too small for all their label lines, {side} 'to ...' "
                        f"labels left out (first: {label_notes[0]})")
    rec = None
    if reconstruction:
        from .assembly import TwinQuad, reconstruct
        twins = []
        for f in FAMILIES:
            for s in fam[f].strips:
                for q in s.quads:
                    if mode == "woven":
                        top = bool(over_arr[q.index]) == (f == "max")
                        off = (0.5 if top else -0.5) * t
                    else:
                        off = offsets[f]
                    twins.append(TwinQuad(f, q.index, q.quad, q.axis, off))
        rec = reconstruct(surface, patches, twins, curvature_flat={"max": flat, "min": flat}, corner_flat=flat,
                          points_target=reconstruction_points)
    report = {"mode": mode, "material": mat.name, "thickness_mm": t, "yield_strain": mat.yield_strain,
              "visible": visible if mode == "two_layer" else None, "offsets_mm": offsets,
              "elongation_per_crossing_mm": delta,
              "max": len(fam["max"].strips), "min": len(fam["min"].strips),
              "pieces": {f: len(fam[f].pieces) for f in FAMILIES},
              "parts": len(parts),
              "by_family": {f: fam[f].stats() for f in FAMILIES},
              "weave_conflicts": conflicts if mode == "woven" else None,
              "reconstruction": rec.report() if rec is not None else None,
              "warnings": list(warnings)}
    return StripsResult(mode=mode, material=mat, visible=visible, offsets_mm=offsets, elongation_mm=delta,
                        max=fam["max"], min=fam["min"], parts=tuple(parts), over=over,
                        weave_conflicts=conflicts, layers=layers, reconstruction=rec, report=report,
                        warnings=tuple(warnings), surface=surface, patches=patches)


def write_strips_files(result: StripsResult, path_of: Callable[[str], Path], *, plots: bool = True) -> list[str]:
    """Write strips_max.png, strips_min.png (when `plots`), assembly.svg and assembled.ply
    (when the reconstruction ran); path_of(name) gives the file's path (e.g. `Job.path`).
    Returns the names written."""
    from .assembly import Panel, patch_polygons, write_assembled_ply, write_assembly_svg
    from .files import atomic_open
    from .strips_plot import lighter, plot_strips

    mat = result.material
    written = []
    if plots:
        for f in FAMILIES:
            fs = result.family(f)
            n_p = len(fs.pieces)
            title = (f"{'maximum' if f == 'max' else 'minimum'} principal strips: {len(fs.strips)} strips, "
                     f"{n_p} pieces ({result.mode}, {mat.name} {mat.thickness_mm:g} mm, offset "
                     f"{fs.offset_mm:+g} mm" + (f", +{result.elongation_mm:.3g} mm per crossing" if result.elongation_mm else "")
                     + "); seen from the normal side")
            plot_strips(fs.pieces, path_of(f"strips_{f}.png"), colour=mat.colour(f), title=title)
            written.append(f"strips_{f}.png")
    patches = result.patches
    polys = patch_polygons(result.surface, patches)
    counts: dict[int, int] = {}
    for p in patches:
        for e, _ in p.edges:
            counts[e.id] = counts.get(e.id, 0) + 1
    closed = all(c == 2 for c in counts.values())
    panels = []
    for f in FAMILIES:
        fs = result.family(f)
        col, light = mat.colour(f), lighter(mat.colour(f))
        fill, texts, seams = {}, [], []
        for k, s in enumerate(fs.strips):
            for q in s.quads:
                fill[q.index] = col if k % 2 == 0 else light
            idx = s.row.patches
            if idx:
                texts.append((idx[len(idx) // 2], s.id))
            for piece in s.pieces:
                for fr in piece.free:
                    if fr.reason in ("cut", "split") and fr.position == 0:
                        i = piece.quads[0].index
                        for kk in fr.occ:
                            e, rev = patches[i].edges[kk]
                            seams.append((i, result.surface.points(e.uv[:, 0], e.uv[:, 1])))
        layer = "" if result.mode == "woven" else (" (outside)" if f == result.visible else " (inside)")
        panels.append(Panel(f"{'max' if f == 'max' else 'min'} strips {PREFIX[f]}1..{PREFIX[f]}{len(fs.strips)}"
                            f"{layer}; red: cuts", fill, tuple(texts), tuple(seams)))
    legend = [(mat.colour("max"), "max strips (X)"), (mat.colour("min"), "min strips (N)")]
    if result.over is not None:
        fill = {i: mat.colour("max") if result.over[p.id] else mat.colour("min") for i, p in enumerate(patches)}
        panels.append(Panel("weave: colour of the strip on top at each crossing", fill))
        legend = [(mat.colour("max"), "max strip over"), (mat.colour("min"), "min strip over")]
    title = (f"{result.surface.name}: {result.mode.replace('_', ' ')} principal strips, {mat.name} "
             f"{mat.thickness_mm:g} mm, {len(result.max.strips)} max + {len(result.min.strips)} min strips")
    with atomic_open(path_of("assembly.svg"), "w", encoding="utf-8") as fh:
        write_assembly_svg(fh, polys, panels, closed=closed, title=title, legend=legend)
    written.append("assembly.svg")
    if result.reconstruction is not None:
        with atomic_open(path_of("assembled.ply"), "wb") as fh:
            write_assembled_ply(fh, result.reconstruction, {"max": mat.colour("max"), "min": mat.colour("min")})
        written.append("assembled.ply")
    return written
