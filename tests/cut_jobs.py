"""The smallest cut job the cut-file tests share: one closed 10 mm square and one score line
on a sheet of 100 x 80 mm with a 5 mm margin (mm, sheet coordinates)."""
from __future__ import annotations

import numpy as np

from pipeline.toolpath import Path, Toolpath

SQUARE = np.array([[10, 10], [20, 10], [20, 20], [10, 20]], dtype=float)


def tiny_toolpath(width: float = 100.0, height: float = 80.0) -> Toolpath:
    return Toolpath(0, width, height, 5.0, (
        Path("score", np.array([[12.0, 15.0], [18.0, 15.0]]), False, "A", "score"),
        Path("cut", SQUARE, True, "A", "outline")))
