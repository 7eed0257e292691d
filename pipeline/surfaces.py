"""Surface stage: build the job's `Surface` from its config, fairing it where asked (paper 3.2).

Units: mm. Analytic kinds are used as they are; a B-spline control net is scaled by
`surface.scale`; point grids and meshes are always fitted (eq. 1) into a B-spline.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import FairingConfig, JobConfig
from .geometry.surface import Surface


@dataclass(frozen=True)
class SurfaceResult:
    surface: Surface          # the surface every later stage uses (faired when fairing ran)
    fairing: object | None    # pipeline.fairing.FairingResult, or None
    area_mm2: float
    bbox_diag_mm: float
    warnings: tuple[str, ...] = ()   # e.g. CAD trimming curves ignored


def build_surface(cfg: JobConfig, notes: list[str] | None = None) -> Surface:
    """The surface the config describes, before fairing (grid and mesh kinds: their fit at lambda 0
    is not done here; see `surface_stage`)."""
    s = cfg.surface
    if s.kind == "ellipsoid":
        from .geometry.analytic import Ellipsoid
        return Ellipsoid(s.a, s.b, s.c)
    if s.kind == "hyperbolic_paraboloid":
        from .geometry.analytic import HyperbolicParaboloid, PrincipalHyperbolicParaboloid
        if s.boundary == "principal":
            return PrincipalHyperbolicParaboloid(s.c, s.a_half, s.b_half)
        return HyperbolicParaboloid(s.c, s.half_width)
    if s.kind == "dupin_cyclide":
        from .geometry.analytic import DupinCyclide
        return DupinCyclide(s.a, s.b, s.mu)
    if s.kind == "bspline":
        from .geometry.bspline import load_control_net
        return load_control_net(s.file, scale=s.scale)
    if s.kind == "cad":
        from .geometry.cad import read_cad
        return read_cad(s.file, face=s.face, scale=s.scale, notes=notes)
    raise ValueError(f"surface kind {s.kind!r} has no direct surface; it is fitted from points")


def input_points(cfg: JobConfig, surface: Surface | None) -> np.ndarray:
    """The grid Q_k (rows, cols, 3) that fairing fits: read from the grid or mesh file, or sampled."""
    s = cfg.surface
    if s.kind == "grid":
        from .geometry.sampled import load_grid
        return load_grid(s.file, shape=s.shape, scale=s.scale)
    if s.kind == "mesh":
        from .geometry.sampled import mesh_to_grid
        return mesh_to_grid(s.file, samples=s.samples, scale=s.scale)
    from .fairing import sample_grid
    return sample_grid(surface, cfg.fairing.samples)


def fair_surface(points: np.ndarray, fairing: FairingConfig, name: str):
    from .fairing import fair
    return fair(points, lambda_f=fairing.lambda_f or 0.0,
                control_points=fairing.control_points, degree=fairing.degree, name=name)


def surface_stage(cfg: JobConfig) -> SurfaceResult:
    """Build the surface, fair it when the config asks (or the kind needs it), measure it."""
    notes: list[str] = []
    surface = None if cfg.surface.kind in ("grid", "mesh") else build_surface(cfg, notes)
    faired = None
    if cfg.fairing_enabled:
        if surface is not None and surface.periodic != (False, False):
            from .errors import ConfigError
            raise ConfigError(f"fairing: a closed surface ({cfg.surface.kind}) cannot be faired "
                              "into an open B-spline patch; remove fairing.lambda_f")
        name = surface.name if surface is not None else cfg.surface.file.stem
        faired = fair_surface(input_points(cfg, surface), cfg.fairing, name=name)
        surface = faired.surface
    return SurfaceResult(surface=surface, fairing=faired, area_mm2=surface.area(),
                         bbox_diag_mm=surface.bbox_diagonal(), warnings=tuple(notes))
