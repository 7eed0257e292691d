"""Surface fairing (paper section 3.2, eq. 1): a smoothing B-spline fit to a grid of points.

Units: points and control points in mm; the fitted surface is parameterised over the unit
square [0, 1]^2. Input grid Q (n_v, n_u, 3): Q[i, j] is fitted at (u_j, v_i) =
(j / (n_u - 1), i / (n_v - 1)), the "grid points mapped from evenly spaced points in the
parametric domain" of the paper.

Objective and the normalisation of lambda_f
-------------------------------------------
We minimise

    E(P) = (1 / N) sum_k |R(u_k, v_k) - Q_k|^2  +  (lambda_f / N_ref) F_s,
    F_s  = integral over [0, 1]^2 of |R_uu|^2 + 2 |R_uv|^2 + |R_vv|^2 du dv   (thin plate),

with N = n_u n_v points and N_ref = 3600 (the reference 60 x 60 grid). For a 60 x 60 grid
this is exactly eq. 1 (divided by N, with F_s over the unit square), so the paper's lambda_f
values keep their meaning; for other grids the data term is a mean, so the same lambda_f
gives (nearly) the same surface at any grid density. Both terms are lengths squared (mm^2)
with unit-square parameters, so lambda_f is dimensionless: scaling the model scales the
solution and leaves the smoothing unchanged.

As a filter, a wave of wavenumber w (rad per unit parameter) is damped by
1 / (1 + lambda_f w^4 / N_ref): half-damped at a wavelength of about 0.2 (lambda_f = 0.004),
0.26 (0.01) and 0.38 (0.05) of the patch, while at lambda_f = 0.01 a wave as long as the
patch loses under 0.5 % of its amplitude. That is the paper's "moderate smoothing" range
(Table 2: 0.004 - 0.05): on our hood model (configs/surfaces/hood.json) lambda_f = 0.01
moves the clean surface by E_D ave 0.007 %, max 0.11 % (at the boundary), against
Table 2's 0.024 % and 0.13 %.

F_s is computed exactly: the 1-D Gram matrices int N_a^(k) N_b^(k) of the B-spline basis
come from Gauss-Legendre quadrature with p + 1 nodes per knot span (exact for these
polynomials) and combine into the sparse thin-plate matrix by Kronecker products. The
normal equations are one sparse symmetric system, factorised once for the three
coordinates.

E_D (Table 2): the distance from each Q_k to the faired surface, as % of the bounding-box
diagonal of Q. The closest point is found by a few vectorised Newton steps on
|R(u, v) - Q_k|^2 started at (u_k, v_k), kept inside the domain (a projected step; Gauss-Newton
where the Hessian is not positive definite), keeping the best point seen.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import GeometryError
from .geometry.bspline import BSplineSurface, basis_matrices, clamped_uniform_knots
from .geometry.surface import Surface

#: the reference grid size N_ref of the lambda_f normalisation (60 x 60 points)
REFERENCE_POINTS = 3600
#: Newton steps of the closest-point search for E_D
CLOSEST_POINT_ITERATIONS = 8


@dataclass(frozen=True)
class FairingResult:
    """A faired surface and how far it moved from the data.

    surface: BSplineSurface over [0, 1]^2 (mm). e_d_*_pct: closest-point distances of the data
    points as % of the bounding-box diagonal of Q. bending_energy: F_s of the faired surface
    (mm^2, unit-square parameters). fit_rms_mm / fit_max_mm: |R(u_k, v_k) - Q_k| at the fitting
    parameters (>= the closest-point distance). distances_mm: (n_v, n_u) closest-point
    distances, for the colour-coded error plot of Fig. 2.
    """
    surface: BSplineSurface
    lambda_f: float
    e_d_ave_pct: float
    e_d_max_pct: float
    bending_energy: float
    fit_rms_mm: float
    fit_max_mm: float
    bbox_diagonal_mm: float
    n_points: int
    distances_mm: np.ndarray

    def report(self) -> dict:
        """The `fairing` section of report.json."""
        return {"lambda_f": self.lambda_f, "e_d_ave_pct": self.e_d_ave_pct,
                "e_d_max_pct": self.e_d_max_pct}


# ---------------------------------------------------------------- matrices

def gram_matrix(knots, degree: int, k: int) -> sp.csr_matrix:
    """G[a, b] = integral of N_a^(k) N_b^(k) over the knot domain, exact (Gauss per span)."""
    knots = np.asarray(knots, dtype=float)
    x, w = _gauss_nodes(knots, degree + 1)
    b = basis_matrices(knots, degree, x, k)[k]
    return (b.T @ sp.diags(w) @ b).tocsr()


def _gauss_nodes(knots: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights, n per non-empty knot span."""
    g, gw = np.polynomial.legendre.leggauss(n)
    breaks = np.unique(knots)
    a, b = breaks[:-1, None], breaks[1:, None]
    x = (a + b) / 2 + (b - a) / 2 * g[None, :]
    w = (b - a) / 2 * gw[None, :]
    return x.ravel(), w.ravel()


def thin_plate_matrix(knots_u, degree_u: int, knots_v, degree_v: int) -> sp.csr_matrix:
    """K with F_s = sum over x, y, z of P_c^T K P_c, control points flattened as index
    b * n_u + a (a along u, b along v): K = M_v (x) S2_u + 2 S1_v (x) S1_u + S2_v (x) M_u."""
    gu = [gram_matrix(knots_u, degree_u, k) for k in range(3)]
    gv = [gram_matrix(knots_v, degree_v, k) for k in range(3)]
    return (sp.kron(gv[0], gu[2]) + 2 * sp.kron(gv[1], gu[1]) + sp.kron(gv[2], gu[0])).tocsr()


def bending_energy(surface: BSplineSurface) -> float:
    """F_s = integral |r_uu|^2 + 2 |r_uv|^2 + |r_vv|^2 du dv over the surface's domain (mm^2
    when the domain is the unit square). Exact for polynomial surfaces (Gauss per span);
    rational ones use extra nodes."""
    p, q = surface.degree
    extra = 3 if surface.rational else 0
    xu, wu = _gauss_nodes(surface.knots_u, p + 1 + extra)
    xv, wv = _gauss_nodes(surface.knots_v, q + 1 + extra)
    uu, vv = np.meshgrid(xu, xv)
    d = surface.evaluate(uu.ravel(), vv.ravel(), order=2)
    dens = (np.einsum("ij,ij->i", d.r_uu, d.r_uu) + 2 * np.einsum("ij,ij->i", d.r_uv, d.r_uv)
            + np.einsum("ij,ij->i", d.r_vv, d.r_vv))
    return float(np.outer(wv, wu).ravel() @ dens)


# ---------------------------------------------------------------- sampling

def sample_grid(surface: Surface, samples: tuple[int, int] = (60, 60)) -> np.ndarray:
    """Q (n_v, n_u, 3) mm at evenly spaced parameters, ends included; samples = (n_u, n_v)."""
    n_u, n_v = (int(s) for s in samples)
    if n_u < 2 or n_v < 2:
        raise GeometryError(f"samples must be at least 2 x 2, got {list(samples)}")
    d = surface.domain
    uu, vv = np.meshgrid(np.linspace(d.u0, d.u1, n_u), np.linspace(d.v0, d.v1, n_v))
    return surface.points(uu.ravel(), vv.ravel()).reshape(n_v, n_u, 3)


# ---------------------------------------------------------------- fitting

def _check_inputs(Q, lambda_f, control_points, degree) -> tuple[np.ndarray, int, int]:
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 3 or Q.shape[2] != 3 or Q.shape[0] < 2 or Q.shape[1] < 2:
        raise GeometryError(f"Q must be a grid of shape (rows, cols, 3) with at least 2 x 2 points, "
                            f"got {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise GeometryError("Q holds non-finite coordinates")
    if not (np.isfinite(lambda_f) and lambda_f >= 0):
        raise GeometryError(f"lambda_f must be a finite number >= 0, got {lambda_f!r}")
    n_cu, n_cv = (int(c) for c in control_points)
    if min(n_cu, n_cv) < degree + 1:
        raise GeometryError(f"degree {degree} needs at least {degree + 1} control points per "
                            f"direction, got {[n_cu, n_cv]}")
    n_v, n_u = Q.shape[:2]
    if lambda_f == 0 and (n_u < n_cu or n_v < n_cv):
        raise GeometryError(f"with lambda_f = 0 the fit needs at least as many samples as control "
                            f"points per direction: {n_u} x {n_v} samples for {n_cu} x {n_cv} "
                            f"control points; raise lambda_f or lower control_points")
    return Q, n_cu, n_cv


def fit_control_points(Q, *, lambda_f: float, control_points=(24, 24), degree: int = 3):
    """The sparse solve of eq. 1 alone: (control points (n_cu, n_cv, 3), knots_u, knots_v, K)."""
    Q, n_cu, n_cv = _check_inputs(Q, lambda_f, control_points, degree)
    n_v, n_u = Q.shape[:2]
    ku, kv = clamped_uniform_knots(n_cu, degree), clamped_uniform_knots(n_cv, degree)
    bu = basis_matrices(ku, degree, np.linspace(0, 1, n_u))[0]  # (n_u, n_cu)
    bv = basis_matrices(kv, degree, np.linspace(0, 1, n_v))[0]  # (n_v, n_cv)
    # data term: the design matrix is kron(bv, bu), so its normal matrix and right-hand side
    # factor into 1-D products (no N x n_ctrl matrix is formed)
    ata = sp.kron(bv.T @ bv, bu.T @ bu)
    atq = np.stack([(bv.T @ (bu.T @ Q[:, :, c].T).T).ravel() for c in range(3)], axis=1)
    K = thin_plate_matrix(ku, degree, kv, degree)
    weight = REFERENCE_POINTS / (n_u * n_v)  # data term as a mean, scaled to the 60 x 60 grid
    system = (weight * ata + lambda_f * K).tocsc()
    try:
        solve = spla.factorized(system)
    except RuntimeError as exc:  # singular factor
        raise GeometryError(f"the fairing system is singular ({exc}); raise lambda_f") from None
    rhs = weight * atq
    sol = np.stack([solve(np.ascontiguousarray(rhs[:, c])) for c in range(3)], axis=1)
    if not np.all(np.isfinite(sol)):
        raise GeometryError("the fairing system is singular; raise lambda_f or lower control_points")
    ctrl = sol.reshape(n_cv, n_cu, 3).transpose(1, 0, 2)  # index b * n_cu + a -> [a, b]
    return np.ascontiguousarray(ctrl), ku, kv, K


def fair(Q, *, lambda_f: float, control_points: tuple[int, int] = (24, 24), degree: int = 3,
         name: str = "faired") -> FairingResult:
    """Fit a degree x degree B-spline with control_points = (n_cu, n_cv) to the grid Q
    (n_v, n_u, 3) mm by minimising eq. 1 (normalised as in the module docstring)."""
    Q = np.asarray(Q, dtype=float)
    ctrl, ku, kv, K = fit_control_points(Q, lambda_f=lambda_f, control_points=control_points,
                                         degree=degree)
    surface = BSplineSurface(ctrl, ku, kv, (degree, degree), name=name)
    n_v, n_u = Q.shape[:2]
    flat = ctrl.transpose(1, 0, 2).reshape(-1, 3)
    energy = float(np.einsum("ic,ic->", flat, K @ flat))
    uu, vv = np.meshgrid(np.linspace(0, 1, n_u), np.linspace(0, 1, n_v))
    pts = Q.reshape(-1, 3)
    at_params = surface.points(uu.ravel(), vv.ravel())
    fit = np.linalg.norm(at_params - pts, axis=1)
    dist, _, _ = closest_points(surface, pts, uu.ravel(), vv.ravel())
    diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    if diag == 0:
        raise GeometryError("Q has all points equal; nothing to fit")
    return FairingResult(surface=surface, lambda_f=float(lambda_f),
                         e_d_ave_pct=float(100 * dist.mean() / diag),
                         e_d_max_pct=float(100 * dist.max() / diag),
                         bending_energy=energy, fit_rms_mm=float(np.sqrt(np.mean(fit ** 2))),
                         fit_max_mm=float(fit.max()), bbox_diagonal_mm=diag,
                         n_points=int(pts.shape[0]), distances_mm=dist.reshape(n_v, n_u))


def closest_points(surface: Surface, points, u0, v0, iterations: int = CLOSEST_POINT_ITERATIONS):
    """Distances (n,) mm from points (n, 3) to the surface and the foot parameters (u, v),
    by projected Newton steps on |r(u, v) - x|^2 from (u0, v0), keeping the best seen."""
    x = np.asarray(points, dtype=float).reshape(-1, 3)
    u = np.array(u0, dtype=float).ravel()
    v = np.array(v0, dtype=float).ravel()
    dom = surface.domain
    max_du, max_dv = 0.25 * dom.width, 0.25 * dom.height
    best = np.full(len(x), np.inf)
    best_u, best_v = u.copy(), v.copy()
    for it in range(iterations + 1):
        d = surface.evaluate(u, v, order=2)
        r = d.r - x
        dist = np.linalg.norm(r, axis=1)
        better = dist < best
        best[better], best_u[better], best_v[better] = dist[better], u[better], v[better]
        if it == iterations:
            break
        gu, gv = np.einsum("ij,ij->i", r, d.r_u), np.einsum("ij,ij->i", r, d.r_v)
        e = np.einsum("ij,ij->i", d.r_u, d.r_u)
        f = np.einsum("ij,ij->i", d.r_u, d.r_v)
        g = np.einsum("ij,ij->i", d.r_v, d.r_v)
        h00 = e + np.einsum("ij,ij->i", r, d.r_uu)
        h01 = f + np.einsum("ij,ij->i", r, d.r_uv)
        h11 = g + np.einsum("ij,ij->i", r, d.r_vv)
        det = h00 * h11 - h01 ** 2
        newton = (h00 > 0) & (det > 1e-12 * np.maximum(e * g, 1e-300))
        h00, h01, h11 = np.where(newton, h00, e), np.where(newton, h01, f), np.where(newton, h11, g)
        det = np.where(newton, det, e * g - f ** 2)
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        du = -(h11 * gu - h01 * gv) / det
        dv = -(h00 * gv - h01 * gu) / det
        u = np.clip(u + np.clip(du, -max_du, max_du), dom.u0, dom.u1)
        v = np.clip(v + np.clip(dv, -max_dv, max_dv), dom.v0, dom.v1)
    return best, best_u, best_v
