"""Sampled inputs: point-grid files and open meshes resampled to a grid."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.errors import InputFileError
from pipeline.geometry.sampled import load_grid, mesh_to_grid

DATA = Path(__file__).resolve().parent / "data"


# ---------------------------------------------------------------- grids

def test_csv_fixture_with_shape_comment_and_column_header():
    q = load_grid(DATA / "grid_3x4.csv")
    assert q.shape == (3, 4, 3)
    assert np.allclose(q[..., 2], q[..., 0] * q[..., 1] / 100)
    assert np.allclose(q[0, :, 0], [0, 10, 20, 30]) and np.allclose(q[:, 0, 1], [0, 5, 10])


def test_csv_scale_and_explicit_shape(tmp_path):
    text = "\n".join(f"{x} {y} 1.5" for y in range(2) for x in range(5))  # blank separated
    path = tmp_path / "g.txt"
    path.write_text(text + "\n")
    q = load_grid(path, shape=(2, 5), scale=10.0)
    assert q.shape == (2, 5, 3) and np.allclose(q[1, 4], [40, 10, 15])


def test_npy_round_trip(tmp_path):
    grid = np.random.default_rng(0).normal(size=(6, 7, 3))
    np.save(tmp_path / "g.npy", grid)
    assert np.array_equal(load_grid(tmp_path / "g.npy"), grid)
    assert np.allclose(load_grid(tmp_path / "g.npy", scale=25.4), grid * 25.4)


@pytest.mark.parametrize("name, content, shape, expected", [
    ("noshape.csv", "0,0,0\n1,0,0\n0,1,0\n1,1,0\n", None, "shape: unknown grid shape"),
    ("count.csv", "# shape: 2 3\n0,0,0\n1,0,0\n0,1,0\n1,1,0\n", None, "shape: 2 x 3 needs 6 points, the file has 4"),
    ("conflict.csv", "# shape: 2 2\n0,0,0\n1,0,0\n0,1,0\n1,1,0\n", (1, 4), "shape: the file says 2 x 2"),
    ("two.csv", "# shape: 2 2\n0,0,0\n1,0\n0,1,0\n1,1,0\n", None, "line 3: expected three numbers"),
    ("text.csv", "# shape: 2 2\n0,0,0\n1,0,zero\n0,1,0\n1,1,0\n", None, "line 3: expected three numbers"),
    ("nan.csv", "# shape: 2 2\n0,0,0\n1,0,nan\n0,1,0\n1,1,0\n", None, "line 3: coordinates must be finite"),
    ("one_row.csv", "# shape: 1 4\n0,0,0\n1,0,0\n2,0,0\n3,0,0\n", None, "at least 2 x 2"),
    ("grid.xls", "whatever", None, "unsupported grid format"),
])
def test_bad_text_grids_name_the_file_and_the_problem(tmp_path, name, content, shape, expected):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(InputFileError) as info:
        load_grid(path, shape=shape)
    assert name in str(info.value) and expected in str(info.value)


def test_bad_npy_arrays(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros((10, 3)))
    with pytest.raises(InputFileError, match=r"flat.npy: array: expected an array of shape \(rows, cols, 3\)"):
        load_grid(tmp_path / "flat.npy")
    bad = np.zeros((3, 3, 3))
    bad[1, 2, 0] = np.inf
    np.save(tmp_path / "inf.npy", bad)
    with pytest.raises(InputFileError, match=r"inf.npy: array: point \[1, 2\] has a non-finite"):
        load_grid(tmp_path / "inf.npy")
    (tmp_path / "junk.npy").write_bytes(b"not an array")
    with pytest.raises(InputFileError, match="junk.npy: not a readable .npy"):
        load_grid(tmp_path / "junk.npy")
    with pytest.raises(InputFileError, match="missing.npy: cannot read"):
        load_grid(tmp_path / "missing.npy")


# ---------------------------------------------------------------- meshes

C = 120.0  # paraboloid z = (x^2 + y^2) / (2 C) over |x|, |y| <= 50 mm


def paraboloid(x, y):
    return (x ** 2 + y ** 2) / (2 * C)


def paraboloid_mesh(n=31, seed=0, half=(50.0, 50.0), m=None) -> trimesh.Trimesh:
    """An irregular triangulation of |x| <= half[0], |y| <= half[1] (n x m vertices): jittered
    interior vertices, random diagonals, counter-clockwise seen from +z."""
    rng = np.random.default_rng(seed)
    m = m or n
    x, y = np.meshgrid(np.linspace(-half[0], half[0], n), np.linspace(-half[1], half[1], m))
    hx, hy = 2 * half[0] / (n - 1), 2 * half[1] / (m - 1)
    inner = (np.abs(x) < half[0]) & (np.abs(y) < half[1])
    x = x + np.where(inner, rng.uniform(-0.3, 0.3, x.shape) * hx, 0)
    y = y + np.where(inner, rng.uniform(-0.3, 0.3, y.shape) * hy, 0)
    verts = np.stack([x.ravel(), y.ravel(), paraboloid(x, y).ravel()], axis=1)
    faces = []
    for i in range(m - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j
            faces += [[a, b, c], [a, c, d]] if rng.random() < 0.5 else [[a, b, d], [b, c, d]]
    return trimesh.Trimesh(verts, np.array(faces), process=False)


def test_mesh_to_grid_puts_points_on_the_surface(tmp_path):
    mesh = paraboloid_mesh()
    path = tmp_path / "paraboloid.ply"
    mesh.export(path)
    q = mesh_to_grid(path, samples=(25, 20))
    assert q.shape == (20, 25, 3)
    # exactly on the triangles (PLY stores float32): the mesh is a graph over xy, so compare
    # with matplotlib's linear interpolation on the same triangles ...
    import matplotlib.tri as mtri
    tri = mtri.Triangulation(mesh.vertices[:, 0], mesh.vertices[:, 1], mesh.faces)
    on_mesh = mtri.LinearTriInterpolator(tri, mesh.vertices[:, 2])(q[..., 0], q[..., 1])
    assert np.abs(q[..., 2] - on_mesh).max() < 1e-4
    # ... so on the paraboloid up to the interpolation error of a triangle: below
    # (circumradius^2) |Hessian| / 2 = R^2 / (2 C)
    a, b, c = (np.linalg.norm(mesh.triangles[:, i] - mesh.triangles[:, j], axis=1)
               for i, j in ((1, 2), (2, 0), (0, 1)))
    circumradius = a * b * c / (4 * mesh.area_faces)
    bound = (circumradius ** 2).max() / (2 * C)
    error = np.abs(q[..., 2] - paraboloid(q[..., 0], q[..., 1]))
    assert 0 < error.max() < bound
    # the corners of the grid are the corners of the patch, u along +x and v along +y
    assert np.allclose(q[0, 0, :2], [-50, -50]) and np.allclose(q[0, -1, :2], [50, -50])
    assert np.allclose(q[-1, 0, :2], [-50, 50]) and np.allclose(q[-1, -1, :2], [50, 50])
    # the sides of the grid are the sides of the patch, and the map does not fold
    assert np.allclose(q[:, 0, 0], -50) and np.allclose(q[0, :, 1], -50)
    assert np.all(np.diff(q[..., 0], axis=1) > 0) and np.all(np.diff(q[..., 1], axis=0) > 0)


def test_mesh_to_grid_finds_the_corners_of_a_long_strip(tmp_path):
    # short sides of 1/27 of the perimeter must keep both of their corners
    path = tmp_path / "strip.ply"
    paraboloid_mesh(n=81, m=7, half=(100.0, 8.0)).export(path)
    q = mesh_to_grid(path, samples=(40, 6))
    corners = np.array([q[0, 0, :2], q[0, -1, :2], q[-1, 0, :2], q[-1, -1, :2]])
    assert np.allclose(corners, [[-100, -8], [100, -8], [-100, 8], [100, 8]])


def test_mesh_to_grid_scale_and_another_format(tmp_path):
    path = tmp_path / "paraboloid.obj"
    paraboloid_mesh(n=15, seed=2).export(path)
    q = mesh_to_grid(path, samples=(10, 10), scale=2.0)
    assert np.allclose(q[0, 0, :2], [-100, -100])


def test_closed_mesh_is_refused(tmp_path):
    path = tmp_path / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=40).export(path)
    with pytest.raises(InputFileError) as info:
        mesh_to_grid(path)
    message = str(info.value)
    assert "sphere.ply" in message and "closed" in message and "one boundary loop" in message


def test_mesh_with_a_hole_is_refused(tmp_path):
    mesh = paraboloid_mesh(n=21)
    centre = np.linalg.norm(mesh.triangles_center[:, :2], axis=1) < 15
    annulus = trimesh.Trimesh(mesh.vertices, mesh.faces[~centre], process=False)
    path = tmp_path / "annulus.ply"
    annulus.export(path)
    with pytest.raises(InputFileError, match=r"annulus.ply: not a disk-like patch: 1 connected piece\(s\), "
                                             r"2 boundary loop\(s\), Euler characteristic 0"):
        mesh_to_grid(path)


def test_two_pieces_are_refused(tmp_path):
    a = paraboloid_mesh(n=9)
    b = a.copy()
    b.apply_translation([200, 0, 0])
    path = tmp_path / "two.ply"
    trimesh.util.concatenate([a, b]).export(path)
    with pytest.raises(InputFileError, match=r"two.ply: not a disk-like patch: 2 connected piece\(s\)"):
        mesh_to_grid(path)


def test_unreadable_mesh_files(tmp_path):
    (tmp_path / "junk.ply").write_bytes(b"this is not a mesh\n")
    with pytest.raises(InputFileError, match="junk.ply: cannot read"):
        mesh_to_grid(tmp_path / "junk.ply")
    with pytest.raises(InputFileError, match="none.stl: cannot read: no such file"):
        mesh_to_grid(tmp_path / "none.stl")


def test_mixed_face_winding_is_repaired(tmp_path):
    mesh = paraboloid_mesh(n=15, seed=4)
    mesh.export(tmp_path / "good.ply")
    faces = mesh.faces.copy()
    faces[::3] = faces[::3, ::-1]  # a third of the triangles wound the other way
    trimesh.Trimesh(mesh.vertices, faces, process=False).export(tmp_path / "mixed.ply")
    assert np.allclose(mesh_to_grid(tmp_path / "mixed.ply", samples=(9, 8)),
                       mesh_to_grid(tmp_path / "good.ply", samples=(9, 8)))


def test_moebius_band_is_refused(tmp_path):
    n = 40
    theta = 2 * np.pi * np.arange(n) / n
    verts, index = [], {}
    for i, t in enumerate(theta):
        for j, s in enumerate((-10.0, 0.0, 10.0)):
            index[i, j] = len(verts)
            r = 50 + s * np.cos(t / 2)
            verts.append([r * np.cos(t), r * np.sin(t), s * np.sin(t / 2)])
    faces = []
    for i in range(n):
        for j in range(2):
            i1 = (i + 1) % n
            # the seam joins row j to row 2 - j: the half twist
            b, c = (index[i1, j], index[i1, j + 1]) if i1 else (index[0, 2 - j], index[0, 1 - j])
            a, d = index[i, j], index[i, j + 1]
            faces += [[a, b, c], [a, c, d]]
    path = tmp_path / "moebius.ply"
    trimesh.Trimesh(np.array(verts), np.array(faces), process=False).export(path)
    with pytest.raises(InputFileError, match="moebius.ply: the surface is not orientable"):
        mesh_to_grid(path)
