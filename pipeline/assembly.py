"""Assembly: the digital twin of the built object (paper 5.3, table 1), assembled.ply and
assembly.svg.

Units: mm, the CAD frame; E_D in % of the CAD bounding-box diagonal; signed distances are
positive on the side n = r_u x r_v points to.

Reconstruction (`reconstruct`). Every quad of both families is put back in 3D:

1. bent: a thin strip bends along its length and stays straight across it, so the planar
   quad is rolled into a cylinder whose rulings run across the strip, with the normal
   curvature the layer has along the strip there (the turn of the tangent in the normal plane
   per length over the quad's edges of its own family: lines of curvature, so this is a
   principal curvature; on an offset layer kappa / (1 - t kappa));
2. placed: the best rigid motion (Kabsch) of its corners onto its patch's corners on the
   layer's surface r + t_k n (two_layer: the layer offset; woven: +t/2 where the strip passes
   over, -t/2 where it passes under);
3. measured: points sampled over the bent quad (a grid inside the curved outline and the
   outline itself) are projected onto the exact CAD surface (`signed_distances`); the
   deviation is the signed distance minus the quad's nominal offset.

What is left is what the paper's laser scans measure on a real model with stiff joints: the
angle and area errors of the unfolding (corner misfit) and the curvature across each strip
that a bent strip cannot follow (its sagitta, about kappa_across w^2 / 8). E_D ave / max are
mean / max |deviation| over all points; the corner fit is reported too.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import BinaryIO, TextIO

import numpy as np

from .flatten import FlatEdges
from .geometry.surface import Surface
from .patch_types import Patch
from .unfold import Quad


@dataclass(frozen=True)
class TwinQuad:
    """One quad to place: family, patch index, the quad (unfold frame), the unit direction
    along its strip (2,) in that frame, and its nominal offset (mm)."""
    family: str
    index: int
    quad: Quad
    axis: np.ndarray
    offset_mm: float


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """The assembled model. points, normals (n, 3) mm; family (n,) 0 = max, 1 = min; patch
    (n,) patch index; deviation_mm (n,) signed distance from the nominal layer surface.
    e_d_ave_pct, e_d_max_pct: over all points; per_family: the same per family;
    corner_rms_mm, corner_max_mm: misfit of the placed corners; diag_mm: the CAD diagonal."""
    points: np.ndarray
    normals: np.ndarray
    family: np.ndarray
    patch: np.ndarray
    deviation_mm: np.ndarray
    e_d_ave_pct: float
    e_d_max_pct: float
    per_family: dict
    corner_rms_mm: float
    corner_max_mm: float
    diag_mm: float
    model: str = "bent quads (cylindrical along the strip), rigid fit of corners to patch corners"

    def report(self) -> dict:
        return {"model": self.model, "points": int(len(self.points)),
                "e_d_ave_pct": self.e_d_ave_pct, "e_d_max_pct": self.e_d_max_pct,
                "per_family": self.per_family, "corner_rms_mm": self.corner_rms_mm,
                "corner_max_mm": self.corner_max_mm, "bbox_diag_mm": self.diag_mm}


def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) of the proper rigid motion minimising sum |R src + t - dst|^2."""
    cs, cd = src.mean(0), dst.mean(0)
    H = (src - cs).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs


def bend(points: np.ndarray, centre: np.ndarray, axis: np.ndarray, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """Roll planar points (n, 2) into a cylinder: curvature kappa (1/mm, towards +z when > 0)
    along `axis` (2,) through `centre` (2,); returns 3D points and unit normals (n, 3)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    b = np.array([-a[1], a[0]])
    rel = points - centre
    x, y = rel @ a, rel @ b
    t = kappa * x
    if abs(kappa) > 1e-12:
        X, Z = np.sin(t) / kappa, (1.0 - np.cos(t)) / kappa
    else:
        X, Z = x, 0.5 * kappa * x * x
    a3, b3 = np.array([a[0], a[1], 0.0]), np.array([b[0], b[1], 0.0])
    c3 = np.array([centre[0], centre[1], 0.0])
    pts = c3 + X[:, None] * a3 + y[:, None] * b3 + Z[:, None] * np.array([0.0, 0.0, 1.0])
    nrm = -np.sin(t)[:, None] * a3 + np.cos(t)[:, None] * np.array([0.0, 0.0, 1.0])
    return pts, nrm


def strip_curvature(patch: Patch, flat: FlatEdges, family: str) -> float:
    """Mean normal curvature (1/mm) along the patch's edges of `family` on the flattened
    edges' surface: the turn of the tangent in the normal plane, sum 2 asin((T_end - T_start)
    . n / 2) / sum length (exact on circular arcs); 0 without such edges."""
    num = den = 0.0
    for e, _ in patch.edges:
        if e.kind != family:
            continue
        r = flat.row(e.id)
        t = flat.tangents_3d[r]
        n = flat.normals_3d[r].sum(0)
        n /= np.linalg.norm(n) or 1.0
        # the tangent turns by theta in the normal plane: |T1 - T0| . n = 2 sin(theta / 2)
        num += 2.0 * math.asin(float(np.clip((t[1] - t[0]) @ n / 2.0, -1.0, 1.0)))
        den += float(flat.length[r])
    return num / den if den > 0 else 0.0


def patch_corners(surface: Surface, patch: Patch, flat: FlatEdges, offset_mm: float) -> np.ndarray:
    """(N, 3) corners of a patch on r + t n (corner k = start of edge k); normals from `flat`."""
    uv = np.array([e.uv[-1] if rev else e.uv[0] for e, rev in patch.edges])
    r = surface.points(uv[:, 0], uv[:, 1])
    if offset_mm == 0:
        return r
    n = np.array([flat.normals_3d[flat.row(e.id), 1 if rev else 0] for e, rev in patch.edges])
    return r + offset_mm * n


def _samples(quad: Quad, spacing: float) -> np.ndarray:
    """(m, 2) points over the curved quad: a grid inside the outline plus the outline."""
    import shapely
    lo, hi = quad.outline.min(0), quad.outline.max(0)
    xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
    ys = np.arange(lo[1] + spacing / 2, hi[1], spacing)
    gx, gy = np.meshgrid(xs, ys)
    gx, gy = gx.ravel(), gy.ravel()
    poly = shapely.Polygon(quad.outline)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    inside = shapely.contains_xy(poly, gx, gy)
    return np.vstack([np.column_stack([gx[inside], gy[inside]]), quad.outline])


def reconstruct(surface: Surface, patches: Sequence[Patch], twins: Sequence[TwinQuad], *,
                curvature_flat: dict[str, FlatEdges], corner_flat: FlatEdges,
                points_target: int = 120_000, diag_mm: float | None = None,
                samples: int = 400) -> Reconstruction:
    """The digital twin (module docstring). twins: the quads to place; curvature_flat[family]:
    the flattened edges whose tangents give the curvature along that family's strips (offset 0;
    converted per quad); corner_flat: offset-0 flattened edges (normals at the corners);
    points_target: about this many grid points inside the quads (their outlines come on top);
    samples: start grid per chart of `signed_distances`."""
    if diag_mm is None:
        diag_mm = surface.bbox_diagonal()
    area = sum(abs(t.quad.area_2d) for t in twins) or 1.0
    spacing = math.sqrt(area / max(points_target, 1))
    pts_all, nrm_all, fam_all, pat_all, off_all = [], [], [], [], []
    misfit = []
    for tq in twins:
        p = patches[tq.index]
        q = tq.quad
        kappa0 = strip_curvature(p, curvature_flat[tq.family], tq.family)
        kappa = kappa0 / (1.0 - tq.offset_mm * kappa0)
        centre = q.corners.mean(0)
        pts2 = _samples(q, spacing)
        pts3, n3 = bend(pts2, centre, tq.axis, kappa)
        c3, _ = bend(q.corners, centre, tq.axis, kappa)
        dst = patch_corners(surface, p, corner_flat, tq.offset_mm)
        R, t = kabsch(c3, dst)
        misfit.append(np.linalg.norm(c3 @ R.T + t - dst, axis=1))
        pts_all.append(pts3 @ R.T + t)
        nrm_all.append(n3 @ R.T)
        fam_all.append(np.full(len(pts3), 0 if tq.family == "max" else 1, np.uint8))
        pat_all.append(np.full(len(pts3), tq.index, np.int32))
        off_all.append(np.full(len(pts3), tq.offset_mm))
    points = np.vstack(pts_all)
    normals = np.vstack(nrm_all)
    family = np.concatenate(fam_all)
    patch = np.concatenate(pat_all)
    offset = np.concatenate(off_all)
    signed = signed_distances(surface, points, samples=samples)
    dev = signed - offset
    absd = np.abs(dev)
    per = {}
    for k, name in enumerate(("max", "min")):
        m = family == k
        if m.any():
            per[name] = {"e_d_ave_pct": float(absd[m].mean() / diag_mm * 100),
                         "e_d_max_pct": float(absd[m].max() / diag_mm * 100)}
    mis = np.concatenate(misfit) if misfit else np.zeros(1)
    return Reconstruction(points=points, normals=normals, family=family, patch=patch, deviation_mm=dev,
                          e_d_ave_pct=float(absd.mean() / diag_mm * 100),
                          e_d_max_pct=float(absd.max() / diag_mm * 100), per_family=per,
                          corner_rms_mm=float(np.sqrt(np.mean(mis ** 2))), corner_max_mm=float(mis.max()),
                          diag_mm=float(diag_mm))


# ---------------------------------------------------------------- distances to the surface

def _charts(surface: Surface) -> list[Surface]:
    charts = getattr(surface, "charts", None)
    if callable(charts) and callable(getattr(surface, "chart_quality", None)):
        return [surface] + list(charts())
    return [surface]


def _quality(chart: Surface, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    q = getattr(chart, "chart_quality", None)
    return np.asarray(q(u, v), float) if callable(q) else np.ones(len(u))


def signed_distances(surface: Surface, points: np.ndarray, *, samples: int = 400,
                     iterations: int = 12, tolerance_mm: float = 1e-9) -> np.ndarray:
    """(n,) signed distances (mm, positive along r_u x r_v) of points (n, 3) to the surface.

    Start: the nearest of samples x samples grid points of every chart (surfaces with an atlas,
    `charts()` and `chart_quality`, use for each point the chart that is most regular at its
    start); then Gauss-Newton on |r(u, v) - p|^2, a parameter held on a non-periodic bound.
    Where it does not converge the start point and its normal stand (error about the grid's
    chordal deviation).
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, float)
    n = len(points)
    charts = _charts(surface)
    best_q = np.full(n, -np.inf)
    best_c = np.zeros(n, int)
    best_uv = np.zeros((n, 2))
    for c, chart in enumerate(charts):
        uu, vv = chart.grid(samples, samples)
        u, v = uu.ravel(), vv.ravel()
        der = chart.evaluate(u, v, order=1)
        good = np.linalg.norm(np.cross(der.r_u, der.r_v), axis=1) > 0
        u, v, xyz = u[good], v[good], der.r[good]
        _, idx = cKDTree(xyz).query(points)
        q = _quality(chart, u[idx], v[idx])
        take = q > best_q + 1e-12
        best_q[take], best_c[take] = q[take], c
        best_uv[take] = np.column_stack([u[idx], v[idx]])[take]
    signed = np.empty(n)
    for c, chart in enumerate(charts):
        m = np.flatnonzero(best_c == c)
        if m.size:
            signed[m] = _project(chart, points[m], best_uv[m], iterations, tolerance_mm)
    return signed


def _project(chart: Surface, p: np.ndarray, uv: np.ndarray, iterations: int, tolerance_mm: float) -> np.ndarray:
    d = chart.domain
    uv = uv.copy()
    start = uv.copy()
    done = np.zeros(len(p), bool)
    for _ in range(iterations):
        act = np.flatnonzero(~done)
        if not act.size:
            break
        der = chart.evaluate(uv[act, 0], uv[act, 1], order=1)
        e = der.r - p[act]
        a11 = np.einsum("ij,ij->i", der.r_u, der.r_u)
        a12 = np.einsum("ij,ij->i", der.r_u, der.r_v)
        a22 = np.einsum("ij,ij->i", der.r_v, der.r_v)
        b1 = np.einsum("ij,ij->i", der.r_u, e)
        b2 = np.einsum("ij,ij->i", der.r_v, e)
        det = a11 * a22 - a12 * a12 + 1e-300
        du = -(a22 * b1 - a12 * b2) / det
        dv = -(a11 * b2 - a12 * b1) / det
        du = np.clip(du, -0.05 * d.width, 0.05 * d.width)
        dv = np.clip(dv, -0.05 * d.height, 0.05 * d.height)
        nu = uv[act, 0] + du
        nv = uv[act, 1] + dv
        if not chart.periodic[0]:
            nu = np.clip(nu, d.u0, d.u1)
        if not chart.periodic[1]:
            nv = np.clip(nv, d.v0, d.v1)
        step = np.linalg.norm(der.r_u * (nu - uv[act, 0])[:, None] + der.r_v * (nv - uv[act, 1])[:, None], axis=1)
        uv[act, 0], uv[act, 1] = nu, nv
        done[act[step < tolerance_mm]] = True
    der = chart.evaluate(uv[:, 0], uv[:, 1], order=1)
    nrm = np.cross(der.r_u, der.r_v)
    ln = np.linalg.norm(nrm, axis=1)
    bad = ~(done & (ln > 0))
    if bad.any():   # keep the start where Gauss-Newton failed
        d0 = chart.evaluate(start[bad, 0], start[bad, 1], order=1)
        der_r = der.r.copy()
        der_r[bad] = d0.r
        nrm[bad] = np.cross(d0.r_u, d0.r_v)
        ln[bad] = np.linalg.norm(nrm[bad], axis=1)
    else:
        der_r = der.r
    nrm = nrm / np.maximum(ln, 1e-300)[:, None]
    return np.einsum("ij,ij->i", p - der_r, nrm)


# ---------------------------------------------------------------- PLY

def _rgb(hex_colour: str) -> tuple[int, int, int]:
    return tuple(int(hex_colour[i:i + 2], 16) for i in (1, 3, 5))


def write_ply(out: BinaryIO, points: np.ndarray, normals: np.ndarray | None = None,
              colours: np.ndarray | None = None, comments: Sequence[str] = ()) -> None:
    """Binary little-endian PLY point cloud: x y z [nx ny nz] [red green blue] (float32 / uint8)."""
    n = len(points)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if colours is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    data = np.zeros(n, dtype=fields)
    data["x"], data["y"], data["z"] = points.T
    if normals is not None:
        data["nx"], data["ny"], data["nz"] = normals.T
    if colours is not None:
        data["red"], data["green"], data["blue"] = np.asarray(colours, np.uint8).T
    types = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", *[f"comment {c}" for c in comments],
              f"element vertex {n}", *[f"property {types[t]} {name}" for name, t in fields], "end_header"]
    out.write(("\n".join(header) + "\n").encode("ascii"))
    out.write(data.tobytes())


def write_assembled_ply(out: BinaryIO, rec: Reconstruction, colours: dict[str, str]) -> None:
    """assembled.ply: every point of the twin with its normal and its layer's colour (mm)."""
    rgb = np.array([_rgb(colours["max"]), _rgb(colours["min"])], np.uint8)
    write_ply(out, rec.points, rec.normals, rgb[rec.family],
              comments=["principal strips: assembled quads (digital twin), units mm",
                        f"E_D ave {rec.e_d_ave_pct:.4g} % max {rec.e_d_max_pct:.4g} % of {rec.diag_mm:.5g} mm"])


# ---------------------------------------------------------------- assembly.svg

def _view(azim_deg: float, elev_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, e = np.radians(azim_deg), np.radians(elev_deg)
    d = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])   # towards the viewer
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    up = np.cross(d, right)
    return right, up, d


def _newell(poly: np.ndarray) -> np.ndarray:
    nxt = np.roll(poly, -1, axis=0)
    n = np.array([np.sum((poly[:, 1] - nxt[:, 1]) * (poly[:, 2] + nxt[:, 2])),
                  np.sum((poly[:, 2] - nxt[:, 2]) * (poly[:, 0] + nxt[:, 0])),
                  np.sum((poly[:, 0] - nxt[:, 0]) * (poly[:, 1] + nxt[:, 1]))])
    return n / (np.linalg.norm(n) or 1.0)


def _shade(hex_colour: str, f: float) -> str:
    r, g, b = _rgb(hex_colour)
    return "#" + "".join(f"{int(np.clip(c * f, 0, 255)):02x}" for c in (r, g, b))


def _esc(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


@dataclass(frozen=True)
class Panel:
    """One picture of the surface: per patch index a fill colour and optional short text,
    and texts placed at patches (patch index, text) such as strip ids."""
    title: str
    fill: dict[int, str]
    texts: tuple[tuple[int, str], ...] = ()
    lines: tuple[tuple[int, np.ndarray], ...] = ()    # (patch index, (m, 3) polyline) e.g. seams


def patch_polygons(surface: Surface, patches: Sequence[Patch]) -> list[np.ndarray]:
    """(m, 3) boundary polygon of every patch from its edges' samples (traversal order)."""
    polys = []
    for p in patches:
        parts = []
        for e, rev in p.edges:
            uv = e.uv[::-1] if rev else e.uv
            parts.append(uv[:-1])
        uv = np.vstack(parts)
        polys.append(surface.points(uv[:, 0], uv[:, 1]))
    return polys


def write_assembly_svg(out: TextIO, polys: Sequence[np.ndarray], panels: Sequence[Panel], *,
                       closed: bool, title: str, legend: Sequence[tuple[str, str]] = (),
                       views: Sequence[tuple[float, float]] | None = None, panel_px: float = 470.0) -> None:
    """assembly.svg: rows of views (front and back of a closed surface), columns of panels;
    patches drawn back to front with simple shading, back faces left out (closed) or greyed."""
    if views is None:
        views = [(-58.0, 28.0), (122.0, -28.0)] if closed else [(-58.0, 35.0)]
    allp = np.vstack(polys)
    centre = 0.5 * (allp.min(0) + allp.max(0))
    radius = float(np.max(np.linalg.norm(allp - centre, axis=1))) or 1.0
    scale = 0.44 * panel_px / radius
    light = np.array([0.3, -0.4, 0.87])
    light /= np.linalg.norm(light)
    head = 40.0
    W = panel_px * len(panels)
    H = head + panel_px * len(views) + (24.0 if legend else 0.0)
    o = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W:.0f}" height="{H:.0f}" '
         f'viewBox="0 0 {W:.0f} {H:.0f}" font-family="Helvetica, Arial, sans-serif">',
         f'<rect width="{W:.0f}" height="{H:.0f}" fill="white"/>',
         f'<text x="10" y="22" font-size="15">{_esc(title)}</text>']
    normals = [_newell(p - centre) for p in polys]
    for r, (az, el) in enumerate(views):
        right, up, d = _view(az, el)
        depth = np.array([float((p.mean(0) - centre) @ d) for p in polys])
        facing = np.array([float(n @ d) for n in normals])
        for c, panel in enumerate(panels):
            ox, oy = c * panel_px + panel_px / 2, head + r * panel_px + panel_px / 2
            if r == 0:
                o.append(f'<text x="{c * panel_px + 10:.0f}" y="{head - 4:.0f}" font-size="12">{_esc(panel.title)}</text>')
            o.append('<g stroke="#333333" stroke-width="0.35" stroke-linejoin="round">')
            for i in np.argsort(depth):
                if closed and facing[i] <= 0:
                    continue
                pts = polys[i] - centre
                sx = ox + scale * (pts @ right)
                sy = oy - scale * (pts @ up)
                base = panel.fill.get(int(i), "#dddddd")
                f = 0.55 + 0.45 * abs(float(normals[i] @ light))
                fill = _shade(base, f) if facing[i] > 0 else _shade("#bbbbbb", f)
                path = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(sx, sy))
                o.append(f'<polygon points="{path}" fill="{fill}"/>')
            o.append("</g>")
            for i, line in panel.lines:
                if closed and facing[i] <= 0:
                    continue
                pts = line - centre
                path = " ".join(f"{ox + scale * float(p @ right):.1f},{oy - scale * float(p @ up):.1f}" for p in pts)
                o.append(f'<polyline points="{path}" fill="none" stroke="#b00020" stroke-width="2.2" '
                         f'stroke-linecap="round"/>')
            for i, text in panel.texts:
                if facing[i] <= 0.15:
                    continue
                p = polys[i].mean(0) - centre
                x, y = ox + scale * float(p @ right), oy - scale * float(p @ up)
                o.append(f'<text x="{x:.1f}" y="{y:.1f}" font-size="9" text-anchor="middle" '
                         f'dominant-baseline="middle" fill="black" stroke="white" stroke-width="2.2" '
                         f'paint-order="stroke">{_esc(text)}</text>')
    if legend:
        x = 10.0
        y = H - 8
        for colour, text in legend:
            o.append(f'<rect x="{x:.0f}" y="{y - 10:.0f}" width="12" height="12" fill="{colour}" stroke="#333"/>')
            o.append(f'<text x="{x + 16:.0f}" y="{y:.0f}" font-size="11">{_esc(text)}</text>')
            x += 30 + 6.5 * len(text)
    o.append("</svg>")
    out.write("\n".join(o) + "\n")
