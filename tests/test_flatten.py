"""Flattening of edges: lengths, geodesic curvature, offsets, splitting (paper 3.1, 4.1, 4.2, 5.1).

Ground truth shares nothing with the code under test: closed forms on the torus and sphere,
ellipsoidal coordinates for the ellipsoid's lines of curvature (DESIGN.md), the circles of the
Dupin cyclide (and of its offsets), and a finite-difference offset surface.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.interpolate import make_interp_spline

from pipeline.errors import GeometryError
from pipeline.flatten import corner_angles, flatten_edges, offset_derivatives, split_edge
from pipeline.geometry.analytic import DupinCyclide, Ellipsoid
from pipeline.geometry.surface import Derivatives, Domain, Surface
from pipeline.patch_types import Edge, iso_grid_patches, unique_edges

REL = 1e-9  # the length contract: 2D and 3D lengths agree to this, relative


# ---------------------------------------------------------------- test-local surfaces

class Torus(Surface):
    """((R + r cos v) cos u, (R + r cos v) sin u, r sin v); outward normal; exact derivatives."""
    name = "torus"
    periodic = (True, True)
    domain = Domain(0.0, 2 * math.pi, 0.0, 2 * math.pi)

    def __init__(self, R: float, r: float):
        self.R, self.r = R, r

    def _evaluate(self, u, v, order):
        R, r = self.R, self.r
        cu, su, cv, sv = np.cos(u), np.sin(u), np.cos(v), np.sin(v)
        z = np.zeros_like(u)
        w = R + r * cv
        d = {"r": np.c_[w * cu, w * su, r * sv], "r_u": np.c_[-w * su, w * cu, z],
             "r_v": np.c_[-r * sv * cu, -r * sv * su, r * cv]}
        if order >= 2:
            d.update(r_uu=np.c_[-w * cu, -w * su, z], r_uv=np.c_[r * sv * su, -r * sv * cu, z],
                     r_vv=np.c_[-r * cv * cu, -r * cv * su, -r * sv])
        if order >= 3:
            d.update(r_uuu=np.c_[w * su, -w * cu, z], r_uuv=np.c_[r * sv * cu, r * sv * su, z],
                     r_uvv=np.c_[r * cv * su, -r * cv * cu, z], r_vvv=np.c_[r * sv * cu, r * sv * su, -r * cv])
        return Derivatives(**d)


class Sphere(Surface):
    """R (cos v cos u, cos v sin u, sin v); outward normal."""
    name = "sphere"
    periodic = (True, False)
    domain = Domain(0.0, 2 * math.pi, -math.pi / 2, math.pi / 2)

    def __init__(self, R: float):
        self.R = R

    def _evaluate(self, u, v, order):
        R = self.R
        cu, su, cv, sv = np.cos(u), np.sin(u), np.cos(v), np.sin(v)
        z = np.zeros_like(u)
        d = {"r": R * np.c_[cv * cu, cv * su, sv], "r_u": R * np.c_[-cv * su, cv * cu, z],
             "r_v": R * np.c_[-sv * cu, -sv * su, cv]}
        if order >= 2:
            d.update(r_uu=R * np.c_[-cv * cu, -cv * su, z], r_uv=R * np.c_[sv * su, -sv * cu, z],
                     r_vv=R * np.c_[-cv * cu, -cv * su, -sv])
        if order >= 3:
            d.update(r_uuu=R * np.c_[cv * su, -cv * cu, z], r_uuv=R * np.c_[sv * cu, sv * su, z],
                     r_uvv=R * np.c_[cv * su, -cv * cu, z], r_vvv=R * np.c_[sv * cu, sv * su, -cv])
        return Derivatives(**d)

    def uv_of(self, xyz):
        return np.c_[np.arctan2(xyz[:, 1], xyz[:, 0]), np.arcsin(np.clip(xyz[:, 2] / self.R, -1, 1))]


class FDOffset(Surface):
    """r + t n of a base surface with derivatives by 4th-order central differences (test truth)."""
    name = "fd_offset"

    def __init__(self, base: Surface, t: float, h: float = 1e-3):
        self.base, self.t, self.h = base, t, h
        self.domain, self.periodic = base.domain, base.periodic

    def _point(self, u, v):
        der = self.base.evaluate(u, v, order=1)
        n = np.cross(der.r_u, der.r_v)
        return der.r + self.t * n / np.linalg.norm(n, axis=1)[:, None]

    def _evaluate(self, u, v, order):
        h = self.h
        f = {(i, j): self._point(u + i * h, v + j * h) for i in range(-2, 3) for j in range(-2, 3)}
        c1 = {-2: 1 / 12, -1: -8 / 12, 1: 8 / 12, 2: -1 / 12}
        c2 = {-2: -1 / 12, -1: 16 / 12, 0: -30 / 12, 1: 16 / 12, 2: -1 / 12}
        r_u = sum(c * f[i, 0] for i, c in c1.items()) / h
        r_v = sum(c * f[0, j] for j, c in c1.items()) / h
        d = {"r": f[0, 0], "r_u": r_u, "r_v": r_v}
        if order >= 2:
            d["r_uu"] = sum(c * f[i, 0] for i, c in c2.items()) / h ** 2
            d["r_vv"] = sum(c * f[0, j] for j, c in c2.items()) / h ** 2
            d["r_uv"] = sum(ci * cj * f[i, j] for i, ci in c1.items() for j, cj in c1.items()) / h ** 2
        return Derivatives(**d)


def _planar_length(points: np.ndarray, s: np.ndarray) -> float:
    """Length of the planar curve measured independently: a quintic spline through its samples."""
    spl = make_interp_spline(s, points, k=5)
    x, w = np.polynomial.legendre.leggauss(10)
    a, b = s[:-1, None], s[1:, None]
    t = (a + (x + 1) * (b - a) / 2).ravel()
    speed = np.linalg.norm(spl(t, 1), axis=1).reshape(len(a), -1)
    return float(((speed @ w) * (b - a)[:, 0] / 2).sum())


CYCLIDE = DupinCyclide(100.0, 95.0, 60.0)


# ---------------------------------------------------------------- closed forms

def test_torus_parallel_closed_form():
    """A parallel v = v0: kg = sin v0 / (R + r cos v0); flattened to a circle of radius 1/kg."""
    R, r, v0, du = 100.0, 40.0, 0.7, 1.2
    torus = Torus(R, r)
    e = Edge(1, np.c_[np.linspace(0.3, 0.3 + du, 40), np.full(40, v0)], "max")
    f = flatten_edges(torus, [e])
    w = R + r * math.cos(v0)
    turn = math.sin(v0) * du
    rho = w / math.sin(v0)
    assert f.length[0] == pytest.approx(w * du, rel=1e-13)
    assert f.turning[0] == pytest.approx(turn, rel=1e-12)
    assert np.linalg.norm(f.chord[0]) == pytest.approx(2 * rho * math.sin(turn / 2), rel=1e-13)
    # turning left: the chord is left of the start tangent, the curve right of the chord
    assert f.phi[0] == pytest.approx([-turn / 2, turn / 2], rel=1e-12)
    assert f.segment_area[0] == pytest.approx(rho ** 2 / 2 * (turn - math.sin(turn)), rel=1e-10)
    # every returned sample lies on the circle of radius rho centred at (0, rho)
    assert np.allclose(np.linalg.norm(f.curve(1) - [0.0, rho], axis=1), rho, rtol=1e-13)
    # turned around, the same curve turns right
    back = flatten_edges(torus, [Edge(2, e.uv[::-1], "max")])
    assert back.turning[0] == pytest.approx(-turn, rel=1e-12)


def test_meridian_is_geodesic():
    """Meridians of a surface of revolution are geodesics: kg = 0, a straight planar image."""
    f = flatten_edges(Torus(100.0, 40.0), [Edge(1, np.c_[np.full(30, 0.5), np.linspace(-0.4, 1.0, 30)], "min")])
    assert f.length[0] == pytest.approx(40.0 * 1.4, rel=1e-13)
    assert abs(f.turning[0]) < 1e-12
    assert np.linalg.norm(f.chord[0]) == pytest.approx(f.length[0], rel=1e-13)
    assert np.abs(f.curve(1)[:, 1]).max() < 1e-10


def _circle_on_sphere(R, axis, rho, t0, t1, m):
    """Points of the circle at angular radius rho about the unit `axis` on a sphere of radius R."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    p = np.cross(axis, [0.0, 0.0, 1.0])
    p /= np.linalg.norm(p)
    q = np.cross(axis, p)
    t = np.linspace(t0, t1, m)[:, None]
    return R * (math.cos(rho) * axis + math.sin(rho) * (np.cos(t) * p + np.sin(t) * q))


@pytest.mark.parametrize("rho", [math.pi / 2, 0.6])
def test_tilted_circle_on_sphere(rho):
    """Not an iso-parameter curve, so u'' and v'' matter: a great circle (rho = pi/2) is a
    geodesic (straight image); a small circle has kg = cot(rho) / R (a planar circle)."""
    R = 50.0
    sphere = Sphere(R)
    xyz = _circle_on_sphere(R, [0.3, -0.4, 0.8], rho, 0.2, 1.6, 120)
    f = flatten_edges(sphere, [Edge(1, sphere.uv_of(xyz), "boundary")])
    L = R * math.sin(rho) * 1.4
    kg = 1.0 / (math.tan(rho) * R)
    assert f.length[0] == pytest.approx(L, rel=REL)
    assert abs(f.turning[0]) == pytest.approx(abs(kg * L), abs=1e-9)
    if kg > 1e-12:
        assert np.linalg.norm(f.chord[0]) == pytest.approx(2 / kg * math.sin(kg * L / 2), rel=REL)
    else:
        assert np.linalg.norm(f.chord[0]) == pytest.approx(L, rel=REL)


# ---------------------------------------------------------------- length contract on the paper's surfaces

def _ellipsoid_line(a, b, c, which: str, fixed: float, m: int):
    """A line of curvature in the first octant from ellipsoidal coordinates, with its true length."""
    A, B, C = a * a, b * b, c * c

    def xyz(lam, mu):
        x = np.sqrt(A * (A - lam) * (A - mu) / ((A - B) * (A - C)))
        y = np.sqrt(B * (B - lam) * (B - mu) / ((B - A) * (B - C)))
        z = np.sqrt(C * (C - lam) * (C - mu) / ((C - A) * (C - B)))
        return np.stack([x, y, z], -1)

    if which == "lam":   # lam varies in (C, B), mu fixed in (B, A)
        lo, hi = C + 0.1 * (B - C), B - 0.1 * (B - C)
        point = lambda t: xyz(t, fixed)  # noqa: E731
    else:
        lo, hi = B + 0.1 * (A - B), A - 0.1 * (A - B)
        point = lambda t: xyz(fixed, t)  # noqa: E731
    Ai = np.array([A, B, C])

    def speed(t):
        p = point(np.array([t]))[0]
        return math.sqrt(float(((p / (2 * (Ai - t))) ** 2).sum()))  # d x_i / dt = -x_i / (2 (A_i - t))

    length = quad(speed, lo, hi, epsabs=0, epsrel=1e-13, limit=200)[0]
    return point(np.linspace(lo, hi, m)), length


@pytest.mark.parametrize("which, fixed", [("lam", 80.0 ** 2 * 0.7 + 60.0 ** 2 * 0.3),
                                          ("mu", 60.0 ** 2 * 0.5 + 40.0 ** 2 * 0.5)])
def test_ellipsoid_line_of_curvature_length(which, fixed):
    ell = Ellipsoid(80.0, 60.0, 40.0)
    xyz, true_length = _ellipsoid_line(80.0, 60.0, 40.0, which, fixed, 300)
    u, v = ell.inverse(xyz)
    edge = Edge(7, np.c_[u, v], "max")
    f = flatten_edges(ell, [edge])
    assert f.length[0] == pytest.approx(true_length, rel=REL)
    assert _planar_length(f.curve(7), f.arclength[f.starts[0]:f.starts[1]]) == pytest.approx(true_length, rel=REL)
    # the same curve on the offset t = 2 mm, against a finite-difference offset surface
    off, fd = flatten_edges(ell, [edge], offset=2.0), flatten_edges(FDOffset(ell, 2.0), [edge])
    assert off.length[0] == pytest.approx(fd.length[0], rel=REL)
    assert off.turning[0] == pytest.approx(fd.turning[0], abs=1e-7)
    assert _planar_length(off.curve(7), off.arclength[:off.starts[1]]) == pytest.approx(fd.length[0], rel=REL)
    assert abs(off.length[0] - f.length[0]) > 1e-2


def _circle_arc_length(p: np.ndarray) -> float:
    """Length of the circular arc through samples p (k, 3) from p[0] over p[k//2] to p[-1]."""
    a, b, c = p[0], p[len(p) // 2], p[-1]
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    centre = a + (np.dot(ac, ac) * np.cross(n, ab) + np.dot(ab, ab) * np.cross(ac, n)) / (2 * np.dot(n, n))
    r = np.linalg.norm(a - centre)
    ang = lambda x, y: math.atan2(np.linalg.norm(np.cross(x - centre, y - centre)), np.dot(x - centre, y - centre))  # noqa: E731
    return r * (ang(a, b) + ang(b, c))


def _cyclide_edges():
    s = np.linspace(0.0, 1.0, 60)
    return [Edge(1, np.c_[np.full(60, 0.4), 0.3 + 0.9 * s], "min"),     # u = const circle
            Edge(2, np.c_[1.0 + 1.1 * s, np.full(60, 2.5)], "max"),     # v = const circle (saddle side)
            Edge(3, np.c_[np.full(60, 5.9), 5.5 + 1.0 * s], "min")]     # crosses the v seam at 2 pi


@pytest.mark.parametrize("t", [0.0, 2.0])
def test_cyclide_circles_keep_length(t):
    """Lines of curvature of the cyclide (and of its offsets) are circles: exact arc lengths."""
    edges = _cyclide_edges()
    f = flatten_edges(CYCLIDE, edges, offset=t)
    for k, e in enumerate(edges):
        dense = np.c_[np.interp(np.linspace(0, 1, 7), np.linspace(0, 1, len(e.uv)), e.uv[:, 0]),
                      np.interp(np.linspace(0, 1, 7), np.linspace(0, 1, len(e.uv)), e.uv[:, 1])]
        der = CYCLIDE.evaluate(dense[:, 0], dense[:, 1], order=1)
        n = np.cross(der.r_u, der.r_v)
        pts = der.r + t * n / np.linalg.norm(n, axis=1)[:, None]
        true_length = _circle_arc_length(pts)
        assert f.length[k] == pytest.approx(true_length, rel=REL)
        planar = _planar_length(f.points[f.starts[k]:f.starts[k + 1]], f.arclength[f.starts[k]:f.starts[k + 1]])
        assert planar == pytest.approx(true_length, rel=REL)


def test_offset_matches_finite_difference_offset_surface():
    """offset=t on the analytic surface == flattening on r + t n built by finite differences."""
    t = 2.0
    edges = _cyclide_edges() + [Edge(4, np.c_[np.linspace(0.2, 1.4, 80), 0.5 + 0.6 * np.sin(np.linspace(0, 2, 80))], "boundary")]
    exact = flatten_edges(CYCLIDE, edges, offset=t)
    fd = flatten_edges(FDOffset(CYCLIDE, t), edges)
    base = flatten_edges(CYCLIDE, edges)
    assert np.allclose(exact.length, fd.length, rtol=REL, atol=0)
    assert np.allclose(exact.turning, fd.turning, rtol=0, atol=1e-7)
    assert np.allclose(exact.chord, fd.chord, rtol=0, atol=1e-7 * exact.length.max())
    # and the offset is really different from the base surface
    assert np.all(np.abs(exact.length - base.length) > 1e-3)


def test_offset_derivatives_against_finite_differences():
    rng = np.random.default_rng(3)
    u, v = rng.uniform(0, 2 * math.pi, 20), rng.uniform(0, 2 * math.pi, 20)
    t, h = 2.0, 1e-5
    ex = offset_derivatives(CYCLIDE.evaluate(u, v, order=3), t)

    def first(uu, vv):
        d = offset_derivatives(CYCLIDE.evaluate(uu, vv, order=3), t)
        return d.r, d.r_u, d.r_v

    rp, rup, rvp = first(u + h, v)
    rm, rum, rvm = first(u - h, v)
    assert np.allclose((rp - rm) / (2 * h), ex.r_u, atol=1e-6)
    assert np.allclose((rup - rum) / (2 * h), ex.r_uu, atol=1e-5)
    assert np.allclose((rvp - rvm) / (2 * h), ex.r_uv, atol=1e-5)
    _, rup, rvp = first(u, v + h)
    _, rum, rvm = first(u, v - h)
    assert np.allclose((rvp - rvm) / (2 * h), ex.r_vv, atol=1e-5)
    assert np.allclose((rup - rum) / (2 * h), ex.r_uv, atol=1e-5)


def test_offset_needs_third_derivatives():
    with pytest.raises(ValueError):
        offset_derivatives(CYCLIDE.evaluate([0.1], [0.2], order=2), 1.0)


# ---------------------------------------------------------------- conventions and helpers

@settings(max_examples=15, deadline=None)
@given(u0=st.floats(0, 2 * math.pi), v0=st.floats(0, 2 * math.pi), du=st.floats(0.2, 1.2),
       dv=st.floats(-0.8, 0.8), wig=st.floats(-0.2, 0.2))
def test_any_curve_keeps_length_and_reverses_consistently(u0, v0, du, dv, wig):
    """For any smooth curve: 2D length = 3D length; the reversed curve has the same length and
    chord length, opposite turning, and swapped end angles (so the deltas match per side)."""
    s = np.linspace(0, 1, 50)
    uv = np.c_[u0 + du * s, v0 + dv * s + wig * np.sin(3 * s)]
    f = flatten_edges(CYCLIDE, [Edge(1, uv, "boundary"), Edge(2, uv[::-1], "boundary")])
    planar = _planar_length(f.curve(1), f.arclength[:f.starts[1]])
    assert planar == pytest.approx(f.length[0], rel=REL)
    assert f.length[1] == pytest.approx(f.length[0], rel=1e-12)
    assert np.linalg.norm(f.chord[1]) == pytest.approx(np.linalg.norm(f.chord[0]), rel=1e-10)
    assert f.turning[1] == pytest.approx(-f.turning[0], abs=1e-10)
    assert f.phi[1] == pytest.approx(f.phi[0][::-1], abs=1e-10)   # angles to the chord swap ends
    assert f.segment_area[1] == pytest.approx(-f.segment_area[0], rel=1e-8, abs=1e-9)
    assert f.delta(1, True) == pytest.approx(f.delta(2, False), abs=1e-10)


def test_unwraps_seams_and_drops_crowding_samples():
    s = np.linspace(0, 1, 40)
    uv = np.c_[np.full(40, 1.0), np.mod(6.0 + 0.8 * s, 2 * math.pi)]          # wrapped at 2 pi
    crowded = np.vstack([uv[:-1], uv[-1] - [0, 1e-9], uv[-1]])               # a tiny last step
    f = flatten_edges(CYCLIDE, [Edge(1, np.c_[np.full(40, 1.0), 6.0 + 0.8 * s], "min"),
                                Edge(2, uv, "min"), Edge(3, crowded, "min")])
    assert f.length[1] == pytest.approx(f.length[0], rel=1e-13)
    assert f.length[2] == pytest.approx(f.length[0], rel=1e-12)
    assert len(f.kept[2]) == 40


def test_split_edge_halves():
    e = Edge(10, np.c_[np.linspace(0.3, 1.7, 50), 2.5 + 0.3 * np.sin(np.linspace(0.3, 1.7, 50))], "max")
    a, b = split_edge(CYCLIDE, e, (11, 12))
    assert (a.split_of, b.split_of, a.kind, b.kind) == (10, 10, "max", "max")
    assert np.array_equal(a.uv[-1], b.uv[0])
    assert np.array_equal(a.uv[0], e.uv[0]) and np.array_equal(b.uv[-1], e.uv[-1])
    f = flatten_edges(CYCLIDE, [e, a, b])
    assert f.length[1] == pytest.approx(f.length[0] / 2, rel=1e-9)
    assert f.length[2] == pytest.approx(f.length[0] / 2, rel=1e-9)
    # the halves meet at angle pi: their tangents agree at the split point
    assert np.allclose(f.tangents_3d[1, 1], f.tangents_3d[2, 0], atol=1e-9)


def test_corner_angles_are_right_angles_on_a_principal_grid():
    patches = iso_grid_patches(CYCLIDE, np.linspace(0, 2 * math.pi, 5, endpoint=False),
                               np.linspace(0, 2 * math.pi, 4, endpoint=False), samples=17)
    f = flatten_edges(CYCLIDE, unique_edges(patches))
    for p in patches:
        assert np.allclose(corner_angles(f, p.edges), math.pi / 2, atol=1e-9)
        assert np.allclose(p.corner_targets, math.pi / 2, atol=1e-12)


def test_rejects_bad_input():
    with pytest.raises(ValueError):
        flatten_edges(CYCLIDE, [])
    e = Edge(1, [[0.1, 0.1], [0.2, 0.3]], "min")
    with pytest.raises(ValueError):
        flatten_edges(CYCLIDE, [e, e])
    with pytest.raises(GeometryError):
        flatten_edges(CYCLIDE, [Edge(2, [[0.1, 0.1], [0.1, 0.1]], "min")])
    with pytest.raises(ValueError):
        Edge(3, [[0.1, 0.1]], "min")
    with pytest.raises(ValueError):
        Edge(4, [[0.1, 0.1], [0.2, 0.2]], "curvy")


def test_edge_near_a_chart_pole_is_flattened_in_a_regular_chart():
    """An edge passing 0.1 mm from the z-chart's pole, given in z-chart parameters: the atlas
    (Ellipsoid.charts) is used, so its length is still exact (truth: quad along the x-chart)."""
    ell, ex = Ellipsoid(80.0, 60.0, 40.0), Ellipsoid(80.0, 60.0, 40.0, pole_axis="x")
    v0 = 0.002
    t = np.linspace(math.pi / 2 - 0.6, math.pi / 2 + 0.6, 200)
    truth = quad(lambda s: float(np.linalg.norm(ex.evaluate([s], [v0], order=1).r_u[0])), t[0], t[-1],
                 epsabs=0, epsrel=1e-13, limit=200)[0]
    u, v = ell.inverse(ex.points(t, np.full_like(t, v0)))
    assert np.abs(np.cos(v)).min() < 0.01                   # really next to the pole
    e = Edge(1, np.c_[u, v], "max")
    f = flatten_edges(ell, [e])
    assert f.length[0] == pytest.approx(truth, rel=REL)
    h1, h2 = split_edge(ell, e, (2, 3))
    assert np.allclose(flatten_edges(ell, [h1, h2]).length, truth / 2, rtol=1e-9)
