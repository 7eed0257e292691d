"""Thickness (paper 5.1, 5.2): weave elongation, layer offsets, offset layers, materials."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.errors import ConfigError, GeometryError
from pipeline.flatten import flatten_edges
from pipeline.geometry.analytic import DupinCyclide, Ellipsoid
from pipeline.materials import MATERIALS_DIR, MaterialError, load_material, material_names
from pipeline.patch_types import iso_grid_patches, unique_edges
from pipeline.thickness import (bending_radius, check_offset, layer, layer_offsets, offset_curvature,
                                weave_elongation)

# ---------------------------------------------------------------- elongation (paper 5.2, Fig. 14)


@pytest.mark.parametrize("t, eps, expected", [
    # by hand: alpha - sin alpha = 0.7853981634 - 0.7071067812 = 0.0782913822
    (0.35, 0.035, 20.0 * 0.0782913822),      # PET: 2 t / eps = 20      -> 1.565827644 mm
    (0.2, 0.01, 40.0 * 0.0782913822),        # paper: 2 t / eps = 40    -> 3.131655288 mm
    (0.1, 0.0017, 117.6470588 * 0.0782913822),  # aluminium             -> 9.210750847 mm
    (0.0, 0.01, 0.0),                        # t = 0: the thin strips
])
def test_weave_elongation_by_hand(t, eps, expected):
    assert weave_elongation(t, eps) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_elongation_is_four_rho_times_alpha_minus_sin_alpha():
    """delta = 4 rho (alpha - sin alpha) with rho = t / (2 eps) (the paper's two forms)."""
    t, eps = 0.35, 0.035
    rho = bending_radius(t, eps)
    assert rho == pytest.approx(5.0)
    assert weave_elongation(t, eps) == pytest.approx(4 * rho * (math.pi / 4 - math.sin(math.pi / 4)))
    # another alpha: a half-turn over the crossing strip
    assert weave_elongation(t, eps, alpha=math.pi / 2) == pytest.approx(4 * rho * (math.pi / 2 - 1.0))


@settings(max_examples=60, deadline=None)
@given(t=st.floats(0.0, 3.0), eps=st.floats(1e-4, 0.2), k=st.floats(0.1, 10.0))
def test_elongation_linear_in_t_inverse_in_eps(t, eps, k):
    d = weave_elongation(t, eps)
    assert d >= 0
    assert weave_elongation(k * t, eps) == pytest.approx(k * d, rel=1e-12, abs=1e-15)
    assert weave_elongation(t, k * eps) == pytest.approx(d / k, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("t, eps", [(-0.1, 0.01), (0.1, 0.0), (0.1, -1.0)])
def test_elongation_rejects_bad_values(t, eps):
    with pytest.raises(ValueError):
        weave_elongation(t, eps)


# ---------------------------------------------------------------- layers

def test_layer_offsets():
    assert layer_offsets("two_layer", 0.4) == {"max": 0.2, "min": -0.2}
    assert layer_offsets("two_layer", 0.4, visible="min") == {"min": 0.2, "max": -0.2}
    assert layer_offsets("woven", 0.4) == {"max": 0.0, "min": 0.0}
    assert layer_offsets("two_layer", 0.0) == {"max": 0.0, "min": 0.0}
    with pytest.raises(ValueError, match="two_layer"):
        layer_offsets("three_layer", 0.4)
    with pytest.raises(ValueError, match="visible"):
        layer_offsets("two_layer", 0.4, visible="both")


def test_offset_curvature_of_a_sphere():
    """Outward normal: a sphere of radius R has kappa = -1/R; its offset by t has -1/(R + t)."""
    R, t = 50.0, 2.0
    assert offset_curvature(-1 / R, t) == pytest.approx(-1 / (R + t))


CYCLIDE = DupinCyclide(100.0, 95.0, 60.0)


def _offset_circle_length(surface, u: float, t: float, n: int = 20000) -> float:
    """Length of the circle u = const on r + t n from dense samples (independent of flatten)."""
    v = np.linspace(0, 2 * np.pi, n + 1)
    der = surface.evaluate(np.full(n + 1, u), v, order=1)
    nrm = np.cross(der.r_u, der.r_v)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    pts = der.r + t * nrm
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def test_offset_layer_reflattens_the_same_curves():
    """The same (u, v) curves flattened on r + t n: lengths are those of the offset curves."""
    us = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    vs = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    patches = iso_grid_patches(CYCLIDE, us, vs, samples=41)
    flat0 = flatten_edges(CYCLIDE, unique_edges(patches))
    from pipeline.unfold import unfold
    from pipeline.thickness import Layer
    base = Layer(0.0, flat0, unfold(patches, flat0))
    assert layer(CYCLIDE, patches, 0.0, base=base) is base
    lay = layer(CYCLIDE, patches, 1.5, base=base)
    assert lay.offset_mm == 1.5 and lay.quads.ok
    # the u = us[0] circle is made of the vertical edges at i = 0 (ids after the horizontal ones)
    circle = [e for e in unique_edges(patches) if np.allclose(e.uv[:, 0], us[0]) and np.ptp(e.uv[:, 1]) > 0]
    total = float(lay.flat.length[lay.flat.rows([e.id for e in circle])].sum())
    assert total == pytest.approx(_offset_circle_length(CYCLIDE, us[0], 1.5), rel=1e-7)
    assert not np.allclose(lay.flat.length, flat0.length)


def test_offset_that_folds_the_layer_is_refused():
    ell = Ellipsoid(80.0, 60.0, 40.0)      # smallest radius of curvature c^2 / a = 20 mm
    assert check_offset(ell, 0.5) < 0.05
    with pytest.raises(GeometryError, match="too large"):
        check_offset(ell, 15.0)


# ---------------------------------------------------------------- materials

def test_every_material_loads_with_sourced_values():
    assert {"paper", "pet", "aluminium", "brass"} <= set(material_names())
    expected = {"pet": (0.35, 0.03, 0.04), "aluminium": (0.1, 0.001, 0.002), "brass": (0.1, 0.001, 0.003),
                "paper": (None, 0.003, 0.03)}
    for name, (t, lo, hi) in expected.items():
        m = load_material(name)
        assert m.name == name and m.sources and all(s.strip() for s in m.sources)
        if t is not None:
            assert m.thickness_mm == t
        assert lo <= m.yield_strain <= hi
        assert m.colour("max").startswith("#") and m.colour("min") != m.colour("max")
    assert load_material("paper").allowed_rotations_deg is None
    assert load_material("brass").allowed_rotations_deg == (0.0, 180.0)
    assert load_material(MATERIALS_DIR / "pet.yaml").name == "pet"


def _write(tmp_path, **changes):
    data = yaml.safe_load((MATERIALS_DIR / "pet.yaml").read_text())
    data.update(changes)
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_material_errors_are_clear(tmp_path):
    with pytest.raises(MaterialError, match="known materials: aluminium, brass, paper, pet"):
        load_material("cardboard")
    assert issubclass(MaterialError, ConfigError)
    with pytest.raises(MaterialError, match="thickness_mm: must be >= 0"):
        load_material(_write(tmp_path, thickness_mm=-1))
    with pytest.raises(MaterialError, match="colour"):
        load_material(_write(tmp_path, colours={"max": "yellow", "min": "#000000"}))
    with pytest.raises(MaterialError, match="unknown key"):
        load_material(_write(tmp_path, density=1.3))
    with pytest.raises(MaterialError, match="sources"):
        load_material(_write(tmp_path, sources=[]))
    assert load_material(_write(tmp_path, grain=[0, 90, 180, 270])).allowed_rotations_deg == (0, 90, 180, 270)
