"""How much area an unfolded principal quad loses, against a closed form (docs/figures.md).

Flattening keeps every edge's length and geodesic curvature, and the corner angles are fitted by
least squares, so by Gauss-Bonnet the planar angles fall short of the 3D ones by the patch's
integral of K in total, and the planar patch is smaller. To first order in the patch size, a
patch with sides w x h loses

    (A_3d - A_2d) / A_3d = (integral of K) (w^2 + h^2) / (12 w h),

1/6 of its integral of K when square, more when long and thin. The formula comes from expanding
the sphere's lat-long patch (and any other to the same order): it is independent of this code.
Latitude-longitude patches of a sphere are principal patches (every direction is principal).
"""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.flatten import flatten_edges
from pipeline.geometry.analytic import Ellipsoid
from pipeline.patch_types import iso_grid_patches, unique_edges
from pipeline.unfold import unfold

R = 50.0
SPHERE = Ellipsoid(R, R, R)


def _patch_loss(lon: float, lat0: float, lat1: float) -> tuple[float, float]:
    """(measured, predicted) relative area loss of the patch [0, lon] x [lat0, lat1] (radians)."""
    us = np.linspace(0.0, 2 * np.pi, int(round(2 * np.pi / lon)), endpoint=False)
    patches = iso_grid_patches(SPHERE, us, [lat0, lat1], samples=33)
    quads = unfold(patches, flatten_edges(SPHERE, unique_edges(patches)))
    q = quads.quads[0]
    measured = (q.area_3d - q.area_2d) / q.area_3d
    step = us[1] - us[0]
    w = R * step * 0.5 * (np.cos(lat0) + np.cos(lat1))       # mean width
    h = R * (lat1 - lat0)
    int_k = q.area_3d / R ** 2
    return measured, int_k * (w * w + h * h) / (12 * w * h)


@pytest.mark.parametrize("lon, lat0, lat1", [
    (0.1, -0.05, 0.05),          # square, on the equator
    (0.2, -0.05, 0.05),          # 2 : 1
    (0.3, -0.05, 0.05),          # 3 : 1
    (0.1, -0.15, 0.15),          # 1 : 3
    (0.1, 0.60, 0.70),           # off the equator: a trapezoid
])
def test_area_loss_follows_the_closed_form(lon, lat0, lat1):
    measured, predicted = _patch_loss(lon, lat0, lat1)
    assert measured > 0
    assert measured == pytest.approx(predicted, rel=0.01)


def test_long_patches_lose_more_than_square_ones():
    square, _ = _patch_loss(0.1, -0.05, 0.05)
    long, _ = _patch_loss(0.3, -0.05, 0.05)
    # same height, three times the width: three times the curvature, and 5/3 the coefficient
    assert long / square == pytest.approx(3 * (10 / 36) / (1 / 6), rel=0.03)
