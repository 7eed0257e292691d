"""Baselines for bench/bench_unfold.py: the unfolding stage done patch by patch with scipy, and the
same patches flattened as triangle meshes by libigl (LSCM, ARAP).

Both take the patches exactly as the pipeline hands them to `pipeline.unfold.unfold` (two-sided
patches already split into four edges with target pi at the split points by `patches.py` via
`flatten.split_edge`) and the flattened edges (`flatten.flatten_edges`); nothing here calls the
solvers of `pipeline/unfold.py`.

(a) `scipy_unfold`: per patch, the chord lengths, deltas and targets are gathered as the
    pipeline does; then
    - 3 edges: the chord triangle (no unknown; same candidates as the pipeline: the
      counter-clockwise triangle and its mirror images, the one with the smallest F_ang whose
      curved outline runs counter-clockwise);
    - 4 edges: F_ang(theta_0) of eqs. 4-11 in plain floats, minimised by
      `scipy.optimize.minimize_scalar(method="bounded")` on the feasible interval of theta_0
      (both triangles on the diagonal V1 V3 exist), corners relabelled so that V1 is the
      largest estimated angle Psi* = target - delta (the labelling of the paper's 4.1 formulas);
    - N >= 5: F_ang of eqs. 13-22 (fan from V_(N-1), concave vertices by the sign rules of
      eqs. 18-21) written here per patch in plain floats, minimised over the N - 3 fan angles
      by `scipy.optimize.minimize` (Nelder-Mead, +inf outside the feasible set) from the
      paper's start (Psi_i* fixed in turn), V_(N-1) the largest estimated angle unless that
      puts a thin side into the last triangle. Each labelling is tried (best estimate first)
      until two reach the same F_ang or one reaches the Gauss-Bonnet bound, as the pipeline
      does; the smallest F_ang is kept;
    then the polygon from its angles and sides, the curved outline (each flattened edge placed
    rigidly on its side) and the area (polygon + segments between edges and chords).
    Quads whose chord polygon crosses itself (Psi* outside the range of the 4.1 formulas) are
    solved as fans with one unknown in every labelling too, like the pipeline.
(b) `mesh_unfold`: each patch's region in the parameter domain (bounded by its edges' uv
    samples, in the chart of an atlas where the patch is a plain disk) triangulated
    (Delaunay of boundary samples and an interior grid, triangles with centroid inside),
    mapped to 3D by the surface and flattened by `igl.lscm` (two corners pinned, the map then
    scaled to the 3D perimeter), optionally followed by ARAP. Reported: corner angles of the
    2D boundary against the patch's corner targets (the 3D angles) and against the same
    polyline's angles in 3D, E_Area against the mesh's own 3D area and against the exact patch
    area, and boundary length errors 2D vs 3D.

Units: mm, radians inside, degrees and per cent in the figures.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize, minimize_scalar

PI = math.pi
TWO_PI = 2.0 * math.pi
FEASIBLE_MARGIN = 1e-10     # rad kept off the ends of the theta_0 interval (as the pipeline)
BOUNDARY_HIT = 1e-7         # rad: a theta_0 minimum this close to the interval's end is degenerate
SLACK = 0.5                 # a patch is settled within (1 + SLACK) * excess^2 / N of F_ang ...
SAME = 1e-6                 # ... or when two labellings reach F_ang within this (relative)
FAN_XATOL, FAN_FATOL = 1e-10, 1e-14   # Nelder-Mead: simplex size in theta (rad), spread of F
FAN_MAXITER = 1000          # Nelder-Mead iterations per unknown (a failing labelling stops there)


# ---------------------------------------------------------------- (a) per-patch scipy

@dataclass
class Prepared:
    """One patch as the solver sees it: sides s, corner deltas, targets, signed segment areas."""
    id: int
    n: int
    rows: list
    rev: list
    s: list
    delta: list
    target: list
    seg: list
    area_3d: float


def prepare(p, flat) -> Prepared:
    """Gather a patch's chord lengths, corner deltas (start of edge k + end of edge k - 1), targets
    and the signed areas between edges and chords, as `pipeline.unfold.unfold` does."""
    rows = flat.rows(p.edge_ids)
    rev = p.edge_reversed
    s = np.hypot(flat.chord[rows, 0], flat.chord[rows, 1])
    dl = flat.deltas(rows, rev)
    corner_delta = dl[:, 0] + np.roll(dl[:, 1], 1)
    seg = np.where(rev, -flat.segment_area[rows], flat.segment_area[rows])
    return Prepared(p.id, p.n, rows.tolist(), rev.tolist(), s.tolist(), corner_delta.tolist(),
                    [float(t) for t in p.corner_targets], seg.tolist(), p.area_3d_mm2)


def _acos(x: float) -> float:
    return math.acos(min(1.0, max(-1.0, x)))


def f_ang(psi, delta, target) -> float:
    """F_ang = sum (Psi_i + delta_i - target_i)^2 (eqs. 11, 22)."""
    return sum((p + d - t) ** 2 for p, d, t in zip(psi, delta, target))


# -- four edges (4.1)

def quad_psi(t0: float, a: float, b: float, c: float, d: float):
    """Psi (eq. 10) of the quad with sides a, b, c, d and angle t0 at V0 (eqs. 4-9)."""
    e2 = a * a + d * d - 2.0 * a * d * math.cos(t0)
    e = math.sqrt(max(e2, 1e-300))
    al0 = _acos((a * a + e2 - d * d) / (2.0 * a * e))
    th1 = _acos((b * b + e2 - c * c) / (2.0 * b * e))
    al1 = _acos((b * b + c * c - e2) / (2.0 * b * c))
    return [t0, th1 + al0, al1, TWO_PI - t0 - al0 - th1 - al1]


def _quad_objective(t0, a, b, c, d, dl, tg):
    return f_ang(quad_psi(t0, a, b, c, d), dl, tg)


def quad_interval(a, b, c, d):
    """Feasible theta_0 interval (lo, hi) (both triangles on V1 V3 exist), or None."""
    e_lo, e_hi = max(abs(a - d), abs(b - c)), min(a + d, b + c)
    if not e_lo < e_hi:
        return None
    lo = _acos((a * a + d * d - e_lo * e_lo) / (2.0 * a * d)) + FEASIBLE_MARGIN
    hi = _acos((a * a + d * d - e_hi * e_hi) / (2.0 * a * d)) - FEASIBLE_MARGIN
    return (lo, hi) if lo < hi else None


def solve_quad(s, delta, target, roll: int):
    """minimize_scalar on theta_0 with corner (j + roll) % 4 as V_j; (psi in patch order, F, ok)."""
    g = [(j + roll) % 4 for j in range(4)]
    a, b, c, d = (s[k] for k in g)
    iv = quad_interval(a, b, c, d)
    if iv is None:
        return None, math.inf, False
    dl, tg = [delta[k] for k in g], [target[k] for k in g]
    res = minimize_scalar(_quad_objective, bounds=iv, args=(a, b, c, d, dl, tg), method="bounded",
                          options={"xatol": 1e-12, "maxiter": 500})
    x = float(res.x)
    psi_r = quad_psi(x, a, b, c, d)
    psi = [0.0] * 4
    for j, k in enumerate(g):
        psi[k] = psi_r[j]
    # a minimum on the end of the interval is a degenerate quad (the pipeline's failure too)
    interior = min(x - iv[0], iv[1] - x) >= BOUNDARY_HIT
    return psi, f_ang(psi, delta, target), bool(res.success) and interior


# -- N >= 5 (4.3): the fan from V_(N-1)

def fan_psi(theta, s):
    """Psi (eqs. 13-16) of the polygon with sides s (s_k = |V_k V_(k+1)|) and fan angles theta
    (theta_i at V_i between V_i V_(i+1) and V_i V_(N-1), i < N - 3), or None when the last
    triangle (V_(N-3), V_(N-2), V_(N-1)) does not exist.

    Triangle i = (V_i, V_(i+1), V_(N-1)) with p = |V_i V_(N-1)|, q = s_i and theta_i at V_i:
    e = |V_(i+1) V_(N-1)| by the cosine theorem, alpha_i at V_(i+1) = acos((q^2 + e^2 - p^2) /
    (2 q e)), reset to 2 pi - alpha_i for theta_i < 0 (eq. 18) and to -alpha_i for
    theta_i > pi (eq. 20); beta_i = pi - theta_i - alpha_i (which is eqs. 19 and 21).
    """
    N = len(s)
    n = N - 3
    p = s[N - 1]
    psi = [0.0] * N
    al_prev = 0.0
    beta_sum = 0.0
    for i in range(n):
        th, q = theta[i], s[i]
        e2 = p * p + q * q - 2.0 * p * q * math.cos(th)
        e = math.sqrt(max(e2, 1e-300))
        al = _acos((q * q + e2 - p * p) / (2.0 * q * e))
        if th < 0.0:
            al = TWO_PI - al
        elif th > PI:
            al = -al
        psi[i] = th + al_prev
        beta_sum += PI - th - al
        p, al_prev = e, al
    q, r = s[N - 3], s[N - 2]
    xt = (p * p + q * q - r * r) / (2.0 * q * p)
    xa = (q * q + r * r - p * p) / (2.0 * q * r)
    if not (abs(xt) <= 1.0 and abs(xa) <= 1.0):
        return None
    tl, aL = math.acos(xt), math.acos(xa)
    psi[N - 3] = tl + al_prev
    psi[N - 2] = aL
    psi[N - 1] = beta_sum + PI - tl - aL
    return psi


def fan_objective(theta, s, delta, target) -> float:
    """F_ang(theta) of eq. 22 for one fan in the given labelling; +inf outside the feasible set."""
    psi = fan_psi(theta, s)
    return math.inf if psi is None else f_ang(psi, delta, target)


def fan_start(s, delta, target):
    """The paper's start: theta_0 = Psi_0*, theta_i = Psi_i* - alpha_(i-1) (Psi* = target - delta)."""
    N = len(s)
    ps = [t - d for t, d in zip(target, delta)]
    theta = []
    p, al = s[N - 1], 0.0
    for i in range(N - 3):
        th = ps[i] - al
        theta.append(th)
        q = s[i]
        e2 = p * p + q * q - 2.0 * p * q * math.cos(th)
        e = math.sqrt(max(e2, 1e-300))
        al = _acos((q * q + e2 - p * p) / (2.0 * q * e))
        al = TWO_PI - al if th < 0 else (-al if th > PI else al)
        p = e
    return theta


def _convex_start(s):
    """Fan angles of a convex polygon with sides s: the vertices of the polygon inscribed in a
    circle (radius by bisection), used where the paper's start is infeasible."""
    N = len(s)
    smax = max(s)
    k = s.index(smax)

    def angles(R):
        return [2.0 * math.asin(min(1.0, x / (2.0 * R))) for x in s]

    r0 = smax / 2.0
    inside = sum(angles(r0)) >= TWO_PI
    lo, hi = r0, r0 * 1e6
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        a = angles(mid)
        small = (sum(a) > TWO_PI) if inside else (sum(a) - 2 * a[k] < 0)
        lo, hi = (mid, hi) if small else (lo, mid)
    a = angles(0.5 * (lo + hi))
    if not inside:
        a[k] = TWO_PI - a[k]
    cum = np.concatenate([[0.0], np.cumsum(a)[:-1]])
    V = np.stack([np.cos(cum), np.sin(cum)], -1)
    th = []
    for i in range(N - 3):
        u, w = V[i + 1] - V[i], V[N - 1] - V[i]
        th.append(math.atan2(u[0] * w[1] - u[1] * w[0], u @ w))
    return th


def solve_fan(s, delta, target, roll: int, mirror: bool = False):
    """scipy.optimize.minimize (Nelder-Mead) over the N - 3 fan angles with corner (j + roll) % N
    as V_j; mirror: the mirror image of the chord polygon (angles -Psi). (psi, F, ok)."""
    N = len(s)
    g = [(j + roll) % N for j in range(N)]
    est = [target[k] - delta[k] for k in range(N)]
    if mirror:     # the mirror polygon has angles A = -Psi: deltas and targets negated
        dl_m = [-x for x in delta]
        tg_m = [(-e) % TWO_PI + d for e, d in zip(est, dl_m)]
    else:
        dl_m, tg_m = delta, target
    sr, dr, tr = [s[k] for k in g], [dl_m[k] for k in g], [tg_m[k] for k in g]
    x0 = fan_start(sr, dr, tr)
    if fan_psi(x0, sr) is None:
        x0 = _convex_start(sr)
    n = len(x0)
    res = minimize(fan_objective, np.array(x0), args=(sr, dr, tr), method="Nelder-Mead",
                   options={"xatol": FAN_XATOL, "fatol": FAN_FATOL, "maxiter": FAN_MAXITER * n,
                            "maxfev": 2 * FAN_MAXITER * n, "adaptive": n > 2})
    psi_r = fan_psi(res.x, sr)
    if psi_r is None:
        return None, math.inf, False
    psi = [0.0] * N
    for j, k in enumerate(g):
        psi[k] = psi_r[j]
    if mirror:
        psi = [-x + TWO_PI * round((e + x) / TWO_PI) for x, e in zip(psi, est)]
    return psi, f_ang(psi, delta, target), bool(res.success)


def _fan_order(s, est, N):
    """Labellings (rolls) best first: V_(N-1) (quads: V1) the largest estimated angle, fans with
    a thin side (< 5 % of the longest) in the last triangle last."""
    want = 1 if N == 4 else N - 1
    smax = max(s)
    score = []
    for r in range(N):
        sc = est[(want + r) % N]
        if N >= 5 and min(s[(N - 3 + r) % N], s[(N - 2 + r) % N]) < 0.05 * smax:
            sc -= 4.0 * TWO_PI
        score.append(-sc)
    return sorted(range(N), key=lambda r: score[r])


# -- three edges (4.2)

def triangle_psi(s, delta, target, seg):
    """The chord triangle: counter-clockwise angles or (a chord polygon that runs the other way)
    their mirror images -A_k with 2 pi added at one corner; smallest F_ang with a
    counter-clockwise curved outline."""
    a, b, c = s
    A = [_acos((a * a + c * c - b * b) / (2 * a * c)), _acos((a * a + b * b - c * c) / (2 * a * b)),
         _acos((b * b + c * c - a * a) / (2 * b * c))]
    cands = [A] + [[-x + (TWO_PI if k == j else 0.0) for k, x in enumerate(A)] for j in range(3)]
    best, best_f, any_pos = None, math.inf, False
    for cand in cands:
        pos = polygon_area(polygon(cand, s)) + sum(seg) > 0
        f = f_ang(cand, delta, target)
        key = (pos, -f)
        if best is None or key > (any_pos, -best_f):
            best, best_f, any_pos = cand, f, pos
    return best, best_f


# -- polygon, outline, area

def polygon(psi, s):
    """Corners (N, 2) with interior angles psi and sides s: V0 at 0, V0V1 along +x, ccw."""
    pts = [(0.0, 0.0)]
    x = y = h = 0.0
    for k in range(len(s) - 1):
        x += s[k] * math.cos(h)
        y += s[k] * math.sin(h)
        pts.append((x, y))
        h += PI - psi[k + 1]
    return np.array(pts)


def polygon_area(V) -> float:
    x, y = V[:, 0], V[:, 1]
    return 0.5 * float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())


def place_outline(V, prep: Prepared, flat):
    """The curved outline: each flattened edge moved rigidly onto its polygon side (patch order,
    each edge without its last point), and where each edge starts in it (N + 1,)."""
    ring, starts = [], [0]
    N = prep.n
    for k in range(N):
        r = prep.rows[k]
        pts = flat.points[flat.starts[r]:flat.starts[r + 1]]
        ch = flat.chord[r]
        if prep.rev[k]:
            pts, ch = pts[::-1] - ch, -ch
        side = V[(k + 1) % N] - V[k]
        ang = math.atan2(side[1], side[0]) - math.atan2(ch[1], ch[0])
        co, si = math.cos(ang), math.sin(ang)
        rot = np.array([[co, -si], [si, co]])
        ring.append(pts[:-1] @ rot.T + V[k])
        starts.append(starts[-1] + len(pts) - 1)
    return np.vstack(ring), np.array(starts)


@dataclass
class BaselineQuad:
    id: int
    n: int
    psi: list
    corners: np.ndarray
    outline: np.ndarray
    edge_starts: np.ndarray
    area_2d: float
    area_3d: float
    f_ang: float
    angle_error_deg: np.ndarray
    ok: bool


@dataclass
class BaselineResult:
    quads: list = field(default_factory=list)
    solve_seconds: float = 0.0
    total_seconds: float = 0.0

    @property
    def e_ang_ave_deg(self) -> float:
        return float(np.concatenate([q.angle_error_deg for q in self.quads if q.ok]).mean())

    @property
    def e_ang_max_deg(self) -> float:
        return float(np.concatenate([q.angle_error_deg for q in self.quads if q.ok]).max())

    @property
    def e_area_pct(self) -> float:
        a2 = sum(q.area_2d for q in self.quads if q.ok)
        a3 = sum(q.area_3d for q in self.quads if q.ok)
        return abs(a2 - a3) / a3 * 100.0

    @property
    def failures(self) -> int:
        return sum(not q.ok for q in self.quads)


def _settled(best, hits, floor):
    return best <= floor or hits >= 2


def solve_patch(prep: Prepared):
    """Angles psi (patch order), F_ang and success for one prepared patch (module docstring)."""
    N, s, dl, tg = prep.n, prep.s, prep.delta, prep.target
    if N == 3:
        psi, F = triangle_psi(s, dl, tg, prep.seg)
        return psi, F, True
    est = [t - d for t, d in zip(tg, dl)]
    order = _fan_order(s, est, N)
    excess = sum(est) - (N - 2) * PI
    floor = excess * excess / N * (1.0 + SLACK) + N * 1e-18
    best_psi, best, hits = None, math.inf, 0

    def consider(psi, F, ok):
        nonlocal best_psi, best, hits
        if psi is None or not ok or not polygon_area(polygon(psi, s)) + sum(prep.seg) > 0:
            return
        if best < math.inf and abs(F - best) <= SAME * best + 1e-24:
            hits += 1
        elif F < best:
            best_psi, best, hits = psi, F, 1

    plan = []
    if N == 4:
        consider(*solve_quad(s, dl, tg, order[0]))
        e0 = [est[(j + order[0]) % 4] for j in range(4)]
        crossed = any(x <= 0 for x in e0) or any(e0[j] >= PI for j in (0, 2, 3))
        if best_psi is not None and not crossed:
            return best_psi, best, True
        order_m = _fan_order(s, [(-e) % TWO_PI for e in est], N)
        # mirrored 4.1 formulas: the quad of the angles -Psi
        dl_m = [-x for x in dl]
        tg_m = [(-e) % TWO_PI + d for e, d in zip(est, dl_m)]
        psi_m, _, ok_m = solve_quad(s, dl_m, tg_m, order_m[0])
        if psi_m is not None:
            psi_m = [-x + TWO_PI * round((e + x) / TWO_PI) for x, e in zip(psi_m, est)]
            consider(psi_m, f_ang(psi_m, dl, tg), ok_m)
    else:
        order_m = _fan_order(s, [(-e) % TWO_PI for e in est], N)
    for r in range(N):
        plan += [(order[r], False), (order_m[r], True)]
    for roll, mirror in plan:
        if best_psi is not None and _settled(best, hits, floor):
            break
        consider(*solve_fan(s, dl, tg, roll, mirror))
    return best_psi, best, best_psi is not None


def scipy_unfold(patches, flat, *, solve_only: bool = False) -> BaselineResult:
    """The whole unfolding stage, patch by patch, with scipy solvers (module docstring)."""
    out = BaselineResult()
    t_all = time.perf_counter()
    solve = 0.0
    for p in patches:
        prep = prepare(p, flat)
        t0 = time.perf_counter()
        psi, F, ok = solve_patch(prep)
        solve += time.perf_counter() - t0
        if solve_only:
            continue
        if not ok:
            out.quads.append(BaselineQuad(p.id, p.n, None, None, None, None, math.nan, prep.area_3d,
                                          math.inf, None, False))
            continue
        V = polygon(psi, prep.s)
        ring, starts = place_outline(V, prep, flat)
        area = polygon_area(V) + sum(prep.seg)
        err = np.degrees(np.abs(np.array(psi) + prep.delta - np.array(prep.target)))
        out.quads.append(BaselineQuad(p.id, p.n, psi, V, ring, starts, area, prep.area_3d, F, err, True))
    out.solve_seconds = solve
    out.total_seconds = time.perf_counter() - t_all
    return out


# ---------------------------------------------------------------- (b) triangle meshes + libigl

def _charts(surface):
    return [surface] + (list(surface.charts()) if hasattr(surface, "charts") else [])


def _unwrap_loop(surface, uv):
    uv = np.array(uv, float)
    dom = surface.domain
    for k, (periodic, width) in enumerate(zip(surface.periodic, (dom.width, dom.height))):
        if periodic:
            uv[:, k] = np.unwrap(uv[:, k], period=width)
    return uv


def _edge_length_3d(surface, uv):
    X = surface.points(uv[:, 0], uv[:, 1])
    return X, np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(X, axis=0), axis=1))])


def mesh_spacing(surface, patch, target_vertices: int) -> float:
    """3D spacing h with about target_vertices = perimeter / h + area / h^2 mesh vertices."""
    L = sum(_edge_length_3d(surface, e.uv)[1][-1] for e, _ in patch.edges)
    A = patch.area_3d_mm2
    # positive root of target h^2 - L h - A = 0
    return (L + math.sqrt(L * L + 4.0 * target_vertices * A)) / (2.0 * target_vertices)


def patch_loop(surface, patch, h: float):
    """The patch boundary as one closed polyline: (chart, uv (K, 2) in that chart, corner
    indices (N,)); each edge resampled at about h (mm of 3D arc length, >= 2 segments, ends
    kept, graded to h/16 next to the corners; a cubic spline through its uv samples in 3D
    arc length).

    The chart: of the surface and its atlas (`charts()`), the one where the loop closes without
    winding around a seam and the worst `chart_quality` along it is best.
    """
    pieces, corners = [], []
    for e, rev in patch.edges:
        uv = np.asarray(e.uv[::-1] if rev else e.uv, float)
        _, arc = _edge_length_3d(surface, uv)
        L = arc[-1]
        m = max(2, int(round(L / h)))
        t = np.linspace(0.0, L, m + 1)
        # graded towards both corners (h/2 ... h/16), so the first and last boundary segments
        # follow the curve's tangent there: the corner angles are measured on this polyline
        g = np.array([h / 16, h / 8, h / 4, h / 2])
        g = g[g < 0.25 * L]
        t = np.unique(np.concatenate([t, g, L - g]))
        keep = np.concatenate([[True], np.diff(arc) > 1e-9 * L])
        if keep.sum() >= 4:      # cubic through the samples (they are ~1 mm apart on traced lines)
            res = CubicSpline(arc[keep], uv[keep])(t)
        else:
            res = np.column_stack([np.interp(t, arc[keep], uv[keep, k]) for k in range(2)])
        res[0], res[-1] = uv[0], uv[-1]
        corners.append(sum(len(x) for x in pieces))
        pieces.append(res[:-1])
    uv0 = np.vstack(pieces)
    xyz = surface.points(uv0[:, 0], uv0[:, 1])
    best = None
    for chart in _charts(surface):
        if chart is surface:
            loc = uv0
        else:
            u, v = chart.inverse(xyz)
            loc = np.column_stack([u, v])
        loop = _unwrap_loop(chart, loc)
        closing = _unwrap_loop(chart, np.vstack([loop[-1], loc[0]]))
        gap = np.abs(closing[1] - loop[0]).max()
        q = (float(np.min(chart.chart_quality(loop[:, 0], loop[:, 1])))
             if hasattr(chart, "chart_quality") else 1.0)
        key = (bool(gap < 1e-9), q)
        if best is None or key > best[0]:
            best = (key, chart, loop)
    (closed, _), chart, loop = best
    if not closed:
        raise ValueError(f"patch {patch.id}: its boundary winds around a seam in every chart")
    return chart, loop, np.array(corners)


def patch_mesh(surface, patch, *, target_vertices: int = 200):
    """Triangulate a patch's (u, v) region: boundary samples (`patch_loop`) plus a uv grid of
    the same 3D spacing inside (scaled by |r_u|, |r_v| at the loop's centre, points closer than
    half a spacing to the boundary dropped), Delaunay (scipy, in uv scaled the same way),
    triangles whose centroid lies
    inside the boundary polygon kept, counter-clockwise in (u, v); vertices mapped to 3D by the
    chart. Returns (X (V, 3), F (T, 3), loop indices (K,), corner positions in the loop (N,),
    unit normals at the corners (N, 3))."""
    from matplotlib.path import Path
    from scipy.spatial import Delaunay

    h = mesh_spacing(surface, patch, target_vertices)
    chart, loop, corners = patch_loop(surface, patch, h)
    K = len(loop)
    c = loop.mean(0)
    der = chart.evaluate(c[:1], c[1:], order=1)
    su, sv = float(np.linalg.norm(der.r_u[0])), float(np.linalg.norm(der.r_v[0]))
    hu, hv = h / max(su, 1e-12), h / max(sv, 1e-12)
    path = Path(loop)
    lo, hi = loop.min(0), loop.max(0)
    gu = np.arange(lo[0] + hu / 2, hi[0], hu)
    gv = np.arange(lo[1] + hv / 2, hi[1], hv)
    G = np.stack(np.meshgrid(gu, gv), -1).reshape(-1, 2)
    if len(G):
        G = G[path.contains_points(G)]
    if len(G):
        d = np.min(np.linalg.norm((G[:, None, :] - loop[None]) / [hu, hv], axis=2), axis=1)
        G = G[d > 0.5]
    P = np.vstack([loop, G])
    # Delaunay in uv scaled to the 3D metric (|r_u| = 40 |r_v| would otherwise give triangles
    # thin in uv and long across the surface in 3D)
    S = P / [hu, hv]
    tri = Delaunay(S).simplices
    a, b, cc = S[tri[:, 0]], S[tri[:, 1]], S[tri[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (cc[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (cc[:, 0] - a[:, 0])
    # inside, and not flat: three boundary samples on a straight uv side (an iso-line) make a
    # zero-area triangle in uv that is a sliver folded over the surface in 3D
    keep = path.contains_points(P[tri].mean(1)) & (np.abs(cross) > 1e-8)
    tri, cross = tri[keep], cross[keep]
    tri = np.where((cross < 0)[:, None], tri[:, [0, 2, 1]], tri)
    used = np.unique(tri)
    if len(used) < len(P):          # a point no kept triangle uses: drop it, renumber
        if not np.all(np.isin(np.arange(K), used)):
            raise ValueError(f"patch {patch.id}: a boundary sample is in no triangle")
        remap = np.full(len(P), -1)
        remap[used] = np.arange(len(used))
        P, tri = P[used], remap[tri]
    der = chart.evaluate(P[:, 0], P[:, 1], order=1)
    nrm = np.cross(der.r_u, der.r_v)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return der.r, tri.astype(np.int64), np.arange(K), corners, nrm[corners]


def tri_area(P, F):
    p = P[F]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    if P.shape[1] == 2:
        return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def _end_tangent(Q, i, step):
    """Tangent (k, dim) at samples i of the closed polyline Q leaving towards i + step (step = +-1):
    derivative at i of the quadratic through samples i, i + step, i + 2 step, parametrised by
    chord length (second order in the spacing)."""
    K = len(Q)
    p0, p1, p2 = Q[i], Q[(i + step) % K], Q[(i + 2 * step) % K]
    t1 = np.linalg.norm(p1 - p0, axis=-1)[:, None]
    t2 = t1 + np.linalg.norm(p2 - p1, axis=-1)[:, None]
    return (-(t1 + t2) / (t1 * t2) * p0 + t2 / (t1 * (t2 - t1)) * p1 - t1 / (t2 * (t2 - t1)) * p2)


def loop_corner_angles(P, loop, corners, normals=None):
    """Interior angles (N,) of the boundary polyline P[loop] (counter-clockwise) at the corner
    samples, between the curve tangents estimated from the two samples on either side
    (`_end_tangent`): in 2D (P (V, 2)), or in 3D about the unit normals (N, 3) at the corners."""
    Q = P[loop]
    a = _end_tangent(Q, corners, 1)
    b = _end_tangent(Q, corners, -1)
    if normals is None:
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    else:
        cross = np.einsum("ij,ij->i", np.cross(a, b), normals)
    return np.mod(np.arctan2(cross, np.einsum("ij,ij->i", a, b)), TWO_PI)


def perimeter_scale(X, uv, loop) -> float:
    """3D perimeter / 2D perimeter of the boundary polyline loop (closed)."""
    ring = np.append(loop, loop[0])
    return float(np.linalg.norm(np.diff(X[ring], axis=0), axis=1).sum()
                 / np.linalg.norm(np.diff(uv[ring], axis=0), axis=1).sum())


def flatten_mesh(X, F, loop, corners, method: str = "lscm", arap_iterations: int = 20):
    """2D coordinates (V, 2) of the mesh: igl.lscm with corner 0 at the origin and corner 1 on
    +x, then scaled about corner 0 so that the 2D perimeter is the 3D one (LSCM fixes the map
    only up to a similarity; pinning the two corners at their 3D distance would shrink a
    curved patch by chord / arc); "arap": then igl.arap_solve (local-global,
    `arap_iterations` iterations, with dynamics as libigl's ARAP parameterisation tutorial)
    started from that map."""
    import igl
    c0, c1 = loop[corners[0]], loop[corners[1]]
    b = np.array([c0, c1], dtype=np.int64)
    bc = np.array([[0.0, 0.0], [float(np.linalg.norm(X[c1] - X[c0])), 0.0]])
    uv, _ = igl.lscm(X, F, b, bc)
    uv = uv * perimeter_scale(X, uv, loop)
    if method == "arap":
        data = igl.ARAPData()
        data.max_iter = arap_iterations
        data.with_dynamics = True
        igl.arap_precomputation(X, F, 2, np.zeros(0, dtype=np.int32), data)
        uv = igl.arap_solve(np.zeros((0, 2)), data, uv)
    return uv


@dataclass
class MeshResult:
    seconds: float                 # flattening only (the igl calls), all patches
    mesh_seconds: float            # triangulation + mapping to 3D, all patches
    vertices_ave: float
    e_ang_ave_deg: float           # 2D boundary corner angles against the corner targets
    e_ang_max_deg: float
    e_ang_disc_ave_deg: float      # ... against the same polyline's angles in 3D (the mesh's own)
    e_ang_disc_max_deg: float
    e_area_pct: float              # |sum A2d - sum A3d| / sum A3d, A3d the meshes' own area
    e_area_exact_pct: float        # ... A3d the patches' exact areas (area_3d_mm2)
    mesh_area_err_pct: float       # the meshes' 3D area against the exact area (discretisation)
    edge_len_err_max_pct: float    # per patch side |L2d - L3d| / L3d (boundary polylines), worst
    edge_len_err_ave_pct: float
    flipped: int                   # triangles with negative 2D area


def build_meshes(surface, patches, *, target_vertices: int = 200):
    return [patch_mesh(surface, p, target_vertices=target_vertices) for p in patches]


def mesh_unfold(patches, meshes, method: str = "lscm", mesh_seconds: float = 0.0, *,
                arap_iterations: int = 20) -> MeshResult:
    """Flatten every patch mesh with libigl and measure it (module docstring (b))."""
    t0 = time.perf_counter()
    flats = [flatten_mesh(X, F, loop, corners, method, arap_iterations) for X, F, loop, corners, _ in meshes]
    seconds = time.perf_counter() - t0
    errs, errs_d, len_err = [], [], []
    a2 = a3 = ax = 0.0
    flipped = 0
    for p, (X, F, loop, corners, nrm), uv in zip(patches, meshes, flats):
        ang2 = loop_corner_angles(uv, loop, corners)
        errs.append(np.degrees(np.abs(ang2 - p.corner_targets)))
        errs_d.append(np.degrees(np.abs(ang2 - loop_corner_angles(X, loop, corners, nrm))))
        t2 = tri_area(uv, F)
        flipped += int((t2 < 0).sum())
        a2 += float(t2.sum())
        a3 += float(tri_area(X, F).sum())
        ax += p.area_3d_mm2
        ends = list(corners) + [len(loop)]
        for k in range(len(corners)):
            idx = loop[np.arange(ends[k], ends[k + 1] + 1) % len(loop)]
            l2 = np.linalg.norm(np.diff(uv[idx], axis=0), axis=1).sum()
            l3 = np.linalg.norm(np.diff(X[idx], axis=0), axis=1).sum()
            len_err.append(abs(l2 - l3) / l3 * 100.0)
    errs, errs_d = np.concatenate(errs), np.concatenate(errs_d)
    return MeshResult(seconds=seconds, mesh_seconds=mesh_seconds,
                      vertices_ave=float(np.mean([len(m[0]) for m in meshes])),
                      e_ang_ave_deg=float(errs.mean()), e_ang_max_deg=float(errs.max()),
                      e_ang_disc_ave_deg=float(errs_d.mean()), e_ang_disc_max_deg=float(errs_d.max()),
                      e_area_pct=abs(a2 - a3) / a3 * 100.0, e_area_exact_pct=abs(a2 - ax) / ax * 100.0,
                      mesh_area_err_pct=abs(a3 - ax) / ax * 100.0,
                      edge_len_err_max_pct=float(max(len_err)), edge_len_err_ave_pct=float(np.mean(len_err)),
                      flipped=flipped)
