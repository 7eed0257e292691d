"""Unfolding patches into principal quads (paper 4.1-4.4, appendix A.1, table 2).

Truth: finite differences for every derivative; planar and developable (cylinder) patches,
whose unfolding is known exactly; Gauss-Bonnet for the angle sums of curved patches; the
paper's table 2 for the Dupin cyclide.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.errors import GeometryError
from pipeline.flatten import corner_angles, flatten_edges, split_edge
from pipeline.geometry.analytic import DupinCyclide
from pipeline.geometry.diffgeo import gaussian_curvature
from pipeline.patch_types import Edge, Patch, iso_grid_patches, unique_edges
from tests.developable import Cylinder, Plane
from pipeline.unfold import (
    fan_angles,
    fan_f_ang,
    polygon_from_angles,
    quad_angles,
    quad_f_ang,
    solve_fans,
    solve_quads,
    unfold,
)

# paper, table 2, ring Dupin cyclide a=100, b=95, mu=60: 224 patches
PAPER_CYCLIDE = {"patches": 224, "e_ang_ave_deg": 1.60, "e_ang_max_deg": 3.58, "e_area_pct": 1.87}


# ---------------------------------------------------------------- test-local surfaces

PLANE = Plane()
CYL = Cylinder(40.0)


# ---------------------------------------------------------------- helpers

def _interior_angles(V: np.ndarray) -> np.ndarray:
    u = np.roll(V, -1, 0) - V
    w = np.roll(V, 1, 0) - V
    return np.mod(np.arctan2(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0], (u * w).sum(-1)), 2 * math.pi)


def _shoelace(V: np.ndarray) -> float:
    x, y = V[:, 0], V[:, 1]
    return 0.5 * float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())


def _congruent(A: np.ndarray, B: np.ndarray) -> float:
    """Largest deviation (mm) of B from A after the best proper rigid motion (2D Kabsch)."""
    a, b = A - A.mean(0), B - B.mean(0)
    U, _, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, np.sign(np.linalg.det(U @ Vt))])   # proper rotations only: mirrors fail
    R = U @ D @ Vt
    return float(np.abs(b @ R - a).max())


def _develop_edges(curves, start_id, reversed_flags=None, R=CYL.R):
    """Edges on the cylinder from planar curves (k, 2) in its development (x, y) = (R u, v)."""
    return [Edge(start_id + k, np.c_[c[:, 0] / R, c[:, 1]], "boundary") for k, c in enumerate(curves)]


def _bezier(p0, p1, bulge, m=80):
    """Quadratic Bezier from p0 to p1 whose control point sits `bulge` (mm) right of the chord."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    ctrl = (p0 + p1) / 2 + bulge * np.array([d[1], -d[0]]) / np.linalg.norm(d)
    t = np.linspace(0, 1, m)[:, None]
    return (1 - t) ** 2 * p0 + 2 * t * (1 - t) * ctrl + t * t * p1


def _polygon_patch(surface, V, pid=0, bulges=None, start_id=0, develop=False):
    """A patch with (optionally curved) edges through the corners V (N, 2), counter-clockwise;
    targets and area from the plane figure itself (independent of the code under test)."""
    N = len(V)
    bulges = np.zeros(N) if bulges is None else bulges
    curves = [_bezier(V[k], V[(k + 1) % N], bulges[k]) for k in range(N)]
    ring = np.vstack([c[:-1] for c in curves])
    # interior angle at corner k from the Bezier end tangents (its first and last control legs)
    ctrl_out = [_ctrl(V[k], V[(k + 1) % N], bulges[k]) - V[k] for k in range(N)]
    ctrl_in = [V[(k + 1) % N] - _ctrl(V[k], V[(k + 1) % N], bulges[k]) for k in range(N)]
    targets = []
    for k in range(N):
        a, b = ctrl_out[k], -ctrl_in[k - 1]
        targets.append(np.mod(math.atan2(a[0] * b[1] - a[1] * b[0], a @ b), 2 * math.pi))
    if develop:
        edges = _develop_edges(curves, start_id)
    else:
        edges = [Edge(start_id + k, c, "boundary") for k, c in enumerate(curves)]
    area = _shoelace(_dense_ring(V, bulges))
    patch = Patch(id=pid, edges=tuple((e, False) for e in edges), corner_targets=targets, area_3d_mm2=area)
    return patch, ring


def _ctrl(p0, p1, bulge):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    return (p0 + p1) / 2 + bulge * np.array([d[1], -d[0]]) / np.linalg.norm(d)


def _dense_ring(V, bulges, m=4000):
    N = len(V)
    return np.vstack([_bezier(V[k], V[(k + 1) % N], bulges[k], m)[:-1] for k in range(N)])


def _unfold_one(surface, patch, **kw):
    flat = flatten_edges(surface, unique_edges([patch]))
    return unfold([patch], flat, **kw)


# ---------------------------------------------------------------- derivatives (A.1, eqs. 13-23)

def test_quad_f_ang_derivatives_match_finite_differences():
    rng = np.random.default_rng(0)
    P = 50
    a, b, c, d = (rng.uniform(5, 15, P) for _ in range(4))
    lo = np.maximum(np.abs(a - d), np.abs(b - c))
    hi = np.minimum(a + d, b + c)
    ok = lo < hi
    e = lo + rng.uniform(0.2, 0.8, P) * (hi - lo)
    th = np.arccos((a * a + d * d - e * e) / (2 * a * d))
    a, b, c, d, th = a[ok], b[ok], c[ok], d[ok], th[ok]
    delta = rng.normal(0, 0.05, (len(a), 4))
    target = np.pi / 2 + rng.normal(0, 0.1, (len(a), 4))
    F, F1, F2 = quad_f_ang(th, a, b, c, d, delta, target)
    h = 1e-6
    Fp, F1p, _ = quad_f_ang(th + h, a, b, c, d, delta, target)
    Fm, F1m, _ = quad_f_ang(th - h, a, b, c, d, delta, target)
    assert np.allclose((Fp - Fm) / (2 * h), F1, rtol=1e-6, atol=1e-7)
    assert np.allclose((F1p - F1m) / (2 * h), F2, rtol=1e-5, atol=1e-6)
    # each Psi_i derivative too (A-1..A-22)
    psi, dpsi, ddpsi, _ = quad_angles(th, a, b, c, d)
    pp, dp, _, _ = quad_angles(th + h, a, b, c, d)
    pm, dm, _, _ = quad_angles(th - h, a, b, c, d)
    assert np.allclose((pp - pm) / (2 * h), dpsi, rtol=1e-6, atol=1e-7)
    assert np.allclose((dp - dm) / (2 * h), ddpsi, rtol=1e-5, atol=1e-6)
    # the polygon angles sum to 2 pi and equal the fan formulas with N = 4
    assert np.allclose(psi.sum(1), 2 * np.pi)
    fpsi, fg, fh, feas = fan_angles(th[:, None], np.stack([a, b, c, d], 1))
    assert feas.all()
    assert np.allclose(fpsi, psi, atol=1e-13)
    assert np.allclose(fg[..., 0], dpsi, atol=1e-10)
    assert np.allclose(fh[..., 0, 0], ddpsi, atol=1e-9)


@pytest.mark.parametrize("N", [5, 6, 7])
def test_fan_f_ang_gradient_and_hessian_match_finite_differences(N):
    rng = np.random.default_rng(N)
    P, n = 8, N - 3
    ang = np.linspace(0, 2 * np.pi, N, endpoint=False)[None] + rng.normal(0, 0.1, (P, N))
    V = np.stack([np.cos(ang), np.sin(ang)], -1) * 10 * (1 + rng.normal(0, 0.1, (P, N, 1)))
    s = np.linalg.norm(np.roll(V, -1, 1) - V, axis=2)
    theta = np.stack([_fan_theta(V[k]) for k in range(P)])
    psi, _, _, feas = fan_angles(theta, s)
    assert feas.all()
    assert np.allclose(psi, np.stack([_interior_angles(V[k]) for k in range(P)]), atol=1e-12)
    delta = rng.normal(0, 0.05, (P, N))
    target = psi + rng.normal(0, 0.05, (P, N))
    F, g, H, _ = fan_f_ang(theta, s, delta, target)
    h = 1e-6
    for i in range(n):
        step = np.zeros(n)
        step[i] = h
        Fp, gp, _, _ = fan_f_ang(theta + step, s, delta, target)
        Fm, gm, _, _ = fan_f_ang(theta - step, s, delta, target)
        assert np.allclose((Fp - Fm) / (2 * h), g[:, i], rtol=1e-6, atol=1e-7)
        assert np.allclose((gp - gm) / (2 * h), H[:, :, i], rtol=1e-5, atol=1e-6)
    assert np.allclose(H, np.swapaxes(H, 1, 2), atol=1e-12)


def _fan_theta(V):
    """Fan angles at V_i between V_i V_(i+1) and V_i V_(N-1), from the geometry (truth)."""
    N = len(V)
    out = []
    for i in range(N - 3):
        u, w = V[i + 1] - V[i], V[N - 1] - V[i]
        out.append(math.atan2(u[0] * w[1] - u[1] * w[0], u @ w))
    return np.array(out)


@pytest.mark.parametrize("V, case", [
    (np.array([(0, 1), (3, -1), (3, 3), (-3, 3), (-3, -1)], float), "theta_0 > pi (V0 concave), eqs. 20-21"),
    (np.array([(0, 0), (4, 0), (1.5, 1.5), (4, 4), (0, 4)], float), "theta_1 < 0 (V2 concave), eqs. 18-19"),
])
def test_concave_sign_rules(V, case):
    """Fig. 11's two cases, solved with the fan from V4 as given (no relabelling)."""
    true = _interior_angles(V)
    s = np.linalg.norm(np.roll(V, -1, 0) - V, axis=1)
    theta = _fan_theta(V)
    theta[0] = true[0]                       # the interior angle at V0, in (0, 2 pi)
    psi, _, _, feas = fan_angles(theta[None], s[None])
    assert feas[0]
    assert np.allclose(psi[0], true, atol=1e-12), case
    th, psi, it, ok, reasons = solve_fans(s[None], np.zeros((1, 5)), true[None])
    assert ok[0], reasons
    assert np.allclose(psi[0], true, atol=1e-10)
    assert np.allclose(th[0], theta, atol=1e-10)


# ---------------------------------------------------------------- exact cases

def test_planar_rectangle_has_zero_error():
    V = np.array([[0, 0], [30, 0], [30, 12], [0, 12]], float)
    patch, _ = _polygon_patch(PLANE, V)
    q = _unfold_one(PLANE, patch).quads[0]
    assert q.converged
    assert np.abs(q.angle_error_deg).max() < 1e-10
    assert q.area_2d == pytest.approx(360.0, rel=1e-12)
    assert _congruent(V, q.corners) < 1e-10


QUADS = {
    "convex": np.array([[0, 0], [20, -2], [24, 15], [3, 11]], float),
    "kite": np.array([[0, 0], [10, -8], [30, 0], [10, 8]], float),
}
for _k in range(4):  # a dart with its concave corner at each position
    QUADS[f"concave_at_{_k}"] = np.roll(np.array([[0, 0], [20, 0], [8, 5], [0, 20]], float), -_k, 0)
PENTAGONS = {"convex": np.array([[0, 0], [20, 0], [26, 12], [10, 22], [-4, 11]], float)}
for _k in range(5):  # a house with a notch at each position
    PENTAGONS[f"concave_at_{_k}"] = np.roll(np.array([(0, 1), (3, -1), (3, 3), (-3, 3), (-3, -1)], float) * 5, -_k, 0)
PENTAGONS["theta_negative"] = np.array([(0, 0), (4, 0), (1.5, 1.5), (4, 4), (0, 4)], float) * 5


@pytest.mark.parametrize("name", list(QUADS) + [f"penta_{k}" for k in PENTAGONS] + ["hexagon"])
def test_planar_polygons_with_straight_edges_are_reproduced(name):
    if name in QUADS:
        V = QUADS[name]
    elif name == "hexagon":
        V = np.array([[0, 0], [10, -3], [22, 0], [25, 10], [12, 18], [-2, 9]], float)
    else:
        V = PENTAGONS[name[len("penta_"):]]
    assert _shoelace(V) > 0
    patch, _ = _polygon_patch(PLANE, V)
    q = _unfold_one(PLANE, patch).quads[0]
    assert q.converged, q.reason
    assert np.abs(q.angle_error_deg).max() < 1e-7
    assert _congruent(V, q.corners) < 1e-8
    assert q.area_2d == pytest.approx(_shoelace(V), rel=1e-10)


@pytest.mark.parametrize("N", [3, 4, 5])
def test_developable_patch_with_curved_edges_is_exact(N):
    """A patch of a cylinder bounded by curves that are neither straight nor lines of curvature
    (boundary kind, true 3D corner angles): its development is the exact answer."""
    corners = {3: [[0, 0], [40, 5], [15, 35]], 4: [[0, 0], [45, -5], [50, 30], [-5, 28]],
               5: [[0, 0], [40, -4], [52, 20], [25, 42], [-6, 22]]}[N]
    V = np.array(corners, float)
    bulges = np.array([3.0, -2.0, 4.0, 1.5, -1.0][:N])
    patch, ring = _polygon_patch(CYL, V, bulges=bulges, develop=True)
    flat = flatten_edges(CYL, unique_edges([patch]))
    # the targets computed from the plane figure agree with the 3D corner angles
    assert np.allclose(corner_angles(flat, patch.edges), patch.corner_targets, atol=1e-9)
    quads = unfold([patch], flat)
    q = quads.quads[0]
    assert q.converged
    assert np.abs(q.angle_error_deg).max() < 1e-6
    assert _congruent(V, q.corners) < 1e-7
    assert _congruent(ring, q.outline) < 1e-7
    assert abs(q.area_2d - patch.area_3d_mm2) / patch.area_3d_mm2 < 1e-6
    assert quads.e_area_pct < 1e-4 and quads.e_ang_max_deg < 1e-6


def test_two_sided_patch_split_and_shared_with_its_neighbour():
    """A lens of two curves (development of a cylinder patch) split at the arc-length middles
    with angle pi there; the neighbour above uses the same halves and gets a fifth corner."""
    A, B = np.array([0.0, 0.0]), np.array([40.0, 0.0])
    lower = _develop_edges([_bezier(A, B, 6.0)], 100)[0]           # bulges below (right of A->B)
    upper = _develop_edges([_bezier(A, B, -6.0)], 101)[0]          # bulges above
    l1, l2 = split_edge(CYL, lower, (110, 111))
    u1, u2 = split_edge(CYL, upper, (112, 113))
    top = _develop_edges([np.linspace(B, [40, 30], 20), np.linspace([40, 30], [0, 30], 40),
                          np.linspace([0, 30], A, 20)], 120)
    lens_edges = ((l1, False), (l2, False), (u2, True), (u1, True))
    nb_edges = ((u1, False), (u2, False)) + tuple((e, False) for e in top)
    edges = unique_edges([Patch(0, lens_edges, [1.0] * 4, 1.0), Patch(1, nb_edges, [1.0] * 5, 1.0)])
    flat = flatten_edges(CYL, edges)
    lens_t = corner_angles(flat, lens_edges)
    nb_t = corner_angles(flat, nb_edges)
    # the halves meet at pi (up to the end tangents of two separate spline fits)
    assert lens_t[1] == pytest.approx(math.pi, abs=1e-6) and lens_t[3] == pytest.approx(math.pi, abs=1e-6)
    assert nb_t[1] == pytest.approx(math.pi, abs=1e-6)
    lens_t[[1, 3]] = nb_t[1] = math.pi        # what the patch builder sets at split points
    arc_lo, arc_up = _bezier(A, B, 6.0, 4000), _bezier(A, B, -6.0, 4000)
    lens_area = _shoelace(np.vstack([arc_lo[:-1], arc_up[::-1][:-1]]))
    nb_area = _shoelace(np.vstack([arc_up, [[40.0, 30.0], [0.0, 30.0]]]))
    patches = [Patch(0, lens_edges, lens_t, lens_area, sides=2), Patch(1, nb_edges, nb_t, nb_area, sides=4)]
    quads = unfold(patches, flat)
    lens, nb = quads.quads
    assert (lens.sides, len(lens.corners), nb.sides, len(nb.corners)) == (2, 4, 4, 5)
    assert lens.converged and nb.converged
    assert np.abs(lens.angle_error_deg).max() < 1e-5 and np.abs(nb.angle_error_deg).max() < 1e-5
    assert lens.area_2d == pytest.approx(lens_area, rel=1e-6)
    assert nb.area_2d == pytest.approx(nb_area, rel=1e-6)
    # the shared halves have the same shape in both quads
    lens_u = np.vstack([lens.outline[lens.edge_starts[2]:lens.edge_starts[4]], lens.outline[:1]])[::-1]
    nb_u = nb.outline[nb.edge_starts[0]:nb.edge_starts[2] + 1]
    assert _congruent(lens_u, nb_u) < 1e-7


def test_mixed_sizes_in_one_call_and_failure_reporting():
    """3-, 4- and 5-sided patches together; a quad whose sides admit no quadrilateral is reported
    by id with its reason (or raises), never kept silently."""
    tri, _ = _polygon_patch(PLANE, np.array([[0, 0], [10, 0], [3, 8]], float), pid=1, start_id=0)
    quad, _ = _polygon_patch(PLANE, QUADS["convex"], pid=2, start_id=10)
    penta, _ = _polygon_patch(PLANE, PENTAGONS["convex"], pid=3, start_id=20)
    bad_pts = [np.array([[0, 0], [30, 0]]), np.array([[30, 0], [30, 1]]), np.array([[30, 1], [29, 1]]),
               np.array([[29, 1], [29, 2]])]
    bad = Patch(4, tuple((Edge(30 + k, np.linspace(p[0], p[1], 5), "boundary"), False)
                         for k, p in enumerate(bad_pts)), [math.pi / 2] * 4, 30.0)
    patches = [tri, quad, penta, bad]
    flat = flatten_edges(PLANE, unique_edges(patches))
    with pytest.raises(GeometryError, match="patch 4"):
        unfold(patches, flat)
    quads = unfold(patches, flat, on_failure="report")
    assert [q.converged for q in quads.quads] == [True, True, True, False]
    assert len(quads.failures) == 1 and quads.failures[0][0] == 4
    assert "no quadrilateral" in quads.failures[0][1]
    assert quads.by_id(1).iterations == 0
    assert quads.e_ang_max_deg < 1e-7     # the failed patch is left out of the figures


def test_non_convergence_is_reported():
    V = QUADS["convex"]
    patch, _ = _polygon_patch(PLANE, V)
    t = patch.corner_targets + np.array([0.2, -0.1, 0.15, 0.05])
    p2 = Patch(0, patch.edges, t, patch.area_3d_mm2)
    quads = unfold([p2], flatten_edges(PLANE, unique_edges([p2])), max_iterations=1, on_failure="report")
    assert not quads.quads[0].converged and "did not converge" in quads.failures[0][1]


# ---------------------------------------------------------------- the Dupin cyclide (table 2)

CYCLIDE = DupinCyclide(100.0, 95.0, 60.0)


def _curvature_balanced_lines(n_u: int, n_v: int, grid: int = 480):
    """Iso-lines placed so that every row / column of cells holds the same integral of |K| dA
    (a net denser where the surface bends more, like a curvature-aware seeding)."""
    g = (np.arange(grid) + 0.5) * 2 * np.pi / grid
    U, V = np.meshgrid(g, g, indexing="ij")
    d = CYCLIDE.evaluate(U.ravel(), V.ravel(), order=2)
    w = (np.abs(gaussian_curvature(d)) * np.linalg.norm(np.cross(d.r_u, d.r_v), axis=1)).reshape(U.shape)

    def place(marginal, n):
        c = np.concatenate([[0.0], np.cumsum(marginal)])
        return np.interp(np.arange(n) / n, c / c[-1], np.linspace(0, 2 * np.pi, grid + 1))

    return place(w.sum(1), n_u), place(w.sum(0), n_v)


@pytest.fixture(scope="module")
def cyclide_uniform():
    us = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    vs = np.linspace(0, 2 * np.pi, 14, endpoint=False)
    patches = iso_grid_patches(CYCLIDE, us, vs, samples=33)
    flat = flatten_edges(CYCLIDE, unique_edges(patches))
    return patches, flat, unfold(patches, flat)


@pytest.fixture(scope="module")
def cyclide_balanced():
    us, vs = _curvature_balanced_lines(16, 14)
    patches = iso_grid_patches(CYCLIDE, us, vs, samples=33)
    flat = flatten_edges(CYCLIDE, unique_edges(patches))
    return patches, flat, unfold(patches, flat)


def _figures(quads):
    return (f"E_Ang ave {quads.e_ang_ave_deg:.3f} deg, max {quads.e_ang_max_deg:.3f} deg, "
            f"E_Area {quads.e_area_pct:.3f} % (sum |dA| {quads.e_area_abs_pct:.3f} %), "
            f"Newton {quads.newton_iterations_ave:.2f} it, unfold {quads.time_ms:.2f} ms")


def test_cyclide_uniform_grid_figures(cyclide_uniform):
    """16 x 14 lines evenly spaced in Pratt's parameters. The average angle error is fixed by
    Gauss-Bonnet (8 pi of total |K| over 224 patches and 4 corners = 1.6 deg) and matches the
    paper; the maximum depends on where the net puts its lines and is larger here (4.7 deg
    against 3.58) because this net is sparse where |K| is largest."""
    patches, _, quads = cyclide_uniform
    print("\ncyclide 16x14 uniform:", _figures(quads))
    assert len(patches) == PAPER_CYCLIDE["patches"] and quads.ok
    assert quads.e_ang_ave_deg <= PAPER_CYCLIDE["e_ang_ave_deg"] + 0.005   # paper rounds to 1.60
    assert quads.e_area_pct <= PAPER_CYCLIDE["e_area_pct"]
    assert quads.e_ang_max_deg <= 4.8                                       # regression bound


def test_cyclide_balanced_grid_no_worse_than_paper(cyclide_balanced):
    patches, _, quads = cyclide_balanced
    print("\ncyclide 16x14 curvature-balanced:", _figures(quads))
    assert len(patches) == PAPER_CYCLIDE["patches"] and quads.ok
    assert quads.e_ang_ave_deg <= PAPER_CYCLIDE["e_ang_ave_deg"]
    assert quads.e_ang_max_deg <= PAPER_CYCLIDE["e_ang_max_deg"]
    assert quads.e_area_pct <= PAPER_CYCLIDE["e_area_pct"]


def test_newton_converges_in_about_five_iterations(cyclide_uniform):
    _, _, quads = cyclide_uniform
    it = np.array([q.iterations for q in quads.quads])
    assert it.max() <= 6 and 1 <= it.mean() <= 5
    assert all(q.converged for q in quads.quads)


def test_angle_sums_obey_gauss_bonnet(cyclide_uniform):
    """sum(target - omega) over a patch = integral of K dA over it: the flattened edges carry the
    geodesic curvature, the polygon the rest (independent quadrature of K from diffgeo)."""
    patches, _, quads = cyclide_uniform
    x, w = np.polynomial.legendre.leggauss(12)
    for p, q in list(zip(patches, quads.quads))[::17]:
        u0, u1 = p.edges[0][0].uv[0, 0], p.edges[0][0].uv[-1, 0]
        v0, v1 = p.edges[1][0].uv[0, 1], p.edges[1][0].uv[-1, 1]
        U, V = np.meshgrid(u0 + (x + 1) * (u1 - u0) / 2, v0 + (x + 1) * (v1 - v0) / 2, indexing="ij")
        d = CYCLIDE.evaluate(U.ravel(), V.ravel(), order=2)
        kda = (gaussian_curvature(d) * np.linalg.norm(np.cross(d.r_u, d.r_v), axis=1)).reshape(U.shape)
        total_k = float(w @ kda @ w) * (u1 - u0) * (v1 - v0) / 4
        assert (q.target - q.omega).sum() == pytest.approx(total_k, abs=1e-9)


def test_outline_is_the_placed_edges(cyclide_uniform):
    patches, flat, quads = cyclide_uniform
    for p, q in list(zip(patches, quads.quads))[::29]:
        assert np.allclose(q.outline[q.edge_starts[:-1]], q.corners, atol=1e-9)
        # polyline area of the dense outline agrees with the exact area to discretisation error
        assert _shoelace(q.outline) == pytest.approx(q.area_2d, rel=1e-3)
        for k, (e, rev) in enumerate(p.edges):
            seg = np.vstack([q.outline[q.edge_starts[k]:q.edge_starts[k + 1]], q.outline[q.edge_starts[k + 1] % len(q.outline)]])
            src = flat.curve(e.id)
            assert _congruent(src[::-1] if rev else src, seg) < 1e-9


def test_offset_edges_unfold(cyclide_uniform):
    """Quads of the offset t = 2 mm (paper 5.1) come from the same patches; every edge changes
    length with the offset and the unfolding still converges."""
    patches, flat, _ = cyclide_uniform
    flat_t = flatten_edges(CYCLIDE, unique_edges(patches), offset=2.0)
    quads_t = unfold(patches, flat_t)
    assert quads_t.ok and flat_t.offset == 2.0
    assert np.all(np.abs(flat_t.length - flat.length) > 1e-3)


# ---------------------------------------------------------------- start values and helpers

def _angle_at_v0_with_fixed_corner(s, k, ang):
    """Build the quad with sides s (4,) whose interior angle at V_k is `ang` (circle
    intersection, convex side) and return its interior angle at V0 (independent geometry)."""
    V = {}
    V[k] = np.zeros(2)
    V[(k + 1) % 4] = np.array([s[k], 0.0])
    V[(k - 1) % 4] = s[(k - 1) % 4] * np.array([math.cos(ang), math.sin(ang)])
    p, q = V[(k + 1) % 4], V[(k - 1) % 4]
    r1, r2 = s[(k + 1) % 4], s[(k + 2) % 4]          # |V_(k+1) V_(k+2)|, |V_(k+2) V_(k-1)|
    dist = np.linalg.norm(q - p)
    along = (r1 * r1 - r2 * r2 + dist * dist) / (2 * dist)
    h = math.sqrt(max(r1 * r1 - along * along, 0.0))
    ex = (q - p) / dist
    ey = np.array([-ex[1], ex[0]])
    V[(k + 2) % 4] = p + along * ex - h * ey          # right of V_(k+1) -> V_(k-1): away from V_k
    poly = np.array([V[i] for i in range(4)])
    return _interior_angles(poly)[0]


def test_quad_start_value_is_the_average_of_four_estimates():
    """Section 4.1: fix each Psi_i = target_i - delta_i in turn, read the angle at V0, average."""
    from pipeline.unfold import quad_initial
    rng = np.random.default_rng(7)
    for _ in range(10):
        s = rng.uniform(9, 11, 4)
        delta = rng.normal(0, 0.04, 4)
        target = np.full(4, math.pi / 2) + rng.normal(0, 0.03, 4)
        est = [_angle_at_v0_with_fixed_corner(s, k, target[k] - delta[k]) for k in range(4)]
        got = quad_initial(*(np.array([x]) for x in s), delta[None], target[None])[0]
        assert got == pytest.approx(np.mean(est), abs=1e-12)


def test_fan_start_falls_back_to_a_feasible_polygon():
    """Targets far from any pentagon (all pi/2, sum 2.5 pi against 3 pi): the start comes from
    the cyclic polygon, Newton lands on a true minimum (zero gradient, positive Hessian)."""
    from pipeline.unfold import fan_initial
    s = np.array([[10.0, 12.0, 9.0, 11.0, 10.5]])
    delta = np.zeros((1, 5))
    target = np.full((1, 5), math.pi / 2)
    th0 = fan_initial(s, delta, target)
    assert fan_angles(th0, s)[3].all()
    th, psi, it, ok, reasons = solve_fans(s, delta, target)
    assert ok[0], reasons
    F, g, H, feas = fan_f_ang(th, s, delta, target)
    assert feas[0] and np.abs(g).max() < 1e-9 and np.linalg.eigvalsh(H[0]).min() > 0
    assert psi.sum() == pytest.approx(3 * math.pi)


def test_iso_grid_on_a_cylinder_unfolds_exactly():
    us = np.linspace(-1.0, 1.0, 5)
    vs = np.linspace(-30.0, 30.0, 4)
    patches = iso_grid_patches(CYL, us, vs, samples=9, kinds=("max", "min"))
    assert len(patches) == 12
    assert all(p.area_3d_mm2 == pytest.approx(CYL.R * 0.5 * 20.0, rel=1e-12) for p in patches)
    quads = unfold(patches, flatten_edges(CYL, unique_edges(patches)))
    assert quads.e_ang_max_deg < 1e-9 and quads.e_area_abs_pct < 1e-9
    for q in quads.quads:
        assert _congruent(np.array([[0, 0], [20, 0], [20, 20], [0, 20]], float), q.corners) < 1e-9


def test_patch_contract_is_checked():
    e1 = Edge(1, [[0, 0], [1, 0]], "max")
    e2 = Edge(2, [[1, 0], [0, 0]], "min")
    with pytest.raises(ValueError):
        Patch(0, ((e1, False),), [1.0], 1.0)                        # one edge
    with pytest.raises(ValueError):
        Patch(0, ((e1, False), (e2, False)), [1.0], 1.0)             # targets do not match
    with pytest.raises(ValueError):
        Patch(0, ((e1, False), (e2, False)), [1.0, 7.0], 1.0)        # target outside (0, 2 pi)
    with pytest.raises(ValueError):
        Patch(0, ((e1, False), (e2, False)), [1.0, 1.0], 0.0)        # no area
    twin = Edge(1, [[0, 0], [2, 0]], "max")
    with pytest.raises(GeometryError, match="two different curves"):
        unique_edges([Patch(0, ((e1, False), (e2, False)), [1.0, 1.0], 1.0),
                      Patch(1, ((twin, True), (e2, True)), [1.0, 1.0], 1.0)])
    with pytest.raises(GeometryError, match="directions"):
        unique_edges([Patch(0, ((e1, False), (e2, False)), [1.0, 1.0], 1.0),
                      Patch(1, ((e1, False), (e2, True)), [1.0, 1.0], 1.0)])
    p = Patch(0, ((e1, False), (e2, True)), [1.0, 1.0], 1.0)
    assert p.sides == 2 and p.edge_ids.tolist() == [1, 2] and p.edge_reversed.tolist() == [False, True]
    with pytest.raises(ValueError, match="on_failure"):
        unfold([p], flatten_edges(PLANE, [e1, e2]), on_failure="ignore")


def test_unsplit_two_sided_patch_is_reported():
    up, lo = np.array([[0, 0], [5, 2], [10, 0]], float), np.array([[10, 0], [5, -2], [0, 0]], float)
    e1, e2 = Edge(1, lo[::-1], "max"), Edge(2, up[::-1], "min")
    p = Patch(9, ((e1, False), (e2, False)), [0.8, 0.8], 10.0)
    quads = unfold([p], flatten_edges(PLANE, [e1, e2]), on_failure="report")
    assert quads.failures and quads.failures[0][0] == 9 and "split_edge" in quads.failures[0][1]


# ---------------------------------------------------------------- regressions: the front wheelhouse
# Its top band holds three umbilics close to the boundary: lines of curvature cross there with
# bends of a few mm radius, next to crossings (line 3 of configs/front_wheelhouse.yaml turns by
# 90 deg twice within 2 mm of its crossings with line 11), and meet the boundary at grazing
# angles. Patches 16, 27 and 28 there had E_Ang up to 43 deg, E_Area 29 % or failed.

def _traced_line(start, heading_deg, length, bends, width):
    """A planar line, straight but for smooth bends [(s, angle_deg)] (curvature a sech^2 bump of
    half-width `width` mm), sampled as the tracer samples a line of curvature: steps of at most
    1 mm turning by at most 0.035 rad, so densely in the bends. Returns the samples (m, 2), the
    dense curve (K, 2) and the heading along it (K,) in radians."""
    s = np.linspace(0.0, length, 400001)
    th = math.radians(heading_deg) + sum(
        math.radians(a) / 2 * (np.tanh((s - sk) / width) - math.tanh(-sk / width)) for sk, a in bends)
    mid = 0.5 * (np.c_[np.cos(th[:-1]), np.sin(th[:-1])] + np.c_[np.cos(th[1:]), np.sin(th[1:])])
    xy = np.asarray(start, float) + np.vstack([[0.0, 0.0], np.cumsum(np.diff(s)[:, None] * mid, 0)])
    idx = [0]
    while idx[-1] < len(s) - 1:
        i = idx[-1]
        far = int(np.searchsorted(s, s[i] + 1.0, side="right")) - 1
        over = np.flatnonzero(np.abs(th[i:far + 1] - th[i]) > 0.035)
        idx.append(max(i + 1, i + (int(over[0]) - 1 if len(over) else far - i)))
    return xy[idx], xy, th


def _plane_patch(curves, dense, kinds):
    """Patch on PLANE from sampled curves, targets from the tangents and area from the dense
    curves (the plane figure itself, independent of the code under test)."""
    N = len(curves)
    targets = []
    for k in range(N):
        a, b = dense[k][1] - dense[k][0], dense[k - 1][-2] - dense[k - 1][-1]
        targets.append(np.mod(math.atan2(a[0] * b[1] - a[1] * b[0], a @ b), 2 * math.pi))
    ring = np.vstack([c[:-1] for c in dense])
    edges = tuple((Edge(k, c, kinds[k]), False) for k, c in enumerate(curves))
    return Patch(0, edges, targets, _shoelace(ring)), ring


def test_bends_next_to_the_ends_keep_their_samples_and_their_turning():
    """Root cause: the flattening dropped every sample closer to its neighbour than a quarter of
    the edge's MEDIAN spacing, i.e. the whole densely sampled bend (86 samples here), and the
    spline through what was left (a quintic, which also overshoots next to a dense run) turned
    by up to tens of degrees too much or too little: Gauss-Bonnet failed by 8.7 deg on the two
    patches of line 3's cap."""
    e, dense, th = _traced_line((0, 0), 90, 200.0, [(5.0, -90), (195.0, -90)], width=0.5)
    flat = flatten_edges(PLANE, [Edge(0, e, "max")])
    assert len(e) > 250 and len(flat.kept[0]) >= len(e) - 2
    assert math.degrees(flat.turning[0]) == pytest.approx(math.degrees(th[-1] - th[0]), abs=0.1)
    chord = dense[-1] - dense[0]
    gamma = math.atan2(chord[1], chord[0])
    assert np.degrees(flat.phi[0]) == pytest.approx(np.degrees([th[0] - gamma, th[-1] - gamma]), abs=0.1)
    assert flat.length[0] == pytest.approx(200.0, rel=1e-6)


def test_band_between_two_caps_whose_chords_run_the_other_way():
    """Patches 16 and 27: a thin band between two nested caps (each turning by 180 deg within
    a few mm of its ends) and two short feet. The chord polygon of such a patch runs clockwise
    (estimated angles 194, 194, -14, -14 deg), which the convex triangles of 4.1 cannot
    represent; its mirror image can, and so can the signed fan. The plane figure is the answer."""
    inner, d_in, _ = _traced_line((0, 0), 90, 200.0, [(5.0, -90), (195.0, -90)], width=0.5)
    B = inner[-1]
    C = B + np.array([4.0, -1.0])
    outer, d_out, _ = _traced_line(C, 90, 213.0, [(7.5, 90), (205.5, 90)], width=0.5)
    D = outer[-1]
    feet = [np.linspace(B, C, 5), np.linspace(D, inner[0], 5)]
    patch, ring = _plane_patch([inner, feet[0], outer, feet[1]], [d_in, feet[0], d_out, feet[1]],
                               ["max", "min", "max", "min"])
    flat = flatten_edges(PLANE, unique_edges([patch]))
    delta = flat.deltas(np.arange(4), np.zeros(4, bool))
    estimated = patch.corner_targets - (delta[:, 0] + np.roll(delta[:, 1], 1))
    assert (estimated < 0).sum() == 2 and (estimated > math.pi).sum() == 2     # the case meant
    q = unfold([patch], flat).quads[0]
    assert q.converged
    assert np.abs(q.angle_error_deg).max() < 0.1
    assert q.area_2d == pytest.approx(patch.area_3d_mm2, rel=1e-4)
    assert _congruent(np.array([inner[0], B, C, D]), q.corners) < 0.05


@pytest.mark.parametrize("V, bulges", [
    ([[0, 0], [100, 0], [50, -3]], [40, 0, 0]),               # a triangle
    ([[0, 0], [100, 0], [90, -3], [10, -3]], [60, 0, 0, 0]),  # a quad
    ([[0, 0], [100, 0], [90, -3], [10, -3]], [60, 2, -1, 2]),
], ids=["triangle", "quad", "quad_curved"])
def test_chord_polygon_the_other_way_round(V, bulges):
    """A line meeting the boundary at a grazing angle and bending away (rear wheelhouse at
    7 x 7, patch 0): the chords run clockwise although the curved outline runs counter-clockwise.
    The chord triangle has no freedom but its orientation; quads need the mirror image."""
    V = np.array(V, float)
    assert _shoelace(V) < 0
    patch, ring = _polygon_patch(PLANE, V, bulges=np.array(bulges, float))
    q = _unfold_one(PLANE, patch).quads[0]
    assert q.converged
    assert np.abs(q.angle_error_deg).max() < 1e-5
    assert q.area_2d == pytest.approx(patch.area_3d_mm2, rel=1e-6)
    assert _congruent(ring, q.outline) < 1e-5


def test_fan_keeps_a_thin_side_out_of_its_last_triangle():
    """Patch 28: a line ends on the boundary 0.05 mm after crossing another, so the pentagon has
    a 0.05 mm side next to the corner with the largest angle, and the fan from that corner puts
    it into its last triangle, whose feasible window is then a sliver of the theta space: Newton
    stalled (|grad| = 563). Here the pentagon's corners, the edges' end angles to their chords
    of patch 28, on the plane, with the targets raised by a small angle excess (a curved patch):
    the best unfolding spreads the excess evenly over the five corners."""
    V = np.array([[0.0, 0.0], [27.815, 0.0], [60.425, 9.233], [35.894, 12.891], [-0.021, 0.046]])
    delta = np.radians([[-24.2, -69.2], [-5.0, -1.7], [67.2, 15.9], [7.4, 7.4], [0.0, 0.0]])
    curves, dense, tangents = [], [], []
    for k in range(5):
        p0, p3 = V[k], V[(k + 1) % 5]
        gamma = math.atan2(p3[1] - p0[1], p3[0] - p0[0])
        a, b = gamma - delta[k, 0], gamma + delta[k, 1]          # end headings (delta: outward)
        L = np.linalg.norm(p3 - p0) / 3
        p1, p2 = p0 + L * np.array([math.cos(a), math.sin(a)]), p3 - L * np.array([math.cos(b), math.sin(b)])
        for m, out in ((100, curves), (20000, dense)):
            t = np.linspace(0, 1, m)[:, None]
            out.append((1 - t) ** 3 * p0 + 3 * t * (1 - t) ** 2 * p1 + 3 * t * t * (1 - t) * p2 + t ** 3 * p3)
        tangents.append((p1 - p0, p3 - p2))
    excess = math.radians(0.5)
    targets = []
    for k in range(5):
        a, b = tangents[k][0], -tangents[k - 1][1]
        targets.append(np.mod(math.atan2(a[0] * b[1] - a[1] * b[0], a @ b), 2 * math.pi) + excess / 5)
    ring = np.vstack([c[:-1] for c in dense])
    patch = Patch(0, tuple((Edge(k, c, "max" if k % 2 else "min"), False) for k, c in enumerate(curves)),
                  targets, _shoelace(ring))
    q = _unfold_one(PLANE, patch).quads[0]
    assert q.converged, q.reason
    assert q.angle_error_deg == pytest.approx(np.full(5, math.degrees(excess) / 5), abs=1e-4)
    assert q.area_2d == pytest.approx(patch.area_3d_mm2, rel=1e-5)


# ---------------------------------------------------------------- the fast solvers (batched attempts,
# closed start, closed-form Newton steps): the same answers as the slow, one-at-a-time ways

def _random_polygons(rng, P, N, jitter=0.12, radius=10.0):
    """Convex-ish polygons (P, N, 2) around a circle, with their sides (P, N) and angles (P, N)."""
    ang = np.linspace(0, 2 * np.pi, N, endpoint=False)[None] + rng.normal(0, jitter, (P, N))
    V = np.stack([np.cos(ang), np.sin(ang)], -1) * radius * (1 + rng.normal(0, 0.1, (P, N, 1)))
    s = np.linalg.norm(np.roll(V, -1, 1) - V, axis=2)
    return V, s, np.stack([_interior_angles(V[k]) for k in range(P)])


@pytest.mark.parametrize("N", [4, 5, 6, 7])
def test_solve_fans_batch_equals_each_fan_alone(N):
    """All fans of one N are solved in one Newton run (one evaluation per pass for every row);
    each row's answer is the one it gets alone."""
    rng = np.random.default_rng(10 + N)
    P = 12
    _, s, psi = _random_polygons(rng, P, N)
    delta = rng.normal(0, 0.03, (P, N))
    target = psi + delta + rng.normal(0, 0.02, (P, N))          # a curved patch's angle excess
    th, ps, it, ok, rs = solve_fans(s, delta, target)
    assert ok.all(), rs
    for k in range(P):
        th1, ps1, it1, ok1, _ = solve_fans(s[k:k + 1], delta[k:k + 1], target[k:k + 1])
        assert ok1[0] and it1[0] == it[k]
        assert np.allclose(th1[0], th[k], atol=1e-11) and np.allclose(ps1[0], ps[k], atol=1e-11)
    # a true minimum: zero gradient, positive Hessian
    F, g, H, feas = fan_f_ang(th, s, delta, target)
    assert feas.all() and np.abs(g).max() < 1e-9
    if N > 4:
        assert (np.linalg.eigvalsh(H).min(-1) > 0).all()


def test_unfold_batch_equals_each_patch_alone():
    """Quads, pentagons (one with a notch, one with a 0.05 mm side), a hexagon and a quad whose
    chords run clockwise, in one call and one by one: the same angles, corners and areas
    (their labellings, mirror images and closed starts are solved as one batch per N)."""
    rng = np.random.default_rng(3)
    shapes = [(QUADS["convex"], None), (QUADS["concave_at_2"], None), (PENTAGONS["convex"], None),
              (PENTAGONS["concave_at_1"], None), (PENTAGONS["theta_negative"], None),
              (np.array([[0, 0], [10, -3], [22, 0], [25, 10], [12, 18], [-2, 9]], float), None),
              (np.array([[0.0, 0.0], [27.8, 0.0], [60.4, 9.2], [35.9, 12.9], [-0.02, 0.05]]), None),
              (np.array([[0, 0], [100, 0], [90, -3], [10, -3]], float), [60, 2, -1, 2])]
    patches = []
    for k, (V, bulges) in enumerate(shapes):
        b = np.array(bulges, float) if bulges is not None else rng.normal(0, 0.5, len(V))
        p, _ = _polygon_patch(PLANE, V, pid=k, bulges=b, start_id=100 * k)
        t = np.clip(np.asarray(p.corner_targets) + rng.normal(0, 0.01, len(V)), 1e-3, 2 * np.pi - 1e-3)
        patches.append(Patch(k, p.edges, t, p.area_3d_mm2))
    flat = flatten_edges(PLANE, unique_edges(patches))
    together = unfold(patches, flat, on_failure="report")
    assert together.ok, together.failures
    for k, p in enumerate(patches):
        alone = unfold([p], flat).quads[0]
        q = together.quads[k]
        assert alone.converged and q.converged
        assert np.allclose(alone.omega, q.omega, atol=1e-9), (k, alone.omega - q.omega)
        assert np.allclose(alone.corners, q.corners, atol=1e-7)
        assert alone.area_2d == pytest.approx(q.area_2d, rel=1e-10)


def test_solve_quads_reaches_the_minimum_in_few_iterations():
    """Near-rectangular quads (a principal net): the paper's start and Newton reach the minimum
    of F_ang (zero F', positive F'') in at most five iterations, about three on average (the
    models' quads take two to three); the answer is the minimiser a bounded scalar search finds."""
    from scipy.optimize import minimize_scalar

    rng = np.random.default_rng(11)
    P = 200
    a, b, c, d = (rng.uniform(8, 12, P) for _ in range(4))
    delta = rng.normal(0, 0.04, (P, 4))
    target = np.pi / 2 + rng.normal(0, 0.02, (P, 4))
    th, psi, it, ok, rs = solve_quads(a, b, c, d, delta, target)
    assert ok.all(), [r for r in rs if r]
    assert it.max() <= 5 and it.mean() <= 3.5
    F, F1, F2 = quad_f_ang(th, a, b, c, d, delta, target)
    assert np.abs(F1).max() < 1e-9 and (F2 > 0).all()
    assert np.allclose(psi, quad_angles(th, a, b, c, d)[0], atol=1e-12)
    def angle_at_v0(k, e):          # law of cosines in V0 V1 V3 for the diagonal e = |V1 V3|
        return math.acos(np.clip((a[k] ** 2 + d[k] ** 2 - e * e) / (2 * a[k] * d[k]), -1, 1))

    for k in range(0, P, 20):
        e_lo = max(abs(a[k] - d[k]), abs(b[k] - c[k]))
        e_hi = min(a[k] + d[k], b[k] + c[k])
        row = (a[k:k + 1], b[k:k + 1], c[k:k + 1], d[k:k + 1], delta[k:k + 1], target[k:k + 1])
        ref = minimize_scalar(lambda x: quad_f_ang(np.array([x]), *row)[0][0], method="bounded",
                              bounds=(angle_at_v0(k, e_lo), angle_at_v0(k, e_hi)), options={"xatol": 1e-12}).x
        assert th[k] == pytest.approx(ref, abs=1e-6)


@pytest.mark.parametrize("N", [5, 6, 7])
def test_closed_start_is_the_minimum_of_f_ang(N):
    """The labelling-free start for fans (Gauss-Newton on the closure conditions) closes the
    polygon and is the minimum Newton finds from the paper's start; from it Newton has
    converged at once."""
    from pipeline.unfold import _closed_start

    rng = np.random.default_rng(20 + N)
    P = 10
    _, s, psi = _random_polygons(rng, P, N)
    est = psi + rng.normal(0, 0.01, (P, N))                      # nearly closed estimates
    closed = _closed_start(s, est)
    assert np.abs(closed - est).max() < 0.1
    _, gap = polygon_from_angles(closed, s)
    assert gap.max() < 1e-9 * s.sum(1).min()
    assert closed.sum(1) == pytest.approx(np.full(P, (N - 2) * np.pi), abs=1e-12)
    zero = np.zeros((P, N))
    th, ps, it, ok, rs = solve_fans(s, zero, est)                # Psi* = est, from the chain
    assert ok.all(), rs
    assert np.allclose(ps, closed, atol=1e-9)
    from pipeline.unfold import TOL, _FanNewton
    newton = _FanNewton(s, zero, est, max_iterations=30, tolerance=1e-12, tol=TOL, psi_start=closed).run()
    assert (newton.status == 1).all() and newton.iterations.max() <= 2


def test_closed_form_newton_step_matches_the_eigendecomposition():
    """n = 2 fans: the saddle-free Newton step -Q |Lambda|^-1 Q^T g in closed form equals the
    one from LAPACK's eigh, for definite, indefinite and nearly singular Hessians."""
    from pipeline.unfold import _newton_direction_2x2

    rng = np.random.default_rng(5)
    H = rng.normal(size=(600, 2, 2)) * rng.choice([1e-3, 1.0, 1e4], (600, 1, 1))
    H = H + np.swapaxes(H, 1, 2)
    H[:200] = H[:200] @ np.swapaxes(H[:200], 1, 2)                  # positive definite
    H[200:300, 1, 1] = H[200:300, 0, 1] ** 2 / H[200:300, 0, 0]      # singular
    H[300:320, 0, 1] = H[300:320, 1, 0] = 0.0                       # diagonal
    g = rng.normal(size=(600, 2))
    lam, Q = np.linalg.eigh(H)
    lam = np.maximum(np.abs(lam), 1e-10 * np.maximum(np.abs(lam).max(-1, keepdims=True), 1.0))
    ref = -np.einsum("pij,pj->pi", Q, np.einsum("pji,pj->pi", Q, g) / lam)
    got = _newton_direction_2x2(H[:, 0, 0], H[:, 0, 1], H[:, 1, 1], g.T, 1e-10).T
    assert np.allclose(got, ref, rtol=1e-7, atol=1e-12 * np.abs(ref).max())


def test_line_search_batch_takes_the_same_steps():
    """Trying several halvings per pass picks the step that halving one length at a time picks:
    the same iterates, iterations and answers for every line_search_batch."""
    from pipeline.unfold import Tolerances

    rng = np.random.default_rng(8)
    P, N = 16, 6
    _, s, psi = _random_polygons(rng, P, N, jitter=0.3)
    delta = rng.normal(0, 0.1, (P, N))
    target = np.clip(psi + delta + rng.normal(0, 0.3, (P, N)), 0.05, 2 * np.pi - 0.05)  # far: backtracking
    runs = [solve_fans(s, delta, target, tol=Tolerances(line_search_batch=k)) for k in (1, 3, 8)]
    for th, ps, it, ok, rs in runs[1:]:
        assert (it == runs[0][2]).all() and (ok == runs[0][3]).all()
        assert np.allclose(th[ok], runs[0][0][ok], atol=1e-12)


@pytest.mark.parametrize("sides", [[10.0, 10.0, 10.0, 10.0], [3.0, 4.0, 5.0, 6.0], [10.0, 12.0, 9.0, 11.0, 10.5],
                                   [30.0, 8.0, 9.0, 7.0, 8.0], [20.0, 1.0, 1.0, 1.0, 18.5]])
def test_cyclic_polygon_has_the_sides_and_a_circumcircle(sides):
    """The fallback start for fans: the convex polygon through a circle with the given sides,
    with its centre inside (regular-ish) or outside (one long side)."""
    from pipeline.unfold import _cyclic_polygon

    s = np.array([sides])
    V = _cyclic_polygon(s)[0]
    assert np.allclose(np.linalg.norm(np.roll(V, -1, 0) - V, axis=1), sides, rtol=1e-10)
    R = np.linalg.norm(V, axis=1)
    assert np.allclose(R, R[0], rtol=1e-12)
    assert _shoelace(V) > 0 and (_interior_angles(V) < np.pi).all()


def test_fan_through_picks_the_first_rotation_in_order_that_fits():
    """Every rotation of every polygon is tried at once; the answer is the one of trying them in
    order one at a time: the first whose fan passes through the given angles, else the first."""
    from pipeline.unfold import TOL, _fan_chain, _fan_through

    rng = np.random.default_rng(21)
    for N in (5, 6, 7):
        P = 24
        V, s, psi = _random_polygons(rng, P, N, jitter=0.35)
        psi = psi.copy()
        psi[::3] += rng.normal(0, 0.3, (len(psi[::3]), N))        # angles of no closed polygon
        order = np.argsort(rng.random((P, N)), 1)
        roll, fits = _fan_through(s, psi, order)
        for k in range(P):
            want, found = order[k, 0], False
            for r in order[k]:
                g = (np.arange(N) + r) % N
                last = _fan_chain(s[k:k + 1, g], psi[k:k + 1, g])[1][0]
                if np.abs(last - psi[k, g][N - 3:N - 1]).max() <= TOL.start_match:
                    want, found = r, True
                    break
            assert roll[k] == want and fits[k] == found
        assert fits[1::3].all() and not fits[::3].all()


def test_fan_newton_stopped_rows_do_not_change_the_others():
    """Full steps evaluate every row at once, running or not; rows stopped on the way (settled
    polygons) leave the iterates of the others exactly as they are without them."""
    from pipeline.unfold import TOL, _CONVERGED, _FanNewton

    rng = np.random.default_rng(22)
    P, N = 12, 6
    _, s, psi = _random_polygons(rng, P, N, jitter=0.3)
    delta = rng.normal(0, 0.05, (P, N))
    target = psi + delta + rng.normal(0, 0.05, (P, N))
    kw = dict(max_iterations=30, tolerance=1e-12, tol=TOL)
    ref = _FanNewton(s, delta, target, **kw).run()
    newton = _FanNewton(s, delta, target, **kw)
    newton.step()
    newton.stop(np.arange(0, P, 2))
    newton.run()
    keep = np.arange(1, P, 2)
    assert (newton.status[keep] == ref.status[keep]).all() and (ref.status == _CONVERGED).all()
    assert (newton.iterations[keep] == ref.iterations[keep]).all()
    assert np.array_equal(newton.theta[:, keep], ref.theta[:, keep])
    assert np.array_equal(newton.F[keep], ref.F[keep])
