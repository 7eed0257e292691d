"""Patches of a net (paper section 4): counts, topology, coverage, corners, the JSON writer.

Nets come from closed forms (tests/nets.py), never from the tracer, except the one test marked
"traced" at the end. Units: mm, mm^2, radians (degrees where named).
"""
from __future__ import annotations

import io
import json
import math
from collections import Counter
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import nets
from pipeline.errors import GeometryError
from pipeline.patch_types import iso_grid_patches, unique_edges
from pipeline.patches import Patches, build_patches

BUILDERS = {"cyclide": nets.cyclide_net, "ellipsoid": nets.ellipsoid_net,
            "paraboloid": nets.paraboloid_net, "bspline": nets.bspline_net}
ANALYTIC = ["cyclide", "ellipsoid", "paraboloid"]


@pytest.fixture(scope="module")
def built():
    """name -> (surface, net, truth, Patches), each built once for the module."""
    out = {}
    for name, make in BUILDERS.items():
        surface, net, truth = make()
        out[name] = (surface, net, truth, build_patches(surface, net))
    return out


def _uses(patches: Patches) -> dict[int, list[bool]]:
    uses: dict[int, list[bool]] = {}
    for p in patches:
        for e, rev in p.edges:
            uses.setdefault(e.id, []).append(rev)
    return uses


# ---------------------------------------------------------------- counts and topology

def test_cyclide_is_16_by_14_quads(built):
    _, _, truth, P = built["cyclide"]
    assert len(P) == 224 and P.by_sides == {"4": 224}
    assert (P.vertices, P.edges, P.faces) == (truth["vertices"], truth["edges"], truth["faces"])
    assert P.euler == P.euler_expected == 0
    assert not P.warnings


def test_ellipsoid_has_182_patches_four_two_sided(built):
    _, _, truth, P = built["ellipsoid"]
    assert len(P) == 182 and P.by_sides == truth["by_sides"] == {"2": 4, "4": 178}
    assert (P.vertices, P.edges, P.faces) == (180, 360, 182)
    assert P.euler == P.euler_expected == 2
    assert not P.warnings


def test_each_two_sided_patch_holds_its_own_umbilic(built):
    _, _, truth, P = built["ellipsoid"]
    umb = truth["umbilics"]
    nearest = []
    for p in P:
        if p.sides == 2:
            centre = P.corner_xyz[p.id].mean(0)
            nearest.append(int(np.argmin(np.linalg.norm(umb - centre, axis=1))))
    assert sorted(nearest) == [0, 1, 2, 3]


def test_paraboloid_faces_match_the_picture_in_asinh_coordinates(built):
    _, _, truth, P = built["paraboloid"]
    assert len(P) == truth["faces"] == sum(truth["by_sides"].values())
    assert P.by_sides == truth["by_sides"]
    assert {"3", "5"} <= set(P.by_sides)          # boundary triangles and pentagons
    assert P.euler == P.euler_expected == 1


def test_bspline_synthetic_net_t_and_l_junctions(built):
    _, _, truth, P = built["bspline"]
    assert len(P) == truth["faces"] and P.by_sides == truth["by_sides"]
    assert P.dropped_lines == truth["dropped"]
    assert sum("bounds no patch" in w for w in P.warnings) == 2
    five = [p for p in P if p.sides == 5]
    six = [p for p in P if p.sides == 6]
    # the straight side of the T-junction: one corner with target pi
    assert np.sum(np.isclose(five[0].corner_targets, math.pi)) == 1
    # the reflex side of the L: one corner with target 3 pi / 2, measured above pi
    k = int(np.argmax(six[0].corner_targets))
    assert six[0].corner_targets[k] == pytest.approx(1.5 * math.pi)
    assert P.corner_angles[six[0].id][k] > math.pi


def test_closed_lines_on_a_phase_shifted_cyclide_away_from_samples():
    surface, net, truth = nets.cyclide_net(phase=0.123, samples=331)
    P = build_patches(surface, net)
    assert len(P) == 224 and P.euler == 0


@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(m=st.integers(2, 7), n=st.integers(2, 7), phase=st.floats(0.0, 2 * math.pi))
def test_cyclide_m_by_n_lines_give_m_n_quads(m, n, phase):
    surface, net, _ = nets.cyclide_net(m=m, n=n, samples=180, phase=phase)
    P = build_patches(surface, net)
    assert P.by_sides == {"4": m * n} and P.euler == 0


@settings(max_examples=5, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(shift=st.floats(0.01, 0.08) | st.floats(-0.08, -0.01), n_plus=st.integers(3, 8),
       n_minus=st.integers(3, 8))
def test_paraboloid_face_count_is_one_plus_chords_plus_crossings(shift, n_plus, n_minus):
    surface, net, truth = nets.paraboloid_net(n_plus=n_plus, n_minus=n_minus, shift=shift,
                                              spacing_mm=1.5)
    P = build_patches(surface, net)
    assert len(P) == 1 + n_plus + n_minus + truth["crossings"]
    assert P.by_sides == truth["by_sides"]


def test_lines_through_domain_corners_merge_with_them():
    # odd counts and no shift: the middle lines run exactly through two corners each
    surface, net, truth = nets.paraboloid_net(n_plus=5, n_minus=5, shift=0.0, spacing_mm=1.5)
    P = build_patches(surface, net)
    assert P.euler == 1
    assert abs(P.area_3d_mm2 - truth["area"]) / truth["area"] < 1e-3
    assert all(p.corner_targets.min() > 0.1 for p in P)   # no sliver at a corner


def test_a_face_around_a_pole_of_every_chart():
    # half of the ellipsoid's lines: the largest face holds (0, 0, -c) (its boundary winds in
    # the z chart) and its boundary runs through the x chart's pole (-a, 0, 0)
    surface, net, truth = nets.ellipsoid_net(p=3, q=3, samples=480, halves=True)
    P = build_patches(surface, net)
    assert (P.vertices, P.faces, P.euler) == (truth["vertices"], truth["faces"], 2)
    assert abs(P.area_3d_mm2 - truth["area"]) / truth["area"] < 1e-4
    big = max(P, key=lambda p: p.area_3d_mm2)
    assert big.area_3d_mm2 > 0.3 * truth["area"]
    assert np.min(np.linalg.norm(P.corner_xyz[big.id] - [-80.0, 0.0, 0.0], axis=1)) < 1e-6


def _ellipsoid_band(a, b, c, v_top, n=96):
    """Area of the z-chart band v < v_top: |r_u x r_v| = cos v sqrt(b^2 c^2 cos^2 v cos^2 u
    + a^2 c^2 cos^2 v sin^2 u + a^2 b^2 sin^2 v), Gauss-Legendre."""
    x, w = np.polynomial.legendre.leggauss(n)
    u = np.pi * (x + 1)
    v = -np.pi / 2 + (x + 1) * (v_top + np.pi / 2) / 2
    uu, vv = np.meshgrid(u, v)
    cv = np.cos(vv)
    f = cv * np.sqrt((b * c * cv * np.cos(uu)) ** 2 + (a * c * cv * np.sin(uu)) ** 2
                     + (a * b * np.sin(vv)) ** 2)
    return float(w @ f @ w * np.pi * (v_top + np.pi / 2) / 2)


@pytest.mark.parametrize("lat", [0.0, -0.3, 0.5, 1.2])
@pytest.mark.parametrize("direction", [1, -1])
def test_areas_of_latitude_caps_either_side(lat, direction):
    # a loop of latitude is the boundary of the cap on its left: the north cap when u grows
    from pipeline import patches as pm
    from pipeline.geometry.analytic import Ellipsoid
    a, b, c = 80.0, 60.0, 40.0
    surface = Ellipsoid(a, b, c)
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    uv = np.column_stack([np.mod(direction * t, 2 * np.pi), np.full_like(t, lat)])
    area = pm._face_areas(pm._Atlas(surface), [surface.points(uv[:, 0], uv[:, 1])], [uv], pm.TOL)[0]
    south = _ellipsoid_band(a, b, c, lat)
    want = nets.ellipsoid_area(a, b, c) - south if direction == 1 else south
    assert area == pytest.approx(want, rel=1e-5)


# ---------------------------------------------------------------- coverage and sharing

@pytest.mark.parametrize("name", list(BUILDERS))
def test_patches_cover_the_surface(built, name):
    _, _, truth, P = built[name]
    total = sum(p.area_3d_mm2 for p in P)
    assert total == pytest.approx(P.area_3d_mm2)
    assert abs(total - truth["area"]) / truth["area"] < 1e-3


def test_cyclide_patch_areas_match_the_reference_iso_grid(built):
    surface, _, _, P = built["cyclide"]
    ref = iso_grid_patches(surface, np.arange(16) * 2 * math.pi / 16, np.arange(14) * 2 * math.pi / 14)
    a = np.sort([p.area_3d_mm2 for p in P])
    b = np.sort([p.area_3d_mm2 for p in ref])
    np.testing.assert_allclose(a, b, rtol=1e-7)


@pytest.mark.parametrize("name", ["cyclide", "ellipsoid"])
def test_every_edge_is_shared_by_two_patches_on_closed_surfaces(built, name):
    _, _, _, P = built[name]
    for eid, dirs in _uses(P).items():
        assert sorted(dirs) == [False, True], eid
    assert all(e.kind != "boundary" for e in unique_edges(P.patches))


@pytest.mark.parametrize("name", ["paraboloid", "bspline"])
def test_open_surfaces_boundary_edges_once_line_edges_twice(built, name):
    _, _, _, P = built[name]
    kinds = {e.id: e.kind for e in unique_edges(P.patches)}
    for eid, dirs in _uses(P).items():
        if kinds[eid] == "boundary":
            assert dirs == [False]
        else:
            assert sorted(dirs) == [False, True]


@pytest.mark.parametrize("name", list(BUILDERS))
def test_edges_chain_around_each_patch_counter_clockwise(built, name):
    surface, _, _, P = built[name]
    for p in P:
        ends = []
        for e, rev in p.edges:
            uv = e.uv[::-1] if rev else e.uv
            ends.append(surface.points(uv[[0, -1], 0], uv[[0, -1], 1]))
        for k in range(p.n):
            np.testing.assert_allclose(ends[k][1], ends[(k + 1) % p.n][0], atol=1e-8)
        np.testing.assert_allclose(np.array([x[0] for x in ends]), P.corner_xyz[p.id], atol=1e-8)
    # positive areas are only possible with counter-clockwise faces (Green's theorem)
    assert all(p.area_3d_mm2 > 0 for p in P)


# ---------------------------------------------------------------- corners

@pytest.mark.parametrize("name", ANALYTIC)
def test_crossings_are_right_angles_within_005_deg(built, name):
    _, _, _, P = built[name]
    for p in P:
        meas = P.corner_angles[p.id]
        line_line = np.isclose(p.corner_targets, math.pi / 2)
        assert np.all(np.degrees(np.abs(meas[line_line] - math.pi / 2)) < 0.05)


def test_boundary_corners_use_the_true_3d_angle(built):
    surface, _, _, P = built["paraboloid"]
    seen_corner = 0
    for p in P:
        kinds = [e.kind for e, _ in p.edges]
        for k in range(p.n):
            if "boundary" in (kinds[k], kinds[k - 1]):
                assert p.corner_targets[k] == pytest.approx(P.corner_angles[p.id][k], abs=1e-12)
            if kinds[k] == kinds[k - 1] == "boundary":
                # a corner of the square: the angle between the sides r_u = (1, 0, y/c) and
                # r_v = (0, 1, x/c), each pointing into the square
                x, y, _ = P.corner_xyz[p.id][k]
                ru = -np.sign(x) * np.array([1, 0, y / 100.0])
                rv = -np.sign(y) * np.array([0, 1, x / 100.0])
                want = math.acos(ru @ rv / np.linalg.norm(ru) / np.linalg.norm(rv))
                assert p.corner_targets[k] == pytest.approx(want, abs=1e-9)
                seen_corner += 1
    assert seen_corner == 4


def test_two_sided_patches_are_split_in_the_middle_and_shared(built):
    _, _, _, P = built["ellipsoid"]
    two = [p for p in P if p.sides == 2]
    assert len(two) == 4
    halves = set()
    for p in two:
        assert p.n == 4
        np.testing.assert_allclose(p.corner_targets[[1, 3]], math.pi)
        assert all(e.split_of is not None for e, _ in p.edges)
        halves |= {e.id for e, _ in p.edges}
    # each half is used by the lens and by the neighbour across it, which gets a pi corner
    uses = _uses(P)
    assert all(sorted(uses[h]) == [False, True] for h in halves)
    neighbours = [p for p in P if p.sides == 4 and any(e.id in halves for e, _ in p.edges)]
    assert len(neighbours) == 8
    assert all(p.n == 5 and np.sum(np.isclose(p.corner_targets, math.pi)) == 1 for p in neighbours)


# ---------------------------------------------------------------- failures

def test_an_empty_net_is_an_error():
    surface, _, _ = nets.cyclide_net(m=2, n=2, samples=60)
    with pytest.raises(GeometryError):
        build_patches(surface, nets.Net([]))


def test_a_face_that_is_an_annulus_fails_euler():
    # two u-circles on the torus joined by one arc: the other annulus between them is no disk
    surface, net, _ = nets.cyclide_net(m=2, n=1, samples=120)
    circles = [ln for ln in net.lines if ln.family == "max"]
    t = np.linspace(-0.3, math.pi + 0.3, 200)
    uv = np.column_stack([t, np.full_like(t, 1.0)])
    arc = nets.Line("min", False, uv, nets.cyclide_point(100.0, 95.0, 60.0, uv[:, 0], uv[:, 1]))
    with pytest.raises(GeometryError, match="Euler"):
        build_patches(surface, nets.Net(circles + [arc]))
    with pytest.raises(GeometryError, match="winds"):   # lenient, but the annulus has no area
        build_patches(surface, nets.Net(circles + [arc]), strict=False)


def test_a_net_without_crossings_has_no_patches():
    surface, net, _ = nets.cyclide_net(m=3, n=3, samples=90)
    only_max = nets.Net([ln for ln in net.lines if ln.family == "max"])
    with pytest.raises(GeometryError, match="no patch"):
        build_patches(surface, only_max)


def test_bad_family_is_named():
    # a duck-typed net (pipeline.net.Line would refuse the family itself)
    surface, net, _ = nets.cyclide_net(m=2, n=2, samples=60)
    lines = [SimpleNamespace(family=ln.family, closed=ln.closed, uv=ln.uv, xyz=ln.xyz) for ln in net.lines]
    lines[0].family = "mid"
    with pytest.raises(GeometryError, match="family"):
        build_patches(surface, SimpleNamespace(lines=lines))


# ---------------------------------------------------------------- patches.json

def test_patches_json_contract_with_unfold(built):
    from pipeline.flatten import flatten_edges
    from pipeline.patches_json import write_patches_json
    from pipeline.unfold import unfold
    surface, _, _, P = built["paraboloid"]
    flat = flatten_edges(surface, P.unique_edges())
    quads = unfold(P.patches, flat, on_failure="report")
    buf = io.StringIO()
    write_patches_json(buf, surface, P, flat=flat, quads=quads)
    data = json.loads(buf.getvalue())
    assert len(data) == len(P)
    keys = {"id", "sides", "area_3d_mm2", "area_2d_mm2", "edges", "corners_2d", "angle_errors_deg"}
    sides = Counter()
    for rec, p in zip(data, P):
        assert set(rec) == keys and rec["id"] == p.id
        sides[str(rec["sides"])] += 1
        assert len(rec["edges"]) == p.n
        assert rec["area_3d_mm2"] == pytest.approx(p.area_3d_mm2, abs=1e-6)
        if rec["corners_2d"] is not None:
            assert len(rec["corners_2d"]) == len(rec["angle_errors_deg"]) == p.n
            assert rec["area_2d_mm2"] > 0
        for k, e in enumerate(rec["edges"]):
            assert set(e) == {"xyz", "length_3d_mm", "length_2d_mm"}
            xyz = np.array(e["xyz"])
            assert xyz.shape[1] == 3
            np.testing.assert_allclose(xyz[0], P.corner_xyz[p.id][k], atol=1e-3)
            poly = np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum()
            assert poly <= e["length_3d_mm"] * (1 + 1e-4)
            assert e["length_3d_mm"] == pytest.approx(poly, rel=1e-3)
            if e["length_2d_mm"] is not None:
                assert e["length_2d_mm"] == pytest.approx(e["length_3d_mm"], rel=1e-3)
    assert dict(sides) == P.by_sides


def test_patches_json_without_unfold_has_null_2d_fields(built, tmp_path):
    from pipeline.patches_json import save_patches_json
    surface, _, _, P = built["cyclide"]
    path = save_patches_json(tmp_path / "patches.json", surface, P)
    data = json.loads(path.read_text())
    assert len(data) == 224
    assert all(r["area_2d_mm2"] is None and r["corners_2d"] is None for r in data)
    assert all(e["length_2d_mm"] is None and e["length_3d_mm"] > 0 for r in data for e in r["edges"])


# ---------------------------------------------------------------- nets from the tracer

def _traced(surface, seeds, **kw):
    from pipeline.net import Net
    from pipeline.tracing import trace_lines
    return Net(tuple(trace_lines(surface, seeds, "max", **kw) + trace_lines(surface, seeds, "min", **kw)))


def _right_angles(P: Patches) -> float:
    """Largest |measured - pi/2| in degrees over the line-line corners."""
    worst = 0.0
    for p in P:
        ll = np.isclose(p.corner_targets, math.pi / 2)
        if ll.any():
            worst = max(worst, float(np.degrees(np.abs(P.corner_angles[p.id][ll] - math.pi / 2)).max()))
    return worst


def test_traced_paraboloid_net():
    from pipeline.geometry.analytic import HyperbolicParaboloid
    c, hw = 100.0, 100.0
    surface = HyperbolicParaboloid(c, hw)
    xs = np.linspace(-85.0, 85.0, 8)
    net = _traced(surface, np.column_stack([xs, 0.3 * xs + 5.0]), umbilics=np.zeros((0, 2)))
    P = build_patches(surface, net)
    # the same picture drawn from each traced line's constant asinh(x/c) +- asinh(y/c)
    consts = {"+": [], "-": []}
    for ln in net.lines:
        X, Y = np.arcsinh(ln.xyz[:, 0] / c), np.arcsinh(ln.xyz[:, 1] / c)
        key = "+" if np.ptp(X + Y) < np.ptp(X - Y) else "-"
        consts[key].append(float(np.mean(X + Y if key == "+" else X - Y)))
    want = nets._diagonal_faces(consts["+"], consts["-"], math.asinh(hw / c))
    assert P.by_sides == want and P.euler == 1
    assert abs(P.area_3d_mm2 - nets.paraboloid_area(c, hw)) / nets.paraboloid_area(c, hw) < 1e-3
    assert _right_angles(P) < 0.05


def test_traced_ellipsoid_net_through_poles():
    from pipeline.geometry.analytic import Ellipsoid
    a, b, c, m = 80.0, 60.0, 40.0, 4
    A, B, C = a * a, b * b, c * c
    u = C + (B - C) * (np.arange(m) + 0.5) / (m + 0.3)      # ellipsoidal coordinates of the seeds
    v = B + (A - B) * (np.arange(m) + 0.6) / (m + 0.3)
    xyz = np.column_stack([np.sqrt(A * (A - u) * (A - v) / ((A - B) * (A - C))),
                           np.sqrt(B * (B - u) * (v - B) / ((A - B) * (B - C))),
                           np.sqrt(C * (u - C) * (v - C) / ((A - C) * (B - C)))])
    surface = Ellipsoid(a, b, c)
    net = _traced(surface, np.column_stack(surface.inverse(xyz)))
    assert all(ln.closed for ln in net.lines)
    P = build_patches(surface, net)
    # each traced line is one component: 2 m^2 crossings, F = V + 2, a lens at every umbilic
    assert (P.vertices, P.faces, P.euler) == (2 * m * m, 2 * m * m + 2, 2)
    assert P.by_sides.get("2") == 4
    area = nets.ellipsoid_area(a, b, c)
    assert abs(P.area_3d_mm2 - area) / area < 1e-3
    assert _right_angles(P) < 0.05


def test_traced_cyclide_net():
    from pipeline.geometry.analytic import DupinCyclide
    surface = DupinCyclide(100.0, 95.0, 60.0)
    t = (np.arange(6) + 0.3) * 2 * math.pi / 6
    P = build_patches(surface, _traced(surface, np.column_stack([t, t]), umbilics=np.zeros((0, 2))))
    assert P.by_sides == {"4": 36} and P.euler == 0
    area = nets.cyclide_area(100.0, 95.0, 60.0)
    assert abs(P.area_3d_mm2 - area) / area < 1e-3
    assert _right_angles(P) < 0.05
