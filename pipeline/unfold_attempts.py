"""Triangles, chord polygons and the labelling attempts of the unfolding (paper sections
4.1-4.4): which labellings, mirror images and solvers each polygon with N >= 4 corners is
tried in, and which result is kept (`_solve_labelled`); triangles (N = 3) choose their
orientation the same way (`triangle_oriented`).

Units: side lengths in mm, angles in radians; polygons counter-clockwise (the surface's
normal side faces the viewer, +z), corners as complex numbers inside.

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
"""
from __future__ import annotations

import numpy as np

from .unfold_fans import _CONVERGED, _NO_START, _FanNewton, _closed_start, _fan_through
from .unfold_quads import PI, TOL, TWO_PI, Tolerances, solve_quads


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
