"""Lines of curvature: vectorised tracing (paper 3.1, eq. 2) and evenly spaced seeding (3.3).

Units: model space in mm; (u, v) in the surface's own parameters; arc length s along a line is
its 3D length in mm (the ODE's right-hand side is unit in the metric). Seeding works in unit
coordinates of the domain (`Domain.to_unit`): [0, 1]^2.

Tracing
-------
A line of curvature solves d(u, v)/ds = e(u, v), e the principal direction of its family,
normalised in the metric and sign-aligned with the line's current 3D tangent. Many fronts are
advanced together by one Dormand-Prince 5(4) integrator with a step size per front (the local
error is measured in mm through the Jacobian). A seed gives two fronts (forward, backward) that
share their step size (lock step), so that eq. 2's three distances compare points at equal arc
lengths. A front ends

- on the domain boundary: the crossing step is re-solved by Newton on its length, and the end
  point is put exactly on the boundary ("boundary");
- near an umbilic (closer than `umbilic_radius`, or umbilicity below `umbilicity_stop`): the
  umbilic is recorded ("umbilic");
- when the two fronts of a seed meet (eq. 2): the last three tip distances d_-1, d_0, d_1 are
  all below the prescribed distance and d_0 is the smallest. Both fronts go back to d_0 and are
  stepped by half their along-curve offset (Newton), and the remaining gap is distributed with
  linear weights in parameter space (figure 5), so the line is exactly closed ("closed").

Periodic parameters are never wrapped during integration (the state is continuous); surfaces
with an atlas (`Ellipsoid.charts()`) switch a front to the chart of best `chart_quality` when
its own falls below `chart_switch`, converting state and direction, so poles that are not
umbilics never stop a line. Output polylines are sampled from the cubic Hermite interpolant of
the steps (no segment longer than `sample_step`), evaluated on the surface, and given in the
main chart with periodic parameters wrapped into the domain (see `pipeline.net.Line`).

Seeding (section 3.3): see `build_net`.
"""
from __future__ import annotations

import math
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
    umbilicity_stop: float = 1e-6   # ... or where (k1 - k2)^2 / (k1^2 + k2^2) falls below this
    chart_switch: float = 0.5       # atlas: leave a chart whose quality falls below this
    close_steps: float = 3.5        # eq. 2: prescribed distance = this * largest of the last 3 steps
    close_gap: float = 2e-3         # ... plus this (the transversal gap a nearly closed loop may have)
    max_length: float = 40.0        # a front longer than this has run away
    max_iterations: int = 200_000
    newton_iterations: int = 4      # boundary location and loop closing
    safety: float = 0.9             # step size controller


TOL = TraceTolerances()

END_NAMES = ("active", "boundary", "umbilic", "closed", "stalled", "length", "steps")
_ACTIVE, _BOUNDARY, _UMBILIC, _CLOSED, _STALLED, _LENGTH, _STEPS = range(7)

# Dormand-Prince 5(4): stages c, matrix a, 5th-order weights (= last row, FSAL), error weights
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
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
            near = self._near_umbilic(xyz)
            for j, i in enumerate(ok):
                if near[j]:
                    problems[int(i)] = "lies on an umbilic (no principal direction there)"
                elif not (f.um[j] >= self.tol.umbilicity_stop) or not np.all(np.isfinite(f.d[j])):
                    problems[int(i)] = (f"lies on an umbilic or singular point (umbilicity "
                                        f"{f.um[j]:.3g}, no principal direction there)")
        return dict(sorted(problems.items()))

    def _add_umbilic(self, uv: np.ndarray, xyz: np.ndarray) -> None:
        """Record where a front stopped on low umbilicity away from the known umbilics."""
        self.umbilics_uv = np.vstack([self.umbilics_uv, uv[None]])
        self.umbilics_xyz = np.vstack([self.umbilics_xyz, xyz[None]])

    def _near_umbilic(self, xyz: np.ndarray) -> np.ndarray:
        if not len(self.umbilics_xyz):
            return np.zeros(len(xyz), bool)
        dist = np.linalg.norm(xyz[:, None, :] - self.umbilics_xyz[None, :, :], axis=2).min(axis=1)
        return dist < self.tol.umbilic_radius * self.diag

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
                              fr.d[idx].copy(), fr.chart[idx].copy(), fr.t[idx].copy()))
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
                    h_used=np.zeros(nf))
        partner = np.arange(nf) ^ 1
        self._records = []
        self._record(fr, np.arange(nf))
        dhist = np.full((n, 3), np.nan)     # eq. 2: tip distances of the last three lock steps
        hhist = np.zeros((n, 3))
        closing: dict[int, tuple] = {}
        h_max = tol.max_step * self.diag
        h_min = tol.min_step * self.diag
        max_len = tol.max_length * self.diag
        r_umb = tol.umbilic_radius * self.diag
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
            fr.h_used[a_idx] = h[sel]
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
        """Re-solve the last step of fronts `ids` so that it ends exactly on the domain boundary."""
        dom = self.surface.domain
        lo = np.array([dom.u0, dom.v0])
        hi = np.array([dom.u1, dom.v1])
        y0, d0, t0 = fr.prev_y[ids], fr.prev_d[ids], fr.prev_t[ids]
        ch, sg = fr.prev_chart[ids], fr.sgn[ids]
        y1 = fr.y[ids]
        h = fr.h_used[ids]
        best = np.full(len(ids), np.inf)
        best_coord = np.zeros(len(ids), dtype=int)
        best_bound = np.zeros(len(ids))
        for c in (0, 1):
            if self.surface.periodic[c]:
                continue
            bound = np.where(y1[:, c] < lo[c], lo[c], np.where(y1[:, c] > hi[c], hi[c], np.nan))
            m = np.isfinite(bound)
            if not m.any():
                continue
            denom = y1[m, c] - y0[m, c]
            frac = np.clip((bound[m] - y0[m, c]) / np.where(denom == 0, 1.0, denom), 0.0, 1.0)
            sigma = frac * h[m]
            for _ in range(self.tol.newton_iterations):
                yy, ff, _, _ = self._step(ch[m], y0[m], d0[m], t0[m], sg[m], sigma)
                slope = ff.d[:, c]
                g = yy[:, c] - bound[m]
                with np.errstate(divide="ignore", invalid="ignore"):
                    corr = np.where(np.abs(slope) > 1e-300, g / slope, 0.0)
                sigma = np.clip(sigma - corr, 0.0, h[m])
            better = sigma < best[m]
            mi = np.flatnonzero(m)[better]
            best[mi] = sigma[better]
            best_coord[mi] = c
            best_bound[mi] = bound[m][better]
        best = np.where(np.isfinite(best), best, h)
        yy, ff, _, _ = self._step(ch, y0, d0, t0, sg, best)
        yy[np.arange(len(ids)), best_coord] = best_bound
        yy = np.clip(yy, lo, hi)
        fr.y[ids] = yy
        ff2 = field(self.atlas, ch, yy, sg, t0)
        fr.d[ids] = ff2.d
        fr.t[ids] = ff2.t
        fr.s[ids] = fr.prev_s[ids] + best

    # -- loops
    def _check_closing(self, fr: _Front, fwd: np.ndarray, dhist, hhist, closing) -> None:
        """Eq. 2 on the pairs (fwd, fwd + 1) that both took a lock step; close those that meet."""
        bwd = fwd + 1
        pair = fwd // 2
        both = np.concatenate([fwd, bwd])
        xyz = self.atlas.points(fr.chart[both], fr.y[both])
        pf, pb = xyz[:len(fwd)], xyz[len(fwd):]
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
        # back to d_0: undo the last lock step of both fronts (and its records)
        for ids in (f, b):
            fr.y[ids], fr.d[ids], fr.t[ids] = fr.prev_y[ids], fr.prev_d[ids], fr.prev_t[ids]
            fr.s[ids], fr.chart[ids] = fr.prev_s[ids], fr.prev_chart[ids]
        # the records of the undone step have not been written yet (recording follows this check)
        # march both by half the along-curve offset, refined by Newton
        y0f, d0f, t0f, cf = fr.y[f].copy(), fr.d[f].copy(), fr.t[f].copy(), fr.chart[f].copy()
        y0b, d0b, t0b, cb = fr.y[b].copy(), fr.d[b].copy(), fr.t[b].copy(), fr.chart[b].copy()
        both = np.concatenate([f, b])
        xyz = self.atlas.points(fr.chart[both], fr.y[both])
        m = len(f)
        sigma = 0.5 * _dot3(xyz[m:] - xyz[:m], t0f)
        for _ in range(self.tol.newton_iterations):
            yf, ff, _, _ = self._step(cf, y0f, d0f, t0f, fr.sgn[f], sigma)
            yb, fb, _, _ = self._step(cb, y0b, d0b, t0b, fr.sgn[b], sigma)
            sigma = sigma + 0.5 * _dot3(fb.r - ff.r, ff.t)
        yf, ff, _, _ = self._step(cf, y0f, d0f, t0f, fr.sgn[f], sigma)
        yb, fb, _, _ = self._step(cb, y0b, d0b, t0b, fr.sgn[b], sigma)
        fr.y[f], fr.d[f], fr.t[f], fr.s[f] = yf, ff.d, ff.t, fr.s[f] + sigma
        fr.y[b], fr.d[b], fr.t[b], fr.s[b] = yb, fb.d, fb.t, fr.s[b] + sigma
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
                yb_in_f[mm] = self.atlas.to_chart(int(c), fb.r[mm])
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
        ids, index, s, y, d, chart, t = (np.concatenate([r[k] for r in self._records]) for k in range(7))
        order = np.lexsort((np.arange(len(ids)), index, ids))
        ids, index, s, y, d, chart, t = (a[order] for a in (ids, index, s, y, d, chart, t))
        # keep the last record written for each (front, index) and only indices below the count
        last = np.ones(len(ids), bool)
        last[:-1] = (ids[1:] != ids[:-1]) | (index[1:] != index[:-1])
        keep = last & (index < fr.count[ids])
        ids, s, y, d, chart, t = ids[keep], s[keep], y[keep], d[keep], chart[keep], t[keep]
        bounds = np.searchsorted(ids, np.arange(2 * len(seeds) + 1))
        sample = self.tol.sample_step * self.diag
        lines = []
        for i in range(len(seeds)):
            parts = []
            for k in (2 * i, 2 * i + 1):
                a, b = bounds[k], bounds[k + 1]
                parts.append(_densify(s[a:b], y[a:b], d[a:b], chart[a:b], t[a:b], sample,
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
            for k, end in ((0, ends[0]), (-1, ends[1])):
                if end == "umbilic" and not self._near_umbilic(xyz[k:k + 1] if k == 0 else xyz[-1:])[0]:
                    self._add_umbilic(uv[k], xyz[k])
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


def _densify(s, y, d, chart, t, step, turn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples (s, y, chart) of one front: its step points plus interpolated points in between,
    so that no gap in s exceeds `step` and no segment turns the tangent t (n, 3) by more than
    `turn` (rad); duplicate points of chart switches are dropped.

    Between two step points the interpolant is the quintic matching y and y' = d at both ends
    and at the neighbouring step point (the previous one, else the next one, in the same chart):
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
    prev_ok[1:] = seg[:-1]
    next_ok = np.zeros(len(ds), bool)
    next_ok[:-1] = seg[1:]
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
    k = len(seg)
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
    """Section 3.3's choices that the paper leaves open (see `build_net`)."""
    min_crossing_angle: float = 30.0  # deg (cell-scaled parameters): a probe seeds only lines crossing it steeper
    family_angle: float = 30.0        # deg: rows (columns) seed a family only if its area-weighted mean
                                      # angle to them is >= this (it crosses them rather than runs along)
    umbilic_clearance: float = 0.02   # cells: automatic lines must keep this far from umbilics
    probe_order: str = "bisection"    # "bisection": middle probe first, then quarters...; "ascending": the paper's
    occupied_margin: float = 1e-3     # cells: a crossing this close to an interval's end does not occupy it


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


class _Seeder:
    """Row-by-row then column-by-column bisection seeding (section 3.3), batched by level."""

    def __init__(self, tracer: Tracer, rows: int, cols: int, min_interval: float,
                 rules: SeedingRules = RULES):
        self.tracer = tracer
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
        self.unit: dict[str, list[np.ndarray]] = {f: [] for f in FAMILIES}     # unit uv of lines
        self.cross: dict[tuple[str, int, int], list[np.ndarray]] = {}          # (fam, kind, index) -> cells
        self.traced = 0
        self.cell_mm = self._cell_sizes()
        self.log: list[tuple] = []
        self.level_no = 0

    # -- geometry in unit coordinates
    def _unit(self, line: Line) -> np.ndarray:
        s, t = self.dom.to_unit(line.uv[:, 0], line.uv[:, 1])
        return np.stack([s, t], -1)

    def _crossings(self, P: np.ndarray, probe: _Probe) -> np.ndarray:
        """Positions, in cells along the probe, where the unit polyline P crosses it."""
        along, across = (0, 1) if probe.kind == 0 else (1, 0)
        d = np.diff(P, axis=0)
        for k in (0, 1):
            if self.per[k]:
                d[:, k] -= np.round(d[:, k])
        cont = np.all(np.abs(d) < 0.25, axis=1)        # seams are unwrapped; pole jumps are skipped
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

    def _occupied(self, x: np.ndarray, probe: _Probe, a: int, b: int) -> bool:
        """Does any crossing x (cells) lie strictly inside the interval (a, b) of node indices?"""
        if len(x) == 0:
            return False
        eps = self.rules.occupied_margin
        if probe.periodic:
            rel = np.mod(x - a, probe.cells)
            return bool(np.any((rel > eps) & (rel < (b - a) - eps)))
        return bool(np.any((x > a + eps) & (x < b - eps)))

    def _crossings_of(self, fam: str, probe: _Probe) -> np.ndarray:
        parts = self.cross.get((fam, probe.kind, probe.index))
        return np.concatenate(parts) if parts else np.empty(0)

    def _register(self, line: Line) -> None:
        P = self._unit(line)
        self.lines.append(line)
        self.unit[line.family].append(P)
        for probe in self.rows + self.cols:
            x = self._crossings(P, probe)
            if len(x):
                self.cross.setdefault((line.family, probe.kind, probe.index), []).append(x)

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

    def _near(self, fam: str, xyz: np.ndarray, radius: np.ndarray, extra: list[np.ndarray] = ()) -> np.ndarray:
        """(n,) True where a line of the family (or one of `extra` (k, 3) polylines) passes
        within `radius` (n,) mm of the points xyz (n, 3)."""
        from scipy.spatial import cKDTree
        data = [ln.xyz for ln in self.lines if ln.family == fam] + list(extra)
        if not data:
            return np.zeros(len(xyz), bool)
        dist, _ = cKDTree(np.concatenate(data)).query(xyz, k=1)
        return dist < radius

    # -- the levels
    def _seed_point(self, probe: _Probe, node: int) -> tuple[float, float]:
        x = _nodes(probe.cells, probe.periodic)[node % probe.cells if probe.periodic else node]
        return (x, probe.pos) if probe.kind == 0 else (probe.pos, x)

    @staticmethod
    def _middle(probe: _Probe, a: int, b: int) -> int:
        """Middle node of (a, b); for open probes an odd length rounds towards the probe's centre."""
        if (b - a) % 2 == 0 or probe.periodic:
            return (a + b) // 2
        lo = (a + b) // 2
        return lo + 1 if (lo + 0.5) < probe.cells / 2 else lo

    def family_angles(self, n: int = 40) -> dict[str, tuple[float, float]]:
        """{family: (mean angle to rows, mean angle to columns)} in degrees, area-weighted over a
        uniform n x n grid, directions in cell-scaled unit coordinates."""
        uu, vv = self.surface.grid(n, n)
        y = np.stack([uu.ravel(), vv.ravel()], -1)
        out = {}
        for fam in FAMILIES:
            sgn = np.full(len(y), float(self.tracer.labels[fam]))
            with np.errstate(invalid="ignore", divide="ignore"):
                f = field(self.tracer.atlas, np.zeros(len(y), int), y, sgn, None)
                area = np.linalg.norm(np.cross(f.ru, f.rv), axis=1)
            du = np.abs(f.d[:, 0] / self.dom.width * self.M)
            dv = np.abs(f.d[:, 1] / self.dom.height * self.N)
            ang = np.degrees(np.arctan2(dv, du))
            ok = np.isfinite(ang) & np.isfinite(area)
            w = area[ok] / area[ok].sum()
            row_angle = float(np.sum(w * ang[ok]))
            out[fam] = (row_angle, 90.0 - row_angle)
        return out

    def probe_angles(self, probes: list[_Probe], fam: str, n: int = 64) -> np.ndarray:
        """Mean angle (deg, 3D-length weighted) at which the family crosses each probe."""
        x = (np.arange(n) + 0.5) / n
        out = np.zeros(len(probes))
        if not probes:
            return out
        pts = np.concatenate([np.stack([x, np.full(n, p.pos)] if p.kind == 0 else [np.full(n, p.pos), x], -1)
                              for p in probes])
        u, v = self.dom.from_unit(pts[:, 0], pts[:, 1])
        y = np.stack([u, v], -1)
        sgn = np.full(len(y), float(self.tracer.labels[fam]))
        with np.errstate(invalid="ignore", divide="ignore"):
            f = field(self.tracer.atlas, np.zeros(len(y), int), y, sgn, None)
        du = np.abs(f.d[:, 0] / self.dom.width * self.M)
        dv = np.abs(f.d[:, 1] / self.dom.height * self.N)
        kind = probes[0].kind
        along, across = (du, dv) if kind == 0 else (dv, du)
        ang = np.degrees(np.arctan2(across, along)).reshape(len(probes), n)
        speed = np.linalg.norm(f.ru if kind == 0 else f.rv, axis=1).reshape(len(probes), n)
        ok = np.isfinite(ang) & np.isfinite(speed)
        w = np.where(ok, speed, 0.0)
        return np.sum(np.where(ok, ang, 0.0) * w, axis=1) / np.maximum(w.sum(axis=1), 1e-300)

    def run(self, console=None) -> list[Line]:
        angles = self.family_angles()
        for kind, probes in ((0, self.rows), (1, self.cols)):
            fams = [f for f in FAMILIES if angles[f][kind] >= self.rules.family_angle]
            lead, rest = [], []
            for fam in fams:
                # probes the family crosses most steeply first (ties: bisection order); the first
                # (lead) probe is bisected on its own, the others then together, level by level
                rank = np.round(self.probe_angles(probes, fam))
                order = np.argsort(-rank, kind="stable")
                lead.append((probes[order[0]], fam, "root"))
                rest += [(probes[k], fam, "root") for k in order[1:]]
            for level in (lead, rest):
                self.level_no = 0
                while level:
                    level = self._level(level)
                    self.level_no += 1
        return self.lines

    def _level(self, level: list) -> list:
        """Seed every interval of one bisection level that no line of its family crosses."""
        cand, nxt = [], []
        for probe, fam, iv in level:
            K = probe.cells
            if iv == "root":
                if probe.periodic:
                    m = K // 2
                    occupied = len(self._crossings_of(fam, probe)) > 0
                    cand.append((probe, fam, m, None, occupied))
                    nxt.append((probe, fam, (m, m + K)))
                    continue
                iv = (0, K)
            a, b = iv
            if b - a < 2:
                continue
            m = self._middle(probe, a, b)
            occupied = self._occupied(self._crossings_of(fam, probe), probe, a, b)
            cand.append((probe, fam, m, (a, b), occupied))
            for half in ((a, m), (m, b)):
                if half[1] - half[0] >= 2:
                    nxt.append((probe, fam, half))
        cand = [c for c in cand if not c[4]]
        if not cand:
            return nxt
        seeds_unit = np.array([self._seed_point(p, m) for p, _, m, _, _ in cand])
        fams = [c[1] for c in cand]
        u, v = self.dom.from_unit(seeds_unit[:, 0], seeds_unit[:, 1])
        seeds = np.stack([u, v], -1)
        seeds_xyz = self.surface.points(u, v)
        radius = self.min_interval * self.cell_mm[np.array([c[0].kind for c in cand])]
        keep = np.ones(len(cand), bool)
        for fam in FAMILIES:
            sel = np.array([f == fam for f in fams])
            if sel.any():
                keep[sel] &= ~self._near(fam, seeds_xyz[sel], radius[sel])
        # the angle rule and bad seeds (umbilics)
        sgn = np.array([self.tracer.labels[f] for f in fams], dtype=float)
        keep &= self._steep(seeds, sgn, [c[0] for c in cand])
        idx = np.flatnonzero(keep)
        if len(idx):
            bad = self.tracer.seed_problems(seeds[idx], sgn[idx])
            if bad:
                keep[idx[list(bad)]] = False
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return nxt
        lines = self.tracer.trace(seeds[idx], [fams[i] for i in idx], check=False)
        self.traced += len(idx)
        # accept in priority order; a candidate loses to lines accepted before it in this batch
        batch: dict[str, list[np.ndarray]] = {f: [] for f in FAMILIES}
        batch_xyz: dict[str, list[np.ndarray]] = {f: [] for f in FAMILIES}
        for j, line in zip(idx, lines):
            probe, fam, m, iv, _ = cand[j]
            if not self._line_ok(line, probe):
                continue
            if batch[fam]:
                if self._near(fam, seeds_xyz[j:j + 1], radius[j:j + 1], batch_xyz[fam])[0]:
                    continue
                if iv is not None:
                    x = np.concatenate([self._crossings(P, probe) for P in batch[fam]])
                    if self._occupied(x, probe, *iv):
                        continue
                elif any(len(self._crossings(P, probe)) for P in batch[fam]):
                    continue
            self._register(line)
            self.log.append((fam, probe.kind, probe.index, iv, m, self.level_no))
            batch[fam].append(self.unit[fam][-1])
            batch_xyz[fam].append(line.xyz)
        return nxt

    def _cell_delta(self, d: np.ndarray) -> np.ndarray:
        """Unit-coordinate differences (n, 2), seam-aware, scaled to cells (x M, x N)."""
        d = d.copy()
        for k in (0, 1):
            if self.per[k]:
                d[:, k] -= np.round(d[:, k])
        return d * np.array([self.M, self.N])

    def _line_ok(self, line: Line, probe: _Probe) -> bool:
        """A line that passes closer than `umbilic_clearance` cells to an umbilic hugs the line
        of curvature through it (a sliver patch); the umbilic's two-sided patch covers that."""
        um = self.tracer.umbilics_xyz
        if not len(um) or self.rules.umbilic_clearance <= 0:
            return True
        dist = np.linalg.norm(line.xyz[:, None, :] - um[None, :, :], axis=2).min()
        return bool(dist >= self.rules.umbilic_clearance * self.cell_mm[probe.kind])

    def _steep(self, seeds: np.ndarray, sgn: np.ndarray, probes: list[_Probe]) -> np.ndarray:
        """The angle rule: the line's direction crosses the probe at >= min_crossing_angle."""
        f = field(self.tracer.atlas, np.zeros(len(seeds), int),
                  seeds, sgn, None)
        du = f.d[:, 0] / self.dom.width * self.M
        dv = f.d[:, 1] / self.dom.height * self.N
        kind = np.array([p.kind for p in probes])
        along = np.where(kind == 0, np.abs(du), np.abs(dv))
        across = np.where(kind == 0, np.abs(dv), np.abs(du))
        ang = np.degrees(np.arctan2(across, along))
        return ~(ang < self.rules.min_crossing_angle)


def build_net(surface: Surface, net_cfg, console=None, *, tracer: Tracer | None = None,
              rules: SeedingRules = RULES) -> Net:
    """The evenly spaced orthogonal net of section 3.3, edited by net.add / net.delete (3.4).

    Seeding, in unit coordinates of the domain, with M = net.cols cells along u and N = net.rows
    cells along v: the grid nodes are s_i = i/M (open u; i = 0 and M are the boundary) or
    (i + 1/2)/M (periodic u), likewise t_j with N. Rows are the node lines t = t_j inside the
    domain, columns s = s_i. Row by row, for each family, the row's node range is bisected
    recursively (the paper's Fig. 3): an interval of >= 2 cells that no line of the family
    crosses gets a seed at its middle node, and both halves are examined at the next level
    (until they are one cell long). Then the same column by column. So along a probe, lines of
    one family are at least one cell apart, and M (N) is the number of cells between them.

    Choices the paper leaves open (`SeedingRules`):
    - a probe only seeds a family where it crosses the probe at >= 30 deg (in cell-scaled
      parameters): lines running along a row are left to the columns, which cross them;
    - a seed closer than `net.min_interval` (unit square distance, seam-aware) to a line of its
      family is skipped (lines that coincide with a probe, e.g. the cyclide's circles);
    - seeds on or next to umbilics are skipped;
    - all seeds of one bisection level, over every row (or column) and both families, are traced
      in one vectorised batch, then accepted in priority order (probe order, then position),
      each candidate dropped if a line accepted before it crosses its interval or runs within
      min_interval of its seed; probes are taken middle first ("bisection" order).
    """
    tracer = tracer or Tracer(surface, tolerance=net_cfg.tolerance)
    seeder = _Seeder(tracer, rows=net_cfg.rows, cols=net_cfg.cols,
                     min_interval=net_cfg.min_interval, rules=rules)
    lines = seeder.run(console)
    net = Net(tuple(lines), tracer.umbilics_uv, tracer.umbilics_xyz, surface.name)
    from .net import edit_net
    net = edit_net(net, surface, add=net_cfg.add, delete=net_cfg.delete, tracer=tracer)
    return Net(net.lines, tracer.umbilics_uv, tracer.umbilics_xyz, surface.name)
