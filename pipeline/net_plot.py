"""`net.png`: the surface shaded, max lines red, min lines blue, umbilics marked (section 3.1 colours).

Units: model space mm, true aspect (equal scale on x, y, z). Oblique views (`view_angles`); on
closed bodies the parts of lines on the far side are drawn faint (back-face test of the normal).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .geometry.surface import Surface
from .net import Net

MAX_COLOUR = "#d62728"   # red
MIN_COLOUR = "#1f5fd6"   # blue


def view_angles(surface: Surface, n: int = 40) -> tuple[float, float]:
    """(elev, azim) in degrees that show the surface's shape: an oblique view from azimuth
    -60 deg (both horizontal axes read in perspective), 35 deg above the horizon for panels that
    mostly face up or down (a hood, a saddle), 25 deg for upright ones (a wheelhouse), 28 deg for
    closed bodies (a periodic parameter).
    """
    azim = -60.0
    if any(surface.periodic):
        return 28.0, azim
    uu, vv = surface.grid(n, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        der = surface.evaluate(uu.ravel(), vv.ravel(), order=1)
        cr = np.cross(der.r_u, der.r_v)
    cr = cr[np.isfinite(cr).all(axis=1)]
    # area-weighted normal; the panel's visible side from above is the one whose normal is up
    up = float(np.abs(cr[:, 2]).sum())
    total = float(np.linalg.norm(cr, axis=1).sum())
    return (35.0 if up >= 0.2 * total else 25.0), azim


def plot_net(surface: Surface, net: Net, path: str | Path, *, n: int = 70, title: str | None = None) -> None:
    """Write net.png: shaded surface (light grey), max lines red, min lines blue, umbilics black."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import _figure_3d, draw_shaded, save, set_true_aspect, surface_grid

    uu, vv = surface_grid(surface, n)
    fig, ax = _figure_3d(size=(8, 7))
    _, pts = draw_shaded(ax, surface, np.zeros(uu.shape), uu, vv, cmap="Greys", limits=(-1.0, 2.5),
                         alpha=0.55)
    flat = pts.reshape(-1, 3)
    elev, azim = view_angles(surface)
    centre = 0.5 * (flat.min(axis=0) + flat.max(axis=0))
    eye = _eye_direction(elev, azim)
    ax.computed_zorder = False          # lines over the surface; hidden parts are culled below
    closed = any(surface.periodic)
    for line in net.lines:
        colour = MAX_COLOUR if line.family == "max" else MIN_COLOUR
        xyz = line.xyz + 2e-3 * np.linalg.norm(np.ptp(flat, axis=0)) * eye
        front = _facing(surface, line.uv, line.xyz, centre, eye) if closed else np.ones(len(xyz), bool)
        for part, style in ((front, dict(lw=1.2, alpha=1.0)), (~front, dict(lw=0.6, alpha=0.12))):
            seg = _runs(part)
            for a, b in seg:
                ax.plot(xyz[a:b, 0], xyz[a:b, 1], xyz[a:b, 2], color=colour, zorder=3, **style)
    if len(net.umbilics_xyz):
        u = net.umbilics_xyz
        vis = _facing(surface, net.umbilics_uv, u, centre, eye) if closed else np.ones(len(u), bool)
        ax.scatter(u[vis, 0], u[vis, 1], u[vis, 2], color="black", s=24, marker="o", depthshade=False,
                   zorder=4)
    set_true_aspect(ax, flat, elev=elev, azim=azim)
    counts = net.counts()
    ax.set_title(title or f"{net.surface or surface.name}: {counts['lines_max']} max (red), "
                 f"{counts['lines_min']} min (blue), {counts['umbilics']} umbilics")
    save(fig, Path(path))
    plt.close(fig)


def _eye_direction(elev: float, azim: float) -> np.ndarray:
    e, a = np.radians(elev), np.radians(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _facing(surface: Surface, uv: np.ndarray, xyz: np.ndarray, centre: np.ndarray,
            eye: np.ndarray) -> np.ndarray:
    """(n,) True where the surface at the points faces the viewer (closed surfaces)."""
    from .geometry.diffgeo import unit_normal
    if len(uv) == 0:
        return np.zeros(0, bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        nrm = unit_normal(surface.evaluate(uv[:, 0], uv[:, 1], order=1))
    outward = np.nansum(np.einsum("ij,ij->i", nrm, xyz - centre)) >= 0
    facing = np.einsum("ij,j->i", nrm, eye) * (1.0 if outward else -1.0)
    return ~(facing < 0)          # NaN normals (a chart's pole) count as visible


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges of the True runs of mask, each extended by one point so the
    visible and hidden parts of a polyline join."""
    if not mask.any():
        return []
    m = np.concatenate([[False], mask, [False]]).astype(int)
    starts = np.flatnonzero(np.diff(m) == 1)
    stops = np.flatnonzero(np.diff(m) == -1)
    return [(max(a - 1, 0), min(b + 1, len(mask))) for a, b in zip(starts, stops)]
