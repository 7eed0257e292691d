"""Material thickness: offset layers and the weaving elongation (paper sections 5.1, 5.2).

Units: mm; angles in radians; strains dimensionless. Offsets are along n = r_u x r_v
normalised (outward on the ellipsoid): a layer at offset t_k has its neutral (middle)
surface on r + t_k n.

Layers (decided here, used by `strips_stage`):

- two_layer: the visible layer lies outside at +t/2, the other inside at -t/2, so the two
  sheets of thickness t meet on the CAD surface r itself, which becomes the middle of the
  shell. `visible="max"` (paper Fig. 13 e) puts the max strips outside, "min" (Fig. 13 f) the
  min strips. Lines of curvature of offsets are the same (u, v) curves (paper 5.1, Willmore),
  so each layer reuses the patches and only re-flattens their edges on r + t_k n (geodesic
  curvature and length recomputed there) and unfolds again.
- woven: both families stay at offset 0: a strip goes over and under, so on average it lies on
  r; the thickness is taken up by lengthening every quad by
      delta = 4 rho (alpha - sin alpha) = (2 t / eps) (alpha - sin alpha),  alpha = pi / 4,
  with rho = t / (2 eps) the smallest bending radius that keeps the surface fibre at the yield
  strain eps (paper 5.2, Fig. 14).

t = 0 gives offsets 0 and delta 0: exactly the thin strips.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import GeometryError
from .flatten import FlatEdges, flatten_edges
from .geometry.surface import Surface
from .patch_types import Patch, unique_edges
from .unfold import Quads, unfold

Mode = Literal["two_layer", "woven"]
MODES: tuple[str, ...] = ("two_layer", "woven")
WEAVE_ALPHA = math.pi / 4     # paper 5.2: "In this paper we use alpha = pi / 4"


def weave_elongation(thickness_mm: float, yield_strain: float, alpha: float = WEAVE_ALPHA) -> float:
    """delta = (2 t / eps) (alpha - sin alpha) in mm: the extra length of a quad per crossing
    of a woven strip (paper 5.2, Fig. 14). t >= 0 in mm, eps > 0, alpha in radians."""
    if not thickness_mm >= 0:
        raise ValueError(f"thickness_mm must be >= 0, got {thickness_mm}")
    if not yield_strain > 0:
        raise ValueError(f"yield_strain must be > 0, got {yield_strain}")
    return 2.0 * thickness_mm / yield_strain * (alpha - math.sin(alpha))


def bending_radius(thickness_mm: float, yield_strain: float) -> float:
    """rho = t / (2 eps): the bend radius at which the surface fibre reaches the yield strain."""
    return thickness_mm / (2.0 * yield_strain)


def layer_offsets(mode: Mode, thickness_mm: float, visible: Literal["max", "min"] = "max") -> dict[str, float]:
    """{"max": t_max, "min": t_min} offsets in mm of the layers' middle surfaces (see module)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if visible not in ("max", "min"):
        raise ValueError(f"visible must be one of ('max', 'min'), got {visible!r}")
    if mode == "woven" or thickness_mm == 0:
        return {"max": 0.0, "min": 0.0}
    other = "min" if visible == "max" else "max"
    return {visible: 0.5 * thickness_mm, other: -0.5 * thickness_mm}


def offset_curvature(kappa, offset_mm: float):
    """Normal curvature on the offset r + t n of a principal curvature kappa of r (1/mm):
    kappa / (1 - t kappa), sign convention r'' . n = kappa."""
    return np.asarray(kappa, float) / (1.0 - offset_mm * np.asarray(kappa, float))


def check_offset(surface: Surface, offset_mm: float, *, samples: int = 64) -> float:
    """Largest |t kappa| over a parameter grid; GeometryError when the offset r + t n folds
    over (|t kappa| >= 0.5 is refused: the layer would be crushed or stretched by half)."""
    if offset_mm == 0:
        return 0.0
    from .geometry.diffgeo import principal_curvatures
    uu, vv = surface.grid(samples, samples)
    der = surface.evaluate(uu.ravel(), vv.ravel(), order=2)
    with np.errstate(all="ignore"):
        k1, k2 = principal_curvatures(der)
    k = np.nanmax(np.abs(np.concatenate([k1, k2])))
    worst = float(abs(offset_mm) * k)
    if not worst < 0.5:
        raise GeometryError(f"offset {offset_mm:g} mm is too large for {surface.name}: the smallest radius of "
                            f"curvature is {1 / k:.4g} mm (|t kappa| = {worst:.3g})")
    return worst


@dataclass(frozen=True, eq=False)
class Layer:
    """One layer of strips: its offset (mm), the flattened edges and quads on r + offset n."""
    offset_mm: float
    flat: FlatEdges
    quads: Quads


def layer(surface: Surface, patches: Sequence[Patch], offset_mm: float, *,
          base: Layer | None = None, max_iterations: int = 30, tolerance: float = 1e-12) -> Layer:
    """The layer at `offset_mm`: `base` itself when it has that offset, else the patches'
    edges flattened on r + t n and unfolded again (the same patches: paper 5.1)."""
    if base is not None and base.offset_mm == offset_mm:
        return base
    check_offset(surface, offset_mm)
    flat = flatten_edges(surface, unique_edges(patches), offset=offset_mm)
    quads = unfold(patches, flat, max_iterations=max_iterations, tolerance=tolerance, on_failure="report")
    return Layer(offset_mm=float(offset_mm), flat=flat, quads=quads)
