"""The scan check command's library side: `scan_check` runs the steps of `pipeline.scan` and writes
`scan_report.json`, `deviation.ply` and `deviation.png` (paper 5.3, table 1, figure 17).

Units: mm in the CAD frame. `deviation.ply` holds the kept scan points moved into the CAD frame
(x, y, z float32), coloured by signed distance (red, green, blue uchar; blue inside / against
the normal, red outside / along it) with the distance itself as a float32 property `distance`
(mm). E_D figures are in % of the CAD bounding-box diagonal, as in the paper's table 1.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .files import atomic_open, write_json
from .progress import SILENT, Console
from . import scan as S

REPORT_NAME = "scan_report.json"
PLY_NAME = "deviation.ply"
PNG_NAME = "deviation.png"
#: points drawn in deviation.png (every point goes into deviation.ply)
PLOT_POINTS = 40_000
COLORMAP = "RdYlBu_r"


def default_scan_out_dir(config_path: Path) -> Path:
    """`out/<config name>-scan/`: beside, not inside, the fabricate job folder (a fabricate run
    replaces its own folder as a whole)."""
    return Path("out") / f"{config_path.stem}-scan"


# ---------------------------------------------------------------- the check

def scan_check(config_name: str | Path, scan_path: str | Path, out_dir: str | Path | None = None,
               console: Console = SILENT, *, scale: float = 1.0, seed: int = 0,
               min_fitness: float | None = None, min_coverage_pct: float | None = None,
               init: np.ndarray | None = None,
               tol: S.ScanTolerances = S.TOL) -> dict:
    """Localise a scan of the built object against the config's CAD surface and measure E_D.

    Writes scan_report.json, deviation.ply and deviation.png into `out_dir` (default
    `out/<config>-scan/`) and returns the report. `scale` converts the scan's units to mm;
    `init` (4x4, scan -> CAD) skips the global registration. Raises ConfigError or
    InputFileError (exit 2) on bad input, ScanUnitsError (exit 2) for a scan that is not in mm,
    and ScanCheckFailed (exit 3) after writing a report marked "passed": false when the scan
    does not fit the CAD (fitness below `min_fitness`, default `tol.min_fitness`) or covers too
    little of it to tell a partial scan from a smaller object (below `min_coverage_pct`,
    default `tol.min_coverage_pct`).
    """
    from .config import load_config
    from .surfaces import surface_stage

    min_fitness = tol.min_fitness if min_fitness is None else float(min_fitness)
    min_coverage = tol.min_coverage_pct if min_coverage_pct is None else float(min_coverage_pct)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    t0 = time.perf_counter()
    cfg, config_path = load_config(config_name)
    out = Path(out_dir) if out_dir is not None else default_scan_out_dir(config_path)
    surf = surface_stage(cfg)
    surface, diag = surf.surface, surf.bbox_diag_mm
    timings["surface"] = _lap(console, "surface", f"{surface.name}: bbox diagonal {diag:.4g} mm", t0)

    t0 = time.perf_counter()
    raw = S.read_scan(scan_path, scale=scale, seed=seed)
    shown = S._shown(raw.path)
    voxel = diag * tol.voxel_fraction
    clean = S.clean_scan(raw, cell_mm=voxel, tol=tol)
    del raw
    S.check_scale(clean.points, diag, scale=scale, shown=shown, tol=tol)
    timings["read"] = _lap(console, "read", f"{shown}: {clean.n_read} points, {clean.n_nonfinite} "
                           f"non-finite and {clean.n_outliers} outliers dropped, {clean.n_kept} kept", t0)

    t0 = time.perf_counter()
    cad = S.prepare_cad(surface, diag, seed=seed, tol=tol)
    timings["cad"] = _lap(console, "cad", f"{cad.tessellation.triangles.shape[0]} triangles, "
                          f"{cad.target_points.shape[0]} target points, voxel {voxel:.3g} mm", t0)

    t0 = time.perf_counter()
    reg = S.localise(clean.points, cad, init=init, seed=seed, tol=tol)
    g = reg.global_step
    glob_txt = "" if g is None else f"global {g.details['method']} fitness {g.fitness:.3f}, "
    timings["localise"] = _lap(console, "localise", f"{glob_txt}ICP fitness {reg.icp.fitness:.3f} "
                               f"inlier RMSE {reg.icp.inlier_rmse_mm:.3g} mm", t0)

    t0 = time.perf_counter()
    points = S.apply_transform(reg.transform, clean.points)
    n_chunks = math.ceil(points.shape[0] / tol.chunk)
    close = S.closest_points(points, cad, tol=tol, progress=lambda it: console.bar(
        it, desc="distances", total=n_chunks, unit="chunk"))
    signed = close.signed_mm
    refined = int(close.refined.sum())
    past_edge = close.on_boundary
    plot_idx = _plot_indices(points.shape[0])
    plot_normals = close.normals[plot_idx]
    del close
    far = np.abs(signed) > tol.far_fraction * diag
    stray, stray_mm = S.stray_points(points, signed, voxel, tol=tol)
    stray &= ~far
    measured = signed[~far & ~stray]
    fitness, rmse = S.inlier_stats(signed, reg.icp.max_corr_mm)
    cover = S.coverage(points, cad)
    passed = fitness >= min_fitness and cover >= min_coverage and measured.size > 0
    figures = S.e_d(measured, diag) if measured.size else {}
    timings["distance"] = _lap(console, "distance", (
        f"E_D max {figures['e_d_max_pct']:.3g} % ave {figures['e_d_ave_pct']:.3g} % "
        f"p95 {figures['e_d_p95_pct']:.3g} % of {diag:.4g} mm" if passed else
        f"fitness {fitness:.3f}, coverage {cover:.1f} %: the check fails, no E_D"), t0)

    failure = None
    if fitness < min_fitness or not measured.size:
        failure = (f"fitness {fitness:.3f} is below {min_fitness:g}: the scan does not match the CAD "
                   f"of {config_path.name} ({surface.name}); a different object, the wrong config, "
                   f"or a scan too poor to localise")
    elif cover < min_coverage:
        failure = (f"the scan covers only {cover:.1f} % of the CAD surface of {config_path.name} "
                   f"(at least {min_coverage:g} % needed): a different, smaller object fits part of "
                   f"it as well as a partial scan does")
    limit = colour_limit(measured if measured.size else signed)
    report = {
        "passed": bool(passed),
        "failure": failure,
        # table 1 figures (null when the check failed: a number from a bad fit means nothing)
        "e_d_max_pct": figures.get("e_d_max_pct") if passed else None,
        "e_d_ave_pct": figures.get("e_d_ave_pct") if passed else None,
        "e_d_p95_pct": figures.get("e_d_p95_pct") if passed else None,
        "fitness": fitness,
        "inlier_rmse": rmse,
        "transform": reg.transform.tolist(),
        "units": {"length": "mm", "e_d": "% of the CAD bounding-box diagonal",
                  "transform": "scan (times scale) -> CAD frame, p_cad = R p_scan + t"},
        "config": str(config_path),
        "surface": {"name": surface.name, "bbox_diag_mm": diag},
        "scan": {"file": shown, "scale": scale, "points_read": clean.n_read,
                 "non_finite": clean.n_nonfinite, "outliers": clean.n_outliers,
                 "points_kept": clean.n_kept, "far": int(far.sum()), "stray": int(stray.sum()),
                 "past_edge": int(past_edge.sum()),
                 "points_measured": int(measured.size)},
        "distances_mm": ({k: v for k, v in figures.items() if not k.endswith("_pct")} if passed else None),
        "coverage_pct": cover,
        "global": None if g is None else g.as_dict(),
        "icp": {"fitness": fitness, "inlier_rmse_mm": rmse, "max_corr_mm": reg.icp.max_corr_mm,
                "transform": reg.transform.tolist(), "seconds": round(reg.icp.seconds, 4),
                "levels": reg.levels, **reg.icp.details},
        "exact_refinement": {"refined": refined, "tessellation_only": int(signed.size - refined),
                             "triangles": int(cad.tessellation.triangles.shape[0])},
        "thresholds": {"min_fitness": min_fitness, "min_coverage_pct": min_coverage,
                       "far_mm": tol.far_fraction * diag, "stray_mm": stray_mm, "voxel_mm": voxel,
                       "fitness_max_corr_mm": reg.icp.max_corr_mm},
        "colour_limit_mm": limit,
        "seed": seed,
        "out_dir": str(out),
    }
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / PLY_NAME, "wb") as fh:
        write_ply(fh, points, colors=distance_colours(signed, limit),
                  scalars={"distance": signed, "measured": (~far & ~stray).astype(np.float32)},
                  comments=[f"scan check of {shown} against {config_path.name}",
                            "units mm, CAD frame; distance = signed distance to the CAD surface",
                            "measured = 1 for points in E_D, 0 for far and stray points"])
    closed = surface.periodic != (False, False)
    plot_deviation(points[plot_idx], signed[plot_idx], limit, out / PNG_NAME,
                   title=_title(report, surface.name, diag), all_signed_mm=signed,
                   normals=plot_normals if closed else None)
    timings["write"] = round(time.perf_counter() - t0, 4)
    timings["total"] = round(time.perf_counter() - t_all, 4)
    report["timings_s"] = timings
    write_json(out / REPORT_NAME, report)
    console.stage_done("write", f"{out}/{REPORT_NAME}, {PLY_NAME}, {PNG_NAME}", timings["write"])
    if not passed:
        raise S.ScanCheckFailed(f"scan check failed: {failure}; see {out / REPORT_NAME}", report)
    return report


def _lap(console: Console, name: str, summary: str, t0: float) -> float:
    seconds = time.perf_counter() - t0
    console.stage_done(name, summary, seconds)
    return round(seconds, 4)


def _title(report: dict, name: str, diag: float) -> str:
    if not report["passed"]:
        return f"{name}: scan check FAILED (fitness {report['fitness']:.3f})"
    return (f"{name}: E_D max {report['e_d_max_pct']:.3g} %, ave {report['e_d_ave_pct']:.3g} %, "
            f"p95 {report['e_d_p95_pct']:.3g} % of {diag:.4g} mm")


# ---------------------------------------------------------------- colours and files

def colour_limit(signed_mm: np.ndarray) -> float:
    """Symmetric colour range +-L (mm): the 99th percentile of |d|, so a few far points do not
    wash out the picture."""
    if signed_mm.size == 0:
        return 1e-3
    return float(max(np.percentile(np.abs(signed_mm), 99), 1e-6))


def distance_colours(signed_mm: np.ndarray, limit: float) -> np.ndarray:
    """(n, 3) uint8 colours of signed distances on the diverging colormap over [-limit, limit]."""
    import matplotlib
    cmap = matplotlib.colormaps[COLORMAP]
    out = np.empty((signed_mm.size, 3), np.uint8)
    for k in range(0, signed_mm.size, S.TOL.chunk):
        t = np.clip(0.5 + 0.5 * signed_mm[k:k + S.TOL.chunk] / limit, 0.0, 1.0)
        out[k:k + S.TOL.chunk] = (cmap(t)[:, :3] * 255 + 0.5).astype(np.uint8)
    return out


def write_ply(fh: BinaryIO, points: np.ndarray, *, colors: np.ndarray | None = None,
              scalars: dict[str, np.ndarray] | None = None, comments: list[str] = (),
              dtype: str = "<f4") -> None:
    """Binary little-endian PLY of points (n, 3) (`dtype` float32 or "<f8"), optional uchar
    colours (n, 3) and float32 scalar properties; written in chunks."""
    n = points.shape[0]
    scalars = scalars or {}
    fields = [("x", dtype), ("y", dtype), ("z", dtype)]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    fields += [(name, "<f4") for name in scalars]
    ply_type = {"<f4": "float", "<f8": "double", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
              f"element vertex {n}", *(f"property {ply_type[t]} {name}" for name, t in fields),
              "end_header"]
    fh.write(("\n".join(header) + "\n").encode("ascii"))
    record = np.dtype(fields)
    for k in range(0, n, S.TOL.chunk):
        sl = slice(k, min(n, k + S.TOL.chunk))
        block = np.empty(sl.stop - sl.start, record)
        block["x"], block["y"], block["z"] = points[sl, 0], points[sl, 1], points[sl, 2]
        if colors is not None:
            block["red"], block["green"], block["blue"] = colors[sl, 0], colors[sl, 1], colors[sl, 2]
        for name, values in scalars.items():
            block[name] = values[sl]
        fh.write(block.tobytes())


def save_ply(path: str | Path, points: np.ndarray, **kwargs) -> None:
    """`write_ply` into a file, atomically."""
    with atomic_open(path, "wb") as fh:
        write_ply(fh, points, **kwargs)


def _plot_indices(n: int) -> np.ndarray:
    """Indices of the points drawn in deviation.png: at most PLOT_POINTS, evenly spread."""
    return np.linspace(0, n - 1, min(PLOT_POINTS, n)).astype(np.int64)


def plot_deviation(points: np.ndarray, signed_mm: np.ndarray, limit: float, path: Path, *,
                   title: str, all_signed_mm: np.ndarray | None = None,
                   normals: np.ndarray | None = None, elev: float = 28, azim: float = -58) -> None:
    """deviation.png: the localised scan (points (n, 3) CAD frame) coloured by signed distance
    with a colour scale bar in mm, beside a histogram of all distances (paper figure 17).

    With `normals` (outward, for a closed surface) the points facing away from the viewer are
    left out, so the far side does not show through the near one."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .plots import save, set_true_aspect

    p, d = points, signed_mm
    if normals is not None:
        e, a = np.radians(elev), np.radians(azim)
        towards_viewer = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        front = normals @ towards_viewer > 0
        p, d = p[front], d[front]
    fig = plt.figure(figsize=(11, 6), dpi=110)
    ax = fig.add_subplot(1, 3, (1, 2), projection="3d")
    sc = ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=d, cmap=COLORMAP, vmin=-limit, vmax=limit,
                    s=1.5, linewidths=0, depthshade=False)
    set_true_aspect(ax, points, elev=elev, azim=azim)
    bar = fig.colorbar(sc, ax=ax, shrink=0.7, pad=0.14, extend="both")
    bar.set_label("signed distance to CAD [mm]")
    ax.set_title(title, fontsize=10)
    hist = fig.add_subplot(1, 3, 3)
    values = signed_mm if all_signed_mm is None else all_signed_mm
    hist.hist(np.clip(values, -2 * limit, 2 * limit), bins=80, color="0.35")
    hist.axvline(0.0, color="k", lw=0.8)
    hist.set_xlabel("signed distance [mm] (clipped at +-2x the colour range)")
    hist.set_ylabel("points")
    hist.set_yscale("log")
    fig.tight_layout()
    save(fig, path)
    plt.close(fig)
