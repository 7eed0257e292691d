"""Pictures of a run (PNG, matplotlib without a screen). Model units mm; views keep true aspect."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .files import atomic_open
from .geometry.surface import Surface


def _figure_3d(size=(8, 6.5)):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=size, dpi=110)
    ax = fig.add_subplot(projection="3d")
    return fig, ax


def surface_grid(surface: Surface, n: int = 90) -> tuple[np.ndarray, np.ndarray]:
    """(n, n) parameter grids including both ends (periodic seams closed), for drawing."""
    d = surface.domain
    return np.meshgrid(np.linspace(d.u0, d.u1, n), np.linspace(d.v0, d.v1, n))


def set_true_aspect(ax, points: np.ndarray, elev: float = 28, azim: float = -58) -> None:
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = np.maximum(hi - lo, 1e-9 * max(np.ptp(points), 1.0))
    ax.set_box_aspect(span)
    ax.set_xlim(lo[0], hi[0]); ax.set_ylim(lo[1], hi[1]); ax.set_zlim(lo[2], hi[2])
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x [mm]"); ax.set_ylabel("y [mm]"); ax.set_zlabel("z [mm]")


def draw_shaded(ax, surface: Surface, values: np.ndarray | None, uu, vv, cmap="coolwarm",
                limits: tuple[float, float] | None = None, alpha: float = 1.0):
    """Shaded surface coloured by `values` (same shape as uu); returns the ScalarMappable."""
    import matplotlib.colors as mcolors
    import matplotlib.cm as cm
    from matplotlib.colors import LightSource

    pts = surface.points(uu.ravel(), vv.ravel()).reshape(*uu.shape, 3)
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    if values is None:
        values = np.zeros(uu.shape)
    lo, hi = limits if limits else (np.nanpercentile(values, 2), np.nanpercentile(values, 98))
    if hi <= lo:
        lo, hi = lo - 1e-9, hi + 1e-9
    norm = mcolors.Normalize(lo, hi)
    mapper = cm.ScalarMappable(norm=norm, cmap=cmap)
    rgb = mapper.to_rgba(values)[..., :3]
    shaded = LightSource(azdeg=315, altdeg=45).shade_rgb(rgb, z, fraction=0.6, blend_mode="soft") \
        if np.ptp(z) > 0 else rgb
    ax.plot_surface(x, y, z, facecolors=shaded, rstride=1, cstride=1, linewidth=0,
                    antialiased=False, shade=False, alpha=alpha)
    return mapper, pts


def plot_surface(surface: Surface, path: Path, n: int = 90) -> None:
    """`surface.png`: the surface shaded and coloured by mean curvature H [1/mm]."""
    from .geometry.diffgeo import mean_curvature
    import matplotlib.pyplot as plt

    uu, vv = surface_grid(surface, n)
    der = surface.evaluate(uu.ravel(), vv.ravel(), order=2)
    mean = mean_curvature(der).reshape(uu.shape)
    fig, ax = _figure_3d()
    mapper, pts = draw_shaded(ax, surface, mean, uu, vv)
    set_true_aspect(ax, pts.reshape(-1, 3))
    fig.colorbar(mapper, ax=ax, shrink=0.6, pad=0.12, label="mean curvature H [1/mm]")
    ax.set_title(f"{surface.name}")
    save(fig, path)
    plt.close(fig)


def save(fig, path: Path) -> None:
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", bbox_inches="tight")
