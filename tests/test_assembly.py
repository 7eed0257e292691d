"""Assembly (paper 5.3, table 1): the digital twin of the built object, assembled.ply, assembly.svg."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.assembly import (TwinQuad, bend, kabsch, reconstruct, signed_distances, write_ply)
from pipeline.flatten import flatten_edges
from pipeline.geometry.analytic import DupinCyclide, Ellipsoid
from pipeline.geometry.surface import Domain
from pipeline.patch_types import iso_grid_patches, unique_edges
from pipeline.strips import build_strips, strips_stage, write_strips_files
from pipeline.unfold import unfold
from tests.developable import Cylinder


def test_kabsch_recovers_a_known_motion():
    rng = np.random.default_rng(7)
    src = rng.normal(size=(12, 3)) * 30
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    t = np.array([3.0, -40.0, 12.5])
    R2, t2 = kabsch(src, src @ R.T + t)
    assert np.allclose(R2, R, atol=1e-12) and np.allclose(t2, t, atol=1e-10)
    assert np.linalg.det(R2) == pytest.approx(1.0)


@pytest.mark.parametrize("kappa", [0.0, 0.02, -0.05])
def test_bend_is_an_isometry(kappa):
    """Rolling keeps lengths along and across the axis, and the normals are unit vectors
    turning by kappa per unit length."""
    x = np.linspace(-30, 30, 601)
    line = np.column_stack([x, np.zeros_like(x)])
    pts, nrm = bend(line, np.zeros(2), np.array([1.0, 0.0]), kappa)
    chord = 2 * math.sin(kappa * 0.05) / kappa if kappa else 0.1      # of an arc of length 0.1
    assert np.allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), chord, rtol=1e-12)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    ang = np.arctan2(-nrm[:, 0], nrm[:, 2])
    assert np.allclose(np.diff(ang), kappa * 0.1, atol=1e-12)
    across = np.column_stack([np.full(5, 10.0), np.linspace(-5, 5, 5)])
    p2, _ = bend(across, np.zeros(2), np.array([1.0, 0.0]), kappa)
    assert np.allclose(np.linalg.norm(p2 - p2[0], axis=1), np.linspace(0, 10, 5))


@pytest.mark.parametrize("surface", [Ellipsoid(80.0, 60.0, 40.0), DupinCyclide(100.0, 95.0, 60.0)],
                         ids=["ellipsoid", "cyclide"])
def test_signed_distances_recover_offsets(surface):
    """Points at known heights over the surface (poles of the ellipsoid's chart included)."""
    rng = np.random.default_rng(3)
    d = surface.domain
    u = rng.uniform(d.u0, d.u1, 3000)
    v = rng.uniform(d.v0, d.v1, 3000)
    v[:20] = d.v1 - 1e-4       # next to a pole of the ellipsoid's main chart
    der = surface.evaluate(u, v, order=1)
    n = np.cross(der.r_u, der.r_v)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    h = rng.uniform(-1.5, 1.5, len(u))
    got = signed_distances(surface, der.r + h[:, None] * n)
    assert np.abs(got - h).max() < 1e-6


def test_twin_of_a_developable_surface():
    """On a cylinder the strips along the circles bend exactly onto it (E_D at round-off),
    while the quads of the ruling strips stay straight across the bend: their deviation is the
    sagitta R (1 - cos(du / 2)) of a quad's width."""
    R, cells = 40.0, 12
    s = Cylinder(R, Domain(0.0, 2 * math.pi, 0.0, 60.0), periodic=(True, False))
    us = np.linspace(0, 2 * np.pi, cells, endpoint=False)
    patches = iso_grid_patches(s, us, [0.0, 20.0, 40.0, 60.0], kinds=("max", "min"))  # circles: max
    flat = flatten_edges(s, unique_edges(patches))
    quads = unfold(patches, flat)
    twins = {}
    for fam in ("max", "min"):
        fs = build_strips(patches, quads, flat, fam, surface=s)
        twins[fam] = [TwinQuad(fam, q.index, q.quad, q.axis, 0.0) for st in fs.strips for q in st.quads]
    diag = s.bbox_diagonal()
    exact = reconstruct(s, patches, twins["max"], curvature_flat={"max": flat, "min": flat},
                        corner_flat=flat, points_target=20000, diag_mm=diag)
    assert exact.e_d_max_pct * diag / 100 < 1e-6 and exact.corner_max_mm < 1e-6
    flat_q = reconstruct(s, patches, twins["min"], curvature_flat={"max": flat, "min": flat},
                         corner_flat=flat, points_target=20000, diag_mm=diag)
    sagitta = R * (1 - math.cos(math.pi / cells))
    assert flat_q.e_d_max_pct * diag / 100 == pytest.approx(sagitta, rel=0.2)


def test_ply_writer_round_trip(tmp_path):
    import trimesh
    pts = np.random.default_rng(0).normal(size=(50, 3))
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    col = np.tile([[255, 0, 10]], (50, 1))
    with open(tmp_path / "a.ply", "wb") as fh:
        write_ply(fh, pts, nrm, col, comments=["units mm"])
    cloud = trimesh.load(tmp_path / "a.ply")
    assert np.allclose(np.asarray(cloud.vertices), pts, atol=1e-5)
    assert np.array_equal(np.asarray(cloud.colors)[:, :3], col)


@pytest.fixture(scope="module")
def cyclide_woven():
    surface = DupinCyclide(100.0, 95.0, 60.0)
    us = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    vs = np.linspace(0, 2 * np.pi, 14, endpoint=False)
    patches = iso_grid_patches(surface, us, vs, samples=33, kinds=("min", "max"))
    flat = flatten_edges(surface, unique_edges(patches))
    quads = unfold(patches, flat)
    return strips_stage(surface, patches, quads, mode="woven", material="paper", flat=flat,
                        reconstruction_points=60_000)


def test_cyclide_reconstruction_figures(cyclide_woven, tmp_path):
    """Table 1's digital twin on the 16 x 14 cyclide: every quad of both families placed,
    E_D in the range of the paper's models (ellipsoid 0.188 / 1.12 %, bullet train
    0.323 / 1.92 %); assembled.ply holds the points with the layer colours."""
    rec = cyclide_woven.reconstruction
    rep = cyclide_woven.report["reconstruction"]
    print(f"\ncyclide woven twin: E_D ave {rec.e_d_ave_pct:.3f} % max {rec.e_d_max_pct:.3f} %, "
          f"corner rms {rec.corner_rms_mm:.3f} mm, {len(rec.points)} points")
    assert set(np.unique(rec.patch)) == set(range(224)) and set(np.unique(rec.family)) == {0, 1}
    assert 0.05 < rec.e_d_ave_pct < 0.4 and rec.e_d_max_pct < 2.0
    assert rep["e_d_ave_pct"] == rec.e_d_ave_pct and rep["points"] == len(rec.points)
    names = write_strips_files(cyclide_woven, lambda n: tmp_path / n, plots=False)
    assert names == ["assembly.svg", "assembled.ply"]
    import trimesh
    cloud = trimesh.load(tmp_path / "assembled.ply")
    assert len(cloud.vertices) == len(rec.points)
    colours = {tuple(c) for c in np.asarray(cloud.colors)[:, :3].tolist()}
    assert colours == {(0xf2, 0xc2, 0x00), (0x3d, 0x7c, 0xc9)}
