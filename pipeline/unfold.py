"""Unfold principal patches into principal quads (paper sections 4.1-4.4, appendix A.1): the stage.

Units: mm in the plane, angles in radians inside, degrees in the reported errors. Polygons are
counter-clockwise (the surface's normal side faces the viewer, +z).

Every patch keeps the chord lengths of its flattened edges; the free shape parameters are the
fan angles theta (eqs. 4-10 and 13-16), chosen to minimise F_ang = sum (omega_i - target_i)^2
with omega_i = Psi_i + delta_i (eq. 3), delta_i the sum of the two delta angles at corner i.
`unfold` groups the patches by their number of edges N, solves each group at once and places
the curved outlines on the polygons:

- 3 edges: the chord triangle (no freedom but its orientation, `triangle_oriented`).
- 4 edges (two-sided patches arrive split into 4, section 4.2): Newton on theta_0, eqs. 4-12
  and appendix A.1 (`pipeline.unfold_quads`).
- N >= 5: N - 3 unknowns, the fan of triangles from V_(N-1), eqs. 13-23, solved by a batched
  Newton (`pipeline.unfold_fans`).
- N >= 4: the vertex labelling and the chord polygons that cross themselves or run clockwise
  (other labellings, signed fans, mirror images, all in one batch; `_solve_labelled`), and the
  triangles and polygons: `pipeline.unfold_attempts`.

Modules: unfold_quads (also `Tolerances`) <- unfold_fans <- unfold_attempts <- unfold, each
importing only those before it; the solvers are re-exported here.

Speed: everything is vectorised over patches (and attempts), so the cost is the number of numpy
calls, not of patches: the solvers count passes, not rows, and the outlines are placed with
complex arithmetic in a few whole-array operations.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import GeometryError
from .flatten import FlatEdges
from .patch_types import Patch
from .unfold_attempts import (
    _polygon,
    _solve_labelled,
    polygon_from_angles,
    triangle_angles,
    triangle_oriented,
)
from .unfold_fans import (
    _CONVERGED,
    _FanNewton,
    _closed_start,
    _cyclic_polygon,
    _fan_chain,
    _fan_through,
    _newton_direction_2x2,
    fan_angles,
    fan_f_ang,
    fan_initial,
    solve_fans,
)
from .unfold_quads import TOL, Tolerances, quad_angles, quad_f_ang, quad_initial, solve_quads

# the stage, its settings and results, and the solvers (re-exported from the modules above;
# the private names are used by the tests)
__all__ = [
    "unfold", "Quad", "Quads", "Tolerances", "TOL",
    "quad_angles", "quad_f_ang", "quad_initial", "solve_quads",
    "fan_angles", "fan_f_ang", "fan_initial", "solve_fans",
    "triangle_angles", "triangle_oriented", "polygon_from_angles",
    "_CONVERGED", "_FanNewton", "_closed_start", "_cyclic_polygon", "_fan_chain", "_fan_through",
    "_newton_direction_2x2",
]


# ---------------------------------------------------------------- output types

@dataclass(frozen=True, eq=False)
class Quad:
    """One unfolded patch.

    corners (N, 2): polygon corners in mm, corner k = start of edge k (patch order).
    outline (K, 2): the curved outline, the flattened edges placed on the polygon sides in patch
        order, each edge without its last point (a closed ring, counter-clockwise).
    edge_starts (N + 1,): edge k owns outline[edge_starts[k]:edge_starts[k+1]] (+ next start).
    omega, target (N,): curved corner angles and their targets, radians.
    angle_error_deg (N,): |omega - target| in degrees.
    area_2d, area_3d: mm^2, curved outline and surface patch.
    iterations: Newton iterations (0 for triangles). converged: False with `reason` otherwise.
    """
    id: int
    sides: int
    corners: np.ndarray
    outline: np.ndarray
    edge_starts: np.ndarray
    omega: np.ndarray
    target: np.ndarray
    angle_error_deg: np.ndarray
    area_2d: float
    area_3d: float
    iterations: int
    converged: bool
    reason: str | None = None


@dataclass(frozen=True, eq=False)
class Quads:
    """All unfolded patches, as flat arrays (P patches, M corners in all, K outline points), and
    the model-wide figures (paper table 2). `quads` / `by_id` give per-patch `Quad` views.

    ids, sides, iterations, converged (P,); area_2d, area_3d (P,) mm^2; reasons (P,) str|None.
    corner_start (P+1,): patch k owns corners[corner_start[k]:corner_start[k+1]] (M, 2), and the
        same rows of omega, target, angle_error_deg (M,).
    outline (K, 2), outline_start (P+1,); edge_start (M,): start of each edge in the outline,
        relative to its patch's outline.
    e_ang_ave_deg, e_ang_max_deg: over every corner of every converged patch.
    e_area_pct: |sum A2d - sum A3d| / sum A3d * 100 (the paper's E_Area);
    e_area_abs_pct: sum |A2d - A3d| / sum A3d * 100 (no cancellation between patches).
    time_ms: the whole `unfold` call; solve_ms: the angle solves and polygons only.
    newton_iterations_ave: over patches with N >= 4.
    failures: ((patch id, reason), ...); those patches are flagged and left out of the figures.
    """
    ids: np.ndarray
    sides: np.ndarray
    corner_start: np.ndarray
    corners: np.ndarray
    omega: np.ndarray
    target: np.ndarray
    angle_error_deg: np.ndarray
    outline: np.ndarray
    outline_start: np.ndarray
    edge_start: np.ndarray
    area_2d: np.ndarray
    area_3d: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    reasons: tuple[str | None, ...]
    e_ang_ave_deg: float
    e_ang_max_deg: float
    e_area_pct: float
    e_area_abs_pct: float
    time_ms: float
    solve_ms: float
    newton_iterations_ave: float
    failures: tuple[tuple[int, str], ...]

    def __len__(self) -> int:
        return len(self.ids)

    def quad(self, k: int) -> Quad:
        """The k-th patch (input order) as a `Quad` (views into the arrays)."""
        a, b = self.corner_start[k], self.corner_start[k + 1]
        o0, o1 = self.outline_start[k], self.outline_start[k + 1]
        return Quad(id=int(self.ids[k]), sides=int(self.sides[k]), corners=self.corners[a:b],
                    outline=self.outline[o0:o1], edge_starts=np.append(self.edge_start[a:b], o1 - o0),
                    omega=self.omega[a:b], target=self.target[a:b], angle_error_deg=self.angle_error_deg[a:b],
                    area_2d=float(self.area_2d[k]), area_3d=float(self.area_3d[k]),
                    iterations=int(self.iterations[k]), converged=bool(self.converged[k]),
                    reason=self.reasons[k])

    @property
    def quads(self) -> tuple[Quad, ...]:
        """Every patch as a `Quad`, in input order (built on first use)."""
        cached = self.__dict__.get("_quads")
        if cached is None:
            cached = tuple(self.quad(k) for k in range(len(self.ids)))
            object.__setattr__(self, "_quads", cached)
        return cached

    def by_id(self, patch_id: int) -> Quad:
        index = self.__dict__.get("_index")
        if index is None:
            index = {int(i): k for k, i in enumerate(self.ids)}
            object.__setattr__(self, "_index", index)
        return self.quad(index[int(patch_id)])

    @property
    def ok(self) -> bool:
        return not self.failures


# ---------------------------------------------------------------- the stage

def unfold(patches: Sequence[Patch], flat: FlatEdges, *, max_iterations: int = 30,
           tolerance: float = 1e-12, on_failure: Literal["raise", "report"] = "raise",
           tol: Tolerances = TOL) -> Quads:
    """Unfold every patch into a planar quad (polygon + curved outline); see the module docstring.

    patches: from the patch builder (`patch_types` contract); flat: `flatten_edges` of all
    their edges. on_failure="raise" raises GeometryError listing every patch that did not
    converge; "report" returns them flagged in `Quads.failures` (left out of the figures).
    """
    if on_failure not in ("raise", "report"):
        raise ValueError(f"on_failure must be one of ('raise', 'report'), got {on_failure!r}")
    t_start = time.perf_counter()
    patches = list(patches)
    P = len(patches)
    if P == 0:
        raise ValueError("unfold needs at least one patch")
    # one row per edge occurrence, patch by patch
    # per patch: id, sides, corners, 3D area; per corner: edge id, direction, target (one pass)
    ids, sides_of, n_of, a3 = (np.array(x) for x in zip(*[(p.id, p.sides, len(p.edges), p.area_3d_mm2) for p in patches]))
    occ_edge = flat.rows(np.concatenate([p.edge_ids for p in patches]))
    occ_rev = np.concatenate([p.edge_reversed for p in patches])
    occ_start = np.zeros(P + 1, int)
    np.cumsum(n_of, out=occ_start[1:])
    M = len(occ_edge)
    targets = np.concatenate([p.corner_targets for p in patches])
    chord_c = flat.chord[occ_edge] @ np.array([1.0, 1j])     # chords as complex numbers
    side = np.abs(chord_c)                                   # chord lengths, kept exactly
    dl = flat.deltas(occ_edge, occ_rev)              # (M, 2) at traversal start / end
    # delta at corner k = start of edge k + end of edge k-1 (same patch)
    prev = np.arange(M) - 1
    prev[occ_start[:-1]] = occ_start[1:] - 1
    corner_delta = dl[:, 0] + dl[prev, 1]
    # signed areas between each edge and its chord (positive outward for a forward edge, eq. 3)
    seg = np.where(occ_rev, -flat.segment_area[occ_edge], flat.segment_area[occ_edge])

    t_solve = time.perf_counter()
    psi_occ = np.full(M, np.nan)
    corner_c = np.full(M, np.nan + 0j)                      # polygon corners, complex
    iters = np.zeros(P, int)
    conv = np.zeros(P, bool)
    reasons: list[str | None] = [None] * P
    for N in np.unique(n_of):
        members = np.flatnonzero(n_of == N)
        cols = occ_start[members][:, None] + np.arange(N)[None, :]      # (G, N) occurrence rows
        s, dlt, tgt = side[cols], corner_delta[cols], targets[cols]
        if N == 2:
            for k in members:
                reasons[k] = "two-sided patch: split its curves with flatten.split_edge first"
            continue
        if N == 3:
            psi, ok = triangle_oriented(s, dlt, tgt, seg[cols])
            V, gap, _ = _polygon(psi, s)
            it = np.zeros(len(members), int)
            rs = [None if o else "chord lengths violate the triangle inequality" for o in ok]
        else:
            psi, V, gap, it, ok, rs = _solve_labelled(s, dlt, tgt, seg[cols], max_iterations=max_iterations,
                                                      tolerance=tolerance, tol=tol)
        ok = ok & (gap <= tol.closure * s.sum(1))
        iters[members] = it
        conv[members] = ok
        for j in np.flatnonzero(~ok):
            reasons[members[j]] = rs[j] or f"polygon does not close (gap {gap[j]:.3g} mm)"
        psi_occ[cols] = psi
        corner_c[cols] = V
    solve_ms = (time.perf_counter() - t_solve) * 1e3

    placed, pt_start, edge_start = _place_outlines(flat, occ_edge, occ_rev, occ_start, chord_c, corner_c)
    # areas: polygon + signed segments
    nxt = np.arange(1, M + 1)
    nxt[occ_start[1:] - 1] = occ_start[:-1]
    tri = 0.5 * (corner_c.conj() * corner_c[nxt]).imag
    area2d = np.add.reduceat(tri + seg, occ_start[:-1])
    omega = psi_occ + corner_delta
    err_deg = np.degrees(np.abs(omega - targets))

    failures = tuple((patches[k].id, reasons[k]) for k in np.flatnonzero(~conv))
    if failures and on_failure == "raise":
        lines = "; ".join(f"patch {i}: {r}" for i, r in failures[:20])
        more = f" (and {len(failures) - 20} more)" if len(failures) > 20 else ""
        raise GeometryError(f"unfold: {len(failures)} of {P} patches failed: {lines}{more}")
    good_occ = np.repeat(conv, n_of)
    if conv.any():
        e_ave = float(err_deg[good_occ].mean())
        e_max = float(err_deg[good_occ].max())
        sum3 = a3[conv].sum()
        e_area = float(abs(area2d[conv].sum() - sum3) / sum3 * 100.0)
        e_area_abs = float(np.abs(area2d[conv] - a3[conv]).sum() / sum3 * 100.0)
    else:
        e_ave = e_max = e_area = e_area_abs = math.nan
    newton = n_of >= 4
    it_ave = float(iters[newton].mean()) if newton.any() else 0.0
    return Quads(ids=ids, sides=sides_of,
                 corner_start=occ_start, corners=_as_xy(corner_c), omega=omega, target=targets,
                 angle_error_deg=err_deg, outline=placed, outline_start=pt_start, edge_start=edge_start,
                 area_2d=area2d, area_3d=a3, iterations=iters, converged=conv, reasons=tuple(reasons),
                 e_ang_ave_deg=e_ave, e_ang_max_deg=e_max, e_area_pct=e_area,
                 e_area_abs_pct=e_area_abs, time_ms=(time.perf_counter() - t_start) * 1e3,
                 solve_ms=solve_ms, newton_iterations_ave=it_ave, failures=failures)


def _place_outlines(flat, occ_edge, occ_rev, occ_start, chord_c, corner_c):
    """Curved outlines: every edge occurrence rotated onto its polygon side, without its last
    point (complex arithmetic, one multiply-add per point). Returns the points (K, 2), each
    patch's start in them (P + 1,) and each edge's start relative to its patch (M,)."""
    M = len(occ_edge)
    nxt = np.arange(1, M + 1)
    nxt[occ_start[1:] - 1] = occ_start[:-1]
    chord_t = np.where(occ_rev, -chord_c, chord_c)           # chord in traversal direction
    with np.errstate(invalid="ignore"):                     # NaN corners of failed patches
        turn = (corner_c[nxt] - corner_c) / chord_t
        turn /= np.abs(turn)                                 # |side| = |chord|: a pure rotation
    shift = np.where(occ_rev, chord_c, 0.0)                  # reversed: start at the origin
    start = flat.starts[occ_edge]
    m_all = flat.starts[occ_edge + 1] - start
    m_use = m_all - 1                                        # drop each edge's last point
    offs = np.concatenate([[0], np.cumsum(m_use)])
    # sample index of every outline point, as a running sum of +-1 steps: forward from the
    # first sample, or back from the last; each occurrence jumps to its own first sample
    first = np.where(occ_rev, start + m_all - 1, start)
    way = np.where(occ_rev, -1, 1)
    src = np.repeat(way, m_use)                              # per point, by its edge occurrence
    used = m_use > 0
    first, last = first[used], (first + way * (m_use - 1))[used]
    src[offs[:-1][used]] = first - np.concatenate([[0], last[:-1]])
    placed = flat.points_complex[np.cumsum(src, out=src)]
    placed *= np.repeat(turn, m_use)
    placed += np.repeat(corner_c - shift * turn, m_use)
    pt_start = offs[occ_start]
    edge_start = offs[:-1] - np.repeat(pt_start[:-1], np.diff(occ_start))
    return _as_xy(placed), pt_start, edge_start


def _as_xy(z):
    """(K, 2) float view of complex points z (K,)."""
    return np.ascontiguousarray(z).view(np.float64).reshape(-1, 2)
