"""Scan check: localisation time for 10^5 and 10^6 scan points of the hood, and the peak memory
of a whole 10^6-point scan check in a child process (goal: under 2 GiB).

The scans are made on the fly (never committed): the hood's CAD surface sampled uniformly by
area, 0.05 mm scanner noise along the normal, a random pose (no build deviation, so the
generating pose is the best fit and the pose errors measure the localisation).
`seconds` is `pipeline.scan.localise` on the cleaned points (global registration and ICP);
cleaning and the distances of every point are reported beside it.

Baseline (same process, same points): open3d's stock pipeline as its documentation shows it,
FPFH at 5 voxels with open3d's RANSAC, then point-to-plane ICP without a robust loss. Its pose
error is reported too: on a smooth freeform surface its features are flat histograms and the
RANSAC often lands far from the truth.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import row

ROOT = Path(__file__).resolve().parent.parent
SIZES = (100_000, 1_000_000)
MEMORY_POINTS = 1_000_000
LIMIT_MIB = 2048
SEED = 0


def _scan(surface, diag: float, n: int, seed: int):
    from pipeline import scan as S
    from pipeline.scan_samples import random_pose, synthesize
    syn = synthesize(surface, diag, n=n, seed=seed, noise_mm=0.05)
    pose = random_pose(np.random.default_rng([seed, 7]), diag)
    return S.apply_transform(pose, syn.points), np.linalg.inv(pose)


def _open3d_stock(points: np.ndarray, cad) -> np.ndarray:
    """open3d's documented global + local registration (the baseline), scan -> CAD."""
    import open3d as o3d
    reg = o3d.pipelines.registration
    v = cad.voxel_mm
    o3d.utility.random.seed(SEED)

    def prepare(cloud):
        down = cloud.voxel_down_sample(v)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
        feat = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100))
        return down, feat

    src, fs = prepare(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))
    tgt, ft = prepare(cad.target_cloud())
    glob = reg.registration_ransac_based_on_feature_matching(
        src, tgt, fs, ft, True, 1.5 * v, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * v)],
        reg.RANSACConvergenceCriteria(100_000, 0.999))
    icp = reg.registration_icp(src, cad.target_cloud(), 0.4 * v, glob.transformation,
                               reg.TransformationEstimationPointToPlane())
    return np.asarray(icp.transformation)


def _localisation_rows() -> list[dict]:
    from pipeline import scan as S
    from pipeline.config import load_config
    from pipeline.surfaces import surface_stage

    cfg, _ = load_config("hood.yaml")
    surf = surface_stage(cfg)
    diag = surf.bbox_diag_mm
    cad = S.prepare_cad(surf.surface, diag, seed=SEED)
    rows = []
    for n in SIZES:
        points, truth = _scan(surf.surface, diag, n, SEED)
        raw = S.RawScan(path=Path(f"hood_{n}.ply"), points=points, scale=1.0, source="points")
        t0 = time.perf_counter()
        clean = S.clean_scan(raw, cell_mm=cad.voxel_mm)
        t_clean = time.perf_counter() - t0
        t0 = time.perf_counter()
        reg = S.localise(clean.points, cad, seed=SEED)
        t_loc = time.perf_counter() - t0
        t0 = time.perf_counter()
        S.closest_points(S.apply_transform(reg.transform, clean.points), cad)
        t_dist = time.perf_counter() - t0
        rot, shift = S.pose_error(reg.transform, truth)
        t0 = time.perf_counter()
        base = _open3d_stock(clean.points, cad)
        t_base = time.perf_counter() - t0
        b_rot, b_shift = S.pose_error(base, truth)
        rows.append(row("scan localise", f"hood, {n:,} points", t_loc, "open3d stock RANSAC+ICP", t_base,
                        clean_s=t_clean, distances_s=t_dist, fitness=reg.icp.fitness,
                        rot_err_deg=rot, trans_err_pct=100 * shift / diag,
                        baseline_rot_err_deg=b_rot, baseline_trans_err_pct=100 * b_shift / diag))
    return rows


def _memory_row() -> dict:
    from bench.bench_memory import GIB, _peak_of
    from pipeline.config import load_config
    from pipeline.scan_report import save_ply
    from pipeline.surfaces import surface_stage

    cfg, _ = load_config("hood.yaml")
    surf = surface_stage(cfg)
    points, _ = _scan(surf.surface, surf.bbox_diag_mm, MEMORY_POINTS, SEED + 1)
    with tempfile.TemporaryDirectory() as tmp:
        ply = Path(tmp) / "hood_1m.ply"
        save_ply(ply, points)
        del points
        code = ("import sys; from pipeline.scan_report import scan_check; "
                "scan_check('hood.yaml', sys.argv[1], sys.argv[2])")
        seconds, peak = _peak_of([sys.executable, "-c", code, str(ply), str(Path(tmp) / "out")])
    return {"stage": "memory", "model": f"hood scan check, {MEMORY_POINTS:,} points", "seconds": seconds,
            "baseline": None, "baseline_seconds": None, "speedup": None,
            "peak_rss_mib": peak / 2**20, "limit_mib": LIMIT_MIB, "within_limit": peak < 2 * GIB}


def run() -> list[dict]:
    return [*_localisation_rows(), _memory_row()]


if __name__ == "__main__":
    import json
    print(json.dumps(run(), indent=2))
