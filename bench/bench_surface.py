"""Surface evaluation: 10^6 points with order=2 derivatives, vectorised vs a per-point loop.

The baseline is a plain-Python loop over points with `math` (the closed forms written out per
point, no numpy), the fastest honest per-point code. It is timed on `BASELINE_POINTS` points and
scaled linearly to `POINTS`; each row says so (baseline_scaled_from) and reports the largest
difference between the two results on the baseline's points (max_abs_diff_mm).
"""
from __future__ import annotations

import math

import numpy as np

from bench.common import median_seconds, row
from pipeline.geometry.analytic import DupinCyclide, Ellipsoid

POINTS = 10 ** 6
BASELINE_POINTS = 10 ** 4
SEED = 0


def _ellipsoid_point(a: float, b: float, c: float, u: float, v: float):
    """r, r_u, r_v, r_uu, r_uv, r_vv of the z-chart ellipsoid at one point (tuples, mm)."""
    cu, su, cv, sv = math.cos(u), math.sin(u), math.cos(v), math.sin(v)
    return ((a * cv * cu, b * cv * su, c * sv),
            (-a * cv * su, b * cv * cu, 0.0),
            (-a * sv * cu, -b * sv * su, c * cv),
            (-a * cv * cu, -b * cv * su, 0.0),
            (a * sv * su, -b * sv * cu, 0.0),
            (-a * cv * cu, -b * cv * su, -c * sv))


def _cyclide_point(a: float, b: float, c: float, mu: float, u: float, v: float):
    """r, r_u, r_v, r_uu, r_uv, r_vv of the ring Dupin cyclide at one point, by the quotient rule."""
    cu, su, cv, sv = math.cos(u), math.sin(u), math.cos(v), math.sin(v)
    # numerator N = (Nx, Ny, Nz) and denominator D with their partial derivatives
    n = ((mu * c - mu * a * cu * cv + b * b * cu, a * b * su - b * mu * su * cv, b * c * cu * sv - b * mu * sv),
         (mu * a * su * cv - b * b * su, a * b * cu - b * mu * cu * cv, -b * c * su * sv),
         (mu * a * cu * sv, b * mu * su * sv, b * c * cu * cv - b * mu * cv),
         (mu * a * cu * cv - b * b * cu, -a * b * su + b * mu * su * cv, -b * c * cu * sv),
         (-mu * a * su * sv, b * mu * cu * sv, -b * c * su * cv),
         (mu * a * cu * cv, b * mu * su * cv, -b * c * cu * sv + b * mu * sv))
    d, d_u, d_v = a - c * cu * cv, c * su * cv, c * cu * sv
    d_uu, d_uv, d_vv = c * cu * cv, -c * su * sv, c * cu * cv
    r = tuple(x / d for x in n[0])
    r_u = tuple((x - y * d_u) / d for x, y in zip(n[1], r))
    r_v = tuple((x - y * d_v) / d for x, y in zip(n[2], r))
    r_uu = tuple((x - 2 * p * d_u - y * d_uu) / d for x, p, y in zip(n[3], r_u, r))
    r_uv = tuple((x - p * d_v - q * d_u - y * d_uv) / d for x, p, q, y in zip(n[4], r_u, r_v, r))
    r_vv = tuple((x - 2 * q * d_v - y * d_vv) / d for x, q, y in zip(n[5], r_v, r))
    return r, r_u, r_v, r_uu, r_uv, r_vv


def _loop(point_fn, params, u, v):
    return [point_fn(*params, ui, vi) for ui, vi in zip(u.tolist(), v.tolist())]


def _max_diff(loop_result, der) -> float:
    fields = (der.r, der.r_u, der.r_v, der.r_uu, der.r_uv, der.r_vv)
    loop = np.array(loop_result)  # (n, 6, 3)
    return float(max(np.abs(loop[:, k] - f).max() for k, f in enumerate(fields)))


def _case(model: str, surface, point_fn, params) -> dict:
    rng = np.random.default_rng(SEED)
    d = surface.domain
    u = rng.uniform(d.u0, d.u1, POINTS)
    v = rng.uniform(d.v0, d.v1, POINTS)
    ours = median_seconds(lambda: surface.evaluate(u, v, order=2), repeat=3)
    ub, vb = u[:BASELINE_POINTS], v[:BASELINE_POINTS]
    base = median_seconds(lambda: _loop(point_fn, params, ub, vb), repeat=3)
    diff = _max_diff(_loop(point_fn, params, ub, vb), surface.evaluate(ub, vb, order=2))
    return row("surface", model, ours, baseline="python per-point loop (math)",
               baseline_seconds=base * POINTS / BASELINE_POINTS, points=POINTS, order=2,
               baseline_scaled_from=BASELINE_POINTS, max_abs_diff_mm=diff)


def run() -> list[dict]:
    ellipsoid = Ellipsoid(80.0, 60.0, 40.0)
    cyclide = DupinCyclide(100.0, 95.0, 60.0)
    return [
        _case("ellipsoid a=80 b=60 c=40", ellipsoid, _ellipsoid_point, (80.0, 60.0, 40.0)),
        _case("dupin_cyclide a=100 b=95 mu=60", cyclide, _cyclide_point,
              (cyclide.a, cyclide.b, cyclide.c, cyclide.mu)),
    ]
