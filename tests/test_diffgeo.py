"""Differential geometry against closed forms that share no code with pipeline.geometry.diffgeo:
ellipsoid curvatures (axis points, K and H from the implicit form, ellipsoidal coordinates) and
umbilics, Goldman's implicit-surface curvatures for the Dupin cyclide, the Monge-patch closed
form for z = x y / c, and laws every principal frame obeys."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import catalogue
from pipeline.errors import GeometryError
from pipeline.geometry import diffgeo as dg
from pipeline.geometry.analytic import DupinCyclide, Ellipsoid, HyperbolicParaboloid

A, B, C = 80.0, 60.0, 40.0
CYC = dict(a=100.0, b=95.0, mu=60.0)


def random_params(surface, n, seed, margin=0.02):
    rng = np.random.default_rng(seed)
    d = surface.domain
    mu = 0.0 if surface.periodic[0] else margin
    mv = 0.0 if surface.periodic[1] else margin
    return (rng.uniform(d.u0 + mu * d.width, d.u1 - mu * d.width, n),
            rng.uniform(d.v0 + mv * d.height, d.v1 - mv * d.height, n))


def tangent(der, d):
    """(n, 3) tangent r_u du + r_v dv of (n, 2) parameter directions."""
    return der.r_u * d[:, :1] + der.r_v * d[:, 1:]


# ---------------------------------------------------------------- ellipsoid

AXIS_POINTS = [  # point, principal curvature magnitudes (the outward normal makes them negative)
    ((A, 0, 0), (A / B ** 2, A / C ** 2)), ((-A, 0, 0), (A / B ** 2, A / C ** 2)),
    ((0, B, 0), (B / A ** 2, B / C ** 2)), ((0, -B, 0), (B / A ** 2, B / C ** 2)),
    ((0, 0, C), (C / A ** 2, C / B ** 2)), ((0, 0, -C), (C / A ** 2, C / B ** 2)),
]


@pytest.mark.parametrize("point, magnitudes", AXIS_POINTS)
def test_ellipsoid_axis_point_curvatures(point, magnitudes):
    checked = 0
    for pole_axis in ("z", "x", "y"):
        surface = Ellipsoid(A, B, C, pole_axis=pole_axis)
        u, v = surface.inverse(np.array([point]))
        if surface.chart_quality(u, v)[0] < 0.5:
            continue  # the point is a pole of this chart
        k1, k2 = dg.principal_curvatures(surface.evaluate(u, v))
        assert k1[0] == pytest.approx(-min(magnitudes), rel=1e-12), pole_axis
        assert k2[0] == pytest.approx(-max(magnitudes), rel=1e-12), pole_axis
        checked += 1
    assert checked == 2


@pytest.mark.parametrize("pole_axis", ["z", "x"])
def test_ellipsoid_gaussian_and_mean_curvature_closed_form(pole_axis):
    # with h = |(x/a^2, y/b^2, z/c^2)|: K = 1/(a b c)^2 / h^4, H = (|p|^2 - a^2 - b^2 - c^2) / (2 (a b c)^2 h^3)
    surface = Ellipsoid(A, B, C, pole_axis=pole_axis)
    u, v = random_params(surface, 200, seed=20, margin=0.05)
    der = surface.evaluate(u, v)
    p = der.r
    h = np.linalg.norm(p / np.array([A, B, C]) ** 2, axis=1)
    abc2 = (A * B * C) ** 2
    np.testing.assert_allclose(dg.gaussian_curvature(der), 1 / (abc2 * h ** 4), rtol=1e-10)
    want_h = (np.einsum("ij,ij->i", p, p) - A * A - B * B - C * C) / (2 * abc2 * h ** 3)
    np.testing.assert_allclose(dg.mean_curvature(der), want_h, rtol=1e-10)
    k1, k2 = dg.principal_curvatures(der)
    np.testing.assert_allclose(k1 * k2, 1 / (abc2 * h ** 4), rtol=1e-9)
    np.testing.assert_allclose(k1 + k2, 2 * want_h, rtol=1e-10)


def ellipsoidal_coordinates(p):
    """(n, 2) the two confocal coordinates through points p on the ellipsoid (DESIGN.md)."""
    aa, bb, cc = A * A, B * B, C * C
    x2, y2, z2 = (p * p).T
    s = aa + bb + cc - (x2 + y2 + z2)
    q = aa * bb + bb * cc + cc * aa - x2 * (bb + cc) - y2 * (aa + cc) - z2 * (aa + bb)
    root = np.sqrt(np.maximum(s * s / 4 - q, 0))
    return np.stack([s / 2 - root, s / 2 + root], -1)


@pytest.mark.parametrize("pole_axis", ["z", "x"])
def test_ellipsoid_principal_directions_follow_confocal_coordinates(pole_axis):
    # along a line of curvature one ellipsoidal coordinate stays constant
    surface = Ellipsoid(A, B, C, pole_axis=pole_axis)
    u, v = random_params(surface, 300, seed=21, margin=0.05)
    keep = (dg.umbilicity(surface.evaluate(u, v)) > 0.01) & (surface.chart_quality(u, v) > 0.2)
    u, v = u[keep], v[keep]
    d1, d2 = dg.principal_directions(surface.evaluate(u, v))
    # coordinates behave like B + O(y^2) near y = 0, so differences need a step well above noise
    eps = 1e-3
    for d in (d1, d2):
        plus = ellipsoidal_coordinates(surface.points(u + eps * d[:, 0], v + eps * d[:, 1]))
        minus = ellipsoidal_coordinates(surface.points(u - eps * d[:, 0], v - eps * d[:, 1]))
        rate = np.abs(plus - minus) / (2 * eps)  # per mm of arc: d is metric-normalised
        assert np.all(rate.min(axis=1) < 1e-6 * rate.max(axis=1))
    # and the two families keep different coordinates
    p1 = ellipsoidal_coordinates(surface.points(u + eps * d1[:, 0], v + eps * d1[:, 1]))
    m1 = ellipsoidal_coordinates(surface.points(u - eps * d1[:, 0], v - eps * d1[:, 1]))
    p2 = ellipsoidal_coordinates(surface.points(u + eps * d2[:, 0], v + eps * d2[:, 1]))
    m2 = ellipsoidal_coordinates(surface.points(u - eps * d2[:, 0], v - eps * d2[:, 1]))
    assert np.all(np.argmin(np.abs(p1 - m1), 1) != np.argmin(np.abs(p2 - m2), 1))


def ellipsoid_umbilics_truth(a, b, c):
    x = a * math.sqrt((a * a - b * b) / (a * a - c * c))
    z = c * math.sqrt((b * b - c * c) / (a * a - c * c))
    return np.array([[sx * x, 0, sz * z] for sx in (1, -1) for sz in (1, -1)])


def assert_same_points(found, want, rel):
    assert len(found) == len(want), f"found {len(found)} points, want {len(want)}"
    scale = np.abs(want).max()
    for w in want:
        dist = np.linalg.norm(found - w, axis=1)
        assert dist.min() <= rel * scale, f"no point near {w}: closest at {dist.min():.3g} mm"


@pytest.mark.parametrize("pole_axis", ["z", "x"])
def test_ellipsoid_four_umbilics(pole_axis):
    surface = Ellipsoid(A, B, C, pole_axis=pole_axis)
    found = dg.find_umbilics(surface)
    xyz = surface.points(*np.array(found).T)
    want = ellipsoid_umbilics_truth(A, B, C)
    assert_same_points(xyz, want, rel=1e-6)
    for (x, y, z), (x0, _, z0) in zip(sorted(map(tuple, xyz)), sorted(map(tuple, want))):
        assert abs(x - x0) <= 1e-6 * abs(x0) and abs(z - z0) <= 1e-6 * abs(z0) and abs(y) < 1e-9
    assert np.all(dg.umbilicity(surface.evaluate(*np.array(found).T)) < 1e-20)


@pytest.mark.parametrize("abc, want", [
    ((60.0, 60.0, 40.0), [[0, 0, 40.0], [0, 0, -40.0]]),   # oblate: umbilics at the z-chart poles
    ((80.0, 40.0, 40.0), [[80.0, 0, 0], [-80.0, 0, 0]]),   # prolate: at the x-chart poles
])
@pytest.mark.parametrize("pole_axis", ["z", "x"])
def test_spheroid_umbilics_at_chart_poles(abc, want, pole_axis):
    surface = Ellipsoid(*abc, pole_axis=pole_axis)
    found = dg.find_umbilics(surface)
    # a spheroid's umbilics are double roots: sqrt(machine precision) is the attainable accuracy
    assert_same_points(surface.points(*np.array(found).T), np.array(want), rel=1e-6)


def test_sphere_raises():
    with pytest.raises(GeometryError, match="umbilic almost everywhere"):
        dg.find_umbilics(Ellipsoid(50.0, 50.0, 50.0))


# ---------------------------------------------------------------- Dupin cyclide

def cyclide_implicit_derivatives(p, a, b, mu):
    """Gradient (n, 3) and Hessian (n, 3, 3) of (|p|^2 - mu^2 + b^2)^2 - 4 (a x - c mu)^2 - 4 b^2 y^2."""
    c = math.sqrt(a * a - b * b)
    q = np.einsum("ij,ij->i", p, p) - mu * mu + b * b
    grad = 4 * q[:, None] * p
    grad[:, 0] -= 8 * a * (a * p[:, 0] - c * mu)
    grad[:, 1] -= 8 * b * b * p[:, 1]
    hess = 8 * p[:, :, None] * p[:, None, :] + 4 * q[:, None, None] * np.eye(3)
    hess[:, 0, 0] -= 8 * a * a
    hess[:, 1, 1] -= 8 * b * b
    return grad, hess


def goldman_curvatures(grad, hess):
    """K and H of an implicit surface (Goldman 2005), H for the normal grad / |grad|."""
    g2 = np.einsum("ij,ij->i", grad, grad)
    bordered = np.zeros((len(grad), 4, 4))
    bordered[:, :3, :3] = hess
    bordered[:, :3, 3] = grad
    bordered[:, 3, :3] = grad
    k = -np.linalg.det(bordered) / g2 ** 2
    h = (np.einsum("ni,nij,nj->n", grad, hess, grad) - g2 * np.trace(hess, axis1=1, axis2=2)) / (2 * g2 ** 1.5)
    return k, h


def test_goldman_formulas_on_a_sphere():
    p = np.array([[30.0, 40.0, 0.0], [0.0, 0.0, -50.0]])
    k, h = goldman_curvatures(2 * p, np.broadcast_to(2 * np.eye(3), (2, 3, 3)))
    np.testing.assert_allclose(k, 1 / 2500)
    np.testing.assert_allclose(h, -1 / 50)


@pytest.mark.parametrize("params", [CYC, dict(a=100.0, b=60.0, mu=90.0), dict(a=50.0, b=40.0, mu=35.0)])
def test_cyclide_curvatures_match_implicit_form(params):
    surface = DupinCyclide(**params)
    u, v = random_params(surface, 300, seed=22)
    der = surface.evaluate(u, v)
    grad, hess = cyclide_implicit_derivatives(der.r, params["a"], params["b"], params["mu"])
    k_want, h_want = goldman_curvatures(grad, hess)
    n = dg.unit_normal(der)
    side = np.sign(np.einsum("ij,ij->i", n, grad))
    # the parametric normal is +-grad/|grad|
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", n, grad)) / np.linalg.norm(grad, axis=1), 1, atol=1e-10)
    scale = np.abs(h_want).max()
    np.testing.assert_allclose(dg.gaussian_curvature(der), k_want, rtol=1e-7, atol=1e-9 * scale ** 2)
    np.testing.assert_allclose(dg.mean_curvature(der), side * h_want, rtol=1e-7, atol=1e-9 * scale)


def test_cyclide_has_no_umbilics():
    assert dg.find_umbilics(DupinCyclide(**CYC)) == []
    assert dg.find_umbilics(DupinCyclide(a=100.0, b=60.0, mu=90.0)) == []


def test_cyclide_principal_directions_are_parameter_lines():
    surface = DupinCyclide(**CYC)
    u, v = random_params(surface, 200, seed=23)
    d1, d2 = dg.principal_directions(surface.evaluate(u, v))
    for d in (d1, d2):
        small = np.minimum(np.abs(d[:, 0]), np.abs(d[:, 1])) / np.abs(d).max(axis=1)
        assert small.max() < 1e-9
    # one family along u = const, the other along v = const at every point
    assert np.all((np.abs(d1[:, 0]) > np.abs(d1[:, 1])) != (np.abs(d2[:, 0]) > np.abs(d2[:, 1])))


# ---------------------------------------------------------------- hyperbolic paraboloid

@pytest.mark.parametrize("c", [100.0, 35.0])
def test_hyperbolic_paraboloid_closed_form(c):
    # Monge patch z = f(x, y) = x y / c: f_x = y/c, f_y = x/c, f_xy = 1/c, f_xx = f_yy = 0;
    # K = -f_xy^2 / W^4 = -c^2 / (c^2 + x^2 + y^2)^2, H = -f_x f_y f_xy / W^3 = -x y / (c^2 + x^2 + y^2)^1.5
    surface = HyperbolicParaboloid(c, 100.0)
    x, y = random_params(surface, 300, seed=24, margin=0.0)
    der = surface.evaluate(x, y)
    rho = c * c + x * x + y * y
    np.testing.assert_allclose(dg.gaussian_curvature(der), -c * c / rho ** 2, rtol=1e-12)
    np.testing.assert_allclose(dg.mean_curvature(der), -x * y / rho ** 1.5, rtol=1e-10, atol=1e-16)
    k1, k2 = dg.principal_curvatures(der)
    h, k = -x * y / rho ** 1.5, -c * c / rho ** 2
    np.testing.assert_allclose(k1, h + np.sqrt(h * h - k), rtol=1e-10)
    np.testing.assert_allclose(k2, h - np.sqrt(h * h - k), rtol=1e-10)
    assert dg.find_umbilics(surface) == []


def test_hyperbolic_paraboloid_directions_follow_asinh_lines():
    # lines of curvature: asinh(x/c) +- asinh(y/c) = const
    c = 100.0
    surface = HyperbolicParaboloid(c, 100.0)
    x, y = random_params(surface, 200, seed=25)
    d1, d2 = dg.principal_directions(surface.evaluate(x, y))
    eps = 1e-4

    def phis(px, py):
        return np.stack([np.arcsinh(px / c) + np.arcsinh(py / c), np.arcsinh(px / c) - np.arcsinh(py / c)], -1)

    kept = []
    for d in (d1, d2):
        rate = np.abs(phis(x + eps * d[:, 0], y + eps * d[:, 1]) - phis(x - eps * d[:, 0], y - eps * d[:, 1]))
        assert np.all(rate.min(axis=1) < 1e-7 * rate.max(axis=1))
        kept.append(np.argmin(rate, axis=1))
    assert np.all(kept[0] != kept[1])


# ---------------------------------------------------------------- laws of the principal frame

def check_principal_frame(surface, u, v):
    der = surface.evaluate(u, v)
    ff = dg.fundamental_forms(der)
    k1, k2 = dg.principal_curvatures(ff)
    d1, d2 = dg.principal_directions(ff)
    scale = np.maximum(np.abs(k1), np.abs(k2))
    assert np.all(k1 >= k2)
    t1, t2 = tangent(der, d1), tangent(der, d2)
    n = dg.unit_normal(der)
    np.testing.assert_allclose(np.linalg.norm(t1, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(t2, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(dg.metric_norm(ff, d1[:, 0], d1[:, 1]), 1, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t1, t2), 0, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", np.cross(t1, t2), n), 1, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t1, n), 0, atol=1e-12)
    # eigenvectors of the shape operator I^-1 II, built here from E..N
    first = np.stack([np.stack([ff.E, ff.F], -1), np.stack([ff.F, ff.G], -1)], -2)
    second = np.stack([np.stack([ff.L, ff.M], -1), np.stack([ff.M, ff.N], -1)], -2)
    weingarten = np.linalg.solve(first, second)
    np.testing.assert_allclose(dg.shape_operator(ff), weingarten, rtol=1e-12, atol=1e-15)
    for d, k in ((d1, k1), (d2, k2)):
        image = np.einsum("nij,nj->ni", weingarten, d)
        np.testing.assert_allclose(dg.metric_norm(ff, *(image - k[:, None] * d).T), 0, atol=1e-8 * scale.max())
        np.testing.assert_allclose(dg.normal_curvature(ff, d[:, 0], d[:, 1]), k, rtol=1e-9, atol=1e-9 * scale.max())
    # the principal curvatures are the eigenvalues of I^-1 II
    eig = np.sort(np.linalg.eigvals(weingarten).real, axis=1)
    np.testing.assert_allclose(eig[:, 1], k1, atol=1e-9 * scale.max())
    np.testing.assert_allclose(eig[:, 0], k2, atol=1e-9 * scale.max())
    um = dg.umbilicity(ff)
    assert np.all((um >= 0) & (um <= 2 + 1e-12))


@pytest.mark.parametrize("name", catalogue.names())
def test_principal_frame_laws(name):
    surface = catalogue.surfaces()[name]
    u, v = random_params(surface, 300, seed=26)
    if hasattr(surface, "chart_quality"):
        keep = surface.chart_quality(u, v) > 0.05
        u, v = u[keep], v[keep]
    check_principal_frame(surface, u, v)


@settings(max_examples=60, deadline=None)
@given(u=st.floats(-10, 10), v=st.floats(-10, 10), mu=st.floats(35, 99))
def test_principal_frame_laws_cyclide_property(u, v, mu):
    check_principal_frame(DupinCyclide(100.0, 95.0, mu), np.array([u]), np.array([v]))


def test_principal_directions_at_an_umbilic_are_a_frame():
    surface = Ellipsoid(A, B, C)
    found = np.array(dg.find_umbilics(surface))
    der = surface.evaluate(found[:, 0], found[:, 1])
    d1, d2 = dg.principal_directions(der)
    t1, t2 = tangent(der, d1), tangent(der, d2)
    assert np.all(np.isfinite(d1)) and np.all(np.isfinite(d2))
    np.testing.assert_allclose(np.linalg.norm(t1, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t1, t2), 0, atol=1e-9)


# ---------------------------------------------------------------- curves on the surface

def test_geodesic_curvature_of_sphere_latitudes():
    r = 50.0
    sphere = Ellipsoid(r, r, r)
    lat = np.array([-1.2, -0.5, 0.0, 0.4, 1.3])
    der = sphere.evaluate(np.full(5, 0.7), lat)
    one, zero = np.ones(5), np.zeros(5)
    # latitude circle traversed with u' = 1: kg = tan(lat) / r, kn = -1/r (outward normal)
    np.testing.assert_allclose(dg.geodesic_curvature(der, one, zero, zero, zero), np.tan(lat) / r, atol=1e-14)
    np.testing.assert_allclose(dg.geodesic_curvature(der, 3 * one, zero, zero, zero), np.tan(lat) / r, atol=1e-14)
    np.testing.assert_allclose(dg.normal_curvature(der, one, zero), -1 / r)
    # meridians are geodesics
    np.testing.assert_allclose(dg.geodesic_curvature(der, zero, one, zero, zero), 0, atol=1e-15)


def test_rulings_of_the_hyperbolic_paraboloid_are_straight():
    surface = HyperbolicParaboloid(100.0, 100.0)
    x, y = random_params(surface, 20, seed=27)
    der = surface.evaluate(x, y)
    one, zero = np.ones(20), np.zeros(20)
    for d in ((one, zero), (zero, one)):
        np.testing.assert_allclose(dg.geodesic_curvature(der, *d, zero, zero), 0, atol=1e-15)
        np.testing.assert_allclose(dg.normal_curvature(der, *d), 0, atol=1e-15)


def test_geodesic_curvature_matches_a_3d_finite_difference():
    # curve (u, v) = (t, 0.3 + 0.5 sin 2t) on the cyclide; r', r'' by differences of positions,
    # the normal from the implicit gradient
    surface = DupinCyclide(**CYC)
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    h = 1e-4

    def curve(s):
        return surface.points(s, 0.3 + 0.5 * np.sin(2 * s))

    p0, pp, pm = curve(t), curve(t + h), curve(t - h)
    r1, r2 = (pp - pm) / (2 * h), (pp - 2 * p0 + pm) / h ** 2
    grad, _ = cyclide_implicit_derivatives(p0, **CYC)
    der = surface.evaluate(t, 0.3 + 0.5 * np.sin(2 * t))
    side = np.sign(np.einsum("ij,ij->i", dg.unit_normal(der), grad))
    n = side[:, None] * grad / np.linalg.norm(grad, axis=1)[:, None]
    want = np.einsum("ij,ij->i", np.cross(r1, r2), n) / np.linalg.norm(r1, axis=1) ** 3
    got = dg.geodesic_curvature(der, np.ones_like(t), np.cos(2 * t), np.zeros_like(t), -2 * np.sin(2 * t))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())


def test_fundamental_forms_need_second_order():
    surface = Ellipsoid(A, B, C)
    with pytest.raises(ValueError, match="order >= 2"):
        dg.fundamental_forms(surface.evaluate([0.1], [0.2], order=1))
