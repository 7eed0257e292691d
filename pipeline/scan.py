"""Scan check of a built object (paper section 5.3, table 1): read a scan, clean it, localise it
against the CAD surface, and measure the distance of every kept scan point to that surface.

Units and frames: everything here is in mm. A scan is read in its own units and multiplied by
`scale` (1 for mm, 1000 for metres); `check_scale` refuses a scan whose size says it is in other
units. `Registration.transform` is the 4x4 rigid motion that maps (scaled) scan coordinates into
the CAD frame: p_cad = R p_scan + t. Signed distances are positive on the side the CAD normal
r_u x r_v points to (outward for the ellipsoid); an open surface (hood) has no inside, so the
sign only says which side of the sheet a point is on.

The steps, each a pure function (open3d is imported only inside them, and only here and in the
other scan modules):

- `read_scan`: PLY / PCD (open3d), XYZ / PTS / TXT / CSV / ASC text (numpy), meshes (trimesh:
  the vertices; a coarse mesh is sampled on its faces).
- `clean_scan`: drop non-finite points, then statistical outliers (open3d, two passes, on a
  spatially sorted copy: sorting makes the neighbour search several times faster on unordered
  clouds; the second pass catches what many outliers hid by inflating the spread).
- `prepare_cad`: a fine tessellation carrying (u, v) per vertex, and an area-uniform sample of
  the exact surface with exact normals (the ICP target, and at the registration voxel, the
  FPFH target).
- `localise`: a global step, then ICP coarse to fine. The global step scores candidate poses by
  their fitness: the principal-axes frames (right for whole scans) and RANSAC over FPFH
  matches at three scales. FPFH at a few voxels is a flat, useless histogram on a smooth
  freeform sheet, so the scales reach a third of the object. The RANSAC is ours (numpy,
  seeded): open3d's multi-threaded RANSAC gives different poses from run to run even after
  `open3d.utility.random.seed` (isl-org/Open3D issues 6169, 7475) and tests must be
  deterministic. ICP: open3d point-to-plane with a Tukey loss at the registration voxel, then a
  damped (Levenberg-Marquardt) point-to-surface level on the fine tessellation whose residual
  for a point past the edge of an open surface is its whole distance to the edge curve. The
  hood is close to a surface of revolution: point-to-plane alone lets it slide along that soft
  direction by centimetres as soon as the build deviation pushes.
- `closest_points`: closest point on the tessellation (open3d RaycastingScene), then a
  Gauss-Newton projection onto the exact parametric surface from the hit's (u, v), which is
  interpolated from the triangle's vertices by the hit's barycentric coordinates.
- `stray_points`: after localisation, points whose distance disagrees with their neighbours'
  (outliers too close to the object for the statistical filter).
- `e_d`: E_D max / ave / 95th percentile as % of the CAD bounding-box diagonal (table 1).

Large clouds are processed in chunks of `TOL.chunk` points so a 10^6-point check stays well
under 2 GiB.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import GeometryError, InputFileError, PipelineError
from .geometry.surface import Surface


# ---------------------------------------------------------------- tolerances and errors

@dataclass(frozen=True)
class ScanTolerances:
    """Every threshold of the scan check in one place. Lengths given "in voxels" are multiples
    of the registration voxel, which is `voxel_fraction` of the CAD bounding-box diagonal."""
    voxel_fraction: float = 0.01
    sor_neighbors: int = 20               # statistical outlier removal: neighbours per point
    sor_std_ratio: float = 3.0            # ... and the cut, in standard deviations of the mean
    sor_passes: int = 2                   # many outliers inflate the spread; a second pass sees it clean
    # stray points: after localisation, a point whose distance differs from the median of its
    # neighbours' by more than stray_sigmas robust sigmas (and stray_min_voxels voxels) is an
    # outlier that sits too close to the object for the statistical filter
    stray_neighbors: int = 16
    stray_sigmas: float = 6.0
    stray_min_voxels: float = 0.1
    stray_candidates_quantile: float = 90.0   # only points with |d| above this percentile are tested
    normal_radius_voxels: float = 2.0
    normal_max_nn: int = 30
    # FPFH scales, coarse first: (downsampling voxel in voxels, feature radius in that voxel).
    # Smooth freeform surfaces give flat, uninformative histograms at a few voxels (every
    # point looks alike); radii of a third of the object make them distinctive.
    fpfh_scales: tuple[tuple[float, float], ...] = ((3.0, 10.0), (2.0, 10.0), (1.0, 5.0))
    fpfh_max_nn: int = 200
    global_accept_fitness: float = 0.98   # stop trying finer feature scales at this fitness
    ransac_distance_voxels: float = 1.5   # inlier distance of a RANSAC hypothesis
    ransac_edge_ratio: float = 0.9        # triangle edges must agree to this ratio
    ransac_max_hypotheses: int = 60_000
    ransac_batch: int = 2_000
    ransac_confidence: float = 0.9999
    ransac_candidates: int = 12           # best hypotheses scored on the whole cloud
    ransac_score_matches: int = 3_000     # matches a hypothesis is counted on (evenly chosen)
    retry_candidates: int = 2             # further global candidates ICP tries on a poor fit
    retry_below_fitness: float = 0.99     # ... "poor": a part of a nearly symmetric sheet can fit
                                          # a wrong place to 98 %; the right place fits better
    # ICP levels: (downsampling voxel, max correspondence distance) in voxels, coarse to fine;
    # the Tukey loss parameter of each level is its correspondence distance
    icp_levels: tuple[tuple[float, float], ...] = ((1.0, 3.0),)
    icp_max_iterations: int = 40
    icp_relative: float = 1e-7
    # the last level: damped point-to-surface least squares on the fine tessellation
    exact_points: int = 40_000
    exact_corr_voxels: float = 3.0        # Tukey parameter and correspondence gate, in voxels
    fitness_corr_voxels: float = 1.0      # fitness: share of points within this of the CAD
    exact_iterations: int = 12
    exact_rotation_tol: float = 2e-6      # rad
    exact_translation_tol_mm: float = 1e-4
    min_fitness: float = 0.95             # final fitness below this fails the check
    min_coverage_pct: float = 40.0        # share of the CAD the scan must cover, or the check fails
    far_fraction: float = 0.05            # |d| above this share of the diagonal: off the object
    tessellation_fraction: float = 1 / 400   # edge length of the distance tessellation / diagonal
    target_fraction: float = 1 / 400      # spacing of the dense ICP target sample / diagonal
    newton_iterations: int = 8
    newton_tolerance_mm: float = 1e-5
    chunk: int = 200_000
    # a scan in mm has a size (robust bbox diagonal) between these multiples of the CAD's
    size_window: tuple[float, float] = (0.2, 1.6)


TOL = ScanTolerances()

#: units a scan may be in, and the scale that converts them to mm
UNIT_SCALES = {"metres": 1000.0, "decimetres": 100.0, "centimetres": 10.0, "inches": 25.4,
               "micrometres": 0.001}


class ScanUnitsError(InputFileError):
    """A scan whose size says it is not in mm (or not at the scale given); names the scale."""

    def __init__(self, message: str, suggested_scale: float | None = None):
        self.suggested_scale = suggested_scale
        super().__init__(message)


class ScanCheckFailed(PipelineError, ValueError):
    """The scan could not be matched to the CAD (fitness too low, or it covers too little of
    the CAD to tell it from a smaller object): the check failed.

    Raised after the report (marked "passed": false) was written; `report` holds it.
    """

    exit_code = 3

    def __init__(self, message: str, report: dict | None = None):
        self.report = report
        super().__init__(message)


def _o3d():
    """open3d, imported on first use with its console chatter limited to errors."""
    import open3d as o3d
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


# ---------------------------------------------------------------- reading

POINT_FORMATS = (".ply", ".pcd")
TEXT_FORMATS = (".xyz", ".pts", ".txt", ".csv", ".asc", ".xyzn", ".xyzrgb")
MESH_FORMATS = (".stl", ".obj", ".off", ".glb", ".gltf")
#: a mesh with fewer vertices than this is sampled on its faces instead
MESH_SAMPLE_BELOW = 20_000
MESH_SAMPLES = 100_000


@dataclass(frozen=True)
class RawScan:
    """Points as read (n, 3) float64, multiplied by `scale`; non-finite rows are kept."""
    path: Path
    points: np.ndarray
    scale: float
    source: str            # "points", "mesh vertices" or "mesh samples"


def read_scan(path: str | Path, *, scale: float = 1.0, seed: int = 0) -> RawScan:
    """Read a scan file into (n, 3) float64 points in mm (the file's numbers times `scale`).

    Raises InputFileError (one line, naming the file) when the file is missing, unreadable,
    of an unknown format or holds no points.
    """
    path = Path(path)
    shown = _shown(path)
    if not (math.isfinite(scale) and scale > 0):
        raise InputFileError(f"{shown}: scale must be a finite number > 0, got {scale!r}")
    if not path.is_file():
        raise InputFileError(f"{shown}: no such scan file")
    try:
        size = path.stat().st_size
        with path.open("rb"):
            pass
    except OSError as exc:
        raise InputFileError(f"{shown}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise InputFileError(f"{shown}: the file is empty (no points)")
    ext = path.suffix.lower()
    source = "points"
    if ext == ".ply":
        points, faces = _read_ply(path, shown, seed)
        if faces:
            source = faces
    elif ext == ".pcd":
        points = _read_o3d_points(path, shown, "PCD")
    elif ext in TEXT_FORMATS:
        points = _read_text(path, shown)
    elif ext in MESH_FORMATS:
        points, source = _read_mesh(path, shown, seed)
    else:
        known = ", ".join(POINT_FORMATS + TEXT_FORMATS + MESH_FORMATS)
        raise InputFileError(f"{shown}: unknown scan format {ext or '(no extension)'!r}; use one of {known}")
    if points.shape[0] == 0:
        raise InputFileError(f"{shown}: the file holds no points")
    if scale != 1.0:
        points *= scale
    return RawScan(path=path, points=points, scale=float(scale), source=source)


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
              "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4,
              "double": 8, "float64": 8}


def _ply_header(path: Path, shown: str) -> dict:
    """{'format', 'vertices', 'faces', 'min_bytes'} from a PLY header; InputFileError if it is
    not one. `min_bytes` is the size a binary file needs for its vertex element when that comes
    first and has fixed-size properties (None otherwise)."""
    with path.open("rb") as fh:
        head = fh.read(65536)
    if not head.startswith(b"ply"):
        raise InputFileError(f"{shown}: not a PLY file (it does not start with 'ply')")
    end = head.find(b"end_header")
    if end < 0:
        raise InputFileError(f"{shown}: PLY header has no end_header line (truncated or corrupt)")
    body_start = head.find(b"\n", end) + 1
    info = {"format": None, "vertices": 0, "faces": 0, "min_bytes": None}
    element, first, record, fixed = None, None, 0, True
    for raw in head[:end].decode("ascii", "replace").splitlines():
        words = raw.split()
        if len(words) >= 2 and words[0] == "format":
            info["format"] = words[1]
        if len(words) == 3 and words[0] == "element":
            element = words[1]
            first = first or element
            if element in ("vertex", "face"):
                try:
                    info["vertices" if element == "vertex" else "faces"] = int(words[2])
                except ValueError:
                    raise InputFileError(f"{shown}: PLY header: bad element count {raw.strip()!r}") from None
        if words[:1] == ["property"] and element == "vertex":
            if len(words) == 3 and words[1] in _PLY_SIZES:
                record += _PLY_SIZES[words[1]]
            else:
                fixed = False
    if info["format"] in ("binary_little_endian", "binary_big_endian") and first == "vertex" and fixed:
        info["min_bytes"] = body_start + info["vertices"] * record
    return info


def _read_ply(path: Path, shown: str, seed: int) -> tuple[np.ndarray, str | None]:
    info = _ply_header(path, shown)
    if info["vertices"] == 0:
        raise InputFileError(f"{shown}: the PLY file holds no points (element vertex 0)")
    if info["min_bytes"] is not None and path.stat().st_size < info["min_bytes"]:
        raise InputFileError(f"{shown}: PLY file is truncated: its header announces "
                             f"{info['vertices']} points ({info['min_bytes']} bytes), the file has "
                             f"{path.stat().st_size} bytes")
    if info["faces"] and info["vertices"] < MESH_SAMPLE_BELOW:
        points, source = _read_mesh(path, shown, seed)
        return points, source
    points = _read_o3d_points(path, shown, "PLY")
    if points.shape[0] != info["vertices"]:
        raise InputFileError(f"{shown}: PLY file is truncated or corrupt: header says "
                             f"{info['vertices']} points, {points.shape[0]} could be read")
    return points, ("mesh vertices" if info["faces"] else None)


def _read_o3d_points(path: Path, shown: str, kind: str) -> np.ndarray:
    o3d = _o3d()
    try:
        cloud = o3d.io.read_point_cloud(str(path), format="auto", remove_nan_points=False,
                                        remove_infinite_points=False)
    except Exception as exc:  # open3d raises RuntimeError with C++ text on some failures
        raise InputFileError(f"{shown}: cannot read as {kind}: {str(exc).splitlines()[0]}") from None
    points = np.asarray(cloud.points, dtype=np.float64)
    if points.shape[0] == 0:
        raise InputFileError(f"{shown}: cannot read any points as {kind} (empty, truncated or corrupt)")
    return points.copy()


def _read_text(path: Path, shown: str) -> np.ndarray:
    """x y z (and any further columns, ignored) per line; PTS count lines and headers skipped."""
    skip, delimiter, found = 0, None, False
    try:
        with path.open("r", encoding="utf-8", errors="strict") as fh:
            for line in fh:
                stripped = line.strip()
                if not stripped or stripped.startswith(("#", "//")):
                    skip += 1
                    continue
                delimiter = "," if "," in stripped else (";" if ";" in stripped else None)
                fields = stripped.replace(",", " ").replace(";", " ").split()
                if len(fields) == 1 or not _numeric(fields[0]):   # PTS count line or a header
                    skip += 1
                    continue
                if len(fields) < 3:
                    raise InputFileError(f"{shown}: line {skip + 1}: expected at least 3 numbers "
                                         f"(x y z), got {stripped[:60]!r}")
                found = True
                break
    except UnicodeDecodeError:
        raise InputFileError(f"{shown}: not a text point file (binary content)") from None
    if not found:
        raise InputFileError(f"{shown}: no line of x y z numbers found (an empty point list, "
                             f"or not a point file)")
    try:
        data = np.loadtxt(path, usecols=(0, 1, 2), skiprows=skip, delimiter=delimiter,
                          comments=("#", "//"), dtype=np.float64, ndmin=2)
    except (ValueError, IndexError) as exc:
        raise InputFileError(f"{shown}: not a point list of x y z numbers: "
                             f"{str(exc).splitlines()[0]}") from None
    return data.reshape(-1, 3)


def _numeric(word: str) -> bool:
    try:
        float(word)
        return True
    except ValueError:
        return False


def _read_mesh(path: Path, shown: str, seed: int) -> tuple[np.ndarray, str]:
    import trimesh
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise InputFileError(f"{shown}: cannot read as a mesh: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.empty((0, 3))), dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(loaded, "faces", np.empty((0, 3))), dtype=np.int64).reshape(-1, 3)
    if vertices.shape[0] == 0:
        raise InputFileError(f"{shown}: the mesh holds no vertices")
    if faces.shape[0] and vertices.shape[0] < MESH_SAMPLE_BELOW:
        good = np.isfinite(vertices).all(axis=1)
        faces = faces[good[faces].all(axis=1)]
        if faces.shape[0]:
            return _sample_triangles(vertices, faces, MESH_SAMPLES, np.random.default_rng(seed)), "mesh samples"
    return vertices.copy(), "mesh vertices"


def _sample_triangles(vertices: np.ndarray, faces: np.ndarray, n: int, rng) -> np.ndarray:
    """n points spread uniformly by area over the triangles (n, 3)."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if not area.sum() > 0:
        return vertices.copy()
    tri = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    return ((1 - r1)[:, None] * a[tri] + (r1 * (1 - r2))[:, None] * b[tri]
            + (r1 * r2)[:, None] * c[tri])


# ---------------------------------------------------------------- cleaning

@dataclass(frozen=True)
class CleanScan:
    """The kept points (n, 3) float64, spatially sorted, and what was dropped."""
    points: np.ndarray
    n_read: int
    n_nonfinite: int
    n_outliers: int

    @property
    def n_kept(self) -> int:
        return int(self.points.shape[0])


def spatial_order(points: np.ndarray, cell: float) -> np.ndarray:
    """Indices that sort points by their cell on a grid of size `cell` (x, then y, then z)."""
    lo = points.min(axis=0)
    idx = np.floor((points - lo) / cell).astype(np.int64)
    dims = idx.max(axis=0) + 1
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    return np.argsort(key, kind="stable")


def clean_scan(raw: RawScan, *, cell_mm: float, tol: ScanTolerances = TOL) -> CleanScan:
    """Drop non-finite points and statistical outliers (mean distance to `tol.sor_neighbors`
    neighbours above the mean of all by `tol.sor_std_ratio` standard deviations).

    `cell_mm` (about the registration voxel) is the grid used to sort the points in space.
    """
    pts = raw.points
    n_read = int(pts.shape[0])
    finite = np.isfinite(pts).all(axis=1)
    n_bad = int(n_read - finite.sum())
    pts = pts[finite] if n_bad else pts
    shown = _shown(raw.path)
    if pts.shape[0] == 0:
        raise InputFileError(f"{shown}: all {n_read} points are NaN or infinite")
    if pts.shape[0] < 4 * tol.sor_neighbors:
        raise InputFileError(f"{shown}: only {pts.shape[0]} finite points; a scan check needs at "
                             f"least {4 * tol.sor_neighbors}")
    pts = pts[spatial_order(pts, cell_mm)]
    o3d = _o3d()
    n_finite = pts.shape[0]
    for _ in range(tol.sor_passes):
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        _, kept = cloud.remove_statistical_outlier(nb_neighbors=tol.sor_neighbors, std_ratio=tol.sor_std_ratio)
        del cloud
        kept = np.asarray(kept, dtype=np.int64)
        if kept.size == pts.shape[0]:
            break
        pts = pts[np.sort(kept)]
    n_out = int(n_finite - pts.shape[0])
    return CleanScan(points=np.ascontiguousarray(pts), n_read=n_read, n_nonfinite=n_bad, n_outliers=n_out)


def robust_diagonal(points: np.ndarray, q: float = 0.5) -> float:
    """Bounding-box diagonal of the points between the q-th and (100-q)-th percentiles per axis."""
    sample = points if points.shape[0] <= 200_000 else points[:: points.shape[0] // 200_000 + 1]
    lo, hi = np.percentile(sample, [q, 100 - q], axis=0)
    return float(np.linalg.norm(hi - lo))


def check_scale(points: np.ndarray, cad_diag_mm: float, *, scale: float, shown: str,
                tol: ScanTolerances = TOL) -> float:
    """The scan's size relative to the CAD's (robust diagonals); raise if it is not in mm.

    A scan in metres is 1000 times too small: ScanUnitsError names the units and the scale
    that fixes it (relative to the `scale` already applied).
    """
    ratio = robust_diagonal(points) / cad_diag_mm
    lo, hi = tol.size_window
    if lo <= ratio <= hi:
        return ratio
    fits = [(abs(math.log(ratio * f)), unit, f) for unit, f in UNIT_SCALES.items()
            if lo <= ratio * f <= hi]
    size = robust_diagonal(points) / scale
    if fits:
        _, unit, factor = min(fits)
        suggested = scale * factor
        raise ScanUnitsError(
            f"{shown}: the scan looks like it is in {unit}, not mm: its size is {size:.4g} against "
            f"the CAD's {cad_diag_mm:.4g} mm (x{ratio:.3g}); run again with scale {suggested:g} "
            f"(--scale {suggested:g})", suggested_scale=suggested)
    raise ScanUnitsError(
        f"{shown}: the scan's size ({size:.4g} in its units) is {ratio:.3g} times the CAD's "
        f"{cad_diag_mm:.4g} mm, which no common unit explains: a different object, or give "
        f"the scale from scan units to mm with --scale")


# ---------------------------------------------------------------- CAD side

@dataclass(frozen=True)
class Tessellation:
    """Triangles over a parameter grid: vertices (nv, 3) mm, triangles (nt, 3) int32 (oriented
    like r_u x r_v), uv (nv, 2) parameters per vertex (periodic seams duplicated, so (u, v)
    interpolates continuously across every triangle)."""
    vertices: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    shape: tuple[int, int]     # (nv, nu) grid


def _grid_counts(surface: Surface, edge_mm: float, max_vertices: int) -> tuple[int, int]:
    """Grid sizes (nu, nv) whose longest parameter-line steps are about `edge_mm`."""
    d = surface.domain
    m = 33
    uu, vv = np.meshgrid(np.linspace(d.u0, d.u1, m), np.linspace(d.v0, d.v1, m))
    pts = surface.points(uu.ravel(), vv.ravel()).reshape(m, m, 3)
    len_u = np.linalg.norm(np.diff(pts, axis=1), axis=2).sum(axis=1).max()   # along u, per row
    len_v = np.linalg.norm(np.diff(pts, axis=0), axis=2).sum(axis=0).max()
    nu = int(np.clip(math.ceil(len_u / edge_mm) + 1, 8, 4000))
    nv = int(np.clip(math.ceil(len_v / edge_mm) + 1, 8, 4000))
    if nu * nv > max_vertices:
        f = math.sqrt(max_vertices / (nu * nv))
        nu, nv = max(8, int(nu * f)), max(8, int(nv * f))
    return nu, nv


def tessellate(surface: Surface, edge_mm: float, *, max_vertices: int = 600_000) -> Tessellation:
    """A grid tessellation of the whole domain with edges of about `edge_mm` (mm)."""
    nu, nv = _grid_counts(surface, edge_mm, max_vertices)
    d = surface.domain
    us, vs = np.linspace(d.u0, d.u1, nu), np.linspace(d.v0, d.v1, nv)
    uu, vv = np.meshgrid(us, vs)                      # (nv, nu)
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    # evaluate without wrapping so the seam column keeps u = u1 (same point as u0)
    vertices = np.empty((uv.shape[0], 3))
    for k in range(0, uv.shape[0], TOL.chunk):
        vertices[k:k + TOL.chunk] = surface.points(uv[k:k + TOL.chunk, 0], uv[k:k + TOL.chunk, 1])
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1))
    a = (j * nu + i).ravel()
    b, c, e = a + 1, a + nu + 1, a + nu
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, e], 1)]).astype(np.int32)
    # drop the degenerate triangles of collapsed rows (the ellipsoid's poles)
    p0, p1, p2 = vertices[tris[:, 0]], vertices[tris[:, 1]], vertices[tris[:, 2]]
    area2 = np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=1)
    tris = tris[area2 > 1e-12 * edge_mm * edge_mm]
    return Tessellation(vertices=vertices, triangles=tris, uv=uv, shape=(nv, nu))


def unit_normals(der) -> np.ndarray:
    """(n, 3) unit r_u x r_v; rows where the metric degenerates are NaN."""
    n = np.cross(der.r_u, der.r_v)
    length = np.linalg.norm(n, axis=1)
    scale = np.linalg.norm(der.r_u, axis=1) * np.linalg.norm(der.r_v, axis=1)
    good = length > 1e-9 * np.maximum(scale, 1e-300)
    out = np.full_like(n, np.nan)
    out[good] = n[good] / length[good, None]
    return out


def sample_surface(surface: Surface, tess: Tessellation, n: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n points spread uniformly by area on the exact surface: (points, normals, uv), each (n, *).

    Triangles are picked in proportion to their area, a point inside by uniform barycentric
    coordinates, and its interpolated (u, v) evaluated on the exact surface.
    """
    V, F, UV = tess.vertices, tess.triangles, tess.uv
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    tri = rng.choice(F.shape[0], size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    uv = np.einsum("nk,nkj->nj", w, UV[F[tri]])
    points = np.empty((n, 3))
    normals = np.empty((n, 3))
    for k in range(0, n, TOL.chunk):
        der = surface.evaluate(uv[k:k + TOL.chunk, 0], uv[k:k + TOL.chunk, 1], order=1)
        points[k:k + TOL.chunk] = der.r
        normals[k:k + TOL.chunk] = unit_normals(der)
    bad = ~np.isfinite(normals).all(axis=1)
    if bad.any():   # a sample exactly at a pole: use its triangle's normal
        fn = np.cross(V[F[tri[bad], 1]] - V[F[tri[bad], 0]], V[F[tri[bad], 2]] - V[F[tri[bad], 0]])
        normals[bad] = fn / np.linalg.norm(fn, axis=1, keepdims=True)
    return points, normals, uv


@dataclass
class CadModel:
    """The CAD surface prepared for localisation and distances (all mm, CAD frame)."""
    surface: Surface
    diag_mm: float
    voxel_mm: float
    tessellation: Tessellation
    target_points: np.ndarray      # (m, 3) dense area-uniform sample (ICP target)
    target_normals: np.ndarray     # (m, 3) exact unit normals there
    area_mm2: float
    _scene: object = field(default=None, repr=False)
    _tree: object = field(default=None, repr=False)
    _target_cloud: object = field(default=None, repr=False)
    _fpfh: dict = field(default_factory=dict, repr=False)

    def scene(self):
        """open3d RaycastingScene of the tessellation (built once)."""
        if self._scene is None:
            o3d = _o3d()
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(self.tessellation.vertices.astype(np.float32)),
                                o3d.core.Tensor(self.tessellation.triangles.astype(np.uint32)))
            self._scene = scene
        return self._scene

    def tree(self):
        """scipy cKDTree of the dense target sample (built once)."""
        if self._tree is None:
            from scipy.spatial import cKDTree
            self._tree = cKDTree(self.target_points, balanced_tree=False, compact_nodes=False)
        return self._tree

    @property
    def target_spacing_mm(self) -> float:
        return math.sqrt(self.area_mm2 / self.target_points.shape[0])

    def target_cloud(self):
        """The dense target as an open3d PointCloud with normals."""
        if self._target_cloud is None:
            o3d = _o3d()
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.target_points))
            cloud.normals = o3d.utility.Vector3dVector(self.target_normals)
            self._target_cloud = cloud
        return self._target_cloud

    def fpfh_target(self, voxel_mm: float, radius_mm: float, tol: ScanTolerances = TOL):
        """(points (k, 3), features with normals n (k, 33), features with -n) of the CAD
        downsampled at `voxel_mm`, FPFH over `radius_mm` (cached per scale)."""
        key = (round(voxel_mm, 9), round(radius_mm, 9))
        if key not in self._fpfh:
            o3d = _o3d()
            down = self.target_cloud().voxel_down_sample(voxel_mm)
            normals = np.asarray(down.normals)
            normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-300
            down.normals = o3d.utility.Vector3dVector(normals)
            plus = _fpfh(down, radius_mm, tol)
            down.normals = o3d.utility.Vector3dVector(-normals)
            minus = _fpfh(down, radius_mm, tol)
            self._fpfh[key] = (np.asarray(down.points).copy(), plus, minus)
        return self._fpfh[key]


def prepare_cad(surface: Surface, diag_mm: float, *, seed: int = 0, tol: ScanTolerances = TOL) -> CadModel:
    """Tessellate the CAD surface and sample it for the registration target."""
    tess = tessellate(surface, diag_mm * tol.tessellation_fraction)
    V, F = tess.vertices, tess.triangles
    area = float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())
    spacing = diag_mm * tol.target_fraction
    n = int(np.clip(area / spacing ** 2, 5_000, 400_000))
    points, normals, _ = sample_surface(surface, tess, n, np.random.default_rng(seed))
    return CadModel(surface=surface, diag_mm=diag_mm, voxel_mm=diag_mm * tol.voxel_fraction,
                    tessellation=tess, target_points=points, target_normals=normals, area_mm2=area)


def _fpfh(cloud, radius_mm: float, tol: ScanTolerances) -> np.ndarray:
    o3d = _o3d()
    feature = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=radius_mm, max_nn=tol.fpfh_max_nn))
    return np.asarray(feature.data).T.copy()     # (k, 33)


# ---------------------------------------------------------------- localisation

@dataclass(frozen=True)
class StepResult:
    """One registration step: transform scan -> CAD (4, 4), fitness in [0, 1] (share of the
    step's source points with a CAD point within `max_corr_mm`), inlier RMSE in mm."""
    transform: np.ndarray
    fitness: float
    inlier_rmse_mm: float
    max_corr_mm: float
    seconds: float
    details: dict = field(default_factory=dict)
    alternatives: tuple = ()       # further distinct candidate transforms, best first

    def as_dict(self) -> dict:
        return {"fitness": self.fitness, "inlier_rmse_mm": self.inlier_rmse_mm,
                "max_corr_mm": self.max_corr_mm, "transform": self.transform.tolist(),
                "seconds": round(self.seconds, 4), **self.details}


@dataclass(frozen=True)
class Registration:
    """Global step (None when an initial pose was given) and the ICP refinement."""
    global_step: StepResult | None
    icp: StepResult
    levels: list[dict]

    @property
    def transform(self) -> np.ndarray:
        return self.icp.transform


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(n, 3) points moved by the 4x4 rigid transform."""
    return points @ transform[:3, :3].T + transform[:3, 3]


def _down_with_normals(points: np.ndarray, voxel: float, tol: ScanTolerances, *, orient: bool):
    o3d = _o3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    down = cloud.voxel_down_sample(voxel)
    del cloud
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
        radius=tol.normal_radius_voxels * voxel, max_nn=tol.normal_max_nn))
    if orient and len(down.points) > 3:
        try:
            down.orient_normals_consistent_tangent_plane(12)
        except RuntimeError:  # too few points or a disconnected graph: keep open3d's signs
            pass
    return down


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rigid transforms (b, 4, 4) that best map src (b, k, 3) onto dst (b, k, 3)."""
    cs, cd = src.mean(axis=1), dst.mean(axis=1)
    h = np.einsum("bki,bkj->bij", src - cs[:, None], dst - cd[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("bji,bkj->bik", vt, u)))   # det(V U^T)
    d[d == 0] = 1.0
    vt[:, 2, :] *= d[:, None]
    rot = np.einsum("bji,bkj->bik", vt, u)                           # V D U^T
    out = np.zeros((src.shape[0], 4, 4))
    out[:, :3, :3] = rot
    out[:, :3, 3] = cd - np.einsum("bij,bj->bi", rot, cs)
    out[:, 3, 3] = 1.0
    return out


def _feature_matches(fs: np.ndarray, ft: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(i, j): nearest target feature of each source feature, mutual pairs when enough."""
    from scipy.spatial import cKDTree
    _, j = cKDTree(ft).query(fs, k=1, workers=-1)
    _, back = cKDTree(fs).query(ft, k=1, workers=-1)
    i = np.arange(fs.shape[0])
    mutual = back[j] == i
    if mutual.sum() >= 30:
        return i[mutual], j[mutual]
    return i, j


def _ransac(src: np.ndarray, tgt: np.ndarray, pairs: tuple[np.ndarray, np.ndarray], *,
            threshold: float, min_edge: float, rng, tol: ScanTolerances) -> tuple[np.ndarray, int, int]:
    """Best hypotheses (c, 4, 4) from triples of feature matches, their match-inlier counts, and
    the number of hypotheses tried. Each triple must keep its edge lengths (ratio check) and span
    a triangle; a hypothesis scores the matches it maps within `threshold`."""
    cs, ct = src[pairs[0]], tgt[pairs[1]]
    m = cs.shape[0]
    if m < 3:
        return np.zeros((0, 4, 4)), np.zeros(0, int), 0
    pick = np.unique(np.linspace(0, m - 1, min(m, tol.ransac_score_matches)).astype(np.int64))
    score_s, score_t = cs[pick], ct[pick]
    m_score = pick.size
    best_t: list[np.ndarray] = []
    best_c: list[np.ndarray] = []
    tried, best = 0, 0
    needed = tol.ransac_max_hypotheses
    thr2 = threshold * threshold
    while tried < min(needed, tol.ransac_max_hypotheses):
        idx = rng.integers(0, m, size=(tol.ransac_batch, 3))
        tried += tol.ransac_batch
        s, t = cs[idx], ct[idx]                                   # (b, 3, 3)
        es = np.linalg.norm(s - s[:, [1, 2, 0]], axis=2)
        et = np.linalg.norm(t - t[:, [1, 2, 0]], axis=2)
        ok = (np.minimum(es, et) >= tol.ransac_edge_ratio * np.maximum(es, et)).all(axis=1)
        ok &= (es > min_edge).all(axis=1)
        ok &= np.linalg.norm(np.cross(s[:, 1] - s[:, 0], s[:, 2] - s[:, 0]), axis=1) > min_edge ** 2
        if not ok.any():
            continue
        hyp = _kabsch(s[ok], t[ok])
        # score on at most ransac_score_matches matches, 256 hypotheses at a time: the
        # (hypotheses, matches, 3) block stays small (about 18 MB)
        counts = np.empty(hyp.shape[0], np.int64)
        for b0 in range(0, hyp.shape[0], 256):
            h = hyp[b0:b0 + 256]
            moved = np.einsum("bij,mj->bmi", h[:, :3, :3], score_s) + h[:, None, :3, 3]
            counts[b0:b0 + 256] = (((moved - score_t[None]) ** 2).sum(axis=2) < thr2).sum(axis=1)
        best_t.append(hyp)
        best_c.append(counts)
        # keep the pool small: the best candidates so far
        all_t, all_c = np.concatenate(best_t), np.concatenate(best_c)
        top = np.argsort(-all_c, kind="stable")[: tol.ransac_candidates * 4]
        best_t, best_c = [all_t[top]], [all_c[top]]
        best = int(all_c[top[0]])
        w = best / m_score
        if w > 0:
            needed = math.log(1 - tol.ransac_confidence) / math.log(max(1e-12, 1 - w ** 3)) * 2
    if not best_t:
        return np.zeros((0, 4, 4)), np.zeros(0, int), tried
    return best_t[0], best_c[0], tried


def _fitness(tree, points: np.ndarray, transform: np.ndarray, threshold: float) -> tuple[float, float]:
    """(share of points within threshold of the target, RMSE of those distances) after moving."""
    dist, _ = tree.query(apply_transform(transform, points), k=1, distance_upper_bound=threshold, workers=-1)
    inl = np.isfinite(dist)
    if not inl.any():
        return 0.0, 0.0
    return float(inl.mean()), float(np.sqrt(np.mean(dist[inl] ** 2)))


def _pca_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centroid (3,), principal axes as columns (3, 3), largest variance first, right-handed)."""
    c = points.mean(axis=0)
    w, vec = np.linalg.eigh(np.cov((points - c).T))
    vec = vec[:, ::-1]
    if np.linalg.det(vec) < 0:
        vec[:, 2] *= -1
    return c, vec


def _pca_candidates(src: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    """The 4 proper rotations mapping the scan's principal frame onto the CAD's (4, 4, 4):
    right for a scan of the whole object, whatever its pose; partial scans rely on features."""
    cs, es = _pca_frame(src)
    ct, et = _pca_frame(tgt)
    out = []
    for flip in ((1, 1, 1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1)):
        rot = et @ np.diag(flip) @ es.T
        m = np.eye(4)
        m[:3, :3] = rot
        m[:3, 3] = ct - rot @ cs
        out.append(m)
    return np.stack(out)


def global_registration(points: np.ndarray, cad: CadModel, *, seed: int = 0,
                        tol: ScanTolerances = TOL) -> StepResult:
    """Pose of the scan from any start: FPFH features matched between scan and CAD, RANSAC over
    triples of matches, at the scales of `tol.fpfh_scales` (coarse first), plus the principal
    axes frames; every candidate is scored by its fitness on the scan downsampled at the
    registration voxel, and the best one is kept.

    The scan's normals are oriented consistently but their overall sign is unknown, so the
    CAD's features are tried for both normal signs. Finer scales are tried only while the
    best fitness is below `tol.global_accept_fitness`."""
    t0 = time.perf_counter()
    voxel = cad.voxel_mm
    cloud_pts = _down_points(points, voxel)
    if cloud_pts.shape[0] < 10:
        raise GeometryError(f"only {cloud_pts.shape[0]} scan points left at the registration voxel "
                            f"{voxel:.3g} mm: the scan is too small or too sparse for this CAD")
    tree = cad.tree()
    threshold = tol.ransac_distance_voxels * voxel
    rng = np.random.default_rng(seed)

    scored: list[tuple[float, float, int, np.ndarray, str]] = []
    tried, scales_used = 0, []

    def consider(candidates: np.ndarray, label: str) -> None:
        for hyp in candidates:
            fit, rmse = _fitness(tree, cloud_pts, hyp, threshold)
            scored.append((fit, -rmse, -len(scored), hyp, label))

    def best_fitness() -> float:
        return max((c[0] for c in scored), default=0.0)

    consider(_pca_candidates(cloud_pts, cad.target_points), "pca")
    for scale_v, radius_v in tol.fpfh_scales:
        if best_fitness() >= tol.global_accept_fitness:
            break
        v = scale_v * voxel
        down = _down_with_normals(points, v, tol, orient=True)
        src = np.asarray(down.points).copy()
        if src.shape[0] < 10:
            continue
        fs = _fpfh(down, radius_v * v, tol)
        tgt, ft_plus, ft_minus = cad.fpfh_target(v, radius_v * v, tol)
        scales_used.append(round(v, 4))
        for ft in (ft_plus, ft_minus):
            pairs = _feature_matches(fs, ft)
            hyp, _, n = _ransac(src, tgt, pairs, threshold=tol.ransac_distance_voxels * v,
                                min_edge=2 * v, rng=rng, tol=tol)
            tried += n
            consider(hyp[: tol.ransac_candidates], f"fpfh_ransac@{v:.3g}mm")
    scored.sort(key=lambda c: c[:3], reverse=True)
    fit, neg_rmse, _, best, method = scored[0]
    alternatives = []
    for cand in scored[1:]:
        if len(alternatives) >= tol.retry_candidates:
            break
        if all(_distinct(cand[3], other, voxel) for other in [best, *alternatives]):
            alternatives.append(cand[3])
    return StepResult(transform=best, fitness=fit, inlier_rmse_mm=-neg_rmse, max_corr_mm=threshold,
                      seconds=time.perf_counter() - t0,
                      details={"method": method, "hypotheses": tried, "feature_voxels_mm": scales_used,
                               "points": int(cloud_pts.shape[0])},
                      alternatives=tuple(alternatives))


def _distinct(a: np.ndarray, b: np.ndarray, voxel: float) -> bool:
    """Whether two poses differ by more than 5 degrees or 2 voxels."""
    rot, shift = pose_error(a, b)
    return rot > 5.0 or shift > 2 * voxel


def _down_points(points: np.ndarray, voxel: float) -> np.ndarray:
    o3d = _o3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(cloud.voxel_down_sample(voxel).points).copy()


def refine_icp(points: np.ndarray, cad: CadModel, init: np.ndarray, *,
               tol: ScanTolerances = TOL) -> tuple[np.ndarray, list[dict]]:
    """Point-to-plane ICP with a Tukey loss, coarse to fine (`tol.icp_levels`), the scan onto
    the dense exact CAD sample (open3d); returns the transform and one dict per level."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    transform = np.asarray(init, dtype=np.float64).copy()
    target = cad.target_cloud()
    levels = []
    for voxel_v, corr_v in tol.icp_levels:
        t0 = time.perf_counter()
        voxel, corr = voxel_v * cad.voxel_mm, corr_v * cad.voxel_mm
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        source = cloud.voxel_down_sample(voxel)
        del cloud
        before = reg.evaluate_registration(source, target, corr, transform)
        result = reg.registration_icp(
            source, target, corr, transform,
            reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=corr)),
            reg.ICPConvergenceCriteria(relative_fitness=tol.icp_relative, relative_rmse=tol.icp_relative,
                                       max_iteration=tol.icp_max_iterations))
        # open3d's point-to-plane step is undamped: on a nearly flat or wrong match it can jump
        # away in one iteration; then the level is dropped and the damped last level goes on
        diverged = result.fitness < 0.5 * before.fitness
        if not diverged:
            transform = np.asarray(result.transformation).copy()
        # open3d's inlier RMSE is point-to-point to the nearest CAD sample (it includes the
        # sample spacing); the last level reports distances to the surface itself
        levels.append({"level": f"open3d voxel {voxel:.3g} mm", "voxel_mm": voxel, "max_corr_mm": corr,
                       "points": len(source.points), "fitness": float(result.fitness),
                       "inlier_rmse_mm": float(result.inlier_rmse), "diverged": bool(diverged),
                       "seconds": round(time.perf_counter() - t0, 4)})
    return transform, levels


def _rotation(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector omega (Rodrigues)."""
    angle = float(np.linalg.norm(omega))
    if angle < 1e-300:
        return np.eye(3)
    k = omega / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def evenly(points: np.ndarray, n: int) -> np.ndarray:
    """At most n rows of points, evenly spaced in their (spatially sorted) order."""
    if points.shape[0] <= n:
        return points
    return points[np.linspace(0, points.shape[0] - 1, n).astype(np.int64)]


def refine_exact(points: np.ndarray, cad: CadModel, init: np.ndarray, *,
                 tol: ScanTolerances = TOL) -> tuple[np.ndarray, dict]:
    """The last ICP level: damped least squares on point-to-surface distances.

    Each iteration finds every point's foot f_i on the fine tessellation (`closest_points`
    with exact=False: within its chordal error, ~1e-3 mm, of the surface) and solves the
    linearised problem min sum w_i (r_i + (x_i - c) x g_i . omega + g_i . tau)^2 with
    r_i = g_i . (x_i - f_i) and Tukey weights w_i of parameter `tol.exact_corr_voxels` voxels.
    g_i is the unit normal at an interior foot (point-to-plane) and the unit vector from the
    foot at a foot on the boundary of an open surface: a scan point past the CAD's edge is
    pulled back by its whole distance. Without that term a nearly symmetric open sheet (the
    hood is close to a surface of revolution) slides along its soft direction whenever the
    build deviation pushes it. Levenberg-Marquardt, because which points lie past the edge
    changes with the pose and plain Gauss-Newton then oscillates. Uses at most
    `tol.exact_points` scan points (evenly spaced in their sorted order).
    """
    t0 = time.perf_counter()
    pts = evenly(points, tol.exact_points)
    k = tol.exact_corr_voxels * cad.voxel_mm

    tree = cad.tree()
    reach = k + 3 * cad.target_spacing_mm

    def linearise(transform: np.ndarray):
        """(Tukey cost, normal matrix (6, 6), gradient (6,), centre, weight sum) at a transform."""
        x = apply_transform(transform, pts)
        # points farther than the Tukey parameter weigh nothing: a k-d tree sorts them out
        # quickly, where a closest-point query far from the mesh is slow
        nn, _ = tree.query(x, k=1, distance_upper_bound=reach)
        near = np.isfinite(nn)
        far_cost = k * k / 6 * float((~near).sum())
        x = x[near]
        if x.shape[0] < 6:
            return far_cost, np.zeros((6, 6)), np.zeros(6), np.zeros(3), 0.0
        close = closest_points(x, cad, exact=False, tol=tol)
        diff = x - close.feet
        dist = np.linalg.norm(diff, axis=1)
        edge = close.on_boundary & (dist > 1e-9)
        g = np.where(edge[:, None], diff / np.where(edge, dist, 1.0)[:, None], close.normals)
        r = np.einsum("ij,ij->i", g, diff)
        t = np.minimum((r / k) ** 2, 1.0)
        cost = float((k * k / 6 * (1 - (1 - t) ** 3)).sum()) + far_cost
        w = (1 - t) ** 2                                                # Tukey weights
        c = (x * w[:, None]).sum(axis=0) / max(w.sum(), 1e-300)
        jac = np.hstack([np.cross(x - c, g), g])                       # (m, 6)
        return cost, (jac * w[:, None]).T @ jac, (jac * w[:, None]).T @ r, c, float(w.sum())

    transform = np.asarray(init, dtype=np.float64).copy()
    cost, a, b, c, wsum = linearise(transform)
    lam, iterations, accepted = 1e-4, 0, 0
    # Levenberg-Marquardt: which points lie past the edge changes with the pose, so plain
    # Gauss-Newton can oscillate; a step that raises the robust cost is retried shorter
    while iterations < tol.exact_iterations and wsum >= 6:
        iterations += 1
        try:
            delta = -np.linalg.solve(a + lam * np.diag(np.diag(a)) + 1e-15 * np.trace(a) * np.eye(6), b)
        except np.linalg.LinAlgError:
            break
        rot = _rotation(delta[:3])
        step = np.eye(4)
        step[:3, :3] = rot
        step[:3, 3] = c - rot @ c + delta[3:]
        trial = step @ transform
        small = (np.linalg.norm(delta[:3]) < tol.exact_rotation_tol
                 and np.linalg.norm(delta[3:]) < tol.exact_translation_tol_mm)
        if small:
            break
        t_cost, t_a, t_b, t_c, t_w = linearise(trial)
        if t_cost <= cost:
            transform, cost, a, b, c, wsum = trial, t_cost, t_a, t_b, t_c, t_w
            lam = max(lam / 4, 1e-9)
            accepted += 1
        else:
            lam *= 8
            if lam > 1e8:
                break
    level = {"level": "point to surface, Levenberg-Marquardt", "voxel_mm": None, "max_corr_mm": k, "points": int(pts.shape[0]),
             "iterations": iterations, "accepted_steps": accepted, "seconds": round(time.perf_counter() - t0, 4)}
    return transform, level


def localise(points: np.ndarray, cad: CadModel, *, init: np.ndarray | None = None, seed: int = 0,
             tol: ScanTolerances = TOL) -> Registration:
    """Pose of the scan (kept points (n, 3), mm) in the CAD frame: global registration
    (skipped when `init`, a 4x4 scan -> CAD transform near the truth, is given), then
    coarse-to-fine ICP (open3d levels, then the exact-surface level)."""
    glob = None
    if init is None:
        glob = global_registration(points, cad, seed=seed, tol=tol)
        starts = [glob.transform, *glob.alternatives]
    else:
        starts = [np.asarray(init, dtype=np.float64)]
    t0 = time.perf_counter()
    best = None
    for tried, start in enumerate(starts, 1):
        transform, levels = refine_icp(points, cad, start, tol=tol)
        transform, exact = refine_exact(points, cad, transform, tol=tol)
        levels.append(exact)
        # the figures of the ICP step: exact distances of the points the exact level used
        close = closest_points(apply_transform(transform, evenly(points, tol.exact_points)), cad, tol=tol)
        fit, rmse = inlier_stats(close.signed_mm, tol.fitness_corr_voxels * cad.voxel_mm)
        exact.update(fitness=fit, inlier_rmse_mm=rmse)
        if best is None or (fit, -rmse) > (best[0], -best[1]):
            best = (fit, rmse, transform, levels)
        # a poor fit from the best global candidate: the next distinct candidates get a try
        if best[0] >= tol.retry_below_fitness:
            break
    fit, rmse, transform, levels = best
    icp = StepResult(transform=transform, fitness=fit, inlier_rmse_mm=rmse,
                     max_corr_mm=tol.fitness_corr_voxels * cad.voxel_mm, seconds=time.perf_counter() - t0,
                     details={"method": "point_to_plane_tukey", "starts_tried": tried})
    return Registration(global_step=glob, icp=icp, levels=levels)


def inlier_stats(signed_mm: np.ndarray, max_corr_mm: float) -> tuple[float, float]:
    """(fitness: share of |d| <= max_corr, inlier RMSE in mm of those d)."""
    inl = np.abs(signed_mm) <= max_corr_mm
    if not inl.any():
        return 0.0, 0.0
    return float(inl.mean()), float(np.sqrt(np.mean(signed_mm[inl] ** 2)))


# ---------------------------------------------------------------- distances

@dataclass(frozen=True)
class Closest:
    """Per point (n,): signed distance to the exact CAD surface (mm), foot (n, 3), unit normal
    there (n, 3), foot parameters (n, 2), and whether the exact projection was used."""
    signed_mm: np.ndarray
    feet: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    refined: np.ndarray
    on_boundary: np.ndarray        # the foot lies on the boundary curve of an open surface


def project_to_surface(surface: Surface, points: np.ndarray, uv0: np.ndarray, *,
                       iterations: int = TOL.newton_iterations,
                       tolerance_mm: float = TOL.newton_tolerance_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton projection of points (n, 3) onto r(u, v) from (u, v) guesses (n, 2).

    Minimises |r(u, v) - p|^2; a parameter that would leave a non-periodic domain is held on
    its bound and the step solved for the other one (the foot then lies on the boundary curve).
    Returns (uv (n, 2), foot (n, 3), unit normal (n, 3), converged (n,) bool); the foot and
    normal come from the last evaluation, within `tolerance_mm` of the converged point.
    """
    d = surface.domain
    uv = uv0.astype(np.float64).copy()
    foot = np.empty_like(points)
    normal = np.full_like(points, np.nan)
    done = np.zeros(points.shape[0], bool)
    active = np.arange(points.shape[0])
    for _ in range(iterations + 1):
        if active.size == 0:
            break
        u, v = uv[active, 0], uv[active, 1]
        der = surface.evaluate(u, v, order=1)
        e = der.r - points[active]
        a11 = np.einsum("ij,ij->i", der.r_u, der.r_u)
        a12 = np.einsum("ij,ij->i", der.r_u, der.r_v)
        a22 = np.einsum("ij,ij->i", der.r_v, der.r_v)
        b1 = np.einsum("ij,ij->i", der.r_u, e)
        b2 = np.einsum("ij,ij->i", der.r_v, e)
        damp = 1e-12 * (a11 + a22) + 1e-300
        det = (a11 + damp) * (a22 + damp) - a12 * a12
        du = -((a22 + damp) * b1 - a12 * b2) / det
        dv = -((a11 + damp) * b2 - a12 * b1) / det
        # bounds: hold a parameter on its bound when the step pushes outwards
        hold_u = np.zeros(u.shape, bool)
        if not surface.periodic[0]:
            hold_u = ((u <= d.u0) & (du < 0)) | ((u >= d.u1) & (du > 0))
            du = np.where(hold_u, 0.0, du)
            dv = np.where(hold_u, -b2 / (a22 + damp), dv)
        if not surface.periodic[1]:
            hold_v = ((v <= d.v0) & (dv < 0)) | ((v >= d.v1) & (dv > 0))
            dv = np.where(hold_v, 0.0, dv)
            du = np.where(hold_v & ~hold_u, -b1 / (a11 + damp), np.where(hold_v, 0.0, du))
        # keep each step within a tenth of the domain: a guess from the tessellation is close
        du = np.clip(du, -0.1 * d.width, 0.1 * d.width)
        dv = np.clip(dv, -0.1 * d.height, 0.1 * d.height)
        nu = u + du if surface.periodic[0] else np.clip(u + du, d.u0, d.u1)
        nv = v + dv if surface.periodic[1] else np.clip(v + dv, d.v0, d.v1)
        step = np.linalg.norm(der.r_u * (nu - u)[:, None] + der.r_v * (nv - v)[:, None], axis=1)
        conv = step < tolerance_mm
        foot[active] = der.r
        normal[active] = unit_normals(der)
        done[active[conv]] = True
        uv[active, 0], uv[active, 1] = np.where(conv, u, nu), np.where(conv, v, nv)
        active = active[~conv]
    if active.size:  # not converged in time: the foot at the last (u, v)
        der = surface.evaluate(uv[active, 0], uv[active, 1], order=1)
        foot[active] = der.r
        normal[active] = unit_normals(der)
    uv[:, 0], uv[:, 1] = surface.wrap(uv[:, 0], uv[:, 1])
    return uv, foot, normal, done


def closest_points(points: np.ndarray, cad: CadModel, *, exact: bool = True,
                   tol: ScanTolerances = TOL, progress=None) -> Closest:
    """Closest points on the exact CAD surface of points (n, 3) in the CAD frame (mm).

    The closest point on the tessellation (RaycastingScene) gives a foot's (u, v) from the
    barycentric coordinates of the hit; Gauss-Newton moves it onto the exact surface. The
    exact foot is kept unless its projection did not converge or came out farther than the
    tessellation's hit by more than the tessellation's chordal error (e.g. at a pole of the
    parameterisation); there the tessellation's hit and triangle normal stand. With
    `exact=False` the tessellation's hits are the feet (registration iterations: the mesh is
    within its chordal error, about 1e-3 mm, of the surface). Chunked by `tol.chunk` points;
    `progress` wraps the chunk iterator (a console bar).
    """
    o3d = _o3d()
    scene = cad.scene()
    tess = cad.tessellation
    n = points.shape[0]
    signed = np.empty(n)
    feet = np.empty((n, 3))
    normals = np.empty((n, 3))
    uv_out = np.empty((n, 2))
    refined = np.empty(n, bool)
    boundary = np.zeros(n, bool)
    dom = cad.surface.domain
    slack = cad.diag_mm * tol.tessellation_fraction * 0.05 + 1e-6
    starts = range(0, n, tol.chunk)
    for k in (progress(starts) if progress else starts):
        p = points[k:k + tol.chunk]
        ans = scene.compute_closest_points(o3d.core.Tensor(p.astype(np.float32)))
        tri = ans["primitive_ids"].numpy().astype(np.int64)
        bary = ans["primitive_uvs"].numpy().astype(np.float64)
        hit = ans["points"].numpy().astype(np.float64)
        tri_n = ans["primitive_normals"].numpy().astype(np.float64)
        del ans
        tri_n /= np.linalg.norm(tri_n, axis=1, keepdims=True) + 1e-300
        w = np.stack([1 - bary[:, 0] - bary[:, 1], bary[:, 0], bary[:, 1]], axis=1)
        uv0 = np.einsum("mk,mkj->mj", w, tess.uv[tess.triangles[tri]])
        if exact:
            uv, foot, normal, conv = project_to_surface(cad.surface, p, uv0)
            d_exact = np.linalg.norm(p - foot, axis=1)
            d_mesh = np.linalg.norm(p - hit, axis=1)
            good = conv & np.isfinite(normal).all(axis=1) & (d_exact <= d_mesh + slack)
        else:
            uv, foot, normal, good = uv0, hit, tri_n, np.zeros(p.shape[0], bool)
        foot = np.where(good[:, None], foot, hit)
        normal = np.where(good[:, None], normal, tri_n)
        diff = p - foot
        dist = np.linalg.norm(diff, axis=1)
        sign = np.sign(np.einsum("ij,ij->i", diff, normal))
        sl = slice(k, k + tol.chunk)
        signed[sl] = dist * np.where(sign == 0, 1.0, sign)
        feet[sl], normals[sl] = foot, normal
        uv_out[sl] = np.where(good[:, None], uv, uv0)
        refined[sl] = good
        eps_u, eps_v = 1e-9 * dom.width, 1e-9 * dom.height
        if not cad.surface.periodic[0]:
            boundary[sl] |= (uv_out[sl, 0] <= dom.u0 + eps_u) | (uv_out[sl, 0] >= dom.u1 - eps_u)
        if not cad.surface.periodic[1]:
            boundary[sl] |= (uv_out[sl, 1] <= dom.v0 + eps_v) | (uv_out[sl, 1] >= dom.v1 - eps_v)
    return Closest(signed_mm=signed, feet=feet, normals=normals, uv=uv_out, refined=refined,
                   on_boundary=boundary)


def e_d(signed_mm: np.ndarray, diag_mm: float) -> dict:
    """E_D of table 1: max and mean |d|, and the 95th percentile, in % of the diagonal and mm."""
    a = np.abs(signed_mm)
    if a.size == 0:
        raise GeometryError("no scan points left to measure")
    mx, ave, p95 = float(a.max()), float(a.mean()), float(np.percentile(a, 95))
    return {"e_d_max_pct": 100 * mx / diag_mm, "e_d_ave_pct": 100 * ave / diag_mm,
            "e_d_p95_pct": 100 * p95 / diag_mm, "e_d_max_mm": mx, "e_d_ave_mm": ave,
            "e_d_p95_mm": p95, "signed_mean_mm": float(signed_mm.mean()),
            "signed_min_mm": float(signed_mm.min()), "signed_max_mm": float(signed_mm.max())}


def stray_points(points: np.ndarray, signed_mm: np.ndarray, voxel_mm: float, *,
                 tol: ScanTolerances = TOL) -> tuple[np.ndarray, float]:
    """(mask (n,) of stray points, threshold in mm): points among the largest |d| whose |d|
    differs from the median |d| of their `tol.stray_neighbors` neighbours by more than the
    threshold. A real deviation of the built object is smooth, so its neighbours share it; an
    outlier close to the surface does not. |d| rather than d: past the edge of an open surface
    the sign of d flips with the noise (the offset is tangent there) while |d| stays smooth,
    and E_D only sees |d|. The threshold is `tol.stray_sigmas` robust standard deviations of
    that difference over an even subsample (the scanner noise), and at least
    `tol.stray_min_voxels` voxels."""
    from scipy.spatial import cKDTree
    n = points.shape[0]
    mask = np.zeros(n, bool)
    k = tol.stray_neighbors
    if n <= 4 * k:
        return mask, math.inf
    a = np.abs(signed_mm)
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    sub = np.unique(np.linspace(0, n - 1, min(n, 20_000)).astype(np.int64))
    _, nb = tree.query(points[sub], k=k + 1, workers=-1)
    resid = a[sub] - np.median(a[nb[:, 1:]], axis=1)
    sigma = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
    threshold = max(tol.stray_sigmas * sigma, tol.stray_min_voxels * voxel_mm)
    cand = np.flatnonzero(a >= np.percentile(a, tol.stray_candidates_quantile))
    for start in range(0, cand.size, tol.chunk):
        c = cand[start:start + tol.chunk]
        _, nb = tree.query(points[c], k=k + 1, workers=-1)
        mask[c] = a[c] - np.median(a[nb[:, 1:]], axis=1) > threshold
    return mask, threshold


def coverage(points_cad: np.ndarray, cad: CadModel) -> float:
    """Share of the CAD surface (its dense sample) within one voxel of a scan point, in %."""
    from scipy.spatial import cKDTree
    o3d = _o3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_cad))
    down = np.asarray(cloud.voxel_down_sample(cad.voxel_mm / 2).points)
    dist, _ = cKDTree(down).query(cad.target_points, k=1, distance_upper_bound=cad.voxel_mm, workers=-1)
    return float(100 * np.isfinite(dist).mean())


# ---------------------------------------------------------------- pose errors (tests, bench, samples)

def pose_error(found: np.ndarray, truth: np.ndarray, symmetries: list[np.ndarray] | None = None,
               ) -> tuple[float, float]:
    """(rotation error in degrees, translation error in mm) of a found scan -> CAD transform
    against the truth, the smallest over the CAD's rigid symmetries S (S @ truth also right)."""
    best = (math.inf, math.inf)
    for sym in symmetries or [np.eye(4)]:
        ref = sym @ truth
        delta = found @ np.linalg.inv(ref)
        cos = np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1.0, 1.0)
        err = (math.degrees(math.acos(cos)), float(np.linalg.norm(delta[:3, 3])))
        best = min(best, err)
    return best


def half_turns(axes: str = "xyz") -> list[np.ndarray]:
    """The identity and the half turns about the named coordinate axes (4x4 each)."""
    flips = {"x": (1, -1, -1), "y": (-1, 1, -1), "z": (-1, -1, 1)}
    out = [np.eye(4)]
    for axis in axes:
        m = np.eye(4)
        m[:3, :3] = np.diag(flips[axis])
        out.append(m)
    return out


def symmetries_of(surface: Surface) -> list[np.ndarray]:
    """Rigid motions S (4x4) that map the CAD surface onto itself, so S @ T is as right as T.

    Ellipsoid: the half turns about its axes. Hyperbolic paraboloid z = x y / c over a square:
    the same (a half turn about x maps (x, y, z) to (x, -y, -z)). Bounded by lines of curvature
    |a| <= a_half, |b| <= b_half instead: the half turn about z maps (a, b) to (-a, -b); those
    about x and y swap a and b, so they count only when a_half = b_half. Ring Dupin cyclide: the
    half turn about x (it is symmetric in y -> -y and z -> -z). Anything else: the identity only
    (the hood's mirror symmetry is no rigid motion).
    """
    from .geometry.analytic import (DupinCyclide, Ellipsoid, HyperbolicParaboloid,
                                    PrincipalHyperbolicParaboloid)
    if isinstance(surface, (Ellipsoid, HyperbolicParaboloid)):
        return half_turns("xyz")
    if isinstance(surface, PrincipalHyperbolicParaboloid):
        return half_turns("zxy" if surface.a_half == surface.b_half else "z")
    if isinstance(surface, DupinCyclide):
        return half_turns("x")
    return [np.eye(4)]

