"""`errors.png`: per-patch angle error and area error colour-coded on the surface (paper figures
12 and 15). Model units mm; angle error in degrees (largest corner error of the patch), area error
in % of the patch's 3D area.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .geometry.surface import Surface
from .plots import save, set_true_aspect


def patch_outline_xyz(surface: Surface, patch) -> np.ndarray:
    """(n, 3) closed boundary of a patch, edge after edge in the patch's order."""
    pieces = []
    for edge, reversed_ in patch.edges:
        uv = edge.uv[::-1] if reversed_ else edge.uv
        pieces.append(surface.points(uv[:, 0], uv[:, 1]))
    return np.concatenate(pieces)


def per_patch_errors(quads) -> tuple[np.ndarray, np.ndarray]:
    """(max corner angle error [deg], |A2d - A3d| / A3d [%]) per patch, NaN where not unfolded."""
    starts = quads.corner_start
    angle = np.array([np.max(quads.angle_error_deg[a:b]) if b > a else np.nan
                      for a, b in zip(starts[:-1], starts[1:])])
    area = 100 * np.abs(quads.area_2d - quads.area_3d) / quads.area_3d
    bad = ~np.asarray(quads.converged, bool)
    angle[bad] = np.nan
    area[bad] = np.nan
    return angle, area


def plot_errors(surface: Surface, patches, quads, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    by_id = {p.id: p for p in patches.patches}
    outlines = [patch_outline_xyz(surface, by_id[int(pid)]) for pid in quads.ids]
    angle, area = per_patch_errors(quads)
    pts = np.concatenate(outlines)
    fig = plt.figure(figsize=(13, 5.8), dpi=110)
    panels = ((angle, "max corner angle error per patch [deg]", "viridis"),
              (area, "area error per patch [%]", "magma"))
    for k, (values, label, cmap) in enumerate(panels, start=1):
        ax = fig.add_subplot(1, 2, k, projection="3d")
        finite = values[np.isfinite(values)]
        hi = float(finite.max()) if finite.size else 1.0
        norm = matplotlib.colors.Normalize(0.0, hi if hi > 0 else 1.0)
        colours = matplotlib.colormaps[cmap](norm(np.nan_to_num(values, nan=0.0)))
        colours[~np.isfinite(values)] = (1.0, 0.0, 0.0, 1.0)   # not unfolded: red
        ax.add_collection3d(Poly3DCollection(outlines, facecolors=colours, edgecolors="k",
                                             linewidths=0.25))
        set_true_aspect(ax, pts)
        fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.55,
                     pad=0.1, label=label)
    fig.suptitle(f"{surface.name}: {len(quads)} principal patches, E_Ang ave {quads.e_ang_ave_deg:.3f} deg,"
                 f" max {quads.e_ang_max_deg:.3f} deg, E_Area {quads.e_area_pct:.3f} %")
    save(fig, path)
    plt.close(fig)
