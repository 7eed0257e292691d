"""Sample scans for the scan check, each with the truth it was made from.

    python -m pipeline.scan_samples [--out scans] [--points 50000] [--seed 0] [--only NAME ...]

Units: the CAD frame and every length in mm (the "metres" sample is written in metres, its
truth says so). A sample is made from the assembled quads of a fabricate run,
`<job out>/assembled.ply`, when that file exists; otherwise from the CAD surface itself, sampled
uniformly by area, with a smooth "build deviation" offset along the normal standing in for the
assembly's error. Then: scanner noise (Gaussian, along the normal), optionally a partial view,
gross outliers and a change of units, and a random rigid pose. Every random step takes the
sample's seed. The truth file beside each scan (`<name>.truth.json`) holds the pose, the
expected scan -> CAD transform, the noise, the deviation field and, when the points came from
the CAD, the exact E_D of the non-outlier points (their signed distance is deviation + noise by
construction).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import PipelineError
from .files import write_json
from . import scan as S

SCANS_DIR = Path(__file__).resolve().parent.parent / "scans"


@dataclass(frozen=True)
class SampleSpec:
    """One sample scan. Lengths in mm; fractions in [0, 1]."""
    name: str
    config: str = "hood.yaml"
    points: int = 50_000
    seed: int = 0
    noise_mm: float = 0.05            # sigma of the scanner's range noise (along the normal)
    deviation_pct: float = 0.25       # build deviation amplitude, % of the bbox diagonal (CAD source)
    outlier_fraction: float = 0.0     # share of points replaced by gross outliers
    coverage: float = 1.0             # share of the object the scanner saw (a half-space cut)
    units: str = "mm"                 # "mm" or a key of scan.UNIT_SCALES ("metres")
    description: str = ""


SAMPLES = (
    SampleSpec("hood", seed=1, description="the hood in a random pose, scanner noise, whole upper side"),
    SampleSpec("hood_outliers", seed=2, outlier_fraction=0.03,
               description="as hood, with 3 % gross outliers spread over the bounding box"),
    SampleSpec("hood_partial", seed=3, coverage=0.6,
               description="as hood, but the scanner saw only 60 % of it (one end missing)"),
    SampleSpec("hood_metres", seed=4, units="metres",
               description="as hood, written in metres instead of mm (check with --scale 1000)"),
    SampleSpec("ellipsoid", config="ellipsoid.yaml", seed=5,
               description="the ellipsoid (a=80, b=60, c=40): symmetric, four equally right poses"),
)


@dataclass(frozen=True)
class Synthetic:
    """A synthetic scan in the CAD frame: points (n, 3) mm, outlier mask (n,), the exact
    signed distance of each non-outlier point to the CAD (n,) mm (NaN for outliers, and for
    every point when the base points were not on the CAD)."""
    points: np.ndarray
    outlier: np.ndarray
    true_signed_mm: np.ndarray
    field: dict | None


def random_pose(rng, diag_mm: float) -> np.ndarray:
    """A uniformly random rotation and a translation of up to a diagonal per axis (4, 4)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = rng.uniform(-1, 1, 3) * diag_mm
    return pose


def deviation_field(rng, diag_mm: float, amplitude_mm: float, terms: int = 4) -> dict:
    """A smooth offset field f(x) = A sum_k a_k sin(w_k . x + phi_k) in 3D (no seams on any
    surface), wavelengths between a sixth and half the diagonal; scaled later to max |f| = A."""
    waves = []
    for _ in range(terms):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        wavelength = diag_mm * rng.uniform(1 / 6, 1 / 2)
        waves.append({"k_per_mm": (2 * math.pi / wavelength * direction).tolist(),
                      "phase": float(rng.uniform(0, 2 * math.pi)), "weight": float(rng.uniform(0.5, 1.0))})
    return {"model": "A * sum_k weight_k sin(k_k . x + phase_k) / norm, x the CAD point (mm), "
                     "along the CAD normal", "amplitude_mm": amplitude_mm, "waves": waves, "norm": 1.0}


def evaluate_field(field: dict, x: np.ndarray) -> np.ndarray:
    """Field values (n,) mm at CAD points (n, 3)."""
    out = np.zeros(x.shape[0])
    for w in field["waves"]:
        out += w["weight"] * np.sin(x @ np.asarray(w["k_per_mm"]) + w["phase"])
    return field["amplitude_mm"] * out / field["norm"]


def synthesize(surface, diag_mm: float, *, n: int, seed: int, noise_mm: float,
               deviation_mm: float = 0.0, outlier_fraction: float = 0.0, coverage: float = 1.0,
               base_points: np.ndarray | None = None) -> Synthetic:
    """A synthetic scan of `surface` (or of `base_points`, e.g. the assembled quads) in the CAD
    frame. Points lie at r + (f + e) n with f the deviation field, e ~ N(0, noise_mm) and n the
    exact normal, so their signed distance to the CAD is f + e exactly (for |f + e| below the
    radii of curvature). Coverage < 1 keeps the points on one side of a random plane (that
    share of them); outliers replace that share of the points by uniform points in the CAD's
    bounding box grown by 10 %."""
    rng = np.random.default_rng(seed)
    field = None
    if base_points is None:
        tess = S.tessellate(surface, diag_mm * S.TOL.tessellation_fraction)
        n_draw = int(math.ceil(n / max(coverage, 1e-3)))
        pts, normals, _ = S.sample_surface(surface, tess, n_draw, rng)
        offset = np.zeros(n_draw)
        if deviation_mm > 0:
            field = deviation_field(rng, diag_mm, deviation_mm)
            field["norm"] = float(np.abs(evaluate_field(field, pts)).max() / deviation_mm)
            offset = evaluate_field(field, pts)
        offset = offset + rng.normal(0.0, noise_mm, n_draw) if noise_mm > 0 else offset
        pts = pts + normals * offset[:, None]
        true = offset
    else:
        pts = np.asarray(base_points, dtype=np.float64)
        n_draw = pts.shape[0]
        pts = pts[rng.permutation(n_draw)]
        if noise_mm > 0:   # no exact normals for foreign points: isotropic noise of that sigma
            pts = pts + rng.normal(0.0, noise_mm / math.sqrt(3), pts.shape)
        true = np.full(n_draw, np.nan)
    if coverage < 1.0:
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        h = (pts - pts.mean(axis=0)) @ direction
        keep = h <= np.quantile(h, coverage)
        pts, true = pts[keep], true[keep]
    if pts.shape[0] > n:
        pick = np.sort(rng.choice(pts.shape[0], n, replace=False))
        pts, true = pts[pick], true[pick]
    outlier = np.zeros(pts.shape[0], bool)
    if outlier_fraction > 0:
        k = int(round(outlier_fraction * pts.shape[0]))
        which = rng.choice(pts.shape[0], k, replace=False)
        lo, hi = surface.bbox()
        pad = 0.1 * (hi - lo)
        pts[which] = rng.uniform(lo - pad, hi + pad, (k, 3))
        outlier[which] = True
        true[which] = np.nan
    order = rng.permutation(pts.shape[0])      # scanners do not sort their points
    return Synthetic(points=pts[order], outlier=outlier[order], true_signed_mm=true[order], field=field)


def truth_e_d(true_signed_mm: np.ndarray, diag_mm: float) -> dict | None:
    good = np.isfinite(true_signed_mm)
    if not good.any():
        return None
    fig = S.e_d(true_signed_mm[good], diag_mm)
    return {k: fig[k] for k in ("e_d_max_pct", "e_d_ave_pct", "e_d_p95_pct", "e_d_max_mm", "e_d_ave_mm")}


def make_sample(spec: SampleSpec, out_dir: Path = SCANS_DIR, *, points: int | None = None,
                assembled: Path | None = None) -> tuple[Path, Path]:
    """Write `<name>.ply` (binary, float32 x y z) and `<name>.truth.json` into out_dir.

    The points come from `assembled` (default `<job out>/assembled.ply` of the sample's config)
    when that file exists, else from the CAD surface."""
    from .chain import default_out_dir
    from .config import load_config
    from .scan_report import save_ply
    from .surfaces import surface_stage

    if points is not None:
        spec = replace(spec, points=points)
    cfg, config_path = load_config(spec.config)
    surf = surface_stage(cfg)
    diag = surf.bbox_diag_mm
    if assembled is None:
        assembled = (cfg.output.dir or default_out_dir(config_path)) / "assembled.ply"
    assembled = Path(assembled)
    base = None
    if assembled.is_file():
        base = S.read_scan(assembled).points
        base = base[np.isfinite(base).all(axis=1)]
        source = f"assembled quads of the strips stage: {assembled}"
    else:
        source = f"CAD surface sampled uniformly by area ({assembled} not found)"
    syn = synthesize(surf.surface, diag, n=spec.points, seed=spec.seed, noise_mm=spec.noise_mm,
                     deviation_mm=spec.deviation_pct / 100 * diag if base is None else 0.0,
                     outlier_fraction=spec.outlier_fraction, coverage=spec.coverage, base_points=base)
    rng = np.random.default_rng([spec.seed, 7])
    pose = random_pose(rng, diag)
    unit_scale = 1.0 if spec.units == "mm" else S.UNIT_SCALES[spec.units]
    scan_points = S.apply_transform(pose, syn.points) / unit_scale
    out_dir.mkdir(parents=True, exist_ok=True)
    ply = out_dir / f"{spec.name}.ply"
    save_ply(ply, scan_points, comments=[f"sample scan {spec.name} of {config_path.name}, units {spec.units}",
                                         "made by python -m pipeline.scan_samples; truth beside it"])
    symmetries = S.symmetries_of(surf.surface)
    truth = {
        "scan": ply.name,
        "config": config_path.name,
        "description": spec.description,
        "source": source,
        "points": int(scan_points.shape[0]),
        "seed": spec.seed,
        "units": spec.units,
        "scale_to_mm": unit_scale,
        "pose": pose.tolist(),
        "pose_meaning": "CAD (mm) -> scan frame (mm, before the change of units)",
        "expected_transform": np.linalg.inv(pose).tolist(),
        "expected_transform_meaning": "scan (times scale_to_mm) -> CAD: what scan_check reports",
        "symmetries": [m.tolist() for m in symmetries],
        "symmetries_meaning": "rigid motions S of the CAD onto itself: S @ expected_transform is as right",
        "noise": {"model": "Gaussian along the CAD normal" if base is None else "Gaussian, isotropic",
                  "sigma_mm": spec.noise_mm},
        "deviation": syn.field,
        "outliers": {"fraction": spec.outlier_fraction, "count": int(syn.outlier.sum()),
                     "model": "uniform in the CAD bounding box grown by 10 % per side"},
        "coverage": {"fraction": spec.coverage,
                     "model": "points on one side of a random plane through the object"},
        "truth_e_d": truth_e_d(syn.true_signed_mm, diag),
        "truth_e_d_meaning": ("E_D of the non-outlier points from their exact signed distances "
                              "(deviation + noise); null when the points were not made from the CAD"),
        "bbox_diag_mm": diag,
    }
    truth_path = out_dir / f"{spec.name}.truth.json"
    write_json(truth_path, truth)
    return ply, truth_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.scan_samples", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(SCANS_DIR), help="folder for the samples (default scans/)")
    parser.add_argument("--points", type=int, default=None, help="points per sample (default 50000)")
    parser.add_argument("--only", nargs="*", default=None, help="names of the samples to make")
    parser.add_argument("--assembled", default=None,
                        help="assembled.ply to scan instead of <job out>/assembled.ply (hood samples)")
    args = parser.parse_args(argv)
    names = {s.name for s in SAMPLES}
    unknown = sorted(set(args.only or ()) - names)
    if unknown:
        print(f"error: unknown sample {', '.join(unknown)}; choose from {', '.join(sorted(names))}", file=sys.stderr)
        return 2
    try:
        for spec in SAMPLES:
            if args.only and spec.name not in args.only:
                continue
            use = Path(args.assembled) if args.assembled and spec.config == "hood.yaml" else None
            ply, truth = make_sample(spec, Path(args.out), points=args.points, assembled=use)
            print(f"wrote {ply} and {truth.name}", file=sys.stderr)
    except PipelineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
