"""`strips_max.png`, `strips_min.png`: the unfolded strips of one family (paper Fig. 13 c, d).

Units: mm, true aspect. Strips are drawn as they were glued, seen from the surface's normal
side (the visible side of an outer layer; the cut files show the labelled back), each piece
turned with its long axis along x and stacked in shelves. Quads alternate between the layer
colour and a lighter shade of it (paper 5.1: yellow / golden yellow, blue / light blue);
white bands are the woven elongation (paper Fig. 14); thin grey lines are the glue lines.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .plots import save
from .strips import StripPiece


def lighter(hex_colour: str, amount: float = 0.45) -> str:
    """'#rrggbb' mixed with white by `amount` in [0, 1]."""
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)], float)
    mixed = rgb + (255.0 - rgb) * amount
    return "#" + "".join(f"{int(round(c)):02x}" for c in mixed)


def shelf_layout(sizes: Sequence[tuple[float, float]], width: float, gap: float) -> list[tuple[float, float]]:
    """Lower-left corners (x, y) for boxes (w, h) in shelves of `width`, top shelf first (y down)."""
    out, x, y, shelf = [], 0.0, 0.0, 0.0
    for w, h in sizes:
        if x > 0 and x + w > width:
            x, y, shelf = 0.0, y - shelf - gap, 0.0
        out.append((x, y - h))
        x += w + gap
        shelf = max(shelf, h)
    return out


def plot_strips(pieces: Sequence[StripPiece], path: Path, *, colour: str, title: str,
                numbers: bool = True) -> None:
    """Draw the pieces of one family into a PNG at `path`."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PolyCollection

    pieces = sorted(pieces, key=lambda p: -float(np.ptp(p.outline[:, 0])))
    sizes = [tuple(np.ptp(np.vstack([p.outline]), axis=0)) for p in pieces]
    total = sum(w * h for w, h in sizes) or 1.0
    longest = max((w for w, _ in sizes), default=1.0)
    gap = 0.04 * max(np.sqrt(total / max(len(sizes), 1)), 1.0)
    width = max(longest, np.sqrt(total * 1.6) * 1.15)
    corners = shelf_layout(sizes, width, gap)
    light = lighter(colour)
    fig, ax = plt.subplots(figsize=(11, 8), dpi=120)
    quads, fills, bands, lines, rings = [], [], [], [], []
    for piece, (x0, y0) in zip(pieces, corners):
        lo = piece.outline.min(0)
        off = np.array([x0, y0]) - lo
        bands += [b + off for b in piece.bands]
        for q in piece.quads:
            quads.append(q.outline + off)
            fills.append(colour if q.number % 2 else light)
            if numbers:
                c = q.outline.mean(0) + off
                ax.text(c[0], c[1], str(q.number), fontsize=4.5, ha="center", va="center", color="#333333")
        lines += [j + off for j in piece.joints]
        rings.append(np.vstack([piece.outline, piece.outline[:1]]) + off)
        ax.text(x0, y0 + np.ptp(piece.outline[:, 1]) + 0.25 * gap, piece.id, fontsize=7, ha="left",
                va="bottom", color="black")
    ax.add_collection(PolyCollection(bands, facecolors="white", edgecolors="#999999", linewidths=0.3,
                                     linestyles=":"))
    ax.add_collection(PolyCollection(quads, facecolors=fills, edgecolors="none"))
    ax.add_collection(LineCollection(lines, colors="#777777", linewidths=0.35))
    ax.add_collection(LineCollection(rings, colors="black", linewidths=0.6))
    if corners:
        allx = [c[0] for c in corners] + [c[0] + s[0] for c, s in zip(corners, sizes)]
        ally = [c[1] for c in corners] + [c[1] + s[1] + gap for c, s in zip(corners, sizes)]
        ax.set_xlim(min(allx) - gap, max(allx) + gap)
        ax.set_ylim(min(ally) - gap, max(ally) + gap)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(title)
    save(fig, path)
    plt.close(fig)
