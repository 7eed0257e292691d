"""Unfold stage alone (flattened edges given), against baselines run in the same process.

Models: the shipped job configs ellipsoid, hyperbolic_paraboloid, dupin_cyclide, hood,
front_wheelhouse, rear_wheelhouse, roof and bullet_train (configs/*.yaml, built as
tests/test_models.py does: load_config -> surface_stage -> build_net -> build_patches ->
flatten_edges; nothing cached), and the ring Dupin cyclide a=100, b=95, mu=60 with its 16 x 14
iso-parameter net (224 exact principal patches).

Per model, all its patches (the whole stage, `pipeline.unfold.unfold`) against
(a) per-patch scipy (`bench/unfold_baselines.py`): the same prepared patches (two-sided ones
    split by the patch builder), the same labelling and outline construction, the solver
    replaced: `minimize_scalar` (bounded) on theta_0 for four edges, the chord triangle for
    three, `minimize` (Nelder-Mead) on the N - 3 fan angles of eqs. 13-22 for N >= 5. Timed
    whole ("scipy ms") and its solver calls alone ("scipy solve ms", against our solve_ms);
(b) each patch triangulated in its (u, v) region (~200 vertices, Delaunay of boundary samples and
    an interior grid), mapped to 3D and flattened by libigl LSCM (two corners pinned, the map
    scaled to the 3D perimeter) and ARAP (started from LSCM); timed: the igl calls and the
    scaling only (the triangulation is reported apart as mesh_build_ms).

Figures: E_Ang ave / max (degrees, corner angles against the 3D targets), E_Area (|sum A2d -
sum A3d| / sum A3d, %; for the meshes against their own 3D area and, `_exact`, against the
patches' exact areas), edge length error (%, per edge: 2D boundary polyline against the 3D
polyline of the same samples, worst), paper_ms (the paper's table 2 unfold time, its 3.3 GHz
i7-5820K). Besides the rows (out/bench.json) a summary table goes to stderr.

The cyclide grid rows compare against libigl on n x n parameter grids per cell as well, their
angle errors against the discrete 3D angles of the same mesh edges.

Units: mm, degrees, seconds (rows), milliseconds (summary).
"""
from __future__ import annotations

import collections
import importlib.util
import math
import sys
import time

import numpy as np

from bench import unfold_baselines as ub
from bench.common import median_seconds, row
from pipeline.flatten import flatten_edges
from pipeline.geometry.analytic import DupinCyclide
from pipeline.patch_types import iso_grid_patches, unique_edges
from pipeline.unfold import unfold

MODEL = "dupin_cyclide_16x14"
CONFIGS = ("ellipsoid", "hyperbolic_paraboloid", "dupin_cyclide", "hood", "front_wheelhouse",
           "rear_wheelhouse", "roof", "bullet_train")
# paper, table 2: unfold time in ms (DESIGN.md)
PAPER_MS = {"ellipsoid": 0.622, "hyperbolic_paraboloid": 0.778, "dupin_cyclide": 0.820, "hood": 0.517,
            "bullet_train": 0.662, MODEL: 0.820}
SCIPY = "scipy per patch: minimize_scalar bounded (4 edges), Nelder-Mead (N>=5)"
MESH_VERTICES = 200          # target vertices per patch mesh
ARAP_ITERATIONS = 50
GOAL = 20.0                  # speedup wanted over the per-patch scipy baseline (the issue)
HAVE_IGL = importlib.util.find_spec("igl") is not None


def _grid_model():
    surface = DupinCyclide(100.0, 95.0, 60.0)
    us = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    vs = np.linspace(0, 2 * np.pi, 14, endpoint=False)
    patches = iso_grid_patches(surface, us, vs, samples=33)
    flat = flatten_edges(surface, unique_edges(patches))
    return surface, us, vs, patches, flat


def config_model(name: str):
    """(surface, patches, flat, unfold kwargs) of a shipped job config, as tests/test_models.py."""
    from pipeline.config import load_config
    from pipeline.patches import build_patches
    from pipeline.surfaces import surface_stage
    from pipeline.tracing import build_net
    cfg, _ = load_config(f"{name}.yaml")
    surface = surface_stage(cfg).surface
    patches = build_patches(surface, build_net(surface, cfg.net))
    flat = flatten_edges(surface, patches.unique_edges())
    kw = dict(max_iterations=cfg.unfold.max_iterations, tolerance=cfg.unfold.tolerance)
    return surface, list(patches.patches), flat, kw


# ---------------------------------------------------------------- measurements

def edge_length_error_pct(surface, patches, flat, outlines) -> float:
    """Worst |L2d - L3d| / L3d (%) over every edge of the patches with an outline; outlines: per
    patch (outline (K, 2), edge starts (N + 1,)) or None. L2d: the outline's polyline along the
    edge (its placed flattened samples), L3d: the 3D polyline of the same surface samples
    (`FlatEdges.kept`)."""
    worst = 0.0
    for p, item in zip(patches, outlines):
        if item is None:
            continue
        outline, starts = item
        ring = np.vstack([outline, outline[:1]])
        for j, (e, _) in enumerate(p.edges):
            pts = ring[starts[j]:starts[j + 1] + 1]
            l2 = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()
            uv = e.uv[flat.kept[flat.row(e.id)]]
            X = surface.points(uv[:, 0], uv[:, 1])
            l3 = np.linalg.norm(np.diff(X, axis=0), axis=1).sum()
            worst = max(worst, abs(l2 - l3) / l3 * 100.0)
    return worst


def _outlines_ours(quads):
    return [(q.outline, q.edge_starts) if q.converged else None for q in quads.quads]


def _outlines_scipy(base: ub.BaselineResult):
    return [(b.outline, b.edge_starts) if b.ok else None for b in base.quads]


def angle_gap(patches, flat, quads, base: ub.BaselineResult) -> float:
    """Largest |omega_scipy - omega_ours| (rad) over the corners of patches both solved."""
    gap = 0.0
    for k, (p, b) in enumerate(zip(patches, base.quads)):
        if b.ok and quads.converged[k]:
            gap = max(gap, float(np.max(np.abs(np.array(b.psi) + ub.prepare(p, flat).delta
                                               - quads.quad(k).omega))))
    return gap


def _time_ours(patches, flat, kw, repeat=11):
    solve = []

    def call():
        solve.append(unfold(patches, flat, on_failure="report", **kw).solve_ms)
    wall = median_seconds(call, repeat=repeat, warmup=2)
    return wall, float(np.median(solve[2:])) / 1e3


def _time_scipy(patches, flat, repeat=3):
    solve = []

    def call():
        solve.append(ub.scipy_unfold(patches, flat).solve_seconds)
    wall = median_seconds(call, repeat=repeat, warmup=1)
    return wall, float(np.median(solve[1:]))


def _model_rows(name: str, summary: list) -> list[dict]:
    t_build = time.perf_counter()
    surface, patches, flat, kw = config_model(name)
    build_s = time.perf_counter() - t_build
    quads = unfold(patches, flat, on_failure="report", **kw)
    ours, ours_solve = _time_ours(patches, flat, kw)
    base = ub.scipy_unfold(patches, flat)
    scipy_full, scipy_solve = _time_scipy(patches, flat)
    mix = collections.Counter(f"{p.n}" + ("s2" if p.sides == 2 else "") for p in patches)
    n_mix = " ".join(f"{k}:{v}" for k, v in sorted(mix.items()))
    ours_len = edge_length_error_pct(surface, patches, flat, _outlines_ours(quads))
    base_len = edge_length_error_pct(surface, patches, flat, _outlines_scipy(base))
    gap = angle_gap(patches, flat, quads, base)
    ours_figs = dict(patches=len(patches), corners=n_mix, paper_ms=PAPER_MS.get(name),
                     e_ang_ave_deg=quads.e_ang_ave_deg, e_ang_max_deg=quads.e_ang_max_deg,
                     e_area_pct=quads.e_area_pct, edge_len_err_max_pct=ours_len,
                     failures=len(quads.failures), newton_it_ave=quads.newton_iterations_ave)
    rows = [
        row("unfold", name, ours, SCIPY + ", whole stage", scipy_full, **ours_figs,
            baseline_e_ang_ave_deg=base.e_ang_ave_deg, baseline_e_ang_max_deg=base.e_ang_max_deg,
            baseline_e_area_pct=base.e_area_pct, baseline_edge_len_err_max_pct=base_len,
            baseline_failures=base.failures, omega_diff_max_rad=gap),
        row("unfold-solve", name, ours_solve, SCIPY + ", solver calls only", scipy_solve,
            patches=len(patches)),
    ]
    s = dict(model=name, patches=len(patches), corners=n_mix, ours_ms=ours * 1e3,
             ours_solve_ms=ours_solve * 1e3, scipy_ms=scipy_full * 1e3, scipy_solve_ms=scipy_solve * 1e3,
             paper_ms=PAPER_MS.get(name), build_s=build_s,
             ours=(quads.e_ang_ave_deg, quads.e_ang_max_deg, quads.e_area_pct, quads.e_area_pct, ours_len),
             scipy=(base.e_ang_ave_deg, base.e_ang_max_deg, base.e_area_pct, base.e_area_pct, base_len),
             gap=gap, fail=(len(quads.failures), base.failures))
    if HAVE_IGL:
        t0 = time.perf_counter()
        meshes = ub.build_meshes(surface, patches, target_vertices=MESH_VERTICES)
        mesh_s = time.perf_counter() - t0
        lscm = [ub.mesh_unfold(patches, meshes, "lscm", mesh_s) for _ in range(3)]
        lscm_s = float(np.median([r.seconds for r in lscm]))
        arap = ub.mesh_unfold(patches, meshes, "arap", mesh_s, arap_iterations=ARAP_ITERATIONS)
        for label, res, secs in ((f"libigl LSCM, ~{MESH_VERTICES}-vertex mesh per patch", lscm[0], lscm_s),
                                 (f"libigl ARAP ({ARAP_ITERATIONS} it., from LSCM), same meshes", arap,
                                  arap.seconds)):
            rows.append(row("unfold", name, ours, label, secs, patches=len(patches),
                            e_ang_ave_deg=quads.e_ang_ave_deg, e_ang_max_deg=quads.e_ang_max_deg,
                            e_area_pct=quads.e_area_pct, edge_len_err_max_pct=ours_len,
                            baseline_e_ang_ave_deg=res.e_ang_ave_deg, baseline_e_ang_max_deg=res.e_ang_max_deg,
                            baseline_e_ang_mesh_ave_deg=res.e_ang_disc_ave_deg,
                            baseline_e_ang_mesh_max_deg=res.e_ang_disc_max_deg,
                            baseline_e_area_pct=res.e_area_pct, baseline_e_area_exact_pct=res.e_area_exact_pct,
                            baseline_edge_len_err_max_pct=res.edge_len_err_max_pct,
                            baseline_edge_len_err_ave_pct=res.edge_len_err_ave_pct,
                            mesh_vertices_ave=res.vertices_ave, mesh_build_ms=mesh_s * 1e3,
                            mesh_area_err_pct=res.mesh_area_err_pct, flipped_triangles=res.flipped))
        s.update(lscm_ms=lscm_s * 1e3, arap_ms=arap.seconds * 1e3, mesh_ms=mesh_s * 1e3,
                 lscm=(lscm[0].e_ang_ave_deg, lscm[0].e_ang_max_deg, lscm[0].e_area_pct,
                       lscm[0].e_area_exact_pct, lscm[0].edge_len_err_max_pct),
                 arap=(arap.e_ang_ave_deg, arap.e_ang_max_deg, arap.e_area_pct, arap.e_area_exact_pct,
                       arap.edge_len_err_max_pct))
    summary.append(s)
    return rows


# ---------------------------------------------------------------- the cyclide grid

def _grid_mesh(surface, u0, u1, v0, v1, n):
    U, V = np.meshgrid(np.linspace(u0, u1, n), np.linspace(v0, v1, n), indexing="xy")
    X = surface.points(U.ravel(), V.ravel())
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]]).astype(np.int64)
    corners = [idx[0, 0], idx[0, -1], idx[-1, -1], idx[-1, 0]]
    sides = [idx[0, :], idx[:, -1], idx[-1, ::-1], idx[::-1, 0]]     # counter-clockwise in (u, v)
    return X, F, corners, sides


def _corner_angle(P, sides, k):
    """Angle at corner k between the first segment of side k and the last segment of side k-1."""
    s_out, s_in = sides[k], sides[k - 1]
    a = P[s_out[1]] - P[s_out[0]]
    b = P[s_in[-2]] - P[s_in[-1]]
    return math.atan2(np.linalg.norm(np.cross(np.pad(a, (0, 3 - len(a))), np.pad(b, (0, 3 - len(b))))), a @ b)


def _grid_mesh_baseline(method: str, surface, cells, n: int):
    errs, a2, a3, len_err = [], 0.0, 0.0, []
    t0 = time.perf_counter()
    results = []
    for (u0, u1, v0, v1) in cells:
        X, F, corners, sides = _grid_mesh(surface, u0, u1, v0, v1, n)
        ring = np.concatenate([s[:-1] for s in sides])            # corner 1 at len(side 0) - 1
        uv = ub.flatten_mesh(X, F, ring, [0, len(sides[0]) - 1], method, ARAP_ITERATIONS)
        results.append((X, F, sides, uv))
    seconds = time.perf_counter() - t0
    for X, F, sides, uv in results:
        for k in range(4):
            errs.append(abs(math.degrees(_corner_angle(uv, sides, k) - _corner_angle(X, sides, k))))
        A2, A3 = np.abs(ub.tri_area(uv, F)).sum(), ub.tri_area(X, F).sum()
        a2 += A2
        a3 += A3
        for s in sides:
            l2 = np.linalg.norm(np.diff(uv[s], axis=0), axis=1).sum()
            l3 = np.linalg.norm(np.diff(X[s], axis=0), axis=1).sum()
            len_err.append(abs(l2 - l3) / l3)
    errs = np.array(errs)
    return seconds, {"e_ang_ave_deg": float(errs.mean()), "e_ang_max_deg": float(errs.max()),
                     "e_area_pct": float(abs(a2 - a3) / a3 * 100), "edge_len_err_max": float(max(len_err))}


def _grid_rows(summary: list) -> list[dict]:
    surface, us, vs, patches, flat = _grid_model()
    quads = unfold(patches, flat)
    ours, ours_solve = _time_ours(patches, flat, {}, repeat=21)
    # edge-length error of ours: the polygon sides against the flattened chords (the curves are
    # placed rigidly on them, and the flattened lengths equal the 3D ones, tests/test_flatten.py)
    ours_len = 0.0
    for p, q in zip(patches, quads.quads):
        sides = np.linalg.norm(np.roll(q.corners, -1, 0) - q.corners, axis=1)
        chords = np.linalg.norm(flat.chord[[flat.row(e.id) for e, _ in p.edges]], axis=1)
        ours_len = max(ours_len, float(np.max(np.abs(sides - chords) / chords)))

    base = ub.scipy_unfold(patches, flat)
    theta_gap = max(abs(b.psi[0] - float(q.omega[0] - ub.prepare(p, flat).delta[0]))
                    for p, b, q in zip(patches, base.quads, quads.quads))
    scipy_full, scipy_solve = _time_scipy(patches, flat)
    figures = {"patches": len(patches), "paper_ms": PAPER_MS[MODEL], "e_ang_ave_deg": quads.e_ang_ave_deg,
               "e_ang_max_deg": quads.e_ang_max_deg, "e_area_pct": quads.e_area_pct,
               "newton_it_ave": quads.newton_iterations_ave}
    rows = [
        row("unfold", MODEL, ours, "scipy minimize_scalar per patch (full)", scipy_full, **figures,
            baseline_e_ang_ave_deg=base.e_ang_ave_deg, baseline_e_ang_max_deg=base.e_ang_max_deg,
            baseline_e_area_pct=base.e_area_pct, theta0_diff=float(theta_gap)),
        row("unfold-solve", MODEL, ours_solve, "scipy minimize_scalar per patch (solve)", scipy_solve),
    ]
    s = dict(model=MODEL, patches=len(patches), corners=f"4:{len(patches)}", ours_ms=ours * 1e3,
             ours_solve_ms=ours_solve * 1e3, scipy_ms=scipy_full * 1e3, scipy_solve_ms=scipy_solve * 1e3,
             paper_ms=PAPER_MS[MODEL],
             ours=(quads.e_ang_ave_deg, quads.e_ang_max_deg, quads.e_area_pct, quads.e_area_pct,
                   edge_length_error_pct(surface, patches, flat, _outlines_ours(quads))),
             scipy=(base.e_ang_ave_deg, base.e_ang_max_deg, base.e_area_pct, base.e_area_pct,
                    edge_length_error_pct(surface, patches, flat, _outlines_scipy(base))),
             gap=angle_gap(patches, flat, quads, base), fail=(len(quads.failures), base.failures))
    summary.append(s)
    du, dv = 2 * np.pi / len(us), 2 * np.pi / len(vs)
    cells = [(u, u + du, v, v + dv) for v in vs for u in us]
    if not HAVE_IGL:   # optional: pip install libigl
        print("bench_unfold: libigl not installed, mesh baselines skipped", file=sys.stderr)
        return rows
    for method in ("lscm", "arap"):
        for n in (9, 17):
            secs, figs = _grid_mesh_baseline(method, surface, cells, n)
            rows.append(row("unfold", MODEL, ours, f"libigl {method.upper()} {n}x{n} grid per patch", secs,
                            e_ang_max_deg=quads.e_ang_max_deg, e_area_pct=quads.e_area_pct,
                            edge_len_err_max=ours_len,
                            **{f"baseline_{k}": v for k, v in figs.items()}))
            if n == 17:
                s[f"{method}_ms"] = secs * 1e3
                s[method] = (figs["e_ang_ave_deg"], figs["e_ang_max_deg"], figs["e_area_pct"], None,
                             figs["edge_len_err_max"] * 100.0)
    return rows


# ---------------------------------------------------------------- summary table

def _f(x, spec=".3g"):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def summary_table(summary: list) -> str:
    """Two plain-text tables: times (ms) and error figures per model."""
    t_head = ["model", "patches", "corners", "ours ms", "scipy ms", "speedup", f">={GOAL:g}x",
              "ours solve ms", "scipy solve ms", "solve speedup", "LSCM ms", "ARAP ms", "mesh build ms",
              "paper ms"]
    t_rows = []
    for s in summary:
        speedup = s["scipy_ms"] / s["ours_ms"]
        t_rows.append([s["model"], str(s["patches"]), s["corners"], _f(s["ours_ms"]), _f(s["scipy_ms"]),
                       _f(speedup, ".1f") + "x", "yes" if speedup >= GOAL else "NO", _f(s["ours_solve_ms"]),
                       _f(s["scipy_solve_ms"]), _f(s["scipy_solve_ms"] / s["ours_solve_ms"], ".1f") + "x",
                       _f(s.get("lscm_ms")), _f(s.get("arap_ms")), _f(s.get("mesh_ms")), _f(s["paper_ms"])])
    e_head = ["model", "method", "E_Ang ave deg", "E_Ang max deg", "E_Area %", "E_Area exact %",
              "edge len err max %", "failures"]
    notes = ("corners: N:count of patches with N corners (4s2: two-sided, split into 4). speedup: "
             "scipy ms / ours ms, whole stage; solve: the solver calls alone (ours: solve_ms).\n"
             "E_Area %: against the exact patch areas (ours, scipy) or the meshes' own 3D area (LSCM, "
             "ARAP; exact: against the exact patch areas). edge len err: per edge, 2D boundary polyline "
             "against the 3D polyline of the same samples, worst.")
    e_rows = []
    for s in summary:
        for key, label in (("ours", "ours"), ("scipy", "scipy"), ("lscm", "LSCM"), ("arap", "ARAP")):
            if key not in s:
                continue
            a, m, ar, ax, le = s[key]
            fail = {"ours": s["fail"][0], "scipy": s["fail"][1]}.get(key)
            name = s["model"] if key == "ours" else ""
            if key == "scipy":
                label = f"scipy (|d omega| <= {s['gap']:.1e} rad)"
            if key in ("lscm", "arap") and s["model"] == MODEL:
                label += " 17x17 grid (vs discrete 3D angles)"
            e_rows.append([name, label, _f(a, ".4f"), _f(m, ".4f"), _f(ar, ".4f"), _f(ax, ".4f"),
                           _f(le, ".4f"), _f(fail, "d")])
    return _text(t_head, t_rows) + "\n\n" + _text(e_head, e_rows) + "\n" + notes


def _text(head, rows):
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths)), *(fmt.format(*r) for r in rows)])


# ---------------------------------------------------------------- run

def run(models=CONFIGS) -> list[dict]:
    summary: list = []
    rows = _grid_rows(summary)
    for name in models:
        print(f"bench_unfold: {name} ...", file=sys.stderr, flush=True)
        rows += _model_rows(name, summary)
    print("\nunfold stage, all patches of each model (median wall times; speedup = scipy / ours)\n"
          + summary_table(summary) + "\n", file=sys.stderr, flush=True)
    return rows


if __name__ == "__main__":
    import json
    for r in run(sys.argv[1:] or CONFIGS):
        print(json.dumps(r))
