"""Tracing the nets of lines of curvature: our vectorised DP5(4) against scipy's solve_ivp.

For the ellipsoid (paper's 182-patch net) and the hood (configs/hood.yaml) the net is built
once with `build_net`; then the same seeds are traced

- ours: every line at once, `Tracer.trace` (forward and backward fronts, closing by eq. 2,
  boundary location, chart switches);
- baseline: scipy.integrate.solve_ivp (RK45) line by line and direction by direction, same
  direction field, same tolerance (our local error bound in mm turned into solve_ivp's atol in
  parameter units with the median metric speed, rtol 1e-12), terminal events on the domain
  boundary and on chart quality (switching charts at the ellipsoid's poles), each front
  integrated for the arc length our fronts needed (the baseline is told where loops close),
  and sampled from its dense output as densely as ours: the same product, a dense polyline.

Accuracy, reported for both: ellipsoid - largest spread of the constant ellipsoidal coordinate
along a line / (a^2 - c^2) (closed form); hood - largest distance (mm) of the lines' end points
on the boundary from those of a reference trace at tolerance 1e-12 (the error accumulated over
the whole line). The row `net` times the whole `build_net` (seeding included).
"""
from __future__ import annotations

import time

import numpy as np

from bench.common import median_seconds, row

TOLERANCE = 1e-9


def _models():
    from pipeline.config import NetConfig, load_config
    from pipeline.geometry.analytic import Ellipsoid
    from pipeline.surfaces import surface_stage
    models = [("ellipsoid a=80 b=60 c=40", Ellipsoid(80.0, 60.0, 40.0),
               NetConfig(rows=10, cols=20, min_interval=0.5, tolerance=TOLERANCE))]
    try:
        cfg, _ = load_config("hood.yaml")
        hood = surface_stage(cfg).surface
        models.append(("hood", hood, NetConfig(rows=9, cols=12, min_interval=0.5, tolerance=TOLERANCE)))
    except Exception as exc:  # the hood's control net or fairing not available
        print(f"bench_tracing: hood skipped ({exc})")
    return models


def _ellipsoid_spread(lines) -> float:
    A, B, C = 80.0 ** 2, 60.0 ** 2, 40.0 ** 2
    worst = 0.0
    for xyz in lines:
        x, y, z = xyz.T
        s1 = A + B + C - np.einsum("ij,ij->i", xyz, xyz)
        s2 = A * B + B * C + C * A - x * x * (B + C) - y * y * (A + C) - z * z * (A + B)
        disc = np.sqrt(np.maximum(s1 * s1 - 4 * s2, 0))
        u, v = 0.5 * (s1 - disc), 0.5 * (s1 + disc)
        worst = max(worst, min(np.ptp(u), np.ptp(v)) / (A - C))
    return worst


def _end_error(reference, lines) -> float:
    """Largest distance (mm) between the end points of `lines` and of the reference lines: the
    global error accumulated from the seed to the boundary (the ends are located exactly)."""
    return max(float(max(np.linalg.norm(ref[0] - xyz[0]), np.linalg.norm(ref[-1] - xyz[-1])))
               for ref, xyz in zip(reference, lines))


class _Baseline:
    """solve_ivp line by line on the same direction field (one point per call)."""

    def __init__(self, tracer):
        from pipeline.tracing import field
        self.tracer, self.field = tracer, field
        self.atlas = tracer.atlas
        surface = tracer.surface
        uu, vv = surface.grid(24, 24)
        der = surface.evaluate(uu.ravel(), vv.ravel(), order=1)
        speed = np.nanmedian(np.concatenate([np.linalg.norm(der.r_u, axis=1), np.linalg.norm(der.r_v, axis=1)]))
        self.atol = tracer.atol / speed
        self.surface = surface
        self.sample = tracer.tol.sample_step * tracer.diag

    def front(self, chart, y0, sgn, t0, length):
        """Points (k, 3) of one front of arc length `length` (mm) from y0 in chart."""
        from scipy.integrate import solve_ivp
        surface, atlas, field = self.surface, self.atlas, self.field
        sg = np.array([sgn])
        ref = [t0.copy()]
        pts = []
        s0 = 0.0
        ch = np.array([chart])
        y = np.asarray(y0, float)
        dom = surface.domain

        def rhs(s, yy):
            f = field(atlas, ch, yy[None, :], sg, ref[0][None, :])
            ref[0] = f.t[0]
            return f.d[0]

        events = []
        if atlas.multi:
            def pole(s, yy):
                return atlas.quality(ch, yy[None, :])[0] - 0.5
            pole.terminal, pole.direction = True, -1
            events.append(pole)
        else:
            for k, (lo, hi) in enumerate(((dom.u0, dom.u1), (dom.v0, dom.v1))):
                if surface.periodic[k]:
                    continue
                for bound, sign in ((lo, 1.0), (hi, -1.0)):
                    def hit(s, yy, k=k, bound=bound, sign=sign):
                        return sign * (yy[k] - bound)
                    hit.terminal, hit.direction = True, -1
                    events.append(hit)
        while s0 < length * (1 - 1e-12):
            sol = solve_ivp(rhs, (s0, length), y, method="RK45", rtol=1e-12, atol=self.atol,
                            events=events or None, first_step=min(1.0, length - s0),
                            dense_output=True)
            # the same product as ours: a polyline sampled at most `sample_step` apart
            s1 = float(sol.t[-1])
            ss = np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / self.sample)) + 1))
            yy = sol.sol(ss).T
            pts.append(atlas.points(np.full(len(yy), ch[0]), yy))
            if sol.status != 1:
                break
            s0, y = float(sol.t[-1]), sol.y[:, -1]
            if not atlas.multi:
                break                      # the boundary
            xyz = atlas.points(ch, y[None, :])
            c, yn = atlas.best_chart(xyz)
            ch, y = c, yn[0]
        return np.concatenate(pts)

    def lines(self, seeds, families, half_lengths):
        out = []
        tr = self.tracer
        for seed, fam, (lb, lf) in zip(seeds, families, half_lengths):
            sgn = float(tr.labels[fam])
            xyz = self.surface.points(seed[:1], seed[1:])
            if self.atlas.multi:
                chart, y = self.atlas.best_chart(xyz)
            else:
                chart, y = np.zeros(1, int), seed[None, :]
            f0 = self.field(self.atlas, chart, y, np.array([sgn]), None)
            fwd = self.front(int(chart[0]), y[0], sgn, f0.t[0], lf)
            bwd = self.front(int(chart[0]), y[0], sgn, -f0.t[0], lb)
            out.append(np.concatenate([bwd[::-1], fwd]))
        return out


def _half_lengths(lines):
    """Arc lengths of the backward and forward halves of traced lines (split at their seeds)."""
    out = []
    for ln in lines:
        s = ln.arclength()
        i = int(np.argmin(np.linalg.norm(ln.uv - np.asarray(ln.seed), axis=1)))
        out.append((s[i], s[-1] - s[i]))
    return out


def _case(model, surface, cfg) -> list[dict]:
    from pipeline.tracing import Tracer, build_net
    t0 = time.perf_counter()
    net = build_net(surface, cfg)
    net_seconds = time.perf_counter() - t0
    seeds = np.array([ln.seed for ln in net.lines])
    families = [ln.family for ln in net.lines]
    tracer = Tracer(surface, tolerance=cfg.tolerance)
    ours = median_seconds(lambda: tracer.trace(seeds, families), repeat=3)
    lines = tracer.trace(seeds, families)
    base = _Baseline(tracer)
    t0 = time.perf_counter()
    base_lines = base.lines(seeds, families, _half_lengths(lines))
    base_seconds = time.perf_counter() - t0
    if model.startswith("ellipsoid"):
        acc_ours, acc_base = _ellipsoid_spread([ln.xyz for ln in lines]), _ellipsoid_spread(base_lines)
        acc = dict(confocal_spread_ours=acc_ours, confocal_spread_baseline=acc_base)
    else:
        ref = Tracer(surface, tolerance=1e-12).trace(seeds, families)
        acc = dict(end_error_mm_ours=_end_error([r.xyz for r in ref], [ln.xyz for ln in lines]),
                   end_error_mm_baseline=_end_error([r.xyz for r in ref], base_lines))
    return [row("tracing", model, ours, baseline="scipy solve_ivp RK45 line by line",
                baseline_seconds=base_seconds, lines=len(lines), tolerance=cfg.tolerance, **acc),
            row("net", model, net_seconds, lines=len(net.lines),
                rows_cols=f"{cfg.rows}x{cfg.cols}")]


def run() -> list[dict]:
    rows = []
    for model, surface, cfg in _models():
        rows.extend(_case(model, surface, cfg))
    return rows
