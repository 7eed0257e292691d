"""The orthogonal net of lines of curvature (paper 3.3-3.4): `Line`, `Net`, spacing, editing.

Units: xyz in mm (model space), uv in the surface's own parameters (main chart), arc lengths
and spacings in mm.

A `Line` is a polyline on the surface. Its uv are in the surface's main chart with periodic
parameters wrapped into the domain, so uv may jump at a seam (u: 2 pi -> 0) and, on an
ellipsoid, where the line passes over a pole of the main chart (u jumps by about pi). Its xyz
are the exact surface points of those samples (dense: no segment longer than
`TraceTolerances.sample_step` of the bbox diagonal), and are the robust input for intersecting
lines (`crossings`). Where the tracer switched charts, `chart` says per point which chart
(0 = main) carried it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Literal, Sequence

import numpy as np

FAMILIES = ("max", "min")
Family = Literal["max", "min"]


def _frozen(a, shape_tail: tuple[int, ...], dtype=float) -> np.ndarray:
    arr = np.array(a, dtype=dtype, copy=True)
    if arr.size == 0:
        arr = arr.reshape((0,) + shape_tail)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Line:
    """One line of curvature.

    family: "max" or "min" (section 3.1's labelling); closed: first point == last point;
    uv (n, 2) main-chart parameters; xyz (n, 3) mm; ends: (how the first point ends, how the last
    ends), each "boundary", "umbilic", "closed", "stalled", "length" or "steps"; seed (u, v) the
    point it was traced from; chart (n,) int or None.
    """
    family: Family
    closed: bool
    uv: np.ndarray
    xyz: np.ndarray
    ends: tuple[str, str] = ("boundary", "boundary")
    seed: tuple[float, float] | None = None
    chart: np.ndarray | None = None

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"family must be one of {list(FAMILIES)}, got {self.family!r}")
        object.__setattr__(self, "uv", _frozen(self.uv, (2,)))
        object.__setattr__(self, "xyz", _frozen(self.xyz, (3,)))
        if self.chart is not None:
            object.__setattr__(self, "chart", _frozen(self.chart, (), dtype=int))
        object.__setattr__(self, "ends", tuple(self.ends))
        if len(self.uv) != len(self.xyz):
            raise ValueError(f"uv has {len(self.uv)} points but xyz has {len(self.xyz)}")

    @property
    def length(self) -> float:
        """3D length of the polyline (mm)."""
        return float(np.linalg.norm(np.diff(self.xyz, axis=0), axis=1).sum())

    def arclength(self) -> np.ndarray:
        """(n,) cumulative 3D length from the first point (mm)."""
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.xyz, axis=0), axis=1))])

    def to_json(self) -> dict:
        out = {"family": self.family, "closed": bool(self.closed), "uv": self.uv.tolist(),
               "xyz": self.xyz.tolist(), "ends": list(self.ends)}
        if self.seed is not None:
            out["seed"] = list(self.seed)
        if self.chart is not None:
            out["chart"] = self.chart.tolist()
        return out

    @classmethod
    def from_json(cls, data: dict) -> "Line":
        return cls(family=data["family"], closed=bool(data["closed"]), uv=data["uv"], xyz=data["xyz"],
                   ends=tuple(data.get("ends", ("boundary", "boundary"))),
                   seed=tuple(data["seed"]) if data.get("seed") is not None else None,
                   chart=data.get("chart"))


@dataclass(frozen=True, eq=False)
class Net:
    """Lines of curvature of both families and the umbilics they stop at.

    lines: tuple of `Line`; umbilics_uv (k, 2) main-chart parameters; umbilics_xyz (k, 3) mm.
    """
    lines: tuple[Line, ...]
    umbilics_uv: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    umbilics_xyz: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    surface: str = ""

    def __post_init__(self):
        object.__setattr__(self, "lines", tuple(self.lines))
        object.__setattr__(self, "umbilics_uv", _frozen(self.umbilics_uv, (2,)))
        object.__setattr__(self, "umbilics_xyz", _frozen(self.umbilics_xyz, (3,)))

    def family(self, name: Family) -> list[Line]:
        return [ln for ln in self.lines if ln.family == name]

    def counts(self) -> dict[str, int]:
        """{"lines_max", "lines_min", "umbilics"}: report.json's `net` figures."""
        return {"lines_max": len(self.family("max")), "lines_min": len(self.family("min")),
                "umbilics": int(len(self.umbilics_xyz))}

    def report(self) -> dict:
        """report.json's `net` section: {lines_max, lines_min, umbilics, closed, spacing}.

        spacing: {"max": {"min_mm", "mean_mm", "max_mm", "count"}, "min": {...}} (see `spacing`).
        """
        return {**self.counts(), "closed": sum(1 for ln in self.lines if ln.closed),
                "spacing": self.spacing()}

    def with_lines(self, lines: Iterable[Line]) -> "Net":
        return Net(tuple(lines), self.umbilics_uv, self.umbilics_xyz, self.surface)

    # -- JSON (DESIGN.md net.json; extra keys: surface, ends, seed, chart, umbilics_uv)
    def to_json(self) -> dict:
        return {"surface": self.surface, "lines": [ln.to_json() for ln in self.lines],
                "umbilics": self.umbilics_xyz.tolist(), "umbilics_uv": self.umbilics_uv.tolist()}

    @classmethod
    def from_json(cls, data: dict) -> "Net":
        xyz = np.asarray(data.get("umbilics", []), dtype=float).reshape(-1, 3)
        uv = np.asarray(data.get("umbilics_uv", np.full((len(xyz), 2), np.nan)), dtype=float).reshape(-1, 2)
        return cls(tuple(Line.from_json(d) for d in data.get("lines", [])), uv, xyz,
                   data.get("surface", ""))

    # -- spacing
    def spacing(self) -> dict[str, dict[str, float | int | None]]:
        """Distance between neighbouring lines of each family, measured along the other family.

        For a family F, every line of the other family G is cut by the F lines it crosses; the
        3D arc length along it between consecutive crossings (also across the closing point of
        a closed G line) is one neighbour distance. G runs orthogonally to F, so these lengths
        are the widths of the strips between neighbouring F lines. Returns
        {"max": {"min_mm", "mean_mm", "max_mm", "count"}, "min": {...}}; None where no distances.
        """
        maxs, mins = self.family("max"), self.family("min")
        # positions (mm along each line) of its crossings with the other family, computed once
        along = {("max", i): [] for i in range(len(maxs))}
        along.update({("min", j): [] for j in range(len(mins))})
        for i, a in enumerate(maxs):
            for j, b in enumerate(mins):
                c = crossings(a, b)
                if len(c["s_a"]):
                    along[("max", i)].append(c["s_a"])
                    along[("min", j)].append(c["s_b"])
        out = {}
        for fam, others in (("max", mins), ("min", maxs)):
            other = "min" if fam == "max" else "max"
            gaps = []
            for j, g in enumerate(others):
                pos = along[(other, j)]
                if not pos:
                    continue
                p = np.sort(np.concatenate(pos))
                gap = np.diff(p)
                if g.closed and len(p) >= 2:
                    gap = np.append(gap, g.length - p[-1] + p[0])
                gaps.append(gap[gap > 1e-9])
            allg = np.concatenate(gaps) if gaps else np.empty(0)
            if len(allg):
                out[fam] = {"min_mm": float(allg.min()), "mean_mm": float(allg.mean()),
                            "max_mm": float(allg.max()), "count": int(len(allg))}
            else:
                out[fam] = {"min_mm": None, "mean_mm": None, "max_mm": None, "count": 0}
        return out


# ---------------------------------------------------------------- crossings of two lines

def _segments(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return xyz[:-1], xyz[1:] - xyz[:-1]


def crossings(a: Line, b: Line, *, tol: float | None = None) -> dict[str, np.ndarray]:
    """Where the polylines a and b cross (in 3D): closest points of segment pairs.

    Returns arrays over the k crossings: "xyz" (k, 3) midpoints of the closest points, "seg_a",
    "seg_b" (k,) segment indices, "t_a", "t_b" (k,) fractions along them, "s_a", "s_b" (k,)
    arc lengths from each line's first point (mm), "gap" (k,) distance of the closest points.
    Two segments cross when their closest points lie inside both and are closer than `tol`
    (default: a quarter of the longer segment; lines on a surface cross within their chords'
    sagitta). Crossings found twice at a shared vertex are merged.
    """
    empty = {k: np.empty(0) for k in ("seg_a", "seg_b", "t_a", "t_b", "s_a", "s_b", "gap")}
    empty["xyz"] = np.empty((0, 3))
    if len(a.xyz) < 2 or len(b.xyz) < 2:
        return empty
    pa, da = _segments(a.xyz)
    pb, db = _segments(b.xyz)
    la, lb = np.linalg.norm(da, axis=1), np.linalg.norm(db, axis=1)
    # candidate pairs by bounding spheres of the segments
    from scipy.spatial import cKDTree
    ca, cb = pa + 0.5 * da, pb + 0.5 * db
    reach = 0.5 * (la.max() + lb.max()) * 1.01 + 1e-12
    pairs = cKDTree(cb).query_ball_point(ca, reach)
    ia = np.repeat(np.arange(len(ca)), [len(p) for p in pairs])
    if len(ia) == 0:
        return empty
    ib = np.concatenate([np.asarray(p, dtype=int) for p in pairs])
    # closest points of the two segments (as infinite lines, then checked to lie inside)
    d1, d2, r = da[ia], db[ib], pa[ia] - pb[ib]
    a11, a22, a12 = np.einsum("ij,ij->i", d1, d1), np.einsum("ij,ij->i", d2, d2), np.einsum("ij,ij->i", d1, d2)
    b1, b2 = np.einsum("ij,ij->i", d1, r), np.einsum("ij,ij->i", d2, r)
    det = a11 * a22 - a12 * a12
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (a12 * b2 - a22 * b1) / det
        u = (a11 * b2 - a12 * b1) / det
    slack = 1e-9
    inside = (det > 1e-12 * a11 * a22) & (t >= -slack) & (t <= 1 + slack) & (u >= -slack) & (u <= 1 + slack)
    qa = pa[ia] + t[:, None] * d1
    qb = pb[ib] + u[:, None] * d2
    gap = np.linalg.norm(qa - qb, axis=1)
    lim = (0.25 * np.maximum(la[ia], lb[ib])) if tol is None else np.full(len(ia), tol)
    ok = inside & (gap <= lim)
    if not ok.any():
        return empty
    ia, ib, t, u, gap = ia[ok], ib[ok], np.clip(t[ok], 0, 1), np.clip(u[ok], 0, 1), gap[ok]
    sa = a.arclength()
    sb = b.arclength()
    s_a = sa[ia] + t * la[ia]
    s_b = sb[ib] + u * lb[ib]
    xyz = 0.5 * (qa[ok] + qb[ok])
    # merge duplicates: a crossing at a shared vertex is found in two or four segment pairs, and on
    # a closed line s = 0 and s = length are the same point
    la_tot, lb_tot = sa[-1], sb[-1]
    if a.closed:
        s_a = np.where(s_a >= la_tot - 1e-9 * max(la_tot, 1.0), s_a - la_tot, s_a)
    if b.closed:
        s_b = np.where(s_b >= lb_tot - 1e-9 * max(lb_tot, 1.0), s_b - lb_tot, s_b)
    order = np.argsort(s_a)
    tol_s = 0.5 * max(float(la.max()), float(lb.max()))
    keep = []
    for j in order:
        dup = False
        for k in keep:
            da_ = abs(s_a[j] - s_a[k])
            db_ = abs(s_b[j] - s_b[k])
            if a.closed:
                da_ = min(da_, la_tot - da_)
            if b.closed:
                db_ = min(db_, lb_tot - db_)
            if da_ < tol_s and db_ < tol_s:
                dup = True
                break
        if not dup:
            keep.append(j)
    o = np.array(keep, dtype=int)
    return {"xyz": xyz[o], "seg_a": ia[o], "seg_b": ib[o], "t_a": t[o], "t_b": u[o],
            "s_a": s_a[o], "s_b": s_b[o], "gap": gap[o]}


# ---------------------------------------------------------------- editing (section 3.4)

def edit_net(net: Net, surface, add: Sequence = (), delete: Sequence = (), *, tracer=None,
             tolerance: float = 1e-9) -> Net:
    """The paper's GUI 'add' and 'delete' from a config (section 3.4).

    delete: points with (u, v, family) (`config.SeedEdit` or dicts): each removes the line of
    that family nearest (in 3D) to the surface point r(u, v); applied first, to the traced net.
    add: seeds (u, v, family), each traced both ways and added. A delete with no line of its
    family left, or a bad seed, raises GeometryError naming it.
    """
    from .errors import GeometryError
    lines = list(net.lines)
    for item in delete:
        u, v, fam = _edit_fields(item)
        cand = [i for i, ln in enumerate(lines) if ln.family == fam]
        if not cand:
            raise GeometryError(f"net.delete (u, v) = ({u:.6g}, {v:.6g}): no {fam} line left to delete")
        p = surface.points(np.array([u]), np.array([v]))[0]
        dist = [float(np.min(np.linalg.norm(lines[i].xyz - p, axis=1))) for i in cand]
        del lines[cand[int(np.argmin(dist))]]
    if add:
        from .tracing import Tracer
        tracer = tracer or Tracer(surface, tolerance=tolerance)
        items = [_edit_fields(item) for item in add]
        seeds = np.array([[u, v] for u, v, _ in items], dtype=float)
        try:
            lines += tracer.trace(seeds, [fam for _, _, fam in items])
        except GeometryError as exc:
            raise GeometryError(f"net.add: {exc}") from None
    return net.with_lines(lines)


def _edit_fields(item) -> tuple[float, float, str]:
    if isinstance(item, dict):
        return float(item["u"]), float(item["v"]), str(item["family"])
    return float(item.u), float(item.v), str(item.family)
