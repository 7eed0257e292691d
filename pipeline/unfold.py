"""Unfold principal patches into principal quads (paper sections 4.1-4.4, appendix A.1).

Units: mm in the plane, angles in radians inside, degrees in the reported errors. Polygons are
counter-clockwise (the surface's normal side faces the viewer, +z).

Every patch keeps the chord lengths of its flattened edges; the free shape parameters are the
fan angles theta (eqs. 4-10 and 13-16), chosen to minimise F_ang = sum (omega_i - target_i)^2
with omega_i = Psi_i + delta_i (eq. 3), delta_i the sum of the two delta angles at corner i.

- 3 edges: the chord triangle (no freedom but its orientation, `triangle_oriented`).
- 4 edges (two-sided patches arrive split into 4, section 4.2): Newton on theta_0 with the
  analytic derivatives of appendix A.1, safeguarded by a bracket inside the feasible interval
  of theta_0 (where both triangles of the diagonal V1 V3 exist), all quads at once.
- N >= 5: N - 3 unknowns, triangles fanned from V_(N-1), Newton with the exact Hessian
  (forward-mode derivatives through the fan), a saddle-free modification and a backtracking line
  search, all patches with the same N at once. Concave vertices follow eqs. 18-21: with the
  angle alpha at V_(i+1) taken as the branch of pi - arg(V_(N-1) - V_(i+1)) continuous in
  theta_i, theta_i < 0 gives alpha = 2 pi - acos(.) and theta_i > pi gives alpha = -acos(.),
  and beta = pi - theta - alpha in every case.

Vertex labelling: the corner with the largest estimated polygon angle becomes V1 (quads) or
V_(N-1) (N >= 5), where the fan's diagonals stay inside a polygon with one concave vertex,
unless that puts a thin side into the fan's last triangle (its feasible window is then a sliver
of the theta space), see `_labellings`.

Chord polygons that cross themselves or run clockwise. An edge that leaves its chord steeply
(a line of curvature meeting the boundary at a grazing angle, or bending sharply next to a
crossing near an umbilic) can put its chord on the far side of a neighbouring one, while the
curved outline is an ordinary counter-clockwise curve; the estimated angles Psi* = target -
delta are then negative or reflex in pairs. The minimiser does not depend on the labelling but
which local minimum Newton reaches does, so such quads and every fan are also solved in the
other labellings, as signed fans, and as the mirror image of the chord polygon (the 4.1 and 4.3
formulas on -Psi); the converged solution with the smallest F_ang whose outline runs
counter-clockwise is kept (`_solve_labelled`). Triangles choose their orientation the same way.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import GeometryError
from .flatten import FlatEdges
from .patch_types import Patch

PI = math.pi
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Tolerances:
    """Numerical settings of the unfolding, in one place."""
    feasible_margin: float = 1e-10     # rad kept away from the ends of the feasible interval
    acos_clip: float = 1e-15           # 1 - |cos| floor under the square roots of A.1
    closure: float = 1e-8              # polygon closure error / perimeter above this: failure
    boundary_hit: float = 1e-7         # a minimum this close (rad) to the feasible end: failure
    line_search_steps: int = 40        # halvings of the N >= 5 Newton step
    hessian_floor: float = 1e-10       # smallest eigenvalue used in the modified Hessian
    armijo: float = 1e-4               # sufficient decrease of the N >= 5 line search
    roundoff: float = 1e-12            # relative slack of F in that test (round-off level)
    thin_side: float = 0.05            # fans: a last-triangle side below this * longest side is thin
    optimal_slack: float = 0.5         # F_ang within (1 + this) * excess^2 / N is optimal ...
    optimal_floor: float = 1e-9        # ... or within this (rad) per corner of it
    same_minimum: float = 1e-6         # two solves whose F_ang agree this closely found one minimum


TOL = Tolerances()


# ---------------------------------------------------------------- output types

@dataclass(frozen=True, eq=False)
class Quad:
    """One unfolded patch.

    corners (N, 2): polygon corners in mm, corner k = start of edge k (patch order).
    outline (K, 2): the curved outline, the flattened edges placed on the polygon sides in patch
        order, each edge without its last point (a closed ring, counter-clockwise).
    edge_starts (N + 1,): edge k owns outline[edge_starts[k]:edge_starts[k+1]] (+ next start).
    omega, target (N,): curved corner angles and their targets, radians.
    angle_error_deg (N,): |omega - target| in degrees.
    area_2d, area_3d: mm^2, curved outline and surface patch.
    iterations: Newton iterations (0 for triangles). converged: False with `reason` otherwise.
    """
    id: int
    sides: int
    corners: np.ndarray
    outline: np.ndarray
    edge_starts: np.ndarray
    omega: np.ndarray
    target: np.ndarray
    angle_error_deg: np.ndarray
    area_2d: float
    area_3d: float
    iterations: int
    converged: bool
    reason: str | None = None


@dataclass(frozen=True, eq=False)
class Quads:
    """All unfolded patches, as flat arrays (P patches, M corners in all, K outline points), and
    the model-wide figures (paper table 2). `quads` / `by_id` give per-patch `Quad` views.

    ids, sides, iterations, converged (P,); area_2d, area_3d (P,) mm^2; reasons (P,) str|None.
    corner_start (P+1,): patch k owns corners[corner_start[k]:corner_start[k+1]] (M, 2), and the
        same rows of omega, target, angle_error_deg (M,).
    outline (K, 2), outline_start (P+1,); edge_start (M,): start of each edge in the outline,
        relative to its patch's outline.
    e_ang_ave_deg, e_ang_max_deg: over every corner of every converged patch.
    e_area_pct: |sum A2d - sum A3d| / sum A3d * 100 (the paper's E_Area);
    e_area_abs_pct: sum |A2d - A3d| / sum A3d * 100 (no cancellation between patches).
    time_ms: the whole `unfold` call; solve_ms: the angle solves and polygons only.
    newton_iterations_ave: over patches with N >= 4.
    failures: ((patch id, reason), ...); those patches are flagged and left out of the figures.
    """
    ids: np.ndarray
    sides: np.ndarray
    corner_start: np.ndarray
    corners: np.ndarray
    omega: np.ndarray
    target: np.ndarray
    angle_error_deg: np.ndarray
    outline: np.ndarray
    outline_start: np.ndarray
    edge_start: np.ndarray
    area_2d: np.ndarray
    area_3d: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    reasons: tuple[str | None, ...]
    e_ang_ave_deg: float
    e_ang_max_deg: float
    e_area_pct: float
    e_area_abs_pct: float
    time_ms: float
    solve_ms: float
    newton_iterations_ave: float
    failures: tuple[tuple[int, str], ...]

    def __len__(self) -> int:
        return len(self.ids)

    def quad(self, k: int) -> Quad:
        """The k-th patch (input order) as a `Quad` (views into the arrays)."""
        a, b = self.corner_start[k], self.corner_start[k + 1]
        o0, o1 = self.outline_start[k], self.outline_start[k + 1]
        return Quad(id=int(self.ids[k]), sides=int(self.sides[k]), corners=self.corners[a:b],
                    outline=self.outline[o0:o1], edge_starts=np.append(self.edge_start[a:b], o1 - o0),
                    omega=self.omega[a:b], target=self.target[a:b], angle_error_deg=self.angle_error_deg[a:b],
                    area_2d=float(self.area_2d[k]), area_3d=float(self.area_3d[k]),
                    iterations=int(self.iterations[k]), converged=bool(self.converged[k]),
                    reason=self.reasons[k])

    @property
    def quads(self) -> tuple[Quad, ...]:
        """Every patch as a `Quad`, in input order (built on first use)."""
        cached = self.__dict__.get("_quads")
        if cached is None:
            cached = tuple(self.quad(k) for k in range(len(self.ids)))
            object.__setattr__(self, "_quads", cached)
        return cached

    def by_id(self, patch_id: int) -> Quad:
        index = self.__dict__.get("_index")
        if index is None:
            index = {int(i): k for k, i in enumerate(self.ids)}
            object.__setattr__(self, "_index", index)
        return self.quad(index[int(patch_id)])

    @property
    def ok(self) -> bool:
        return not self.failures


# ---------------------------------------------------------------- small vector helpers

def _acos3(x, x1, x2, clip=TOL.acos_clip):
    """acos(x) and its first and second derivatives along a parameter, from x, x', x''.

    (acos x)' = -x' / sqrt(1 - x^2); (acos x)'' = -(x'' (1 - x^2) + x x'^2) / (1 - x^2)^(3/2).
    """
    xc = np.clip(x, -1.0, 1.0)
    s2 = np.maximum(1.0 - xc * xc, clip)
    s = np.sqrt(s2)
    return np.arccos(xc), -x1 / s, -(x2 * s2 + xc * x1 * x1) / (s2 * s)


def _outer(a, b):
    return a[..., :, None] * b[..., None, :]


# ---------------------------------------------------------------- four-sided patches (4.1, A.1)

def quad_angles(theta0, a, b, c, d):
    """Polygon angles Psi (P, 4) of eq. 10 and their first and second derivatives in theta0.

    a = |V0V1|, b = |V1V2|, c = |V2V3|, d = |V3V0| (P,); theta0 the angle at V0 (P,).
    e = |V1V3| (eq. 4); alpha0 at V1 and beta0 at V3 in triangle V0V1V3 (eqs. 5-6); theta1 at
    V1, alpha1 at V2, beta1 at V3 in V1V2V3 (eqs. 7-9). Returns (psi, dpsi, ddpsi, e).
    """
    cos0, sin0 = np.cos(theta0), np.sin(theta0)
    ad = a * d
    e2 = a * a + d * d - 2.0 * ad * cos0
    e = np.sqrt(np.maximum(e2, 0.0))
    e1 = ad * sin0 / e
    ee = (ad * cos0 - e1 * e1) / e
    # cos alpha0 = (a^2 + e^2 - d^2) / (2 a e), as a function of e, (A-20)
    x = (a * a + e2 - d * d) / (2.0 * a * e)
    x_e = (e2 - a * a + d * d) / (2.0 * a * e2)
    x_ee = (a * a - d * d) / (a * e2 * e)
    # cos theta1 = (b^2 + e^2 - c^2) / (2 b e), (A-21)
    y = (b * b + e2 - c * c) / (2.0 * b * e)
    y_e = (e2 - b * b + c * c) / (2.0 * b * e2)
    y_ee = (b * b - c * c) / (b * e2 * e)
    # cos alpha1 = (b^2 + c^2 - e^2) / (2 b c), (A-22)
    z = (b * b + c * c - e2) / (2.0 * b * c)
    z1 = -ad * sin0 / (b * c)
    z2 = -ad * cos0 / (b * c)
    al0, al0_1, al0_2 = _acos3(x, x_e * e1, x_ee * e1 * e1 + x_e * ee)
    th1, th1_1, th1_2 = _acos3(y, y_e * e1, y_ee * e1 * e1 + y_e * ee)
    al1, al1_1, al1_2 = _acos3(z, z1, z2)
    psi = np.stack([theta0, th1 + al0, al1, TWO_PI - theta0 - al0 - th1 - al1], -1)
    one = np.ones_like(theta0)
    dpsi = np.stack([one, th1_1 + al0_1, al1_1, -(one + al0_1 + th1_1 + al1_1)], -1)   # (A-1)-(A-4)
    ddpsi = np.stack([0.0 * one, th1_2 + al0_2, al1_2, -(al0_2 + th1_2 + al1_2)], -1)  # (A-12)-(A-15)
    return psi, dpsi, ddpsi, e


def _quad_eval(theta0, a, b, c, d, delta, target):
    """(psi, dpsi, F, F', F'') at theta0."""
    psi, dpsi, ddpsi, _ = quad_angles(theta0, a, b, c, d)
    r = psi + delta - target
    return (psi, dpsi, (r * r).sum(-1), 2.0 * (r * dpsi).sum(-1),
            2.0 * (dpsi * dpsi + r * ddpsi).sum(-1))


def quad_f_ang(theta0, a, b, c, d, delta, target):
    """F_ang (eq. 11), dF/dtheta0 (eq. 12) and d2F/dtheta0^2, each (P,); delta, target (P, 4)."""
    return _quad_eval(theta0, a, b, c, d, delta, target)[2:]


def _quad_feasible(a, b, c, d):
    """theta0 interval (lo, hi) where e = |V1V3| fits both triangles, and a validity mask."""
    e_lo = np.maximum(np.abs(a - d), np.abs(b - c))
    e_hi = np.minimum(a + d, b + c)
    ok = e_lo < e_hi
    ad2 = 2.0 * a * d
    lo = np.arccos(np.clip((a * a + d * d - e_lo * e_lo) / ad2, -1.0, 1.0))
    hi = np.arccos(np.clip((a * a + d * d - e_hi * e_hi) / ad2, -1.0, 1.0))
    return lo, hi, ok


def _acos_c(x):
    return np.arccos(np.clip(x, -1.0, 1.0))


def quad_initial(a, b, c, d, delta, target):
    """The paper's start (4.1): Psi_i* = target_i - delta_i; fixing each Psi_i* in turn gives an
    estimate of the angle at V0; the four are averaged. (P,)."""
    ps = target - delta
    est0 = ps[:, 0]
    # angle at V2 fixed: e from triangle V1V2V3, then theta0 from V0V1V3
    e2 = b * b + c * c - 2.0 * b * c * np.cos(ps[:, 2])
    est2 = _acos_c((a * a + d * d - e2) / (2.0 * a * d))
    # angle at V1 fixed: f = |V0V2| from V0V1V2, theta0 = angle(V1V0V2) + angle(V2V0V3)
    f2 = a * a + b * b - 2.0 * a * b * np.cos(ps[:, 1])
    f = np.sqrt(np.maximum(f2, 1e-300))
    est1 = _acos_c((a * a + f2 - b * b) / (2.0 * a * f)) + _acos_c((d * d + f2 - c * c) / (2.0 * d * f))
    # angle at V3 fixed: g = |V0V2| from V2V3V0
    g2 = c * c + d * d - 2.0 * c * d * np.cos(ps[:, 3])
    g = np.sqrt(np.maximum(g2, 1e-300))
    est3 = _acos_c((d * d + g2 - c * c) / (2.0 * d * g)) + _acos_c((a * a + g2 - b * b) / (2.0 * a * g))
    return (est0 + est1 + est2 + est3) / 4.0


def solve_quads(a, b, c, d, delta, target, *, max_iterations: int = 30, tolerance: float = 1e-12,
                tol: Tolerances = TOL):
    """Minimise F_ang over theta0 for P quads at once (eqs. 4-12, A.1).

    Safeguarded Newton on F' = 0: a bracket [lo, hi] inside the feasible interval shrinks with
    the sign of F'; a Newton step that leaves it, or meets F'' <= 0, is replaced by bisection.
    Returns (theta0 (P,), psi (P, 4), iterations (P,), converged (P,), reasons [str|None]).
    """
    a, b, c, d = (np.asarray(t, float) for t in (a, b, c, d))
    lo, hi, ok = _quad_feasible(a, b, c, d)
    lo = np.where(ok, lo + tol.feasible_margin, 0.0)
    hi = np.where(ok, hi - tol.feasible_margin, PI)
    ok &= lo < hi
    lo0, hi0 = lo.copy(), hi.copy()
    x = np.clip(quad_initial(a, b, c, d, delta, target), lo, hi)
    x = np.where(ok, x, 0.5 * (lo + hi))
    active = ok.copy()
    iters = np.zeros(a.shape, int)
    done = np.zeros(a.shape, bool)
    psi = np.zeros((len(a), 4))
    f1 = np.zeros(len(a))
    f2 = np.zeros(len(a))
    for _ in range(max_iterations):
        if not active.any():
            break
        if active.all():   # the usual first iterations: no gathering
            idx, xi, args = slice(None), x, (a, b, c, d, delta, target)
        else:
            idx = np.flatnonzero(active)
            xi = x[idx]
            args = (a[idx], b[idx], c[idx], d[idx], delta[idx], target[idx])
        psi_i, dpsi_i, _, f1_i, f2_i = _quad_eval(xi, *args)
        lo_i = np.where(f1_i < 0, np.maximum(lo[idx], xi), lo[idx])
        hi_i = np.where(f1_i > 0, np.minimum(hi[idx], xi), hi[idx])
        lo[idx], hi[idx] = lo_i, hi_i
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = xi - f1_i / f2_i
        good = (f2_i > 0) & np.isfinite(newton) & (newton >= lo_i) & (newton <= hi_i)
        xn = np.where(good, newton, 0.5 * (lo_i + hi_i))
        xn = np.where(f1_i == 0.0, xi, xn)
        step = xn - xi
        fin = np.abs(step) <= tolerance
        x[idx] = xn
        # angles at the new point: for the final step (|step| <= tolerance) this first-order
        # update is exact to O(step^2) and spares one more evaluation
        psi[idx] = psi_i + dpsi_i * step[:, None]
        f1[idx], f2[idx] = f1_i, f2_i
        iters[idx] += 1
        done[idx] |= fin
        active[idx] &= ~fin
    if not done.all():
        rest = ~done
        psi[rest], _, _, f1[rest], f2[rest] = _quad_eval(x[rest], a[rest], b[rest], c[rest], d[rest],
                                                         delta[rest], target[rest])
    # every failure gets its reason; the first that applies wins
    at_end = np.minimum(x - lo0, hi0 - x) < tol.boundary_hit
    checks = [(~ok, "side lengths admit no quadrilateral (longest diagonal range empty)"),
              (~done, f"Newton did not converge in {max_iterations} iterations"),
              (~(f2 > 0), "stationary point is not a minimum of F_ang"),
              (at_end, "minimum of F_ang on the boundary of the feasible interval (degenerate quad)")]
    converged = ~np.logical_or.reduce([m for m, _ in checks])
    reasons: list[str | None] = [None] * len(a)
    for k in np.flatnonzero(~converged):
        reasons[k] = next(text for m, text in checks if m[k])
        if not ok[k]:
            reasons[k] = f"side lengths {a[k]:.6g}, {b[k]:.6g}, {c[k]:.6g}, {d[k]:.6g} mm admit no quadrilateral"
        elif not done[k]:
            reasons[k] += f" (|dF| = {abs(f1[k]):.3g})"
    return x, psi, iters, converged, reasons


# ---------------------------------------------------------------- N >= 5 (4.3)

def _tri_free(p, q, th):
    """Triangle (V_(N-1), V_i, V_(i+1)) with |V_i V_(N-1)| = p, |V_i V_(i+1)| = q, angle th at V_i.

    Returns e = |V_(i+1) V_(N-1)| and alpha (angle at V_(i+1), continuous branch, see module
    docstring) with their partials in (p, th): (e, e_p, e_t, e_pp, e_pt, e_tt, al, a_p, ...).
    """
    c, s = np.cos(th), np.sin(th)
    g = p * p + q * q - 2.0 * p * q * c
    e = np.sqrt(g)
    e_p = (p - q * c) / e
    e_t = p * q * s / e
    e_pp = (1.0 - e_p * e_p) / e
    e_pt = (q * s - e_p * e_t) / e
    e_tt = (p * q * c - e_t * e_t) / e
    phi = np.arctan2(p * s, p * c - q)
    phi = np.where(th > PI, phi + TWO_PI, phi)
    al = PI - phi
    g_p, g_t = 2.0 * (p - q * c), 2.0 * p * q * s
    num_t = p * p - p * q * c
    a_p = q * s / g
    a_t = -num_t / g
    a_pp = -q * s * g_p / (g * g)
    a_pt = q * c / g - q * s * g_t / (g * g)
    a_tt = -p * q * s / g + num_t * g_t / (g * g)
    return e, e_p, e_t, e_pp, e_pt, e_tt, al, a_p, a_t, a_pp, a_pt, a_tt


def fan_angles(theta, s):
    """Polygon angles Psi (P, N) of eqs. 13-16 and their gradients (P, N, n) and Hessians
    (P, N, n, n) in the n = N - 3 fan angles theta (P, n); s (P, N) side lengths, s_k = |V_k V_(k+1)|.

    Also returns `feasible` (P,): the last triangle (V_(N-1), V_(N-3), V_(N-2)) exists.
    """
    theta = np.asarray(theta, float)
    P, n = theta.shape
    N = n + 3
    eye = np.eye(n)
    p = s[:, N - 1]
    gp = np.zeros((P, n))
    hp = np.zeros((P, n, n))
    psi = np.zeros((P, N))
    gpsi = np.zeros((P, N, n))
    hpsi = np.zeros((P, N, n, n))
    sum_v = np.zeros(P)          # sum of theta_j + alpha_j over the triangles
    sum_g = np.zeros((P, n))
    sum_h = np.zeros((P, n, n))
    al_prev = ga_prev = ha_prev = None
    for i in range(n):
        ei = eye[i]
        e, e_p, e_t, e_pp, e_pt, e_tt, al, a_p, a_t, a_pp, a_pt, a_tt = _tri_free(p, s[:, i], theta[:, i])
        gpe = _outer(gp, ei) + _outer(ei[None, :], gp)
        ge = e_p[:, None] * gp + e_t[:, None] * ei
        he = (e_pp[:, None, None] * _outer(gp, gp) + e_p[:, None, None] * hp
              + e_pt[:, None, None] * gpe + e_tt[:, None, None] * _outer(ei, ei)[None])
        ga = a_p[:, None] * gp + a_t[:, None] * ei
        ha = (a_pp[:, None, None] * _outer(gp, gp) + a_p[:, None, None] * hp
              + a_pt[:, None, None] * gpe + a_tt[:, None, None] * _outer(ei, ei)[None])
        psi[:, i] = theta[:, i] + (al_prev if i else 0.0)
        gpsi[:, i] = ei + (ga_prev if i else 0.0)
        if i:
            hpsi[:, i] = ha_prev
        sum_v += theta[:, i] + al
        sum_g += ei + ga
        sum_h += ha
        p, gp, hp = e, ge, he
        al_prev, ga_prev, ha_prev = al, ga, ha
    # last triangle: all three sides known (p, q = s_(N-3), r = s_(N-2))
    q, r = s[:, N - 3], s[:, N - 2]
    xt = (p * p + q * q - r * r) / (2.0 * q * p)
    xt_p = 1.0 / (2.0 * q) - (q * q - r * r) / (2.0 * q * p * p)
    xt_pp = (q * q - r * r) / (q * p ** 3)
    xa = (q * q + r * r - p * p) / (2.0 * q * r)
    xa_p = -p / (q * r)
    xa_pp = -1.0 / (q * r)
    feasible = (np.abs(xt) <= 1.0) & (np.abs(xa) <= 1.0) & np.isfinite(p)
    tl, tl_1, tl_2 = _acos3(xt, xt_p, xt_pp)
    aL, aL_1, aL_2 = _acos3(xa, xa_p, xa_pp)
    gtl = tl_1[:, None] * gp
    htl = tl_2[:, None, None] * _outer(gp, gp) + tl_1[:, None, None] * hp
    gal = aL_1[:, None] * gp
    hal = aL_2[:, None, None] * _outer(gp, gp) + aL_1[:, None, None] * hp
    psi[:, N - 3] = tl + al_prev
    gpsi[:, N - 3] = gtl + ga_prev
    hpsi[:, N - 3] = htl + ha_prev
    psi[:, N - 2] = aL
    gpsi[:, N - 2] = gal
    hpsi[:, N - 2] = hal
    sum_v += tl + aL
    sum_g += gtl + gal
    sum_h += htl + hal
    psi[:, N - 1] = (N - 2) * PI - sum_v          # eq. 16: sum of beta_j = pi - theta_j - alpha_j
    gpsi[:, N - 1] = -sum_g
    hpsi[:, N - 1] = -sum_h
    return psi, gpsi, hpsi, feasible


def fan_f_ang(theta, s, delta, target):
    """F_ang (eq. 22) (P,), gradient (P, n), Hessian (P, n, n) and feasibility (P,)."""
    psi, g, h, feasible = fan_angles(theta, s)
    r = psi + delta - target
    F = (r * r).sum(-1)
    grad = 2.0 * np.einsum("pk,pki->pi", r, g)
    hess = 2.0 * (np.einsum("pki,pkj->pij", g, g) + np.einsum("pk,pkij->pij", r, h))
    return F, grad, hess, feasible


def _fan_thetas_from_vertices(V):
    """Fan angles theta_i (P, N-3) at V_i between V_i V_(i+1) and V_i V_(N-1) of polygons V (P, N, 2)."""
    N = V.shape[1]
    out = []
    for i in range(N - 3):
        u = V[:, i + 1] - V[:, i]
        w = V[:, N - 1] - V[:, i]
        out.append(np.arctan2(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0], (u * w).sum(-1)))
    return np.stack(out, -1)


def _cyclic_polygon(s):
    """Vertices (P, N, 2) of the convex polygon inscribed in a circle with sides s (P, N).

    Central angles 2 asin(s_k / 2R); R by bisection on the monotone closing condition, with the
    centre inside (sum = 2 pi) or outside (the longest side's angle = sum of the others).
    """
    P, N = s.shape
    smax = s.max(1)
    kmax = s.argmax(1)

    def total(R):
        return 2.0 * np.arcsin(np.clip(s / (2.0 * R[:, None]), -1.0, 1.0))

    r0 = smax / 2.0
    inside = total(r0).sum(1) >= TWO_PI
    lo, hi = r0.copy(), r0 * 1e6
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        ang = total(mid)
        big = ang[np.arange(P), kmax]
        f_in = ang.sum(1) - TWO_PI                  # decreasing in R
        f_out = (ang.sum(1) - big) - big            # others minus longest: changes sign once
        small = np.where(inside, f_in > 0, f_out < 0)      # R still too small
        lo = np.where(small, mid, lo)
        hi = np.where(small, hi, mid)
    R = 0.5 * (lo + hi)
    ang = total(R)
    ang[np.arange(P), kmax] = np.where(inside, ang[np.arange(P), kmax], TWO_PI - ang[np.arange(P), kmax])
    cum = np.concatenate([np.zeros((P, 1)), np.cumsum(ang, 1)[:, :-1]], 1)
    return R[:, None, None] * np.stack([np.cos(cum), np.sin(cum)], -1)


def fan_initial(s, delta, target):
    """Start for N >= 5 (as in 4.1): Psi_i* = target_i - delta_i fixes theta_0 = Psi_0* and, in
    turn, theta_i = Psi_i* - alpha_(i-1); where the last triangle then fails to exist, the fan
    angles of the cyclic polygon with the same sides are used. (P, N - 3)."""
    P, N = s.shape
    n = N - 3
    ps = target - delta
    theta = np.zeros((P, n))
    p = s[:, N - 1]
    al = np.zeros(P)
    for i in range(n):
        theta[:, i] = ps[:, i] - al
        tri = _tri_free(p, s[:, i], theta[:, i])
        p, al = tri[0], tri[6]
    _, _, _, feasible = fan_angles(theta, s)
    if not feasible.all():
        cyc = _fan_thetas_from_vertices(_cyclic_polygon(s))
        theta = np.where(feasible[:, None], theta, cyc)
    return theta


def solve_fans(s, delta, target, *, max_iterations: int = 30, tolerance: float = 1e-12,
               tol: Tolerances = TOL):
    """Minimise F_ang over theta (P, N - 3) for P patches with the same N >= 5 (eqs. 13-23).

    Newton with the Hessian modified to |eigenvalues| (floored) so every step descends, and a
    vectorised backtracking (Armijo) line search that also keeps the last triangle feasible.
    Returns (theta, psi (P, N), iterations (P,), converged (P,), reasons).
    """
    s = np.asarray(s, float)
    P, N = s.shape
    theta = fan_initial(s, delta, target)
    F, g, H, feas = fan_f_ang(theta, s, delta, target)
    active = feas.copy()
    done = np.zeros(P, bool)
    stuck = np.zeros(P, bool)
    iters = np.zeros(P, int)
    for _ in range(max_iterations):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        lam, Q = np.linalg.eigh(H[idx])
        scale = np.maximum(np.abs(lam).max(-1, keepdims=True), 1.0)
        lam = np.maximum(np.abs(lam), tol.hessian_floor * scale)
        step = -np.einsum("pij,pj->pi", Q, np.einsum("pji,pj->pi", Q, g[idx]) / lam)
        slope = (g[idx] * step).sum(-1)
        t = np.ones(len(idx))
        accepted = np.zeros(len(idx), bool)
        th_new = theta[idx].copy()
        F_new, g_new, H_new = F[idx].copy(), g[idx].copy(), H[idx].copy()
        for _ls in range(tol.line_search_steps):
            todo = ~accepted
            if not todo.any():
                break
            tr = theta[idx][todo] + t[todo, None] * step[todo]
            Ft, gt, Ht, ft = fan_f_ang(tr, s[idx][todo], delta[idx][todo], target[idx][todo])
            # Armijo, with slack for round-off in F once the decrease is below it
            ok = ft & (Ft <= F[idx][todo] + tol.armijo * t[todo] * slope[todo]
                       + tol.roundoff * F[idx][todo] + 1e-300)
            w = np.flatnonzero(todo)[ok]
            th_new[w], F_new[w], g_new[w], H_new[w] = tr[ok], Ft[ok], gt[ok], Ht[ok]
            accepted[w] = True
            t[todo & ~accepted] *= 0.5
        moved = np.abs(th_new - theta[idx]).max(-1)
        theta[idx], F[idx], g[idx], H[idx] = th_new, F_new, g_new, H_new
        iters[idx] += 1
        fin = accepted & (moved <= tolerance)
        stuck_now = ~accepted
        # a full step below tolerance, or no descent possible any more (round-off floor)
        small = np.abs(step).max(-1) <= tolerance
        done[idx[fin | (stuck_now & small)]] = True
        stuck[idx[stuck_now & ~small]] = True
        active[idx[fin | stuck_now]] = False
    psi, _, _, feas_end = fan_angles(theta, s)
    reasons: list[str | None] = [None] * P
    converged = np.zeros(P, bool)
    for k in range(P):
        if not feas[k]:
            reasons[k] = "no feasible start: the side lengths admit no polygon of the fan"
        elif stuck[k]:
            reasons[k] = "line search failed (no descent direction)"
        elif not done[k]:
            reasons[k] = f"Newton did not converge in {max_iterations} iterations (|grad| = {np.abs(g[k]).max():.3g})"
        elif not feas_end[k]:
            reasons[k] = "solution left the feasible set"
        else:
            converged[k] = True
    return theta, psi, iters, converged, reasons


# ---------------------------------------------------------------- three-sided (4.2)

def triangle_angles(s):
    """Angles (P, 3) of the chord triangles with sides s (P, 3) (s_k = |V_k V_(k+1)|) and validity."""
    a, b, c = s[:, 0], s[:, 1], s[:, 2]
    x0 = (a * a + c * c - b * b) / (2.0 * a * c)     # at V0, between s0 and s2
    x1 = (a * a + b * b - c * c) / (2.0 * a * b)     # at V1
    x2 = (b * b + c * c - a * a) / (2.0 * b * c)     # at V2
    x = np.stack([x0, x1, x2], -1)
    ok = np.all(np.abs(x) < 1.0, -1)
    return np.arccos(np.clip(x, -1.0, 1.0)), ok


def triangle_oriented(s, delta, target, seg=None):
    """Angles psi (P, 3) of the chord triangles (sides s (P, 3)) as the patches need them, and
    validity (P,); delta, target (P, 3) per corner, seg (P, 3) the signed areas between the
    edges and their chords (positive outward), if known.

    The chord triangle has no freedom but its orientation. Where an edge leaves its chord
    steeply (a line meeting the boundary at a grazing angle, turning sharply on the way) the
    chords can lie the other way round from the curves: the chord triangle is traversed
    clockwise while the curved outline runs counter-clockwise. As signed interior angles that
    triangle has -A_k, one of them plus 2 pi (they still sum to pi); of these and the
    counter-clockwise A the angles with the smallest F_ang are used, among those whose curved
    outline encloses a positive area (if any does).
    """
    A, ok = triangle_angles(s)
    cands = np.stack([A] + [-A + TWO_PI * np.eye(3)[j] for j in range(3)], 0)    # (4, P, 3)
    F = ((cands + delta - target) ** 2).sum(-1)                                  # (4, P)
    if seg is not None:
        area = np.stack([_shoelace(polygon_from_angles(c, s)[0]) for c in cands], 0) + seg.sum(-1)
        F = np.where((area > 0) | ~(area > 0).any(0), F, np.inf)
    pick = np.argmin(F, 0)
    return cands[pick, np.arange(len(s))], ok


# ---------------------------------------------------------------- polygons and outlines

def polygon_from_angles(psi, s):
    """Corners (P, N, 2) of polygons with interior angles psi and sides s (P, N): V0 at the
    origin, V0V1 along +x, counter-clockwise. Also the closure error |V_N - V_0| (P,)."""
    turn = PI - psi[:, 1:]
    heading = np.concatenate([np.zeros((psi.shape[0], 1)), np.cumsum(turn, 1)], 1)
    steps = s[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    pts = np.concatenate([np.zeros((psi.shape[0], 1, 2)), np.cumsum(steps, 1)], 1)
    return pts[:, :-1], np.linalg.norm(pts[:, -1], axis=1)


def _shoelace(V):
    x, y = V[..., 0], V[..., 1]
    return 0.5 * (x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y).sum(-1)


# ---------------------------------------------------------------- vertex labelling

def _labellings(s, est, tol: Tolerances = TOL):
    """Rotations (G, N) of the corner labels to try, best first, for G polygons with sides
    s (G, N) and estimated angles est (G, N).

    Rotation r makes corner (j + r) mod N the new V_j. First choice: the largest estimated
    angle at V1 (quads) or V_(N-1) (fans), where the diagonals stay inside a polygon with one
    concave vertex. For fans the two sides of the last triangle (V_(N-3) V_(N-2), V_(N-2) V_(N-1))
    are fixed, and |V_(N-3) V_(N-1)| must lie within the difference and the sum of their
    lengths: with a tiny one of them (a line ending on the boundary just after a crossing) that
    window is a sliver of the theta space in which Newton cannot move, so such labellings go
    last. The others follow by decreasing angle at that vertex.
    """
    G, N = s.shape
    want = 1 if N == 4 else N - 1
    r = np.arange(N)
    score = est[:, (want + r) % N]                                   # (G, N) per rotation
    if N >= 5:
        last = np.minimum(s[:, (N - 3 + r) % N], s[:, (N - 2 + r) % N])
        thin = last < tol.thin_side * s.max(1, keepdims=True)
        score = np.where(thin, score - 4.0 * TWO_PI, score)
    return np.argsort(-score, axis=1, kind="stable")


def _solve_rolled(solver, roll, mirror, s, dlt, tgt, *, max_iterations, tolerance, tol):
    """One solve of G polygons, corner (j + roll) mod N taken as V_j; psi (G, N) back in the
    patches' corner order, iterations, convergence, reasons and F_ang (G,).

    mirror: solve for the mirror image of the chord polygon (`_solve_labelled`): the solver
    sees the angles A = -Psi (mod 2 pi) of a counter-clockwise polygon (deltas and targets
    negated), and Psi = -A + 2 pi n_k comes back, n_k the whole turns that bring each corner
    closest to its target.
    """
    G, N = s.shape
    est = tgt - dlt
    if mirror:
        dlt_s = -dlt
        tgt_s = np.mod(-est, TWO_PI) + dlt_s
    else:
        dlt_s, tgt_s = dlt, tgt
    gather = (np.arange(N)[None, :] + roll[:, None]) % N
    rows = np.arange(G)[:, None]
    s_r, d_r, t_r = s[rows, gather], dlt_s[rows, gather], tgt_s[rows, gather]
    if solver == "quad":
        _, psi_r, it, ok, rs = solve_quads(s_r[:, 0], s_r[:, 1], s_r[:, 2], s_r[:, 3], d_r, t_r,
                                           max_iterations=max_iterations, tolerance=tolerance, tol=tol)
    else:
        _, psi_r, it, ok, rs = solve_fans(s_r, d_r, t_r, max_iterations=max_iterations,
                                          tolerance=tolerance, tol=tol)
    psi = np.empty_like(psi_r)
    psi[rows, gather] = psi_r
    if mirror:
        with np.errstate(invalid="ignore"):
            psi = -psi + TWO_PI * np.round((est + psi) / TWO_PI)
    return psi, it, ok, rs, ((psi + dlt - tgt) ** 2).sum(-1)


def _solve_labelled(s, dlt, tgt, seg, *, max_iterations, tolerance, tol):
    """Angles psi (G, N) in the patches' own corner order for G polygons with N >= 4, with
    iterations (G,), convergence (G,) and reasons.

    Quads: the formulas of 4.1 (convex triangles on the diagonal V1 V3) in the best labelling
    (`_labellings`). They describe counter-clockwise chord polygons whose angles are all
    positive with at most one reflex corner (at V1). An edge that leaves its chord steeply (a
    line meeting the boundary at a grazing angle, a sharp bend near an umbilic) can make the
    chord polygon cross itself, or run clockwise (its mirror image is then the polygon of 4.1),
    while the curved outline is a plain counter-clockwise curve. Those quads (estimated angles
    Psi* = target - delta out of that range) and any quad that fails are also solved as the
    mirror image by 4.1, and as fans with the signs of 4.3 (eqs. 18-21, one unknown) in the
    other labellings, as given and mirrored.
    Fans (N >= 5): F_ang may have several local minima (concave polygons, thin sides), and
    which one Newton reaches depends on the labelling, so fans go through the labellings, as
    given and mirrored, too.
    A polygon is settled, and tried no further, by a solution within (1 + optimal_slack) of the
    lower bound excess^2 / N of F_ang (Gauss-Bonnet: the errors of every closed polygon of the
    patch add up to the same excess), or once two solves have reached the same minimum. A
    solution counts only if its curved outline (chord polygon plus the signed segments seg
    (G, N) between edges and chords) encloses a positive area, i.e. runs counter-clockwise like
    the patch; of those the one with the smallest F_ang is kept (ties: the first found). When
    none converges, the first attempt's result and reason stand.
    """
    G, N = s.shape
    est = tgt - dlt
    order = _labellings(s, est, tol)
    order_m = _labellings(s, np.mod(-est, TWO_PI), tol)
    kw = dict(max_iterations=max_iterations, tolerance=tolerance, tol=tol)
    psi = np.full((G, N), np.nan)
    it = np.zeros(G, int)
    ok = np.zeros(G, bool)
    best = np.full(G, np.inf)
    rs: list[str | None] = [None] * G
    hits = np.zeros(G, int)      # converged solves that reached the best F_ang so far

    def attempt(rows, solver, roll, mirror, first=False):
        p_r, it_r, ok_r, rs_r, F_r = _solve_rolled(solver, roll, mirror, s[rows], dlt[rows], tgt[rows], **kw)
        with np.errstate(invalid="ignore"):
            inside_out = ~(_shoelace(polygon_from_angles(p_r, s[rows])[0]) + seg[rows].sum(1) > 0)
        rs_r = [r if (r or not bad) else "the unfolded outline runs clockwise (inside out)"
                for r, bad in zip(rs_r, inside_out)]
        ok_r = ok_r & ~inside_out
        same = ok_r & ok[rows] & (np.abs(F_r - best[rows]) <= tol.same_minimum * best[rows] + 1e-24)
        hits[rows[same]] += 1
        better = ok_r & (~ok[rows] | (F_r < best[rows])) & ~same
        hits[rows[better]] = 1
        take = better | (first & ~ok_r)
        psi[rows[take]] = p_r[take]
        it[rows[take]] = it_r[take]          # the iterations of the solution kept
        best[rows[better]] = F_r[better]
        for j in np.flatnonzero(take):
            rs[rows[j]] = rs_r[j]
        ok[rows] |= ok_r

    # settled: close to the lower bound of F_ang, or the same minimum found twice (docstring)
    excess = est.sum(1) - (N - 2) * PI
    floor = excess * excess / N * (1.0 + tol.optimal_slack) + N * tol.optimal_floor ** 2
    everyone = np.arange(G)
    if N == 4:
        attempt(everyone, "quad", order[:, 0], False, first=True)
        e0 = est[everyone[:, None], (np.arange(4)[None, :] + order[:, :1]) % 4]   # as labelled
        outside = (e0 <= 0).any(1) | (e0[:, [0, 2, 3]] >= PI).any(1)
        rows = np.flatnonzero(outside | ~ok)
    else:
        rows = everyone
    fans = [item for r in range(N) for item in (("fan", order[:, r], False), ("fan", order_m[:, r], True))]
    plan = ([("quad", order_m[:, 0], True)] if N == 4 else []) + fans
    for k, (solver, roll, mirror) in enumerate(plan):
        rows = rows[~(ok[rows] & ((best[rows] <= floor[rows]) | (hits[rows] >= 2)))]
        if not len(rows):
            break
        attempt(rows, solver, roll[rows], mirror, first=(N > 4 and k == 0))
    return psi, it, ok, rs


# ---------------------------------------------------------------- the stage

def unfold(patches: Sequence[Patch], flat: FlatEdges, *, max_iterations: int = 30,
           tolerance: float = 1e-12, on_failure: Literal["raise", "report"] = "raise",
           tol: Tolerances = TOL) -> Quads:
    """Unfold every patch into a planar quad (polygon + curved outline); see the module docstring.

    patches: from the patch builder (`patch_types` contract); flat: `flatten_edges` of all
    their edges. on_failure="raise" raises GeometryError listing every patch that did not
    converge; "report" returns them flagged in `Quads.failures` (left out of the figures).
    """
    if on_failure not in ("raise", "report"):
        raise ValueError(f"on_failure must be one of ('raise', 'report'), got {on_failure!r}")
    t_start = time.perf_counter()
    patches = list(patches)
    P = len(patches)
    if P == 0:
        raise ValueError("unfold needs at least one patch")
    # one row per edge occurrence, patch by patch
    n_of = np.array([p.n for p in patches])
    occ_edge = flat.rows(np.concatenate([p.edge_ids for p in patches]))
    occ_rev = np.concatenate([p.edge_reversed for p in patches])
    occ_start = np.concatenate([[0], np.cumsum(n_of)])
    targets = np.concatenate([p.corner_targets for p in patches])
    side = np.linalg.norm(flat.chord[occ_edge], axis=1)  # chord lengths, kept exactly
    dl = flat.deltas(occ_edge, occ_rev)              # (M, 2) at traversal start / end
    # delta at corner k = start of edge k + end of edge k-1 (same patch)
    prev = np.arange(len(occ_edge)) - 1
    prev[occ_start[:-1]] = occ_start[1:] - 1
    corner_delta = dl[:, 0] + dl[prev, 1]
    # signed areas between each edge and its chord (positive outward for a forward edge, eq. 3)
    seg = np.where(occ_rev, -flat.segment_area[occ_edge], flat.segment_area[occ_edge])

    t_solve = time.perf_counter()
    psi_occ = np.full(len(occ_edge), np.nan)
    corners_occ = np.full((len(occ_edge), 2), np.nan)
    iters = np.zeros(P, int)
    conv = np.zeros(P, bool)
    reasons: list[str | None] = [None] * P
    for N in np.unique(n_of):
        members = np.flatnonzero(n_of == N)
        cols = occ_start[members][:, None] + np.arange(N)[None, :]      # (G, N) occurrence rows
        s, dlt, tgt = side[cols], corner_delta[cols], targets[cols]
        if N == 2:
            for k in members:
                reasons[k] = "two-sided patch: split its curves with flatten.split_edge first"
            continue
        if N == 3:
            psi, ok = triangle_oriented(s, dlt, tgt, seg[cols])
            it = np.zeros(len(members), int)
            rs = [None if o else "chord lengths violate the triangle inequality" for o in ok]
        else:
            psi, it, ok, rs = _solve_labelled(s, dlt, tgt, seg[cols], max_iterations=max_iterations,
                                              tolerance=tolerance, tol=tol)
        V, gap = polygon_from_angles(psi, s)
        ok = np.array([r is None for r in rs]) & (gap <= tol.closure * s.sum(1))
        iters[members] = it
        conv[members] = ok
        for j in np.flatnonzero(~ok):
            reasons[members[j]] = rs[j] or f"polygon does not close (gap {gap[j]:.3g} mm)"
        psi_occ[cols] = psi
        corners_occ[cols] = V
    solve_ms = (time.perf_counter() - t_solve) * 1e3

    # curved outlines: each edge rotated onto its polygon side (vectorised over all points)
    nxt = np.arange(len(occ_edge)) + 1
    nxt[occ_start[1:] - 1] = occ_start[:-1]
    # complex arithmetic: one gather per point, rotation and translation as one multiply-add
    corner_c = corners_occ[:, 0] + 1j * corners_occ[:, 1]
    chord_c = flat.chord[occ_edge, 0] + 1j * flat.chord[occ_edge, 1]
    chord_t = np.where(occ_rev, -chord_c, chord_c)          # chord in traversal direction
    with np.errstate(invalid="ignore"):                     # NaN corners of failed patches
        turn = (corner_c[nxt] - corner_c) / chord_t
        turn /= np.abs(turn)                                 # |side| = |chord|: a pure rotation
    m_all = flat.starts[occ_edge + 1] - flat.starts[occ_edge]
    m_use = m_all - 1                                        # drop each edge's last point
    offs = np.concatenate([[0], np.cumsum(m_use)])
    owner = np.repeat(np.arange(len(occ_edge)), m_use)
    local = np.arange(offs[-1]) - offs[owner]
    base = flat.starts[occ_edge][owner]
    src = np.where(occ_rev[owner], base + m_all[owner] - 1 - local, base + local)
    pts_c = flat.points_complex[src]
    shift = np.where(occ_rev, chord_c, 0.0)                  # reversed: start at the origin
    placed_c = (pts_c - shift[owner]) * turn[owner] + corner_c[owner]
    placed = np.stack([placed_c.real, placed_c.imag], -1)
    # areas: polygon + signed segments
    x, y = corners_occ[:, 0], corners_occ[:, 1]
    tri = 0.5 * (x * y[nxt] - x[nxt] * y)
    area2d = np.add.reduceat(tri + seg, occ_start[:-1])
    omega = psi_occ + corner_delta
    err_deg = np.degrees(np.abs(omega - targets))

    failures = tuple((patches[k].id, reasons[k]) for k in range(P) if not conv[k])
    if failures and on_failure == "raise":
        lines = "; ".join(f"patch {i}: {r}" for i, r in failures[:20])
        more = f" (and {len(failures) - 20} more)" if len(failures) > 20 else ""
        raise GeometryError(f"unfold: {len(failures)} of {P} patches failed: {lines}{more}")
    good_occ = np.repeat(conv, n_of)
    a3 = np.array([p.area_3d_mm2 for p in patches])
    if conv.any():
        e_ave = float(err_deg[good_occ].mean())
        e_max = float(err_deg[good_occ].max())
        sum3 = a3[conv].sum()
        e_area = float(abs(area2d[conv].sum() - sum3) / sum3 * 100.0)
        e_area_abs = float(np.abs(area2d[conv] - a3[conv]).sum() / sum3 * 100.0)
    else:
        e_ave = e_max = e_area = e_area_abs = math.nan
    newton = n_of >= 4
    it_ave = float(iters[newton].mean()) if newton.any() else 0.0
    pt_start = offs[occ_start]
    edge_start = offs[:-1] - np.repeat(pt_start[:-1], n_of)
    return Quads(ids=np.array([p.id for p in patches]), sides=np.array([p.sides for p in patches]),
                 corner_start=occ_start, corners=corners_occ, omega=omega, target=targets,
                 angle_error_deg=err_deg, outline=placed, outline_start=pt_start, edge_start=edge_start,
                 area_2d=area2d, area_3d=a3, iterations=iters, converged=conv, reasons=tuple(reasons),
                 e_ang_ave_deg=e_ave, e_ang_max_deg=e_max, e_area_pct=e_area,
                 e_area_abs_pct=e_area_abs, time_ms=(time.perf_counter() - t_start) * 1e3,
                 solve_ms=solve_ms, newton_iterations_ave=it_ave, failures=failures)
