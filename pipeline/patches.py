"""Principal patches: the faces of the net of lines of curvature (paper section 4).

Units: model space in mm, angles in radians, (u, v) in the surface's own parameters; the
normal is n = r_u x r_v normalised and "counter-clockwise" means seen from its side.

`build_patches(surface, net)` intersects the lines of the two families (and the lines with
the domain boundary), builds the planar graph of the net on the surface and returns its faces
as `patch_types.Patch`es, every one of them: two-sided (lemon umbilics), three-sided and
N-sided (boundaries, umbilics), concave ones included.

Method
------
1. Lines. Each line of the net is a dense polyline with a fractional sample index sigma as its
   parameter. Geometry near a point is done in a local chart: on a surface with an atlas
   (`surface.charts()` whose charts have `inverse(xyz)`, the ellipsoid) the chart with the best
   `chart_quality` at that point, the coordinates coming from the 3D samples (so the pole and
   seam jumps of a line's own uv never matter); elsewhere the surface's own (u, v), unwrapped
   across periodic seams. Seams are therefore not edges of the graph: curves simply continue.
2. Crossings. Candidate pairs of (max segment, min segment) come from a k-d tree of segment
   midpoints in 3D; each pair is tested on the plane the two chords span. Every candidate is
   refined by Newton's method to the exact intersection of the two curves, each interpolated
   by the cubic through its four nearest samples in the local chart (the interpolants lie on
   the surface; the crossing is exact to round-off for them). Duplicates (a crossing at a
   shared sample is found from two segment pairs) are merged.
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
6. Areas. Each face's boundary samples are mapped to one chart (the best one in which the
   boundary does not wind around a pole or seam) and the area integral of |r_u x r_v| over
   the enclosed (u, v) polygon is done by Green's theorem: iint f du dv = oint F dv with
   F(u, v) = int_{u_ref}^{u} f(s, v) ds, Gauss-Legendre both along the polygon's sides and in s.
   Neighbouring faces share their polygon sides, so the areas tile the surface.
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
    newton_tol: float = 1e-12         # crossing refinement stops at |step| < this (index units)
    newton_iterations: int = 40
    residual: float = 1e-9            # refined crossing: the two curves this close (* model size)
    merge: float = 1e-7               # crossings of one pair closer than this (* model size): one
    sample_margin: float = 0.02       # samples this close to a vertex (index units) are dropped
    boundary_samples_min: int = 9     # samples of a boundary edge, at least
    area_inner_nodes: int = 12        # Gauss nodes of F(u, v) = int f ds (Green's theorem)
    area_side_nodes: int = 3          # Gauss nodes per polygon side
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
        if callable(charts):
            cs = list(charts())
            if cs and all(callable(getattr(c, "inverse", None)) for c in cs):
                self.charts, self.by_xyz = cs, True
        self.closed_atlas = self.by_xyz
        self.own_inverse = callable(getattr(surface, "inverse", None))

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
        """Sequentially unwrapped closed loop (n, 2) and its winding per periodic direction."""
        uv = np.array(uv, float)
        wind = []
        for j, p in enumerate(self.periods(k)):
            if p:
                d = np.diff(np.append(uv[:, j], uv[0, j]))
                d = np.mod(d + p / 2, p) - p / 2
                uv[1:, j] = uv[0, j] + np.cumsum(d[:-1])
                wind.append(int(round(d.sum() / p)))
        return uv, wind

    def derivs(self, k: int, uv: np.ndarray, order: int = 1) -> Derivatives:
        uv = np.atleast_2d(uv)
        return self.charts[k].evaluate(uv[:, 0], uv[:, 1], order=order)

    def own_uv(self, xyz: np.ndarray, k: int, uv_local: np.ndarray) -> np.ndarray:
        """(n, 2) surface-own parameters of points known in chart k."""
        if self.by_xyz and self.own_inverse:
            u, v = self.surface.inverse(np.atleast_2d(xyz))
            return np.column_stack([u, v])
        uv = np.atleast_2d(uv_local)
        u, v = self.surface.wrap(uv[:, 0].copy(), uv[:, 1].copy())
        return np.column_stack([u, v])


# ---------------------------------------------------------------- cubic interpolation in sigma

def _basis_coefficients() -> tuple[np.ndarray, np.ndarray]:
    """Power coefficients (4, 4) of the cubic Lagrange basis on nodes 0..3 and of its derivative."""
    from numpy.polynomial import polynomial as P
    c = np.zeros((4, 4))
    for k in range(4):
        roots = [j for j in range(4) if j != k]
        poly = P.polyfromroots(roots)
        c[k] = poly / P.polyval(k, poly)
    dc = np.zeros((4, 4))
    dc[:, :3] = c[:, 1:] * np.arange(1, 4)
    return c, dc


_LAG, _DLAG = _basis_coefficients()


@dataclass
class _Line:
    """A line of the net as the builder uses it."""
    index: int
    family: str
    closed: bool
    xyz: np.ndarray          # (n, 3)
    uv: np.ndarray           # (n, 2) own parameters
    local: list[np.ndarray]  # per chart (n, 2) raw chart coordinates
    ends: list = field(default_factory=lambda: [None, None])   # boundary (loop, p) of each end

    @property
    def n(self) -> int:
        return len(self.xyz)

    def window(self, sigma: float) -> tuple[np.ndarray, float]:
        """Indices of the 4 (or fewer) samples around sigma and sigma's local coordinate."""
        n = self.n
        m = min(4, n)
        if self.closed:
            w = math.floor(sigma) - 1
            return np.arange(w, w + 4) % n, sigma - w
        w = int(np.clip(math.floor(sigma) - 1, 0, n - m))
        return np.arange(w, w + m), sigma - w

    def local_eval(self, atlas: _Atlas, k: int, sigma: float, ref) -> tuple[np.ndarray, np.ndarray]:
        """Point and d/d sigma (each (2,)) of the interpolant in chart k near ref."""
        idx, x = self.window(sigma)
        pts = atlas.near(k, self.local[k][idx], ref)
        if len(idx) < 4:  # too few samples for a cubic: the chord
            i = int(np.clip(math.floor(x), 0, len(idx) - 2))
            d = pts[i + 1] - pts[i]
            return pts[i] + (x - i) * d, d
        powers = x ** np.arange(4)
        return (_LAG @ powers) @ pts, (_DLAG @ powers) @ pts

    def wrap_sigma(self, sigma: float) -> float:
        return sigma % self.n if self.closed else sigma

    def clamp_sigma(self, sigma: float) -> float:
        """Closed: wrapped into [0, n); open: clamped to the samples [0, n - 1]."""
        return sigma % self.n if self.closed else min(max(sigma, 0.0), self.n - 1.0)


def _prepare_lines(net, surface: Surface, atlas: _Atlas, scale: float, tol: Tolerances) -> list[_Line]:
    lines = []
    for i, ln in enumerate(net.lines):
        uv = np.array(ln.uv, float).reshape(-1, 2)
        xyz = getattr(ln, "xyz", None)
        xyz = surface.points(uv[:, 0], uv[:, 1]) if xyz is None else np.array(xyz, float).reshape(-1, 3)
        closed = bool(ln.closed)
        if len(xyz) != len(uv):
            raise GeometryError(f"net line {i}: {len(uv)} uv samples but {len(xyz)} xyz samples")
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
        lines.append(_Line(index=i, family=family, closed=closed, xyz=xyz, uv=uv, local=[]))
    return lines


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
    on: dict                     # line index -> sigma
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
    """(i, si, j, sj) approximate crossings: max line i at sigma si, min line j at sigma sj."""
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
        out.append((int(ai[p[m]]), float(ak[p[m]] + np.clip(s[m], 0, 1)),
                    int(bi[q[m]]), float(bk[q[m]] + np.clip(t[m], 0, 1))))
    return out


def _best_chart(atlas: _Atlas, line: _Line, sigma: float) -> int:
    i = int(round(sigma)) % line.n
    if atlas.n == 1:
        return 0
    q = [atlas.quality(k, line.local[k][i])[0] for k in range(atlas.n)]
    return int(np.argmax(q))


def _refine(atlas: _Atlas, li: _Line, si: float, lj: _Line, sj: float, scale: float, tol: Tolerances):
    """Newton on c_i(si) = c_j(sj) in the best local chart; (si, sj, chart, local uv) or None."""
    k = _best_chart(atlas, li, si)
    ref = li.local[k][int(round(si)) % li.n]
    for _ in range(tol.newton_iterations):
        ci, di = li.local_eval(atlas, k, si, ref)
        cj, dj = lj.local_eval(atlas, k, sj, ref)
        jac = np.column_stack([di, -dj])
        try:
            step = np.linalg.solve(jac, cj - ci)
        except np.linalg.LinAlgError:
            return None
        step = np.clip(step, -1.0, 1.0)
        si, sj = li.clamp_sigma(si + step[0]), lj.clamp_sigma(sj + step[1])
        if np.max(np.abs(step)) < tol.newton_tol:
            break
    ci, _ = li.local_eval(atlas, k, si, ref)
    cj, _ = lj.local_eval(atlas, k, sj, ref)
    pi_, pj = atlas.charts[k].points(ci[:1], ci[1:]), atlas.charts[k].points(cj[:1], cj[1:])
    if np.linalg.norm(pi_ - pj) > tol.residual * scale:
        return None
    return si, sj, k, 0.5 * (ci + cj)


def _sigma_close(ln: _Line, a: float, b: float, eps: float) -> bool:
    d = abs(a - b)
    if ln.closed:
        d = min(d, ln.n - d)
    return d < eps


def _crossings(atlas: _Atlas, lines: list[_Line], scale: float, tol: Tolerances) -> list[_Vertex]:
    found: dict[tuple[int, int], list[_Vertex]] = {}
    for i, si, j, sj in _candidates(lines, tol):
        res = _refine(atlas, lines[i], si, lines[j], sj, scale, tol)
        if res is None:
            continue
        si, sj, k, loc = res
        xyz = atlas.charts[k].points(loc[:1], loc[1:])[0]
        same = found.setdefault((i, j), [])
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
    sa: float = 0.0               # sigma (line edges) or loop parameter p at a and b
    sb: float = 0.0
    loop: int | None = None


def _unwrap_own(surface: Surface, uv: np.ndarray) -> np.ndarray:
    uv = np.array(uv, float)
    d = surface.domain
    for j, (per, width) in enumerate(zip(surface.periodic, (d.width, d.height))):
        if per:
            uv[:, j] = np.unwrap(uv[:, j], period=width)
    return uv


def _line_piece(surface: Surface, ln: _Line, sa: float, sb: float, va: _Vertex, vb: _Vertex,
                margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples (uv, xyz) of a line from sigma sa to sb > sa (sb may pass n on closed lines)."""
    ks = np.arange(math.floor(sa) + 1, math.ceil(sb))
    ks = ks[(ks > sa + margin) & (ks < sb - margin)]
    idx = ks % ln.n
    uv = np.vstack([va.uv, ln.uv[idx], vb.uv])
    xyz = np.vstack([va.xyz, ln.xyz[idx], vb.xyz])
    return _unwrap_own(surface, uv), xyz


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
            if ln.closed:
                for vi in act:
                    contrib[vi, ln.index] = 2 if len(act) >= 1 else 0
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


def _tangent_3d(atlas: _Atlas, k: int, local: np.ndarray, d_local: np.ndarray) -> np.ndarray:
    der = atlas.derivs(k, local)
    t = der.r_u[0] * d_local[0] + der.r_v[0] * d_local[1]
    return t / np.linalg.norm(t)


def _normal(atlas: _Atlas, k: int, local: np.ndarray) -> np.ndarray:
    der = atlas.derivs(k, local)
    n = np.cross(der.r_u[0], der.r_v[0])
    return n / np.linalg.norm(n)


# ---------------------------------------------------------------- areas

def _face_areas(atlas: _Atlas, faces_xyz: list[np.ndarray], faces_uv: list[np.ndarray],
                tol: Tolerances) -> np.ndarray:
    """Area (F,) in mm^2 of each face from its boundary samples (step 6)."""
    xs, ws = legendre.leggauss(tol.area_side_nodes)
    ts, wt = (xs + 1) / 2, ws / 2
    xi, wi = legendre.leggauss(tol.area_inner_nodes)
    per_chart: dict[int, list[tuple[int, np.ndarray]]] = {}
    for f, (xyz, uv) in enumerate(zip(faces_xyz, faces_uv)):
        order = range(atlas.n)
        cands = []
        for k in order:
            loc = atlas.coords(k, xyz, uv)
            cands.append((float(atlas.quality(k, loc).min()), k, loc))
        cands.sort(key=lambda c: -c[0])
        chosen = None
        for _, k, loc in cands:
            loop, wind = atlas.unwrap(k, loc)
            if not any(wind):
                chosen = (k, loop)
                break
        if chosen is None:
            raise GeometryError(f"face {f} winds around a seam or pole in every chart "
                                "(it is not a disk in the parameter domain)")
        per_chart.setdefault(chosen[0], []).append((f, chosen[1]))
    areas = np.zeros(len(faces_xyz))
    for k, items in per_chart.items():
        fid = np.concatenate([np.full(len(loop), f) for f, loop in items])
        p = np.concatenate([loop for _, loop in items])
        q = np.concatenate([np.roll(loop, -1, axis=0) for _, loop in items])
        uref = np.concatenate([np.full(len(loop), loop[:, 0].min()) for _, loop in items])
        dv = q[:, 1] - p[:, 1]
        use = dv != 0
        fid, p, q, uref, dv = fid[use], p[use], q[use], uref[use], dv[use]
        # nodes along each side: (S, a)
        un = p[:, 0:1] + ts[None, :] * (q[:, 0:1] - p[:, 0:1])
        vn = p[:, 1:2] + ts[None, :] * (q[:, 1:2] - p[:, 1:2])
        half = (un - uref[:, None]) / 2                            # (S, a)
        us = uref[:, None, None] + half[..., None] * (xi[None, None, :] + 1)   # (S, a, b)
        vs = np.broadcast_to(vn[..., None], us.shape)
        der = atlas.charts[k].evaluate(us.ravel(), vs.ravel(), order=1)
        fval = np.linalg.norm(np.cross(der.r_u, der.r_v), axis=1).reshape(us.shape)
        big_f = half * (fval @ wi)                                 # (S, a)
        contrib = (big_f @ wt) * dv
        areas += np.bincount(fid, weights=contrib, minlength=len(areas))
    return areas


# ---------------------------------------------------------------- the builder

def build_patches(surface: Surface, net, *, tol: Tolerances = TOL, strict: bool = True) -> Patches:
    """Principal patches of `net` on `surface` (see the module docstring for the method).

    net: has `lines`, each with `family` ("max" | "min"), `closed` (bool), `uv` (n, 2) and
    `xyz` (n, 3) (mm; computed from uv when absent). Closed lines may or may not repeat their
    first sample at the end; open lines end on the domain boundary or dangle.
    strict: raise GeometryError when the graph fails its checks (Euler characteristic, a face
    that is not a disk, an edge not shared by two patches); False records them in `warnings`.
    Returns `Patches`; ids are 0..F-1 in the order faces were traced.
    """
    atlas = _Atlas(surface)
    warnings: list[str] = []
    raw = [np.asarray(ln.xyz if getattr(ln, "xyz", None) is not None else
                      surface.points(np.asarray(ln.uv)[:, 0], np.asarray(ln.uv)[:, 1]), float)
           for ln in net.lines]
    if not raw:
        raise GeometryError("the net has no lines")
    allp = np.concatenate([r.reshape(-1, 3) for r in raw])
    scale = float(np.linalg.norm(allp.max(0) - allp.min(0))) or 1.0
    lines = _prepare_lines(net, surface, atlas, scale, tol)
    loops, chi_expected = _boundary_loops(surface, atlas.closed_atlas)

    # line ends on the boundary (snapped exactly onto it)
    for ln in lines:
        if ln.closed:
            continue
        for e, i in ((0, 0), (1, ln.n - 1)):
            hit = _snap_to_boundary(ln.uv[i], loops, surface, tol) if loops else None
            if hit is not None:
                li, p, uv = hit
                ln.uv[i] = uv
                ln.xyz[i] = surface.points(uv[:1], uv[1:])[0]
                ln.ends[e] = (li, p)
    for ln in lines:
        ln.local = [atlas.coords(k, ln.xyz, ln.uv) for k in range(atlas.n)]

    verts = _crossings(atlas, lines, scale, tol)
    by_index = {ln.index: ln for ln in lines}
    # boundary vertices: line ends, corners (merged when they coincide)
    bverts: dict[tuple[int, float], int] = {}

    def boundary_vertex(li: int, p: float, kind: str) -> int:
        for (l2, p2), vi in bverts.items():
            if l2 == li and min(abs(p2 - p), loops[li].length - abs(p2 - p)) < tol.boundary_snap:
                return vi
        uv = _unwrap_own(surface, loops[li].point(p))[0]
        xyz = surface.points(uv[:1], uv[1:])[0]
        verts.append(_Vertex(kind, xyz, 0, uv.copy(), uv.copy(), {}, loop=(li, p)))
        bverts[(li, p)] = len(verts) - 1
        return len(verts) - 1

    for li, loop in enumerate(loops):
        if loop.corners:
            for s in range(loop.length):
                boundary_vertex(li, float(s), "corner")
    for ln in lines:
        for e, sigma in ((0, 0.0), (1, float(ln.n - 1))):
            if ln.ends[e] is not None:
                vi = boundary_vertex(ln.ends[e][0], ln.ends[e][1], "end")
                verts[vi].on[ln.index] = sigma

    _trim(lines, verts)
    on_line: dict[int, list[int]] = {ln.index: [] for ln in lines}
    for vi, v in enumerate(verts):
        if v.active:
            for li in v.on:
                on_line[li].append(vi)
    dropped = []
    for ln in lines:
        if len(on_line[ln.index]) < (1 if ln.closed else 2):
            dropped.append(ln.index)
            warnings.append(f"line {ln.index} ({ln.family}, {'closed' if ln.closed else 'open'}) "
                            "bounds no patch (fewer than two vertices after trimming): left out")
    # a closed line with a single vertex: split its loop edge in the middle
    for ln in lines:
        if ln.closed and len(on_line[ln.index]) == 1:
            v0 = verts[on_line[ln.index][0]]
            s = ln.wrap_sigma(v0.on[ln.index] + ln.n / 2)
            k = _best_chart(atlas, ln, s)
            loc, _ = ln.local_eval(atlas, k, s, ln.local[k][int(round(s)) % ln.n])
            xyz = atlas.charts[k].points(loc[:1], loc[1:])[0]
            verts.append(_Vertex("split", xyz, k, loc, atlas.own_uv(xyz[None], k, loc[None])[0],
                                 {ln.index: s}))
            on_line[ln.index].append(len(verts) - 1)
    # boundary loops without any vertex get one (cylinder ends), single-vertex loops a second
    on_loop: dict[int, list[int]] = {li: [] for li in range(len(loops))}
    for vi, v in enumerate(verts):
        if v.active and v.loop is not None:
            on_loop[v.loop[0]].append(vi)
    for li, loop in enumerate(loops):
        while len(on_loop[li]) < 2:
            p0 = verts[on_loop[li][0]].loop[1] + loop.length / 2 if on_loop[li] else 0.0
            p0 = p0 % loop.length
            vi = boundary_vertex(li, p0, "split")
            verts[vi].active = True
            on_loop[li].append(vi)

    # edges
    gedges: list[_GEdge] = []
    spacing = float(np.median(np.concatenate([np.linalg.norm(np.diff(ln.xyz, axis=0), axis=1)
                                              for ln in lines])))
    for ln in lines:
        vs = sorted(on_line[ln.index], key=lambda vi: verts[vi].on[ln.index])
        if ln.closed:
            if not vs:
                continue
            pairs = list(zip(vs, vs[1:] + vs[:1]))
        else:
            pairs = list(zip(vs[:-1], vs[1:]))
        for a, b in pairs:
            sa, sb = verts[a].on[ln.index], verts[b].on[ln.index]
            if ln.closed and sb <= sa:
                sb += ln.n
            uv, xyz = _line_piece(surface, ln, sa, sb, verts[a], verts[b], tol.sample_margin)
            gedges.append(_GEdge(a, b, ln.family, uv, xyz, line=ln.index, sa=sa, sb=sb))
    for li, loop in enumerate(loops):
        vs = sorted(on_loop[li], key=lambda vi: verts[vi].loop[1])
        for a, b in zip(vs, vs[1:] + vs[:1]):
            pa, pb = verts[a].loop[1], verts[b].loop[1]
            if pb <= pa:
                pb += loop.length
            probe = loop.point(np.linspace(pa, pb, 33))
            probe = _unwrap_own(surface, probe)
            length = float(np.linalg.norm(np.diff(surface.points(probe[:, 0], probe[:, 1]), axis=0),
                                          axis=1).sum())
            m = int(np.clip(math.ceil(length / spacing) + 1, tol.boundary_samples_min, 4000))
            uv = _unwrap_own(surface, loop.point(np.linspace(pa, pb, m)))
            uv[0], uv[-1] = verts[a].uv, verts[b].uv
            uv = _unwrap_own(surface, uv)
            xyz = surface.points(uv[:, 0], uv[:, 1])
            gedges.append(_GEdge(a, b, "boundary", uv, xyz, sa=pa, sb=pb, loop=li))

    used = sorted({e.a for e in gedges} | {e.b for e in gedges})
    nv_graph, ne_graph = len(used), len(gedges)

    # half-edges: 2 e (a -> b), 2 e + 1 (b -> a); tangents at their origins
    n_half = 2 * len(gedges)
    origin = np.empty(n_half, int)
    tang = np.empty((n_half, 3))
    for e, g in enumerate(gedges):
        origin[2 * e], origin[2 * e + 1] = g.a, g.b
        if g.line is not None:
            ln = by_index[g.line]
            for h, vi, s, sign in ((2 * e, g.a, g.sa, 1.0), (2 * e + 1, g.b, g.sb, -1.0)):
                v = verts[vi]
                _, d = ln.local_eval(atlas, v.chart, ln.wrap_sigma(s), v.local)
                tang[h] = sign * _tangent_3d(atlas, v.chart, v.local, d)
        else:
            loop = loops[g.loop]
            d = loop.direction(g.sa)
            for h, vi, sign in ((2 * e, g.a, 1.0), (2 * e + 1, g.b, -1.0)):
                v = verts[vi]
                # at a corner vertex: the side this edge runs along (chart 0 = the surface)
                tang[h] = sign * _tangent_3d(atlas, 0, v.uv, d)
    rot: dict[int, list[int]] = {}
    ang = np.empty(n_half)
    for vi in used:
        hs = np.flatnonzero(origin == vi)
        v = verts[vi]
        nrm = _normal(atlas, v.chart, v.local)
        e1 = tang[hs[0]] - nrm * (tang[hs[0]] @ nrm)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(nrm, e1)
        a = np.mod(np.arctan2(tang[hs] @ e2, tang[hs] @ e1), TWO_PI)
        ang[hs] = a
        rot[vi] = [int(h) for h in hs[np.argsort(a, kind="stable")]]
    pos = np.empty(n_half, int)
    for vi, hs in rot.items():
        for k, h in enumerate(hs):
            pos[h] = k

    def dest(h: int) -> int:
        return origin[h ^ 1]

    def next_half(h: int) -> int:
        t = h ^ 1
        hs = rot[dest(h)]
        return hs[(pos[t] - 1) % len(hs)]

    def ccw_next(h: int) -> int:
        hs = rot[origin[h]]
        return hs[(pos[h] + 1) % len(hs)]

    seen = np.zeros(n_half, bool)
    faces: list[list[int]] = []
    exterior: list[list[int]] = []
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
                msg = ("a face mixes the outside of the boundary with interior edges: lines "
                       "cross the boundary or the boundary orientation is inconsistent")
                if strict:
                    raise GeometryError(msg)
                warnings.append(msg)
            exterior.append(cyc)
        else:
            faces.append(cyc)

    euler = nv_graph - ne_graph + len(faces)
    if euler != chi_expected:
        msg = (f"Euler characteristic V - E + F = {nv_graph} - {ne_graph} + {len(faces)} = {euler}, "
               f"expected {chi_expected}: some face is not a disk (a line crossing no line of "
               "the other family around a handle, or lines crossing the boundary)")
        if strict:
            raise GeometryError(msg)
        warnings.append(msg)

    # per face: samples, corners, targets
    faces_xyz, faces_uv = [], []
    corner_info = []
    for cyc in faces:
        pxyz, puv, tgt, meas, cxyz = [], [], [], [], []
        for k, h in enumerate(cyc):
            g = gedges[h >> 1]
            rev = bool(h & 1)
            xyz = g.xyz[::-1] if rev else g.xyz
            uv = g.uv[::-1] if rev else g.uv
            pxyz.append(xyz[:-1])
            puv.append(uv[:-1])
            vi = origin[h]
            v = verts[vi]
            nxt = ccw_next(h)
            theta = TWO_PI if nxt == h else float(np.mod(ang[nxt] - ang[h], TWO_PI))
            if v.loop is not None:
                target = theta                          # boundary: the true 3D angle (4.1)
            elif v.kind == "split":
                target = PI
            else:
                q = int(np.clip(round(theta / HALF_PI), 1, 3))
                target = q * HALF_PI
                if abs(theta - target) > math.radians(tol.angle_warn_deg):
                    warnings.append(f"corner at {np.round(v.xyz, 3).tolist()}: measured "
                                    f"{math.degrees(theta):.1f} deg, target {math.degrees(target):.0f}")
            tgt.append(target)
            meas.append(theta)
            cxyz.append(v.xyz)
        faces_xyz.append(np.concatenate(pxyz))
        # each edge's uv is continuous by itself; the loop is unwrapped per chart later
        faces_uv.append(np.concatenate(puv))
        corner_info.append((np.array(tgt), np.array(meas), np.array(cxyz)))

    areas = _face_areas(atlas, faces_xyz, faces_uv, tol)
    if np.any(areas <= 0):
        bad = np.flatnonzero(areas <= 0).tolist()
        raise GeometryError(f"faces {bad[:10]} have non-positive area (clockwise in the chart)")

    # Edge objects (one per graph edge, shared by the two faces)
    edge_obj = [Edge(id=e, uv=g.uv, kind=g.kind) for e, g in enumerate(gedges)]
    face_edges = [[(edge_obj[h >> 1], bool(h & 1)) for h in cyc] for cyc in faces]
    face_targets = [list(ci[0]) for ci in corner_info]
    face_meas = [list(ci[1]) for ci in corner_info]
    face_cxyz = [list(ci[2]) for ci in corner_info]
    sides = [len(cyc) for cyc in faces]

    # two-sided patches: split both curves at their arc-length middle (section 4.2)
    from .flatten import split_edge
    next_id = len(edge_obj)
    halves: dict[int, tuple[Edge, Edge]] = {}
    for f, fe in enumerate(face_edges):
        if sides[f] != 2:
            continue
        for e, _ in fe:
            if e.id not in halves:
                halves[e.id] = split_edge(surface, e, (next_id, next_id + 1))
                next_id += 2
    if halves:
        for f in range(len(face_edges)):
            new_e, new_t, new_m, new_x = [], [], [], []
            for k, (e, rev) in enumerate(face_edges[f]):
                if e.id in halves:
                    a, b = halves[e.id]
                    first, second = (b, a) if rev else (a, b)
                    mid = a.uv[-1]
                    new_e += [(first, rev), (second, rev)]
                    new_t += [face_targets[f][k], PI]
                    new_m += [face_meas[f][k], PI]
                    new_x += [face_cxyz[f][k], surface.points(mid[:1], mid[1:])[0]]
                else:
                    new_e.append((e, rev))
                    new_t.append(face_targets[f][k])
                    new_m.append(face_meas[f][k])
                    new_x.append(face_cxyz[f][k])
            face_edges[f], face_targets[f], face_meas[f], face_cxyz[f] = new_e, new_t, new_m, new_x

    patches = tuple(Patch(id=f, edges=tuple(face_edges[f]), corner_targets=np.array(face_targets[f]),
                          area_3d_mm2=float(areas[f]), sides=sides[f]) for f in range(len(faces)))
    counts = Counter(sides)
    by_sides = {str(k): counts[k] for k in sorted(counts)}
    if strict:
        _check_sharing(patches, closed=not loops)
    return Patches(patches=patches, vertices=nv_graph, edges=ne_graph, faces=len(faces), euler=euler,
                   euler_expected=chi_expected, by_sides=by_sides, area_3d_mm2=float(areas.sum()),
                   corner_xyz=tuple(np.array(x) for x in face_cxyz),
                   corner_angles=tuple(np.array(m) for m in face_meas),
                   dropped_lines=tuple(dropped), warnings=tuple(warnings))


def _check_sharing(patches: Sequence[Patch], *, closed: bool) -> None:
    """Every edge used once in each direction (closed surface) / boundary edges once."""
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
