"""Principal patches: the faces of the net of lines of curvature (paper section 4).

Units: model space in mm, angles in radians, (u, v) in the surface's own parameters; the
normal is n = r_u x r_v normalised and "counter-clockwise" means seen from its side.

`build_patches(surface, net)` intersects the lines of the two families (and the lines with
the domain boundary), builds the planar graph of the net on the surface and returns its faces
as `patch_types.Patch`es, every one of them: two-sided (lemon umbilics), three-sided and
N-sided (boundaries, umbilics), concave ones included.

Method
------
1. Lines. Each line of the net is a dense polyline; its parameter s is the cumulative 3D
   chord length of its samples (robust to uneven spacing, e.g. a short last step at a
   boundary). Geometry near a point is done in a local chart: on a surface with an atlas
   (`surface.charts()` whose charts have `inverse(xyz)`, the ellipsoid) the chart with the best
   `chart_quality` at that point, the coordinates coming from the 3D samples (so the pole and
   seam jumps of a line's own uv never matter); elsewhere the surface's own (u, v), unwrapped
   across periodic seams. Seams are therefore not edges of the graph: curves simply continue.
2. Crossings. Candidate pairs of (max segment, min segment) come from a k-d tree of segment
   midpoints in 3D; each pair is tested on the plane the two chords span. Every candidate is
   refined by Newton's method to the exact intersection of the two curves, each interpolated
   in the local chart by the cubic (in s) through its four nearest samples: the interpolants
   lie on the surface and the crossing is exact to round-off for them. Duplicates (a
   crossing at a shared sample is found from up to four segment pairs) are merged.
3. Boundary. On open surfaces a line end within `boundary_snap` of a side of the domain is
   snapped onto it; the boundary loop (counter-clockwise in (u, v), the interior on its left)
   is split at these ends and at the domain corners into "boundary" edges (straight in uv:
   isoparametric curves). Other line ends are dangling (a tracer stopped near an umbilic).
4. Trimming. A dangling piece, from a line's last vertex to its free end, bounds no patch and
   is dropped; a crossing that is left with one line passing straight through is no vertex,
   and this is iterated. A line that keeps a single vertex disappears (reported in
   `warnings`). Where a line now ends at a crossing with a line of the other family (a
   T-junction) the face on the far side gets a straight corner with target pi: that is how
   patches next to umbilics become N-sided. Two dangling lines ending at their mutual crossing
   (an L) give one face a reflex corner, target 3 pi / 2.
5. Graph and faces. At every vertex the outgoing half-edges are ordered by the angle of their
   3D tangents in the tangent plane about the normal (a rotation system); faces are traced by
   taking, after each half-edge, the next one clockwise from its twin at the end vertex, so
   each face lies on the left of its half-edges (counter-clockwise). This needs no planar
   picture of the whole surface and works on the sphere-like ellipsoid and the torus-like
   cyclide alike. Euler's formula V - E + F = 2 (closed with an atlas), 0 (torus, cylinder),
   1 (open disk) checks the result; a closed line with a single vertex is a loop edge and is
   split in the middle first (an extra vertex, target pi).
6. Areas. Each face's boundary samples are mapped to one chart (away from its poles,
   preferably one where the boundary does not wind around the u seam) and the integral of
   |r_u x r_v| over the enclosed (u, v) polygon is done by Green's theorem:
   iint f du dv = oint F dv with F(u, v) = int_{u_ref}^{u} f(s, v) ds, Gauss-Legendre along
   the polygon's sides and in s. A face around a pole (its boundary winds once) or around
   both poles of a chart gets the cap between the pole and the boundary added or the
   complement taken (`_face_areas`). Neighbouring faces share their polygon sides, so the
   areas tile the surface.
7. Corners. Corner k of a patch is the start of edge k. Target angles: a multiple of pi / 2
   at a crossing of two lines (pi / 2 normally, pi at the straight side of a T-junction,
   3 pi / 2 at the reflex side of an L); the measured 3D angle at a vertex on the boundary
   (a line meeting the boundary, a domain corner; section 4.1); pi at split points.
8. Two-sided patches (section 4.2): both curves are split at their arc-length middle with
   `flatten.split_edge`; the halves are shared with the neighbours (patch_types contract).
"""
from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import legendre
from scipy.spatial import cKDTree

from .errors import GeometryError
from .geometry.surface import Derivatives, Surface
from .patch_types import Edge, Patch

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class Tolerances:
    """Numerical settings of the patch builder, in one place (dimensionless unless stated)."""
    boundary_snap: float = 1e-6       # line end within this * domain size of a side lies on it
    candidate_slack: float = 1e-3     # chord parameters accepted this far outside [0, 1]
    candidate_gap: float = 0.5        # chord gap / chord length above this: not a crossing
    newton_tol: float = 1e-12         # crossing refinement stops at |step| < this * spacing
    newton_iterations: int = 40
    residual: float = 1e-9            # refined crossing: the two curves this close (* model size)
    merge: float = 1e-7               # crossings of one pair closer than this (* model size): one
    sample_margin: float = 0.05       # samples this close to a vertex (* line spacing): dropped
    boundary_samples_min: int = 9     # samples of a boundary edge, at least
    area_inner_nodes: int = 12        # Gauss nodes of F(u, v) = int f ds (Green's theorem)
    area_side_nodes: int = 3          # Gauss nodes per polygon side
    area_chart_quality: float = 0.25  # a face's chart keeps chart_quality above this, if it can
    angle_warn_deg: float = 15.0      # measured crossing angle this far from its target: warn
    closed_line_gap: float = 1e-9     # closed line repeating its first sample (* model size)


TOL = Tolerances()


# ---------------------------------------------------------------- result

@dataclass(frozen=True, eq=False)
class Patches:
    """The patches of a net and the figures of its graph.

    patches: every face, `Patch` per the patch_types contract (ids 0..F-1).
    vertices, edges, faces: V, E, F of the traced graph (before two-sided splitting);
    euler = V - E + F, euler_expected 2 (closed, atlas), 0 (torus/cylinder) or 1 (disk).
    by_sides: {"2": n, "3": n, ...} over `Patch.sides`.
    area_3d_mm2: sum of the patch areas (mm^2).
    corner_xyz: per patch (N, 3) corner positions (mm); corner_angles: per patch (N,) measured
        3D interior angles (rad) at the corners, same order as `corner_targets`.
    dropped_lines: indices of net lines that bound no patch (left with fewer than two vertices).
    warnings: one line per finding that did not stop the build.
    """
    patches: tuple[Patch, ...]
    vertices: int
    edges: int
    faces: int
    euler: int
    euler_expected: int
    by_sides: dict[str, int]
    area_3d_mm2: float
    corner_xyz: tuple[np.ndarray, ...]
    corner_angles: tuple[np.ndarray, ...]
    dropped_lines: tuple[int, ...] = ()
    warnings: tuple[str, ...] = field(default=())

    def __len__(self) -> int:
        return len(self.patches)

    def __iter__(self) -> Iterator[Patch]:
        return iter(self.patches)

    def __getitem__(self, k: int) -> Patch:
        return self.patches[k]

    def unique_edges(self) -> list[Edge]:
        """Every edge once (first-use order), checked by `patch_types.unique_edges`."""
        from .patch_types import unique_edges
        return unique_edges(self.patches)


# ---------------------------------------------------------------- local charts

class _Atlas:
    """Local coordinates near any point of the surface (see module docstring, step 1)."""

    def __init__(self, surface: Surface):
        self.surface = surface
        charts = getattr(surface, "charts", None)
        self.by_xyz = False
        self.charts: list[Surface] = [surface]
        if callable(charts) and callable(getattr(surface, "inverse", None)):
            cs = list(charts())
            if cs and all(callable(getattr(c, "inverse", None)) for c in cs):
                self.charts, self.by_xyz = cs, True
        # an atlas is taken for a closed, sphere-like surface (charts periodic in u, poles at
        # both ends of v), as the ellipsoid's
        self.closed_atlas = self.by_xyz

    @property
    def n(self) -> int:
        return len(self.charts)

    def coords(self, k: int, xyz: np.ndarray, uv_own: np.ndarray) -> np.ndarray:
        """(n, 2) raw (wrapped) coordinates of points in chart k."""
        if not self.by_xyz:
            return np.asarray(uv_own, float)
        u, v = self.charts[k].inverse(xyz)
        return np.column_stack([u, v])

    def quality(self, k: int, uv: np.ndarray) -> np.ndarray:
        cq = getattr(self.charts[k], "chart_quality", None)
        uv = np.atleast_2d(uv)
        return np.asarray(cq(uv[:, 0], uv[:, 1]), float) if callable(cq) else np.ones(len(uv))

    def periods(self, k: int) -> tuple[float | None, float | None]:
        c = self.charts[k]
        d = c.domain
        return (d.width if c.periodic[0] else None, d.height if c.periodic[1] else None)

    def near(self, k: int, uv: np.ndarray, ref) -> np.ndarray:
        """uv shifted by whole periods to lie within half a period of ref ((2,) or (n, 2))."""
        uv = np.array(uv, float)
        ref = np.broadcast_to(np.asarray(ref, float), uv.shape)
        for j, p in enumerate(self.periods(k)):
            if p:
                uv[..., j] = ref[..., j] + np.mod(uv[..., j] - ref[..., j] + p / 2, p) - p / 2
        return uv

    def unwrap(self, k: int, uv: np.ndarray) -> tuple[np.ndarray, list[int]]:
        """Sequentially unwrapped closed loop (n, 2) and its winding [w_u, w_v] (0 where not
        periodic)."""
        uv = np.array(uv, float)
        wind = [0, 0]
        for j, p in enumerate(self.periods(k)):
            if p:
                d = np.diff(np.append(uv[:, j], uv[0, j]))
                d = np.mod(d + p / 2, p) - p / 2
                uv[1:, j] = uv[0, j] + np.cumsum(d[:-1])
                wind[j] = int(round(d.sum() / p))
        return uv, wind

    def derivs(self, k: int, uv: np.ndarray, order: int = 1) -> Derivatives:
        uv = np.atleast_2d(uv)
        return self.charts[k].evaluate(uv[:, 0], uv[:, 1], order=order)

    def own_uv(self, xyz: np.ndarray, k: int, uv_local: np.ndarray) -> np.ndarray:
        """(n, 2) surface-own parameters of points known in chart k."""
        if self.by_xyz:
            u, v = self.surface.inverse(np.atleast_2d(xyz))
            return np.column_stack([u, v])
        uv = np.atleast_2d(uv_local)
        u, v = self.surface.wrap(uv[:, 0].copy(), uv[:, 1].copy())
        return np.column_stack([u, v])


# ---------------------------------------------------------------- lines and their interpolants

def _lagrange(nodes: np.ndarray, x: float) -> tuple[np.ndarray, np.ndarray]:
    """Weights (m,) of the Lagrange interpolant on `nodes` at x, and of its derivative."""
    h = nodes[-1] - nodes[0]
    t = (nodes - nodes[0]) / h          # scaled to [0, 1] for conditioning
    y = (x - nodes[0]) / h
    m = len(t)
    w = np.empty(m)
    dw = np.empty(m)
    for k in range(m):
        fac = [y - t[j] for j in range(m) if j != k]
        den = math.prod(t[k] - t[j] for j in range(m) if j != k)
        w[k] = math.prod(fac) / den
        dw[k] = sum(math.prod(fac[:q] + fac[q + 1:]) for q in range(len(fac))) / den
    return w, dw / h


@dataclass
class _Line:
    """A line of the net as the builder uses it. Its parameter s is the cumulative 3D chord
    length of the samples (mm), periodic with period `total` on closed lines."""
    index: int
    family: str
    closed: bool
    xyz: np.ndarray          # (n, 3)
    uv: np.ndarray           # (n, 2) own parameters
    local: list[np.ndarray]  # per chart (n, 2) raw chart coordinates
    ends: list = field(default_factory=lambda: [None, None])   # boundary (loop, p) of each end
    arc: np.ndarray | None = None           # (n,) s at the samples
    total: float = 0.0                      # s at the end (closed: including the closing chord)

    def set_arc(self) -> None:
        pts = np.vstack([self.xyz, self.xyz[:1]]) if self.closed else self.xyz
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        self.arc, self.total = cum[:self.n], float(cum[-1])

    @property
    def n(self) -> int:
        return len(self.xyz)

    @property
    def spacing(self) -> float:
        """Mean chord length between samples (mm)."""
        return self.total / max(self.n - (0 if self.closed else 1), 1)

    def segment(self, s: float) -> int:
        """Index k of the segment [arc[k], arc[k + 1]] holding s (k = n - 1: the closing chord)."""
        k = int(np.searchsorted(self.arc, s, side="right")) - 1
        return int(np.clip(k, 0, self.n - 1 if self.closed else self.n - 2))

    def _next_arc(self, k: int) -> float:
        return self.total if (self.closed and k == self.n - 1) else float(self.arc[k + 1])

    def at_segment(self, k: int, frac: float) -> float:
        """s at the fraction frac of segment k."""
        return float(self.arc[k] + frac * (self._next_arc(k) - self.arc[k]))

    def window(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Indices (m,) of the 4 (or fewer) samples around s and their parameters (unwrapped)."""
        n, k = self.n, self.segment(s)
        if self.closed:
            j = np.arange(k - 1, k + 3)
            return j % n, self.arc[j % n] + self.total * np.floor_divide(j, n)
        m = min(4, n)
        w = int(np.clip(k - 1, 0, n - m))
        return np.arange(w, w + m), self.arc[w:w + m]

    def local_eval(self, atlas: _Atlas, k: int, s: float, ref) -> tuple[np.ndarray, np.ndarray]:
        """Point and d/ds (each (2,)) of the interpolant in chart k near ref; s wrapped/clamped."""
        s = self.clamp(s)
        idx, nodes = self.window(s)
        pts = atlas.near(k, self.local[k][idx], ref)
        if len(idx) < 4:  # too few samples for a cubic: the chord
            i = int(np.clip(np.searchsorted(nodes, s, side="right") - 1, 0, len(idx) - 2))
            d = (pts[i + 1] - pts[i]) / (nodes[i + 1] - nodes[i])
            return pts[i] + (s - nodes[i]) * d, d
        w, dw = _lagrange(nodes, s)
        return w @ pts, dw @ pts

    def clamp(self, s: float) -> float:
        """Closed: wrapped into [0, total); open: clamped to [0, total]."""
        return s % self.total if self.closed else min(max(s, 0.0), self.total)

    def distance(self, a: float, b: float) -> float:
        """|a - b| along the line (the shorter way round on closed lines)."""
        d = abs(a - b)
        return min(d, self.total - d) if self.closed else d

    def nearest_sample(self, s: float) -> int:
        s = self.clamp(s)
        k = self.segment(s)
        return (k + 1) % self.n if s - self.arc[k] > 0.5 * (self._next_arc(k) - self.arc[k]) else k


def _prepare_lines(net, surface: Surface, tol: Tolerances) -> tuple[list[_Line], float]:
    """The net's lines as `_Line`s (repeated samples dropped) and the model size (mm)."""
    raw = []
    for i, ln in enumerate(net.lines):
        uv = np.array(ln.uv, float).reshape(-1, 2)
        xyz = getattr(ln, "xyz", None)
        xyz = surface.points(uv[:, 0], uv[:, 1]) if xyz is None else np.array(xyz, float).reshape(-1, 3)
        if len(xyz) != len(uv):
            raise GeometryError(f"net line {i}: {len(uv)} uv samples but {len(xyz)} xyz samples")
        raw.append((uv, xyz))
    if not raw:
        raise GeometryError("the net has no lines")
    allp = np.concatenate([xyz for _, xyz in raw])
    scale = float(np.linalg.norm(allp.max(0) - allp.min(0))) if len(allp) else 0.0
    scale = scale or 1.0
    lines = []
    for i, (ln, (uv, xyz)) in enumerate(zip(net.lines, raw)):
        closed = bool(ln.closed)
        # consecutive repeats carry no direction
        keep = np.ones(len(xyz), bool)
        keep[1:] = np.linalg.norm(np.diff(xyz, axis=0), axis=1) > 1e-12 * scale
        xyz, uv = xyz[keep], uv[keep]
        if closed and len(xyz) > 2 and np.linalg.norm(xyz[-1] - xyz[0]) <= tol.closed_line_gap * scale:
            xyz, uv = xyz[:-1], uv[:-1]
        if len(xyz) < (3 if closed else 2):
            raise GeometryError(f"net line {i}: too few distinct samples ({len(xyz)})")
        family = str(ln.family)
        if family not in ("max", "min"):
            raise GeometryError(f"net line {i}: family must be 'max' or 'min', got {family!r}")
        line = _Line(index=i, family=family, closed=closed, xyz=xyz, uv=uv, local=[])
        line.set_arc()
        lines.append(line)
    return lines, scale


# ---------------------------------------------------------------- boundary

@dataclass(frozen=True)
class _Loop:
    """A boundary loop: straight sides in (u, v), counter-clockwise, corners at integer p."""
    starts: np.ndarray   # (S, 2) side start points
    ends: np.ndarray     # (S, 2) side end points
    corners: bool        # True: the side starts are domain corners

    @property
    def length(self) -> int:
        return len(self.starts)

    def point(self, p) -> np.ndarray:
        p = np.atleast_1d(np.asarray(p, float)) % self.length
        s = np.minimum(np.floor(p).astype(int), self.length - 1)
        t = (p - s)[:, None]
        return self.starts[s] + t * (self.ends[s] - self.starts[s])

    def direction(self, p: float) -> np.ndarray:
        s = min(int(math.floor(p % self.length)), self.length - 1)
        return self.ends[s] - self.starts[s]


def _boundary_loops(surface: Surface, closed_atlas: bool) -> tuple[list[_Loop], int]:
    """The boundary loops of the domain and the Euler characteristic of the surface."""
    d = surface.domain
    pu, pv = surface.periodic
    if closed_atlas:
        return [], 2
    if pu and pv:
        return [], 0
    a, b, c, e = (d.u0, d.v0), (d.u1, d.v0), (d.u1, d.v1), (d.u0, d.v1)
    if pu:
        return [_Loop(np.array([a]), np.array([b]), False), _Loop(np.array([c]), np.array([e]), False)], 0
    if pv:
        return [_Loop(np.array([b]), np.array([c]), False), _Loop(np.array([e]), np.array([a]), False)], 0
    return [_Loop(np.array([a, b, c, e]), np.array([b, c, e, a]), True)], 1


def _snap_to_boundary(uv: np.ndarray, loops: list[_Loop], surface: Surface, tol: Tolerances):
    """(loop, p, snapped uv) of the nearest boundary point if within tolerance, else None."""
    d = surface.domain
    size = np.array([d.width, d.height])
    best = None
    for li, loop in enumerate(loops):
        for s in range(loop.length):
            a, b = loop.starts[s], loop.ends[s]
            fixed = 0 if a[0] == b[0] else 1          # the coordinate constant along the side
            along = 1 - fixed
            dist = abs(uv[fixed] - a[fixed]) / size[fixed]
            span = b[along] - a[along]
            t = (uv[along] - a[along]) / span
            if surface.periodic[along]:
                t = t % 1.0
            elif t < -tol.boundary_snap or t > 1 + tol.boundary_snap:
                continue
            t = float(np.clip(t, 0.0, 1.0))
            if best is None or dist < best[0]:
                best = (dist, li, s + t)
    if best is None or best[0] > tol.boundary_snap:
        return None
    _, li, p = best
    p = p % loops[li].length
    # a point at a corner lands exactly on it
    if loops[li].corners and abs(p - round(p)) < tol.boundary_snap:
        p = float(round(p)) % loops[li].length
    return li, p, loops[li].point(p)[0]


# ---------------------------------------------------------------- crossings

@dataclass
class _Vertex:
    kind: str                    # "cross" | "end" (line on boundary) | "corner" | "split"
    xyz: np.ndarray              # (3,)
    chart: int
    local: np.ndarray            # (2,) in the chart
    uv: np.ndarray               # (2,) own parameters
    on: dict                     # line index -> s (mm along the line)
    loop: tuple | None = None    # (loop index, p) for boundary vertices
    active: bool = True


def _segments(lines: list[_Line], fam: str):
    a, b, owner, k = [], [], [], []
    for li, ln in enumerate(lines):
        if ln.family != fam:
            continue
        n = ln.n
        ks = np.arange(n if ln.closed else n - 1)
        a.append(ln.xyz[ks])
        b.append(ln.xyz[(ks + 1) % n])
        owner.append(np.full(len(ks), li))
        k.append(ks)
    if not a:
        return None
    return np.concatenate(a), np.concatenate(b), np.concatenate(owner), np.concatenate(k)


def _candidates(lines: list[_Line], tol: Tolerances):
    """(i, si, j, sj) approximate crossings: max line i at s = si, min line j at s = sj."""
    sa, sb = _segments(lines, "max"), _segments(lines, "min")
    if sa is None or sb is None:
        return []
    a0, a1, ai, ak = sa
    b0, b1, bi, bk = sb
    ha = np.linalg.norm(a1 - a0, axis=1)
    hb = np.linalg.norm(b1 - b0, axis=1)
    r = 0.5 * (ha.max() + hb.max()) * (1.0 + tol.candidate_slack) + 1e-300
    ta, tb = cKDTree(0.5 * (a0 + a1)), cKDTree(0.5 * (b0 + b1))
    pairs = ta.sparse_distance_matrix(tb, r, output_type="ndarray")
    if len(pairs) == 0:
        return []
    p, q = pairs["i"].astype(int), pairs["j"].astype(int)
    d1, d2, w = a1[p] - a0[p], b1[q] - b0[q], a0[p] - b0[q]
    e11, e12, e22 = (d1 * d1).sum(1), (d1 * d2).sum(1), (d2 * d2).sum(1)
    f1, f2 = (w * d1).sum(1), (w * d2).sum(1)
    det = e11 * e22 - e12 * e12
    ok = det > 1e-6 * e11 * e22           # not (nearly) parallel chords
    det = np.where(ok, det, 1.0)
    s = (-f1 * e22 + f2 * e12) / det       # closest points of the two chord lines
    t = (f2 * e11 - f1 * e12) / det
    gap = np.linalg.norm(w + s[:, None] * d1 - t[:, None] * d2, axis=1)
    sl = tol.candidate_slack
    ok &= (s >= -sl) & (s <= 1 + sl) & (t >= -sl) & (t <= 1 + sl)
    ok &= gap <= tol.candidate_gap * np.minimum(ha[p], hb[q])
    out = []
    for m in np.flatnonzero(ok):
        i, j = int(ai[p[m]]), int(bi[q[m]])
        out.append((i, lines[i].at_segment(int(ak[p[m]]), float(np.clip(s[m], 0, 1))),
                    j, lines[j].at_segment(int(bk[q[m]]), float(np.clip(t[m], 0, 1)))))
    return out


def _best_chart(atlas: _Atlas, line: _Line, s: float) -> int:
    if atlas.n == 1:
        return 0
    i = line.nearest_sample(s)
    q = [atlas.quality(k, line.local[k][i])[0] for k in range(atlas.n)]
    return int(np.argmax(q))


def _refine(atlas: _Atlas, li: _Line, si: float, lj: _Line, sj: float, scale: float, tol: Tolerances):
    """Newton on c_i(si) = c_j(sj) in the best local chart; (si, sj, chart, local uv) or None."""
    k = _best_chart(atlas, li, si)
    ref = li.local[k][li.nearest_sample(si)]
    hi, hj = li.spacing, lj.spacing
    for _ in range(tol.newton_iterations):
        ci, di = li.local_eval(atlas, k, si, ref)
        cj, dj = lj.local_eval(atlas, k, sj, ref)
        try:
            step = np.linalg.solve(np.column_stack([di, -dj]), cj - ci)
        except np.linalg.LinAlgError:
            return None
        step = np.clip(step, [-hi, -hj], [hi, hj])     # at most one sample spacing per step
        si, sj = li.clamp(si + step[0]), lj.clamp(sj + step[1])
        if abs(step[0]) < tol.newton_tol * hi and abs(step[1]) < tol.newton_tol * hj:
            break
    ci, _ = li.local_eval(atlas, k, si, ref)
    cj, _ = lj.local_eval(atlas, k, sj, ref)
    both = atlas.charts[k].points(np.array([ci[0], cj[0]]), np.array([ci[1], cj[1]]))
    if np.linalg.norm(both[0] - both[1]) > tol.residual * scale:
        return None
    return si, sj, k, 0.5 * (ci + cj)


def _crossings(atlas: _Atlas, lines: list[_Line], scale: float, tol: Tolerances) -> list[_Vertex]:
    found: dict[tuple[int, int], list[_Vertex]] = {}
    for i, si, j, sj in _candidates(lines, tol):
        same = found.setdefault((i, j), [])
        # a crossing at (or next to) a shared sample is found from up to four segment pairs
        if any(lines[i].distance(v.on[i], si) < 2 * lines[i].spacing and
               lines[j].distance(v.on[j], sj) < 2 * lines[j].spacing for v in same):
            continue
        res = _refine(atlas, lines[i], si, lines[j], sj, scale, tol)
        if res is None:
            continue
        si, sj, k, loc = res
        xyz = atlas.charts[k].points(loc[:1], loc[1:])[0]
        if any(np.linalg.norm(v.xyz - xyz) <= tol.merge * scale for v in same):
            continue
        uv = atlas.own_uv(xyz[None], k, loc[None])[0]
        same.append(_Vertex("cross", xyz, k, loc, uv, {i: si, j: sj}))
    return [v for vs in found.values() for v in vs]


# ---------------------------------------------------------------- graph

@dataclass
class _GEdge:
    """An edge of the graph: from vertex a to vertex b, samples in own uv and xyz."""
    a: int
    b: int
    kind: str
    uv: np.ndarray
    xyz: np.ndarray
    line: int | None = None       # net line index for line edges
    sa: float = 0.0               # s (line edges) or loop parameter p at a and b
    sb: float = 0.0
    loop: int | None = None


def _line_piece(surface: Surface, ln: _Line, sa: float, sb: float, va: _Vertex, vb: _Vertex,
                margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples (uv, xyz) of a line from s = sa to sb > sa (sb may pass `total` on closed lines);
    samples closer than margin * spacing to either end are left out (the ends are exact)."""
    j = np.arange(2 * ln.n if ln.closed else ln.n)
    t = ln.arc[j % ln.n] + (ln.total * (j // ln.n) if ln.closed else 0.0)
    gap = margin * ln.spacing
    idx = j[(t > sa + gap) & (t < sb - gap)] % ln.n
    uv = np.vstack([va.uv, ln.uv[idx], vb.uv])
    xyz = np.vstack([va.xyz, ln.xyz[idx], vb.xyz])
    return surface.unwrap(uv), xyz


def _trim(lines: list[_Line], verts: list[_Vertex]) -> None:
    """Deactivate vertices that bound nothing (dangling pieces), to a fixpoint (step 4)."""
    on_line: dict[int, list[int]] = {ln.index: [] for ln in lines}
    for vi, v in enumerate(verts):
        for li in v.on:
            on_line[li].append(vi)
    changed = True
    while changed:
        changed = False
        contrib: dict[tuple[int, int], int] = {}
        for ln in lines:
            act = [vi for vi in on_line[ln.index] if verts[vi].active]
            if ln.closed:               # a closed line passes through each of its vertices
                for vi in act:
                    contrib[vi, ln.index] = 2
                continue
            if not act:
                continue
            sig = [verts[vi].on[ln.index] for vi in act]
            lo, hi = min(sig), max(sig)
            for vi, s in zip(act, sig):
                contrib[vi, ln.index] = int(s > lo) + int(s < hi)
        for vi, v in enumerate(verts):
            if not v.active or v.kind in ("corner", "split"):
                continue
            if any(contrib.get((vi, li), 0) == 0 for li in v.on):
                v.active = False
                changed = True


def _frames(atlas: _Atlas, verts: list[_Vertex], which) -> dict[int, tuple[np.ndarray, ...]]:
    """{vertex: (r_u, r_v, unit normal)} in each vertex's own chart, one evaluation per chart."""
    out = {}
    which = list(which)
    for k in range(atlas.n):
        vs = [vi for vi in which if verts[vi].chart == k]
        if not vs:
            continue
        der = atlas.derivs(k, np.array([verts[vi].local for vi in vs]))
        nrm = np.cross(der.r_u, der.r_v)
        nrm /= np.linalg.norm(nrm, axis=1)[:, None]
        for m, vi in enumerate(vs):
            out[vi] = (der.r_u[m], der.r_v[m], nrm[m])
    return out


def _unit(t: np.ndarray) -> np.ndarray:
    return t / np.linalg.norm(t)


# ---------------------------------------------------------------- areas

def _green(chart: Surface, loops: list[np.ndarray], inner: int, side: int) -> np.ndarray:
    """oint F dv (L,) over closed (u, v) polygons, F(u, v) = int_{u_ref}^{u} |r_u x r_v|(s, v) ds,
    u_ref the polygon's smallest u; Gauss-Legendre with `side` nodes per polygon side and
    `inner` nodes in s. For a polygon not winding around a seam this is its enclosed area."""
    xs, ws = legendre.leggauss(side)
    ts, wt = (xs + 1) / 2, ws / 2
    xi, wi = legendre.leggauss(inner)
    fid = np.concatenate([np.full(len(loop), f) for f, loop in enumerate(loops)])
    p = np.concatenate(loops)
    q = np.concatenate([np.roll(loop, -1, axis=0) for loop in loops])
    uref = np.concatenate([np.full(len(loop), loop[:, 0].min()) for loop in loops])
    dv = q[:, 1] - p[:, 1]
    use = dv != 0                      # sides along u add nothing
    fid, p, q, uref, dv = fid[use], p[use], q[use], uref[use], dv[use]
    un = p[:, 0:1] + ts[None, :] * (q[:, 0:1] - p[:, 0:1])                  # (S, a)
    vn = p[:, 1:2] + ts[None, :] * (q[:, 1:2] - p[:, 1:2])
    half = (un - uref[:, None]) / 2
    us = uref[:, None, None] + half[..., None] * (xi[None, None, :] + 1)     # (S, a, b)
    vs = np.broadcast_to(vn[..., None], us.shape)
    der = chart.evaluate(us.ravel(), vs.ravel(), order=1)
    fval = np.linalg.norm(np.cross(der.r_u, der.r_v), axis=1).reshape(us.shape)
    contrib = ((half * (fval @ wi)) @ wt) * dv
    return np.bincount(fid, weights=contrib, minlength=len(loops))


def _cap(chart: Surface, v_top: float, n: int = 64) -> float:
    """Area of the chart's band v0 <= v <= v_top over one period of u (mm^2)."""
    d = chart.domain
    x, w = legendre.leggauss(n)
    us = d.u0 + (x + 1) * d.width / 2
    vs = d.v0 + (x + 1) * (v_top - d.v0) / 2
    uu, vv = np.meshgrid(us, vs)
    der = chart.evaluate(uu.ravel(), vv.ravel(), order=1)
    da = np.linalg.norm(np.cross(der.r_u, der.r_v), axis=1).reshape(n, n)
    return float(w @ da @ w * d.width * (v_top - d.v0) / 4)


def _face_areas(atlas: _Atlas, faces_xyz: list[np.ndarray], faces_uv: list[np.ndarray],
                tol: Tolerances) -> np.ndarray:
    """Area (F,) in mm^2 of each face from its boundary samples (step 6).

    Each face goes to a chart whose `chart_quality` stays above `area_chart_quality` along its
    boundary, preferably one in which the boundary does not wind around the u seam, and among
    those the one with the best worst quality. On an atlas (charts periodic in u
    with poles at both ends of v) a face may contain a pole of every chart: its boundary then
    winds w = +-1 times, and the polygon closed along the pole line encloses the face
    (oint - w cap(v_s), cap = area below the start's v) or, for the other pole, its complement;
    a face holding both poles of a chart does not wind and gives minus its complement. The
    value in (0, chart area) is the face's area.
    """
    groups: dict[tuple[int, bool], list[tuple[int, np.ndarray, int]]] = {}
    for f, (xyz, uv) in enumerate(zip(faces_xyz, faces_uv)):
        cands = []
        for k in range(atlas.n):
            loc = atlas.coords(k, xyz, uv)
            loop, wind = atlas.unwrap(k, loc)
            q = float(atlas.quality(k, loc).min())
            # a boundary passing (next to) a pole has no reliable winding: such charts go last
            cands.append((q < tol.area_chart_quality, any(wind), -q, k, loop, wind))
        cands.sort(key=lambda c: c[:3])
        _, wound, _, k, loop, wind = cands[0]
        if wound and not (atlas.by_xyz and wind[0] in (-1, 1) and wind[1] == 0):
            raise GeometryError(f"face {f} winds around a seam in every chart (winding {wind}): "
                                "it is not a disk in the parameter domain")
        if wound:
            # close the polygon at the start shifted by the period: the side back to the start
            # itself then runs along u (dv = 0) and adds nothing
            loop = np.vstack([loop, loop[0] + [wind[0] * atlas.periods(k)[0], 0.0]])
        groups.setdefault((k, wound), []).append((f, loop, wind[0] if wound else 0))
    areas = np.zeros(len(faces_xyz))
    for (k, wound), items in groups.items():
        chart = atlas.charts[k]
        # a wound boundary spans a whole period of u: more nodes for F
        inner = tol.area_inner_nodes * (4 if wound else 1)
        vals = _green(chart, [loop for _, loop, _ in items], inner, tol.area_side_nodes)
        total = _cap(chart, chart.domain.v1) if atlas.by_xyz else math.inf
        for (f, loop, w), val in zip(items, vals):
            if not wound:
                # no winding: the face holds no pole (val) or, on an atlas, both (total + val)
                cand = (val, total + val)
            else:
                cap = _cap(chart, float(loop[0, 1]))
                cand = (val - w * cap, val + w * (total - cap))      # south pole, north pole
            ok = [a for a in cand if 0 < a < total]
            if len(ok) != 1:
                raise GeometryError(f"face {f}: no consistent area in chart {k} (candidates "
                                    f"{cand[0]:.6g}, {cand[1]:.6g} of {total:.6g} mm^2): the face "
                                    "is clockwise or not a disk")
            areas[f] = ok[0]
    return areas


# ---------------------------------------------------------------- the builder

def build_patches(surface: Surface, net, *, tol: Tolerances = TOL, strict: bool = True) -> Patches:
    """Principal patches of `net` on `surface` (see the module docstring for the method).

    net: has `lines`, each with `family` ("max" | "min"), `closed` (bool), `uv` (n, 2) and
    `xyz` (n, 3) (mm; computed from uv when absent). Closed lines may or may not repeat their
    first sample at the end; open lines end on the domain boundary or dangle.
    strict: raise GeometryError when the graph fails its checks (Euler characteristic, the
    outside of the boundary mixed with interior edges, an edge not shared by two patches);
    False records them in `warnings` (faces that are no disks still fail at the areas).
    Returns `Patches`; ids are 0..F-1 in the order faces were traced.
    """
    return _Builder(surface, net, tol, strict).run()


class _Builder:
    """The state of one `build_patches` call; one method per step of the module docstring."""

    def __init__(self, surface: Surface, net, tol: Tolerances, strict: bool):
        self.surface, self.tol, self.strict = surface, tol, strict
        self.atlas = _Atlas(surface)
        self.warnings: list[str] = []
        self.lines, self.scale = _prepare_lines(net, surface, tol)
        self.by_index = {ln.index: ln for ln in self.lines}
        self.loops, self.chi_expected = _boundary_loops(surface, self.atlas.closed_atlas)
        self.verts: list[_Vertex] = []
        self.on_line: dict[int, list[int]] = {}
        self.on_loop: dict[int, list[int]] = {}
        self.dropped: list[int] = []

    def fail(self, msg: str) -> None:
        if self.strict:
            raise GeometryError(msg)
        self.warnings.append(msg)

    # -- steps 1-3: line ends, crossings, boundary vertices
    def snap_ends(self) -> None:
        """Open line ends on the boundary are moved exactly onto it (step 3)."""
        for ln in self.lines:
            if ln.closed or not self.loops:
                continue
            for e, i in ((0, 0), (1, ln.n - 1)):
                hit = _snap_to_boundary(ln.uv[i], self.loops, self.surface, self.tol)
                if hit is not None:
                    li, p, uv = hit
                    ln.uv[i] = uv
                    ln.xyz[i] = self.surface.points(uv[:1], uv[1:])[0]
                    ln.ends[e] = (li, p)
            ln.set_arc()
        for ln in self.lines:
            ln.local = [self.atlas.coords(k, ln.xyz, ln.uv) for k in range(self.atlas.n)]

    def boundary_vertex(self, li: int, p: float, kind: str) -> int:
        """Index of the vertex at loop parameter p (made when new; coinciding ones are one)."""
        length = self.loops[li].length
        for vi, v in enumerate(self.verts):
            if v.loop is not None and v.loop[0] == li:
                d = abs(v.loop[1] - p)
                if min(d, length - d) < self.tol.boundary_snap:
                    return vi
        uv = self.surface.unwrap(self.loops[li].point(p))[0]
        xyz = self.surface.points(uv[:1], uv[1:])[0]
        self.verts.append(_Vertex(kind, xyz, 0, uv.copy(), uv.copy(), {}, loop=(li, p)))
        return len(self.verts) - 1

    def make_vertices(self) -> None:
        self.verts = _crossings(self.atlas, self.lines, self.scale, self.tol)
        for li, loop in enumerate(self.loops):
            if loop.corners:
                for s in range(loop.length):
                    self.boundary_vertex(li, float(s), "corner")
        for ln in self.lines:
            for e, s in ((0, 0.0), (1, ln.total)):
                if ln.ends[e] is not None:
                    vi = self.boundary_vertex(ln.ends[e][0], ln.ends[e][1], "end")
                    self.verts[vi].on[ln.index] = s

    # -- step 4: trimming, and the extra vertices loops need
    def trim(self) -> None:
        _trim(self.lines, self.verts)
        self.on_line = {ln.index: [] for ln in self.lines}
        for vi, v in enumerate(self.verts):
            if v.active:
                for li in v.on:
                    self.on_line[li].append(vi)
        for ln in self.lines:
            if len(self.on_line[ln.index]) < (1 if ln.closed else 2):
                self.dropped.append(ln.index)
                self.warnings.append(
                    f"line {ln.index} ({ln.family}, {'closed' if ln.closed else 'open'}) bounds no "
                    "patch (fewer than two vertices after trimming): left out")

    def split_loops(self) -> None:
        """A closed line or boundary loop with one vertex gets a second one opposite (target pi)."""
        atlas = self.atlas
        for ln in self.lines:
            if ln.closed and len(self.on_line[ln.index]) == 1:
                v0 = self.verts[self.on_line[ln.index][0]]
                s = ln.clamp(v0.on[ln.index] + ln.total / 2)
                k = _best_chart(atlas, ln, s)
                loc, _ = ln.local_eval(atlas, k, s, ln.local[k][ln.nearest_sample(s)])
                xyz = atlas.charts[k].points(loc[:1], loc[1:])[0]
                self.verts.append(_Vertex("split", xyz, k, loc, atlas.own_uv(xyz[None], k, loc[None])[0],
                                          {ln.index: s}))
                self.on_line[ln.index].append(len(self.verts) - 1)
        self.on_loop = {li: [] for li in range(len(self.loops))}
        for vi, v in enumerate(self.verts):
            if v.active and v.loop is not None:
                self.on_loop[v.loop[0]].append(vi)
        for li, loop in enumerate(self.loops):
            while len(self.on_loop[li]) < 2:      # cylinder ends may have none at all
                vs = self.on_loop[li]
                p0 = (self.verts[vs[0]].loop[1] + loop.length / 2) % loop.length if vs else 0.0
                vi = self.boundary_vertex(li, p0, "split")
                self.verts[vi].active = True
                self.on_loop[li].append(vi)

    # -- step 5: edges, rotation system, faces
    def make_edges(self) -> list[_GEdge]:
        surface, verts, tol = self.surface, self.verts, self.tol
        gedges: list[_GEdge] = []
        spacing = float(np.median(np.concatenate(
            [np.linalg.norm(np.diff(ln.xyz, axis=0), axis=1) for ln in self.lines])))
        for ln in self.lines:
            vs = sorted(self.on_line[ln.index], key=lambda vi: verts[vi].on[ln.index])
            if ln.closed:
                pairs = list(zip(vs, vs[1:] + vs[:1])) if vs else []
            else:
                pairs = list(zip(vs[:-1], vs[1:]))
            for a, b in pairs:
                sa, sb = verts[a].on[ln.index], verts[b].on[ln.index]
                if ln.closed and sb <= sa:
                    sb += ln.total
                uv, xyz = _line_piece(surface, ln, sa, sb, verts[a], verts[b], tol.sample_margin)
                gedges.append(_GEdge(a, b, ln.family, uv, xyz, line=ln.index, sa=sa, sb=sb))
        for li, loop in enumerate(self.loops):
            vs = sorted(self.on_loop[li], key=lambda vi: verts[vi].loop[1])
            for a, b in zip(vs, vs[1:] + vs[:1]):
                pa, pb = verts[a].loop[1], verts[b].loop[1]
                if pb <= pa:
                    pb += loop.length
                probe = surface.unwrap(loop.point(np.linspace(pa, pb, 33)))
                length = float(np.linalg.norm(np.diff(surface.points(probe[:, 0], probe[:, 1]), axis=0),
                                              axis=1).sum())
                m = int(np.clip(math.ceil(length / spacing) + 1, tol.boundary_samples_min, 4000))
                uv = surface.unwrap(loop.point(np.linspace(pa, pb, m)))
                uv[0], uv[-1] = verts[a].uv, verts[b].uv
                uv = surface.unwrap(uv)
                gedges.append(_GEdge(a, b, "boundary", uv, surface.points(uv[:, 0], uv[:, 1]),
                                     sa=pa, sb=pb, loop=li))
        return gedges

    def half_edge_tangents(self, gedges: list[_GEdge]):
        """Origins (H,), unit 3D tangents (H, 3) of the half-edges 2e (a -> b), 2e + 1 (b -> a),
        and the frames (r_u, r_v, normal) of their vertices."""
        atlas, verts = self.atlas, self.verts
        origin = np.empty(2 * len(gedges), int)
        tang = np.empty((2 * len(gedges), 3))
        frames = _frames(atlas, verts, {g.a for g in gedges} | {g.b for g in gedges})
        for e, g in enumerate(gedges):
            origin[2 * e], origin[2 * e + 1] = g.a, g.b
            if g.line is not None:
                ln = self.by_index[g.line]
                for h, vi, s, sign in ((2 * e, g.a, g.sa, 1.0), (2 * e + 1, g.b, g.sb, -1.0)):
                    v = verts[vi]
                    _, d = ln.local_eval(atlas, v.chart, s, v.local)
                    ru, rv, _ = frames[vi]
                    tang[h] = sign * _unit(ru * d[0] + rv * d[1])
            else:
                d = self.loops[g.loop].direction(g.sa)   # the side this edge runs along
                for h, vi, sign in ((2 * e, g.a, 1.0), (2 * e + 1, g.b, -1.0)):
                    ru, rv, _ = frames[vi]                # boundary vertices: chart 0, the surface
                    tang[h] = sign * _unit(ru * d[0] + rv * d[1])
        return origin, tang, frames

    def faces(self, gedges: list[_GEdge]):
        """Rotation system and face tracing; (faces, origin, angle, ccw_next)."""
        origin, tang, frames = self.half_edge_tangents(gedges)
        n_half = len(origin)
        rot: dict[int, np.ndarray] = {}
        ang = np.empty(n_half)
        pos = np.empty(n_half, int)
        for vi in np.unique(origin):
            hs = np.flatnonzero(origin == vi)
            nrm = frames[int(vi)][2]
            e1 = tang[hs[0]] - nrm * (tang[hs[0]] @ nrm)
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(nrm, e1)
            ang[hs] = np.mod(np.arctan2(tang[hs] @ e2, tang[hs] @ e1), TWO_PI)
            order = hs[np.argsort(ang[hs], kind="stable")]
            rot[int(vi)] = order
            pos[order] = np.arange(len(order))

        def ccw_next(h: int) -> int:
            hs = rot[origin[h]]
            return int(hs[(pos[h] + 1) % len(hs)])

        def next_half(h: int) -> int:
            # the face on the left of h continues clockwise from h's twin at the end vertex
            t = h ^ 1
            hs = rot[origin[t]]
            return int(hs[(pos[t] - 1) % len(hs)])

        seen = np.zeros(n_half, bool)
        faces: list[list[int]] = []
        for h0 in range(n_half):
            if seen[h0]:
                continue
            cyc, h = [], h0
            while not seen[h]:
                seen[h] = True
                cyc.append(h)
                h = next_half(h)
            if h != h0:
                raise GeometryError("face tracing did not close (inconsistent rotation system)")
            outer = [gedges[x >> 1].kind == "boundary" and (x & 1) == 1 for x in cyc]
            if any(outer):
                if not all(outer):
                    self.fail("a face mixes the outside of the boundary with interior edges: lines "
                              "cross the boundary or the boundary orientation is inconsistent")
                continue
            faces.append(cyc)
        return faces, origin, ang, ccw_next

    # -- step 7: corners
    def corners(self, cyc: list[int], origin, ang, ccw_next) -> tuple[list, list, list]:
        """Targets, measured interior angles and positions of the corners of one face."""
        tgt, meas, cxyz = [], [], []
        for h in cyc:
            v = self.verts[origin[h]]
            nxt = ccw_next(h)
            theta = TWO_PI if nxt == h else float(np.mod(ang[nxt] - ang[h], TWO_PI))
            if v.loop is not None:
                target = theta                          # boundary: the true 3D angle (4.1)
            elif v.kind == "split":
                target = PI
            else:                                       # two lines: a multiple of pi / 2
                target = int(np.clip(round(theta / HALF_PI), 1, 3)) * HALF_PI
                if abs(theta - target) > math.radians(self.tol.angle_warn_deg):
                    self.warnings.append(f"corner at {np.round(v.xyz, 3).tolist()}: measured "
                                         f"{math.degrees(theta):.1f} deg, target "
                                         f"{math.degrees(target):.0f} deg")
            tgt.append(target)
            meas.append(theta)
            cxyz.append(v.xyz)
        return tgt, meas, cxyz

    # -- the whole build
    def run(self) -> Patches:
        surface = self.surface
        self.snap_ends()
        self.make_vertices()
        self.trim()
        self.split_loops()
        gedges = self.make_edges()
        faces, origin, ang, ccw_next = self.faces(gedges)
        nv = len({g.a for g in gedges} | {g.b for g in gedges})
        ne = len(gedges)
        if not faces:
            raise GeometryError(f"the net gives no patch: no line crosses a line of the other family "
                                f"({len(self.dropped)} of {len(self.lines)} lines bound nothing)")
        euler = nv - ne + len(faces)
        if euler != self.chi_expected:
            self.fail(f"Euler characteristic V - E + F = {nv} - {ne} + {len(faces)} = {euler}, "
                      f"expected {self.chi_expected}: some face is not a disk (e.g. a line crossing "
                      "no line of the other family around a handle)")

        # step 6: areas, from each face's boundary samples
        faces_xyz, faces_uv, corner = [], [], []
        for cyc in faces:
            parts = [(gedges[h >> 1], bool(h & 1)) for h in cyc]
            faces_xyz.append(np.concatenate([(g.xyz[::-1] if r else g.xyz)[:-1] for g, r in parts]))
            faces_uv.append(np.concatenate([(g.uv[::-1] if r else g.uv)[:-1] for g, r in parts]))
            corner.append(self.corners(cyc, origin, ang, ccw_next))
        areas = _face_areas(self.atlas, faces_xyz, faces_uv, self.tol)
        if np.any(areas <= 0):
            bad = np.flatnonzero(areas <= 0).tolist()
            raise GeometryError(f"faces {bad[:10]} have non-positive area (clockwise in the chart)")

        edge_obj = [Edge(id=e, uv=g.uv, kind=g.kind) for e, g in enumerate(gedges)]
        rows = [[(edge_obj[h >> 1], bool(h & 1), *c) for h, *c in zip(cyc, *corner[f])]
                for f, cyc in enumerate(faces)]
        sides = [len(cyc) for cyc in faces]
        rows = _split_two_sided(surface, rows, sides, next_id=len(edge_obj))

        patches = tuple(Patch(id=f, edges=tuple((r[0], r[1]) for r in row),
                              corner_targets=np.array([r[2] for r in row]),
                              area_3d_mm2=float(areas[f]), sides=sides[f])
                        for f, row in enumerate(rows))
        counts = Counter(sides)
        if self.strict:
            _check_sharing(patches, closed=not self.loops)
        return Patches(patches=patches, vertices=nv, edges=ne, faces=len(faces), euler=euler,
                       euler_expected=self.chi_expected,
                       by_sides={str(k): counts[k] for k in sorted(counts)},
                       area_3d_mm2=float(areas.sum()),
                       corner_xyz=tuple(np.array([r[4] for r in row]) for row in rows),
                       corner_angles=tuple(np.array([r[3] for r in row]) for row in rows),
                       dropped_lines=tuple(self.dropped), warnings=tuple(self.warnings))


def _split_two_sided(surface: Surface, rows: list[list[tuple]], sides: list[int], *, next_id: int):
    """Split both curves of every two-sided face at their arc-length middle (section 4.2).

    rows: per face, (Edge, reversed, target, measured angle, corner xyz) per corner. The halves
    (`flatten.split_edge`, new ids from next_id) replace the parent in BOTH faces using it; the
    split point is a corner with target pi (measured pi: the curve is smooth there).
    """
    if 2 not in sides:
        return rows
    from .flatten import split_edge
    halves: dict[int, tuple[Edge, Edge]] = {}
    for f, row in enumerate(rows):
        if sides[f] == 2:
            for e, *_ in row:
                if e.id not in halves:
                    halves[e.id] = split_edge(surface, e, (next_id, next_id + 1))
                    next_id += 2
    out = []
    for row in rows:
        new = []
        for e, rev, target, theta, xyz in row:
            if e.id not in halves:
                new.append((e, rev, target, theta, xyz))
                continue
            a, b = halves[e.id]
            mid = a.uv[-1]
            first, second = (b, a) if rev else (a, b)
            new.append((first, rev, target, theta, xyz))
            new.append((second, rev, PI, PI, surface.points(mid[:1], mid[1:])[0]))
        out.append(new)
    return out


def _check_sharing(patches: Sequence[Patch], *, closed: bool) -> None:
    """Every line edge used once in each direction, every boundary edge once."""
    uses: dict[int, list[bool]] = {}
    kinds: dict[int, str] = {}
    for p in patches:
        for e, rev in p.edges:
            uses.setdefault(e.id, []).append(rev)
            kinds[e.id] = e.kind
    for eid, dirs in uses.items():
        want = 1 if kinds[eid] == "boundary" else 2
        if len(dirs) != want or (want == 2 and dirs[0] == dirs[1]):
            raise GeometryError(f"edge {eid} ({kinds[eid]}) is used {len(dirs)} times with "
                                f"directions {dirs}; expected {want}")
    if closed and any(k == "boundary" for k in kinds.values()):
        raise GeometryError("boundary edges on a closed surface")
