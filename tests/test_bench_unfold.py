"""The baselines of bench/bench_unfold.py (bench/unfold_baselines.py) are right, so the speedups
compare like with like.

Truth: the pipeline's own unfolding (the baseline must reach the same minima with its own
F_ang code and scipy solvers), interior angles measured on random polygons (the fan formulas
of eqs. 13-21 written independently), and the 3D meshes' own lengths and areas (LSCM).
Models: the ellipsoid (four-sided, split two-sided and five-cornered patches) and the hood
(three- and five-sided patches), each built once for the module.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))   # bench/ is not installed

from bench import unfold_baselines as ub  # noqa: E402
from bench.bench_unfold import config_model  # noqa: E402
from pipeline.patch_types import iso_grid_patches  # noqa: E402
from tests.developable import Cylinder  # noqa: E402
from pipeline.unfold import fan_angles, quad_angles, unfold  # noqa: E402


@pytest.fixture(scope="module")
def model():
    """name -> (surface, patches, flat, quads, scipy baseline result), built once."""
    runs: dict = {}

    def get(name: str):
        if name not in runs:
            surface, patches, flat, kw = config_model(name)
            quads = unfold(patches, flat, on_failure="report", **kw)
            runs[name] = (surface, patches, flat, quads, ub.scipy_unfold(patches, flat))
        return runs[name]

    return get


def _interior(V):
    u = np.roll(V, -1, 0) - V
    w = np.roll(V, 1, 0) - V
    return np.mod(np.arctan2(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0], (u * w).sum(-1)), 2 * math.pi)


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


# ---------------------------------------------------------------- the F_ang formulas

def test_fan_formulas_give_the_polygons_angles_and_the_pipelines():
    """On random star-shaped (mostly concave) polygons, with their fan angles measured from the
    vertices, the baseline's Psi (eqs. 13-21) are the interior angles (mod 2 pi: a negative
    theta_0 moves a whole turn to the next corner), sum to (N - 2) pi and equal the
    pipeline's `fan_angles`."""
    rng = np.random.default_rng(7)
    checked = concave = 0
    for _ in range(400):
        N = int(rng.integers(5, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, N))
        r = rng.uniform(0.3, 1.0, N)
        V = np.c_[r * np.cos(ang), r * np.sin(ang)]
        if _cross(V[N - 2] - V[N - 3], V[N - 1] - V[N - 3]) <= 0:
            continue        # the last triangle runs clockwise: not this labelling's polygon
        s = np.linalg.norm(np.roll(V, -1, 0) - V, axis=1)
        theta = [math.atan2(_cross(V[i + 1] - V[i], V[N - 1] - V[i]), (V[i + 1] - V[i]) @ (V[N - 1] - V[i]))
                 for i in range(N - 3)]
        psi = np.array(ub.fan_psi(theta, list(s)))
        geo = _interior(V)
        assert np.abs(np.mod(psi - geo + np.pi, 2 * np.pi) - np.pi).max() < 1e-9
        assert abs(psi.sum() - (N - 2) * np.pi) < 1e-9
        ref = fan_angles(np.array([theta]), s[None])[0][0]
        assert np.abs(psi - ref).max() < 1e-9
        checked += 1
        concave += bool((geo > np.pi).any())
    assert checked > 200 and concave > 100


def test_quad_formulas_equal_the_pipelines():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b, c, d = rng.uniform(5, 50, 4)
        iv = ub.quad_interval(a, b, c, d)
        if iv is None:
            continue
        t0 = rng.uniform(*iv)
        ref = quad_angles(np.array([t0]), *(np.array([x]) for x in (a, b, c, d)))[0][0]
        assert np.abs(np.array(ub.quad_psi(t0, a, b, c, d)) - ref).max() < 1e-9


# ---------------------------------------------------------------- the scipy baseline

def test_scipy_baseline_reaches_the_pipelines_angles_on_the_ellipsoid(model):
    """All 182 patches (four-sided, two-sided split into four with pi at the split points,
    five-cornered): the same omega to 1e-6 rad, corner polygons and outlines to 1e-4 mm, and
    the same E_Ang / E_Area."""
    _, patches, flat, quads, base = model("ellipsoid")
    assert not quads.failures and base.failures == 0
    sides = {p.sides for p in patches}
    assert 2 in sides and {p.n for p in patches} >= {4, 5}
    for k, (p, b) in enumerate(zip(patches, base.quads)):
        q = quads.quad(k)
        omega = np.array(b.psi) + ub.prepare(p, flat).delta
        assert np.abs(omega - q.omega).max() < 1e-6, f"patch {p.id} ({p.n} corners, sides {p.sides})"
        if p.n == 4:     # theta_0 itself: the polygon angle at corner 0
            assert abs(b.psi[0] - (q.omega[0] - ub.prepare(p, flat).delta[0])) < 1e-6
        assert np.abs(b.corners - q.corners).max() < 1e-4
        assert b.outline.shape == q.outline.shape and np.abs(b.outline - q.outline).max() < 1e-4
        assert b.f_ang <= float(((q.omega - q.target) ** 2).sum()) * (1 + 1e-6) + 1e-14
    assert base.e_ang_ave_deg == pytest.approx(quads.e_ang_ave_deg, rel=1e-6)
    assert base.e_ang_max_deg == pytest.approx(quads.e_ang_max_deg, rel=1e-6)
    assert base.e_area_pct == pytest.approx(quads.e_area_pct, rel=1e-6)


def test_fan_baseline_optimum_equals_the_pipelines_on_the_hoods_five_sided_patches(model):
    """The hood's 5-sided patches by Nelder-Mead on the baseline's own F_ang: the same F_ang
    (relative 1e-6) and omega (1e-6 rad) as the pipeline's Newton; a stationary point (no
    descent along any fan angle)."""
    _, patches, flat, quads, base = model("hood")
    fans = [k for k, p in enumerate(patches) if p.n == 5]
    assert len(fans) >= 5
    for k in fans:
        q, b = quads.quad(k), base.quads[k]
        F_ours = float(((q.omega - q.target) ** 2).sum())
        assert b.ok
        assert b.f_ang == pytest.approx(F_ours, rel=1e-6, abs=1e-14)
        prep = ub.prepare(patches[k], flat)
        assert np.abs(np.array(b.psi) + prep.delta - q.omega).max() < 1e-6
    # three-sided: the chord triangle, the same in both
    for k in (k for k, p in enumerate(patches) if p.n == 3):
        assert np.abs(np.array(base.quads[k].psi) + ub.prepare(patches[k], flat).delta
                      - quads.quad(k).omega).max() < 1e-12


def test_fan_baseline_minimum_is_stationary(model):
    """F_ang of the baseline at its fan optimum does not drop along +-1e-5 rad in any theta."""
    _, patches, flat, _, _ = model("hood")
    for p in (p for p in patches if p.n == 5):
        prep = ub.prepare(p, flat)
        est = [t - d for t, d in zip(prep.target, prep.delta)]
        roll = ub._fan_order(prep.s, est, 5)[0]
        g = [(j + roll) % 5 for j in range(5)]
        sr, dr, tr = ([x[i] for i in g] for x in (prep.s, prep.delta, prep.target))
        psi, F, ok = ub.solve_fan(prep.s, prep.delta, prep.target, roll)
        assert ok
        V = ub.polygon([psi[i] for i in g], sr)
        theta = [math.atan2(_cross(V[i + 1] - V[i], V[4] - V[i]), (V[i + 1] - V[i]) @ (V[4] - V[i]))
                 for i in range(2)]
        F0 = ub.fan_objective(theta, sr, dr, tr)
        assert F0 == pytest.approx(F, rel=1e-9, abs=1e-15)
        for j in range(2):
            for h in (1e-5, -1e-5):
                t = list(theta)
                t[j] += h
                assert ub.fan_objective(t, sr, dr, tr) >= F0 - 1e-15


# ---------------------------------------------------------------- the mesh baseline

def test_lscm_on_hood_patches_keeps_lengths_within_5_percent(model):
    """Meshes of some hood patches (3, 4 and 5 sides): their 3D area is the patches' within
    0.1 %, all boundary samples in the mesh; LSCM's boundary lengths stay within 5 % of 3D
    and its corner angles within 0.5 degrees of the same polyline's in 3D."""
    pytest.importorskip("igl")
    surface, patches, _, _, _ = model("hood")
    pick = [p for p in patches if p.n == 3][:2] + [p for p in patches if p.n == 5][:2] + patches[:6:2]
    meshes = ub.build_meshes(surface, pick, target_vertices=150)
    for p, (X, F, loop, corners, _) in zip(pick, meshes):
        assert len(corners) == p.n and 50 < len(X) < 400
        assert np.all(np.isin(loop, F))
        assert ub.tri_area(X, F).sum() == pytest.approx(p.area_3d_mm2, rel=1e-3)
    res = ub.mesh_unfold(pick, meshes, "lscm")
    assert math.isfinite(res.edge_len_err_max_pct) and res.edge_len_err_max_pct < 5.0
    assert res.e_ang_disc_max_deg < 0.5 and res.flipped == 0
    assert res.mesh_area_err_pct < 0.1 and math.isfinite(res.e_area_pct)


def test_lscm_is_exact_on_a_developable_patch():
    """A cylinder patch (developable): LSCM keeps lengths, areas and angles to the mesh's
    accuracy, so the figures measure the method, not the measuring."""
    pytest.importorskip("igl")
    surf = Cylinder(40.0)
    patch = iso_grid_patches(surf, [0.0, 1.0], [0.0, 40.0], samples=33)[0]
    meshes = ub.build_meshes(surf, [patch], target_vertices=150)
    res = ub.mesh_unfold([patch], meshes, "lscm")
    assert res.edge_len_err_max_pct < 0.05 and res.e_area_pct < 0.05
    assert res.e_ang_max_deg < 0.05 and res.e_ang_disc_max_deg < 0.05
