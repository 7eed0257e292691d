"""Fairing (paper eq. 1): exact reproduction, the lambda_f trade-off, E_D, normalisation."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import GeometryError
from pipeline.fairing import (FairingResult, bending_energy, closest_points, fair, sample_grid,
                              thin_plate_matrix)
from pipeline.geometry.bspline import BSplineSurface, clamped_uniform_knots, load_control_net

ROOT = Path(__file__).resolve().parent.parent
HOOD = ROOT / "configs" / "surfaces" / "hood.json"


@pytest.fixture(scope="module")
def hood() -> BSplineSurface:
    return load_control_net(HOOD)


@pytest.fixture(scope="module")
def bumpy_hood(hood) -> np.ndarray:
    """The hood sampled 60 x 60 with seeded noise of 0.2 % of its diagonal along z."""
    q = sample_grid(hood, (60, 60))
    diag = np.linalg.norm(np.ptp(q.reshape(-1, 3), axis=0))
    rng = np.random.default_rng(20240611)
    q = q.copy()
    q[..., 2] += rng.normal(0.0, 0.002 * diag, q.shape[:2])
    return q


def test_lambda_zero_reproduces_a_surface_of_the_spline_space():
    rng = np.random.default_rng(3)
    g = np.linspace(0, 1, 24)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    ctrl = np.stack([400 * uu, 300 * vv, 60 * np.sin(4 * uu) * np.cos(3 * vv)], axis=2)
    ctrl += rng.normal(0, 2.0, ctrl.shape)
    truth = BSplineSurface.uniform(ctrl, name="truth")
    result = fair(sample_grid(truth, (60, 60)), lambda_f=0.0, control_points=(24, 24))
    assert isinstance(result, FairingResult)
    assert result.e_d_max_pct < 1e-6
    assert np.abs(result.surface.control_points - ctrl).max() < 1e-6
    assert result.surface.domain.u0 == 0 and result.surface.domain.v1 == 1


def test_bending_energy_of_a_quadratic_is_exact():
    # R = (u, v, a u^2 + b u v + c v^2) scaled: F_s = 4 a^2 + 2 b^2 + 4 c^2 (times 1 for x, y)
    a, b, c = 30.0, -12.0, 18.0
    u, v = np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 1, 30))
    q = np.stack([200 * u, 150 * v, a * u ** 2 + b * u * v + c * v ** 2], axis=2)
    result = fair(q, lambda_f=0.0, control_points=(8, 8))
    expected = 4 * a ** 2 + 2 * b ** 2 + 4 * c ** 2
    assert result.bending_energy == pytest.approx(expected, rel=1e-9)
    assert bending_energy(result.surface) == pytest.approx(expected, rel=1e-9)


def test_thin_plate_matrix_matches_quadrature_of_a_random_surface():
    rng = np.random.default_rng(8)
    ctrl = rng.normal(0, 10, (9, 7, 3))
    surf = BSplineSurface.uniform(ctrl)
    k = thin_plate_matrix(surf.knots_u, 3, surf.knots_v, 3)
    flat = ctrl.transpose(1, 0, 2).reshape(-1, 3)
    exact = float(np.einsum("ic,ic->", flat, k @ flat))
    # independent check: composite midpoint rule with cells aligned to the knots (6 x 4 spans),
    # where the error is c h^2 exactly: Richardson extrapolation from n = 240 and 480 cells
    def midpoint(n):
        g = (np.arange(n) + 0.5) / n
        uu, vv = np.meshgrid(g, g)
        d = surf.evaluate(uu.ravel(), vv.ravel(), order=2)
        return np.mean((d.r_uu ** 2).sum(1) + 2 * (d.r_uv ** 2).sum(1) + (d.r_vv ** 2).sum(1))

    approx = (4 * midpoint(480) - midpoint(240)) / 3
    assert exact == pytest.approx(approx, rel=1e-7)


def test_raising_lambda_trades_bending_energy_for_distance(bumpy_hood):
    lambdas = [0.0, 0.001, 0.01, 0.1, 1.0]
    results = [fair(bumpy_hood, lambda_f=lam) for lam in lambdas]
    energy = [r.bending_energy for r in results]
    e_d = [r.e_d_ave_pct for r in results]
    fit = [r.fit_rms_mm for r in results]
    assert all(a > b for a, b in zip(energy, energy[1:])), energy
    assert all(a < b for a, b in zip(e_d, e_d[1:])), e_d
    assert all(a < b for a, b in zip(fit, fit[1:])), fit
    assert all(r.e_d_max_pct >= r.e_d_ave_pct for r in results)


def test_fairing_removes_noise_and_keeps_the_shape(hood, bumpy_hood):
    clean = sample_grid(hood, (60, 60))
    diag = np.linalg.norm(np.ptp(clean.reshape(-1, 3), axis=0))
    noisy_error = np.abs(bumpy_hood - clean).max() / diag
    faired = fair(bumpy_hood, lambda_f=0.01)
    error = np.abs(sample_grid(faired.surface, (60, 60)) - clean).max() / diag
    assert error < noisy_error / 2
    # on the clean hood, the paper's lambda_f = 0.01 moves the surface by about 0.01 % of the diagonal
    smooth = fair(clean, lambda_f=0.01)
    assert 1e-4 < smooth.e_d_ave_pct < 0.05 and smooth.e_d_max_pct < 0.3


def test_lambda_means_the_same_at_any_size_and_grid_density(hood):
    base = fair(sample_grid(hood, (60, 60)), lambda_f=0.05, control_points=(16, 16))
    scaled = fair(sample_grid(hood.scaled(0.01), (60, 60)), lambda_f=0.05, control_points=(16, 16))
    assert scaled.e_d_ave_pct == pytest.approx(base.e_d_ave_pct, rel=1e-6)
    assert np.allclose(scaled.surface.control_points, base.surface.control_points * 0.01, atol=1e-9)
    for n in (40, 120):
        other = fair(sample_grid(hood, (n, n)), lambda_f=0.05, control_points=(16, 16))
        assert other.e_d_ave_pct == pytest.approx(base.e_d_ave_pct, rel=0.1)
        shift = np.abs(other.surface.control_points - base.surface.control_points).max()
        assert shift < 1e-3 * base.bbox_diagonal_mm  # < 0.1 % of the size


def test_e_d_is_the_closest_point_distance():
    # points at a known distance from a cylinder (exact rational surface)
    r0, height = 50.0, 80.0
    arc = np.array([[r0, 0.0], [r0, r0], [0.0, r0]])
    ctrl = np.array([[[x, y, 0.0], [x, y, height]] for x, y in arc])
    w = np.array([[1.0, 1.0], [math.sqrt(0.5)] * 2, [1.0, 1.0]])
    cyl = BSplineSurface(ctrl, [0, 0, 0, 1, 1, 1], [0, 0, 1, 1], (2, 1), w)
    rng = np.random.default_rng(1)
    ang, z = rng.uniform(0.1, 1.4, 300), rng.uniform(5, 75, 300)
    offset = rng.uniform(-3, 3, 300)
    pts = np.stack([(r0 + offset) * np.cos(ang), (r0 + offset) * np.sin(ang), z], axis=1)
    # start far from the feet: u0 = 0.5, v0 = 0.5 for all
    dist, u, v = closest_points(cyl, pts, np.full(300, 0.5), np.full(300, 0.5))
    assert np.allclose(dist, np.abs(offset), atol=1e-9)
    foot = cyl.points(u, v)
    assert np.allclose(np.arctan2(foot[:, 1], foot[:, 0]), ang, atol=1e-9)


def test_e_d_is_measured_against_the_bbox_diagonal():
    u, v = np.meshgrid(np.linspace(0, 1, 20), np.linspace(0, 1, 20))
    q = np.stack([300 * u, 400 * v, np.zeros_like(u)], axis=2)
    q[10, 10, 2] = 5.0  # one spike, 5 mm off the plane
    result = fair(q, lambda_f=1e6, control_points=(6, 6))  # stiff: (nearly) the plane
    diag = math.sqrt(300 ** 2 + 400 ** 2 + 5 ** 2)
    assert result.bbox_diagonal_mm == pytest.approx(diag)
    assert result.e_d_max_pct == pytest.approx(100 * 5.0 / diag, rel=0.02)
    assert result.distances_mm.shape == (20, 20)
    assert result.report() == {"lambda_f": 1e6, "e_d_ave_pct": result.e_d_ave_pct,
                               "e_d_max_pct": result.e_d_max_pct}


def test_sample_grid_layout(hood):
    q = sample_grid(hood, (7, 5))
    assert q.shape == (5, 7, 3)  # (n_v, n_u, 3)
    assert np.allclose(q[0, 0], hood.points([0], [0])[0])
    assert np.allclose(q[0, -1], hood.points([1], [0])[0])  # along a row, u increases
    assert np.allclose(q[-1, 0], hood.points([0], [1])[0])


@pytest.mark.parametrize("kwargs, message", [
    ({"lambda_f": -1.0}, "lambda_f must be"),
    ({"lambda_f": 0.0, "control_points": (30, 30)}, "at least as many samples as control points"),
    ({"lambda_f": 0.1, "control_points": (3, 8)}, "needs at least 4 control points"),
])
def test_bad_fairing_requests(kwargs, message):
    q = np.zeros((20, 20, 3))
    q[..., 0], q[..., 1] = np.meshgrid(np.arange(20.0), np.arange(20.0))
    with pytest.raises(GeometryError, match=message):
        fair(q, **kwargs)


def test_q_must_be_a_finite_grid():
    with pytest.raises(GeometryError, match="shape"):
        fair(np.zeros((10, 3)), lambda_f=0.1)
    q = np.zeros((6, 6, 3))
    q[2, 2, 0] = np.nan
    with pytest.raises(GeometryError, match="non-finite"):
        fair(q, lambda_f=0.1)


def test_knots_of_the_faired_surface_are_clamped_uniform(bumpy_hood):
    result = fair(bumpy_hood, lambda_f=0.01, control_points=(20, 14))
    assert result.surface.shape == (20, 14)
    assert np.array_equal(result.surface.knots_u, clamped_uniform_knots(20, 3))
    assert np.array_equal(result.surface.knots_v, clamped_uniform_knots(14, 3))
