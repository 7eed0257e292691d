"""B-spline and NURBS surfaces: basis, derivatives, exact shapes, control-net files."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import BSpline

from pipeline.errors import InputFileError
from pipeline.geometry import bspline as bs
from pipeline.geometry.bspline import (BSplineSurface, basis_matrices, clamped_uniform_knots,
                                       load_control_net, save_control_net)

ROOT = Path(__file__).resolve().parent.parent
SURFACES = ROOT / "configs" / "surfaces"


def random_net(seed: int, shape=(7, 6), degree=(3, 2), rational=False) -> BSplineSurface:
    """A wavy net with non-uniform knots (a repeated interior knot in u) on [0, 2] x [-1, 1]."""
    rng = np.random.default_rng(seed)
    nu, nv = shape
    p, q = degree
    ku = np.r_[np.zeros(p + 1), np.sort(np.r_[rng.uniform(0.1, 1.9, nu - p - 2), 0.9]), np.full(p + 1, 2.0)]
    kv = np.r_[-np.ones(q + 1), np.sort(rng.uniform(-0.8, 0.8, nv - q - 1)), np.ones(q + 1)]
    gu, gv = np.meshgrid(np.linspace(0, 100, nu), np.linspace(0, 80, nv), indexing="ij")
    ctrl = np.stack([gu, gv, 20 * np.sin(gu / 30) * np.cos(gv / 25)], axis=2) + rng.normal(0, 4, (nu, nv, 3))
    weights = rng.uniform(0.5, 2.0, (nu, nv)) if rational else None
    return BSplineSurface(ctrl, ku, kv, degree, weights, name=f"random{seed}")


def interior_params(surface: BSplineSurface, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Points well inside knot spans, so finite differences do not straddle a knot."""
    rng = np.random.default_rng(seed)

    def pick(knots):
        breaks = np.unique(knots)
        k = rng.integers(0, len(breaks) - 1, n)
        return breaks[k] + (0.2 + 0.6 * rng.random(n)) * (breaks[k + 1] - breaks[k])

    return pick(surface.knots_u), pick(surface.knots_v)


# ---------------------------------------------------------------- basis

@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_basis_matrices_match_scipy_including_derivatives(degree):
    rng = np.random.default_rng(degree)
    knots = np.r_[np.zeros(degree + 1), np.sort(rng.uniform(0, 5, 6)), [2.5] * min(degree, 2),
                  np.full(degree + 1, 5.0)]
    knots.sort()
    n = len(knots) - degree - 1
    x = np.r_[rng.uniform(0, 5, 300), 0.0, 5.0, 2.5]
    mats = basis_matrices(knots, degree, x, 3)
    for k, mat in enumerate(mats):
        ref = BSpline(knots, np.eye(n), degree)(x, nu=k) if k <= degree else np.zeros((len(x), n))
        scale = max(1.0, np.abs(ref).max())
        assert np.abs(mat.toarray() - ref).max() <= 1e-10 * scale, f"derivative {k}"
    assert np.allclose(mats[0].sum(axis=1), 1.0)  # partition of unity


def test_clamped_uniform_knots():
    k = clamped_uniform_knots(6, 3)
    assert k.tolist() == [0, 0, 0, 0, 1 / 3, 2 / 3, 1, 1, 1, 1]


# ---------------------------------------------------------------- derivatives

DERIVS = {"r_u": ("r", "u"), "r_v": ("r", "v"), "r_uu": ("r_u", "u"), "r_uv": ("r_u", "v"),
          "r_vv": ("r_v", "v"), "r_uuu": ("r_uu", "u"), "r_uuv": ("r_uu", "v"),
          "r_uvv": ("r_uv", "v"), "r_vvv": ("r_vv", "v")}


@pytest.mark.parametrize("rational", [False, True], ids=["polynomial", "rational"])
@pytest.mark.parametrize("degree", [(3, 2), (3, 3), (4, 3)])
def test_derivatives_match_finite_differences_to_third_order(rational, degree):
    surf = random_net(11, shape=(8, 7), degree=degree, rational=rational)
    u, v = interior_params(surf, 200, seed=3)
    exact = surf.evaluate(u, v, order=3)
    h = 1e-5
    for name, (lower, direction) in DERIVS.items():
        du, dv = (h, 0.0) if direction == "u" else (0.0, h)
        plus = getattr(surf.evaluate(u + du, v + dv, order=3), lower)
        minus = getattr(surf.evaluate(u - du, v - dv, order=3), lower)
        fd = (plus - minus) / (2 * h)
        got = getattr(exact, name)
        scale = np.abs(got).max()
        assert np.abs(fd - got).max() <= 1e-6 * scale, name


def test_order_one_and_two_leave_higher_derivatives_out():
    surf = random_net(2)
    d1 = surf.evaluate([0.5], [0.1], order=1)
    d2 = surf.evaluate([0.5], [0.1], order=2)
    assert d1.r_uu is None and d2.r_uu is not None and d2.r_uuu is None


def test_chunked_evaluation_equals_single_pass(monkeypatch):
    surf = random_net(5, rational=True)
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 2, 101), rng.uniform(-1, 1, 101)
    whole = surf.evaluate(u, v, order=3)
    monkeypatch.setattr(bs, "CHUNK", 7)
    parts = surf.evaluate(u, v, order=3)
    for name in ("r", "r_u", "r_vv", "r_uuv", "r_vvv"):
        assert np.array_equal(getattr(whole, name), getattr(parts, name))


# ---------------------------------------------------------------- exact shapes

def cylinder(radius=40.0, height=70.0) -> BSplineSurface:
    """Quarter of a circular cylinder: rational quadratic arc in u, straight line in v."""
    arc = np.array([[radius, 0.0], [radius, radius], [0.0, radius]])
    ctrl = np.array([[[x, y, 0.0], [x, y, height]] for x, y in arc])
    w = np.array([[1.0, 1.0], [math.sqrt(0.5)] * 2, [1.0, 1.0]])
    return BSplineSurface(ctrl, [0, 0, 0, 1, 1, 1], [0, 0, 1, 1], (2, 1), w, name="cylinder")


def test_rational_quarter_circle_extrusion_lies_on_the_cylinder():
    surf = cylinder()
    u, v = np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 5))
    d = surf.evaluate(u.ravel(), v.ravel(), order=2)
    radius = np.hypot(d.r[:, 0], d.r[:, 1])
    assert np.abs(radius - 40.0).max() < 1e-12 * 40
    assert np.allclose(d.r[:, 2], 70.0 * v.ravel())
    # the arc spans exactly a quarter turn
    ang = np.arctan2(d.r[:, 1], d.r[:, 0])
    assert ang.min() == pytest.approx(0, abs=1e-14) and ang.max() == pytest.approx(math.pi / 2)
    # second derivatives of the rational surface: curvature of the u-curves is 1/R
    kappa = np.linalg.norm(np.cross(d.r_u, d.r_uu), axis=1) / np.linalg.norm(d.r_u, axis=1) ** 3
    assert np.allclose(kappa, 1 / 40.0, rtol=1e-12)
    assert np.allclose(d.r_vv, 0) and np.allclose(d.r_uv[:, 2], 0)


def test_bilinear_net_is_reproduced():
    corners = np.array([[[0, 0, 0], [0, 50, 10]], [[80, -5, 3], [90, 60, -20]]], dtype=float)
    surf = BSplineSurface(corners, [0, 0, 1, 1], [0, 0, 1, 1], (1, 1))
    rng = np.random.default_rng(1)
    u, v = rng.random(50), rng.random(50)
    expected = ((1 - u) * (1 - v))[:, None] * corners[0, 0] + ((1 - u) * v)[:, None] * corners[0, 1] \
        + (u * (1 - v))[:, None] * corners[1, 0] + (u * v)[:, None] * corners[1, 1]
    d = surf.evaluate(u, v, order=2)
    assert np.allclose(d.r, expected, atol=1e-12)
    assert np.allclose(d.r_uv, corners[1, 1] - corners[1, 0] - corners[0, 1] + corners[0, 0])


def test_planar_control_net_at_greville_points_is_the_plane():
    # linear precision: control points at the Greville abscissae give r(u, v) = origin + u a + v b
    p = q = 3
    ku, kv = clamped_uniform_knots(9, p), clamped_uniform_knots(6, q)
    gu = np.array([ku[i + 1:i + p + 1].mean() for i in range(9)])
    gv = np.array([kv[j + 1:j + q + 1].mean() for j in range(6)])
    origin, a, b = np.array([5.0, -2.0, 7.0]), np.array([120.0, 10.0, 30.0]), np.array([-8.0, 90.0, 15.0])
    ctrl = origin + gu[:, None, None] * a + gv[None, :, None] * b
    surf = BSplineSurface(ctrl, ku, kv, (p, q))
    u, v = np.meshgrid(np.linspace(0, 1, 13), np.linspace(0, 1, 11))
    d = surf.evaluate(u.ravel(), v.ravel(), order=2)
    assert np.allclose(d.r, origin + u.ravel()[:, None] * a + v.ravel()[:, None] * b, atol=1e-10)
    assert np.allclose(d.r_u, a) and np.allclose(d.r_v, b) and np.allclose(d.r_uu, 0, atol=1e-9)


def test_domain_comes_from_the_knots():
    surf = random_net(1)
    assert (surf.domain.u0, surf.domain.u1, surf.domain.v0, surf.domain.v1) == (0.0, 2.0, -1.0, 1.0)
    # corners interpolate the corner control points (clamped knots)
    pts = surf.points([0, 2, 0, 2], [-1, -1, 1, 1])
    c = surf.control_points
    assert np.allclose(pts, [c[0, 0], c[-1, 0], c[0, -1], c[-1, -1]])


# ---------------------------------------------------------------- files

def valid_net() -> dict:
    ctrl = np.zeros((5, 4, 3))
    ctrl[..., 0], ctrl[..., 1] = np.meshgrid(np.arange(5) * 10.0, np.arange(4) * 10.0, indexing="ij")
    return {"name": "test net", "units": "mm", "degree": [3, 3],
            "knots_u": clamped_uniform_knots(5, 3).tolist(), "knots_v": clamped_uniform_knots(4, 3).tolist(),
            "control_points": ctrl.tolist()}


def write(tmp_path: Path, data, name="net.json") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_save_and_load_round_trip_exactly(tmp_path):
    surf = random_net(4, rational=True)
    path = save_control_net(surf, tmp_path / "sub" / "net.json", description="round trip")
    back = load_control_net(path)
    assert back.name == surf.name and back.degree == surf.degree
    assert np.array_equal(back.control_points, surf.control_points)
    assert np.array_equal(back.weights, surf.weights)
    assert np.array_equal(back.knots_u, surf.knots_u)
    assert [p.name for p in path.parent.iterdir()] == ["net.json"]  # no temp file left behind
    yaml_path = save_control_net(surf, tmp_path / "net.yaml")
    assert np.array_equal(load_control_net(yaml_path).control_points, surf.control_points)


def test_scale_and_units(tmp_path):
    data = valid_net()
    base = load_control_net(write(tmp_path, data))
    assert np.allclose(load_control_net(write(tmp_path, data), scale=0.1).control_points,
                       base.control_points * 0.1)
    data["units"] = "m"
    assert np.allclose(load_control_net(write(tmp_path, data)).control_points, base.control_points * 1000)


def _mutate(key, value):
    def apply(data):
        if value is _DELETE:
            del data[key]
        else:
            data[key] = value(data) if callable(value) else value
        return data
    return apply


_DELETE = object()

BAD_NETS = [
    ("missing control_points", _mutate("control_points", _DELETE), "control_points: required"),
    ("missing knots_v", _mutate("knots_v", _DELETE), "knots_v: required"),
    ("knot count", _mutate("knots_u", lambda d: d["knots_u"][:-2]),
     "knots_u: expected 9 knots for 5 control points of degree 3, got 7"),
    ("non-monotone", _mutate("knots_v", [0, 0, 0, 0, 1, 0.5, 1, 1]), "knots_v: knots must be non-decreasing"),
    ("not clamped", _mutate("knots_u", [0, 0, 0, 0.1, 0.5, 1, 1, 1, 1]), "knots_u: must be clamped"),
    ("nan knot", _mutate("knots_u", [0, 0, 0, 0, float("nan"), 1, 1, 1, 1]), "knots_u: knot 4 is not a finite"),
    ("nan point", _mutate("control_points", lambda d: [[[float("nan"), 0, 0]] + r[1:] for r in d["control_points"]]),
     "control_points: entry [0][0][0] is not a finite number"),
    ("ragged", _mutate("control_points", lambda d: d["control_points"][:-1] + [d["control_points"][-1][:2]]),
     "control_points: rows of different lengths"),
    ("two coordinates", _mutate("control_points", lambda d: [[p[:2] for p in r] for r in d["control_points"]]),
     "control_points: expected an nu x nv x 3 array"),
    ("string entry", _mutate("control_points", lambda d: [[["a", 0, 0]] + r[1:] for r in d["control_points"]]),
     "control_points: entry [0][0][0] must be a number"),
    ("weights shape", _mutate("weights", [[1.0] * 4] * 4), "weights: expected 5 x 4 weights"),
    ("weights negative", _mutate("weights", [[1.0] * 4] * 4 + [[1.0, -1.0, 1.0, 1.0]]),
     "weights: entry [4][1] must be a finite number > 0"),
    ("degree type", _mutate("degree", "cubic"), "degree: expected two integers"),
    ("degree too high", _mutate("degree", [5, 3]), "control_points: degree [5, 3] needs at least 6 x 4"),
    ("units", _mutate("units", "furlong"), "units: must be one of"),
    ("unknown key", _mutate("colour", "red"), "unknown key 'colour'"),
]


@pytest.mark.parametrize("mutation, expected", [(m, e) for _, m, e in BAD_NETS], ids=[n for n, _, _ in BAD_NETS])
def test_malformed_nets_name_the_file_and_the_field(tmp_path, mutation, expected):
    path = write(tmp_path, mutation(valid_net()), name="broken.json")
    with pytest.raises(InputFileError) as info:
        load_control_net(path)
    message = str(info.value)
    assert "broken.json" in message
    assert expected in message


@pytest.mark.parametrize("name, text, expected", [
    ("bad.json", '{"degree": [3, 3], ', "not valid JSON: line 1"),
    ("bad.yaml", "degree: [3, 3\nknots_u: [", "not valid YAML"),
    ("list.json", "[1, 2, 3]", "expected a mapping"),
    ("net.txt", "{}", "unsupported control-net format"),
])
def test_unparsable_files(tmp_path, name, text, expected):
    with pytest.raises(InputFileError, match=expected) as info:
        load_control_net(write(tmp_path, text, name=name))
    assert name in str(info.value)


def test_missing_file_is_an_input_file_error_and_an_oserror(tmp_path):
    with pytest.raises(OSError, match="nothere.json: cannot read"):
        load_control_net(tmp_path / "nothere.json")


def test_yaml_net_loads(tmp_path):
    import yaml
    path = tmp_path / "net.yml"
    path.write_text(yaml.safe_dump(valid_net()))
    assert load_control_net(path).shape == (5, 4)


# ---------------------------------------------------------------- the engineering models

MODEL_SIZES = {  # name: (bbox diagonal range in mm)
    "hood": (1800, 2300), "roof": (1600, 2100), "front_wheelhouse": (1000, 1700),
    "rear_wheelhouse": (1200, 1900), "bullet_train": (8000, 11000), "ship_hull": (10000, 14000),
}


@pytest.mark.parametrize("name", sorted(MODEL_SIZES))
def test_engineering_models_are_smooth_convex_patches(name):
    surf = load_control_net(SURFACES / f"{name}.json")
    assert surf.name == name and surf.degree == (3, 3)
    assert all(8 <= n <= 14 for n in surf.shape)
    lo, hi = MODEL_SIZES[name]
    assert lo <= surf.bbox_diagonal(40) <= hi
    # no saddles and no umbilics: K > 0 and the principal curvatures well apart
    u, v = np.meshgrid(np.linspace(0, 1, 25), np.linspace(0, 1, 25))
    d = surf.evaluate(u.ravel(), v.ravel(), order=2)
    n = np.cross(d.r_u, d.r_v)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dot = lambda a, b: np.einsum("ij,ij->i", a, b)  # noqa: E731
    e, f, g = dot(d.r_u, d.r_u), dot(d.r_u, d.r_v), dot(d.r_v, d.r_v)
    l, m, nn = dot(d.r_uu, n), dot(d.r_uv, n), dot(d.r_vv, n)
    k_gauss = (l * nn - m * m) / (e * g - f * f)
    h = (e * nn - 2 * f * m + g * l) / (2 * (e * g - f * f))
    root = np.sqrt(np.maximum(h * h - k_gauss, 0))
    k1, k2 = h + root, h - root
    assert np.all(k_gauss > 0)
    assert np.min((k1 - k2) / np.maximum(np.abs(k1), np.abs(k2))) > 0.2
