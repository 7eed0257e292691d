"""The paper's table 2 figures on the shipped configs, and Fig. 12's trend.

Each model runs the chain surface -> net -> patches -> flatten -> unfold on its config in
`configs/` (the same calls as `pipeline.stages`), once per module. The required figures are the
paper's (ours must be at least as good), except where the paper's figure is impossible on the
configured geometry (the hyperbolic paraboloid's E_Ang ave: Gauss-Bonnet) or not reached
(the ellipsoid's E_Area, marked xfail with the measured figure). Units: degrees, per cent.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.flatten import flatten_edges
from pipeline.patches import build_patches
from pipeline.surfaces import surface_stage
from pipeline.tracing import build_net
from pipeline.unfold import unfold

_SURFACES: dict = {}
_RUNS: dict = {}


def run(name: str, **net):
    """{"cfg", "net", "patches", "quads"} of configs/<name>.yaml, `net` overriding net: fields."""
    key = (name, tuple(sorted(net.items())))
    if key not in _RUNS:
        cfg, _ = load_config(f"{name}.yaml")
        if net:
            cfg = cfg.model_copy(update={"net": cfg.net.model_copy(update=net)})
        if name not in _SURFACES:
            _SURFACES[name] = surface_stage(cfg).surface
        surface = _SURFACES[name]
        lines = build_net(surface, cfg.net)
        patches = build_patches(surface, lines)
        flat = flatten_edges(surface, patches.unique_edges())
        quads = unfold(patches.patches, flat, max_iterations=cfg.unfold.max_iterations,
                       tolerance=cfg.unfold.tolerance, on_failure="report")
        assert not quads.failures, f"{name}: patches not unfolded: {quads.failures}"
        _RUNS[key] = {"cfg": cfg, "net": lines, "patches": patches, "quads": quads}
    return _RUNS[key]


def figures(r) -> str:
    q = r["quads"]
    return (f"{len(r['patches'])} patches {r['patches'].by_sides}: E_Ang ave {q.e_ang_ave_deg:.4f}, "
            f"max {q.e_ang_max_deg:.4f} deg, E_Area {q.e_area_pct:.4f} %")


def within(count: int, target: int, rel: float = 0.10) -> bool:
    return abs(count - target) <= rel * target


# ---------------------------------------------------------------- ellipsoid a, b, c = 80, 60, 40

def test_ellipsoid_figures():
    """Paper: 182 patches (4 two-sided), E_Ang ave 1.02, max 3.49 deg."""
    r = run("ellipsoid")
    q, counts = r["quads"], r["net"].counts()
    assert (counts["lines_max"], counts["lines_min"]) == (10, 9), figures(r)
    assert len(r["patches"]) == 182 and r["patches"].by_sides.get("2") == 4, figures(r)
    assert q.e_ang_ave_deg <= 1.02, figures(r)
    assert q.e_ang_max_deg <= 3.49, figures(r)
    # not the paper's bound (see the xfail below): the seeding must not lose what it had
    assert q.e_area_pct <= 1.37, figures(r)


@pytest.mark.xfail(strict=True, reason=(
    "not reached: E_Area 1.369 % against the paper's 1.15 %. Every patch here loses about "
    "0.2 x (its integral of K, rad) of its area when unfolded, so E_Area ~ 0.2 x the area-weighted "
    "mean of the patches' curvature; even the best 182-patch net found by moving the 9 + 10 lines "
    "freely (Nelder-Mead) gives 1.317 %"))
def test_ellipsoid_e_area_reaches_the_paper():
    assert run("ellipsoid")["quads"].e_area_pct <= 1.15


# ---------------------------------------------------------------- hyperbolic paraboloid z = x y / c

def paraboloid_abs_curvature(c: float, half_width: float) -> float:
    """Integral of |K| dA (rad) of z = x y / c over |x|, |y| <= half_width, in closed form.

    With W^2 = 1 + (x^2 + y^2)/c^2: E = 1 + y^2/c^2, F = x y / c^2, G = 1 + x^2/c^2, EG - F^2 = W^2,
    L = N = 0, M = 1/(c W), so K = -M^2 / W^2 = -1/(c^2 W^4) and dA = W dx dy. In X = x/c, Y = y/c
    the integral is that of (1 + X^2 + Y^2)^(-3/2), whose value over [0, a]^2 is
    atan(a^2 / sqrt(1 + 2 a^2)) (the solid angle of a square seen from unit height).
    """
    a = half_width / c
    return 4.0 * math.atan(a * a / math.sqrt(1.0 + 2.0 * a * a))


def test_paraboloid_curvature_integral_closed_form_and_quadrature():
    from scipy.integrate import dblquad
    c, h = 100.0, 100.0
    # quadrature of |K| dA from the fundamental forms written out (no project code)
    def density(y, x):
        E, F, G = 1 + y * y / c ** 2, x * y / c ** 2, 1 + x * x / c ** 2
        W = math.sqrt(E * G - F * F)
        M = 1.0 / (c * W)
        return (M * M / (E * G - F * F)) * W
    quad, _ = dblquad(density, -h, h, -h, h, epsabs=1e-12)
    assert paraboloid_abs_curvature(c, h) == pytest.approx(quad, rel=1e-9)
    assert paraboloid_abs_curvature(c, h) == pytest.approx(2 * math.pi / 3, rel=1e-12)


def test_paraboloid_figures_and_the_gauss_bonnet_bound():
    """Paper: 112 patches, E_Ang ave 0.114, max 0.751 deg, E_Area 0.124 %.

    By Gauss-Bonnet the signed corner errors of a patch add up to its integral of K (its edges
    keep their geodesic curvature when flattened); K < 0 everywhere here, so the |errors| over
    all corners add up to at least the integral of |K| over the surface, and
    E_Ang ave >= that / (number of corners). On c = half_width = 100 mm the bound is 0.268 deg
    for 112 quads: the paper's 0.114 is impossible on this geometry (it fits half_width ~ 50 mm,
    bound 0.103 deg). The paper's E_Area 0.124 % is not asserted for the same reason (each
    patch's area loss grows with its integral of K).
    """
    r = run("hyperbolic_paraboloid")
    q = r["quads"]
    cfg = r["cfg"].surface
    assert within(len(r["patches"]), 112), figures(r)
    assert q.e_ang_max_deg <= 0.751, figures(r)
    total = paraboloid_abs_curvature(cfg.c, cfg.half_width)
    corners = int(q.corner_start[-1])
    bound = math.degrees(total) / corners
    assert bound * (1 - 1e-9) <= q.e_ang_ave_deg <= 1.03 * bound, (figures(r), bound)
    # the paper's figure lies below the bound for any count within 112 +- 10 % (4 corners each)
    assert 0.114 < math.degrees(total) / (4 * round(1.1 * 112))
    # ... and above it for the smaller patch |x|, |y| <= 50 mm
    assert math.degrees(paraboloid_abs_curvature(cfg.c, 50.0)) / (4 * 112) <= 0.114


# ---------------------------------------------------------------- ring Dupin cyclide 100, 95, 60

def test_cyclide_figures():
    """Paper: 224 = 16 x 14 patches, E_Ang ave 1.60, max 3.58 deg, E_Area 1.87 %."""
    r = run("dupin_cyclide")
    q, counts = r["quads"], r["net"].counts()
    assert sorted([counts["lines_max"], counts["lines_min"]]) == [14, 16], figures(r)
    assert all(ln.closed for ln in r["net"].lines)
    assert len(r["patches"]) == 224 and r["patches"].by_sides == {"4": 224}, figures(r)
    assert q.e_ang_ave_deg <= 1.60, figures(r)
    assert q.e_ang_max_deg <= 3.58, figures(r)
    assert q.e_area_pct <= 1.87, figures(r)


# ---------------------------------------------------------------- automobile hood

def test_hood_figures():
    """Paper: 118 patches, E_Ang ave 0.399, max 2.95 deg, E_Area 0.664 %."""
    r = run("hood")
    q = r["quads"]
    assert 100 <= len(r["patches"]) <= 140, figures(r)
    assert q.e_ang_ave_deg <= 0.40, figures(r)
    assert q.e_ang_max_deg <= 2.95, figures(r)
    assert q.e_area_pct <= 0.664, figures(r)


# ---------------------------------------------------------------- Fig. 12: error against count

def test_max_angle_error_falls_as_the_patch_count_rises():
    """Fig. 12: the bullet train's nose at about 50, 100 and 300 patches."""
    runs = [run("bullet_train", rows=rows, cols=cols) for rows, cols in ((6, 7), (9, 11), (16, 20))]
    counts = [len(r["patches"]) for r in runs]
    worst = [r["quads"].e_ang_max_deg for r in runs]
    mean = [r["quads"].e_ang_ave_deg for r in runs]
    shown = "; ".join(figures(r) for r in runs)
    assert 35 <= counts[0] <= 70 and 80 <= counts[1] <= 130 and 250 <= counts[2] <= 400, shown
    assert worst[0] > worst[1] > worst[2], shown
    assert worst[2] < 0.5 * worst[0], shown
    assert mean[0] > mean[1] > mean[2], shown
