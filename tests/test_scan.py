"""Scan check (paper 5.3, table 1): reading, localisation on known transforms, exact distances,
E_D against a known offset field, the report files, and every kind of bad input.

All scans are made here with fixed seeds (20-30k points); nothing depends on the committed
samples except the test that checks they match their truth files.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import scan as S
from pipeline.config import load_config
from pipeline.errors import InputFileError, PipelineError
from pipeline.geometry.analytic import Ellipsoid, HyperbolicParaboloid, PrincipalHyperbolicParaboloid
from pipeline.scan_report import save_ply, scan_check
from pipeline.scan_samples import SAMPLES, make_sample, random_pose, synthesize, truth_e_d
from pipeline.surfaces import surface_stage

ROOT = Path(__file__).resolve().parent.parent
ROT_LIMIT_DEG = 0.1          # the limits for pose recovery
TRANS_LIMIT_PCT = 0.05       # of the bbox diagonal
N = 20_000


@pytest.fixture(scope="module")
def hood():
    cfg, _ = load_config("hood.yaml")
    surf = surface_stage(cfg)
    cad = S.prepare_cad(surf.surface, surf.bbox_diag_mm, seed=0)
    return surf.surface, surf.bbox_diag_mm, cad


@pytest.fixture(scope="module")
def ellipsoid():
    surface = Ellipsoid(80.0, 60.0, 40.0)
    diag = surface.bbox_diagonal()
    return surface, diag, S.prepare_cad(surface, diag, seed=0)


@pytest.fixture
def saddle_config(tmp_path):
    """A job config whose surface stage is instant (bad-input tests fail before localising)."""
    path = tmp_path / "saddle.yaml"
    path.write_text("surface: {kind: hyperbolic_paraboloid, c: 100, half_width: 100}\n")
    return path


def _posed(surface, diag, *, seed, noise_mm=0.02, n=N, **kwargs):
    """A synthetic scan in a random pose: (scan points, truth scan -> CAD transform, Synthetic)."""
    syn = synthesize(surface, diag, n=n, seed=seed, noise_mm=noise_mm, **kwargs)
    pose = random_pose(np.random.default_rng([seed, 99]), diag)
    return S.apply_transform(pose, syn.points), np.linalg.inv(pose), syn


def _clean(points, cad):
    raw = S.RawScan(path=Path("synthetic.ply"), points=points.copy(), scale=1.0, source="points")
    return S.clean_scan(raw, cell_mm=cad.voxel_mm).points


# ---------------------------------------------------------------- localisation

@pytest.mark.parametrize("seed", [11, 12, 13])
def test_global_step_recovers_any_pose(hood, seed):
    surface, diag, cad = hood
    points, truth, _ = _posed(surface, diag, seed=seed)
    reg = S.localise(_clean(points, cad), cad, seed=0)
    rot, shift = S.pose_error(reg.transform, truth)
    assert rot < ROT_LIMIT_DEG and 100 * shift / diag < TRANS_LIMIT_PCT, (rot, shift)
    assert reg.global_step is not None and reg.icp.fitness > 0.99


def test_icp_from_a_near_pose(hood):
    surface, diag, cad = hood
    points, truth, _ = _posed(surface, diag, seed=21)
    nudge = np.eye(4)
    nudge[:3, :3] = S._rotation(np.radians([1.5, -1.0, 2.0]))
    nudge[:3, 3] = [2.0, -3.0, 1.5]                     # mm: about 1 % of the diagonal
    reg = S.localise(_clean(points, cad), cad, init=nudge @ truth)
    rot, shift = S.pose_error(reg.transform, truth)
    assert reg.global_step is None
    assert rot < ROT_LIMIT_DEG and 100 * shift / diag < TRANS_LIMIT_PCT, (rot, shift)


def test_symmetric_object_any_equivalent_pose_is_right(ellipsoid):
    surface, diag, cad = ellipsoid
    points, truth, _ = _posed(surface, diag, seed=31)
    reg = S.localise(_clean(points, cad), cad, seed=0)
    rot, shift = S.pose_error(reg.transform, truth, S.symmetries_of(surface))
    assert rot < ROT_LIMIT_DEG and 100 * shift / diag < TRANS_LIMIT_PCT, (rot, shift)


def test_partial_scan_is_localised(hood):
    surface, diag, cad = hood
    points, truth, _ = _posed(surface, diag, seed=41, coverage=0.6)
    reg = S.localise(_clean(points, cad), cad, seed=0)
    rot, shift = S.pose_error(reg.transform, truth)
    # a part of a smooth sheet slides more easily than the whole: looser, still a clear match
    assert rot < 0.3 and 100 * shift / diag < 0.15 and reg.icp.fitness > 0.99, (rot, shift)


def test_pose_error_and_symmetries_helpers():
    truth = random_pose(np.random.default_rng(0), 100.0)
    half_turn = S.half_turns("x")[1]
    assert S.pose_error(truth, truth) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert S.pose_error(half_turn @ truth, truth)[0] == pytest.approx(180.0, abs=1e-6)
    assert S.pose_error(half_turn @ truth, truth, S.symmetries_of(Ellipsoid(3, 2, 1)))[0] < 1e-6


@pytest.mark.parametrize("surface", [Ellipsoid(80.0, 60.0, 40.0), HyperbolicParaboloid(100.0, 50.0),
                                     PrincipalHyperbolicParaboloid(200.0, 0.875, 0.5),
                                     PrincipalHyperbolicParaboloid(200.0, 0.6, 0.6)])
def test_symmetries_map_the_surface_onto_itself(surface):
    pts = surface.sample(7, 7).reshape(-1, 3)
    d = surface.domain
    for sym in S.symmetries_of(surface):
        moved = S.apply_transform(sym, pts)
        assert np.abs(surface.implicit(moved)).max() < 1e-9
        u, v = surface.inverse(moved)         # and onto the same piece of it
        assert surface.contains(u, v, tol=1e-9).all()


def test_a_principal_hypar_has_more_symmetries_when_square():
    assert len(S.symmetries_of(PrincipalHyperbolicParaboloid(200.0, 0.875, 0.5))) == 2
    assert len(S.symmetries_of(PrincipalHyperbolicParaboloid(200.0, 0.6, 0.6))) == 4


# ---------------------------------------------------------------- distances

def test_distances_are_exact_on_the_ellipsoid(ellipsoid):
    surface, diag, cad = ellipsoid
    rng = np.random.default_rng(5)
    pts, normals, _ = S.sample_surface(surface, cad.tessellation, 5000, rng)
    offset = rng.uniform(-3.0, 3.0, 5000)
    close = S.closest_points(pts + normals * offset[:, None], cad)
    assert close.refined.all()
    # the tessellation alone is off by its chordal error; the projection is exact
    assert np.abs(close.signed_mm - offset).max() < 1e-6
    assert np.abs(surface.implicit(close.feet)).max() < 1e-10


def test_distance_past_the_edge_of_an_open_surface():
    surface = HyperbolicParaboloid(100.0, 100.0)
    diag = surface.bbox_diagonal()
    cad = S.prepare_cad(surface, diag)
    # points beyond x = 100: the foot lies on the boundary curve r(100, y) = (100, y, y)
    p = np.array([[110.0, 20.0, 30.0], [104.0, -50.0, -60.0], [130.0, 90.0, 80.0]])
    close = S.closest_points(p, cad)
    ys = np.linspace(-100, 100, 200_001)
    curve = np.stack([np.full_like(ys, 100.0), ys, ys], axis=1)
    brute = np.array([np.linalg.norm(curve - q, axis=1).min() for q in p])
    assert close.on_boundary.all()
    assert np.abs(np.abs(close.signed_mm) - brute).max() < 1e-6


def test_e_d_matches_a_known_offset_field_within_5_percent(hood, tmp_path):
    """The whole check, from a file in a random pose, against an offset field along the normal
    (wavelength 50 mm, so no rigid motion absorbs it), with NaN rows to drop."""
    surface, diag, cad = hood
    rng = np.random.default_rng(51)
    pts, normals, _ = S.sample_surface(surface, cad.tessellation, 30_000, rng)
    field = 1.0 * np.sin(2 * np.pi * pts[:, 0] / 50.0) * np.sin(2 * np.pi * pts[:, 1] / 50.0 + 0.7)
    pose = random_pose(rng, diag)
    scan_pts = S.apply_transform(pose, pts + normals * field[:, None])
    scan_pts[::1000] = np.nan
    save_ply(tmp_path / "field.ply", scan_pts)
    report = scan_check("hood.yaml", tmp_path / "field.ply", tmp_path / "out")
    truth = truth_e_d(np.where(np.isfinite(scan_pts).all(axis=1), field, np.nan), diag)
    for key in ("e_d_max_pct", "e_d_ave_pct", "e_d_p95_pct"):
        assert report[key] == pytest.approx(truth[key], rel=0.05), key
    assert report["passed"] and report["scan"]["non_finite"] == 30
    # the report files
    data = json.loads((tmp_path / "out" / "scan_report.json").read_text())
    assert {"e_d_max_pct", "e_d_ave_pct", "e_d_p95_pct", "fitness", "inlier_rmse", "transform",
            "passed"} <= set(data)
    assert np.asarray(data["transform"]).shape == (4, 4)
    assert data["global"]["fitness"] > 0.5 and data["icp"]["fitness"] > 0.99
    ply = S.read_scan(tmp_path / "out" / "deviation.ply")
    assert ply.points.shape[0] == data["scan"]["points_kept"]
    header = (tmp_path / "out" / "deviation.ply").read_bytes()[:600].decode("ascii", "replace")
    assert "property uchar red" in header and "property float distance" in header
    assert (tmp_path / "out" / "deviation.png").stat().st_size > 20_000


def test_e_d_figures():
    fig = S.e_d(np.array([-2.0, 1.0, 0.5, -0.5]), 100.0)
    assert fig["e_d_max_pct"] == pytest.approx(2.0)
    assert fig["e_d_ave_pct"] == pytest.approx(1.0)


# ---------------------------------------------------------------- reading

FORMATS = ["ply", "pcd", "xyz", "pts", "csv", "stl"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_reads_the_same_points(tmp_path, fmt):
    rng = np.random.default_rng(3)
    pts = rng.uniform(-50, 50, (500, 3)).astype(np.float32).astype(np.float64)
    path = tmp_path / f"scan.{fmt}"
    if fmt == "ply":
        save_ply(path, pts)
    elif fmt == "pcd":
        import open3d as o3d
        o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    elif fmt == "xyz":
        np.savetxt(path, np.hstack([pts, rng.random((500, 3))]), fmt="%.9g")   # extra columns ignored
    elif fmt == "pts":
        path.write_text(f"{len(pts)}\n" + "".join(f"{x:.9g} {y:.9g} {z:.9g} 17\n" for x, y, z in pts))
    elif fmt == "csv":
        path.write_text("x,y,z\n" + "".join(f"{x:.9g},{y:.9g},{z:.9g}\n" for x, y, z in pts))
    elif fmt == "stl":   # a mesh: its vertices are the points (enough of them not to resample)
        import trimesh
        big = rng.uniform(-50, 50, (S.MESH_SAMPLE_BELOW + 10, 3)).astype(np.float32).astype(np.float64)
        faces = np.arange(3 * (len(big) // 3)).reshape(-1, 3)
        trimesh.Trimesh(big, faces, process=False).export(path)
        got = S.read_scan(path).points
        assert {tuple(p) for p in np.round(got, 3)} == {tuple(p) for p in np.round(big[: faces.size], 3)}
        return
    got = S.read_scan(path).points
    assert got.shape == pts.shape and np.abs(got - pts).max() < 1e-4


def test_scale_multiplies_the_points(tmp_path):
    save_ply(tmp_path / "m.ply", np.array([[0.1, 0.2, 0.3], [1.0, 0.0, 0.0]]))
    assert S.read_scan(tmp_path / "m.ply", scale=1000).points[0] == pytest.approx([100, 200, 300], rel=1e-6)


def test_outliers_are_dropped(hood):
    surface, diag, cad = hood
    syn = synthesize(surface, diag, n=N, seed=61, noise_mm=0.02, outlier_fraction=0.03)
    raw = S.RawScan(path=Path("x.ply"), points=syn.points.copy(), scale=1.0, source="points")
    clean = S.clean_scan(raw, cell_mm=cad.voxel_mm)
    d = np.abs(S.closest_points(clean.points, cad).signed_mm)
    assert clean.n_outliers >= 0.85 * syn.outlier.sum()
    assert (d > 0.01 * diag).sum() < 0.1 * syn.outlier.sum()     # few gross outliers survive


# ---------------------------------------------------------------- bad input

def _fails(config, scan, tmp_path, kind=InputFileError, **kwargs) -> PipelineError:
    with pytest.raises(kind) as info:
        scan_check(config, scan, tmp_path / "out", **kwargs)
    exc = info.value
    assert isinstance(exc, PipelineError) and exc.exit_code != 0
    assert "\n" not in str(exc)
    return exc


def test_empty_file(saddle_config, tmp_path):
    (tmp_path / "empty.ply").write_bytes(b"")
    exc = _fails(saddle_config, tmp_path / "empty.ply", tmp_path)
    assert "empty" in str(exc) and "empty.ply" in str(exc) and exc.exit_code == 2


def test_ply_without_points(saddle_config, tmp_path):
    save_ply(tmp_path / "none.ply", np.zeros((0, 3)))
    assert "no points" in str(_fails(saddle_config, tmp_path / "none.ply", tmp_path))


def test_only_nan_points(saddle_config, tmp_path):
    save_ply(tmp_path / "nan.ply", np.full((100, 3), np.nan))
    assert "NaN" in str(_fails(saddle_config, tmp_path / "nan.ply", tmp_path))


@pytest.mark.parametrize("name, content, says", [
    ("noise.ply", bytes(range(256)) * 20, "not a PLY file"),
    ("noise.pcd", bytes(range(256)) * 20, "cannot read"),
    ("words.xyz", b"hello world\nno numbers here\n", "no line of x y z numbers"),
    ("binary.xyz", bytes(range(256)) * 20, "binary"),
    ("scan.dat", b"1 2 3\n", "unknown scan format"),
])
def test_unreadable_files(saddle_config, tmp_path, name, content, says):
    (tmp_path / name).write_bytes(content)
    assert says in str(_fails(saddle_config, tmp_path / name, tmp_path))


def test_truncated_ply(saddle_config, tmp_path):
    save_ply(tmp_path / "full.ply", np.random.default_rng(0).random((1000, 3)))
    (tmp_path / "cut.ply").write_bytes((tmp_path / "full.ply").read_bytes()[:5000])
    assert "truncated" in str(_fails(saddle_config, tmp_path / "cut.ply", tmp_path))


def test_missing_file(saddle_config, tmp_path):
    assert "no such scan file" in str(_fails(saddle_config, tmp_path / "nowhere.ply", tmp_path))


def test_scan_in_metres_is_detected_and_named(saddle_config, tmp_path):
    surface = HyperbolicParaboloid(100.0, 100.0)
    points, _, _ = _posed(surface, surface.bbox_diagonal(), seed=71, n=5000)
    save_ply(tmp_path / "metres.ply", points / 1000.0)
    exc = _fails(saddle_config, tmp_path / "metres.ply", tmp_path, kind=S.ScanUnitsError)
    assert "metres" in str(exc) and "1000" in str(exc) and exc.suggested_scale == 1000
    assert exc.exit_code == 2


def test_scan_in_metres_checks_with_the_scale(saddle_config, tmp_path):
    surface = HyperbolicParaboloid(100.0, 100.0)
    points, truth, _ = _posed(surface, surface.bbox_diagonal(), seed=72, n=N)
    save_ply(tmp_path / "metres.ply", points / 1000.0)
    report = scan_check(saddle_config, tmp_path / "metres.ply", tmp_path / "out", scale=1000)
    # the saddle z = x y / c is symmetric under the half turns about x, y and z
    rot, shift = S.pose_error(np.asarray(report["transform"]), truth, S.symmetries_of(surface))
    assert report["passed"] and rot < ROT_LIMIT_DEG and shift < 0.1
    assert report["e_d_ave_pct"] < 0.01          # noise 0.02 mm on a 346 mm diagonal


def test_scan_of_a_different_object_fails_the_check(saddle_config, tmp_path):
    other = Ellipsoid(80.0, 60.0, 40.0)          # diagonal 215 mm against the saddle's 346 mm
    points, _, _ = _posed(other, other.bbox_diagonal(), seed=81, n=8000)
    save_ply(tmp_path / "egg.ply", points)
    exc = _fails(saddle_config, tmp_path / "egg.ply", tmp_path, kind=S.ScanCheckFailed)
    assert exc.exit_code == 3 and ("does not match" in str(exc) or "covers only" in str(exc))
    report = json.loads((tmp_path / "out" / "scan_report.json").read_text())
    assert report["passed"] is False and report["failure"]
    assert report["e_d_max_pct"] is None and report["e_d_ave_pct"] is None   # no number that looks fine


# ---------------------------------------------------------------- sample scans

def test_samples_are_deterministic(tmp_path):
    spec = SAMPLES[1]
    a, _ = make_sample(spec, tmp_path / "a", points=2000)
    b, truth = make_sample(spec, tmp_path / "b", points=2000)
    assert a.read_bytes() == b.read_bytes()
    data = json.loads(truth.read_text())
    assert np.allclose(np.asarray(data["expected_transform"]) @ np.asarray(data["pose"]), np.eye(4))


def test_committed_samples_have_their_truth():
    for spec in SAMPLES:
        ply, truth = ROOT / "scans" / f"{spec.name}.ply", ROOT / "scans" / f"{spec.name}.truth.json"
        assert ply.is_file() and truth.is_file(), spec.name
        data = json.loads(truth.read_text())
        points = S.read_scan(ply).points
        assert points.shape[0] == data["points"] and data["units"] == spec.units
    assert sum(p.stat().st_size for p in (ROOT / "scans").iterdir()) < 5e6


def test_committed_outlier_sample_checks_close_to_its_truth(tmp_path):
    """End to end on a committed sample: 3 % gross outliers, a random pose, and either a build
    deviation of known E_D (CAD source) or the assembled quads (then the pose is the check)."""
    truth = json.loads((ROOT / "scans" / "hood_outliers.truth.json").read_text())
    report = scan_check("hood.yaml", ROOT / "scans" / "hood_outliers.ply", tmp_path / "out")
    assert report["passed"] and report["scan"]["outliers"] >= 0.8 * truth["outliers"]["count"]
    if truth["truth_e_d"] is None:
        rot, shift = S.pose_error(np.asarray(report["transform"]), np.asarray(truth["expected_transform"]))
        assert rot < ROT_LIMIT_DEG and 100 * shift / truth["bbox_diag_mm"] < TRANS_LIMIT_PCT
        return
    for key in ("e_d_ave_pct", "e_d_p95_pct"):
        assert report[key] == pytest.approx(truth["truth_e_d"][key], rel=0.1), key
    assert report["e_d_max_pct"] < 1.5 * truth["truth_e_d"]["e_d_max_pct"]
