"""Differential geometry of a parametric surface from its derivatives (paper section 3.1).

Units: lengths in mm, curvatures in 1/mm, (u, v) in the surface's own parameters. Every
function is vectorised over n points: inputs are `Derivatives` with (n, 3) arrays (or the
`FundamentalForms` made from them), outputs are (n,) or (n, 2) arrays.

Sign convention: the normal is n = r_u x r_v / |r_u x r_v|, L = r_uu . n etc., so a sphere with
an outward normal has k1 = k2 = -1/R. Principal curvatures are labelled k1 >= k2 (signed); the
max/min family labelling by sum of |k| is the tracer's business (DESIGN.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError
from .surface import Derivatives, Surface

_TINY = np.finfo(float).tiny


@dataclass(frozen=True)
class Tolerances:
    """Tolerances of this module, in one place (dimensionless unless stated)."""
    degenerate_metric: float = 1e-12   # |r_u x r_v| / (|r_u| |r_v|) below this: chart singular
    umbilic_direction: float = 1e-12   # (k1 - k2) / (|k1| + |k2|) below this: no direction
    umbilic_accept: float = 1e-7       # sqrt(umbilicity) at a refined umbilic must be below
    umbilic_newton_step: float = 1e-13  # Newton stops at |step| < this * domain size
    umbilic_merge: float = 1e-6        # umbilics closer than this * bbox diagonal are one
    umbilic_fd_step: float = 1e-6      # Jacobian difference step, * domain size
    chart_quality_min: float = 0.5     # atlas: keep umbilics only where chart_quality >= this
    umbilic_everywhere: float = 0.5    # more than this share of umbilic grid points: raise


TOL = Tolerances()


# ---------------------------------------------------------------- fundamental forms

@dataclass(frozen=True)
class FundamentalForms:
    """First (E, F, G) and second (L, M, N) fundamental forms at n points, each (n,).

    Units: E, F, G in mm^2 and L, M, N in mm per (parameter unit)^2; `normal` (n, 3) is the unit
    r_u x r_v; `area_element` (n,) = |r_u x r_v| = sqrt(EG - F^2).
    """
    normal: np.ndarray
    E: np.ndarray
    F: np.ndarray
    G: np.ndarray
    L: np.ndarray
    M: np.ndarray
    N: np.ndarray
    area_element: np.ndarray


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def unit_normal(der: Derivatives) -> np.ndarray:
    """(n, 3) unit normal r_u x r_v / |r_u x r_v| (NaN where the chart is singular)."""
    cr = np.cross(der.r_u, der.r_v)
    with np.errstate(invalid="ignore", divide="ignore"):
        return cr / np.linalg.norm(cr, axis=1)[:, None]


def fundamental_forms(der: Derivatives) -> FundamentalForms:
    """E, F, G, L, M, N and the normal from derivatives of order >= 2."""
    if der.r_uu is None:
        raise ValueError("fundamental_forms needs derivatives of order >= 2")
    cr = np.cross(der.r_u, der.r_v)
    w = np.linalg.norm(cr, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = cr / w[:, None]
    return FundamentalForms(
        normal=n, E=_dot(der.r_u, der.r_u), F=_dot(der.r_u, der.r_v), G=_dot(der.r_v, der.r_v),
        L=_dot(der.r_uu, n), M=_dot(der.r_uv, n), N=_dot(der.r_vv, n), area_element=w)


def _forms(x: Derivatives | FundamentalForms) -> FundamentalForms:
    return x if isinstance(x, FundamentalForms) else fundamental_forms(x)


def _frame_shape(ff: FundamentalForms):
    """Shape operator in the orthonormal frame e1 = r_u/|r_u|, e2 = n x e1: entries (a, b, d).

    a = L/E, b = (M E - L F)/(E W), d = (L F^2 - 2 M E F + N E^2)/(E W^2), W = sqrt(EG - F^2).
    Its eigenvalues are the principal curvatures; (a - d)/2 and b vanish exactly at umbilics,
    and hypot((a - d)/2, b) = (k1 - k2)/2 needs no difference of nearly equal squares.
    """
    E, F, L, M, N, W = ff.E, ff.F, ff.L, ff.M, ff.N, ff.area_element
    with np.errstate(invalid="ignore", divide="ignore"):
        a = L / E
        b = (M * E - L * F) / (E * W)
        d = (L * F * F - 2.0 * M * E * F + N * E * E) / (E * W * W)
    return a, b, d


# ---------------------------------------------------------------- curvatures

def gaussian_curvature(x: Derivatives | FundamentalForms) -> np.ndarray:
    """K = (L N - M^2) / (E G - F^2) in 1/mm^2, (n,)."""
    ff = _forms(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (ff.L * ff.N - ff.M ** 2) / ff.area_element ** 2


def mean_curvature(x: Derivatives | FundamentalForms) -> np.ndarray:
    """H = (E N - 2 F M + G L) / (2 (E G - F^2)) in 1/mm, (n,); signed with the normal."""
    ff = _forms(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (ff.E * ff.N - 2.0 * ff.F * ff.M + ff.G * ff.L) / (2.0 * ff.area_element ** 2)


def principal_curvatures(x: Derivatives | FundamentalForms) -> tuple[np.ndarray, np.ndarray]:
    """(k1, k2), each (n,) in 1/mm, k1 >= k2: H +- hypot((a - d)/2, b) of the frame shape operator."""
    a, b, d = _frame_shape(_forms(x))
    h = 0.5 * (a + d)
    rad = np.hypot(0.5 * (a - d), b)
    return h + rad, h - rad


def umbilicity(x: Derivatives | FundamentalForms) -> np.ndarray:
    """Dimensionless (k1 - k2)^2 / (k1^2 + k2^2) = 2 (H^2 - K) / (2 H^2 - K), (n,), in [0, 2].

    0 at umbilics (and flat points), 2 where k1 = -k2 (minimal-surface saddles); invariant
    under scaling the model. NaN where the chart is singular.
    """
    k1, k2 = principal_curvatures(x)
    return (k1 - k2) ** 2 / (k1 * k1 + k2 * k2 + _TINY)


def shape_operator(x: Derivatives | FundamentalForms) -> np.ndarray:
    """(n, 2, 2) Weingarten matrix I^-1 II acting on (du, dv); eigenvalues k1, k2 (1/mm)."""
    ff = _forms(x)
    first = np.stack([np.stack([ff.E, ff.F], -1), np.stack([ff.F, ff.G], -1)], -2)
    second = np.stack([np.stack([ff.L, ff.M], -1), np.stack([ff.M, ff.N], -1)], -2)
    return np.linalg.solve(first, second)


def metric_norm(x: Derivatives | FundamentalForms, du, dv) -> np.ndarray:
    """sqrt(E du^2 + 2 F du dv + G dv^2): 3D length of the tangent r_u du + r_v dv, (n,)."""
    ff = _forms(x)
    return np.sqrt(np.maximum(ff.E * du * du + 2.0 * ff.F * du * dv + ff.G * dv * dv, 0.0))


def _direction(ff: FundamentalForms, k: np.ndarray) -> np.ndarray:
    """(n, 2) solution of (L - kE) du + (M - kF) dv = 0, metric-normalised; NaN if none.

    The two rows of (II - k I) give (-(M - kF), L - kE) and (N - kG, -(M - kF)); near a
    direction where one row vanishes the other does not, so take the longer (in the metric).
    """
    p, q, s = ff.L - k * ff.E, ff.M - k * ff.F, ff.N - k * ff.G
    cand_a = np.stack([-q, p], -1)
    cand_b = np.stack([s, -q], -1)
    len_a = metric_norm(ff, cand_a[:, 0], cand_a[:, 1])
    len_b = metric_norm(ff, cand_b[:, 0], cand_b[:, 1])
    use_b = len_b > len_a
    d = np.where(use_b[:, None], cand_b, cand_a)
    length = np.where(use_b, len_b, len_a)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / length[:, None]
    # deterministic sign: tangent has a non-negative component along r_u
    flip = (ff.E * d[:, 0] + ff.F * d[:, 1]) < 0
    return np.where(flip[:, None], -d, d)


def rotate_tangent(x: Derivatives | FundamentalForms, d: np.ndarray) -> np.ndarray:
    """(n, 2) direction n x t in (u, v) for t = r_u du + r_v dv: the metric-orthogonal turn by +90 deg."""
    ff = _forms(x)
    du, dv = d[:, 0], d[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.stack([-(ff.F * du + ff.G * dv), ff.E * du + ff.F * dv], -1) / ff.area_element[:, None]


def principal_directions(x: Derivatives | FundamentalForms,
                         k1: np.ndarray | None = None,
                         k2: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(d1, d2), each (n, 2) in (du, dv), principal directions of k1 and k2, metric-normalised.

    Each family solves its own equation (L - kE) du + (M - kF) dv = 0. Signs: d1 has a
    non-negative component along r_u, and (t1, t2, n) is right-handed. At umbilics (relative
    k1 - k2 below `TOL.umbilic_direction`) every direction is principal: d1 = r_u/|r_u| and d2
    its turn by 90 degrees are returned. The tracer must keep signs continuous itself.
    """
    ff = _forms(x)
    if k1 is None or k2 is None:
        k1, k2 = principal_curvatures(ff)
    d1, d2 = _direction(ff, k1), _direction(ff, k2)
    # right-handed (t1, t2, n): t1 x t2 . n = (du1 dv2 - dv1 du2) W
    flip = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) < 0
    d2 = np.where(flip[:, None], -d2, d2)
    with np.errstate(invalid="ignore"):
        umbilic = ~((k1 - k2) > TOL.umbilic_direction * (np.abs(k1) + np.abs(k2)))
    if np.any(umbilic):
        with np.errstate(invalid="ignore", divide="ignore"):
            e1 = np.stack([1.0 / np.sqrt(ff.E), np.zeros_like(ff.E)], -1)
        d1 = np.where(umbilic[:, None], e1, d1)
        d2 = np.where(umbilic[:, None], rotate_tangent(ff, e1), d2)
    return d1, d2


# ---------------------------------------------------------------- curvatures of curves

def normal_curvature(x: Derivatives | FundamentalForms, du, dv) -> np.ndarray:
    """II(d, d) / I(d, d) in 1/mm for the direction (du, dv), (n,) (Euler: k2 <= kn <= k1)."""
    ff = _forms(x)
    du, dv = np.asarray(du, float), np.asarray(dv, float)
    return ((ff.L * du * du + 2.0 * ff.M * du * dv + ff.N * dv * dv)
            / (ff.E * du * du + 2.0 * ff.F * du * dv + ff.G * dv * dv))


def geodesic_curvature(der: Derivatives, du, dv, ddu, ddv) -> np.ndarray:
    """kg = (r' x r'') . n / |r'|^3 in 1/mm, (n,), of a curve (u(t), v(t)) on the surface.

    du, dv = u', v' and ddu, ddv = u'', v'' (n,) for any curve parameter t; der needs order 2.
    r' = r_u u' + r_v v', r'' = r_uu u'^2 + 2 r_uv u'v' + r_vv v'^2 + r_u u'' + r_v v''.
    Positive when the curve turns to the left of its tangent seen from the normal's side.
    """
    du, dv, ddu, ddv = (np.asarray(t, float)[:, None] for t in (du, dv, ddu, ddv))
    r1 = der.r_u * du + der.r_v * dv
    r2 = (der.r_uu * du * du + 2.0 * der.r_uv * du * dv + der.r_vv * dv * dv
          + der.r_u * ddu + der.r_v * ddv)
    n = unit_normal(der)
    return _dot(np.cross(r1, r2), n) / np.linalg.norm(r1, axis=1) ** 3


# ---------------------------------------------------------------- umbilics

def _umbilic_residual(surface: Surface, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(m, 2) ((a - d)/2, b) of the frame shape operator in 1/mm: zero exactly at umbilics.

    As a complex number it is (k1 - k2)/2 exp(2 i theta), a simple zero at generic umbilics,
    so Newton converges quadratically there.
    """
    a, b, d = _frame_shape(fundamental_forms(surface.evaluate(u, v, order=2)))
    return np.stack([0.5 * (a - d), b], -1)


def _neighbour_min(values: np.ndarray, periodic: tuple[bool, bool]) -> np.ndarray:
    """Smallest of the 8 neighbours of every cell of a (nv, nu) grid (inf past open edges)."""
    pv = np.pad(values, 1, mode="constant", constant_values=np.inf)
    if periodic[0]:
        pv[:, 0], pv[:, -1] = pv[:, -2], pv[:, 1]
    if periodic[1]:
        pv[0, :], pv[-1, :] = pv[-2, :], pv[1, :]
    nv, nu = values.shape
    best = np.full(values.shape, np.inf)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if (dy, dx) != (1, 1):
                best = np.minimum(best, pv[dy:dy + nv, dx:dx + nu])
    return best


def _grid_candidates(surface: Surface, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(u, v) of the local minima of umbilicity on an n x n grid, and the grid spacing scale."""
    uu, vv = surface.grid(n, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        der = surface.evaluate(uu.ravel(), vv.ravel(), order=2)
        ff = fundamental_forms(der)
        um = umbilicity(ff)
        regular = ff.area_element > TOL.degenerate_metric * np.sqrt(ff.E * ff.G)
    um = np.where(regular & np.isfinite(um), um, np.inf)
    finite = np.isfinite(um)
    if finite.sum() and (um[finite] < TOL.umbilic_accept).mean() > TOL.umbilic_everywhere:
        raise GeometryError(f"{surface!r} is umbilic almost everywhere (sphere or plane?): "
                            "lines of curvature are not defined")
    grid_um = um.reshape(uu.shape)
    is_min = np.isfinite(grid_um) & (grid_um <= _neighbour_min(grid_um, surface.periodic))
    return uu[is_min], vv[is_min], 1.0 / n


def _newton_umbilics(surface: Surface, u: np.ndarray, v: np.ndarray, max_step: float,
                     max_iter: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refine candidates by Newton on `_umbilic_residual` with a central-difference Jacobian.

    All candidates at once; steps are clamped to `max_step` (fraction of the domain size).
    Returns refined (u, v) and a mask of those still inside the domain with a finite residual.
    """
    dom = surface.domain
    size = np.array([dom.width, dom.height])
    h = TOL.umbilic_fd_step * size
    alive = np.ones(u.shape, bool)
    for _ in range(max_iter):
        m = u.size
        # one evaluation of centre + 4 shifted points; shifts stay inside open domains
        us = np.concatenate([u, u + h[0], u - h[0], u, u])
        vs = np.concatenate([v, v, v, v + h[1], v - h[1]])
        if not surface.periodic[0]:
            us = np.clip(us, dom.u0, dom.u1)
        if not surface.periodic[1]:
            vs = np.clip(vs, dom.v0, dom.v1)
        with np.errstate(invalid="ignore", divide="ignore"):
            f = _umbilic_residual(surface, us, vs).reshape(5, m, 2)
            du_span = (us[m:2 * m] - us[2 * m:3 * m])[:, None]
            dv_span = (vs[3 * m:4 * m] - vs[4 * m:])[:, None]
            ju = (f[1] - f[2]) / du_span
            jv = (f[3] - f[4]) / dv_span
            det = ju[:, 0] * jv[:, 1] - jv[:, 0] * ju[:, 1]
            step_u = -(jv[:, 1] * f[0, :, 0] - jv[:, 0] * f[0, :, 1]) / det
            step_v = -(-ju[:, 1] * f[0, :, 0] + ju[:, 0] * f[0, :, 1]) / det
        step = np.stack([step_u, step_v], -1)
        ok = np.all(np.isfinite(step), axis=1)
        alive &= ok
        step = np.where(ok[:, None], step, 0.0)
        rel = np.linalg.norm(step / size, axis=1)
        scale = np.minimum(1.0, max_step / np.maximum(rel, _TINY))
        u, v = u + step[:, 0] * scale, v + step[:, 1] * scale
        u, v = surface.wrap(u, v)
        alive &= surface.contains(u, v, tol=1e-9 * max(dom.width, dom.height))
        if np.all(~alive | (rel < TOL.umbilic_newton_step)):
            break
    return u, v, alive


def _umbilics_in_chart(surface: Surface, n: int, max_iter: int, quality_min: float | None):
    """Umbilics found in one chart (only where its quality is good enough): (k, 2) uv, (k, 3) xyz."""
    none = (np.empty((0, 2)), np.empty((0, 3)))
    u, v, spacing = _grid_candidates(surface, n)
    if u.size == 0:
        return none
    u, v, alive = _newton_umbilics(surface, u, v, max_step=2.0 * spacing, max_iter=max_iter)
    u, v = u[alive], v[alive]
    if u.size == 0:
        return none
    with np.errstate(invalid="ignore", divide="ignore"):
        um = umbilicity(surface.evaluate(u, v, order=2))
    keep = np.sqrt(um) < TOL.umbilic_accept
    if quality_min is not None:
        keep &= surface.chart_quality(u, v) >= quality_min
    if not keep.any():
        return none
    u, v = u[keep], v[keep]
    return np.stack([u, v], -1), surface.points(u, v)


def _merge_points(xyz: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the first point of every cluster of points closer than tol (mm)."""
    kept: list[int] = []
    for i, p in enumerate(xyz):
        if all(np.linalg.norm(p - xyz[j]) >= tol for j in kept):
            kept.append(i)
    return np.array(kept, dtype=int)


def find_umbilics(surface: Surface, n: int = 64, *, max_iter: int = 40) -> list[tuple[float, float]]:
    """Umbilics of `surface` as a list of (u, v) in its own parameters, sorted by (v, u).

    Scans an n x n grid for local minima of `umbilicity`, refines each by Newton on the
    umbilic conditions (a - d = 0, b = 0 of the frame shape operator, equivalently
    L G - N E = 0 and M E - L F = 0), keeps roots with sqrt(umbilicity) < TOL.umbilic_accept and
    merges those closer than TOL.umbilic_merge * bbox diagonal in 3D (which handles periodic
    seams and poles). A surface with `charts()` (Ellipsoid) is searched in every chart, each
    only where `chart_quality` >= TOL.chart_quality_min, and the results are mapped back with
    `surface.inverse`, so umbilics at a chart's pole (spheroids) are found too; there u is 0.
    Raises GeometryError for surfaces umbilic almost everywhere (sphere, plane).
    """
    atlas = surface.charts() if hasattr(surface, "charts") else None
    if atlas:
        found = [_umbilics_in_chart(ch, n, max_iter, TOL.chart_quality_min) for ch in atlas]
    else:
        found = [_umbilics_in_chart(surface, n, max_iter, None)]
    uv = np.concatenate([f[0] for f in found])
    xyz = np.concatenate([f[1] for f in found])
    if len(xyz) == 0:
        return []
    idx = _merge_points(xyz, TOL.umbilic_merge * surface.bbox_diagonal())
    if atlas:
        u, v = surface.inverse(xyz[idx])
    else:
        u, v = uv[idx, 0], uv[idx, 1]
    order = np.lexsort((u, v))
    return [(float(u[i]), float(v[i])) for i in order]
