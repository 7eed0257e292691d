"""Four-sided patches of the unfolding (paper section 4.1, eqs. 4-12, appendix A.1), and the
unfolding's numerical settings (`Tolerances`, `TOL`).

Units: side lengths in mm, angles in radians. The quad V0 V1 V2 V3 runs counter-clockwise with
a = |V0V1|, b = |V1V2|, c = |V2V3|, d = |V3V0|; its one free parameter is theta_0, the angle at
V0, and F_ang (eq. 11) is minimised over it.

Four edges (two-sided patches arrive split into 4, section 4.2): Newton on theta_0 with the
analytic derivatives of appendix A.1 from the paper's start (4.1), safeguarded by a bracket
inside the feasible interval of theta_0 (where both triangles of the diagonal V1 V3 exist),
all quads at once; converged when the step is within the tolerance or the next one will be
(quadratic convergence: next <= step^2 / previous step), about two iterations.

This is the lowest module of the unfolding (`pipeline.unfold_fans`, `pipeline.unfold_attempts`
and `pipeline.unfold` build on it, in that order), so the tolerances shared by all of them and
the small helpers `_acos3` / `_acos_c` live here; `pipeline.unfold` re-exports `Tolerances`,
`TOL` and the solvers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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
