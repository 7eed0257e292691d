"""The data the patch builder hands to `flatten` and `unfold` (paper section 4).

Units: model space in mm, angles in radians, (u, v) in the surface's own parameters.

Contract the patch builder follows (the unfold stage relies on every point):

- An `Edge` is one curve on the surface between two patch corners, given by dense ordered
  samples `uv` (m, 2), m >= 2, first and last row exactly at the two corners. Across a
  periodic seam the samples must be continuous (unwrapped: u may leave [0, 2 pi)); the
  flatten stage unwraps jumps of a whole period itself, so wrapped input works too.
- An edge shared by two patches is ONE `Edge` object (same `id`) listed in both patches,
  once forward and once `reversed` (the two patches traverse it in opposite directions).
  Edge ids are unique in a model.
- `Patch.edges` runs counter-clockwise seen from the normal side (n = r_u x r_v normalised);
  corner k is the START of edge k in traversal order (= the end of edge k - 1).
- `corner_targets[k]` is the 3D interior angle wanted at corner k: pi/2 where two lines of
  curvature cross, the true 3D angle where a line of curvature meets a boundary curve or two
  boundary curves meet (`flatten.corner_angles` computes it), pi at the split point of a
  two-sided patch (below).
- Two-sided patches (near lemon umbilics, section 4.2): each of the two curves is split at its
  arc-length middle ONCE with `flatten.split_edge`, giving two `Edge`s (new ids, `split_of`
  the parent's id). The two-sided patch then lists four edges with targets
  [corner, pi, corner, pi] and `sides=2`; the neighbour across each split curve lists the same
  two halves (so it gets one more corner, target pi). The halves are shared objects, so both
  patches unfold the very same curves and the quads glue edge to edge.
- `sides` is the topological number of sides as traced (2, 3, 4, ...); `len(edges)` is the
  number of polygon corners after splitting.
- `area_3d_mm2` is the patch's surface area (the reference of E_Area).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .errors import GeometryError
from .geometry.surface import Surface

EdgeKind = Literal["max", "min", "boundary"]
EDGE_KINDS: tuple[str, ...] = ("max", "min", "boundary")


def _frozen_array(a, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(a, dtype=float)  # a private copy
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        raise ValueError(f"{name} must have shape (m, {', '.join(map(str, shape_tail))}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite values")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Edge:
    """One curve of the net between two corners: dense ordered samples on the surface.

    uv: (m, 2) parameters, m >= 2, in order along the curve (read-only copy).
    kind: "max" | "min" (a line of curvature of that family) or "boundary".
    id: unique in the model; the two patches that share the edge hold the same object.
    split_of: for the halves made by `flatten.split_edge`, the id of the parent edge.
    """
    id: int
    uv: np.ndarray
    kind: EdgeKind
    split_of: int | None = None

    def __post_init__(self):
        if self.kind not in EDGE_KINDS:
            raise ValueError(f"Edge kind must be one of {EDGE_KINDS}, got {self.kind!r}")
        uv = _frozen_array(self.uv, (2,), "Edge.uv")
        if uv.shape[0] < 2:
            raise ValueError(f"Edge {self.id} needs at least 2 samples, got {uv.shape[0]}")
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "id", int(self.id))

    def __repr__(self) -> str:
        split = "" if self.split_of is None else f" split_of={self.split_of}"
        return f"<Edge {self.id} {self.kind} m={len(self.uv)}{split}>"


@dataclass(frozen=True, eq=False)
class Patch:
    """A patch of the net: N >= 2 edges counter-clockwise from the normal side.

    edges: ((Edge, reversed), ...); `reversed` True when the patch runs the edge from its last
    sample to its first. corner_targets: (N,) radians, corner k = start of edge k.
    area_3d_mm2: surface area of the patch. sides: sides as traced (2 for a split lemon patch).
    edge_ids (N,) int and edge_reversed (N,) bool are derived (read-only) for vectorised stages.
    """
    id: int
    edges: tuple[tuple[Edge, bool], ...]
    corner_targets: np.ndarray
    area_3d_mm2: float
    sides: int = field(default=-1)

    def __post_init__(self):
        edges = tuple((e, bool(r)) for e, r in self.edges)
        if len(edges) < 2:
            raise ValueError(f"Patch {self.id} needs at least 2 edges, got {len(edges)}")
        for e, _ in edges:
            if not isinstance(e, Edge):
                raise TypeError(f"Patch {self.id}: edges must be (Edge, bool) pairs, got {type(e).__name__}")
        targets = np.array(self.corner_targets, dtype=float).reshape(-1)
        if targets.shape != (len(edges),):
            raise ValueError(f"Patch {self.id}: {len(edges)} edges but corner_targets has shape {targets.shape}")
        if not np.all((targets > 0) & (targets < 2 * math.pi)):
            raise ValueError(f"Patch {self.id}: corner targets must lie in (0, 2 pi) radians, got {targets}")
        targets.setflags(write=False)
        area = float(self.area_3d_mm2)
        if not (math.isfinite(area) and area > 0):
            raise ValueError(f"Patch {self.id}: area_3d_mm2 must be > 0, got {self.area_3d_mm2!r}")
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "corner_targets", targets)
        object.__setattr__(self, "area_3d_mm2", area)
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "sides", len(edges) if self.sides == -1 else int(self.sides))
        ids = np.array([e.id for e, _ in edges], dtype=int)
        rev = np.array([r for _, r in edges], dtype=bool)
        ids.setflags(write=False)
        rev.setflags(write=False)
        object.__setattr__(self, "edge_ids", ids)
        object.__setattr__(self, "edge_reversed", rev)

    @property
    def n(self) -> int:
        """Number of polygon corners (= edges after splitting)."""
        return len(self.edges)

    def __repr__(self) -> str:
        return f"<Patch {self.id} sides={self.sides} corners={self.n}>"


def unique_edges(patches: Iterable[Patch]) -> list[Edge]:
    """Every edge used by `patches`, once, in first-use order.

    Raises GeometryError when two different Edge objects carry the same id with different
    samples (the builder must share one object), or when an edge is used more than twice or
    twice in the same direction (the net would not be a surface).
    """
    seen: dict[int, Edge] = {}
    uses: dict[int, list[bool]] = {}
    for p in patches:
        for e, rev in p.edges:
            old = seen.get(e.id)
            if old is None:
                seen[e.id] = e
            elif old is not e and not (old.uv.shape == e.uv.shape and np.array_equal(old.uv, e.uv)):
                raise GeometryError(f"edge id {e.id} is used with two different curves "
                                    f"(patch {p.id}); share one Edge object")
            uses.setdefault(e.id, []).append(rev)
    for eid, dirs in uses.items():
        if len(dirs) > 2 or (len(dirs) == 2 and dirs[0] == dirs[1]):
            raise GeometryError(f"edge {eid} is used {len(dirs)} times with directions {dirs}: "
                                "an inner edge is used once forward and once reversed")
    return list(seen.values())


# ---------------------------------------------------------------- a reference patch builder

def _gauss_area(surface: Surface, u0, u1, v0, v1, n: int) -> np.ndarray:
    """Areas (P,) of the parameter rectangles [u0, u1] x [v0, v1] (each (P,)) by n x n Gauss."""
    x, w = np.polynomial.legendre.leggauss(n)
    u0, u1, v0, v1 = (np.asarray(t, float)[:, None, None] for t in (u0, u1, v0, v1))
    uu = u0 + (x[None, :, None] + 1) * (u1 - u0) / 2
    vv = v0 + (x[None, None, :] + 1) * (v1 - v0) / 2
    uu, vv = np.broadcast_arrays(uu, vv)
    der = surface.evaluate(uu.ravel(), vv.ravel(), order=1)
    da = np.linalg.norm(np.cross(der.r_u, der.r_v), axis=1).reshape(uu.shape)
    jac = ((u1 - u0) * (v1 - v0) / 4)[:, 0, 0]
    return np.einsum("pij,i,j->p", da, w, w) * jac


def _angle_between(a: np.ndarray, b: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Angle (k,) in [0, 2 pi) turning a to b counter-clockwise about n; a, b, n (k, 3)."""
    ang = np.arctan2(np.einsum("ij,ij->i", np.cross(a, b), n), np.einsum("ij,ij->i", a, b))
    return np.mod(ang, 2 * math.pi)


def iso_grid_patches(surface: Surface, us: Sequence[float], vs: Sequence[float], *,
                     samples: int = 33, kinds: tuple[EdgeKind, EdgeKind] = ("max", "min"),
                     area_nodes: int = 16) -> list[Patch]:
    """Four-sided patches of the iso-parameter grid us x vs (a reference builder).

    Exact principal patches on surfaces whose iso-parameter lines are lines of curvature (ring
    Dupin cyclide, surfaces of revolution, a cylinder); elsewhere the edges are kind
    "boundary" curves in all but name. `us`, `vs` increasing; in a periodic direction the last
    cell wraps to the first value (give values in one period, no duplicate), otherwise the
    values must lie in the domain and the cells run between consecutive values.
    kinds = (kind of the v = const curves, kind of the u = const curves).
    Each edge gets `samples` points; corner targets are the true 3D angles between r_u and
    r_v (pi/2 on an orthogonal net); areas by area_nodes^2-point Gauss quadrature.
    Patch (i, j) spans [u_i, u_(i+1)] x [v_j, v_(j+1)], id j * cells_u + i, edges
    counter-clockwise in (u, v) (= seen from r_u x r_v): bottom, right, top (reversed), left
    (reversed).
    """
    us, vs = np.asarray(us, float), np.asarray(vs, float)
    dom = surface.domain
    pu, pv = surface.periodic
    uk = np.append(us, us[0] + dom.width) if pu else us
    vk = np.append(vs, vs[0] + dom.height) if pv else vs
    if np.any(np.diff(uk) <= 0) or np.any(np.diff(vk) <= 0):
        raise ValueError("us and vs must be increasing (within one period for periodic directions)")
    nu, nv = len(uk) - 1, len(vk) - 1          # cells
    s = np.linspace(0.0, 1.0, samples)
    # horizontal edges (v = vk[j], u from uk[i] to uk[i+1]); rows j = 0..nv (nv+1 rows unless periodic)
    rows_v = nv if pv else nv + 1
    cols_u = nu if pu else nu + 1
    h_edges: dict[tuple[int, int], Edge] = {}
    v_edges: dict[tuple[int, int], Edge] = {}
    for j in range(rows_v):
        for i in range(nu):
            uv = np.column_stack([uk[i] + s * (uk[i + 1] - uk[i]), np.full(samples, vk[j])])
            h_edges[i, j] = Edge(id=j * nu + i, uv=uv, kind=kinds[0])
    base = rows_v * nu
    for i in range(cols_u):
        for j in range(nv):
            uv = np.column_stack([np.full(samples, uk[i]), vk[j] + s * (vk[j + 1] - vk[j])])
            v_edges[i, j] = Edge(id=base + i * nv + j, uv=uv, kind=kinds[1])
    ii, jj = np.meshgrid(np.arange(nu), np.arange(nv), indexing="xy")
    ii, jj = ii.ravel(), jj.ravel()
    # corners (u_i, v_j), (u_i+1, v_j), (u_i+1, v_j+1), (u_i, v_j+1): interior angles from r_u, r_v
    cu = np.stack([uk[ii], uk[ii + 1], uk[ii + 1], uk[ii]], -1).ravel()
    cv = np.stack([vk[jj], vk[jj], vk[jj + 1], vk[jj + 1]], -1).ravel()
    der = surface.evaluate(cu, cv, order=1)
    n = np.cross(der.r_u, der.r_v)
    su = np.tile([1.0, -1.0, -1.0, 1.0], len(ii))[:, None]   # outgoing edge along +-r_u / +-r_v
    sv = np.tile([1.0, 1.0, -1.0, -1.0], len(ii))[:, None]
    even = np.tile([True, False, True, False], len(ii))[:, None]
    out_dir = np.where(even, su * der.r_u, sv * der.r_v)      # corner 0: +r_u, 1: +r_v, 2: -r_u, 3: -r_v
    in_back = np.where(even, sv * der.r_v, su * der.r_u)      # back along the incoming edge
    targets = _angle_between(out_dir, in_back, n).reshape(-1, 4)
    areas = _gauss_area(surface, uk[ii], uk[ii + 1], vk[jj], vk[jj + 1], area_nodes)
    patches = []
    for k, (i, j) in enumerate(zip(ii, jj)):
        jt = (j + 1) % rows_v if pv else j + 1
        ir = (i + 1) % cols_u if pu else i + 1
        top, right = h_edges[i, jt], v_edges[ir, j]
        edges = ((h_edges[i, j], False), (right, False), (top, True), (v_edges[i, j], True))
        # a wrapped edge's samples may sit a whole period away: the same curve on the surface
        patches.append(Patch(id=int(j * nu + i), edges=edges, corner_targets=targets[k],
                             area_3d_mm2=float(areas[k]), sides=4))
    return patches

