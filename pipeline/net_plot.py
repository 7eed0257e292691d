"""`net.png`: the surface shaded, max lines red, min lines blue, umbilics marked (section 3.1 colours).

Units: model space mm, true aspect (equal scale on x, y, z). The view direction is chosen from
the surface's shape: looking along the bounding box's thinnest axis tilted by 35 degrees for
flat-ish panels (so the whole panel shows), and from a standard oblique view for round bodies.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .geometry.surface import Surface
from .net import Net

MAX_COLOUR = "#d62728"   # red
MIN_COLOUR = "#1f5fd6"   # blue


def view_angles(points: np.ndarray) -> tuple[float, float]:
    """(elev, azim) in degrees that show a surface sampled at points (n, 3) well.

    A panel (one bbox extent much smaller than the others) is seen from the side its normal
    mostly points to, tilted so that its relief still reads; round bodies get an oblique view.
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = hi - lo
    thin = int(np.argmin(span))
    if span[thin] > 0.6 * np.sort(span)[1]:
        return 24.0, -55.0
    centred = points - points.mean(axis=0)
    # the side of the thin axis where the surface bulges (its centre lies further out)
    sign = 1.0 if np.mean(centred[:, thin] ** 3) <= 0 else -1.0
    if thin == 2:
        return (50.0 if sign > 0 else -50.0), -60.0
    if thin == 0:
        return 25.0, (20.0 if sign > 0 else 200.0)
    return 25.0, (-70.0 if sign > 0 else 110.0)


def plot_net(surface: Surface, net: Net, path: str | Path, *, n: int = 70, title: str | None = None) -> None:
    """Write net.png: shaded surface (light grey), max lines red, min lines blue, umbilics black."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import _figure_3d, draw_shaded, save, set_true_aspect, surface_grid

    uu, vv = surface_grid(surface, n)
    fig, ax = _figure_3d(size=(8, 7))
    _, pts = draw_shaded(ax, surface, np.zeros(uu.shape), uu, vv, cmap="Greys", limits=(-1.0, 6.0),
                         alpha=0.55)
    flat = pts.reshape(-1, 3)
    elev, azim = view_angles(flat)
    centre = 0.5 * (flat.min(axis=0) + flat.max(axis=0))
    eye = _eye_direction(elev, azim)
    ax.computed_zorder = False          # lines over the surface; hidden parts are culled below
    closed = any(surface.periodic)
    for line in net.lines:
        colour = MAX_COLOUR if line.family == "max" else MIN_COLOUR
        xyz = line.xyz + 2e-3 * np.linalg.norm(np.ptp(flat, axis=0)) * eye
        front = _facing(surface, line.uv, line.xyz, centre, eye) if closed else np.ones(len(xyz), bool)
        for part, style in ((front, dict(lw=1.2, alpha=1.0)), (~front, dict(lw=0.6, alpha=0.18))):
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
