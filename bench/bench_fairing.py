"""Fairing (eq. 1) of the hood: our sparse normal-equation solve against a dense least-squares
baseline of the same system, both in this process.

Model: configs/surfaces/hood.json sampled 60 x 60, 24 x 24 bicubic control points, the
paper's lambda_f = 0.01 (Table 2), once clean and once with seeded noise (0.2 % of the
diagonal along z). The baseline builds the stacked system [A / sqrt(N); sqrt(lambda / N_ref) C]
densely (A: collocation by scipy's BSpline, C: thin-plate rows at Gauss points, 4 per span)
and solves it with numpy.linalg.lstsq; both then measure E_D the same way.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.interpolate import BSpline

from bench.common import median_seconds, row
from pipeline.fairing import REFERENCE_POINTS, closest_points, fair, sample_grid
from pipeline.geometry.bspline import BSplineSurface, clamped_uniform_knots, load_control_net

ROOT = Path(__file__).resolve().parent.parent
HOOD = ROOT / "configs" / "surfaces" / "hood.json"
SAMPLES, CONTROL, DEGREE, LAMBDA = (60, 60), (24, 24), 3, 0.01


def _dense_basis(knots, x, nu):
    n = len(knots) - DEGREE - 1
    return BSpline(knots, np.eye(n), DEGREE)(x, nu=nu)


def baseline_fair(q: np.ndarray, lambda_f: float) -> tuple[BSplineSurface, float, float]:
    """Dense lstsq of the same objective; returns the surface and E_D ave, max (%)."""
    n_v, n_u = q.shape[:2]
    n_cu, n_cv = CONTROL
    ku, kv = clamped_uniform_knots(n_cu, DEGREE), clamped_uniform_knots(n_cv, DEGREE)
    us, vs = np.linspace(0, 1, n_u), np.linspace(0, 1, n_v)
    a = np.kron(_dense_basis(kv, vs, 0), _dense_basis(ku, us, 0))  # (N, n_cv n_cu)
    g, gw = np.polynomial.legendre.leggauss(DEGREE + 1)

    def nodes(knots):
        br = np.unique(knots)
        lo, hi = br[:-1, None], br[1:, None]
        return ((lo + hi) / 2 + (hi - lo) / 2 * g).ravel(), ((hi - lo) / 2 * gw).ravel()

    xu, wu = nodes(ku)
    xv, wv = nodes(kv)
    bu = [_dense_basis(ku, xu, k) for k in range(3)]
    bv = [_dense_basis(kv, xv, k) for k in range(3)]
    sw = np.sqrt(np.outer(wv, wu).ravel())[:, None]
    rows = [sw * np.kron(bv[0], bu[2]), np.sqrt(2) * sw * np.kron(bv[1], bu[1]), sw * np.kron(bv[2], bu[0])]
    n = n_u * n_v
    lhs = np.vstack([a / np.sqrt(n)] + [np.sqrt(lambda_f / REFERENCE_POINTS) * r for r in rows])
    rhs = np.vstack([q.reshape(-1, 3) / np.sqrt(n), np.zeros((lhs.shape[0] - n, 3))])
    sol, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    surface = BSplineSurface(sol.reshape(n_cv, n_cu, 3).transpose(1, 0, 2), ku, kv, (DEGREE, DEGREE))
    uu, vv = np.meshgrid(us, vs)
    pts = q.reshape(-1, 3)
    dist, _, _ = closest_points(surface, pts, uu.ravel(), vv.ravel())
    diag = np.linalg.norm(np.ptp(pts, axis=0))
    return surface, 100 * dist.mean() / diag, 100 * dist.max() / diag


def run() -> list[dict]:
    hood = load_control_net(HOOD)
    clean = sample_grid(hood, SAMPLES)
    diag = np.linalg.norm(np.ptp(clean.reshape(-1, 3), axis=0))
    noisy = clean.copy()
    noisy[..., 2] += np.random.default_rng(2024).normal(0, 0.002 * diag, SAMPLES[::-1])
    rows = []
    for label, q in (("hood", clean), ("hood + noise 0.2%", noisy)):
        ours = fair(q, lambda_f=LAMBDA, control_points=CONTROL, degree=DEGREE)
        base_surface, base_ave, base_max = baseline_fair(q, LAMBDA)
        t_ours = median_seconds(lambda: fair(q, lambda_f=LAMBDA, control_points=CONTROL, degree=DEGREE))
        t_base = median_seconds(lambda: baseline_fair(q, LAMBDA), repeat=3)
        diff = float(np.abs(ours.surface.control_points - base_surface.control_points).max())
        rows.append(row("fairing", f"{label} {SAMPLES[0]}x{SAMPLES[1]}->{CONTROL[0]}x{CONTROL[1]}",
                        t_ours, "dense lstsq (numpy)", t_base, lambda_f=LAMBDA,
                        e_d_ave_pct=ours.e_d_ave_pct, e_d_max_pct=ours.e_d_max_pct,
                        baseline_e_d_max_pct=float(base_max), control_point_diff_mm=diff))
    return rows


if __name__ == "__main__":
    for r in run():
        print(r)
