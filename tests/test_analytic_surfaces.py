"""Analytic surfaces: derivatives against central differences, points against the implicit
equations (written out here, not taken from the classes), inverse round trips, ellipsoid area
against the elliptic-integral closed form, the principal-bounded hyperbolic paraboloid against
its closed forms (lines of curvature, K), parameter validation."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import ellipeinc, ellipkinc

import catalogue
from pipeline.geometry import diffgeo as dg
from pipeline.geometry.analytic import (
    DupinCyclide,
    Ellipsoid,
    HyperbolicParaboloid,
    PrincipalHyperbolicParaboloid,
)

A, B, C = 80.0, 60.0, 40.0
CYC = dict(a=100.0, b=95.0, mu=60.0)
HYPAR = dict(c=100.0, a_half=0.875, b_half=0.5)   # configs/hyperbolic_paraboloid.yaml

# (field, difference direction, field differenced): every derivative of order 1..3 is checked
# as the central difference of the next lower one; mixed ones both ways.
FD_CHECKS = [
    ("r_u", "u", "r"), ("r_v", "v", "r"),
    ("r_uu", "u", "r_u"), ("r_uv", "v", "r_u"), ("r_uv", "u", "r_v"), ("r_vv", "v", "r_v"),
    ("r_uuu", "u", "r_uu"), ("r_uuv", "v", "r_uu"), ("r_uuv", "u", "r_uv"),
    ("r_uvv", "u", "r_vv"), ("r_uvv", "v", "r_uv"), ("r_vvv", "v", "r_vv"),
]


def random_params(surface, n, seed, margin=0.02):
    """n random (u, v) inside the domain, `margin` (fraction) away from open edges."""
    rng = np.random.default_rng(seed)
    d = surface.domain
    mu = 0.0 if surface.periodic[0] else margin
    mv = 0.0 if surface.periodic[1] else margin
    u = rng.uniform(d.u0 + mu * d.width, d.u1 - mu * d.width, n)
    v = rng.uniform(d.v0 + mv * d.height, d.v1 - mv * d.height, n)
    return u, v


def check_derivatives(surface, u, v):
    """Assert every analytic derivative matches the central difference of the one below it."""
    d = surface.domain
    h = 1e-6 * max(d.width, d.height)
    exact = surface.evaluate(u, v, order=3)
    shifted = {
        "u": (surface.evaluate(u + h, v, order=3), surface.evaluate(u - h, v, order=3)),
        "v": (surface.evaluate(u, v + h, order=3), surface.evaluate(u, v - h, order=3)),
    }
    for field, direction, lower in FD_CHECKS:
        plus, minus = shifted[direction]
        fd = (getattr(plus, lower) - getattr(minus, lower)) / (2 * h)
        want = getattr(exact, field)
        assert want.shape == (u.size, 3)
        scale = np.abs(getattr(exact, lower)).max() + np.abs(want).max()
        err = np.abs(fd - want).max()
        assert err <= 1e-7 * scale, f"{surface!r} {field} (d/d{direction} of {lower}): error {err:.3g}"


@pytest.mark.parametrize("name", catalogue.analytic_names())
def test_derivatives_match_central_differences(name):
    surface = catalogue.surfaces()[name]
    u, v = random_params(surface, 40, seed=1)
    check_derivatives(surface, u, v)


@pytest.mark.parametrize("params", [HYPAR, dict(c=35.0, a_half=2.5, b_half=1.5)])
def test_principal_hyperbolic_paraboloid_derivatives(params):
    # not in the catalogue (tests/catalogue.py), so checked here: inside and on the domain's edges
    surface = PrincipalHyperbolicParaboloid(**params)
    u, v = random_params(surface, 40, seed=12, margin=0.0)
    d = surface.domain
    u = np.concatenate([u, [d.u0, d.u1, d.u0, d.u1, 0.0]])
    v = np.concatenate([v, [d.v0, d.v0, d.v1, d.v1, 0.0]])
    check_derivatives(surface, u, v)


@pytest.mark.parametrize("pole_axis", ["x", "y", "z"])
def test_ellipsoid_derivatives_near_poles(pole_axis):
    surface = Ellipsoid(A, B, C, pole_axis=pole_axis)
    rng = np.random.default_rng(2)
    u = rng.uniform(0, 2 * np.pi, 12)
    v = np.repeat([-np.pi / 2 + 1e-3, -np.pi / 2 + 1e-2, np.pi / 2 - 1e-2, np.pi / 2 - 1e-3], 3)
    check_derivatives(surface, u, v)


def test_evaluate_orders_and_shapes():
    for surface in catalogue.surfaces().values():
        u, v = random_params(surface, 7, seed=3)
        d1 = surface.evaluate(u, v, order=1)
        assert d1.r_uu is None and d1.r_uuu is None
        d2 = surface.evaluate(u, v, order=2)
        assert d2.r_uu.shape == (7, 3) and d2.r_uuu is None
        d3 = surface.evaluate(u, v, order=3)
        assert d3.r_vvv.shape == (7, 3)
        np.testing.assert_allclose(d3.r_uv, d2.r_uv, rtol=0, atol=1e-12 * np.abs(d3.r).max())


# ---------------------------------------------------------------- positions

@pytest.mark.parametrize("pole_axis", ["x", "y", "z"])
def test_ellipsoid_points_on_implicit_surface(pole_axis):
    surface = Ellipsoid(A, B, C, pole_axis=pole_axis)
    p = surface.points(*random_params(surface, 200, seed=4))
    np.testing.assert_allclose((p[:, 0] / A) ** 2 + (p[:, 1] / B) ** 2 + (p[:, 2] / C) ** 2, 1.0,
                               rtol=0, atol=1e-13)


def test_ellipsoid_chart_poles_and_equator():
    z_chart, x_chart = Ellipsoid(A, B, C).charts()
    assert (z_chart.pole_axis, x_chart.pole_axis) == ("z", "x")
    np.testing.assert_allclose(z_chart.points([0, 0], [-np.pi / 2, np.pi / 2]),
                               [[0, 0, -C], [0, 0, C]], atol=1e-12)
    np.testing.assert_allclose(x_chart.points([0, 0], [-np.pi / 2, np.pi / 2]),
                               [[-A, 0, 0], [A, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(z_chart.points([0], [0]), [[A, 0, 0]], atol=1e-12)
    # each chart's poles are regular points of the other one
    for chart, other in ((z_chart, x_chart), (x_chart, z_chart)):
        poles = chart.points([0, 0], [-np.pi / 2, np.pi / 2])
        assert np.all(other.chart_quality(*other.inverse(poles)) > 0.99)


def test_normal_orientation_outward():
    for surface in (Ellipsoid(A, B, C), Ellipsoid(A, B, C, pole_axis="x")):
        d = surface.evaluate(*random_params(surface, 50, seed=5), order=1)
        outward = d.r / np.array([A, B, C]) ** 2
        assert np.all(np.einsum("ij,ij->i", np.cross(d.r_u, d.r_v), outward) > 0)


def test_cyclide_points_on_implicit_surface():
    a, b, mu = CYC["a"], CYC["b"], CYC["mu"]
    c = math.sqrt(a * a - b * b)
    surface = DupinCyclide(**CYC)
    p = surface.points(*random_params(surface, 300, seed=6))
    x, y, z = p.T
    lhs = (x * x + y * y + z * z - mu * mu + b * b) ** 2
    rhs = 4 * (a * x - c * mu) ** 2 + 4 * b * b * y * y
    assert np.abs(lhs - rhs).max() <= 1e-12 * lhs.max()
    assert np.abs(surface.implicit(p)).max() <= 1e-12 * lhs.max()
    # on the x axis at u = v = 0: x = a + c - mu (b^2 = a^2 - c^2)
    np.testing.assert_allclose(surface.points([0.0], [0.0]), [[a + c - mu, 0, 0]], atol=1e-12)


def test_cyclide_parameter_lines_are_circles():
    surface = DupinCyclide(**CYC)
    t = np.linspace(0, 2 * np.pi, 9, endpoint=False)
    for fixed in (0.3, 1.7, 4.0):
        for u, v in ((np.full_like(t, fixed), t), (t, np.full_like(t, fixed))):
            p = surface.points(u, v)
            # coplanar: rank-2 differences; concyclic: equidistant from the fitted centre
            q = p - p.mean(axis=0)
            assert np.linalg.svd(q, compute_uv=False)[2] < 1e-9 * np.abs(q).max()
            normal = np.linalg.svd(q)[2][2]
            m = np.column_stack([2 * q, np.ones(len(q))])
            rhs = np.einsum("ij,ij->i", q, q)
            sol = np.linalg.lstsq(np.vstack([m, [*normal, 0]]), np.append(rhs, 0), rcond=None)[0]
            radii = np.linalg.norm(q - sol[:3], axis=1)
            assert np.ptp(radii) < 1e-9 * radii.mean()


def test_hyperbolic_paraboloid_points():
    surface = HyperbolicParaboloid(100.0, 50.0)
    assert surface.domain.u0 == -50.0 and surface.domain.v1 == 50.0
    p = surface.points(*random_params(surface, 50, seed=7))
    np.testing.assert_allclose(p[:, 2], p[:, 0] * p[:, 1] / 100.0, rtol=1e-14, atol=1e-14)


# ---------------------------------------------------------------- hyperbolic paraboloid over lines of curvature

def test_principal_hyperbolic_paraboloid_points():
    c, ah, bh = HYPAR["c"], HYPAR["a_half"], HYPAR["b_half"]
    surface = PrincipalHyperbolicParaboloid(**HYPAR)
    assert (surface.domain.u0, surface.domain.u1, surface.domain.v0, surface.domain.v1) == (-ah, ah, -bh, bh)
    a, b = random_params(surface, 200, seed=13, margin=0.0)
    p = surface.points(a, b)
    np.testing.assert_allclose(p[:, 0], c * np.sinh((a + b) / 2), rtol=1e-14, atol=1e-13)
    np.testing.assert_allclose(p[:, 1], c * np.sinh((a - b) / 2), rtol=1e-14, atol=1e-13)
    np.testing.assert_allclose(p[:, 2], p[:, 0] * p[:, 1] / c, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(p[:, 2], c * (np.cosh(a) - np.cosh(b)) / 2, rtol=1e-13, atol=1e-13)
    assert np.abs(surface.implicit(p)).max() < 1e-12
    # the origin; the corner (a, b) = (a_half, 0) lies on the diagonal x = y
    np.testing.assert_allclose(surface.points([0.0], [0.0]), [[0, 0, 0]], atol=1e-15)
    x = c * math.sinh(ah / 2)
    np.testing.assert_allclose(surface.points([ah], [0.0]), [[x, x, x * x / c]], rtol=1e-14)


def test_principal_hyperbolic_paraboloid_inverse_round_trip():
    surface = PrincipalHyperbolicParaboloid(**HYPAR)
    a, b = random_params(surface, 100, seed=14, margin=0.0)
    ai, bi = surface.inverse(surface.points(a, b))
    np.testing.assert_allclose(ai, a, atol=1e-13)
    np.testing.assert_allclose(bi, b, atol=1e-13)


@pytest.mark.parametrize("params", [HYPAR, dict(c=35.0, a_half=2.5, b_half=1.5)])
def test_principal_hyperbolic_paraboloid_parameter_lines_are_lines_of_curvature(params):
    # F = M = 0 everywhere: both fundamental forms are diagonal in (a, b), so a = const and
    # b = const are the lines of curvature, and the principal directions are r_u and r_v
    surface = PrincipalHyperbolicParaboloid(**params)
    a, b = random_params(surface, 300, seed=15, margin=0.0)
    der = surface.evaluate(a, b)
    ff = dg.fundamental_forms(der)
    np.testing.assert_allclose(ff.F, 0.0, atol=1e-12 * np.max(ff.E + ff.G))
    assert np.abs(ff.M).max() <= 1e-12 * np.abs(np.concatenate([ff.L, ff.N])).max()
    # closed form: E, G = c^2/4 (cosh^2 p + cosh^2 q + sinh^2 a or b), p, q = (a +- b)/2
    c = params["c"]
    chp, chq = np.cosh((a + b) / 2) ** 2, np.cosh((a - b) / 2) ** 2
    np.testing.assert_allclose(ff.E, c * c / 4 * (chp + chq + np.sinh(a) ** 2), rtol=1e-13)
    np.testing.assert_allclose(ff.G, c * c / 4 * (chp + chq + np.sinh(b) ** 2), rtol=1e-13)
    d1, d2 = dg.principal_directions(der)
    for d in (d1, d2):
        # (du, dv) along one parameter axis: |the other component| / metric norm ~ 0
        along = np.minimum(np.abs(d[:, 0]) * np.sqrt(ff.G), np.abs(d[:, 1]) * np.sqrt(ff.E))
        assert along.max() < 1e-9
    along_u = np.abs(d1[:, 0]) * np.sqrt(ff.E) > 0.5
    assert np.all(along_u != (np.abs(d2[:, 0]) * np.sqrt(ff.E) > 0.5))


def test_principal_hyperbolic_paraboloid_curvatures_closed_form():
    # K = -1 / (c^2 W^4), W^2 = 1 + (x^2 + y^2)/c^2; H = -x y / (c^2 W^2)^(3/2) for the upward
    # normal of the Monge patch, so +x y / ... here (this chart's normal points down)
    c = HYPAR["c"]
    surface = PrincipalHyperbolicParaboloid(**HYPAR)
    a, b = random_params(surface, 300, seed=16, margin=0.0)
    der = surface.evaluate(a, b)
    x, y = der.r[:, 0], der.r[:, 1]
    w2 = 1 + (x * x + y * y) / c ** 2
    np.testing.assert_allclose(dg.gaussian_curvature(der), -1 / (c * c * w2 ** 2), rtol=1e-12)
    np.testing.assert_allclose(dg.mean_curvature(der), x * y / (c * c * w2) ** 1.5, rtol=1e-10, atol=1e-16)
    assert np.all(np.cross(der.r_u, der.r_v)[:, 2] < 0)
    # the same surface as the Monge patch at the same points: principal curvatures swap sign
    monge = HyperbolicParaboloid(c, 100.0).evaluate(x, y)
    k1, k2 = dg.principal_curvatures(der)
    m1, m2 = dg.principal_curvatures(monge)
    np.testing.assert_allclose(k1, -m2, rtol=1e-10)
    np.testing.assert_allclose(k2, -m1, rtol=1e-10)
    assert dg.find_umbilics(surface) == []


def test_principal_hyperbolic_paraboloid_area():
    # dA = |r_a x r_b| da db = c^2/2 cosh p cosh q W da db; W^2 = 1 + sinh^2 p + sinh^2 q
    from scipy.integrate import dblquad
    c, ah, bh = HYPAR["c"], HYPAR["a_half"], HYPAR["b_half"]

    def density(b, a):
        p, q = (a + b) / 2, (a - b) / 2
        return c * c / 2 * math.cosh(p) * math.cosh(q) * math.sqrt(1 + math.sinh(p) ** 2 + math.sinh(q) ** 2)

    want, _ = dblquad(density, -ah, ah, -bh, bh, epsabs=1e-9)
    assert PrincipalHyperbolicParaboloid(**HYPAR).area() == pytest.approx(want, rel=1e-10)


def test_periodic_wrap_gives_same_derivatives():
    for name in ("ellipsoid", "dupin_cyclide"):
        surface = catalogue.surfaces()[name]
        u, v = random_params(surface, 10, seed=8)
        d0 = surface.evaluate(u, v, order=3)
        dv = 2 * np.pi if surface.periodic[1] else 0.0
        d1 = surface.evaluate(u + 2 * np.pi, v - dv, order=3)
        for field in ("r", "r_u", "r_vv", "r_uvv"):
            np.testing.assert_allclose(getattr(d1, field), getattr(d0, field), atol=1e-9)


# ---------------------------------------------------------------- inverse, implicit

@pytest.mark.parametrize("pole_axis", ["x", "y", "z"])
def test_ellipsoid_inverse_round_trip(pole_axis):
    surface = Ellipsoid(A, B, C, pole_axis=pole_axis)
    u, v = random_params(surface, 300, seed=9, margin=0.01)
    ui, vi = surface.inverse(surface.points(u, v))
    np.testing.assert_allclose(vi, v, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (ui - u))), 0.0, atol=1e-11)
    assert np.all((ui >= 0) & (ui < 2 * np.pi))
    # other direction: points from another chart map onto the same 3D points
    other = Ellipsoid(A, B, C, pole_axis="z" if pole_axis != "z" else "x")
    p = other.points(u, v)
    np.testing.assert_allclose(surface.points(*surface.inverse(p)), p, atol=1e-11)


def test_hyperbolic_paraboloid_inverse_round_trip():
    surface = HyperbolicParaboloid(100.0, 100.0)
    u, v = random_params(surface, 50, seed=10)
    ui, vi = surface.inverse(surface.points(u, v))
    np.testing.assert_allclose(ui, u, atol=1e-12)
    np.testing.assert_allclose(vi, v, atol=1e-12)


def test_ellipsoid_implicit_gradient_and_hessian():
    surface = Ellipsoid(A, B, C)
    rng = np.random.default_rng(11)
    p = rng.normal(scale=50.0, size=(20, 3))
    np.testing.assert_allclose(surface.implicit(p),
                               (p[:, 0] / A) ** 2 + (p[:, 1] / B) ** 2 + (p[:, 2] / C) ** 2 - 1, atol=1e-14)
    h = 1e-4
    grad, hess = surface.implicit_gradient(p), surface.implicit_hessian(p)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (surface.implicit(p + e) - surface.implicit(p - e)) / (2 * h)
        np.testing.assert_allclose(grad[:, k], fd, rtol=1e-7, atol=1e-12)
        fd2 = (surface.implicit_gradient(p + e) - surface.implicit_gradient(p - e)) / (2 * h)
        np.testing.assert_allclose(hess[:, :, k], fd2, rtol=1e-7, atol=1e-12)


# ---------------------------------------------------------------- area

def ellipsoid_area(a, b, c):
    """Closed form for a >= b >= c (Legendre): 2 pi c^2 + 2 pi a b / sin(phi) (E sin^2 + F cos^2)."""
    phi = math.acos(c / a)
    m = (a * a * (b * b - c * c)) / (b * b * (a * a - c * c))
    s = math.sin(phi)
    return 2 * math.pi * c * c + 2 * math.pi * a * b / s * (
        ellipeinc(phi, m) * s * s + ellipkinc(phi, m) * math.cos(phi) ** 2)


@pytest.mark.parametrize("pole_axis", ["z", "x"])
@pytest.mark.parametrize("abc", [(A, B, C), (100.0, 95.0, 20.0)])
def test_ellipsoid_area_closed_form(pole_axis, abc):
    surface = Ellipsoid(*abc, pole_axis=pole_axis)
    want = ellipsoid_area(*abc)
    assert surface.area() == pytest.approx(want, rel=1e-6)


def test_ellipsoid_area_formula_sanity():
    # the closed form itself: a sphere of radius 50 (limit) and the catalogue ellipsoid
    assert ellipsoid_area(50.0, 50.0 - 1e-9, 50.0 - 2e-9) == pytest.approx(4 * math.pi * 2500, rel=1e-8)


# ---------------------------------------------------------------- validation

@pytest.mark.parametrize("make, match", [
    (lambda: Ellipsoid(0.0, 1.0, 1.0), "a must be"),
    (lambda: Ellipsoid(1.0, -1.0, 1.0), "b must be"),
    (lambda: Ellipsoid(1.0, 1.0, float("nan")), "c must be"),
    (lambda: Ellipsoid(3.0, 2.0, 1.0, pole_axis="w"), r"pole_axis must be one of \['x', 'y', 'z'\]"),
    (lambda: HyperbolicParaboloid(0.0, 10.0), "c must be"),
    (lambda: HyperbolicParaboloid(10.0, float("inf")), "half_width must be"),
    (lambda: PrincipalHyperbolicParaboloid(0.0, 1.0, 1.0), "c must be"),
    (lambda: PrincipalHyperbolicParaboloid(100.0, -1.0, 1.0), "a_half must be"),
    (lambda: PrincipalHyperbolicParaboloid(100.0, 1.0, float("nan")), "b_half must be"),
    (lambda: DupinCyclide(100.0, 100.0, 60.0), "b must be < a"),
    (lambda: DupinCyclide(100.0, 95.0, 20.0), r"mu must lie in \(c, a\)"),
    (lambda: DupinCyclide(100.0, 95.0, 100.0), r"mu must lie in \(c, a\)"),
    (lambda: DupinCyclide(-1.0, 95.0, 60.0), "a must be"),
])
def test_invalid_parameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_names_and_periodicity():
    s = catalogue.surfaces()
    assert (s["ellipsoid"].name, s["hyperbolic_paraboloid"].name, s["dupin_cyclide"].name) == (
        "ellipsoid", "hyperbolic_paraboloid", "dupin_cyclide")
    assert s["ellipsoid"].periodic == (True, False)
    assert s["dupin_cyclide"].periodic == (True, True)
    assert s["hyperbolic_paraboloid"].periodic == (False, False)
    principal = PrincipalHyperbolicParaboloid(**HYPAR)
    assert principal.name == "hyperbolic_paraboloid" and principal.periodic == (False, False)
