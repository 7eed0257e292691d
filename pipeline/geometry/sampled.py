"""Sampled inputs: point grids and open triangle meshes turned into a grid Q of points (mm).

A grid Q has shape (rows, cols, 3): row i runs along v, column j along u, so Q[i, j] is the
point at (u_j, v_i) with u_j = j / (cols - 1), v_i = i / (rows - 1), the same layout as
`Surface.sample` ((n_v, n_u, 3)). The fairing stage (paper section 3.2, eq. 1) fits a B-spline
to Q at exactly these evenly spaced parameters.

Files
-----
- `.npy`: one float array (rows, cols, 3).
- `.csv` / `.txt`: one point per line, "x, y, z" (commas and/or blanks), row by row (all the
  points of row 0 first, u increasing). Lines starting with "#" are comments; a comment
  "# shape: rows cols" gives the grid shape, otherwise the caller passes `shape`. A first
  line of column names such as "x,y,z" is skipped.
- meshes: any format trimesh reads (.ply, .obj, .stl, .off, ...). The mesh must be an open
  disk: one connected piece, exactly one boundary loop, Euler characteristic 1.

Coordinates are multiplied by `scale` (file units -> mm).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from ..errors import GeometryError, InputFileError
from .bspline import _display

_SHAPE_COMMENT = re.compile(r"^#\s*shape\s*[:=]\s*(\d+)\s*[ ,x]\s*(\d+)\s*$", re.IGNORECASE)
_SPLIT = re.compile(r"[,\s;]+")


def _check_scale(shown: str, scale: float) -> None:
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise InputFileError(f"{shown}: scale must be a finite number > 0, got {scale!r}")


def _check_grid(shown: str, grid: np.ndarray, what: str) -> np.ndarray:
    if grid.ndim != 3 or grid.shape[2] != 3:
        raise InputFileError(f"{shown}: {what}: expected an array of shape (rows, cols, 3), got {grid.shape}")
    if grid.shape[0] < 2 or grid.shape[1] < 2:
        raise InputFileError(f"{shown}: {what}: a grid needs at least 2 x 2 points, got "
                             f"{grid.shape[0]} x {grid.shape[1]}")
    bad = np.argwhere(~np.isfinite(grid))
    if bad.size:
        i, j, c = bad[0]
        raise InputFileError(f"{shown}: {what}: point [{i}, {j}] has a non-finite coordinate "
                             f"({grid[i, j, c]})")
    return grid


# ---------------------------------------------------------------- point grids

def load_grid(path: str | Path, shape: tuple[int, int] | None = None, scale: float = 1.0) -> np.ndarray:
    """Read a point grid Q (rows, cols, 3) in mm from .npy, .csv or .txt (see module docstring).

    `shape` (rows, cols) is needed for CSV/TXT files without a "# shape: r c" comment; when
    both are present they must agree. Raises InputFileError naming the file and the problem.
    """
    path = Path(path)
    shown = _display(path)
    _check_scale(shown, scale)
    if not path.is_file():
        raise InputFileError(f"{shown}: cannot read: no such file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            grid = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputFileError(f"{shown}: not a readable .npy array: {exc}") from None
        if not np.issubdtype(grid.dtype, np.number):
            raise InputFileError(f"{shown}: expected a numeric array, got dtype {grid.dtype}")
        grid = np.asarray(grid, dtype=float)
        if shape is not None and grid.ndim == 3 and tuple(grid.shape[:2]) != tuple(shape):
            raise InputFileError(f"{shown}: shape: the array is {grid.shape[0]} x {grid.shape[1]}, "
                                 f"but shape {list(shape)} was given")
        return _check_grid(shown, grid, "array") * scale
    if suffix in (".csv", ".txt", ".xyz"):
        return _load_text_grid(path, shown, shape) * scale
    raise InputFileError(f"{shown}: unsupported grid format '{path.suffix}'; expected .npy, .csv or .txt")


def _load_text_grid(path: Path, shown: str, shape) -> np.ndarray:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{shown}: cannot read: {exc}") from None
    header_shape = None
    points: list[tuple[float, float, float]] = []
    first_data = True
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            match = _SHAPE_COMMENT.match(line)
            if match:
                header_shape = (int(match.group(1)), int(match.group(2)))
            continue
        fields = [f for f in _SPLIT.split(line) if f]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if first_data and all(re.fullmatch(r"[A-Za-z_]\w*", f) for f in fields):
                first_data = False  # a header of column names
                continue
            raise InputFileError(f"{shown}: line {lineno}: expected three numbers x, y, z, "
                                 f"got {line[:60]!r}") from None
        first_data = False
        if len(values) != 3:
            raise InputFileError(f"{shown}: line {lineno}: expected three numbers x, y, z, "
                                 f"got {len(values)}")
        if not all(math.isfinite(x) for x in values):
            raise InputFileError(f"{shown}: line {lineno}: coordinates must be finite, got {line[:60]!r}")
        points.append((values[0], values[1], values[2]))
    if shape is not None and header_shape is not None and tuple(shape) != header_shape:
        raise InputFileError(f"{shown}: shape: the file says {header_shape[0]} x {header_shape[1]} "
                             f"('# shape:' comment), but shape {list(shape)} was given")
    shape = tuple(shape) if shape is not None else header_shape
    if shape is None:
        raise InputFileError(f"{shown}: shape: unknown grid shape; add a comment '# shape: rows cols' "
                             f"or give shape: [rows, cols] in the config ({len(points)} points read)")
    rows, cols = (int(s) for s in shape)
    if rows * cols != len(points):
        raise InputFileError(f"{shown}: shape: {rows} x {cols} needs {rows * cols} points, "
                             f"the file has {len(points)}")
    return _check_grid(shown, np.array(points, dtype=float).reshape(rows, cols, 3), "points")


# ---------------------------------------------------------------- meshes

def mesh_to_grid(path: str | Path, samples: tuple[int, int] = (60, 60), scale: float = 1.0) -> np.ndarray:
    """Resample an open disk-like triangle mesh to a grid Q (n_v, n_u, 3) in mm, samples = (n_u, n_v).

    The mesh is mapped onto the unit square by Floater's mean-value (convex-combination)
    map, which is one-to-one for a convex boundary: the boundary loop is split into four
    sides at its four most corner-like vertices and laid out on the square's sides by arc
    length; interior vertices solve one sparse linear system. Grid points at evenly spaced
    (u, v) are then interpolated barycentrically in the triangle that holds them.
    u runs from the first corner (the one with the smallest x + y + z) to the next one in the
    mesh's winding order, so r_u x r_v points to the side the face normals point to.
    """
    path = Path(path)
    shown = _display(path)
    _check_scale(shown, scale)
    n_u, n_v = (int(s) for s in samples)
    if n_u < 2 or n_v < 2:
        raise InputFileError(f"{shown}: samples must be at least 2 x 2, got {list(samples)}")
    vertices, faces = _read_mesh(path, shown)
    faces = _orient_faces(shown, faces)
    boundary = _boundary_loop(shown, vertices, faces)
    try:
        corners = _corner_indices(vertices[boundary])
    except GeometryError as exc:
        raise InputFileError(f"{shown}: {exc}") from None
    uv_boundary = _square_boundary(vertices[boundary], corners)
    uv = _mean_value_map(vertices, faces, boundary, uv_boundary)
    grid = _resample(vertices, faces, uv, n_u, n_v, shown)
    return grid * scale


def _read_mesh(path: Path, shown: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh  # soft import: only mesh inputs need it
    if not path.is_file():
        raise InputFileError(f"{shown}: cannot read: no such file")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        raise InputFileError(f"{shown}: cannot read as a triangle mesh: {exc}") from None
    faces = np.asarray(getattr(mesh, "faces", np.empty((0, 3))), dtype=np.int64)
    vertices = np.asarray(getattr(mesh, "vertices", np.empty((0, 3))), dtype=float)
    if faces.size == 0:
        raise InputFileError(f"{shown}: the file holds no triangles")
    if not np.all(np.isfinite(vertices)):
        raise InputFileError(f"{shown}: vertices with non-finite coordinates")
    # drop degenerate triangles (repeated vertex), which carry no area and break the map
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[keep]
    used = np.unique(faces)
    remap = -np.ones(len(vertices), dtype=np.int64)
    remap[used] = np.arange(used.size)
    return vertices[used], remap[faces]


def _edges(faces: np.ndarray):
    """Directed edges (3f, 2) (face k's edges at rows k, f + k, 2f + k), the unique undirected
    edges, the index of each directed edge's undirected edge, and how many faces share each."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    keys, inverse, counts = np.unique(np.sort(directed, axis=1), axis=0, return_inverse=True,
                                      return_counts=True)
    return directed, keys, inverse.ravel(), counts


def _orient_faces(shown: str, faces: np.ndarray) -> np.ndarray:
    """Faces with a consistent winding (each inner edge traversed once each way), flipping as
    few as possible; some files mix windings. Raises InputFileError for a non-manifold or
    non-orientable mesh."""
    n_faces = len(faces)
    directed, keys, inverse, counts = _edges(faces)
    if counts.max() > 2:
        raise InputFileError(f"{shown}: not a manifold surface: {int((counts > 2).sum())} edges are "
                             f"shared by more than two triangles")
    face_of = np.tile(np.arange(n_faces), 3)
    order = np.argsort(inverse, kind="stable")
    shared = counts[inverse[order]] == 2
    pairs = order[shared].reshape(-1, 2)  # the two directed copies of every inner edge
    fa, fb = face_of[pairs[:, 0]], face_of[pairs[:, 1]]
    same = np.all(directed[pairs[:, 0]] == directed[pairs[:, 1]], axis=1)  # needs a relative flip
    if not same.any():
        return faces
    graph = sp.coo_matrix((np.ones(len(fa)), (fa, fb)), shape=(n_faces, n_faces)).tocsr()
    key = np.concatenate([fa * n_faces + fb, fb * n_faces + fa])
    parity_of = dict(zip(key.tolist(), np.concatenate([same, same]).tolist()))
    flip = np.zeros(n_faces, bool)
    seen = np.zeros(n_faces, bool)
    for root in range(n_faces):
        if seen[root]:
            continue
        visit, pred = csgraph.breadth_first_order(graph, root, directed=False, return_predecessors=True)
        seen[visit] = True
        for face in visit[1:].tolist():
            parent = int(pred[face])
            flip[face] = flip[parent] ^ parity_of[parent * n_faces + face]
    if np.any(flip[fa] ^ flip[fb] != same):
        raise InputFileError(f"{shown}: the surface is not orientable (a Moebius-like band); "
                             f"expected an open disk-like patch")
    if flip.sum() > n_faces / 2:
        flip = ~flip  # keep the winding most of the file's faces have
    out = faces.copy()
    out[flip] = out[flip][:, ::-1]
    return out


def _boundary_loop(shown: str, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Vertex indices of the single boundary loop, in the faces' winding order (faces must be
    consistently oriented, see `_orient_faces`)."""
    directed, keys, inverse, counts = _edges(faces)
    n_components = _components(len(vertices), keys)
    euler = len(vertices) - len(keys) + len(faces)
    on_boundary = counts[inverse] == 1
    boundary = directed[on_boundary]
    if boundary.size == 0:
        raise InputFileError(f"{shown}: the mesh is closed (no boundary edges, Euler characteristic "
                             f"{euler}); expected an open disk-like patch with one boundary loop")
    nxt = {}
    for a, b in boundary:
        if a in nxt:
            raise InputFileError(f"{shown}: not a disk: boundary vertex {a} is shared by two boundary "
                                 f"loops (a pinch point)")
        nxt[a] = b
    loops = []
    seen: set[int] = set()
    for start in nxt:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = nxt[start]
        while cur != start:
            if cur in seen or cur not in nxt:
                raise InputFileError(f"{shown}: not a disk: the boundary edges do not form simple loops")
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        loops.append(loop)
    if n_components != 1 or len(loops) != 1 or euler != 1:
        raise InputFileError(f"{shown}: not a disk-like patch: {n_components} connected piece(s), "
                             f"{len(loops)} boundary loop(s), Euler characteristic {euler}; expected 1, 1 "
                             f"and 1 (one open sheet without holes or handles)")
    return np.asarray(loops[0], dtype=np.int64)


def _components(n: int, edges: np.ndarray) -> int:
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    count, _ = csgraph.connected_components(graph, directed=False)
    return int(count)


def _corner_indices(loop_xyz: np.ndarray) -> np.ndarray:
    """Positions in the loop of the four most corner-like vertices, in loop order.

    Corner-likeness is the turning angle between the chords to the boundary points an arc
    length h = perimeter / 80 before and after (robust to small zigzags of the polyline);
    corners are picked greedily, each at least 2.5 h from the others (so a corner is not
    picked twice, while sides down to 1/32 of the perimeter keep both their corners).
    """
    n = len(loop_xyz)
    if n < 4:
        raise GeometryError(f"the boundary has only {n} vertices; need at least 4 for the four sides")
    seg = np.linalg.norm(np.roll(loop_xyz, -1, axis=0) - loop_xyz, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])  # s[k] arc length at vertex k, s[n] = perimeter
    perimeter = s[-1]
    closed = np.vstack([loop_xyz, loop_xyz[:1]])

    def at(arc: np.ndarray) -> np.ndarray:
        arc = np.mod(arc, perimeter)
        return np.stack([np.interp(arc, s, closed[:, c]) for c in range(3)], axis=1)

    h = perimeter / 80
    a = at(s[:-1] - h) - loop_xyz
    b = at(s[:-1] + h) - loop_xyz
    norms = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    cos = np.einsum("ij,ij->i", a, b) / np.maximum(norms, 1e-300)
    turning = np.pi - np.arccos(np.clip(cos, -1, 1))
    chosen: list[int] = []
    order = np.argsort(-turning, kind="stable")
    for k in order:
        d = np.abs(s[k] - s[chosen])  # empty for the first pick
        if np.all(np.minimum(d, perimeter - d) >= 2.5 * h):
            chosen.append(int(k))
        if len(chosen) == 4:
            break
    if len(chosen) < 4:
        raise GeometryError("could not find four separated corners on the boundary")
    chosen.sort()
    # start at the corner with the smallest x + y + z, keeping the loop order
    first = int(np.argmin(loop_xyz[chosen].sum(axis=1)))
    return np.asarray(chosen[first:] + chosen[:first])


def _square_boundary(loop_xyz: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(n, 2) unit-square positions of the loop vertices: side k runs from corner k to k+1
    by arc length, the sides going (0,0) -> (1,0) -> (1,1) -> (0,1) -> (0,0)."""
    n = len(loop_xyz)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    uv = np.empty((n, 2))
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        idx = np.arange(a, b + (n if b <= a else 0) + 1) % n
        seg = np.linalg.norm(np.diff(loop_xyz[idx], axis=0), axis=1)
        t = np.concatenate([[0.0], np.cumsum(seg)])
        t /= t[-1]
        uv[idx[:-1]] = square[k] + t[:-1, None] * (square[(k + 1) % 4] - square[k])
    return uv


def _mean_value_map(vertices: np.ndarray, faces: np.ndarray, boundary: np.ndarray,
                    uv_boundary: np.ndarray) -> np.ndarray:
    """(n, 2) parameters: boundary fixed, every interior vertex a mean-value convex
    combination of its neighbours (Floater 2003), w_ij = (tan(a/2) + tan(b/2)) / |v_i - v_j|."""
    n = len(vertices)
    rows, cols, vals = [], [], []
    for c in range(3):
        i, j, k = faces[:, c], faces[:, (c + 1) % 3], faces[:, (c + 2) % 3]
        eij, eik = vertices[j] - vertices[i], vertices[k] - vertices[i]
        lij, lik = np.linalg.norm(eij, axis=1), np.linalg.norm(eik, axis=1)
        cos = np.clip(np.einsum("ij,ij->i", eij, eik) / np.maximum(lij * lik, 1e-300), -1, 1)
        tan_half = np.tan(np.arccos(cos) / 2)  # angle at vertex i of this triangle
        rows += [i, i]
        cols += [j, k]
        vals += [tan_half / np.maximum(lij, 1e-300), tan_half / np.maximum(lik, 1e-300)]
    w = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    lap = sp.diags(np.asarray(w.sum(axis=1)).ravel()) - w
    is_boundary = np.zeros(n, bool)
    is_boundary[boundary] = True
    interior = np.flatnonzero(~is_boundary)
    uv = np.empty((n, 2))
    uv[boundary] = uv_boundary
    if interior.size:
        lap = lap.tocsr()
        a_ii = lap[interior][:, interior].tocsc()
        rhs = -(lap[interior][:, boundary] @ uv_boundary)
        solve = spla.factorized(a_ii)
        uv[interior, 0] = solve(np.ascontiguousarray(rhs[:, 0]))
        uv[interior, 1] = solve(np.ascontiguousarray(rhs[:, 1]))
    return uv


def _resample(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, n_u: int, n_v: int,
              shown: str) -> np.ndarray:
    """Barycentric interpolation of the vertices at the (n_v, n_u) grid of evenly spaced (u, v).

    Each triangle lists the grid nodes inside its uv bounding box (a few per triangle); the
    node keeps the triangle where its smallest barycentric coordinate is largest, so nodes on
    shared edges and on the square's sides are found too.
    """
    tri = uv[faces]  # (f, 3, 2)
    gu, gv = n_u - 1, n_v - 1
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    eps = 1e-9
    j0 = np.clip(np.ceil(lo[:, 0] * gu - eps), 0, gu).astype(np.int64)
    j1 = np.clip(np.floor(hi[:, 0] * gu + eps), 0, gu).astype(np.int64)
    i0 = np.clip(np.ceil(lo[:, 1] * gv - eps), 0, gv).astype(np.int64)
    i1 = np.clip(np.floor(hi[:, 1] * gv + eps), 0, gv).astype(np.int64)
    nj, ni = np.maximum(j1 - j0 + 1, 0), np.maximum(i1 - i0 + 1, 0)
    count = nj * ni
    face_of = np.repeat(np.arange(len(faces)), count)
    offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    jj = j0[face_of] + offset % np.maximum(nj[face_of], 1)
    ii = i0[face_of] + offset // np.maximum(nj[face_of], 1)
    pu, pv = jj / gu, ii / gv
    a, b, c = tri[face_of, 0], tri[face_of, 1], tri[face_of, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-300
    det = np.where(ok, det, 1.0)
    l1 = ((pu - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (pv - a[:, 1])) / det
    l2 = ((b[:, 0] - a[:, 0]) * (pv - a[:, 1]) - (pu - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    l0 = 1 - l1 - l2
    score = np.where(ok, np.minimum(np.minimum(l0, l1), l2), -np.inf)
    node = ii * n_u + jj
    best = np.full(n_u * n_v, -np.inf)
    np.maximum.at(best, node, score)
    if np.any(best < -1e-6):
        missing = int((best < -1e-6).sum())
        raise GeometryError(f"{shown}: {missing} grid points fall outside the parameterised mesh "
                            f"(the map folded over); the mesh may be badly shaped near its boundary")
    # among candidates pick, per node, the one with the best score
    pick = np.flatnonzero(score >= best[node] - 1e-15)
    pick = pick[np.unique(node[pick], return_index=True)[1]]
    bary = np.stack([l0[pick], l1[pick], l2[pick]], axis=1)
    bary = np.clip(bary, 0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    pts = np.einsum("nk,nkc->nc", bary, vertices[faces[face_of[pick]]])
    grid = np.empty((n_u * n_v, 3))
    grid[node[pick]] = pts
    return grid.reshape(n_v, n_u, 3)
