"""Lines of curvature: vectorised tracing (paper 3.1, eq. 2) and evenly spaced seeding (3.3).

Units: model space in mm; (u, v) in the surface's own parameters; arc length s along a line is
its 3D length in mm (the ODE's right-hand side is unit in the metric). Seeding works in unit
coordinates of the domain (`Domain.to_unit`): [0, 1]^2, optionally warped (`spacing_warps`).

Tracing
-------
A line of curvature solves d(u, v)/ds = e(u, v), e the principal direction of its family,
normalised in the metric and sign-aligned with the line's current 3D tangent. Many fronts are
advanced together by one Dormand-Prince 5(4) integrator with a step size per front (the local
error is measured in mm through the Jacobian). A seed gives two fronts (forward, backward) that
share their step size (lock step), so that eq. 2's three distances compare points at equal arc
lengths. A front ends

- on the domain boundary: the crossing step is re-solved (its length by Newton), and the end
  point is put exactly on the boundary ("boundary");
- near an umbilic (closer than `umbilic_radius`, or umbilicity below `umbilicity_stop`): the
  umbilic is recorded in the net ("umbilic");
- when the two fronts of a seed meet (eq. 2): the last three tip distances d_-1, d_0, d_1 are
  all below the prescribed distance and d_0 is the smallest. Both fronts go back to d_0 and are
  stepped by half their along-curve offset (Newton), and the remaining gap is distributed with
  linear weights in parameter space (figure 5), so the line is exactly closed ("closed").

Periodic parameters are never wrapped during integration (the state is continuous); surfaces
with an atlas (`Ellipsoid.charts()`) switch a front to the chart of best `chart_quality` when
its own falls below `chart_switch`, converting state and direction, so poles that are not
umbilics never stop a line. On spline surfaces steps end at knot lines (where the direction
field is only C1). Output polylines are sampled from a quintic Hermite interpolant of the steps
(no segment longer than `sample_step` or turning more than `sample_turn`), evaluated on the
surface, and given in the main chart with periodic parameters wrapped into the domain (see
`pipeline.net.Line`).

Seeding (section 3.3): see `build_net`; it works in unit coordinates of the domain, or in
coordinates warped so that equal steps hold equal area or curvature (`NetConfig.spacing`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from .errors import GeometryError
from .geometry.surface import Derivatives, Surface
from .net import FAMILIES, Line, Net

# ---------------------------------------------------------------- tolerances, in one place


@dataclass(frozen=True)
class TraceTolerances:
    """Tracing tolerances; lengths are fractions of the bounding-box diagonal."""
    max_step: float = 0.04          # longest Runge-Kutta step
    first_step: float = 0.004       # first trial step of a front
    min_step: float = 1e-10         # a front whose step falls below this has stalled
    sample_step: float = 0.004      # longest segment of an output polyline
    step_turn: float = 0.17         # rad: a step may turn the 3D tangent by at most this much
    sample_turn: float = 0.035      # rad: ... and an output segment by at most this much
    umbilic_radius: float = 1e-4    # a front stops this close to a known umbilic
    seed_umbilic_radius: float = 1e-3  # a seed this close to an umbilic is refused
    umbilicity_stop: float = 1e-6   # ... or where (k1 - k2)^2 / (k1^2 + k2^2) falls below this
    chart_switch: float = 0.5       # atlas: leave a chart whose quality falls below this
    close_steps: float = 3.5        # eq. 2: prescribed distance = this * largest of the last 3 steps
    close_gap: float = 2e-3         # ... plus this (the transversal gap a nearly closed loop may have)
    max_length: float = 40.0        # a front longer than this has run away
    max_iterations: int = 200_000
    safety: float = 0.9             # step size controller


TOL = TraceTolerances()

END_NAMES = ("active", "boundary", "umbilic", "closed", "stalled", "length", "steps")
_ACTIVE, _BOUNDARY, _UMBILIC, _CLOSED, _STALLED, _LENGTH, _STEPS = range(7)

# Dormand-Prince 5(4) (stage nodes 0, 1/5, 3/10, 4/5, 8/9, 1, 1): matrix a whose last row is the
# 5th-order weights (first same as last), 4th-order weights, and their difference for the error
_A = np.zeros((7, 7))
_A[1, :1] = [1 / 5]
_A[2, :2] = [3 / 40, 9 / 40]
_A[3, :3] = [44 / 45, -56 / 15, 32 / 9]
_A[4, :4] = [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729]
_A[5, :5] = [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]
_A[6, :6] = [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]
_B4 = np.array([5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])
_E = np.concatenate([_A[6, :6], [0.0]]) - _B4


# ---------------------------------------------------------------- atlas and direction field

class _Field(NamedTuple):
    """Principal direction field at n points: d (n, 2) metric-unit, t (n, 3) = r_u du + r_v dv,
    r, r_u, r_v (n, 3), um (n,) umbilicity, k (n,) the family's curvature (1/mm)."""
    d: np.ndarray
    t: np.ndarray
    r: np.ndarray
    ru: np.ndarray
    rv: np.ndarray
    um: np.ndarray
    k: np.ndarray


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


class Atlas:
    """The surface (chart 0) and, for surfaces with `charts()`, the charts whose poles differ."""

    def __init__(self, surface: Surface):
        self.surface = surface
        self.charts: list[Surface] = [surface]
        if hasattr(surface, "charts"):
            own = getattr(surface, "pole_axis", None)
            self.charts += [c for c in surface.charts() if getattr(c, "pole_axis", None) != own]
        self.multi = len(self.charts) > 1

    def evaluate(self, chart: np.ndarray, y: np.ndarray, order: int = 2) -> Derivatives:
        """Derivatives at (n, 2) parameters y, each row in its own chart (n,) int."""
        if not self.multi or not chart.any():
            return self.charts[0].evaluate(y[:, 0], y[:, 1], order)
        if chart.all() and len(self.charts) == 2:
            return self.charts[1].evaluate(y[:, 0], y[:, 1], order)
        fields = ("r", "r_u", "r_v") + (("r_uu", "r_uv", "r_vv") if order >= 2 else ())
        out = {f: np.empty((len(y), 3)) for f in fields}
        for c in np.unique(chart):
            m = chart == c
            der = self.charts[c].evaluate(y[m, 0], y[m, 1], order)
            for f in fields:
                out[f][m] = getattr(der, f)
        return Derivatives(**out)

    def points(self, chart: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.evaluate(chart, y, order=1).r

    def quality(self, chart: np.ndarray, y: np.ndarray) -> np.ndarray:
        """chart_quality of every row in its chart (1 where the surface has no atlas)."""
        if not self.multi:
            return np.ones(len(y))
        q = np.empty(len(y))
        for c in np.unique(chart):
            m = chart == c
            q[m] = self.charts[c].chart_quality(y[m, 0], y[m, 1])
        return q

    def best_chart(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(chart (n,), y (n, 2)) of the chart with the best quality at each point."""
        best_q = np.full(len(xyz), -1.0)
        chart = np.zeros(len(xyz), dtype=int)
        y = np.zeros((len(xyz), 2))
        for c, ch in enumerate(self.charts):
            u, v = ch.inverse(xyz)
            q = ch.chart_quality(u, v)
            better = q > best_q + 1e-12
            best_q = np.where(better, q, best_q)
            chart[better] = c
            y[better] = np.stack([u, v], -1)[better]
        return chart, y

    def to_chart(self, c: int, xyz: np.ndarray) -> np.ndarray:
        u, v = self.charts[c].inverse(xyz)
        return np.stack([u, v], -1)

    def main_uv(self, chart: np.ndarray, y: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """(n, 2) parameters in chart 0, periodic ones wrapped into the domain."""
        uv = y.copy()
        if self.multi and chart.any():
            m = chart != 0
            uv[m] = self.to_chart(0, xyz[m])
        u, v = self.surface.wrap(uv[:, 0], uv[:, 1])
        return np.stack([u, v], -1)

    def wrap_delta(self, c: int, dy: np.ndarray) -> np.ndarray:
        """Parameter differences with periodic components brought into (-period/2, period/2]."""
        ch = self.charts[c]
        out = dy.copy()
        for k, (per, size) in enumerate(zip(ch.periodic, (ch.domain.width, ch.domain.height))):
            if per:
                out[..., k] = out[..., k] - size * np.round(out[..., k] / size)
        return out


def field(atlas: Atlas, chart: np.ndarray, y: np.ndarray, sgn: np.ndarray,
          ref: np.ndarray | None) -> _Field:
    """Principal direction of family sgn (+1: k1, -1: k2) at (n, 2) parameters y.

    Solves (L - kE) du + (M - kF) dv = 0 with the better conditioned of its two rows
    ((-(M - kF), L - kE) or (N - kG, -(M - kF)), whichever is longer in the metric), normalises
    it in the metric and flips it where its 3D tangent points against `ref` (n, 3).
    k = H +- hypot((a - d)/2, b) from the shape operator in the frame (r_u/|r_u|, n x r_u/|r_u|),
    the same formula as `diffgeo.principal_curvatures` (same signs: normal r_u x r_v).
    """
    der = atlas.evaluate(chart, y, order=2)
    ru, rv = der.r_u, der.r_v
    E, F, G = _dot3(ru, ru), _dot3(ru, rv), _dot3(rv, rv)
    cx = ru[:, 1] * rv[:, 2] - ru[:, 2] * rv[:, 1]
    cy = ru[:, 2] * rv[:, 0] - ru[:, 0] * rv[:, 2]
    cz = ru[:, 0] * rv[:, 1] - ru[:, 1] * rv[:, 0]
    W = np.sqrt(cx * cx + cy * cy + cz * cz)
    with np.errstate(invalid="ignore", divide="ignore"):
        iw = 1.0 / W

        def second(x):
            return (x[:, 0] * cx + x[:, 1] * cy + x[:, 2] * cz) * iw

        L, M, N = second(der.r_uu), second(der.r_uv), second(der.r_vv)
        a = L / E
        b = (M * E - L * F) / (E * W)
        dd = (L * F * F - 2.0 * M * E * F + N * E * E) / (E * W * W)
        hm = 0.5 * (a + dd)
        rad = np.hypot(0.5 * (a - dd), b)
        k = hm + sgn * rad
        um = 2.0 * rad * rad / (hm * hm + rad * rad + 1e-300)
        p, q, s = L - k * E, M - k * F, N - k * G
        na = E * q * q - 2.0 * F * q * p + G * p * p
        nb = E * s * s - 2.0 * F * s * q + G * q * q
        use_b = nb > na
        du = np.where(use_b, s, -q)
        dv = np.where(use_b, -q, p)
        inv = 1.0 / np.sqrt(np.where(use_b, nb, na))
    du, dv = du * inv, dv * inv
    t = ru * du[:, None] + rv * dv[:, None]
    if ref is None:  # deterministic sign: non-negative component along r_u
        flip = (E * du + F * dv) < 0
    else:
        flip = _dot3(t, ref) < 0
    sign = np.where(flip, -1.0, 1.0)
    du, dv = du * sign, dv * sign
    t *= sign[:, None]
    return _Field(np.stack([du, dv], -1), t, der.r, ru, rv, um, k)


def family_labels(surface: Surface, n: int = 48) -> dict[str, int]:
    """{"max": s, "min": -s} with s = +1 (k1) or -1 (k2): section 3.1's labelling.

    The family whose |k| summed over an n x n uniform parameter grid is larger is "max" (the
    paper ignores the signs, which depend on the normal's orientation).
    """
    from .geometry.diffgeo import principal_curvatures
    uu, vv = surface.grid(n, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        k1, k2 = principal_curvatures(surface.evaluate(uu.ravel(), vv.ravel(), order=2))
    s1, s2 = np.nansum(np.abs(k1)), np.nansum(np.abs(k2))
    return {"max": 1, "min": -1} if s1 >= s2 else {"max": -1, "min": 1}


# ---------------------------------------------------------------- the integrator

@dataclass
class _Front:
    """Per-front state arrays (size n_fronts); `prev_*` hold the state before the last step."""
    y: np.ndarray
    d: np.ndarray
    t: np.ndarray
    s: np.ndarray
    h: np.ndarray
    chart: np.ndarray
    sgn: np.ndarray
    end: np.ndarray
    count: np.ndarray
    prev_y: np.ndarray
    prev_d: np.ndarray
    prev_t: np.ndarray
    prev_s: np.ndarray
    prev_chart: np.ndarray
    h_used: np.ndarray
    knot: np.ndarray          # the last step ended just past a knot line
    r: np.ndarray             # (n, 3) surface point of y
    prev_r: np.ndarray


class Tracer:
    """Traces lines of curvature on one surface; keeps its atlas, labels and umbilics.

    `tolerance`: local error per Runge-Kutta step as a fraction of the bbox diagonal.
    `umbilics`: (k, 2) known umbilics in the surface's (u, v), or None to search them
    (`diffgeo.find_umbilics`).
    """

    def __init__(self, surface: Surface, *, tolerance: float = 1e-9, umbilics=None,
                 labels: dict[str, int] | None = None, tol: TraceTolerances = TOL):
        from .geometry.diffgeo import find_umbilics
        self.surface = surface
        self.atlas = Atlas(surface)
        self.tol = tol
        self.diag = surface.bbox_diagonal()
        self.atol = float(tolerance) * self.diag
        self.labels = labels if labels is not None else family_labels(surface)
        if umbilics is None:
            umbilics = find_umbilics(surface)
        uv = np.asarray(umbilics, dtype=float).reshape(-1, 2)
        self.umbilics_uv = uv
        self.umbilics_xyz = surface.points(uv[:, 0], uv[:, 1]) if len(uv) else np.empty((0, 3))
        self._records: list[tuple] = []
        self.stats = {"iterations": 0, "accepted": 0, "rejected": 0}
        self.knots = None if self.atlas.multi else self._knot_lines()

    # -- validation
    def check_seeds(self, seeds: np.ndarray, sgn: np.ndarray, names: Sequence[str]) -> np.ndarray:
        """Indices of bad seeds and why: raise GeometryError naming the first bad one."""
        bad = self.seed_problems(seeds, sgn)
        for i, why in bad.items():
            u, v = seeds[i]
            raise GeometryError(f"seed (u, v) = ({u:.6g}, {v:.6g}) of the {names[i]} family: {why}")
        return seeds

    def seed_problems(self, seeds: np.ndarray, sgn: np.ndarray) -> dict[int, str]:
        """{index: reason} for seeds outside the domain, on or next to an umbilic, or singular."""
        problems: dict[int, str] = {}
        d = self.surface.domain
        finite = np.all(np.isfinite(seeds), axis=1)
        inside = finite.copy()
        inside[finite] = self.surface.contains(seeds[finite, 0], seeds[finite, 1],
                                               tol=1e-12 * max(d.width, d.height))
        if self.atlas.multi:  # the poles are inside; the latitude range still bounds v
            inside[finite] &= (seeds[finite, 1] >= d.v0 - 1e-12) & (seeds[finite, 1] <= d.v1 + 1e-12)
        for i in np.flatnonzero(~inside):
            problems[int(i)] = (f"outside the domain u in [{d.u0:.6g}, {d.u1:.6g}], "
                                f"v in [{d.v0:.6g}, {d.v1:.6g}]")
        ok = np.flatnonzero(inside)
        if len(ok):
            xyz = self.surface.points(seeds[ok, 0], seeds[ok, 1])
            chart, y = self.atlas.best_chart(xyz) if self.atlas.multi else (np.zeros(len(ok), int), seeds[ok])
            f = field(self.atlas, chart, y, sgn[ok], None)
            near = self._near_umbilic(xyz, self.tol.seed_umbilic_radius)
            for j, i in enumerate(ok):
                if near[j]:
                    problems[int(i)] = "lies on an umbilic (no principal direction there)"
                elif not (f.um[j] >= self.tol.umbilicity_stop) or not np.all(np.isfinite(f.d[j])):
                    problems[int(i)] = (f"lies on an umbilic or singular point (umbilicity "
                                        f"{f.um[j]:.3g}, no principal direction there)")
        return dict(sorted(problems.items()))

    def umbilics_of(self, lines: Sequence[Line]) -> tuple[np.ndarray, np.ndarray]:
        """(uv (k, 2), xyz (k, 3)): the known umbilics plus the ends of `lines` that stopped on
        low umbilicity away from them (each recorded once)."""
        uv, xyz = [self.umbilics_uv], [self.umbilics_xyz]
        merge = self.tol.seed_umbilic_radius * self.diag
        for ln in lines:
            for k, end in ((0, ln.ends[0]), (-1, ln.ends[1])):
                if end != "umbilic":
                    continue
                p = ln.xyz[k]
                known = np.concatenate(xyz)
                if len(known) and np.min(np.linalg.norm(known - p, axis=1)) < merge:
                    continue
                uv.append(ln.uv[k][None])
                xyz.append(p[None])
        return np.concatenate(uv), np.concatenate(xyz)

    def _near_umbilic(self, xyz: np.ndarray, radius: float | None = None) -> np.ndarray:
        """(n,) True where points lie within radius (fraction of the diagonal) of a known umbilic."""
        if not len(self.umbilics_xyz):
            return np.zeros(len(xyz), bool)
        dist = np.linalg.norm(xyz[:, None, :] - self.umbilics_xyz[None, :, :], axis=2).min(axis=1)
        return dist < (self.tol.umbilic_radius if radius is None else radius) * self.diag

    def _knot_lines(self):
        """Interior knots (u, v) of a spline surface, where its second derivatives have kinks."""
        out = []
        for name, lo, hi in (("knots_u", self.surface.domain.u0, self.surface.domain.u1),
                             ("knots_v", self.surface.domain.v0, self.surface.domain.v1)):
            k = getattr(self.surface, name, None)
            if k is None:
                return None
            k = np.unique(np.asarray(k, dtype=float))
            out.append(k[(k > lo) & (k < hi)])
        return out

    def _to_knots(self, y: np.ndarray, d: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Shorten steps that would straddle a knot line so they end just past it; (h, clipped).

        The principal directions of a C2 spline are only C1 across its knot lines; a step that
        straddles one loses the method's order and is rejected again and again. The crossing is
        predicted from the current slope; a knot closer than 5% of the step counts as passed.
        """
        sigma = np.full(len(y), np.inf)
        for c in (0, 1):
            kn = self.knots[c]
            if len(kn) == 0:
                continue
            dc = d[:, c]
            reach = y[:, c] + 0.05 * h * dc
            up = np.searchsorted(kn, reach, side="right")
            down = np.searchsorted(kn, reach, side="left") - 1
            nxt = np.where(dc > 0, kn[np.minimum(up, len(kn) - 1)], kn[np.maximum(down, 0)])
            valid = np.where(dc > 0, up < len(kn), down >= 0) & (np.abs(dc) > 1e-300)
            with np.errstate(divide="ignore", invalid="ignore"):
                sc = np.where(valid, (nxt - y[:, c]) / dc, np.inf)
            sigma = np.minimum(sigma, np.where(sc > 0, sc, np.inf))
        clip = sigma < h
        return np.where(clip, sigma * (1.0 + 1e-6) + 1e-9 * self.diag, h), clip

    # -- one Runge-Kutta step for a subset of fronts
    def _step(self, chart, y0, d0, t0, sgn, h):
        """DP5(4) step of length h (n,) (may be negative) from y0 with slope d0, signs from t0.

        Returns (y1, field at y1, error estimate in mm (n,), finite (n,) bool).
        """
        n = len(y0)
        K = np.empty((7, n, 2))
        K[0] = d0
        hh = h[:, None]
        f = None
        yi = y0
        for i in range(1, 7):
            yi = y0 + hh * np.tensordot(_A[i, :i], K[:i], axes=1)
            f = field(self.atlas, chart, yi, sgn, t0)
            K[i] = f.d
        err = hh * np.tensordot(_E, K, axes=1)
        err3 = np.linalg.norm(f.ru * err[:, :1] + f.rv * err[:, 1:], axis=1)
        ok = np.isfinite(err3) & np.all(np.isfinite(K), axis=(0, 2))
        return yi, f, np.where(ok, err3, np.inf), ok

    # -- recording
    def _record(self, fr: _Front, idx: np.ndarray) -> None:
        if len(idx) == 0:
            return
        self._records.append((idx.copy(), fr.count[idx].copy(), fr.s[idx].copy(), fr.y[idx].copy(),
                              fr.d[idx].copy(), fr.chart[idx].copy(), fr.t[idx].copy(),
                              fr.knot[idx].copy()))
        fr.count[idx] += 1

    # -- tracing
    def trace(self, seeds_uv, families, *, check: bool = True) -> list[Line]:
        """Trace every seed both ways; one `Line` per seed, in the order of the seeds.

        seeds_uv (n, 2) in the surface's (u, v); families: "max"/"min", one or one per seed.
        """
        seeds = np.atleast_2d(np.asarray(seeds_uv, dtype=float)).reshape(-1, 2)
        n = len(seeds)
        if isinstance(families, str):
            families = [families] * n
        families = list(families)
        if len(families) != n:
            raise ValueError(f"got {n} seeds but {len(families)} families")
        for fam in families:
            if fam not in FAMILIES:
                raise ValueError(f"family must be one of {list(FAMILIES)}, got {fam!r}")
        if n == 0:
            return []
        sgn_seed = np.array([self.labels[f] for f in families], dtype=float)
        if check:
            self.check_seeds(seeds, sgn_seed, families)
        return self._trace(seeds, sgn_seed, families)

    def _trace(self, seeds: np.ndarray, sgn_seed: np.ndarray, families: list[str]) -> list[Line]:
        tol = self.tol
        n = len(seeds)
        nf = 2 * n
        atlas = self.atlas
        # initial state: seeds in the best chart, forward = deterministic sign, backward = opposite
        xyz0 = self.surface.points(seeds[:, 0], seeds[:, 1])
        if atlas.multi:
            chart0, y0 = atlas.best_chart(xyz0)
        else:
            chart0, y0 = np.zeros(n, dtype=int), seeds.copy()
        f0 = field(atlas, chart0, y0, sgn_seed, None)
        rep = np.repeat(np.arange(n), 2)
        back = np.tile([1.0, -1.0], n)
        y = y0[rep].copy()
        d = f0.d[rep] * back[:, None]
        t = f0.t[rep] * back[:, None]
        chart = chart0[rep].copy()
        fr = _Front(y=y, d=d, t=t, s=np.zeros(nf), h=np.full(nf, tol.first_step * self.diag),
                    chart=chart, sgn=sgn_seed[rep].copy(), end=np.zeros(nf, dtype=int),
                    count=np.zeros(nf, dtype=int), prev_y=y.copy(), prev_d=d.copy(),
                    prev_t=t.copy(), prev_s=np.zeros(nf), prev_chart=chart.copy(),
                    h_used=np.zeros(nf), knot=np.zeros(nf, bool), r=xyz0[rep].copy(),
                    prev_r=xyz0[rep].copy())
        partner = np.arange(nf) ^ 1
        self._records = []
        self._record(fr, np.arange(nf))
        dhist = np.full((n, 3), np.nan)     # eq. 2: tip distances of the last three lock steps
        hhist = np.zeros((n, 3))
        closing: dict[int, tuple] = {}
        h_max = tol.max_step * self.diag
        h_min = tol.min_step * self.diag
        max_len = tol.max_length * self.diag
        has_boundary = (not atlas.multi) and not all(self.surface.periodic)
        it = 0
        while True:
            active = fr.end == _ACTIVE
            idx = np.flatnonzero(active)
            if len(idx) == 0:
                break
            it += 1
            if it > tol.max_iterations:
                fr.end[idx] = _STEPS
                break
            h = fr.h[idx]
            if self.knots is not None:
                h, clipped = self._to_knots(fr.y[idx], fr.d[idx], h)
            else:
                clipped = np.zeros(len(idx), bool)
            y1, f1, err, ok = self._step(fr.chart[idx], fr.y[idx], fr.d[idx], fr.t[idx], fr.sgn[idx], h)
            with np.errstate(divide="ignore", invalid="ignore"):
                fac = tol.safety * (self.atol / err) ** 0.2
            fac = np.where(err > 0, fac, 5.0)
            acc = ok & (err <= self.atol)
            fac = np.where(acc, np.clip(fac, 0.2, 5.0), np.clip(fac, 0.1, 0.9))
            fac = np.where(ok, fac, 0.25)
            h_new = np.minimum(np.abs(h) * fac, h_max)
            # lock step: the two fronts of a seed accept together and share the smaller step
            acc_f = np.zeros(nf, bool)
            acc_f[idx] = acc
            hn_f = np.zeros(nf)
            hn_f[idx] = h_new
            paired = active & active[partner]
            acc_l = acc_f.copy()
            acc_l[paired] = acc_f[paired] & acc_f[partner[paired]]
            hn_f[paired] = np.minimum(hn_f[paired], hn_f[partner[paired]])
            acc = acc_l[idx]
            self.stats["iterations"] += 1
            self.stats["accepted"] += int(acc.sum())
            self.stats["rejected"] += int((~acc).sum())
            fr.h[idx] = hn_f[idx]
            stalled = idx[~acc & (hn_f[idx] < h_min)]
            if len(stalled):
                fr.end[stalled] = _STALLED
            a_idx = idx[acc]
            if len(a_idx) == 0:
                continue
            sel = acc
            fr.prev_y[a_idx] = fr.y[a_idx]
            fr.prev_d[a_idx] = fr.d[a_idx]
            fr.prev_t[a_idx] = fr.t[a_idx]
            fr.prev_s[a_idx] = fr.s[a_idx]
            fr.prev_chart[a_idx] = fr.chart[a_idx]
            fr.prev_r[a_idx] = fr.r[a_idx]
            fr.r[a_idx] = f1.r[sel]
            fr.h_used[a_idx] = h[sel]
            fr.knot[a_idx] = clipped[sel]
            fr.y[a_idx] = y1[sel]
            fr.d[a_idx] = f1.d[sel]
            fr.t[a_idx] = f1.t[sel]
            fr.s[a_idx] = fr.s[a_idx] + h[sel]
            r1 = f1.r[sel]
            um1 = f1.um[sel]
            # the next step may turn the tangent by at most step_turn (Hermite output stays exact)
            turn = np.arccos(np.clip(_dot3(fr.t[a_idx], fr.prev_t[a_idx]), -1.0, 1.0))
            with np.errstate(divide="ignore", invalid="ignore"):
                cap = np.where(turn > 1e-12, tol.step_turn * np.abs(h[sel]) / turn, np.inf)
            fr.h[a_idx] = np.minimum(fr.h[a_idx], cap)
            # 1. boundary: the step left the domain -> locate the crossing exactly
            if has_boundary:
                out = ~self.surface.contains(fr.y[a_idx, 0], fr.y[a_idx, 1])
                if out.any():
                    self._locate_boundary(fr, a_idx[out])
                    fr.end[a_idx[out]] = _BOUNDARY
            live = fr.end[a_idx] == _ACTIVE
            # 2. umbilics
            near = self._near_umbilic(r1) | ~(um1 >= tol.umbilicity_stop)
            hit = live & near
            if hit.any():
                fr.end[a_idx[hit]] = _UMBILIC
            # 3. loops closing (eq. 2) for pairs that both stepped
            fwd = a_idx[(a_idx % 2 == 0) & (fr.end[a_idx] == _ACTIVE)]
            fwd = fwd[(fr.end[fwd + 1] == _ACTIVE) & acc_l[fwd + 1]]
            if len(fwd):
                self._check_closing(fr, fwd, dhist, hhist, closing)
            # 4. record the accepted points of every front that stepped
            self._record(fr, a_idx)
            # 5. chart switch for those still active
            if atlas.multi:
                still = a_idx[fr.end[a_idx] == _ACTIVE]
                if len(still):
                    self._switch_charts(fr, still)
            # 6. run-away guard
            long_ = a_idx[(fr.end[a_idx] == _ACTIVE) & (fr.s[a_idx] > max_len)]
            fr.end[long_] = _LENGTH
        return self._assemble(fr, seeds, families, closing)

    # -- boundary
    def _locate_boundary(self, fr: _Front, ids: np.ndarray) -> None:
        """Re-solve the last step of fronts `ids` so that it ends exactly on the domain boundary.

        The step length sigma to the first bound crossed is estimated on the cubic Hermite of the
        step (no evaluations), refined by one Newton correction on a real RK step from the step's
        start, and the end point's crossed coordinate is then set to the bound exactly.
        """
        dom = self.surface.domain
        lo = np.array([dom.u0, dom.v0])
        hi = np.array([dom.u1, dom.v1])
        y0, d0, t0 = fr.prev_y[ids], fr.prev_d[ids], fr.prev_t[ids]
        ch, sg = fr.prev_chart[ids], fr.sgn[ids]
        y1, d1 = fr.y[ids], fr.d[ids]
        h = fr.h_used[ids]
        n = len(ids)
        best = np.full(n, np.inf)
        coord = np.zeros(n, dtype=int)
        bound = np.zeros(n)
        for c in (0, 1):
            if self.surface.periodic[c]:
                continue
            b = np.where(y1[:, c] < lo[c], lo[c], np.where(y1[:, c] > hi[c], hi[c], np.nan))
            m = np.isfinite(b)
            if not m.any():
                continue
            th = _hermite_root(y0[m, c], d0[m, c] * h[m], y1[m, c], d1[m, c] * h[m], b[m])
            sig = th * h[m]
            better = sig < best[m]
            mi = np.flatnonzero(m)[better]
            best[mi], coord[mi], bound[mi] = sig[better], c, b[m][better]
        best = np.where(np.isfinite(best), best, h)
        rows = np.arange(n)
        for _ in range(2):
            yy, ff, _, _ = self._step(ch, y0, d0, t0, sg, best)
            slope = ff.d[rows, coord]
            g = yy[rows, coord] - bound
            with np.errstate(divide="ignore", invalid="ignore"):
                corr = np.where(np.abs(slope) > 1e-300, g / slope, 0.0)
            if np.all(np.abs(corr) <= 1e-12 * self.diag):
                break
            best = np.clip(best - corr, 0.0, h)
        yy[rows, coord] = bound
        fr.y[ids] = np.clip(yy, lo, hi)
        fr.d[ids] = ff.d
        fr.t[ids] = ff.t
        fr.r[ids] = ff.r
        fr.s[ids] = fr.prev_s[ids] + best

    # -- loops
    def _check_closing(self, fr: _Front, fwd: np.ndarray, dhist, hhist, closing) -> None:
        """Eq. 2 on the pairs (fwd, fwd + 1) that both took a lock step; close those that meet."""
        bwd = fwd + 1
        pair = fwd // 2
        pf, pb = fr.r[fwd], fr.r[bwd]
        dist = np.linalg.norm(pf - pb, axis=1)
        dhist[pair, :2] = dhist[pair, 1:]
        dhist[pair, 2] = dist
        hhist[pair, :2] = hhist[pair, 1:]
        hhist[pair, 2] = fr.h_used[fwd]
        dh = dhist[pair]
        eps = self.tol.close_steps * hhist[pair].max(axis=1) + self.tol.close_gap * self.diag
        with np.errstate(invalid="ignore"):
            meet = (np.all(dh < eps[:, None], axis=1) & (dh[:, 1] <= dh[:, 0]) & (dh[:, 1] <= dh[:, 2])
                    & (_dot3(fr.t[fwd], fr.t[bwd]) < -0.5) & (fr.s[fwd] > eps))
        if not meet.any():
            return
        f, b = fwd[meet], bwd[meet]
        # back to d_0: undo the last lock step of both fronts (its records are not written yet:
        # recording follows this check)
        for ids in (f, b):
            fr.y[ids], fr.d[ids], fr.t[ids] = fr.prev_y[ids], fr.prev_d[ids], fr.prev_t[ids]
            fr.s[ids], fr.chart[ids], fr.r[ids] = fr.prev_s[ids], fr.prev_chart[ids], fr.prev_r[ids]
        # march both by half their along-curve offset, refined once by Newton (one RK step each
        # of both fronts per iteration, in one call)
        m = len(f)
        both = np.concatenate([f, b])
        y0, d0, t0 = fr.y[both].copy(), fr.d[both].copy(), fr.t[both].copy()
        c0, sg = fr.chart[both].copy(), fr.sgn[both]
        sigma = 0.5 * _dot3(fr.r[b] - fr.r[f], fr.t[f])
        for k in range(2):
            yy, ff, _, _ = self._step(c0, y0, d0, t0, sg, np.concatenate([sigma, sigma]))
            if k == 0:
                sigma = sigma + 0.5 * _dot3(ff.r[m:] - ff.r[:m], ff.t[:m])
        yf, yb = yy[:m], yy[m:]
        fr.y[both], fr.d[both], fr.t[both], fr.r[both] = yy, ff.d, ff.t, ff.r
        fr.s[both] = fr.s[both] + np.concatenate([sigma, sigma])
        cf, cb = c0[:m], c0[m:]
        fb_r = ff.r[m:]
        fr.end[f] = _CLOSED
        fr.end[b] = _CLOSED
        # a closing point behind d_0's points replaces them (the polyline must not turn back)
        back = sigma < 0
        fr.count[f[back]] -= 1
        fr.count[b[back]] -= 1
        # remaining gap in the forward front's chart (seam-aware), for the linear weights (fig. 5)
        yb_in_f = yb.copy()
        other = cb != cf
        if other.any():
            for c in np.unique(cf[other]):
                mm = other & (cf == c)
                yb_in_f[mm] = self.atlas.to_chart(int(c), fb_r[mm])
        for j in range(m):
            c = int(cf[j])
            gap = self.atlas.wrap_delta(c, yf[j] - yb_in_f[j])
            # unwrap the backward end into the forward one's branch so the halves meet
            closing[int(f[j] // 2)] = (c, gap, float(fr.s[f[j]]), float(fr.s[b[j]]))

    # -- charts
    def _switch_charts(self, fr: _Front, ids: np.ndarray) -> None:
        q = self.atlas.quality(fr.chart[ids], fr.y[ids])
        low = q < self.tol.chart_switch
        if not low.any():
            return
        sw = ids[low]
        xyz = self.atlas.points(fr.chart[sw], fr.y[sw])
        chart, y = self.atlas.best_chart(xyz)
        moved = chart != fr.chart[sw]
        if not moved.any():
            return
        sw, chart, y = sw[moved], chart[moved], y[moved]
        f = field(self.atlas, chart, y, fr.sgn[sw], fr.t[sw])
        fr.y[sw], fr.chart[sw], fr.d[sw], fr.t[sw] = y, chart, f.d, f.t
        fr.prev_y[sw], fr.prev_chart[sw], fr.prev_d[sw], fr.prev_t[sw] = y, chart, f.d, f.t
        fr.prev_s[sw] = fr.s[sw]
        self._record(fr, sw)

    # -- output
    def _assemble(self, fr: _Front, seeds, families, closing) -> list[Line]:
        ids, index, s, y, d, chart, t, kn = (np.concatenate([r[k] for r in self._records]) for k in range(8))
        order = np.lexsort((np.arange(len(ids)), index, ids))
        ids, index, s, y, d, chart, t, kn = (a[order] for a in (ids, index, s, y, d, chart, t, kn))
        # keep the last record written for each (front, index) and only indices below the count
        last = np.ones(len(ids), bool)
        last[:-1] = (ids[1:] != ids[:-1]) | (index[1:] != index[:-1])
        keep = last & (index < fr.count[ids])
        ids, s, y, d, chart, t, kn = (a[keep] for a in (ids, s, y, d, chart, t, kn))
        bounds = np.searchsorted(ids, np.arange(2 * len(seeds) + 1))
        sample = self.tol.sample_step * self.diag
        lines = []
        for i in range(len(seeds)):
            parts = []
            for k in (2 * i, 2 * i + 1):
                a, b = bounds[k], bounds[k + 1]
                parts.append(_densify(s[a:b], y[a:b], d[a:b], chart[a:b], t[a:b], kn[a:b], sample,
                                      self.tol.sample_turn))
            (sf, yf, cf), (sb, yb, cb) = parts
            closed = i in closing
            if closed:
                c, gap, sfe, sbe = closing[i]
                yf = self._shift(yf, cf, sf / sfe, -0.5 * gap, c)
                yb = self._shift(yb, cb, sb / sbe, 0.5 * gap, c)
            y_all = np.concatenate([yb[::-1], yf[1:]])
            c_all = np.concatenate([cb[::-1], cf[1:]])
            xyz = self.atlas.points(c_all, y_all)
            uv = self.atlas.main_uv(c_all, y_all, xyz)
            if closed:
                xyz[-1] = xyz[0]
                uv[-1] = uv[0]
            ends = ("closed", "closed") if closed else (END_NAMES[fr.end[2 * i + 1]], END_NAMES[fr.end[2 * i]])
            lines.append(Line(family=families[i], closed=closed, uv=uv, xyz=xyz, ends=ends,
                              seed=(float(seeds[i, 0]), float(seeds[i, 1])),
                              chart=c_all if self.atlas.multi else None))
        return lines

    def _shift(self, y: np.ndarray, chart: np.ndarray, w: np.ndarray, delta: np.ndarray, c: int) -> np.ndarray:
        """Move samples by w * delta, delta a parameter vector of chart c (fig. 5's linear weights).

        Samples held in another chart move by the same tangent vector, mapped through both
        Jacobians (the gap is tiny, so the first-order map is exact enough).
        """
        y = y.copy()
        w = np.clip(np.where(np.isfinite(w), w, 0.0), 0.0, 1.0)
        same = chart == c
        y[same] += w[same, None] * delta
        other = ~same
        if other.any():
            der = self.atlas.evaluate(chart[other], y[other], order=1)
            yc = self.atlas.to_chart(c, der.r)
            dc = self.atlas.evaluate(np.full(other.sum(), c), yc, order=1)
            vec = dc.r_u * delta[0] + dc.r_v * delta[1]            # (m, 3)
            J = np.stack([der.r_u, der.r_v], -1)                    # (m, 3, 2)
            JtJ = np.einsum("mki,mkj->mij", J, J)
            Jtv = np.einsum("mki,mk->mi", J, vec)
            loc = np.linalg.solve(JtJ, Jtv[..., None])[..., 0]
            y[other] += w[other, None] * loc
        return y


def _hermite_root(y0, m0, y1, m1, target) -> np.ndarray:
    """theta in [0, 1] where the cubic Hermite through (y0, slope m0) and (y1, slope m1) (slopes
    per unit theta) reaches `target`, by Newton from the linear estimate; arrays (n,)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        th = np.clip(np.where(y1 != y0, (target - y0) / (y1 - y0), 1.0), 0.0, 1.0)
    for _ in range(8):
        t2, t3 = th * th, th * th * th
        p = (2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + th) * m0 + (-2 * t3 + 3 * t2) * y1 + (t3 - t2) * m1
        dp = (6 * t2 - 6 * th) * y0 + (3 * t2 - 4 * th + 1) * m0 + (-6 * t2 + 6 * th) * y1 + (3 * t2 - 2 * th) * m1
        with np.errstate(divide="ignore", invalid="ignore"):
            th = np.clip(np.where(np.abs(dp) > 1e-300, th - (p - target) / dp, th), 0.0, 1.0)
    return th


def _densify(s, y, d, chart, t, knot, step, turn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples (s, y, chart) of one front: its step points plus interpolated points in between,
    so that no gap in s exceeds `step` and no segment turns the tangent t (n, 3) by more than
    `turn` (rad); duplicate points of chart switches are dropped.

    Between two step points the interpolant is the quintic matching y and y' = d at both ends
    and at the neighbouring step point (the previous one, else the next one, in the same chart
    and not across a knot line, where spline solutions are only C2, `knot` (n,) bool):
    sixth-order accurate from data the integrator has anyway, where a cubic Hermite would lose
    two orders to the long steps of DP5. Without such a neighbour it is the cubic Hermite.
    """
    n = len(s)
    if n < 2:
        return s, y, chart
    ds = np.diff(s)
    same = chart[1:] == chart[:-1]
    seg = same & (ds > 0)
    keep_pt = np.ones(n, bool)
    keep_pt[1:] = ds > 0                       # drop the second copy of a chart switch point
    ang = np.arccos(np.clip(_dot3(t[1:], t[:-1]), -1.0, 1.0))
    m = np.where(seg, np.maximum(1, np.maximum(np.ceil(ds / step), np.ceil(ang / turn)).astype(int)), 1)
    inner = m - 1
    need = np.flatnonzero(inner > 0)
    if len(need) == 0:
        return s[keep_pt], y[keep_pt], chart[keep_pt]
    # extra node per segment i (points i, i+1): i-1 if usable, else i+2, else none
    prev_ok = np.zeros(len(ds), bool)
    prev_ok[1:] = seg[:-1] & ~knot[1:-1]        # never interpolate across a knot line
    next_ok = np.zeros(len(ds), bool)
    next_ok[:-1] = seg[1:] & ~knot[1:-1]
    extra = np.where(prev_ok, np.arange(len(ds)) - 1, np.where(next_ok, np.arange(len(ds)) + 2, -1))
    coef = _segment_polynomials(s, y, d, need, extra[need])     # (k, 6, 2) in x = (s - s_i)/ds_i
    cnt = inner[need]
    rep = np.repeat(np.arange(len(need)), cnt)
    start = np.repeat(np.cumsum(cnt) - cnt, cnt)
    kk = np.arange(len(rep)) - start + 1
    th = kk / m[need][rep]
    powers = th[:, None] ** np.arange(6)[None, :]
    yi = np.einsum("kp,kpc->kc", powers, coef[rep])
    seg_id = need[rep]
    si = s[seg_id] + th * ds[seg_id]
    ci = chart[seg_id]
    key = np.concatenate([np.arange(n)[keep_pt].astype(float), seg_id + th])
    order = np.argsort(key, kind="stable")
    return (np.concatenate([s[keep_pt], si])[order], np.concatenate([y[keep_pt], yi])[order],
            np.concatenate([chart[keep_pt], ci])[order])


def _segment_polynomials(s, y, d, seg, extra) -> np.ndarray:
    """(k, 6, 2) coefficients of p(x) = sum c_j x^j, x = (s - s_i)/(s_i+1 - s_i), per segment i.

    Quintic through value and slope at s_i, s_i+1 and s_extra; where extra < 0 the coefficients of
    x^4, x^5 are zero and p is the cubic Hermite of the two ends.
    """
    h = s[seg + 1] - s[seg]
    nodes = np.stack([seg, seg + 1, np.where(extra >= 0, extra, seg)], -1)   # (k, 3)
    x = (s[nodes] - s[seg][:, None]) / h[:, None]                              # (k, 3)
    j = np.arange(6)
    val = x[..., None] ** j                                                    # (k, 3, 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        der = np.where(j > 0, j * x[..., None] ** np.maximum(j - 1, 0), 0.0)
    mat = np.concatenate([val, der], axis=1)                                  # (k, 6, 6)
    rhs = np.concatenate([y[nodes], d[nodes] * h[:, None, None]], axis=1)      # (k, 6, 2)
    cubic = extra < 0
    if cubic.any():  # replace the extra node's rows by c4 = 0, c5 = 0
        mat[cubic, 2] = np.eye(6)[4]
        mat[cubic, 5] = np.eye(6)[5]
        rhs[cubic, 2] = 0.0
        rhs[cubic, 5] = 0.0
    return np.linalg.solve(mat, rhs)


def trace_lines(surface: Surface, seeds_uv, family, *, tolerance: float = 1e-9,
                umbilics=None, tracer: Tracer | None = None) -> list[Line]:
    """Lines of curvature through seeds (n, 2) in (u, v), each traced both ways, one per seed.

    `family`: "max" or "min" (or one per seed). Each line ends on the boundary, near an umbilic
    or closes (eq. 2). Raises GeometryError naming a seed outside the domain or on an umbilic.
    """
    tracer = tracer or Tracer(surface, tolerance=tolerance, umbilics=umbilics)
    return tracer.trace(seeds_uv, family)


# ---------------------------------------------------------------- seeding (section 3.3)

@dataclass(frozen=True)
class SeedingRules:
    """Section 3.3's choices that the paper leaves open (see `build_net`); angles on the surface."""
    min_crossing_angle: float = 30.0  # deg: a probe seeds a line only where it crosses the probe steeper
    family_angle: float = 30.0        # deg: rows (columns) seed a family only if its area-weighted mean
                                      # angle to them is >= this (it crosses them rather than runs along)
    umbilic_clearance: float = 0.02   # cells (mean 3D cell size): automatic lines keep this far from umbilics
    probe_order: str = "bisection"    # ties of probe rank: "bisection" (middle first) or "ascending"
    seed_room: float = 0.75           # cells: a seed keeps this far from the crossings of its family
    curvature_floor: float = 0.1      # spacing "curvature": density |K| + this * (mean |K|), so that
                                      # nearly flat parts still get lines
    warp_samples: int = 96            # spacing warps: n x n cells of the unit square are integrated


RULES = SeedingRules()


@dataclass
class _Probe:
    """One row (kind 0: t = const, cells along s) or column (kind 1: s = const, cells along t)."""
    kind: int
    index: int
    pos: float        # unit coordinate of the probe line
    cells: int        # K cells along it
    periodic: bool    # the direction along the probe wraps


def _nodes(cells: int, periodic: bool) -> np.ndarray:
    """Unit positions of the K (periodic) or K + 1 (open) grid nodes along a direction."""
    return (np.arange(cells) + 0.5) / cells if periodic else np.arange(cells + 1) / cells


def _bisection_order(n: int) -> list[int]:
    """0..n-1 ordered middle first, then the middles of the halves, ... (breadth first)."""
    out, queue = [], [(0, n - 1)]
    while queue:
        nxt = []
        for a, b in queue:
            if a > b:
                continue
            m = (a + b) // 2
            out.append(m)
            nxt += [(a, m - 1), (m + 1, b)]
        queue = nxt
    return out


class Warp:
    """A monotone map of one unit coordinate onto itself, [0, 1] -> [0, 1] (0 and 1 fixed): the
    cumulative distribution of a positive density (n,) given on n equal cells, piecewise linear
    (the density is piecewise constant). The identity when `density` is None. `fwd` maps unit
    coordinates to seeding coordinates, `inv` back; both take and return arrays of any shape."""

    def __init__(self, density: np.ndarray | None = None):
        if density is None:
            self.x = self.y = np.array([0.0, 1.0])
        else:
            c = np.concatenate([[0.0], np.cumsum(density)])
            self.x = np.linspace(0.0, 1.0, len(c))
            self.y = c / c[-1]

    @property
    def identity(self) -> bool:
        return len(self.x) == 2

    def fwd(self, x):
        return np.interp(x, self.x, self.y)

    def inv(self, y):
        return np.interp(y, self.y, self.x)

    def slope(self, x) -> np.ndarray:
        """d fwd / dx at x (the density relative to its mean)."""
        if self.identity:
            return np.ones_like(np.asarray(x, dtype=float))
        k = np.clip((np.asarray(x) * (len(self.x) - 1)).astype(int), 0, len(self.x) - 2)
        return np.diff(self.y)[k] * (len(self.x) - 1)


class _Seeder:
    """Row-by-row then column-by-column bisection seeding (section 3.3), batched by level."""

    def __init__(self, tracer: Tracer, rows: int, cols: int, min_interval: float,
                 rules: SeedingRules = RULES, warps: tuple[Warp, Warp] | None = None):
        self.tracer = tracer
        self.warps = warps if warps is not None else (Warp(), Warp())
        self.surface = tracer.surface
        self.dom = self.surface.domain
        self.M, self.N = int(cols), int(rows)
        self.min_interval = float(min_interval)
        self.rules = rules
        per = self.surface.periodic
        self.per = per
        # rows t_j (cells along s, M of them), columns s_i (cells along t, N of them)
        t_nodes = _nodes(self.N, per[1])
        s_nodes = _nodes(self.M, per[0])
        rows_t = t_nodes if per[1] else t_nodes[1:-1]
        cols_s = s_nodes if per[0] else s_nodes[1:-1]
        order = _bisection_order if rules.probe_order == "bisection" else (lambda n: list(range(n)))
        self.rows = [_Probe(0, j, float(rows_t[j]), self.M, per[0]) for j in order(len(rows_t))]
        self.cols = [_Probe(1, i, float(cols_s[i]), self.N, per[1]) for i in order(len(cols_s))]
        self.lines: list[Line] = []
        self.cross: dict[tuple[str, int, int], list[np.ndarray]] = {}          # (fam, kind, index) -> cells
        self.traced = 0
        self.cell_mm = self._cell_sizes()

    # -- geometry in (warped) unit coordinates
    def _unit(self, line: Line) -> np.ndarray:
        s, t = self.dom.to_unit(line.uv[:, 0], line.uv[:, 1])
        return np.stack([self.warps[0].fwd(s), self.warps[1].fwd(t)], -1)

    def _params(self, st: np.ndarray) -> np.ndarray:
        """(n, 2) surface parameters of (n, 2) seeding coordinates (warped unit coordinates)."""
        u, v = self.dom.from_unit(self.warps[0].inv(st[:, 0]), self.warps[1].inv(st[:, 1]))
        return np.stack([u, v], -1)

    def _crossings(self, P: np.ndarray, probe: _Probe, raw: np.ndarray | None = None) -> np.ndarray:
        """Positions, in cells along the probe, where the polyline P (seeding coordinates) crosses
        it; `raw`: the same points in plain unit coordinates, where jumps are judged (P if None)."""
        along, across = (0, 1) if probe.kind == 0 else (1, 0)
        d = np.diff(P, axis=0)
        dr = d.copy() if raw is None else np.diff(raw, axis=0)
        for k in (0, 1):
            if self.per[k]:
                d[:, k] -= np.round(d[:, k])
                dr[:, k] -= np.round(dr[:, k])
        cont = np.all(np.abs(dr) < 0.25, axis=1)       # seams are unwrapped; pole jumps are skipped
        f = P[:, across] - probe.pos
        if self.per[across]:
            f = f - np.round(f)
        fa, fb = f[:-1], f[1:]
        hit = cont & (((fa <= 0) & (fb > 0)) | ((fa > 0) & (fb <= 0))) & (np.abs(fa - fb) < 0.5)
        if not hit.any():
            return np.empty(0)
        lam = fa[hit] / (fa[hit] - fb[hit])
        x = P[:-1][hit, along] + lam * d[hit, along]
        if probe.periodic:
            return np.mod(x * probe.cells - 0.5, probe.cells)
        return x * probe.cells

    def _crossings_of(self, fam: str, probe: _Probe) -> np.ndarray:
        parts = self.cross.get((fam, probe.kind, probe.index))
        return np.concatenate(parts) if parts else np.empty(0)

    def _register(self, line: Line) -> None:
        raw = np.stack(self.dom.to_unit(line.uv[:, 0], line.uv[:, 1]), -1)
        P = self._unit(line)
        self.lines.append(line)
        for probe in self.rows + self.cols:
            x = self._crossings(P, probe, raw)
            if len(x):
                self.cross.setdefault((line.family, probe.kind, probe.index), []).append(x)

    def _local_cell(self, st: np.ndarray, kinds: np.ndarray) -> np.ndarray:
        """(n,) 3D size (mm) of a seeding cell along the probe at (n, 2) seeding coordinates st:
        the mean size `cell_mm`, divided by the warp's density there (1 for "parameter")."""
        out = np.empty(len(st))
        for kind in (0, 1):
            m = kinds == kind
            if m.any():
                warp = self.warps[kind]
                out[m] = self.cell_mm[kind] / warp.slope(warp.inv(st[m, kind]))
        return out

    def _cell_sizes(self, n: int = 40) -> np.ndarray:
        """(2,) mean 3D size (mm) of a cell along rows (1/M of u) and along columns (1/N of v),
        area-weighted over the surface."""
        uu, vv = self.surface.grid(n, n)
        with np.errstate(invalid="ignore"):
            der = self.surface.evaluate(uu.ravel(), vv.ravel(), order=1)
            su, sv = np.linalg.norm(der.r_u, axis=1), np.linalg.norm(der.r_v, axis=1)
            area = np.linalg.norm(np.cross(der.r_u, der.r_v), axis=1)
        ok = np.isfinite(area) & (area > 0)
        w = area[ok] / area[ok].sum()
        return np.array([np.sum(w * su[ok]) * self.dom.width / self.M,
                         np.sum(w * sv[ok]) * self.dom.height / self.N])

    def _near(self, fam: str, xyz: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """(n,) True where a line of the family passes within `radius` (n,) mm of xyz (n, 3)."""
        data = [ln.xyz for ln in self.lines if ln.family == fam]
        if not data:
            return np.zeros(len(xyz), bool)
        pts = np.concatenate(data)
        if len(xyz) == 1:
            return np.array([np.min(np.sum((pts - xyz[0]) ** 2, axis=1)) < radius[0] ** 2])
        from scipy.spatial import cKDTree
        dist, _ = cKDTree(pts).query(xyz, k=1)
        return dist < radius

    # -- the levels
    def _seed_point(self, probe: _Probe, node: int) -> tuple[float, float]:
        x = _nodes(probe.cells, probe.periodic)[node % probe.cells if probe.periodic else node]
        return (x, probe.pos) if probe.kind == 0 else (probe.pos, x)

    def _crossing_angles(self, y: np.ndarray, fam: str, kinds: np.ndarray):
        """Angle (deg, 0..90) on the surface between the family's direction at (n, 2) parameters
        y and the probe direction there (r_u for rows, kind 0; r_v for columns, kind 1), and the
        3D speeds |r_u|, |r_v| and area element; NaN where the chart is singular."""
        sgn = np.full(len(y), float(self.tracer.labels[fam]))
        with np.errstate(invalid="ignore", divide="ignore"):
            f = field(self.tracer.atlas, np.zeros(len(y), int), y, sgn, None)
            su, sv = np.linalg.norm(f.ru, axis=1), np.linalg.norm(f.rv, axis=1)
            along = np.where(kinds == 0, _dot3(f.t, f.ru) / su, _dot3(f.t, f.rv) / sv)
            ang = np.degrees(np.arccos(np.clip(np.abs(along), 0.0, 1.0)))
            area = np.linalg.norm(np.cross(f.ru, f.rv), axis=1)
        return ang, su, sv, area

    def family_angles(self, n: int = 40) -> dict[str, tuple[float, float]]:
        """{family: (mean angle to rows, mean angle to columns)} in degrees on the surface,
        area-weighted over a uniform n x n parameter grid."""
        uu, vv = self.surface.grid(n, n)
        y = np.stack([uu.ravel(), vv.ravel()], -1)
        out = {}
        for fam in FAMILIES:
            means = []
            for kind in (0, 1):
                ang, _, _, area = self._crossing_angles(y, fam, np.full(len(y), kind))
                ok = np.isfinite(ang) & np.isfinite(area)
                means.append(float(np.sum(area[ok] * ang[ok]) / max(area[ok].sum(), 1e-300)))
            out[fam] = (means[0], means[1])
        return out

    def probe_angles(self, probes: list[_Probe], fam: str, n: int = 64) -> np.ndarray:
        """Mean angle (deg, weighted by 3D length along the probe) at which the family crosses
        each probe (all probes of one kind)."""
        if not probes:
            return np.zeros(0)
        x = (np.arange(n) + 0.5) / n
        pts = np.concatenate([np.stack([x, np.full(n, p.pos)] if p.kind == 0 else [np.full(n, p.pos), x], -1)
                              for p in probes])
        y = self._params(pts)
        kind = probes[0].kind
        ang, su, sv, _ = self._crossing_angles(y, fam, np.full(len(y), kind))
        ang = ang.reshape(len(probes), n)
        # 3D length per unit seeding coordinate along the probe
        warp = self.warps[kind]
        speed = ((su if kind == 0 else sv) / warp.slope(warp.inv(pts[:, kind]))).reshape(len(probes), n)
        ok = np.isfinite(ang) & np.isfinite(speed)
        w = np.where(ok, speed, 0.0)
        return np.sum(np.where(ok, ang, 0.0) * w, axis=1) / np.maximum(w.sum(axis=1), 1e-300)

    def run(self, console=None) -> list[Line]:
        """Rows, then columns; per family the probes it crosses most steeply come first."""
        angles = self.family_angles()
        phases = []
        for kind, probes in ((0, self.rows), (1, self.cols)):
            if not probes:           # rows or cols 1: no automatic lines this way (net.add may)
                continue
            fams = [f for f in FAMILIES if angles[f][kind] >= self.rules.family_angle]
            lead, rest = [], []
            for fam in fams:
                rank = np.round(self.probe_angles(probes, fam))
                order = np.argsort(-rank, kind="stable")      # ties: bisection order
                lead.append((probes[order[0]], fam))
                rest += [(probes[k], fam) for k in order[1:]]
            phases += [lead, rest]
        steps = console.bar(phases, desc="net", unit="phase") if console is not None else phases
        for phase in steps:
            if phase:
                self._phase(phase)
        return self.lines

    # -- one phase: trace every seed the bisection might use, then replay the bisection
    def _gaps(self, probe: _Probe, x: np.ndarray) -> list[tuple[float, float]]:
        """Free intervals (cells) of a probe between consecutive crossings x (and its ends)."""
        K = probe.cells
        x = np.sort(x)
        if probe.periodic:
            if len(x) == 0:
                return []
            return [(float(x[i]), float(x[i + 1] if i + 1 < len(x) else x[0] + K)) for i in range(len(x))]
        ends = np.concatenate([[0.0], x[(x > 0) & (x < K)], [float(K)]])
        return list(zip(ends[:-1].tolist(), ends[1:].tolist()))

    def _next_seed(self, probe: _Probe, fam: str, blocked: set) -> int | None:
        """Section 3.3's bisection on the free intervals: the middle node of the longest free
        interval that has one (a node at least `seed_room` cells from both of its ends).

        An empty periodic probe is seeded at node K // 2 and an empty open probe at its middle,
        as in the paper; the halves are then bisected in turn, longest first.
        """
        K = probe.cells
        x = self._crossings_of(fam, probe)
        room = self.rules.seed_room
        if probe.periodic and len(x) == 0:
            m = K // 2
            return None if m in blocked else m
        gaps = sorted(self._gaps(probe, x), key=lambda g: (-(g[1] - g[0]), g[0]))
        for a, b in gaps:
            if b - a < 2 * room:
                break
            lo, hi = int(np.ceil(a + room - 1e-9)), int(np.floor(b - room + 1e-9))
            if probe.periodic:
                nodes = np.arange(lo, hi + 1)
                ok = [n % K for n in nodes if n % K not in blocked]
                mid = 0.5 * (a + b)
                best = sorted(ok, key=lambda n: (abs(((n - mid + K / 2) % K) - K / 2), n))
            else:
                nodes = [n for n in range(max(lo, 1), min(hi, K - 1) + 1) if n not in blocked]
                mid = 0.5 * (a + b)
                # ties (odd intervals) round towards the probe's centre, keeping symmetric nets symmetric
                best = sorted(nodes, key=lambda n: (abs(n - mid), abs(n - K / 2)))
            if best:
                return int(best[0])
        return None

    def _candidate_nodes(self, probe: _Probe, fam: str) -> list[int]:
        """Nodes the bisection could still seed: at least `seed_room` cells from every crossing."""
        K = probe.cells
        x = self._crossings_of(fam, probe)
        nodes = np.arange(K) if probe.periodic else np.arange(1, K)
        if probe.periodic and len(x) == 0:
            return [K // 2] + [int(n) for n in nodes if n != K // 2]
        if len(x) == 0:
            return [int(n) for n in nodes]
        d = np.abs(nodes[:, None] - x[None, :])
        if probe.periodic:
            d = np.minimum(d, K - d)
        return [int(n) for n in nodes[d.min(axis=1) >= self.rules.seed_room - 1e-9]]

    def _phase(self, pairs: list[tuple[_Probe, str]]) -> None:
        # 1. candidate seeds: nodes that pass the necessary conditions under the current lines
        cand = [(probe, fam, m) for probe, fam in pairs for m in self._candidate_nodes(probe, fam)]
        if not cand:
            return
        seeds_unit = np.array([self._seed_point(p, m) for p, _, m in cand])
        fams = [c[1] for c in cand]
        seeds = self._params(seeds_unit)
        seeds_xyz = self.surface.points(seeds[:, 0], seeds[:, 1])
        kinds = np.array([c[0].kind for c in cand])
        radius = self.min_interval * self._local_cell(seeds_unit, kinds)
        keep = np.ones(len(cand), bool)
        for fam in FAMILIES:
            sel = np.array([f == fam for f in fams])
            if sel.any():
                keep[sel] &= ~self._near(fam, seeds_xyz[sel], radius[sel])
        sgn = np.array([self.tracer.labels[f] for f in fams], dtype=float)
        keep &= self._steep(seeds, sgn, [c[0] for c in cand])
        idx = np.flatnonzero(keep)
        if len(idx):
            bad = self.tracer.seed_problems(seeds[idx], sgn[idx])
            if bad:
                keep[idx[list(bad)]] = False
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return
        # 2. one vectorised trace of all of them
        lines = self.tracer.trace(seeds[idx], [fams[i] for i in idx], check=False)
        self.traced += len(idx)
        traced = {}
        for j, line in zip(idx, lines):
            probe, fam, m = cand[j]
            traced[(probe.kind, probe.index, fam, m)] = (line, seeds_xyz[j], radius[j])
        # 3. the bisection of section 3.3, probe by probe, replayed on the traced lines
        for probe, fam in pairs:
            blocked: set = set()
            while True:
                m = self._next_seed(probe, fam, blocked)
                if m is None:
                    break
                blocked.add(m)
                item = traced.pop((probe.kind, probe.index, fam, m), None)
                if item is None:
                    continue
                line, xyz, rad = item
                if self._near(fam, xyz[None], np.array([rad]))[0] or not self._line_ok(line, probe):
                    continue
                self._register(line)

    def _line_ok(self, line: Line, probe: _Probe) -> bool:
        """A line that passes closer than `umbilic_clearance` cells to an umbilic hugs the line
        of curvature through it (a sliver patch); the umbilic's two-sided patch covers that."""
        um = self.tracer.umbilics_xyz
        if not len(um) or self.rules.umbilic_clearance <= 0:
            return True
        dist = np.linalg.norm(line.xyz[:, None, :] - um[None, :, :], axis=2).min()
        return bool(dist >= self.rules.umbilic_clearance * self.cell_mm[probe.kind])

    def _steep(self, seeds: np.ndarray, sgn: np.ndarray, probes: list[_Probe]) -> np.ndarray:
        """The angle rule: the family crosses the seed's probe at >= min_crossing_angle (on the
        surface) at the seed."""
        kinds = np.array([p.kind for p in probes])
        out = np.zeros(len(seeds), bool)
        for fam in FAMILIES:
            sel = sgn == self.tracer.labels[fam]
            if sel.any():
                ang, _, _, _ = self._crossing_angles(seeds[sel], fam, kinds[sel])
                out[sel] = ~(ang < self.rules.min_crossing_angle)
        return out


def spacing_warps(surface: Surface, spacing: str, rules: SeedingRules = RULES) -> tuple[Warp, Warp]:
    """(warp of s, warp of t): the seeding coordinates of `NetConfig.spacing` (see `build_net`).

    "parameter": identities. Otherwise a density rho dA on the unit square, integrated over
    n x n cells (n = `rules.warp_samples`, midpoint rule), is summed over t for the warp of s and
    over s for the warp of t: each warp is the cumulative marginal, so equal steps of a seeding
    coordinate hold equal shares of the measure. rho = 1 ("arc_length") or
    |K| + floor * mean|K| ("curvature"); marginals are kept above 1e-3 of their mean.
    """
    if spacing == "parameter":
        return Warp(), Warp()
    if spacing not in ("arc_length", "curvature"):
        raise ValueError(f"spacing must be one of ['parameter', 'arc_length', 'curvature'], got {spacing!r}")
    from .geometry.diffgeo import principal_curvatures
    n = rules.warp_samples
    x = (np.arange(n) + 0.5) / n
    ss, tt = np.meshgrid(x, x, indexing="ij")
    u, v = surface.domain.from_unit(ss.ravel(), tt.ravel())
    with np.errstate(invalid="ignore", divide="ignore"):
        der = surface.evaluate(u, v, order=2)
        dA = np.linalg.norm(np.cross(der.r_u, der.r_v), axis=1)
        dA = np.where(np.isfinite(dA), dA, 0.0)
        rho = dA
        if spacing == "curvature":
            k1, k2 = principal_curvatures(der)
            K = np.abs(k1 * k2)
            K = np.where(np.isfinite(K), K, 0.0)
            kbar = np.sum(K * dA) / max(np.sum(dA), 1e-300)
            rho = dA * (K + rules.curvature_floor * kbar)
    rho = rho.reshape(n, n)
    warps = []
    for m in (rho.sum(axis=1), rho.sum(axis=0)):
        if not m.sum() > 0:
            raise GeometryError(f"spacing {spacing!r}: the surface has no area to spread lines over")
        warps.append(Warp(np.maximum(m, 1e-3 * m.mean())))
    return warps[0], warps[1]


def build_net(surface: Surface, net_cfg, console=None, *, tracer: Tracer | None = None,
              rules: SeedingRules = RULES) -> Net:
    """The evenly spaced orthogonal net of section 3.3, edited by net.add / net.delete (3.4).

    Grid, in seeding coordinates (s, t) in [0, 1]^2 (see "Spacing" below), with M = net.cols
    cells along u and N = net.rows cells along v: nodes s_i = i/M (open u; i = 0 and M are the
    boundary) or (i + 1/2)/M (periodic u, so no node sits on the seam or a symmetry plane through
    it), likewise t_j with N. Rows are the node lines t = t_j inside the domain (cells along
    them: 1/M), columns s = s_i (1/N).

    Bisection (the paper's Fig. 3), per family and probe: the first seed goes to the middle node
    of an empty probe; then, repeatedly, the free interval of the probe between neighbouring
    crossings of that family's lines (or the probe's ends), longest first, gets a seed at its
    middle node, provided the node keeps `seed_room` (3/4) cells from both ends, until no free
    interval has room. Rows first (the paper's row by row), then columns. Along a probe, lines of a
    family are therefore about one to two cells apart: M (N) is roughly the number of lines of
    the family that crosses the rows (columns).

    Choices the paper leaves open (`SeedingRules`):
    - paper: "intervals become sufficiently small"; here the free intervals between crossings
      are bisected (not fixed dyadic intervals, which leave holes next to off-grid crossings);
    - rows (columns) seed only a family that crosses them at >= 30 deg on average, and only where
      it crosses at >= 30 deg at the seed: lines running along a row are left to the columns;
    - probes are visited, per family, in order of how steeply the family crosses them (the
      most transversal probe first; ties middle first);
    - net.min_interval (in cells of mean 3D size, default 0.5): a seed closer than that to a
      line of its family is skipped (lines along a probe, lines that do not cross a probe near
      the seed, crowding where parameter lines converge, e.g. near an ellipsoid's poles);
    - seeds on umbilics are skipped, and lines passing closer than `umbilic_clearance` cells to
      one are dropped (they hug the line through the umbilic: sliver patches);
    - speed: for the most transversal probe of each family, and then for all the other probes
      together, every node that could still be seeded is traced in one vectorised batch; the
      bisection is then replayed exactly, in the order above, on the traced lines.

    Spacing (net.spacing). The paper bisects in unit parameter coordinates and assumes that
    "the parametric speed of isoparametric curves does not vary significantly". Where it does,
    equal cells are unequal pieces of the surface: on the ring Dupin cyclide, circles at equal
    parameter steps bound strips whose integrals of |K| differ by a factor of 4.7, and the worst
    patch holds far more than its share of the curvature. By Gauss-Bonnet a patch's signed corner
    angle errors add up to its integral of K, so the angle errors are set by how the curvature
    is shared between the patches.
    net.spacing therefore chooses the coordinates the bisection works in; every other step is
    the same, only measured in them (the cells, the nodes, where lines cross the probes,
    seed_room; min_interval is in local cells: the mean cell size over the warp's density):
    - "parameter" (default): s, t are the unit parameters, as in the paper;
    - "arc_length": s (t) is the share of the area element integrated over all t (s) up to it,
      so every column (row) of cells has the same area: equal 3D spacing on average;
    - "curvature": the same with the measure (|K| + 0.1 mean|K|) dA (`spacing_warps`; the tenth
      keeps lines on nearly flat parts), so neighbouring lines enclose equal curvature.
    The warps are separable (one per parameter), so they equalise strips exactly where the lines
    of curvature are parameter lines (the cyclide: 16 x 14 circles, max angle error 4.7 -> 3.0
    deg) and approximately elsewhere. Measured on the shipped models, "parameter" stays best
    where the chart's speed is already even along the lines (ellipsoid, hyperbolic paraboloid,
    hood: a curvature warp lowers their maximum angle error but raises E_Area, which, as a
    patch's area error grows with its integral of K, is smallest to first order for a patch
    density near sqrt|K| rather than |K|).

    net.add seeds are traced and added, net.delete points remove the nearest line of their
    family (`pipeline.net.edit_net`). Umbilics: those of `find_umbilics` and where a line stopped
    on low umbilicity. Progress (over four phases) goes to `console.bar` when given.
    """
    tracer = tracer or Tracer(surface, tolerance=net_cfg.tolerance)
    seeder = _Seeder(tracer, rows=net_cfg.rows, cols=net_cfg.cols,
                     min_interval=net_cfg.min_interval, rules=rules,
                     warps=spacing_warps(surface, getattr(net_cfg, "spacing", "parameter"), rules))
    lines = seeder.run(console)
    net = Net(tuple(lines), tracer.umbilics_uv, tracer.umbilics_xyz, surface.name)
    from .net import edit_net
    net = edit_net(net, surface, add=net_cfg.add, delete=net_cfg.delete, tracer=tracer)
    if not net.lines:
        raise GeometryError(f"net: no lines (rows {net_cfg.rows} and cols {net_cfg.cols} seed none, "
                            f"net.add adds none); raise rows or cols, or add seeds with net.add")
    uv, xyz = tracer.umbilics_of(net.lines)
    return Net(net.lines, uv, xyz, surface.name)
