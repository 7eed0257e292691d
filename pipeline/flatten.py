"""Flatten the edges of principal patches onto the plane, keeping their lengths (sections 3.1, 4.1, 5.1).

Units: mm; angles in radians; the plane is right-handed (x, y), seen from the surface's normal
side (n = r_u x r_v normalised), so a curve turning left on the surface turns left
(counter-clockwise) in the plane.

Method. Each edge's (u, v) samples are interpolated by a spline (degree 5 where there are
enough samples, 3 where the sample spacing jumps, `_interpolant`) in the cumulative 3D chord
length t. Along that smooth curve r(t) = S(u(t), v(t)) we integrate, interval by interval with
Gauss-Legendre nodes,
    s' = |r'|,   theta' = kg |r'| = (r' x r'') . n / |r'|^2,   (x, y)' = |r'| (cos theta, sin theta),
with r' = r_u u' + r_v v' and r'' = r_uu u'^2 + 2 r_uv u'v' + r_vv v'^2 + r_u u'' + r_v v''
(DESIGN.md). The planar curve has speed |r'| exactly, so its length IS the 3D length of the
same smooth curve; the quadrature (spectral within each interval) makes both accurate to
round-off. With `offset=t` the same (u, v) curves are flattened on the offset surface
r + t n (paper 5.1: lines of curvature of offsets correspond), whose derivatives need n_u,
n_v (second derivatives of r) and n_uu, n_uv, n_vv (third derivatives).

Surfaces with an atlas (`charts()`, `chart_quality`, `inverse`: the ellipsoid) flatten each edge
in the chart that is most regular along it, so edges near a pole of the given chart stay exact.

Angle conventions stored per edge: `phi[:, 0]`, `phi[:, 1]` are the signed angles from the
chord direction to the curve's tangent at its start and end (counter-clockwise positive).
A patch that runs the edge counter-clockwise sees the paper's delta (eq. 3, positive when the
curve leaves the polygon outward) as `FlatEdges.delta(id, reversed)`.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre
from scipy.interpolate import make_interp_spline

from .errors import GeometryError
from .geometry.diffgeo import geodesic_curvature, unit_normal
from .geometry.surface import Derivatives, Surface
from .patch_types import Edge

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Tolerances:
    """Numerical settings of the flattening, in one place."""
    nodes_per_interval: int = 8      # Gauss-Legendre nodes between consecutive samples
    spline_degree: int = 5           # interpolating spline in the chord-length parameter ...
    uneven_degree: int = 3           # ... and on unevenly sampled edges (see _interpolant)
    uneven_ratio: float = 1.5        # neighbouring sample steps differing more than this: uneven
    min_gap: float = 0.25            # samples closer than this * local spacing are dropped (_clean)
    degenerate_chord: float = 1e-9   # |chord| / length below this: a closed or folded edge
    split_newton_tol: float = 1e-15  # relative arc-length tolerance of `split_edge`
    chart_quality: float = 0.5       # atlas surfaces: change chart where chart_quality is below


TOL = Tolerances()


# ---------------------------------------------------------------- quadrature tables

def _gauss_tables(q: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes x (q,), weights w (q,) on [-1, 1] and the integration matrix S (q, q).

    (S @ f)[i] = integral from -1 to x_i of the degree q-1 interpolant of f at the nodes.
    """
    x, w = legendre.leggauss(q)
    vander = legendre.legvander(x, q - 1)
    integ = np.empty((q, q))
    for k in range(q):
        c = np.zeros(q)
        c[k] = 1.0
        integ[:, k] = legendre.legval(x, legendre.legint(c, lbnd=-1))
    return x, w, integ @ np.linalg.inv(vander)


# ---------------------------------------------------------------- offset surface

def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def offset_derivatives(der: Derivatives, t: float) -> Derivatives:
    """Derivatives up to order 2 of the offset r + t n from those of r up to order 3.

    n = N / |N| with N = r_u x r_v; with w = |N|: n_x = (N_x - n w_x) / w, w_x = n . N_x,
    n_xy = (N_xy - n_x w_y - n_y w_x - n w_xy) / w, w_xy = n_y . N_x + n . N_xy.
    """
    if der.r_uuu is None:
        raise ValueError("offset_derivatives needs derivatives of order 3")
    ru, rv, ruu, ruv, rvv = der.r_u, der.r_v, der.r_uu, der.r_uv, der.r_vv
    N = np.cross(ru, rv)
    Nu = np.cross(ruu, rv) + np.cross(ru, ruv)
    Nv = np.cross(ruv, rv) + np.cross(ru, rvv)
    Nuu = np.cross(der.r_uuu, rv) + 2.0 * np.cross(ruu, ruv) + np.cross(ru, der.r_uuv)
    Nuv = np.cross(der.r_uuv, rv) + np.cross(ruu, rvv) + np.cross(ru, der.r_uvv)
    Nvv = np.cross(der.r_uvv, rv) + 2.0 * np.cross(ruv, rvv) + np.cross(ru, der.r_vvv)
    w = np.linalg.norm(N, axis=1)[:, None]
    n = N / w
    wu, wv = _dot(n, Nu)[:, None], _dot(n, Nv)[:, None]
    nu = (Nu - n * wu) / w
    nv = (Nv - n * wv) / w
    wuu = (_dot(nu, Nu) + _dot(n, Nuu))[:, None]
    wuv = (_dot(nv, Nu) + _dot(n, Nuv))[:, None]
    wvv = (_dot(nv, Nv) + _dot(n, Nvv))[:, None]
    nuu = (Nuu - 2.0 * nu * wu - n * wuu) / w
    nuv = (Nuv - nu * wv - nv * wu - n * wuv) / w
    nvv = (Nvv - 2.0 * nv * wv - n * wvv) / w
    return Derivatives(r=der.r + t * n, r_u=ru + t * nu, r_v=rv + t * nv,
                       r_uu=ruu + t * nuu, r_uv=ruv + t * nuv, r_vv=rvv + t * nvv)


def _evaluate(surface: Surface, u: np.ndarray, v: np.ndarray, offset: float) -> Derivatives:
    if offset == 0.0:
        return surface.evaluate(u, v, order=2)
    return offset_derivatives(surface.evaluate(u, v, order=3), offset)


# ---------------------------------------------------------------- curve fitting

def _local_spacing(d: np.ndarray, half: int) -> np.ndarray:
    """(m,) median of the steps d (m,) in a window of `half` steps either side of each step
    (itself included; truncated at the ends)."""
    m = len(d)
    pad = np.concatenate([np.full(half, np.nan), d, np.full(half, np.nan)])
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1)
    return np.nanmedian(win, axis=1)[:m]


def _clean(pts: np.ndarray, min_gap: float, half_window: int = 5) -> np.ndarray:
    """Indices of the samples to keep: both ends, and interior samples not crowding a neighbour.

    A tracer cut at a crossing leaves a tiny last step, and a step ending at a knot line may
    leave a tiny one inside; interpolating through it would make the spline wiggle, so the
    interior sample of a step shorter than `min_gap` times the LOCAL spacing (the median of the
    steps around it) is dropped, one at a time, the shortest first (the ends are exact). The
    spacing must be local: the tracer samples densely where a line turns sharply (near
    umbilics, a few hundredths of a mm between samples), and a whole run of such samples
    measured against the median of the edge would be dropped, the spline would cut the bend
    and the flattened curve would turn by the wrong angle.
    """
    idx = np.arange(len(pts))
    while len(idx) > 2:
        d = np.linalg.norm(np.diff(pts[idx], axis=0), axis=1)
        if d.sum() <= 0:
            return np.array([0, len(pts) - 1])
        ratio = d / np.maximum(_local_spacing(d, half_window), 1e-300)
        k = int(np.argmin(ratio))
        if ratio[k] >= min_gap:
            break
        # step k joins kept samples k and k + 1: drop the interior one, else the one whose
        # other step is shorter (the merged step stays closest to the local spacing)
        if k == 0:
            drop = 1
        elif k == len(d) - 1:
            drop = k
        else:
            drop = k if d[k - 1] <= d[k + 1] else k + 1
        idx = np.delete(idx, drop)
    return idx


@dataclass(frozen=True)
class _Fit:
    """A fitted edge: kept samples, their parameters t (chord length) and the uv spline."""
    uv: np.ndarray
    t: np.ndarray
    spline: object
    kept: np.ndarray


def _interpolant(t: np.ndarray, uv: np.ndarray, tol: Tolerances):
    """Interpolating spline (not-a-knot ends) of the samples uv (m, 2) at chord lengths t (m,).

    Evenly sampled edges: degree `spline_degree` (spectrally accurate on smooth curves). The
    tracer samples densely where a line turns sharply (near umbilics, a few hundredths of a mm
    apart) and coarsely elsewhere; a quintic through such samples overshoots in the coarse
    steps next to a dense run, and the flattened curve then turns by a wrong angle (degrees,
    seen as Gauss-Bonnet failing on the two patches of the edge). Edges whose neighbouring
    steps differ more than `uneven_ratio` times, or whose first or last step is that much
    longer than the next, get degree `uneven_degree` (3) instead.
    """
    h = np.diff(t)
    r = tol.uneven_ratio
    # a short first or last step is only where the edge was cut (at a crossing, a split point)
    uneven = len(h) > 1 and bool(h[0] > r * h[1] or h[-1] > r * h[-2] or (
        len(h) > 3 and np.max(np.maximum(h[2:-1] / h[1:-2], h[1:-2] / h[2:-1])) > r))
    return make_interp_spline(t, uv, k=min(tol.uneven_degree if uneven else tol.spline_degree, len(t) - 1))


def _fit_edges(surface: Surface, edges: Sequence[Edge], tol: Tolerances) -> list[_Fit]:
    uvs = [surface.unwrap(e.uv) for e in edges]
    sizes = [len(uv) for uv in uvs]
    all_uv = np.concatenate(uvs)
    pts_all = surface.points(all_uv[:, 0], all_uv[:, 1])
    fits = []
    start = 0
    for e, uv, m in zip(edges, uvs, sizes):
        pts = pts_all[start:start + m]
        start += m
        kept = _clean(pts, tol.min_gap)
        if len(kept) < 2:
            raise GeometryError(f"edge {e.id}: fewer than two distinct samples")
        uv_k, pts_k = uv[kept], pts[kept]
        t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts_k, axis=0), axis=1))])
        if not np.all(np.diff(t) > 0):
            raise GeometryError(f"edge {e.id}: repeated samples")
        spline = _interpolant(t, uv_k, tol)
        fits.append(_Fit(uv=uv_k, t=t, spline=spline, kept=kept))
    return fits


# ---------------------------------------------------------------- the flattened edges

@dataclass(frozen=True, eq=False)
class FlatEdges:
    """Planar images of edges, all of them in arrays (E edges).

    ids (E,): edge ids; row of an id: `row(id)`.
    length (E,): arc length in mm, the same in 3D (of the fitted smooth curve) and in 2D.
    chord (E, 2): end point of the planar curve, which starts at the origin heading along +x.
    phi (E, 2): signed angles (start, end) from the chord direction to the tangent, CCW positive.
    segment_area (E,): signed area between curve and chord in mm^2, positive when the curve lies
        to the right of the chord (outside a patch that runs it counter-clockwise).
    turning (E,): total heading change (integral of kg ds) in radians.
    points (K, 2), arclength (K,), heading (K,): planar samples of all edges concatenated, at
        the kept input samples; edge row i owns points[starts[i]:starts[i+1]].
    kept: per edge, indices of the input samples used (crowding ones are dropped).
    tangents_3d (E, 2, 3), normals_3d (E, 2, 3): unit tangent (in the edge's direction) and the
        surface normal at the start and end, for corner angles.
    offset: the offset distance t in mm the edges were flattened on.
    points_complex (K,): derived, x + i y of `points`.
    """
    ids: np.ndarray
    length: np.ndarray
    chord: np.ndarray
    phi: np.ndarray
    segment_area: np.ndarray
    turning: np.ndarray
    points: np.ndarray
    arclength: np.ndarray
    heading: np.ndarray
    starts: np.ndarray
    kept: tuple[np.ndarray, ...]
    tangents_3d: np.ndarray
    normals_3d: np.ndarray
    offset: float

    def __post_init__(self):
        object.__setattr__(self, "_index", {int(i): k for k, i in enumerate(self.ids)})
        order = np.argsort(self.ids, kind="stable")
        object.__setattr__(self, "_order", order)
        object.__setattr__(self, "_sorted", self.ids[order])
        object.__setattr__(self, "points_complex", self.points[:, 0] + 1j * self.points[:, 1])

    def __len__(self) -> int:
        return len(self.ids)

    def row(self, edge_id: int) -> int:
        try:
            return self._index[int(edge_id)]
        except KeyError:
            raise GeometryError(f"edge {edge_id} was not flattened") from None

    def rows(self, edge_ids) -> np.ndarray:
        """Rows (k,) of many edge ids at once; GeometryError names any id not flattened."""
        ids = np.asarray(edge_ids, dtype=int).reshape(-1)
        pos = np.clip(np.searchsorted(self._sorted, ids), 0, len(self._sorted) - 1)
        missing = self._sorted[pos] != ids
        if np.any(missing):
            raise GeometryError(f"edges {sorted(set(ids[missing].tolist()))[:10]} were not flattened")
        return self._order[pos]

    def curve(self, edge_id: int) -> np.ndarray:
        """(k, 2) planar samples of one edge, starting at the origin."""
        r = self.row(edge_id)
        return self.points[self.starts[r]:self.starts[r + 1]]

    def deltas(self, rows: np.ndarray, reversed_: np.ndarray) -> np.ndarray:
        """(M, 2) the paper's delta at the start and end of each traversal, positive outward.

        For a patch running the edge counter-clockwise (outside on the right): forward,
        delta = (-phi_start, +phi_end); reversed (start and end swap, the chord turns by pi),
        delta = (-phi_end, +phi_start).
        """
        ph = self.phi[rows]
        rev = np.asarray(reversed_, bool)
        start = np.where(rev, -ph[:, 1], -ph[:, 0])
        end = np.where(rev, ph[:, 0], ph[:, 1])
        return np.stack([start, end], -1)

    def delta(self, edge_id: int, reversed_: bool = False) -> tuple[float, float]:
        d = self.deltas(np.array([self.row(edge_id)]), np.array([reversed_]))[0]
        return float(d[0]), float(d[1])


def flatten_edges(surface: Surface, edges: Sequence[Edge], offset: float = 0.0, *,
                  tol: Tolerances = TOL) -> FlatEdges:
    """Flatten every edge at once, keeping lengths; see the module docstring.

    surface: evaluated with order 2 (order 3 when offset != 0). edges: unique ids.
    offset: t in mm, the edges are flattened on r + t n (t < the smallest radius of curvature).
    """
    edges = list(edges)
    if not edges:
        raise ValueError("flatten_edges needs at least one edge")
    ids = np.array([e.id for e in edges], dtype=int)
    if len(np.unique(ids)) != len(ids):
        raise ValueError("flatten_edges: edge ids must be unique (use patch_types.unique_edges)")
    offset = float(offset)
    groups = _chart_groups(surface, edges, tol)
    if len(groups) == 1 and groups[0][0] is surface:
        return _flatten_on(surface, edges, offset, tol)
    parts = [(_flatten_on(chart, [e for _, e in members], offset, tol), [k for k, _ in members])
             for chart, members in groups]
    return _merge(parts, len(edges), offset)


def _chart_groups(surface: Surface, edges: list[Edge], tol: Tolerances):
    """[(chart, [(index, edge in that chart's parameters), ...]), ...].

    A surface with an atlas (`charts()`, `chart_quality`, `inverse`: the ellipsoid) flattens each
    edge in the chart whose worst `chart_quality` along it is best, so an edge near a pole of the
    given parameterisation is still fitted in a regular chart. Other surfaces: one group.
    """
    if not (hasattr(surface, "charts") and hasattr(surface, "chart_quality")):
        return [(surface, list(enumerate(edges)))]
    charts = [surface] + list(surface.charts())
    members: list[list] = [[] for _ in charts]
    for k, e in enumerate(edges):
        q0 = float(np.min(surface.chart_quality(e.uv[:, 0], e.uv[:, 1])))
        if q0 >= tol.chart_quality:
            members[0].append((k, e))
            continue
        xyz = surface.points(e.uv[:, 0], e.uv[:, 1])
        best, best_q, best_uv = 0, q0, e.uv
        for c, chart in enumerate(charts[1:], start=1):
            u, v = chart.inverse(xyz)
            qc = float(np.min(chart.chart_quality(u, v)))
            if qc > best_q:
                best, best_q, best_uv = c, qc, np.column_stack([u, v])
        if best:
            n0 = unit_normal(surface.evaluate(e.uv[:1, 0], e.uv[:1, 1], order=1))
            n1 = unit_normal(charts[best].evaluate(best_uv[:1, 0], best_uv[:1, 1], order=1))
            if not float(np.sum(n0 * n1)) > 0:
                raise GeometryError(f"chart {charts[best]!r} has the opposite normal of {surface!r}")
            e = Edge(id=e.id, uv=best_uv, kind=e.kind, split_of=e.split_of)
        members[best].append((k, e))
    return [(charts[c], m) for c, m in enumerate(members) if m]


def _merge(parts, n: int, offset: float) -> FlatEdges:
    """One FlatEdges from per-chart parts [(FlatEdges, original indices)], in the original order."""
    where = [None] * n
    for pi, (f, idx) in enumerate(parts):
        for r, k in enumerate(idx):
            where[k] = (pi, r)
    cat = lambda name: np.concatenate([getattr(parts[pi][0], name)[r:r + 1] for pi, r in where])  # noqa: E731
    pts, arc, head, kept, starts = [], [], [], [], [0]
    for pi, r in where:
        f = parts[pi][0]
        a, b = f.starts[r], f.starts[r + 1]
        pts.append(f.points[a:b])
        arc.append(f.arclength[a:b])
        head.append(f.heading[a:b])
        kept.append(f.kept[r])
        starts.append(starts[-1] + b - a)
    return FlatEdges(ids=cat("ids"), length=cat("length"), chord=cat("chord"), phi=cat("phi"),
                     segment_area=cat("segment_area"), turning=cat("turning"),
                     points=np.concatenate(pts), arclength=np.concatenate(arc),
                     heading=np.concatenate(head), starts=np.array(starts), kept=tuple(kept),
                     tangents_3d=cat("tangents_3d"), normals_3d=cat("normals_3d"), offset=offset)


def _flatten_on(surface: Surface, edges: list[Edge], offset: float, tol: Tolerances) -> FlatEdges:
    """flatten_edges for edges given in the parameters of `surface` itself."""
    ids = np.array([e.id for e in edges], dtype=int)
    q = tol.nodes_per_interval
    xg, wg, smat = _gauss_tables(q)
    fits = _fit_edges(surface, edges, tol)

    # nodes of every interval of every edge, plus the two ends of each edge (for tangents)
    n_int = np.array([len(f.t) - 1 for f in fits])
    uvn, d1n, d2n, halfs = [], [], [], []
    ends_uv, ends_d1 = [], []
    for f in fits:
        h = np.diff(f.t) / 2.0
        tn = (f.t[:-1, None] + (xg[None, :] + 1.0) * h[:, None]).ravel()
        uvn.append(f.spline(tn))
        d1n.append(f.spline(tn, 1))
        d2n.append(f.spline(tn, 2))
        halfs.append(h)
        te = np.array([f.t[0], f.t[-1]])
        ends_uv.append(f.spline(te))
        ends_d1.append(f.spline(te, 1))
    uvn, d1n, d2n = np.concatenate(uvn), np.concatenate(d1n), np.concatenate(d2n)
    ends_uv, ends_d1 = np.concatenate(ends_uv), np.concatenate(ends_d1)
    half = np.concatenate(halfs)                       # (I,)
    n_nodes = len(uvn)
    der = _evaluate(surface, np.concatenate([uvn[:, 0], ends_uv[:, 0]]),
                    np.concatenate([uvn[:, 1], ends_uv[:, 1]]), offset)
    du = np.concatenate([d1n[:, 0], ends_d1[:, 0]])
    dv = np.concatenate([d1n[:, 1], ends_d1[:, 1]])
    r1 = der.r_u * du[:, None] + der.r_v * dv[:, None]
    speed_all = np.linalg.norm(r1, axis=1)
    normal_all = unit_normal(der)
    if not np.all(np.isfinite(speed_all)) or np.any(speed_all <= 0) or not np.all(np.isfinite(normal_all)):
        raise GeometryError("flatten_edges: singular surface point or zero-speed curve on an edge")
    # ends: unit tangents and normals
    tan_e = (r1[n_nodes:] / speed_all[n_nodes:, None]).reshape(-1, 2, 3)
    nor_e = normal_all[n_nodes:].reshape(-1, 2, 3)
    # nodes: speed and heading rate theta' = kg |r'|
    nd = Derivatives(r=der.r[:n_nodes], r_u=der.r_u[:n_nodes], r_v=der.r_v[:n_nodes],
                     r_uu=der.r_uu[:n_nodes], r_uv=der.r_uv[:n_nodes], r_vv=der.r_vv[:n_nodes])
    kg = geodesic_curvature(nd, d1n[:, 0], d1n[:, 1], d2n[:, 0], d2n[:, 1])
    speed = speed_all[:n_nodes].reshape(-1, q)         # (I, q)
    rate = (kg * speed_all[:n_nodes]).reshape(-1, q)

    # edge bookkeeping over intervals: first interval of each edge
    first = np.concatenate([[0], np.cumsum(n_int)[:-1]])

    def seg_cumsum(inc: np.ndarray) -> np.ndarray:
        """Exclusive cumulative sum of per-interval increments (I, ...) restarting at each edge."""
        total = np.cumsum(inc, axis=0)
        excl = total - inc
        base = excl[first]
        return excl - np.repeat(base, n_int, axis=0)

    d_len = half * (speed @ wg)                        # (I,)
    d_theta = half * (rate @ wg)
    theta0 = seg_cumsum(d_theta)                       # heading at interval starts
    theta_n = theta0[:, None] + half[:, None] * (rate @ smat.T)     # (I, q) heading at nodes
    vel = speed[..., None] * np.stack([np.cos(theta_n), np.sin(theta_n)], -1)   # (I, q, 2)
    d_pos = half[:, None] * np.einsum("iqk,q->ik", vel, wg)               # (I, 2)
    pos0 = seg_cumsum(d_pos)                                               # (I, 2)
    pos_n = pos0[:, None, :] + half[:, None, None] * np.einsum("pq,iqk->ipk", smat, vel)
    # Green: area between curve and chord = 1/2 integral (x y' - y x'), chord through origin adds 0
    green = 0.5 * (pos_n[..., 0] * vel[..., 1] - pos_n[..., 1] * vel[..., 0])
    d_area = half * (green @ wg)
    s0 = seg_cumsum(d_len)

    last = first + n_int - 1
    length = s0[last] + d_len[last]
    turning = theta0[last] + d_theta[last]
    chord = pos0[last] + d_pos[last]
    area = np.add.reduceat(d_area, first)
    bad = np.linalg.norm(chord, axis=1) <= tol.degenerate_chord * length
    if np.any(bad):
        raise GeometryError(f"edges {ids[bad].tolist()} close on themselves (zero chord)")
    gamma = np.arctan2(chord[:, 1], chord[:, 0])
    wrap = lambda a: np.mod(a + math.pi, TWO_PI) - math.pi  # noqa: E731
    phi = np.stack([wrap(-gamma), wrap(turning - gamma)], -1)

    # planar samples at the kept input samples: interval starts plus each edge's end
    pts, arc, head, starts = [], [], [], [0]
    for k in range(len(fits)):
        sl = slice(first[k], first[k] + n_int[k])
        pts.append(np.vstack([pos0[sl], chord[k]]))
        arc.append(np.append(s0[sl], length[k]))
        head.append(np.append(theta0[sl], turning[k]))
        starts.append(starts[-1] + n_int[k] + 1)
    return FlatEdges(ids=ids, length=length, chord=chord, phi=phi, segment_area=area,
                     turning=turning, points=np.concatenate(pts), arclength=np.concatenate(arc),
                     heading=np.concatenate(head), starts=np.array(starts),
                     kept=tuple(f.kept for f in fits), tangents_3d=tan_e, normals_3d=nor_e,
                     offset=offset)


# ---------------------------------------------------------------- helpers for the patch builder

def corner_angles(flat: FlatEdges, edges: Sequence[tuple[Edge, bool]]) -> np.ndarray:
    """(N,) true 3D interior angles in (0, 2 pi) at the corners of a patch (corner k = start of edge k).

    The angle turns the outgoing tangent of edge k counter-clockwise about the normal onto the
    tangent pointing back along edge k - 1. Use it as the target at boundary corners (section
    4.1: a line of curvature meeting a boundary curve, or two boundary curves).
    """
    n = len(edges)
    out = np.empty((n, 3))
    back = np.empty((n, 3))
    nor = np.empty((n, 3))
    for k, (e, rev) in enumerate(edges):
        r = flat.row(e.id)
        t = flat.tangents_3d[r]
        out[k] = -t[1] if rev else t[0]
        nor[k] = flat.normals_3d[r, 1 if rev else 0]
        pe, prev = edges[k - 1]
        tp = flat.tangents_3d[flat.row(pe.id)]
        back[k] = tp[0] if prev else -tp[1]
    ang = np.arctan2(np.einsum("ij,ij->i", np.cross(out, back), nor), np.einsum("ij,ij->i", out, back))
    return np.mod(ang, TWO_PI)


def split_edge(surface: Surface, edge: Edge, ids: tuple[int, int], *, tol: Tolerances = TOL) -> tuple[Edge, Edge]:
    """Split `edge` at its arc-length middle (section 4.2, two-sided patches) into two Edges.

    The point is found on the same smooth curve `flatten_edges` integrates (base surface).
    The halves carry `ids`, the parent's kind and `split_of=edge.id`; the patch builder uses
    these two objects in BOTH patches that share the curve (target angle pi at the split).
    """
    [(chart, [(_, edge_c)])] = _chart_groups(surface, [edge], tol)
    fit = _fit_edges(chart, [edge_c], tol)[0]
    xg, wg, _ = _gauss_tables(tol.nodes_per_interval)

    def speed(tt: np.ndarray) -> np.ndarray:
        uv, d = fit.spline(tt), fit.spline(tt, 1)
        der = chart.evaluate(uv[:, 0], uv[:, 1], order=1)
        return np.linalg.norm(der.r_u * d[:, :1] + der.r_v * d[:, 1:], axis=1)

    def arc(a: float, b: float) -> float:
        h = (b - a) / 2.0
        return float(h * (speed(a + (xg + 1.0) * h) @ wg))

    pieces = np.array([arc(a, b) for a, b in zip(fit.t[:-1], fit.t[1:])])
    cum = np.concatenate([[0.0], np.cumsum(pieces)])
    target = cum[-1] / 2.0
    j = int(np.clip(np.searchsorted(cum, target) - 1, 0, len(pieces) - 1))
    tm = fit.t[j] + (fit.t[j + 1] - fit.t[j]) * (target - cum[j]) / pieces[j]
    for _ in range(50):  # Newton on s(t) = target; s' = speed
        step = (cum[j] + arc(fit.t[j], tm) - target) / speed(np.array([tm]))[0]
        tm -= step
        if abs(step) <= tol.split_newton_tol * fit.t[-1]:
            break
    mid = fit.spline(np.array([tm]))[0]
    uv = surface.unwrap(edge.uv)[fit.kept]
    if chart is not surface:  # back to the caller's parameters, next to its neighbour sample
        mu, mv = surface.inverse(chart.points(mid[:1], mid[1:]))
        ref = uv[int(np.clip(np.searchsorted(fit.t, tm), 1, len(uv) - 1))]
        mid = surface.unwrap(np.vstack([ref, [mu[0], mv[0]]]))[1]
    # drop samples that would crowd the new end point (against the spacing there, see _clean)
    j = int(np.clip(np.searchsorted(fit.t, tm) - 1, 0, len(fit.t) - 2))
    spacing = _local_spacing(np.diff(fit.t), 5)[j]
    left = uv[fit.t < tm - tol.min_gap * spacing]
    right = uv[fit.t > tm + tol.min_gap * spacing]
    a = Edge(id=ids[0], uv=np.vstack([left, mid]), kind=edge.kind, split_of=edge.id)
    b = Edge(id=ids[1], uv=np.vstack([mid, right]), kind=edge.kind, split_of=edge.id)
    return a, b
