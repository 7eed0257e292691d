"""Unfold stage alone (flattened edges given) on the ring Dupin cyclide a=100, b=95, mu=60 with
its 16 x 14 iso-parameter net (224 exact principal patches), against baselines in the same process:

(a) per-patch scipy.optimize.minimize_scalar (bounded Brent) on the same F_ang (eq. 11), with the
    same polygon and outline construction per patch;
(b) the same patches triangulated (n x n parameter grid) and flattened by standard mesh
    parameterisations from libigl: LSCM (two corners pinned at their 3D distance) and ARAP
    (local-global, started from LSCM). Their corner-angle errors are measured against the
    discrete 3D angles of the same mesh edges, area errors against the mesh's own 3D area,
    and side-length errors as 2D / 3D boundary polyline lengths.

Units: mm, degrees, seconds.
"""
from __future__ import annotations

import importlib.util
import math
import sys
import time

import numpy as np
from scipy.optimize import minimize_scalar

from bench.common import median_seconds, row
from pipeline.flatten import flatten_edges
from pipeline.geometry.analytic import DupinCyclide
from pipeline.patch_types import iso_grid_patches, unique_edges
from pipeline.unfold import polygon_from_angles, unfold

MODEL = "dupin_cyclide_16x14"


def _model():
    surface = DupinCyclide(100.0, 95.0, 60.0)
    us = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    vs = np.linspace(0, 2 * np.pi, 14, endpoint=False)
    patches = iso_grid_patches(surface, us, vs, samples=33)
    flat = flatten_edges(surface, unique_edges(patches))
    return surface, us, vs, patches, flat


# ---------------------------------------------------------------- baseline (a): per-patch scipy

def _f_ang_scalar(t0, a, b, c, d, dl, tg):
    """Eqs. 4-11 in plain Python floats."""
    e2 = a * a + d * d - 2 * a * d * math.cos(t0)
    e = math.sqrt(max(e2, 1e-300))
    cl = lambda x: min(1.0, max(-1.0, x))  # noqa: E731
    al0 = math.acos(cl((a * a + e2 - d * d) / (2 * a * e)))
    th1 = math.acos(cl((b * b + e2 - c * c) / (2 * b * e)))
    al1 = math.acos(cl((b * b + c * c - e2) / (2 * b * c)))
    psi = (t0, th1 + al0, al1, 2 * math.pi - t0 - al0 - th1 - al1)
    return sum((p + x - y) ** 2 for p, x, y in zip(psi, dl, tg))


def _scipy_unfold(patches, flat, solve_only=False):
    """Per patch: gather, minimize_scalar on the feasible interval, polygon and placed outline."""
    out = []
    for p in patches:
        rows = [flat.row(e.id) for e, _ in p.edges]
        rev = np.array([r for _, r in p.edges])
        s = np.linalg.norm(flat.chord[rows], axis=1)
        dl = flat.deltas(np.array(rows), rev)
        corner_delta = dl[:, 0] + np.roll(dl[:, 1], 1)
        a, b, c, d = (float(x) for x in s)
        e_lo, e_hi = max(abs(a - d), abs(b - c)), min(a + d, b + c)
        lo = math.acos(min(1.0, (a * a + d * d - e_lo ** 2) / (2 * a * d)))
        hi = math.acos(max(-1.0, (a * a + d * d - e_hi ** 2) / (2 * a * d)))
        args = (a, b, c, d, tuple(corner_delta), tuple(p.corner_targets))
        res = minimize_scalar(_f_ang_scalar, bounds=(lo, hi), args=args, method="bounded",
                              options={"xatol": 1e-12, "maxiter": 500})
        if solve_only:
            out.append(res.x)
            continue
        t0 = res.x
        e2 = a * a + d * d - 2 * a * d * math.cos(t0)
        e = math.sqrt(e2)
        al0 = math.acos((a * a + e2 - d * d) / (2 * a * e))
        th1 = math.acos((b * b + e2 - c * c) / (2 * b * e))
        al1 = math.acos((b * b + c * c - e2) / (2 * b * c))
        psi = np.array([[t0, th1 + al0, al1, 2 * math.pi - t0 - al0 - th1 - al1]])
        V, _ = polygon_from_angles(psi, s[None])
        V = V[0]
        ring = []
        for k, (e_, r) in enumerate(p.edges):
            pts = flat.curve(e_.id)
            ch = flat.chord[rows[k]]
            if r:
                pts, ch = pts[::-1] - ch, -ch
            side = V[(k + 1) % 4] - V[k]
            ang = math.atan2(side[1], side[0]) - math.atan2(ch[1], ch[0])
            rot = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
            ring.append(pts[:-1] @ rot.T + V[k])
        omega = psi[0] + corner_delta
        out.append((t0, V, np.vstack(ring), np.degrees(np.abs(omega - p.corner_targets))))
    return out


# ---------------------------------------------------------------- baseline (b): libigl LSCM / ARAP

def _grid_mesh(surface, u0, u1, v0, v1, n):
    U, V = np.meshgrid(np.linspace(u0, u1, n), np.linspace(v0, v1, n), indexing="xy")
    X = surface.points(U.ravel(), V.ravel())
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]]).astype(np.int64)
    corners = [idx[0, 0], idx[0, -1], idx[-1, -1], idx[-1, 0]]
    sides = [idx[0, :], idx[:, -1], idx[-1, ::-1], idx[::-1, 0]]     # counter-clockwise in (u, v)
    return X, F, corners, sides


def _tri_area(P, F):
    p = P[F]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    if P.shape[1] == 2:
        return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def _corner_angle(P, sides, k):
    """Angle at corner k between the first segment of side k and the last segment of side k-1."""
    s_out, s_in = sides[k], sides[k - 1]
    a = P[s_out[1]] - P[s_out[0]]
    b = P[s_in[-2]] - P[s_in[-1]]
    return math.atan2(np.linalg.norm(np.cross(np.pad(a, (0, 3 - len(a))), np.pad(b, (0, 3 - len(b))))), a @ b)


def _mesh_baseline(method: str, surface, cells, n: int):
    import igl

    errs, a2, a3, len_err = [], 0.0, 0.0, []
    t0 = time.perf_counter()
    results = []
    for (u0, u1, v0, v1) in cells:
        X, F, corners, sides = _grid_mesh(surface, u0, u1, v0, v1, n)
        b = np.array(corners[:2], dtype=np.int64)
        bc = np.array([[0.0, 0.0], [np.linalg.norm(X[corners[1]] - X[corners[0]]), 0.0]])
        uv, _ = igl.lscm(X, F, b, bc)
        if method == "arap":
            data = igl.ARAPData()
            data.max_iter = 50
            data.with_dynamics = True
            igl.arap_precomputation(X, F, 2, np.zeros(0, dtype=np.int32), data)
            uv = igl.arap_solve(np.zeros((0, 2)), data, uv)
        results.append((X, F, sides, uv))
    seconds = time.perf_counter() - t0
    for X, F, sides, uv in results:
        for k in range(4):
            errs.append(abs(math.degrees(_corner_angle(uv, sides, k) - _corner_angle(X, sides, k))))
        A2, A3 = _tri_area(uv, F).sum(), _tri_area(X, F).sum()
        a2 += A2
        a3 += A3
        for s in sides:
            l2 = np.linalg.norm(np.diff(uv[s], axis=0), axis=1).sum()
            l3 = np.linalg.norm(np.diff(X[s], axis=0), axis=1).sum()
            len_err.append(abs(l2 - l3) / l3)
    errs = np.array(errs)
    return seconds, {"e_ang_ave_deg": float(errs.mean()), "e_ang_max_deg": float(errs.max()),
                     "e_area_pct": float(abs(a2 - a3) / a3 * 100), "edge_len_err_max": float(max(len_err))}


# ---------------------------------------------------------------- the shipped models

CONFIGS = ("ellipsoid.yaml", "hyperbolic_paraboloid.yaml", "dupin_cyclide.yaml", "hood.yaml")


def _config_model(name: str):
    """Surface, patches and flattened edges of a shipped job config (its traced net)."""
    from pipeline.config import load_config
    from pipeline.patches import build_patches
    from pipeline.surfaces import surface_stage
    from pipeline.tracing import build_net
    cfg, _ = load_config(name)
    surface = surface_stage(cfg).surface
    patches = build_patches(surface, build_net(surface, cfg.net)).patches
    return surface, patches, flatten_edges(surface, unique_edges(patches))


def _model_rows() -> list[dict]:
    """Per shipped model: the whole unfold stage (every patch), and on its four-sided patches
    ours against the per-patch scipy baseline (which only knows four-sided patches)."""
    rows = []
    for name in CONFIGS:
        surface, patches, flat = _config_model(name)
        model = name.removesuffix(".yaml")
        quads = unfold(patches, flat, on_failure="report")
        whole = median_seconds(lambda: unfold(patches, flat, on_failure="report"), repeat=11, warmup=2)
        rows.append(row("unfold (all patches)", model, whole, None, None, patches=len(patches),
                        e_ang_ave_deg=quads.e_ang_ave_deg, e_ang_max_deg=quads.e_ang_max_deg,
                        e_area_pct=quads.e_area_pct, failures=len(quads.failures),
                        paper_ms=PAPER_MS.get(model)))
        four = [p for p in patches if p.n == 4 and p.sides == 4]
        ours = median_seconds(lambda: unfold(four, flat, on_failure="report"), repeat=11, warmup=2)
        base = median_seconds(lambda: _scipy_unfold(four, flat), repeat=3, warmup=1)
        rows.append(row("unfold (4-sided)", model, ours, "scipy minimize_scalar per patch (full)", base,
                        patches=len(four)))
    return rows


PAPER_MS = {"ellipsoid": 0.622, "hyperbolic_paraboloid": 0.778, "dupin_cyclide": 0.820, "hood": 0.517}


# ---------------------------------------------------------------- run

def run() -> list[dict]:
    return _grid_rows() + _model_rows()


def _grid_rows() -> list[dict]:
    surface, us, vs, patches, flat = _model()
    quads = unfold(patches, flat)
    ours = median_seconds(lambda: unfold(patches, flat), repeat=21, warmup=3)
    solve_ms = np.median([unfold(patches, flat).solve_ms for _ in range(21)])
    # edge-length error of ours: the polygon sides against the flattened chords (the curves are
    # placed rigidly on them, and the flattened lengths equal the 3D ones, tests/test_flatten.py)
    ours_len = 0.0
    for p, q in zip(patches, quads.quads):
        sides = np.linalg.norm(np.roll(q.corners, -1, 0) - q.corners, axis=1)
        chords = np.linalg.norm(flat.chord[[flat.row(e.id) for e, _ in p.edges]], axis=1)
        ours_len = max(ours_len, float(np.max(np.abs(sides - chords) / chords)))

    base = _scipy_unfold(patches, flat)
    base_err = np.concatenate([b[3] for b in base])
    theta_gap = max(abs(b[0] - _theta0(q)) for b, q in zip(base, quads.quads))
    scipy_full = median_seconds(lambda: _scipy_unfold(patches, flat), repeat=3, warmup=1)
    scipy_solve = median_seconds(lambda: _scipy_unfold(patches, flat, solve_only=True), repeat=3, warmup=1)

    figures = {"patches": len(patches), "e_ang_ave_deg": quads.e_ang_ave_deg,
               "e_ang_max_deg": quads.e_ang_max_deg, "e_area_pct": quads.e_area_pct,
               "newton_it_ave": quads.newton_iterations_ave}
    rows = [
        row("unfold", MODEL, ours, "scipy minimize_scalar per patch (full)", scipy_full, **figures,
            baseline_e_ang_ave_deg=float(base_err.mean()), baseline_e_ang_max_deg=float(base_err.max()),
            theta0_diff=float(theta_gap)),
        row("unfold-solve", MODEL, solve_ms / 1e3, "scipy minimize_scalar per patch (solve)", scipy_solve),
    ]
    du, dv = 2 * np.pi / len(us), 2 * np.pi / len(vs)
    cells = [(u, u + du, v, v + dv) for v in vs for u in us]
    if importlib.util.find_spec("igl") is None:   # optional: pip install libigl
        print("bench_unfold: libigl not installed, mesh baselines skipped", file=sys.stderr)
        return rows
    for method in ("lscm", "arap"):
        for n in (9, 17):
            secs, figs = _mesh_baseline(method, surface, cells, n)
            rows.append(row("unfold", MODEL, ours, f"libigl {method.upper()} {n}x{n} grid per patch", secs,
                            e_ang_max_deg=quads.e_ang_max_deg, e_area_pct=quads.e_area_pct,
                            edge_len_err_max=ours_len,
                            **{f"baseline_{k}": v for k, v in figs.items()}))
    return rows


def _theta0(q) -> float:
    """Angle at corner 0 of an unfolded quad."""
    V = q.corners
    a, b = V[1] - V[0], V[3] - V[0]
    return math.atan2(a[0] * b[1] - a[1] * b[0], a @ b)


if __name__ == "__main__":
    import json
    for r in run():
        print(json.dumps(r))
