"""Lines of curvature (paper 3.1, 3.3, eq. 2) against closed forms that share no code with the
tracer: the ellipsoid's confocal quadrics, the cyclide's circles, the hyperbolic paraboloid's
asinh invariants, the implicit equations of the three surfaces; plus the net's topology
(paper table 2 patch counts) and the seeding and error contracts.

The nets are the paper's: ellipsoid 80/60/40 with 10 + 9 loops, ring cyclide 100/95/60 with
16 x 14 circles (seeded in unit parameters and, as configs/dupin_cyclide.yaml does, in
curvature-weighted coordinates), z = x y / 100 over [-100, 100]^2 with about 112 patches.
"""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import NetConfig
from pipeline.errors import GeometryError
from pipeline.geometry.analytic import DupinCyclide, Ellipsoid, HyperbolicParaboloid
from pipeline.net import crossings
from pipeline.tracing import RULES, Tracer, Warp, build_net, family_labels, spacing_warps, trace_lines

A, B, C = 80.0, 60.0, 40.0
CYC = dict(a=100.0, b=95.0, mu=60.0)
HP_C = 100.0

# rows, cols of section 3.3 that give the paper's nets (min_interval in cells)
NETS = {
    "ellipsoid": (Ellipsoid(A, B, C), NetConfig(rows=10, cols=20, min_interval=0.5)),
    "dupin_cyclide": (DupinCyclide(**CYC), NetConfig(rows=16, cols=14, min_interval=0.5)),
    "hyperbolic_paraboloid": (HyperbolicParaboloid(HP_C, 100.0), NetConfig(rows=8, cols=7, min_interval=0.5)),
    # configs/dupin_cyclide.yaml: the bisection in curvature-weighted coordinates
    "dupin_cyclide_curvature": (DupinCyclide(**CYC), NetConfig(rows=14, cols=16, min_interval=0.5,
                                                               spacing="curvature")),
}

_CACHE: dict = {}


def net_of(name):
    if name not in _CACHE:
        surface, cfg = NETS[name]
        _CACHE[name] = (surface, build_net(surface, cfg))
    return _CACHE[name]


# ---------------------------------------------------------------- closed forms (independent code)

def principal_dirs_3d(surface, uv, family):
    """(n, 3) unit principal direction of `family` at uv, from the Weingarten matrix
    I^-1 II solved with numpy's eigen-decomposition (not the tracer's formula)."""
    der = surface.evaluate(uv[:, 0], uv[:, 1], order=2)
    n = np.cross(der.r_u, der.r_v)
    n /= np.linalg.norm(n, axis=1)[:, None]
    E, F, G = (np.einsum("ij,ij->i", a, b) for a, b in ((der.r_u, der.r_u), (der.r_u, der.r_v), (der.r_v, der.r_v)))
    L, M, N = (np.einsum("ij,ij->i", x, n) for x in (der.r_uu, der.r_uv, der.r_vv))
    first = np.stack([np.stack([E, F], -1), np.stack([F, G], -1)], -2)
    second = np.stack([np.stack([L, M], -1), np.stack([M, N], -1)], -2)
    w, vec = np.linalg.eig(np.linalg.solve(first, second))
    w, vec = w.real, vec.real
    # the family's signed order (k1 >= k2) comes from the surface-wide labelling of section 3.1
    label = family_labels(surface)[family]
    pick = np.argmax(w, axis=1) if label == 1 else np.argmin(w, axis=1)
    d = vec[np.arange(len(uv)), :, pick]
    t = der.r_u * d[:, :1] + der.r_v * d[:, 1:]
    return t / np.linalg.norm(t, axis=1)[:, None], n


def chord_midpoint_params(surface, line):
    """Parameters of the surface point nearest each chord's midpoint (seam/pole aware)."""
    if isinstance(surface, Ellipsoid):
        mid = 0.5 * (line.xyz[1:] + line.xyz[:-1])
        charts = surface.charts()
        out = []
        for ch in charts:
            u, v = ch.inverse(mid)
            out.append((ch, np.stack([u, v], -1), ch.chart_quality(u, v)))
        return out
    d = np.diff(line.uv, axis=0)
    dom = surface.domain
    for k, (per, size) in enumerate(zip(surface.periodic, (dom.width, dom.height))):
        if per:
            d[:, k] -= size * np.round(d[:, k] / size)
    uv = line.uv[:-1] + 0.5 * d
    return [(surface, uv, np.ones(len(uv)))]


def tangent_errors_deg(surface, line):
    """Angle between every segment (projected on the tangent plane) and the principal direction
    of its family at the segment's midpoint."""
    seg = np.diff(line.xyz, axis=0)
    best = np.full(len(seg), np.inf)
    quality = np.full(len(seg), -1.0)
    for ch, uv, q in chord_midpoint_params(surface, line):
        use = q > quality
        t, n = principal_dirs_3d(ch, uv, line.family)
        s = seg - np.einsum("ij,ij->i", seg, n)[:, None] * n
        s /= np.linalg.norm(s, axis=1)[:, None]
        ang = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", s, t)), 0, 1)))
        best = np.where(use, ang, best)
        quality = np.maximum(q, quality)
    return best


def implicit_distance(surface, xyz):
    """|F| / |grad F| of the implicit equations (mm)."""
    x, y, z = xyz.T
    if isinstance(surface, Ellipsoid):
        f = x * x / A ** 2 + y * y / B ** 2 + z * z / C ** 2 - 1
        g = np.stack([2 * x / A ** 2, 2 * y / B ** 2, 2 * z / C ** 2], -1)
    elif isinstance(surface, DupinCyclide):
        a, b, mu = CYC["a"], CYC["b"], CYC["mu"]
        c = np.sqrt(a * a - b * b)
        q = x * x + y * y + z * z - mu * mu + b * b
        f = q * q - 4 * (a * x - c * mu) ** 2 - 4 * b * b * y * y
        g = np.stack([4 * q * x - 8 * a * (a * x - c * mu), 4 * q * y - 8 * b * b * y, 4 * q * z], -1)
    else:
        f = z - x * y / HP_C
        g = np.stack([-y / HP_C, -x / HP_C, np.ones_like(x)], -1)
    return np.abs(f) / np.linalg.norm(g, axis=1)


def ellipsoidal_coordinates(xyz):
    """(u, v), C < u < B < v < A, of points on the ellipsoid (DESIGN.md ground truth)."""
    Aa, Bb, Cc = A * A, B * B, C * C
    x, y, z = xyz.T
    s1 = Aa + Bb + Cc - np.einsum("ij,ij->i", xyz, xyz)
    s2 = Aa * Bb + Bb * Cc + Cc * Aa - x * x * (Bb + Cc) - y * y * (Aa + Cc) - z * z * (Aa + Bb)
    disc = np.sqrt(np.maximum(s1 * s1 - 4 * s2, 0))
    return 0.5 * (s1 - disc), 0.5 * (s1 + disc)


def circle_fit_residual(xyz):
    """Largest distance from the best-fit circle (plane by SVD, circle by Kasa), / its radius."""
    p = xyz - xyz.mean(axis=0)
    _, _, vt = np.linalg.svd(p, full_matrices=False)
    off_plane = np.abs(p @ vt[2]).max()
    q = p @ vt[:2].T
    sol, *_ = np.linalg.lstsq(np.c_[2 * q, np.ones(len(q))], (q * q).sum(axis=1), rcond=None)
    cx, cy, cc = sol
    radius = np.sqrt(cc + cx * cx + cy * cy)
    return max(np.abs(np.hypot(q[:, 0] - cx, q[:, 1] - cy) - radius).max(), off_plane) / radius


def polyline_tangent(xyz, s, s0):
    """Unit tangent of a dense polyline at arc length s0: derivative of the cubic through the
    four vertices around it (arc-length parameter)."""
    i = int(np.clip(np.searchsorted(s, s0) - 2, 0, len(s) - 4))
    ss, pp = s[i:i + 4], xyz[i:i + 4]
    t = np.zeros(3)
    for k in range(4):  # derivative of the Lagrange basis polynomial k at s0
        others = [ss[j] for j in range(4) if j != k]
        den = np.prod([ss[k] - o for o in others])
        num = sum(np.prod([s0 - o for o in others if o != skip]) for skip in others)
        t += pp[k] * num / den
    return t / np.linalg.norm(t)


# ---------------------------------------------------------------- accuracy

@pytest.mark.parametrize("name", list(NETS))
def test_segments_tangent_to_principal_direction(name):
    surface, net = net_of(name)
    worst = max(tangent_errors_deg(surface, ln).max() for ln in net.lines)
    assert worst < 0.05, f"{name}: a segment is {worst:.4f} deg off its principal direction"


@pytest.mark.parametrize("name", list(NETS))
def test_points_on_surface(name):
    surface, net = net_of(name)
    diag = surface.bbox_diagonal()
    worst = max(implicit_distance(surface, ln.xyz).max() for ln in net.lines)
    assert worst < 1e-6 * diag


@pytest.mark.parametrize("name", ["dupin_cyclide", "dupin_cyclide_curvature"])
def test_cyclide_lines_are_circles(name):
    _, net = net_of(name)
    residuals = [circle_fit_residual(ln.xyz[:-1]) for ln in net.lines]
    assert max(residuals) < 1e-5


def test_ellipsoid_lines_on_confocal_quadrics():
    _, net = net_of("ellipsoid")
    for ln in net.lines:
        u, v = ellipsoidal_coordinates(ln.xyz)
        spread = min(np.ptp(u), np.ptp(v)) / (A * A - C * C)
        assert spread < 1e-6, (ln.family, ln.seed, spread)


def test_hyperbolic_paraboloid_asinh_invariant():
    _, net = net_of("hyperbolic_paraboloid")
    for ln in net.lines:
        a, b = np.arcsinh(ln.xyz[:, 0] / HP_C), np.arcsinh(ln.xyz[:, 1] / HP_C)
        assert min(np.ptp(a + b), np.ptp(a - b)) < 1e-6


@pytest.mark.parametrize("name", list(NETS))
def test_families_cross_at_right_angles(name):
    surface, net = net_of(name)
    count, worst = 0, 0.0
    for a in net.family("max"):
        sa = a.arclength()
        for b in net.family("min"):
            c = crossings(a, b)
            sb = b.arclength()
            for s0a, s0b in zip(c["s_a"], c["s_b"]):
                ta, tb = polyline_tangent(a.xyz, sa, s0a), polyline_tangent(b.xyz, sb, s0b)
                worst = max(worst, abs(90.0 - np.degrees(np.arccos(np.clip(abs(ta @ tb), 0, 1)))))
                count += 1
    assert count > 50
    assert worst < 0.05, f"{name}: crossing {worst:.4f} deg off a right angle"


# ---------------------------------------------------------------- topology of the paper's nets

def winding(xyz, axis):
    """Times a closed polyline winds around a coordinate axis (0: x, 2: z)."""
    i, j = [(1, 2), None, (0, 1)][axis]
    ang = np.unwrap(np.arctan2(xyz[:, j], xyz[:, i]))
    return int(round((ang[-1] - ang[0]) / (2 * np.pi)))


def test_ellipsoid_net_is_the_papers():
    """9 loops around the z axis (the equator z = 0 among them) and 10 around the x axis, all
    closed: 2 (2p + 1)(2q) = 180 crossings, 182 patches (DESIGN.md topology facts)."""
    _, net = net_of("ellipsoid")
    assert all(ln.closed and ln.ends == ("closed", "closed") for ln in net.lines)
    assert all(np.array_equal(ln.xyz[0], ln.xyz[-1]) for ln in net.lines)
    around_z = [ln for ln in net.lines if abs(winding(ln.xyz, 2)) == 1]
    around_x = [ln for ln in net.lines if abs(winding(ln.xyz, 0)) == 1]
    assert len(around_z) == 9 and len(around_x) == 10
    assert {ln.family for ln in around_z} == {"min"} and {ln.family for ln in around_x} == {"max"}
    assert sum(np.abs(ln.xyz[:, 2]).max() < 1e-6 for ln in around_z) == 1      # the equator
    crossings_total = sum(len(crossings(a, b)["s_a"]) for a in net.family("max") for b in net.family("min"))
    assert crossings_total == 180
    assert net.counts()["umbilics"] == 4


@pytest.mark.parametrize("name", ["dupin_cyclide", "dupin_cyclide_curvature"])
def test_cyclide_net_is_16_by_14_circles(name):
    _, net = net_of(name)
    assert sorted([net.counts()["lines_max"], net.counts()["lines_min"]]) == [14, 16]
    assert all(ln.closed for ln in net.lines)
    crossings_total = sum(len(crossings(a, b)["s_a"]) for a in net.family("max") for b in net.family("min"))
    assert crossings_total == 224   # a torus: faces = crossings


def test_hyperbolic_paraboloid_net_has_about_112_patches():
    _, net = net_of("hyperbolic_paraboloid")
    assert all(ln.ends == ("boundary", "boundary") for ln in net.lines)
    crossings_total = sum(len(crossings(a, b)["s_a"]) for a in net.family("max") for b in net.family("min"))
    patches = 1 + len(net.lines) + crossings_total   # a disk cut by boundary-to-boundary chords
    assert abs(patches - 112) <= 0.1 * 112


def test_boundary_ends_exactly_on_the_boundary():
    surface, net = net_of("hyperbolic_paraboloid")
    for ln in net.lines:
        for p in (ln.uv[0], ln.uv[-1]):
            assert np.isclose(np.abs(p).max(), 100.0, rtol=0, atol=1e-12)
        assert np.all(np.abs(ln.uv) <= 100.0)


def test_spacing_is_reported_and_even_enough():
    for name in NETS:
        _, net = net_of(name)
        sp = net.spacing()
        for fam in ("max", "min"):
            assert sp[fam]["count"] > 0
            assert 0 < sp[fam]["min_mm"] <= sp[fam]["mean_mm"] <= sp[fam]["max_mm"]


def test_family_labels_by_summed_curvature():
    """On the ellipsoid (outward normal, k1 >= k2 < 0) the larger |k| is k2: 'max' is k2."""
    assert family_labels(Ellipsoid(A, B, C)) == {"max": -1, "min": 1}
    labels = family_labels(DupinCyclide(**CYC))
    assert set(labels.values()) == {1, -1}


# ---------------------------------------------------------------- tracing contracts

def test_ellipsoid_line_over_a_pole_of_the_main_chart_closes():
    surface = Ellipsoid(A, B, C)
    # the loop x = 0 ... passes right over the z poles (0, 0, +-c)
    lines = trace_lines(surface, [[np.pi / 2, 0.0], [0.3, 1.45]], "max")
    for ln in lines:
        assert ln.closed
        assert implicit_distance(surface, ln.xyz).max() < 1e-9 * 200
        assert ln.chart is not None and set(np.unique(ln.chart)) <= {0, 1}
        u, v = ellipsoidal_coordinates(ln.xyz)
        assert min(np.ptp(u), np.ptp(v)) < 1e-6 * (A * A - C * C)


def test_cyclide_circle_across_the_seam_closes():
    surface = DupinCyclide(**CYC)
    lines = trace_lines(surface, [[2 * np.pi - 1e-3, 1.0], [1.0, 2 * np.pi - 1e-3]], ["max", "min"])
    for ln in lines:
        assert ln.closed and np.array_equal(ln.uv[0], ln.uv[-1])
        assert np.all((ln.uv >= 0) & (ln.uv < 2 * np.pi))
        assert circle_fit_residual(ln.xyz[:-1]) < 1e-5
        assert ln.length == pytest.approx(ln.arclength()[-1])


def test_batch_tracing_equals_one_by_one():
    surface = HyperbolicParaboloid(HP_C, 100.0)
    seeds = np.array([[10.0, -30.0], [-60.0, 40.0], [55.0, 75.0]])
    together = trace_lines(surface, seeds, "min")
    for seed, line in zip(seeds, together):
        alone = trace_lines(surface, [seed], "min")[0]
        # the same curve (sample counts may differ by rounding of the batch arithmetic)
        assert np.abs(alone.xyz[[0, -1]] - line.xyz[[0, -1]]).max() < 1e-8
        assert alone.length == pytest.approx(line.length, rel=1e-6)
        gap = np.linalg.norm(alone.xyz[:, None] - line.xyz[None], axis=2).min(axis=1)
        seg = np.linalg.norm(np.diff(line.xyz, axis=0), axis=1).max()
        assert gap.max() < 0.51 * seg


def test_lines_are_polylines_from_one_boundary_to_the_other():
    surface = HyperbolicParaboloid(HP_C, 100.0)
    ln = trace_lines(surface, [[0.0, 0.0]], "max")[0]
    assert ln.ends == ("boundary", "boundary")
    seg = np.linalg.norm(np.diff(ln.xyz, axis=0), axis=1)
    assert seg.max() <= 0.0041 * surface.bbox_diagonal()
    # through the saddle point along a diagonal: (-100, -100) to (100, 100) or the other one
    assert np.allclose(np.abs(ln.uv[[0, -1]]), 100.0)


def test_seed_outside_the_domain_is_a_clear_error():
    surface = Ellipsoid(A, B, C)
    with pytest.raises(GeometryError) as err:
        trace_lines(surface, [[0.3, 0.1], [0.2, 2.0]], "max")
    assert "(u, v) = (0.2, 2)" in str(err.value) and "outside the domain" in str(err.value)
    assert "max" in str(err.value)
    # a periodic parameter wraps: u = 7 is u = 7 - 2 pi
    assert trace_lines(surface, [[7.0, 0.1]], "max")[0].closed


def test_seed_on_an_umbilic_is_a_clear_error():
    surface = Ellipsoid(A, B, C)
    tracer = Tracer(surface)
    u, v = tracer.umbilics_uv[0]
    with pytest.raises(GeometryError) as err:
        tracer.trace([[u, v]], "min")
    assert "umbilic" in str(err.value) and f"{u:.6g}" in str(err.value)
    with pytest.raises(ValueError):
        tracer.trace([[0.1, 0.1]], "maximum")


def test_hyperbolic_paraboloid_seed_outside_is_an_error():
    with pytest.raises(GeometryError, match=r"\(u, v\) = \(120, 0\)"):
        trace_lines(HyperbolicParaboloid(HP_C, 100.0), [[120.0, 0.0]], "min")


# ---------------------------------------------------------------- spacing (NetConfig.spacing)

def cyclide_strip_shares(net, floor=RULES.curvature_floor, n=720):
    """{0: shares of u-circles, 1: shares of v-circles}: the measure (|K| + floor mean|K|) dA
    between cyclically neighbouring circles of each family, as fractions of the whole; K from
    det(I^-1 II) on an n x n midpoint grid of the cyclide's (u, v)."""
    surface = DupinCyclide(**CYC)
    g = (np.arange(n) + 0.5) / n * 2 * np.pi
    uu, vv = np.meshgrid(g, g, indexing="ij")
    der = surface.evaluate(uu.ravel(), vv.ravel(), order=2)
    normal = np.cross(der.r_u, der.r_v)
    W = np.linalg.norm(normal, axis=1)
    normal /= W[:, None]
    E, F, G = (np.einsum("ij,ij->i", a, b) for a, b in ((der.r_u, der.r_u), (der.r_u, der.r_v), (der.r_v, der.r_v)))
    L, M, N = (np.einsum("ij,ij->i", x, normal) for x in (der.r_uu, der.r_uv, der.r_vv))
    K = np.abs((L * N - M * M) / (E * G - F * F))
    rho = ((K + floor * np.sum(K * W) / np.sum(W)) * W).reshape(n, n)
    out = {}
    for k, marginal in ((0, rho.sum(axis=1)), (1, rho.sum(axis=0))):
        pos = np.sort([ln.uv[0, k] for ln in net.lines if np.ptp(ln.uv[:, k]) < 1e-9])
        cum = np.concatenate([[0.0], np.cumsum(marginal)])
        c = np.interp(pos, np.concatenate([[0.0], g + np.pi / n]), cum)
        out[k] = np.diff(np.concatenate([c, [c[0] + cum[-1]]])) / cum[-1]
    return out


def test_curvature_spacing_equalises_curvature_between_cyclide_circles():
    """Uniform parameters leave one cyclide strip 4.7 times the curvature of another; the
    curvature-weighted bisection gives every strip the same share (the circles are parameter
    lines, so the separable warps are exact here)."""
    even = cyclide_strip_shares(net_of("dupin_cyclide_curvature")[1])
    plain = cyclide_strip_shares(build_net(DupinCyclide(**CYC), NetConfig(rows=14, cols=16)))
    for k in (0, 1):
        assert len(even[k]) == (16, 14)[k]
        assert even[k].max() / even[k].min() < 1.02, even[k]
    assert max(plain[k].max() / plain[k].min() for k in (0, 1)) > 4.0


def test_warp_is_a_monotone_bijection_of_the_unit_interval():
    density = np.array([1.0, 3.0, 0.5, 2.0])
    w = Warp(density)
    x = np.linspace(0, 1, 101)
    y = w.fwd(x)
    assert y[0] == 0.0 and y[-1] == 1.0 and np.all(np.diff(y) > 0)
    np.testing.assert_allclose(w.inv(y), x, atol=1e-15)
    np.testing.assert_allclose(w.fwd([0.25, 0.5, 0.75]), np.cumsum(density)[:3] / density.sum())
    np.testing.assert_allclose(w.slope(np.array([0.1, 0.3, 0.6, 0.9])), density / density.mean())
    identity = Warp()
    assert identity.identity and np.array_equal(identity.fwd(x), x) and np.all(identity.slope(x) == 1)


def test_spacing_warps_on_a_sphere():
    """Sphere of radius R: dA = R^2 cos v du dv and K = 1/R^2, so both "arc_length" and
    "curvature" leave longitude alone and map latitude to (1 + sin v)/2."""
    sphere = Ellipsoid(50.0, 50.0, 50.0)
    t = np.linspace(0, 1, 41)
    lat = -np.pi / 2 + np.pi * t
    for spacing in ("arc_length", "curvature"):
        ws, wt = spacing_warps(sphere, spacing)
        np.testing.assert_allclose(ws.fwd(t), t, atol=1e-12)
        np.testing.assert_allclose(wt.fwd(t), (1 + np.sin(lat)) / 2, atol=2e-4)
    ws, wt = spacing_warps(sphere, "parameter")
    assert ws.identity and wt.identity
    with pytest.raises(ValueError, match="parameter.*arc_length.*curvature"):
        spacing_warps(sphere, "curvy")


def test_parameter_spacing_is_the_default_and_the_papers():
    assert NetConfig().spacing == "parameter"
    surface = HyperbolicParaboloid(HP_C, 100.0)
    cfg = NETS["hyperbolic_paraboloid"][1]
    a = net_of("hyperbolic_paraboloid")[1]
    b = build_net(surface, cfg.model_copy(update={"spacing": "parameter"}))
    assert [ln.seed for ln in a.lines] == [ln.seed for ln in b.lines]
