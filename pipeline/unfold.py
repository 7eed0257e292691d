"""Unfold principal patches into principal quads (paper sections 4.1-4.4, appendix A.1).

Units: mm in the plane, angles in radians inside, degrees in the reported errors. Polygons are
counter-clockwise (the surface's normal side faces the viewer, +z).

Every patch keeps the chord lengths of its flattened edges; the free shape parameters are the
fan angles theta (eqs. 4-10 and 13-16), chosen to minimise F_ang = sum (omega_i - target_i)^2
with omega_i = Psi_i + delta_i (eq. 3), delta_i the sum of the two delta angles at corner i.

- 3 edges: the chord triangle (no freedom but its orientation, `triangle_oriented`).
- 4 edges (two-sided patches arrive split into 4, section 4.2): Newton on theta_0 with the
  analytic derivatives of appendix A.1 from the paper's start (4.1), safeguarded by a bracket
  inside the feasible interval of theta_0 (where both triangles of the diagonal V1 V3 exist),
  all quads at once; converged when the step is within the tolerance or the next one will be
  (quadratic convergence: next <= step^2 / previous step), about two iterations.
- N >= 5: N - 3 unknowns, triangles fanned from V_(N-1), Newton with the exact Hessian
  (forward-mode derivatives through the fan), a saddle-free modification and a backtracking line
  search (`_FanNewton`), every patch and labelling with the same N at once. Concave vertices
  follow eqs. 18-21: with the angle alpha at V_(i+1) taken as the branch of
  pi - arg(V_(N-1) - V_(i+1)) continuous in theta_i, theta_i < 0 gives alpha = 2 pi - acos(.)
  and theta_i > pi gives alpha = -acos(.), and beta = pi - theta - alpha in every case. The
  first start is the closed polygon nearest to the estimated angles (`_closed_start`, a
  labelling-free Gauss-Newton iteration on the closure conditions), at which Newton has usually
  converged already; the paper's start (as in 4.1) begins every other labelling.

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
formulas on -Psi), all these attempts in one batch; the converged solution with the smallest
F_ang whose outline runs counter-clockwise is kept, and a patch stops trying once a solution is
provably near the optimum or two attempts agree (`_solve_labelled`). Triangles choose their
orientation the same way.

Speed: everything is vectorised over patches (and attempts), so the cost is the number of numpy
calls, not of patches: the solvers count passes, not rows, and the outlines are placed with
complex arithmetic in a few whole-array operations.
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
    line_search_batch: int = 4         # step lengths tried per pass once the full step fails
    hessian_floor: float = 1e-10       # smallest eigenvalue used in the modified Hessian
    armijo: float = 1e-4               # sufficient decrease of the N >= 5 line search
    roundoff: float = 1e-12            # relative slack of F in that test (round-off level)
    thin_side: float = 0.05            # fans: a last-triangle side below this * longest side is thin
    optimal_slack: float = 0.5         # F_ang within (1 + this) * excess^2 / N is optimal ...
    optimal_floor: float = 1e-9        # ... or within this (rad) per corner of it
    same_minimum: float = 1e-6         # two solves whose F_ang agree this closely found one minimum
    closed_change: float = 1e-10       # closed start (N >= 5): Gauss-Newton until the angles move less
    closed_reach: float = 0.5          # ... and used only within this (rad) of the estimates
    start_match: float = 1e-8          # a fan passes through given angles to this (rad)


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

    (acos x)' = -x' / sqrt(1 - x^2); (acos x)'' = -(x'' + x (acos x)'^2) / sqrt(1 - x^2).
    """
    xc = np.minimum(np.maximum(x, -1.0), 1.0)
    s = np.sqrt(np.maximum(1.0 - xc * xc, clip))
    d1 = -x1 / s
    return np.arccos(xc), d1, -(x2 + xc * d1 * d1) / s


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
    a2d2, ad2 = a * a + d * d, 2.0 * a * d
    return _acos_c((a2d2 - e_lo * e_lo) / ad2), _acos_c((a2d2 - e_hi * e_hi) / ad2), ok


def _acos_c(x):
    return np.arccos(np.minimum(np.maximum(x, -1.0), 1.0))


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


class _QuadNewtonTerms:
    """F'/2 and F''/2 (eq. 12 and its derivative) of P quads at theta0, for the iterations of
    `solve_quads`: the chain of A.1 through e = |V1 V3| (the same as `quad_angles`), with the
    per-quad constants computed once and no per-corner arrays stacked."""

    def __init__(self, a, b, c, d, delta, target):
        self.ad = a * d
        self.a2d2 = a * a + d * d
        # cos alpha0 and cos theta1 as (M + e^2) / (2 L e), rows (alpha0, theta1)
        self.M = np.array([a * a - d * d, b * b - c * c])
        self.iL = 0.5 / np.array([a, b])
        # cos alpha1 = (b^2 + c^2 - e^2) / (2 b c)
        self.bc2 = b * b + c * c
        self.ibc = 0.5 / (b * c)
        self.dd = np.ascontiguousarray((delta - target).T)    # r_i = psi_i + dd_i
        self.dd_sum = TWO_PI + self.dd.sum(0)

    def __call__(self, theta0):
        cos0, sin0 = np.cos(theta0), np.sin(theta0)
        e2 = self.a2d2 - 2.0 * self.ad * cos0                  # eq. 4
        ie = 1.0 / np.sqrt(e2)
        e1 = self.ad * sin0 * ie
        ee = (self.ad * cos0 - e1 * e1) * ie
        ie2 = ie * ie
        x = (self.M + e2) * self.iL * ie
        x_e = (e2 - self.M) * self.iL * ie2
        x_ee = 2.0 * self.M * self.iL * ie2 * ie
        ang, ang1, ang2 = _acos3(x, x_e * e1, x_ee * (e1 * e1) + x_e * ee)
        k = 2.0 * self.ad * self.ibc
        al1, al1_1, al1_2 = _acos3((self.bc2 - e2) * self.ibc, -k * sin0, -k * cos0)
        # residuals of eq. 10; the angle sum gives r3, Psi_3' = -(1 + u1 + al1'), Psi_3'' likewise
        r0 = theta0 + self.dd[0]
        r1 = ang[0] + ang[1] + self.dd[1]
        r2 = al1 + self.dd[2]
        r3 = self.dd_sum - r0 - r1 - r2
        u1, w1 = ang1[0] + ang1[1], ang2[0] + ang2[1]
        u3 = 1.0 + u1 + al1_1
        half_f1 = (r0 - r3) + (r1 - r3) * u1 + (r2 - r3) * al1_1
        half_f2 = 1.0 + u1 * u1 + al1_1 * al1_1 + u3 * u3 + (r1 - r3) * w1 + (r2 - r3) * al1_2
        return half_f1, half_f2


def _quad_psi(theta0, a, b, c, d):
    """Polygon angles Psi (P, 4) of eq. 10 at theta0 (no derivatives)."""
    e2 = a * a + d * d - 2.0 * a * d * np.cos(theta0)
    e = np.sqrt(e2)
    al0 = _acos_c((a * a + e2 - d * d) / (2.0 * a * e))
    th1 = _acos_c((b * b + e2 - c * c) / (2.0 * b * e))
    al1 = _acos_c((b * b + c * c - e2) / (2.0 * b * c))
    psi1 = th1 + al0
    return np.array([theta0, psi1, al1, TWO_PI - theta0 - psi1 - al1]).T


def solve_quads(a, b, c, d, delta, target, *, max_iterations: int = 30, tolerance: float = 1e-12,
                tol: Tolerances = TOL):
    """Minimise F_ang over theta0 for P quads at once (eqs. 4-12, A.1).

    Safeguarded Newton on F' = 0: a bracket [lo, hi] inside the feasible interval shrinks with
    the sign of F'; a Newton step that leaves it, or meets F'' <= 0, is replaced by bisection.
    Every pass evaluates all P quads (cheaper than gathering the unconverged ones) and keeps
    the converged ones as they are.
    Returns (theta0 (P,), psi (P, 4), iterations (P,), converged (P,), reasons [str|None]).
    """
    a, b, c, d = (np.asarray(t, float) for t in (a, b, c, d))
    lo, hi, ok = _quad_feasible(a, b, c, d)
    lo = np.where(ok, lo + tol.feasible_margin, 0.0)
    hi = np.where(ok, hi - tol.feasible_margin, PI)
    ok &= lo < hi
    lo0, hi0 = lo.copy(), hi.copy()
    x = np.minimum(np.maximum(quad_initial(a, b, c, d, delta, target), lo), hi)
    x = np.where(ok, x, 0.5 * (lo + hi))
    terms = _QuadNewtonTerms(a, b, c, d, delta, target)
    active = ok.copy()
    iters = np.zeros(a.shape, int)
    done = np.zeros(a.shape, bool)
    was_newton, last_step = np.zeros(len(a), bool), np.zeros(len(a))
    f1 = f2 = np.zeros(len(a))
    with np.errstate(divide="ignore", invalid="ignore"):       # f1 / f2: NaN where f2 = 0
        for _ in range(max_iterations):
            if not active.any():
                break
            # every row is evaluated (cheaper than gathering the active ones); the others keep x,
            # and since x always lies in [lo, hi] their brackets only close in on it
            f1, f2 = terms(x)                  # F'/2, F''/2
            lo = np.where(f1 < 0, x, lo)
            hi = np.where(f1 > 0, x, hi)
            newton = x - f1 / f2
            good = (f2 > 0) & (newton >= lo) & (newton <= hi)          # False for NaN
            xn = np.where(f1 == 0.0, x, np.where(good, newton, 0.5 * (lo + hi)))
            step = np.abs(xn - x)
            # converged: this step is within tolerance, or the next one will be (two Newton steps
            # in a row shrinking at least linearly: next <= step^2 / previous step)
            fin = (step <= tolerance) | (good & was_newton & (step * step <= tolerance * last_step))
            was_newton, last_step = good, step
            x = np.where(active, xn, x)
            iters += active
            done |= active & fin
            active &= ~fin
    if not done.all():
        rest = ~done
        f1, f2 = f1.copy(), f2.copy()
        f1[rest], f2[rest] = (t[rest] for t in terms(x))
    f1, f2 = 2.0 * f1, 2.0 * f2
    psi = _quad_psi(x, a, b, c, d)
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
# Layout: inside the N >= 5 code the row index (patch or attempt) is the LAST axis, so that a
# per-row coefficient multiplies a gradient (n, R) or Hessian (n, n, R) without broadcasting
# axes (about twice as fast as (R, n, n) at the sizes met here). The public functions take and
# return the (P, ...) layout.

def _tri_values(p, q, th):
    """Triangle (V_(N-1), V_i, V_(i+1)) of the fan with |V_i V_(N-1)| = p, |V_i V_(i+1)| = q and
    the angle th at V_i: e = |V_(i+1) V_(N-1)| and alpha, the angle at V_(i+1) (the continuous
    branch of the module docstring, eqs. 18-21). Also w = V_(N-1) - V_(i+1) = p e^(i th) - q as a
    complex number in the frame of V_i V_(N-1)."""
    w = p * np.exp(1j * th) - q
    return np.abs(w), PI - np.angle(w) - TWO_PI * (th > PI), w


def _last_triangle(p, q, r):
    """Last fan triangle (V_(N-1), V_(N-3), V_(N-2)) with sides p = |V_(N-3) V_(N-1)|, q = s_(N-3),
    r = s_(N-2): cos theta_(N-3) = A + B, A = p / 2q, B = (q^2 - r^2) / 2qp, and cos alpha_(N-3).
    The triangle exists where both cosines lie in [-1, 1]."""
    A, B = p / (2.0 * q), (q * q - r * r) / (2.0 * q * p)
    return A, B, (q * q + r * r - p * p) / (2.0 * q * r)


def _fan_jets(theta, s):
    """Polygon angles psi (N, R) of eqs. 13-16 with their gradients (N, n, R) and Hessians
    (N, n, n, R) in the n = N - 3 fan angles theta (n, R), rows last; s (N, R) the sides,
    s_k = |V_k V_(k+1)|. Also `feasible` (R,): the last triangle (V_(N-1), V_(N-3), V_(N-2))
    exists. The fan is followed in lambda = ln |V_i V_(N-1)| = ln p: triangle i
    (`_tri_values`) has w = V_(N-1) - V_(i+1) = p e^(i theta_i) - s_i = e^u - s_i with
    u = lambda + i theta_i, and L = ln w = ln e + i (pi - alpha) (mod 2 pi) is a holomorphic
    function of u with dL/du = z = 1 + s_i / w and d2L/du2 = y = z - z^2. So the jets (value,
    gradient, Hessian in theta) of lambda' = ln e = Re L and of alpha = pi - Im L come from
    those of u in complex arithmetic: grad L = z grad u, Hess L = y grad u grad u^T +
    z Hess lambda (theta_i enters u linearly, and lambda does not depend on it)."""
    n, R = theta.shape
    N = n + 3
    psi = np.empty((N, R))
    gpsi = np.zeros((N, n, R))
    hpsi = np.zeros((N, n, n, R))
    psi[0] = theta[0]                                   # eq. 13
    gpsi[0, 0] = 1.0
    p = s[N - 1]
    gu = np.zeros((n, R), complex)                      # gradient of u = lambda + i theta_i
    gl = hl = None
    for i in range(n):
        q = s[i]
        w = p * np.exp(1j * theta[i]) - q
        z = 1.0 + q / w
        y = z - z * z
        al = PI - np.angle(w) - TWO_PI * (theta[i] > PI)
        p = np.abs(w)
        if i == 0:
            gu[0] = 1j
            gL = z * gu
            HL = np.zeros((n, n, R), complex)
            HL[0, 0] = -y
            gu[0] = 0.0
        else:
            gu.real = gl
            gu[i] += 1j
            gL = z * gu
            HL = y * (gu[:, None] * gu[None, :])
            HL += z * hl
            gu[i] = 0.0
        gl, hl = gL.real, HL.real
        if i + 1 < n:                                   # eq. 14: psi_(i+1) = theta_(i+1) + alpha_i
            psi[i + 1] = theta[i + 1] + al
            np.negative(gL.imag, out=gpsi[i + 1])
            gpsi[i + 1, i + 1] = 1.0
            np.negative(HL.imag, out=hpsi[i + 1])
    # last triangle (eqs. 14 for N - 3, 15): sides p = e^lambda, q = s_(N-3), r = s_(N-2), and
    # d/d lambda = p d/dp: cos theta_(N-3) = A + B has derivatives A - B, A + B; cos alpha_(N-3)
    # has -p^2 / (q r) and twice that
    A, B, xa = _last_triangle(p, s[N - 3], s[N - 2])
    x, xa_l = np.array([A + B, xa]), -p * p / (s[N - 3] * s[N - 2])
    feasible = (np.abs(x) <= 1.0).all(0)                # the last triangle exists
    v, v_l, v_ll = _acos3(x, np.array([A - B, xa_l]), np.array([x[0], 2.0 * xa_l]))
    psi[N - 3:N - 1] = v
    gpsi[N - 3:N - 1] = v_l[:, None] * gl
    hpsi[N - 3:N - 1] = v_ll[:, None, None] * (gl[:, None] * gl[None, :]) + v_l[:, None, None] * hl
    psi[N - 3] += al
    gpsi[N - 3] -= gL.imag
    hpsi[N - 3] -= HL.imag
    # eq. 16: psi_(N-1) = sum of the betas = (N - 2) pi - every other angle of the triangles
    psi[N - 1] = (N - 2) * PI - psi[:N - 1].sum(0)
    gpsi[N - 1] = -gpsi[:N - 1].sum(0)
    hpsi[N - 1] = -hpsi[:N - 1].sum(0)
    return psi, gpsi, hpsi, feasible


def _fan_eval(theta, s, d):
    """F_ang (eq. 22) (R,), gradient (n, R), Hessian (n, n, R) at theta (n, R), rows last; d (N, R)
    = delta - target. Also psi (N, R), its gradient (N, n, R) and feasibility (R,): the last
    triangle exists and every value is finite (no diagonal of zero length)."""
    psi, gpsi, hpsi, feasible = _fan_jets(theta, s)
    r = psi + d
    F = (r * r).sum(0)
    grad = 2.0 * np.einsum("kr,kir->ir", r, gpsi)
    hess = 2.0 * (np.einsum("kir,kjr->ijr", gpsi, gpsi) + np.einsum("kr,kijr->ijr", r, hpsi))
    with np.errstate(invalid="ignore", over="ignore"):
        feasible &= np.isfinite(F + grad.sum(0) + hess.sum((0, 1)))
    return F, grad, hess, psi, gpsi, feasible


def fan_angles(theta, s):
    """Polygon angles Psi (P, N) of eqs. 13-16 and their gradients (P, N, n) and Hessians
    (P, N, n, n) in the n = N - 3 fan angles theta (P, n); s (P, N) side lengths, s_k = |V_k V_(k+1)|.

    Also returns `feasible` (P,): the last triangle (V_(N-1), V_(N-3), V_(N-2)) exists.
    """
    theta = np.asarray(theta, float)
    psi, gpsi, hpsi, feasible = _fan_jets(np.ascontiguousarray(theta.T), np.ascontiguousarray(np.asarray(s, float).T))
    return psi.T, np.moveaxis(gpsi, -1, 0), np.moveaxis(hpsi, -1, 0), feasible


def fan_f_ang(theta, s, delta, target):
    """F_ang (eq. 22) (P,), gradient (P, n), Hessian (P, n, n) and feasibility (P,)."""
    theta = np.asarray(theta, float)
    d = np.ascontiguousarray((np.asarray(delta, float) - target).T)
    F, g, h, _, _, feasible = _fan_eval(np.ascontiguousarray(theta.T), np.ascontiguousarray(np.asarray(s, float).T), d)
    return F, g.T, np.moveaxis(h, -1, 0), feasible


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

    With Theta the central angle of the longest side, R = s_max / (2 sin(Theta / 2)) and the others'
    angles 2 asin((s_k / s_max) sin(Theta / 2)) close the polygon when they add up to
    2 pi - Theta: a monotone equation in Theta on (0, pi] when the centre is inside the polygon,
    on (pi, 2 pi) when it is outside; safeguarded Newton (bisection where a step leaves the
    bracket). Sides that admit no polygon give R = 1e6 s_max / 2.
    """
    P, N = s.shape
    rows = np.arange(P)
    kmax = s.argmax(1)
    smax = s[rows, kmax]
    rho = s / smax[:, None]
    rho[rows, kmax] = 0.0                       # the longest side's own angle is Theta
    T = np.full(P, PI)
    inside = (2.0 * np.arcsin(rho)).sum(1) >= PI          # the angles close at Theta = pi
    lo = np.where(inside, 0.0, PI)
    hi = np.where(inside, PI, TWO_PI - 2e-6)              # R <= 1e6 s_max / 2
    for _ in range(100):
        x = rho * np.sin(0.5 * T)[:, None]
        f = T + 2.0 * np.arcsin(x).sum(1) - TWO_PI        # sum of the central angles - 2 pi
        slope = 1.0 + (rho * np.cos(0.5 * T)[:, None] / np.sqrt(np.maximum(1.0 - x * x, 1e-300))).sum(1)
        below = f < 0.0
        lo, hi = np.where(below, T, lo), np.where(below, hi, T)
        T_new = T - f / slope
        T_new = np.where((T_new > lo) & (T_new < hi) | (f == 0.0), T_new, 0.5 * (lo + hi))
        step = np.abs(T_new - T).max()
        T = T_new
        if step <= 1e-15:
            break
    half = np.sin(0.5 * T)
    ang = 2.0 * np.arcsin(rho * half[:, None])
    ang[rows, kmax] = T
    cum = np.concatenate([np.zeros((P, 1)), np.cumsum(ang, 1)[:, :-1]], 1)
    return (smax / (2.0 * half))[:, None, None] * np.stack([np.cos(cum), np.sin(cum)], -1)


def _fan_chain(s, psi):
    """The fan (4.1, 4.3) through the angles psi (P, N): theta_0 = Psi_0 and, in turn,
    theta_i = Psi_i - alpha_(i-1) (P, N - 3). Also the angles Psi_(N-3), Psi_(N-2) (P, 2) that
    its last triangle gives (eqs. 14, 15), NaN where that triangle does not exist."""
    P, N = s.shape
    theta = np.zeros((P, N - 3))
    p = s[:, N - 1]
    al = np.zeros(P)
    for i in range(N - 3):
        theta[:, i] = psi[:, i] - al
        p, al = _tri_values(p, s[:, i], theta[:, i])[:2]
    A, B, xa = _last_triangle(p, s[:, N - 3], s[:, N - 2])
    with np.errstate(invalid="ignore"):
        last = np.stack([np.arccos(A + B) + al, np.arccos(xa)], -1)     # NaN beyond [-1, 1]
    return theta, last


def fan_initial(s, delta, target, psi_start=None):
    """Start for N >= 5 (as in 4.1): Psi_i* = target_i - delta_i (or psi_start (P, N)) fixes
    theta_0 = Psi_0* and, in turn, theta_i = Psi_i* - alpha_(i-1) (`_fan_chain`); where the
    last triangle then fails to exist, the fan angles of the cyclic polygon with the same sides
    are used. (P, N - 3)."""
    theta, last = _fan_chain(s, target - delta if psi_start is None else psi_start)
    feasible = np.isfinite(last).all(1)
    if not feasible.all():
        theta[~feasible] = _fan_thetas_from_vertices(_cyclic_polygon(s[~feasible]))
    return theta


def _fan_through(s, psi, order, tol: Tolerances = TOL):
    """The first rotation in order (G, N) (`_labellings`) whose fan passes through the polygon
    with angles psi (G, N) (its last triangle gives them back), and whether one does (G,).
    Every rotation of every polygon is tried in one `_fan_chain` call (G N rows)."""
    G, N = s.shape
    gather = ((np.arange(N)[None, None, :] + order[:, :, None]) % N).reshape(G * N, N)
    at = (np.repeat(np.arange(G), N)[:, None], gather)
    s_at, psi_at = s[at], psi[at]
    last = _fan_chain(s_at, psi_at)[1]
    ok = (np.abs(last - psi_at[:, N - 3:N - 1]).max(1) <= tol.start_match).reshape(G, N)   # False for NaN
    fits = ok.any(1)
    roll = np.where(fits, order[np.arange(G), ok.argmax(1)], order[:, 0])
    return roll, fits


def _closed_start(s, est, tol: Tolerances = TOL, iterations: int = 8):
    """Angles (G, N) of the closed polygon with sides s nearest to est (G, N): F_ang (eq. 22) is
    |Psi - Psi*|^2 with Psi* = est, minimised here over the polygons that close (angle sum
    (N - 2) pi, V_N = V_0) without a labelling, by Gauss-Newton on the constraints: at each
    iterate Psi the closure is linearised, dV_N / dPsi_k = w_k = -i (V_N - V_k) (corners as
    complex numbers, w_0 = 0), and Psi becomes the point of that linear set nearest to est:
    est + a / N + Re(conj(w~_k) mu), w~ = w - mean(w), a the angle-sum defect and the complex
    mu from sum w~_k Re(conj(w~_k) mu) = (S1 mu + S2 conj(mu)) / 2 = b (S1 = sum |w~|^2,
    S2 = sum w~^2, b the linearised closure gap). The iterates converge linearly at a rate of
    the order of the angle errors (1e-3 or less): a change below closed_change (1e-10) leaves
    them ~1e-13 from the minimum, within the Newton tolerance. Where the angles end farther
    than closed_reach from est (no closed polygon nearby) est is returned."""
    G, N = s.shape
    a = (N - 2) * PI - est.sum(1)                   # angle-sum constraint: 1 . Delta = a
    base = est + (a / N)[:, None]
    psi = base
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(iterations):
            heading = np.zeros((G, N))
            np.cumsum(PI - psi[:, 1:], 1, out=heading[:, 1:])
            V = np.zeros((G, N + 1), complex)
            np.cumsum(s * np.exp(1j * heading), 1, out=V[:, 1:])      # V_0 = 0 .. V_N
            w = -1j * (V[:, N:] - V[:, :N])
            w[:, 0] = 0.0                                             # Psi_0 turns nothing
            # linearised closure: sum w_k Delta_k = -V_N + sum w_k (Psi - est)_k
            w_mean = w.mean(1)
            b = (w * (psi - est)).sum(1) - V[:, N] - w_mean * a
            w -= w_mean[:, None]
            S1, S2 = (w * w.conj()).real.sum(1), (w * w).sum(1)
            mu = 2.0 * (S1 * b - S2 * b.conj()) / (S1 * S1 - (S2 * S2.conj()).real)
            new = base + (w.conj() * mu[:, None]).real
            change = np.abs(new - psi).max()
            psi = new
            if not change > tol.closed_change:
                break
        keep = np.isfinite(psi).all(1) & (np.abs(psi - est).max(1) < tol.closed_reach)
    return np.where(keep[:, None], psi, est)


# row states of `_FanNewton`
_RUNNING, _CONVERGED, _STUCK, _MAX_ITER, _NO_START, _STOPPED = range(6)


def _newton_direction_2x2(h00, h01, h11, g, floor):
    """`_FanNewton._newton_directions` for n = 2: the eigenvalues mid +- rad of the Hessian
    [[h00, h01], [h01, h11]] with the eigenvectors (c, s) and (-s, c), c = cos phi, s = sin phi,
    tan 2 phi = 2 h01 / (h00 - h11); g (2, k)."""
    mid, rad = 0.5 * (h00 + h11), np.hypot(0.5 * (h00 - h11), h01)
    scale = floor * np.maximum(np.abs(mid) + rad, 1.0)
    phi = 0.5 * np.arctan2(h01, 0.5 * (h00 - h11))
    c, s = np.cos(phi), np.sin(phi)
    wp = (c * g[0] + s * g[1]) / np.maximum(np.abs(mid + rad), scale)
    wm = (c * g[1] - s * g[0]) / np.maximum(np.abs(mid - rad), scale)
    return np.array([s * wm - c * wp, -s * wp - c * wm])


class _FanNewton:
    """Newton's method (eq. 23) on F_ang (eq. 22) for R fans at once, one phase at a time.

    The Hessian is modified to |eigenvalues| (floored) so that every step descends, and a
    backtracking (Armijo) line search also keeps the last triangle feasible. `step` does one
    phase for all running rows: new Newton directions where a step was taken, else one
    `_fan_eval` call for the trial points of every running row: the full step where the
    direction is new, `line_search_batch` lengths t, t/2, t/4, ... at once where the full step
    failed (the longest that passes is the step the halving one length at a time would take).
    A row has converged when its Newton step is within `tolerance`, or when the next one will
    be (two full Newton steps in a row shrinking at least linearly: next <= step^2 / previous
    step); that last step is taken with psi to first order (exact to O(step^2)). The caller
    may `stop` rows whose answer it no longer needs (`_solve_labelled`).

    Inputs are (R, N) like `solve_fans`; inside, rows are the last axis (see `_fan_jets`).
    """

    def __init__(self, s, delta, target, *, max_iterations: int, tolerance: float, tol: Tolerances,
                 psi_start=None):
        s = np.asarray(s, float)
        R, N = s.shape
        self.max_iterations, self.tolerance, self.tol = max_iterations, tolerance, tol
        self.s = np.ascontiguousarray(s.T)
        self.d = np.ascontiguousarray((delta - target).T)
        self.theta = np.ascontiguousarray(fan_initial(s, delta, target, psi_start).T)   # (n, R)
        self.F, self.g, self.H, self.psi, self.gpsi, feasible = _fan_eval(self.theta, self.s, self.d)
        self.direction = np.zeros_like(self.theta)
        self.size = np.zeros(R)                 # max |direction|
        self.slope = np.zeros(R)                # g . direction
        self.last_step = np.zeros(R)            # size of the last full Newton step taken (0: none)
        self.halvings = np.zeros(R, int)        # of the current direction
        self.iterations = np.zeros(R, int)
        self.status = np.where(feasible, _RUNNING, _NO_START)
        self.new_direction = feasible.copy()    # running rows that have taken a step

    _STATE = ("s", "d", "theta", "F", "g", "H", "psi", "gpsi", "direction", "size", "slope",
              "last_step", "halvings", "iterations", "status", "new_direction")

    def extend(self, s, delta, target, psi_start=None) -> np.ndarray:
        """Append rows (R', N) (as in the constructor); returns their indices."""
        more = _FanNewton(s, delta, target, max_iterations=self.max_iterations,
                          tolerance=self.tolerance, tol=self.tol, psi_start=psi_start)
        R = len(self.status)
        for name in self._STATE:
            setattr(self, name, np.concatenate([getattr(self, name), getattr(more, name)], axis=-1))
        return np.arange(R, len(self.status))

    @property
    def running(self) -> np.ndarray:
        return np.flatnonzero(self.status == _RUNNING)

    def stop(self, rows):
        rows = rows[self.status[rows] == _RUNNING]
        self.status[rows] = _STOPPED
        self.new_direction[rows] = False

    def step(self) -> np.ndarray:
        """One phase; returns the rows that finished in it."""
        new = np.flatnonzero(self.new_direction)
        return self._directions(new) if len(new) else self._line_search()

    def _newton_directions(self, rows):
        """-H~^-1 g (n, k) with H~ = Q |Lambda| Q^T, the eigenvalues floored relative to the
        largest (hessian_floor); 1 x 1 and 2 x 2 in closed form, larger by LAPACK."""
        g, H = self.g[:, rows], self.H[:, :, rows]
        n = len(g)
        if n == 1:
            lam = np.abs(H[0, 0])
            return -g / np.maximum(lam, self.tol.hessian_floor * np.maximum(lam, 1.0))
        if n == 2:
            return _newton_direction_2x2(H[0, 0], H[0, 1], H[1, 1], g, self.tol.hessian_floor)
        lam, Q = np.linalg.eigh(np.moveaxis(H, -1, 0))
        scale = np.maximum(np.abs(lam).max(-1, keepdims=True), 1.0)
        lam = np.maximum(np.abs(lam), self.tol.hessian_floor * scale)
        return -np.einsum("pij,pj->pi", Q, np.einsum("pji,pj->pi", Q, g.T) / lam).T

    def _directions(self, new):
        step = self._newton_directions(new)
        size = np.abs(step).max(0)
        self.new_direction[new] = False
        last = (size <= self.tolerance) | (size * size <= self.tolerance * self.last_step[new])
        done = new[last]
        if len(done):                                       # converged: take the last step
            d = step[:, last]
            self.theta[:, done] += d
            self.psi[:, done] += np.einsum("kir,ir->kr", self.gpsi[:, :, done], d)
            r = self.psi[:, done] + self.d[:, done]
            self.F[done] = (r * r).sum(0)
            self.iterations[done] += 1
            self.status[done] = _CONVERGED
            new, step, size = new[~last], step[:, ~last], size[~last]
        self.direction[:, new] = step
        self.size[new] = size
        self.slope[new] = (self.g[:, new] * step).sum(0)
        self.halvings[new] = 0
        return done

    def _line_search(self):
        """Trial points for the running rows; the first that passes Armijo (with slack for
        round-off in F) and feasibility is taken. Returns the rows that finished."""
        tol, K = self.tol, self.tol.line_search_batch
        running = self.status == _RUNNING
        run = np.flatnonzero(running)
        h = self.halvings[run]
        if not h.any():                                     # full steps only, the usual case
            return self._full_steps(running, run)
        else:
            one, many = run[h == 0], run[h > 0]
            owner = np.concatenate([one, np.repeat(many, K)])
            j = np.concatenate([np.zeros(len(one), int), np.tile(np.arange(K), len(many))])
            t = 0.5 ** (self.halvings[owner] + j)
        theta = self.theta[:, owner] + t * self.direction[:, owner]
        F, g, H, psi, gpsi, feasible = _fan_eval(theta, self.s[:, owner], self.d[:, owner])
        F0 = self.F[owner]
        ok = feasible & (F <= F0 + tol.armijo * t * self.slope[owner] + tol.roundoff * F0 + 1e-300)
        if len(many):
            ok &= self.halvings[owner] + j < tol.line_search_steps
            ok_many = ok[len(one):].reshape(len(many), K)
            passed = np.concatenate([ok[:len(one)], ok_many.any(1)])
            trial = np.concatenate([np.arange(len(one)), len(one) + K * np.arange(len(many)) + ok_many.argmax(1)])
            tried = np.concatenate([one, many])
            t = t[trial]
        else:
            passed, trial, tried = ok, np.arange(len(one)), one
        if passed.all() and not len(many):                  # every trial column, in row order
            rows, trial = one, slice(None)
        else:
            rows, trial = tried[passed], trial[passed]
        if len(many):
            t = t[passed]
        self.theta[:, rows], self.F[rows], self.g[:, rows], self.H[:, :, rows] = (
            theta[:, trial], F[trial], g[:, trial], H[:, :, trial])
        self.psi[:, rows], self.gpsi[:, :, rows] = psi[:, trial], gpsi[:, :, trial]
        self.iterations[rows] += 1
        moved = t * self.size[rows]
        self.last_step[rows] = np.where(t == 1.0, moved, 0.0) if len(many) else moved
        done = moved <= self.tolerance                      # a short step after halvings
        out = ~done & (self.iterations[rows] >= self.max_iterations)
        self.status[rows[done]] = _CONVERGED
        self.status[rows[out]] = _MAX_ITER
        self.new_direction[rows[~(done | out)]] = True
        finished = rows[done | out]
        if len(rows) == len(tried):
            return finished
        failed = tried[~passed]
        self.halvings[failed] += np.where(self.halvings[failed] == 0, 1, K)
        stuck = failed[self.halvings[failed] >= tol.line_search_steps]
        self.iterations[stuck] += 1
        self.status[stuck] = _STUCK
        return np.concatenate([finished, stuck])

    def _full_steps(self, running, run):
        """`_line_search` where every running row tries its full step: every row is evaluated
        (the values do not depend on the other rows; cheaper than gathering the running ones)
        and the running rows that pass take their trial point."""
        tol = self.tol
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):   # rows not running
            F, g, H, psi, gpsi, feasible = _fan_eval(self.theta + self.direction, self.s, self.d)
            F0 = self.F
            ok = feasible & (F <= F0 + tol.armijo * self.slope + tol.roundoff * F0 + 1e-300)
        ok &= running
        if ok.all():
            rows, theta = run, self.theta + self.direction
            self.theta, self.F, self.g, self.H, self.psi, self.gpsi = theta, F, g, H, psi, gpsi
        else:
            rows = np.flatnonzero(ok)
            self.theta[:, rows] += self.direction[:, rows]
            self.F[rows], self.g[:, rows], self.H[:, :, rows] = F[rows], g[:, rows], H[:, :, rows]
            self.psi[:, rows], self.gpsi[:, :, rows] = psi[:, rows], gpsi[:, :, rows]
        self.iterations[rows] += 1
        moved = self.size[rows]
        self.last_step[rows] = moved
        done = moved <= self.tolerance                      # a short step after halvings
        out = ~done & (self.iterations[rows] >= self.max_iterations)
        self.status[rows[done]] = _CONVERGED
        self.status[rows[out]] = _MAX_ITER
        self.new_direction[rows[~(done | out)]] = True
        finished = rows[done | out]
        if len(rows) == len(run):
            return finished
        failed = run[~ok[run]]
        self.halvings[failed] = 1                           # halvings were 0
        stuck = failed if tol.line_search_steps <= 1 else failed[:0]
        self.iterations[stuck] += 1
        self.status[stuck] = _STUCK
        return np.concatenate([finished, stuck])

    def run(self):
        while len(self.running):
            self.step()
        return self

    def reasons(self, rows) -> list[str | None]:
        text = {_NO_START: "no feasible start: the side lengths admit no polygon of the fan",
                _STUCK: "line search failed (no descent direction)",
                _STOPPED: "not needed (stopped)"}
        out: list[str | None] = []
        for k in rows:
            st = self.status[k]
            if st == _CONVERGED:
                out.append(None)
            elif st in text:
                out.append(text[st])
            else:
                out.append(f"Newton did not converge in {self.max_iterations} iterations "
                           f"(|grad| = {np.abs(self.g[:, k]).max():.3g})")
        return out


def solve_fans(s, delta, target, *, max_iterations: int = 30, tolerance: float = 1e-12,
               tol: Tolerances = TOL):
    """Minimise F_ang over theta (P, N - 3) for P patches with the same N >= 5 (eqs. 13-23),
    all at once (`_FanNewton`). Returns (theta, psi (P, N), iterations (P,), converged (P,),
    reasons)."""
    newton = _FanNewton(s, delta, target, max_iterations=max_iterations, tolerance=tolerance, tol=tol).run()
    rows = np.arange(len(newton.status))
    return (newton.theta.T.copy(), newton.psi.T.copy(), newton.iterations.copy(),
            newton.status == _CONVERGED, newton.reasons(rows))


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
    cands = np.concatenate([A[None], TWO_PI * np.eye(3)[:, None, :] - A[None]])  # (4, P, 3)
    F = ((cands + (delta - target)) ** 2).sum(-1)                                # (4, P)
    if seg is not None:
        area = _polygon(cands.reshape(-1, 3), np.tile(s, (4, 1)))[2].reshape(4, -1) + seg.sum(-1)
        ccw = area > 0
        F = np.where(ccw | ~ccw.any(0), F, np.inf)
    return cands[np.argmin(F, 0), np.arange(len(s))], ok


# ---------------------------------------------------------------- polygons and outlines

def _polygon(psi, s):
    """Polygons with interior angles psi and sides s (P, N): corners (P, N) as complex numbers
    (V0 at the origin, V0V1 along +x, counter-clockwise), the closure error |V_N - V_0| (P,)
    and the signed area (P,) of the corners (shoelace; V0 = 0 drops its two terms)."""
    P, N = psi.shape
    heading = np.zeros((P, N))
    np.cumsum(PI - psi[:, 1:], 1, out=heading[:, 1:])
    pts = np.cumsum(s * np.exp(1j * heading), 1)            # V_1 .. V_N
    V = np.zeros((P, N), complex)
    V[:, 1:] = pts[:, :-1]
    area = 0.5 * (V[:, 1:-1].conj() * V[:, 2:]).imag.sum(1)
    return V, np.abs(pts[:, -1]), area


def polygon_from_angles(psi, s):
    """Corners (P, N, 2) of polygons with interior angles psi and sides s (P, N): V0 at the
    origin, V0V1 along +x, counter-clockwise. Also the closure error |V_N - V_0| (P,)."""
    V, gap, _ = _polygon(np.asarray(psi, float), np.asarray(s, float))
    return V.view(np.float64).reshape(*V.shape, 2), gap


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


def _attempt_problems(s, dlt, tgt, poly, roll, mirror):
    """What the solvers see for attempts on polygons poly (R,): corner (j + roll) mod N taken as
    V_j, and, where mirror (R,) is set, the mirror image of the chord polygon (`_solve_labelled`):
    the solver sees the angles A = -Psi (mod 2 pi) of a counter-clockwise polygon (deltas and
    targets negated). Returns the sides, deltas and targets (R, N) and the gather (R, N)."""
    N = s.shape[1]
    gather = (np.arange(N)[None, :] + roll[:, None]) % N
    at = (poly[:, None], gather)
    d, t = dlt[at], tgt[at]
    if not mirror.any():
        return s[at], d, t, gather
    m = mirror[:, None]
    return s[at], np.where(m, -d, d), np.where(m, np.mod(d - t, TWO_PI) - d, t), gather


def _attempt_angles(psi_r, gather, mirror, est):
    """psi (R, N) back in the patches' corner order from the solvers' psi_r of
    `_attempt_problems`; a mirror image comes back as Psi = -A + 2 pi n_k, n_k the whole turns
    that bring each corner closest to its estimate est (R, N)."""
    psi = np.empty_like(psi_r)
    psi[np.arange(len(psi))[:, None], gather] = psi_r
    if not mirror.any():
        return psi
    with np.errstate(invalid="ignore"):
        return np.where(mirror[:, None], -psi + TWO_PI * np.round((est + psi) / TWO_PI), psi)


class _Attempts:
    """Results of up to A attempts (labelling, mirror image, solver) for G polygons with N
    corners, and the choice among them (`_solve_labelled`). Attempts before `extra` (the closed
    start) are candidates, and settle a polygon at the bound of F_ang, but do not count as
    finding a minimum twice (they share a labelling with a later attempt). Attempts flagged in
    `mirrored` (A,) need not be done for a polygon to settle in plan order (`settled`)."""

    def __init__(self, s, dlt, tgt, seg, A: int, tol: Tolerances, extra: int = 0, mirrored=None):
        G, N = s.shape
        self.extra = extra
        self.may_run = np.zeros(A, bool) if mirrored is None else np.asarray(mirrored, bool)
        self.s, self.dlt, self.tgt, self.seg, self.tol = s, dlt, tgt, seg, tol
        self.F = np.full((G, A), np.inf)
        self.good = np.zeros((G, A), bool)       # converged, outline counter-clockwise
        self.psi = np.full((G, A, N), np.nan)
        self.corners = np.full((G, A, N), np.nan + 0j)
        self.gap = np.full((G, A), np.nan)
        self.iterations = np.zeros((G, A), int)
        self.done = np.zeros((G, A), bool)       # recorded: converged or not
        self.reason: dict[tuple[int, int], str] = {}
        self.floor = _optimal_floor(tgt - dlt, tol)
        # every solution has the angle sum (N - 2) pi + 2 pi k (mirror images: k != 0 possible),
        # so F_ang >= (2 pi - |excess|)^2 / N for k != 0: where the bound of F_ang is below
        # that, a solution at the bound is the best there is
        excess = np.abs((tgt - dlt).sum(1) - (N - 2) * PI)
        self.floor_safe = (excess < PI) & (self.floor < (TWO_PI - excess) ** 2 / N)
        j = np.arange(A)
        self.counts = ((j[None, :] <= j[:, None]) & (j >= extra)[None])[None]   # (1, k, j): j of 0..k

    def record(self, poly, att, psi, iterations, ok, reasons):
        """Attempts att (R,) of polygons poly (R,) ended with angles psi (R, N) (patch order)."""
        good, F, V, gap = _judge(psi, self.s[poly], self.dlt[poly], self.tgt[poly], self.seg[poly], ok)
        self.F[poly, att], self.good[poly, att], self.corners[poly, att], self.gap[poly, att] = F, good, V, gap
        self.psi[poly, att], self.iterations[poly, att] = psi, iterations
        self.done[poly, att] = True
        for k in np.flatnonzero(~good):
            self.reason[poly[k], att[k]] = reasons[k] or _INSIDE_OUT

    def _best(self, poly):
        F = np.where(self.good[poly], self.F[poly], np.inf)
        m = F.min(1)
        near = F <= (m + self.tol.same_minimum * m + 1e-24)[:, None]     # the same minimum
        return m, near

    def settled(self, poly) -> np.ndarray:
        """Which polygons of poly have their answer: where trying the attempts one after another
        (plan order) would have stopped, every attempt up to there being done (mirror images
        aside, which may still run): at a solution within (1 + optimal_slack) of the lower bound
        of F_ang, or once the best minimum so far has been reached twice (extra attempts aside).
        A solution at the bound settles at once, in any order, where the bound is also below
        anything of another angle sum (`floor_safe`)."""
        done, good = self.done[poly] | self.may_run, self.good[poly]
        F = np.where(good, self.F[poly], np.inf)
        best = np.minimum.accumulate(F, 1)                          # (g, k): best of 0..k
        limit = best + self.tol.same_minimum * best + 1e-24         # the same minimum as that
        hits = ((F[:, None, :] <= limit[:, :, None]) & self.counts).sum(-1)   # (g, k): of 0..k
        floor = self.floor[poly]
        stop = np.isfinite(best) & ((best <= floor[:, None]) | (hits >= 2))
        in_order = (stop & np.logical_and.accumulate(done, 1)).any(1)
        return in_order | (self.floor_safe[poly] & (best[:, -1] <= floor))

    def choice(self):
        """`_solve_labelled`'s result: per polygon the attempt with the smallest F_ang among the
        good ones (ties: the first in plan order), else attempt 0."""
        G = len(self.s)
        rows = np.arange(G)
        m, near = self._best(rows)
        ok = np.isfinite(m)
        pick = np.where(ok, near.argmax(1), 0)
        reasons = [None if ok[k] else self.reason.get((k, 0)) for k in range(G)]
        return (self.psi[rows, pick], self.corners[rows, pick], self.gap[rows, pick],
                self.iterations[rows, pick], ok, reasons)


_INSIDE_OUT = "the unfolded outline runs clockwise (inside out)"


def _optimal_floor(est, tol: Tolerances):
    """F_ang below which a solution is optimal (`_solve_labelled`): Gauss-Bonnet makes the angle
    errors of every closed polygon add up to the same excess, so F_ang >= excess^2 / N."""
    N = est.shape[1]
    excess = est.sum(1) - (N - 2) * PI
    return excess * excess / N * (1.0 + tol.optimal_slack) + N * tol.optimal_floor ** 2


def _judge(psi, s, dlt, tgt, seg, ok):
    """A solution counts (good) when the solver converged and its curved outline (chord polygon
    plus the signed segments seg) encloses a positive area. Returns good, F_ang, the corners
    (complex) and the closure gap."""
    with np.errstate(invalid="ignore"):
        V, gap, area = _polygon(psi, s)
        r = psi + dlt - tgt
        return ok & (area + seg.sum(1) > 0), (r * r).sum(1), V, gap


def _fan_attempt_rows(s, dlt, tgt, poly, plan, first):
    """The (attempt, polygon) rows of the plan entries first, first + 1, ... for the polygons
    poly: the problems as `_FanNewton` takes them (sides, deltas, targets, start angles) and,
    per row, its polygon, attempt, gather and mirror flag."""
    A, Gp = len(plan), len(poly)
    rows_poly = np.tile(poly, A)
    rows_att = np.repeat(first + np.arange(A), Gp)
    roll = np.concatenate([r[poly] for r, _, _ in plan])
    mirror = np.repeat(np.array([m for _, m, _ in plan]), Gp)
    s_r, d_r, t_r, gather = _attempt_problems(s, dlt, tgt, rows_poly, roll, mirror)
    start = t_r - d_r
    for k, (_, _, angles) in enumerate(plan):
        if angles is not None:
            rows = slice(k * Gp, (k + 1) * Gp)
            start[rows] = angles[poly[:, None], gather[rows]]
    return (s_r, d_r, t_r, start), (rows_poly, rows_att, gather, mirror)


def _solve_fan_attempts(attempts, poly, plan, first, *, s, dlt, tgt, lead=0, quick=None, **kw):
    """Attempts first, first + 1, ... (plan: (roll (G,), mirror, start angles (G, N) in patch
    order or None for the estimates) each) for the polygons poly, as one `_FanNewton` run over
    every (attempt, polygon) row; a polygon's rows stop once it is settled
    (`_Attempts.settled`). quick (G,) marks polygons expected to settle with the first lead
    attempts: their other attempts join only if they are not settled after one pass."""
    quick = np.zeros(len(s), bool) if quick is None else quick
    later = poly[quick[poly]]
    parts = [_fan_attempt_rows(s, dlt, tgt, poly, plan[:lead], first)] if lead else []
    if len(poly) > len(later):
        parts.append(_fan_attempt_rows(s, dlt, tgt, poly[~quick[poly]], plan[lead:], first + lead))
    problem = [np.concatenate(x) for x in zip(*(part[0] for part in parts))]
    rows = [np.concatenate(x) for x in zip(*(part[1] for part in parts))]   # polygon, attempt,
    newton = _FanNewton(*problem[:3], psi_start=problem[3], **kw)            # gather, mirror
    settled = np.zeros(len(s), bool)
    est = tgt - dlt

    def join(polys):
        """The attempts after the lead ones, for polygons polys; returns their failed starts."""
        problem, more = _fan_attempt_rows(s, dlt, tgt, polys, plan[lead:], first + lead)
        new = newton.extend(*problem[:3], psi_start=problem[3])
        rows[:] = [np.concatenate([x, y]) for x, y in zip(rows, more)]
        return new[newton.status[new] == _NO_START]

    done = np.flatnonzero(newton.status == _NO_START)
    passes = 0
    while True:
        if len(done):
            p = rows[0][done]
            psi = _attempt_angles(newton.psi[:, done].T, rows[2][done], rows[3][done], est[p])
            attempts.record(p, rows[1][done], psi, newton.iterations[done],
                            newton.status[done] == _CONVERGED, newton.reasons(done))
            changed = np.flatnonzero(np.bincount(p, minlength=len(s)))     # np.unique(p)
            settled[changed] = attempts.settled(changed)
            newton.stop(np.flatnonzero(settled[rows[0]]))
        if passes == 1 and len(later):
            later, rest = later[:0], later[~settled[later]]
            if len(rest):
                done = join(rest)
                continue
        if not len(newton.running):
            return
        done = newton.step()
        passes += 1


def _solve_quad_attempt(s, dlt, tgt, poly, roll, mirror, **kw):
    """One labelling (roll (R,)) of the quads poly (R,) by the formulas of 4.1, as given or
    mirrored: psi (R, 4) in patch order, iterations, convergence, reasons."""
    flag = np.full(len(poly), mirror)
    s_r, d_r, t_r, gather = _attempt_problems(s, dlt, tgt, poly, roll, flag)
    _, psi_r, it, ok, rs = solve_quads(s_r[:, 0], s_r[:, 1], s_r[:, 2], s_r[:, 3], d_r, t_r, **kw)
    return _attempt_angles(psi_r, gather, flag, tgt[poly] - dlt[poly]), it, ok, rs, gather


def _solve_labelled(s, dlt, tgt, seg, *, max_iterations, tolerance, tol):
    """Angles psi (G, N) in the patches' own corner order for G polygons with N >= 4, with
    the polygons' corners (G, N) (complex), closure gaps, iterations (G,), convergence (G,) and
    reasons.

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
    Fans begin with an extra attempt: the best labelling whose fan passes through the closed
    polygon nearest to the estimates (`_closed_start`, `_fan_through`), which is usually
    converged from the start.
    All fan attempts of all polygons are solved together, one Newton pass for all of them at a
    time (`_solve_fan_attempts`). A polygon is settled, and its remaining attempts stopped,
    where trying them one after another in plan order would have stopped, every attempt up to
    there being done (`_Attempts.settled`): at a solution within (1 + optimal_slack) of the
    lower bound excess^2 / N of F_ang (Gauss-Bonnet: the errors of every closed polygon of the
    patch add up to the same excess), or once two attempts have reached the same best minimum.
    Two exceptions keep the batch short: fans' mirror images (slow, and rarely the answer) may
    still be running then, and a solution at the bound settles at once where nothing with
    another angle sum can beat it. Where the closed start is at that bound already, its attempt
    runs alone for one pass and the others join only if it has not settled the polygon. A
    solution counts only if its curved outline (chord polygon plus the signed segments seg
    (G, N) between edges and chords) encloses a positive area, i.e. runs counter-clockwise like
    the patch; of those the one with the smallest F_ang among the attempts done is kept (ties:
    the first in plan order). When none converges, the first attempt's result and reason stand.
    """
    G, N = s.shape
    est = tgt - dlt
    kw = dict(max_iterations=max_iterations, tolerance=tolerance, tol=tol)
    everyone = np.arange(G)
    order = _labellings(s, est, tol)
    if N == 4:
        psi, it, ok, rs, gather = _solve_quad_attempt(s, dlt, tgt, everyone, order[:, 0], False, **kw)
        good, F, V, gap = _judge(psi, s, dlt, tgt, seg, ok)
        # retried: quads whose estimated angles the formulas of 4.1 cannot represent, failures
        e0 = est[everyone[:, None], gather]                                  # as labelled
        outside = (e0 <= 0).any(1) | (e0[:, [0, 2, 3]] >= PI).any(1)
        retry = np.flatnonzero((outside | ~good) & ~(good & (F <= _optimal_floor(est, tol))))
        if not len(retry):                          # the usual case: every quad is good
            return psi, V, gap, it, good, rs
    order_m = _labellings(s, np.mod(-est, TWO_PI), tol)
    fans = [item for r in range(N) for item in ((order[:, r], False, None), (order_m[:, r], True, None))]
    if N > 4:
        # first the closed polygon nearest to the estimates, in the first labelling whose fan
        # passes through it; where F_ang is at its bound there already, alone for one pass (it
        # has usually converged by then and settles the polygon)
        closed = _closed_start(s, est, tol)
        roll, fits = _fan_through(s, closed, order, tol)
        fans = [(roll, False, np.where(fits[:, None], closed, est))] + fans
        attempts = _Attempts(s, dlt, tgt, seg, len(fans), tol, extra=1, mirrored=[m for _, m, _ in fans])
        quick = fits & (((closed - est) ** 2).sum(1) <= attempts.floor)   # F_ang at its bound
        _solve_fan_attempts(attempts, everyone, fans, 0, s=s, dlt=dlt, tgt=tgt, lead=1, quick=quick, **kw)
        return attempts.choice()
    attempts = _Attempts(s, dlt, tgt, seg, 2 + len(fans), tol)
    attempts.record(everyone, np.zeros(G, int), psi, it, ok, rs)
    psi, it, ok, rs, _ = _solve_quad_attempt(s, dlt, tgt, retry, order_m[retry, 0], True, **kw)
    attempts.record(retry, np.ones(len(retry), int), psi, it, ok, rs)
    retry = retry[~attempts.settled(retry)]
    if len(retry):
        _solve_fan_attempts(attempts, retry, fans, 2, s=s, dlt=dlt, tgt=tgt, **kw)
    return attempts.choice()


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
    # per patch: id, sides, corners, 3D area; per corner: edge id, direction, target (one pass)
    ids, sides_of, n_of, a3 = (np.array(x) for x in zip(*[(p.id, p.sides, len(p.edges), p.area_3d_mm2) for p in patches]))
    occ_edge = flat.rows(np.concatenate([p.edge_ids for p in patches]))
    occ_rev = np.concatenate([p.edge_reversed for p in patches])
    occ_start = np.zeros(P + 1, int)
    np.cumsum(n_of, out=occ_start[1:])
    M = len(occ_edge)
    targets = np.concatenate([p.corner_targets for p in patches])
    chord_c = flat.chord[occ_edge] @ np.array([1.0, 1j])     # chords as complex numbers
    side = np.abs(chord_c)                                   # chord lengths, kept exactly
    dl = flat.deltas(occ_edge, occ_rev)              # (M, 2) at traversal start / end
    # delta at corner k = start of edge k + end of edge k-1 (same patch)
    prev = np.arange(M) - 1
    prev[occ_start[:-1]] = occ_start[1:] - 1
    corner_delta = dl[:, 0] + dl[prev, 1]
    # signed areas between each edge and its chord (positive outward for a forward edge, eq. 3)
    seg = np.where(occ_rev, -flat.segment_area[occ_edge], flat.segment_area[occ_edge])

    t_solve = time.perf_counter()
    psi_occ = np.full(M, np.nan)
    corner_c = np.full(M, np.nan + 0j)                      # polygon corners, complex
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
            V, gap, _ = _polygon(psi, s)
            it = np.zeros(len(members), int)
            rs = [None if o else "chord lengths violate the triangle inequality" for o in ok]
        else:
            psi, V, gap, it, ok, rs = _solve_labelled(s, dlt, tgt, seg[cols], max_iterations=max_iterations,
                                                      tolerance=tolerance, tol=tol)
        ok = ok & (gap <= tol.closure * s.sum(1))
        iters[members] = it
        conv[members] = ok
        for j in np.flatnonzero(~ok):
            reasons[members[j]] = rs[j] or f"polygon does not close (gap {gap[j]:.3g} mm)"
        psi_occ[cols] = psi
        corner_c[cols] = V
    solve_ms = (time.perf_counter() - t_solve) * 1e3

    placed, pt_start, edge_start = _place_outlines(flat, occ_edge, occ_rev, occ_start, chord_c, corner_c)
    # areas: polygon + signed segments
    nxt = np.arange(1, M + 1)
    nxt[occ_start[1:] - 1] = occ_start[:-1]
    tri = 0.5 * (corner_c.conj() * corner_c[nxt]).imag
    area2d = np.add.reduceat(tri + seg, occ_start[:-1])
    omega = psi_occ + corner_delta
    err_deg = np.degrees(np.abs(omega - targets))

    failures = tuple((patches[k].id, reasons[k]) for k in np.flatnonzero(~conv))
    if failures and on_failure == "raise":
        lines = "; ".join(f"patch {i}: {r}" for i, r in failures[:20])
        more = f" (and {len(failures) - 20} more)" if len(failures) > 20 else ""
        raise GeometryError(f"unfold: {len(failures)} of {P} patches failed: {lines}{more}")
    good_occ = np.repeat(conv, n_of)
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
    return Quads(ids=ids, sides=sides_of,
                 corner_start=occ_start, corners=_as_xy(corner_c), omega=omega, target=targets,
                 angle_error_deg=err_deg, outline=placed, outline_start=pt_start, edge_start=edge_start,
                 area_2d=area2d, area_3d=a3, iterations=iters, converged=conv, reasons=tuple(reasons),
                 e_ang_ave_deg=e_ave, e_ang_max_deg=e_max, e_area_pct=e_area,
                 e_area_abs_pct=e_area_abs, time_ms=(time.perf_counter() - t_start) * 1e3,
                 solve_ms=solve_ms, newton_iterations_ave=it_ave, failures=failures)


def _place_outlines(flat, occ_edge, occ_rev, occ_start, chord_c, corner_c):
    """Curved outlines: every edge occurrence rotated onto its polygon side, without its last
    point (complex arithmetic, one multiply-add per point). Returns the points (K, 2), each
    patch's start in them (P + 1,) and each edge's start relative to its patch (M,)."""
    M = len(occ_edge)
    nxt = np.arange(1, M + 1)
    nxt[occ_start[1:] - 1] = occ_start[:-1]
    chord_t = np.where(occ_rev, -chord_c, chord_c)           # chord in traversal direction
    with np.errstate(invalid="ignore"):                     # NaN corners of failed patches
        turn = (corner_c[nxt] - corner_c) / chord_t
        turn /= np.abs(turn)                                 # |side| = |chord|: a pure rotation
    shift = np.where(occ_rev, chord_c, 0.0)                  # reversed: start at the origin
    start = flat.starts[occ_edge]
    m_all = flat.starts[occ_edge + 1] - start
    m_use = m_all - 1                                        # drop each edge's last point
    offs = np.concatenate([[0], np.cumsum(m_use)])
    # sample index of every outline point, as a running sum of +-1 steps: forward from the
    # first sample, or back from the last; each occurrence jumps to its own first sample
    first = np.where(occ_rev, start + m_all - 1, start)
    way = np.where(occ_rev, -1, 1)
    src = np.repeat(way, m_use)                              # per point, by its edge occurrence
    used = m_use > 0
    first, last = first[used], (first + way * (m_use - 1))[used]
    src[offs[:-1][used]] = first - np.concatenate([[0], last[:-1]])
    placed = flat.points_complex[np.cumsum(src, out=src)]
    placed *= np.repeat(turn, m_use)
    placed += np.repeat(corner_c - shift * turn, m_use)
    pt_start = offs[occ_start]
    edge_start = offs[:-1] - np.repeat(pt_start[:-1], np.diff(occ_start))
    return _as_xy(placed), pt_start, edge_start


def _as_xy(z):
    """(K, 2) float view of complex points z (K,)."""
    return np.ascontiguousarray(z).view(np.float64).reshape(-1, 2)
