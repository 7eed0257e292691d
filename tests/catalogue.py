"""Shared catalogue of sample surfaces for the tests (mm), used through `parametrize`.

    import catalogue
    @pytest.mark.parametrize("name", catalogue.names())
    def test_something(name):
        surface = catalogue.surfaces()[name]

The analytic kinds use the paper's models (table 2); "ellipsoid_x" is the ellipsoid's second
chart (poles on the x axis). A B-spline sample is added only when pipeline.geometry.bspline
imports and builds; the catalogue itself never fails to import because of it.
"""
from __future__ import annotations

from pipeline.geometry.analytic import DupinCyclide, Ellipsoid, HyperbolicParaboloid
from pipeline.geometry.surface import Surface


def _bspline_samples() -> dict[str, Surface]:
    """A bicubic B-spline bump over the unit square, if the B-spline module is there and works."""
    try:
        import numpy as np

        from pipeline.geometry.bspline import BSplineSurface

        s = np.linspace(-50.0, 50.0, 6)
        xx, yy = np.meshgrid(s, s, indexing="ij")  # (nu, nv): index i along u
        zz = 20.0 * np.exp(-(xx ** 2 + yy ** 2) / 2500.0) + 0.004 * xx * yy
        surface = BSplineSurface.uniform(np.stack([xx, yy, zz], -1), degree=(3, 3), name="bspline_bump")
        surface.evaluate(np.array([0.3]), np.array([0.6]), order=3)
    except Exception:  # missing, unfinished or a different API: leave it out
        return {}
    return {"bspline_bump": surface}


def surfaces() -> dict[str, Surface]:
    """Fresh named sample surfaces (new instances on every call)."""
    return {
        "ellipsoid": Ellipsoid(80.0, 60.0, 40.0),
        "ellipsoid_x": Ellipsoid(80.0, 60.0, 40.0, pole_axis="x"),
        "hyperbolic_paraboloid": HyperbolicParaboloid(100.0, 100.0),
        "dupin_cyclide": DupinCyclide(100.0, 95.0, 60.0),
        **_bspline_samples(),
    }


def analytic_names() -> list[str]:
    """Names of the analytic samples (exact third derivatives)."""
    return ["ellipsoid", "ellipsoid_x", "hyperbolic_paraboloid", "dupin_cyclide"]


def names() -> list[str]:
    """Names of every sample surface, analytic ones first."""
    return list(surfaces())
