"""Nets of lines of curvature from closed forms, independent of the tracer (mm, radians).

Each builder returns (surface, net, truth): the project's `Surface`, a `pipeline.net.Net` (its
lines sampled from the closed forms, closed ones repeating their first sample at the end as
the tracer does), and a dict of expected figures computed here from the closed forms only
(DESIGN.md, Ground truth):

- `cyclide_net`: ring Dupin cyclide, circles u = 2 pi i / m and v = 2 pi j / n: m n four-sided
  patches on a torus (V - E + F = 0).
- `ellipsoid_net`: confocal lines from ellipsoidal coordinates, 2 p + 1 lines circling the z
  axis (one the ellipse z = 0) and 2 q circling the x axis: F = 2 (2p+1)(2q) + 2, four of them
  two-sided (the lenses at the umbilics u = v = B).
- `paraboloid_net`: z = x y / c with asinh(x/c) +- asinh(y/c) = const clipped to the square;
  in X = asinh(x/c), Y = asinh(y/c) the lines are straight diagonals of a square, so the
  expected faces and their numbers of sides come from shapely's polygonize of that picture.
- `bspline_net`: a synthetic net on the bicubic bump of the catalogue: wavy iso-lines, a line
  ending in the interior (a T-junction), two lines ending at their crossing (an L, a reflex
  corner), and two lines that bound nothing.
"""
from __future__ import annotations

import math
import numpy as np
from scipy.special import ellipeinc, ellipkinc

from pipeline.net import Line as NetLine
from pipeline.net import Net as NetNet

TWO_PI = 2.0 * math.pi


def Line(family: str, closed: bool, uv, xyz, ends=None) -> NetLine:
    """A `pipeline.net.Line`; closed lines get their first sample repeated at the end (the
    tracer's convention), open ones end on the boundary unless `ends` says otherwise."""
    uv, xyz = np.asarray(uv, float), np.asarray(xyz, float)
    if closed:
        uv, xyz = np.vstack([uv, uv[:1]]), np.vstack([xyz, xyz[:1]])
        ends = ("closed", "closed")
    return NetLine(family=family, closed=closed, uv=uv, xyz=xyz, ends=ends or ("boundary", "boundary"))


def Net(lines, umbilics_xyz=None) -> NetNet:
    """A `pipeline.net.Net` of `lines` (umbilics (k, 3) mm, optional)."""
    umb = np.zeros((0, 3)) if umbilics_xyz is None else np.asarray(umbilics_xyz, float)
    return NetNet(tuple(lines), np.full((len(umb), 2), np.nan), umb)


# ---------------------------------------------------------------- ring Dupin cyclide

def cyclide_point(a: float, b: float, mu: float, u, v) -> np.ndarray:
    """DESIGN.md closed form (its c is our sqrt(a^2 - b^2)); (n, 3) mm."""
    c = math.sqrt(a * a - b * b)
    u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
    cu, su, cv, sv = np.cos(u), np.sin(u), np.cos(v), np.sin(v)
    den = a - c * cu * cv
    x = (mu * (c - a * cu * cv) + b * b * cu) / den
    y = b * su * (a - mu * cv) / den
    z = b * sv * (c * cu - mu) / den
    return np.stack([x, y, z], -1)


def cyclide_area(a: float, b: float, mu: float, n: int = 400) -> float:
    """Area by the periodic trapezoid rule (spectral) with central differences (step 1e-5)."""
    t = np.arange(n) * TWO_PI / n
    uu, vv = np.meshgrid(t, t, indexing="ij")
    h = 1e-5
    ru = (cyclide_point(a, b, mu, uu + h, vv) - cyclide_point(a, b, mu, uu - h, vv)) / (2 * h)
    rv = (cyclide_point(a, b, mu, uu, vv + h) - cyclide_point(a, b, mu, uu, vv - h)) / (2 * h)
    return float(np.linalg.norm(np.cross(ru, rv), axis=-1).sum() * (TWO_PI / n) ** 2)


def cyclide_net(a: float = 100.0, b: float = 95.0, mu: float = 60.0, m: int = 16, n: int = 14,
                samples: int = 560, phase: float = 0.0):
    from pipeline.geometry.analytic import DupinCyclide
    surface = DupinCyclide(a, b, mu)
    t = np.arange(samples) * TWO_PI / samples
    lines = []
    for i in range(m):
        u = TWO_PI * i / m + phase
        uv = np.column_stack([np.full(samples, u), t])
        lines.append(Line("max", True, uv, cyclide_point(a, b, mu, uv[:, 0], uv[:, 1])))
    for j in range(n):
        v = TWO_PI * j / n + phase
        uv = np.column_stack([t, np.full(samples, v)])
        lines.append(Line("min", True, uv, cyclide_point(a, b, mu, uv[:, 0], uv[:, 1])))
    truth = {"faces": m * n, "vertices": m * n, "edges": 2 * m * n, "euler": 0,
             "by_sides": {"4": m * n}, "area": cyclide_area(a, b, mu)}
    return surface, Net(lines), truth


# ---------------------------------------------------------------- ellipsoid

def ellipsoid_area(a: float, b: float, c: float) -> float:
    """Closed form for a > b > c with incomplete elliptic integrals (Legendre)."""
    phi = math.acos(c / a)
    m = a * a * (b * b - c * c) / (b * b * (a * a - c * c))
    s = math.sin(phi)
    return 2 * math.pi * c * c + 2 * math.pi * a * b / s * (ellipeinc(phi, m) * s * s
                                                            + ellipkinc(phi, m) * (1 - s * s))


def _z_chart_uv(xyz: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    u = np.mod(np.arctan2(xyz[:, 1] / b, xyz[:, 0] / a), TWO_PI)
    v = np.arctan2(xyz[:, 2] / c, np.hypot(xyz[:, 0] / a, xyz[:, 1] / b))
    return np.column_stack([u, v])


def ellipsoid_net(a: float = 80.0, b: float = 60.0, c: float = 40.0, p: int = 4, q: int = 5,
                  samples: int = 720, halves: bool = False):
    """Ellipsoidal coordinates C < u < B < v < A (A = a^2, ...); u-lines circle z, v-lines x.

    halves=True keeps only the z > 0 component of each u-line (and the ellipse z = 0) and the
    x > 0 component of each v-line: V = 2 (p + 1) q crossings, F = V + 2, and one face then
    contains a pole of both charts.
    """
    from pipeline.geometry.analytic import Ellipsoid
    A, B, C = a * a, b * b, c * c
    t = np.arange(samples) * TWO_PI / samples
    lines = []
    us = [C + (B - C) * k / (p + 0.5) for k in range(p + 1)]
    for k, u in enumerate(us):
        # v = B cos^2 t + A sin^2 t runs over [B, A]
        x = np.sqrt(A * (A - u) / (A - C)) * np.cos(t)
        y = np.sqrt(B * (B - u) / (B - C)) * np.sin(t)
        vv = B + (A - B) * np.sin(t) ** 2
        zabs = np.sqrt(np.maximum(C * (u - C) * (vv - C) / ((A - C) * (B - C)), 0.0))
        for sign in ((1.0,) if k == 0 or halves else (1.0, -1.0)):
            xyz = np.column_stack([x, y, sign * zabs])
            lines.append(Line("max", True, _z_chart_uv(xyz, a, b, c), xyz))
    vs = [B + (A - B) * (k - 0.5) / q for k in range(1, q + 1)]
    for v in vs:
        # u = C cos^2 t + B sin^2 t runs over [C, B]
        y = np.sqrt(B * (v - B) / (A - B)) * np.cos(t)
        z = np.sqrt(C * (v - C) / (A - C)) * np.sin(t)
        uu = C + (B - C) * np.sin(t) ** 2
        xabs = np.sqrt(A * (A - uu) * (A - v) / ((A - B) * (A - C)))
        for sign in ((1.0,) if halves else (1.0, -1.0)):
            xyz = np.column_stack([sign * xabs, y, z])
            lines.append(Line("min", True, _z_chart_uv(xyz, a, b, c), xyz))
    n1, n2 = (p + 1, q) if halves else (2 * p + 1, 2 * q)
    umb = np.array([[sx * a * math.sqrt((A - B) / (A - C)), 0.0, sz * c * math.sqrt((B - C) / (A - C))]
                    for sx in (1, -1) for sz in (1, -1)])
    V = 2 * n1 * n2
    truth = {"vertices": V, "edges": 2 * V, "faces": V + 2, "euler": 2,
             "by_sides": None if halves else {"2": 4, "4": V - 2},
             "area": ellipsoid_area(a, b, c), "umbilics": umb}
    return Ellipsoid(a, b, c), Net(lines, umb), truth


# ---------------------------------------------------------------- hyperbolic paraboloid

def paraboloid_area(c: float, hw: float, n: int = 96) -> float:
    """Gauss-Legendre on sqrt(1 + (x^2 + y^2) / c^2) over the square."""
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = x * hw, w * hw
    xx, yy = np.meshgrid(x, x)
    return float(w @ np.sqrt(1 + (xx ** 2 + yy ** 2) / c ** 2) @ w)


def _diagonal_faces(alphas, betas, xm: float) -> dict[str, int]:
    """Faces of the lines X + Y = alpha, X - Y = beta clipped to [-xm, xm]^2, by sides (shapely)."""
    from shapely.geometry import LineString, box
    from shapely.ops import polygonize, unary_union
    geoms = [box(-xm, -xm, xm, xm).exterior]
    big = 4 * xm
    for a in alphas:
        geoms.append(LineString([(-big, a + big), (big, a - big)]).intersection(box(-xm, -xm, xm, xm)))
    for bt in betas:
        geoms.append(LineString([(-big, -big - bt), (big, big - bt)]).intersection(box(-xm, -xm, xm, xm)))
    counts: dict[str, int] = {}
    for poly in polygonize(unary_union(geoms)):
        k = str(len(poly.exterior.coords) - 1)
        counts[k] = counts.get(k, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: int(kv[0])))


def paraboloid_net(c: float = 100.0, hw: float = 100.0, n_plus: int = 10, n_minus: int = 10,
                   spacing_mm: float = 0.5, shift: float = 0.0):
    """Lines asinh(x/c) + asinh(y/c) = alpha ("max") and asinh(x/c) - asinh(y/c) = beta ("min")."""
    from pipeline.geometry.analytic import HyperbolicParaboloid
    xm = math.asinh(hw / c)
    # values avoid +-2 xm and, for even counts, 0, where a line would run through a corner of
    # the square (odd counts: the middle line does unless shifted)
    alphas = [2 * xm * (i + 0.5 - n_plus / 2) / (n_plus / 2 + 0.2) + shift for i in range(n_plus)]
    betas = [2 * xm * (i + 0.5 - n_minus / 2) / (n_minus / 2 + 0.2) - shift for i in range(n_minus)]
    lines = []
    for fam, vals, sgn in (("max", alphas, 1.0), ("min", betas, -1.0)):
        for al in vals:
            # X in [lo, hi] with Y = sgn (al - X) in [-xm, xm]
            lo, hi = max(-xm, al - xm), min(xm, al + xm)
            n = max(8, int(math.ceil(2 * c * math.cosh(xm) * (hi - lo) / spacing_mm)))
            X = np.linspace(lo, hi, n)
            Y = sgn * (al - X)
            x, y = c * np.sinh(X), c * np.sinh(Y)
            x, y = np.clip(x, -hw, hw), np.clip(y, -hw, hw)
            xyz = np.column_stack([x, y, x * y / c])
            lines.append(Line(fam, False, np.column_stack([x, y]), xyz))
    by_sides = _diagonal_faces(alphas, betas, xm)
    cross = sum(1 for a in alphas for bt in betas if abs(a + bt) < 2 * xm and abs(a - bt) < 2 * xm)
    truth = {"faces": 1 + n_plus + n_minus + cross, "crossings": cross, "euler": 1,
             "by_sides": by_sides, "area": paraboloid_area(c, hw), "alphas": alphas, "betas": betas}
    return HyperbolicParaboloid(c, hw), Net(lines), truth


# ---------------------------------------------------------------- B-spline, synthetic

def bspline_surface():
    from pipeline.geometry.bspline import BSplineSurface
    s = np.linspace(-50.0, 50.0, 6)
    xx, yy = np.meshgrid(s, s, indexing="ij")
    zz = 20.0 * np.exp(-(xx ** 2 + yy ** 2) / 2500.0) + 0.004 * xx * yy
    return BSplineSurface.uniform(np.stack([xx, yy, zz], -1), degree=(3, 3), name="bspline_bump")


def bspline_net(samples_per_unit: int = 400):
    """Synthetic net on the unit-square bump: 4 wavy max lines v = c + 0.03 sin(2 pi u), 5 wavy
    min lines u = d + 0.03 sin(2 pi v), boundary to boundary; plus
    - a min line u = 0.45 from v = 0 up to v = 0.5 (dangling): T-junction at the max line near
      v = 0.4, +2 faces, the face above gets a pi corner (5 sides);
    - max line v = 0.9 from u = 1 to 0.8 and min line u = 0.82 from v = 1 to 0.85, both
      dangling past their crossing: an L, +2 faces, one of them 6-sided with a reflex corner;
    - a min line u = 0.25, v in [0.45, 0.55] crossing nothing, and a min line u = 0.65,
      v in [0.3, 0.5] crossing one max line: both bound nothing and are left out.
    """
    surface = bspline_surface()
    amp = 0.03

    def line(fam, a, b, n, fn):
        t = np.linspace(a, b, n)
        uv = fn(t)
        on = [bool(np.any(np.isclose(p, 0.0) | np.isclose(p, 1.0))) for p in uv[[0, -1]]]
        ends = tuple("boundary" if o else "umbilic" for o in on)
        return Line(fam, False, uv, surface.points(uv[:, 0], uv[:, 1]), ends=ends)

    lines = []
    n = samples_per_unit
    for c in (0.2, 0.4, 0.6, 0.8):
        lines.append(line("max", 0.0, 1.0, n,
                          lambda t, c=c: np.column_stack([t, c + amp * np.sin(TWO_PI * t)])))
    for d in (0.15, 0.35, 0.55, 0.75, 0.9):
        lines.append(line("min", 0.0, 1.0, n,
                          lambda t, d=d: np.column_stack([d + amp * np.sin(TWO_PI * t), t])))
    lines.append(line("min", 0.0, 0.5, n // 2, lambda t: np.column_stack([np.full_like(t, 0.45), t])))
    lines.append(line("max", 1.0, 0.8, n // 5, lambda t: np.column_stack([t, np.full_like(t, 0.9)])))
    lines.append(line("min", 1.0, 0.85, n // 6, lambda t: np.column_stack([np.full_like(t, 0.82), t])))
    lines.append(line("min", 0.45, 0.55, n // 10, lambda t: np.column_stack([np.full_like(t, 0.25), t])))
    lines.append(line("min", 0.3, 0.5, n // 5, lambda t: np.column_stack([np.full_like(t, 0.65), t])))
    truth = {"faces": 34, "euler": 1, "by_sides": {"4": 32, "5": 1, "6": 1},
             "dropped": (12, 13), "area": surface.area(128)}
    return surface, Net(lines), truth
