"""Patches with N >= 5 edges (paper section 4.3, eqs. 13-23): the fan of triangles and its
batched Newton solver (`_FanNewton`, `solve_fans`).

Units: side lengths in mm, angles in radians; polygons counter-clockwise, s_k = |V_k V_(k+1)|.

N >= 5: N - 3 unknowns, triangles fanned from V_(N-1), Newton with the exact Hessian
(forward-mode derivatives through the fan), a saddle-free modification and a backtracking line
search (`_FanNewton`), every patch and labelling with the same N at once. Concave vertices
follow eqs. 18-21: with the angle alpha at V_(i+1) taken as the branch of
pi - arg(V_(N-1) - V_(i+1)) continuous in theta_i, theta_i < 0 gives alpha = 2 pi - acos(.)
and theta_i > pi gives alpha = -acos(.), and beta = pi - theta - alpha in every case. The
first start is the closed polygon nearest to the estimated angles (`_closed_start`, a
labelling-free Gauss-Newton iteration on the closure conditions), at which Newton has usually
converged already; the paper's start (as in 4.1) begins every other labelling.

Layout: inside the N >= 5 code the row index (patch or attempt) is the LAST axis, so that a
per-row coefficient multiplies a gradient (n, R) or Hessian (n, n, R) without broadcasting
axes (about twice as fast as (R, n, n) at the sizes met here). The public functions take and
return the (P, ...) layout.
"""
from __future__ import annotations

import numpy as np

from .unfold_quads import PI, TOL, TWO_PI, Tolerances, _acos3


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
        # rows without halvings try their full step, the others K halvings at once
        one, many = run[h == 0], run[h > 0]
        owner = np.concatenate([one, np.repeat(many, K)])
        j = np.concatenate([np.zeros(len(one), int), np.tile(np.arange(K), len(many))])
        t = 0.5 ** (self.halvings[owner] + j)
        theta = self.theta[:, owner] + t * self.direction[:, owner]
        F, g, H, psi, gpsi, feasible = _fan_eval(theta, self.s[:, owner], self.d[:, owner])
        F0 = self.F[owner]
        ok = feasible & (F <= F0 + tol.armijo * t * self.slope[owner] + tol.roundoff * F0 + 1e-300)
        ok &= self.halvings[owner] + j < tol.line_search_steps
        ok_many = ok[len(one):].reshape(len(many), K)
        passed = np.concatenate([ok[:len(one)], ok_many.any(1)])
        trial = np.concatenate([np.arange(len(one)), len(one) + K * np.arange(len(many)) + ok_many.argmax(1)])
        tried = np.concatenate([one, many])
        rows, trial = tried[passed], trial[passed]
        t = t[trial]
        self.theta[:, rows], self.F[rows], self.g[:, rows], self.H[:, :, rows] = (
            theta[:, trial], F[trial], g[:, trial], H[:, :, trial])
        self.psi[:, rows], self.gpsi[:, :, rows] = psi[:, trial], gpsi[:, :, trial]
        moved = t * self.size[rows]
        finished = self._stepped(rows, moved, np.where(t == 1.0, moved, 0.0))
        if len(rows) == len(tried):
            return finished
        failed = tried[~passed]
        self.halvings[failed] += np.where(self.halvings[failed] == 0, 1, K)
        return np.concatenate([finished, self._stuck(failed[self.halvings[failed] >= tol.line_search_steps])])

    def _full_steps(self, running, run):
        """`_line_search` where every running row tries its full step: every row is evaluated
        (the values do not depend on the other rows; cheaper than gathering the running ones)
        and the running rows that pass take their trial point."""
        tol = self.tol
        theta = self.theta + self.direction
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):   # rows not running
            F, g, H, psi, gpsi, feasible = _fan_eval(theta, self.s, self.d)
            F0 = self.F
            ok = feasible & (F <= F0 + tol.armijo * self.slope + tol.roundoff * F0 + 1e-300)
        ok &= running
        if ok.all():
            rows = run
            self.theta, self.F, self.g, self.H, self.psi, self.gpsi = theta, F, g, H, psi, gpsi
        else:
            rows = np.flatnonzero(ok)
            self.theta[:, rows] = theta[:, rows]
            self.F[rows], self.g[:, rows], self.H[:, :, rows] = F[rows], g[:, rows], H[:, :, rows]
            self.psi[:, rows], self.gpsi[:, :, rows] = psi[:, rows], gpsi[:, :, rows]
        moved = self.size[rows]
        finished = self._stepped(rows, moved, moved)
        if len(rows) == len(run):
            return finished
        failed = run[~ok[run]]
        self.halvings[failed] = 1                           # halvings were 0
        return np.concatenate([finished, self._stuck(failed if tol.line_search_steps <= 1 else failed[:0])])

    def _stepped(self, rows, moved, last_step):
        """Book a taken step of length `moved` for rows; returns those that finished."""
        self.iterations[rows] += 1
        self.last_step[rows] = last_step
        done = moved <= self.tolerance                      # a short step after halvings
        out = ~done & (self.iterations[rows] >= self.max_iterations)
        self.status[rows[done]] = _CONVERGED
        self.status[rows[out]] = _MAX_ITER
        self.new_direction[rows[~(done | out)]] = True
        return rows[done | out]

    def _stuck(self, rows):
        """Rows whose line search ran out of halvings."""
        self.iterations[rows] += 1
        self.status[rows] = _STUCK
        return rows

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
