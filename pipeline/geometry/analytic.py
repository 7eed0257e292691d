"""Analytic surfaces with exact derivatives up to third order: ellipsoid, hyperbolic paraboloid
(over a square bounded by rulings, or over a rectangle of lines of curvature), ring Dupin cyclide.

Units: model space in mm; the ellipsoid and cyclide parameters (u, v) are angles in radians,
the hyperbolic paraboloid's (u, v) are its x and y in mm, or, over lines of curvature, its
dimensionless principal parameters (a, b). Axes are right-handed; each class documents which way
its normal r_u x r_v points.

Every trigonometric surface here is a quotient (or plain sum) of terms coef * f(u) * g(v) with
f, g in {1, cos, sin}, so all partial derivatives come from the cycle
cos -> -sin -> -cos -> sin, and quotients from the Leibniz rule (see `_quotient`).
"""
from __future__ import annotations

import math
from math import comb

import numpy as np

from .surface import Derivatives, Domain, Surface

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi

# multi-indices (i, j) = (d/du order, d/dv order) of each Derivatives field
_FIELDS = {(0, 0): "r", (1, 0): "r_u", (0, 1): "r_v",
           (2, 0): "r_uu", (1, 1): "r_uv", (0, 2): "r_vv",
           (3, 0): "r_uuu", (2, 1): "r_uuv", (1, 2): "r_uvv", (0, 3): "r_vvv"}


def _indices(order: int) -> list[tuple[int, int]]:
    """Multi-indices (i, j) with i + j <= order, lowest total order first."""
    return [ij for ij in _FIELDS if sum(ij) <= order]


def _pack(values: dict[tuple[int, int], np.ndarray]) -> Derivatives:
    """Derivatives from (3, n) arrays keyed by multi-index.

    Work is done on (3, n) buffers (contiguous rows are ~3x faster to fill than the columns
    of an (n, 3) array); the fields are their transposes: (n, 3) views in Fortran order.
    """
    return Derivatives(**{_FIELDS[ij]: arr.T for ij, arr in values.items()})


# k-th derivative of cos and sin as (sign, cos-or-sin), k = 0..3
_D_TRIG = {"c": ((1.0, "c"), (-1.0, "s"), (-1.0, "c"), (1.0, "s")),
           "s": ((1.0, "s"), (1.0, "c"), (-1.0, "s"), (-1.0, "c"))}


class _TrigProducts:
    """Partial derivatives of products f(u) g(v), f, g in {"1", "c", "s"} (1, cos, sin), at 1-D arrays.

    Every such derivative is +- one of the nine products of {1, cos u, sin u} and
    {1, cos v, sin v}; each product array is computed once per evaluation and cached.
    """

    def __init__(self, u: np.ndarray, v: np.ndarray):
        self.n = u.shape[0]
        self._u = {"c": np.cos(u), "s": np.sin(u)}
        self._v = {"c": np.cos(v), "s": np.sin(v)}
        self._cache: dict[tuple[str, str], np.ndarray] = {}

    def d(self, f: str, g: str, i: int, j: int) -> tuple[float, np.ndarray | None]:
        """(sign, array) with d^(i+j)/du^i dv^j [f(u) g(v)] = sign * array; (0, None) if zero."""
        if (f == "1" and i) or (g == "1" and j):
            return 0.0, None
        su, fu = _D_TRIG[f][i % 4] if f != "1" else (1.0, "1")
        sv, gv = _D_TRIG[g][j % 4] if g != "1" else (1.0, "1")
        key = (fu, gv)
        if key not in self._cache:
            if fu == "1" and gv == "1":
                self._cache[key] = np.ones(self.n)
            elif fu == "1":
                self._cache[key] = self._v[gv]
            elif gv == "1":
                self._cache[key] = self._u[fu]
            else:
                self._cache[key] = self._u[fu] * self._v[gv]
        return su * sv, self._cache[key]


def _trig_poly(terms, tp: _TrigProducts, i: int, j: int, out: np.ndarray | None = None) -> np.ndarray:
    """d^(i+j)/du^i dv^j of sum(coef * f(u) * g(v)) over `terms` = [(coef, f, g), ...]; (n,).

    Written into `out` (any (n,) view, e.g. a row of a (3, n) buffer) when given.
    """
    out = np.empty(tp.n) if out is None else out
    first, scratch = True, None
    for coef, f, g in terms:
        sign, arr = tp.d(f, g, i, j)
        if arr is None:
            continue
        if first:
            np.multiply(arr, sign * coef, out=out)
            first = False
        else:
            scratch = np.empty(tp.n) if scratch is None else scratch
            np.multiply(arr, sign * coef, out=scratch)
            out += scratch
    if first:
        out[...] = 0.0
    return out


def _quotient(num: dict, den: dict, order: int) -> dict:
    """Derivatives of r = N / D from those of N ((3, n)) and D ((n,)), by the Leibniz rule.

    (r D)_a = N_a  =>  r_a = (N_a - sum_{b < a} C(a, b) r_b D_(a-b)) / D, with
    C(a, b) = C(i, bi) C(j, bj) for multi-indices a = (i, j), b = (bi, bj) componentwise <= a.
    """
    inv_d = 1.0 / den[(0, 0)]
    r: dict[tuple[int, int], np.ndarray] = {}
    scratch = np.empty_like(num[(0, 0)])
    for i, j in _indices(order):
        acc = num[(i, j)]  # consumed: each numerator is used once
        for bi in range(i + 1):
            for bj in range(j + 1):
                if (bi, bj) == (i, j):
                    continue
                np.multiply(r[(bi, bj)], den[(i - bi, j - bj)], out=scratch)
                k = comb(i, bi) * comb(j, bj)
                if k != 1:
                    scratch *= k
                acc -= scratch
        acc *= inv_d
        r[(i, j)] = acc
    return r


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0 (mm), got {value!r}")
    return value


def _positive_number(name: str, value: float) -> float:
    """`_positive` for a dimensionless parameter (no unit in the message)."""
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


# ---------------------------------------------------------------- ellipsoid

# pole axis -> (columns of x, y, z that play the chart's local axes e1, e2, e3)
_POLE_AXES = {"z": (0, 1, 2), "x": (1, 2, 0), "y": (2, 0, 1)}


class Ellipsoid(Surface):
    """x^2/a^2 + y^2/b^2 + z^2/c^2 = 1 with semi-axes a, b, c in mm.

    Chart with poles on `pole_axis` (default "z"): with the local axes (e1, e2, e3) a cyclic
    permutation of (x, y, z) ending in the pole axis, and (A1, A2, A3) the matching semi-axes,
        r(u, v) = A1 cos v cos u e1 + A2 cos v sin u e2 + A3 sin v e3,
    u = longitude in [0, 2 pi) (periodic), v = latitude in [-pi/2, pi/2]. The permutation is
    cyclic so r_u x r_v points outward in every chart: principal curvatures are negative.
    The metric degenerates at v = +-pi/2 (the poles); `chart_quality` measures the distance
    to them and `charts()` gives an atlas whose poles differ (z and x charts).

    With a > b > c the four umbilics lie in the plane y = 0, away from every chart's poles.
    """

    name = "ellipsoid"
    domain = Domain(0.0, TWO_PI, -HALF_PI, HALF_PI)
    periodic = (True, False)

    def __init__(self, a: float, b: float, c: float, *, pole_axis: str = "z"):
        self.a, self.b, self.c = _positive("a", a), _positive("b", b), _positive("c", c)
        if pole_axis not in _POLE_AXES:
            raise ValueError(f"pole_axis must be one of {sorted(_POLE_AXES)}, got {pole_axis!r}")
        self.pole_axis = pole_axis
        self._cols = _POLE_AXES[pole_axis]
        semi = (self.a, self.b, self.c)
        self._semi = tuple(semi[k] for k in self._cols)

    # -- evaluation
    def _evaluate(self, u, v, order):
        tp = _TrigProducts(u, v)
        a1, a2, a3 = self._semi
        c1, c2, c3 = self._cols
        values = {}
        for i, j in _indices(order):
            out = np.empty((3, tp.n))
            for col, coef, f, g in ((c1, a1, "c", "c"), (c2, a2, "s", "c"), (c3, a3, "1", "s")):
                sign, arr = tp.d(f, g, i, j)
                if arr is None:
                    out[col] = 0.0
                else:
                    np.multiply(arr, sign * coef, out=out[col])
            values[(i, j)] = out
        return _pack(values)

    # -- charts
    def charts(self) -> list["Ellipsoid"]:
        """The atlas [z-chart, x-chart]: same surface, poles at (0, 0, +-c) and (+-a, 0, 0)."""
        return [Ellipsoid(self.a, self.b, self.c, pole_axis="z"),
                Ellipsoid(self.a, self.b, self.c, pole_axis="x")]

    def chart_quality(self, u, v) -> np.ndarray:
        """|cos v| in [0, 1], shape of v: 1 on the chart's equator, 0 at its poles.

        In the scaled (unit-sphere) picture the z- and x-chart qualities q_z, q_x satisfy
        max(q_z, q_x) >= 1/sqrt(2) everywhere, so "use the chart with the larger quality" never
        works closer than 45 degrees to a pole.
        """
        return np.abs(np.cos(np.asarray(v, dtype=float)))

    def inverse(self, xyz) -> tuple[np.ndarray, np.ndarray]:
        """(u, v), each (n,), of points xyz (n, 3) in this chart; u in [0, 2 pi), v in [-pi/2, pi/2].

        Exact for points on the surface; other points map to the surface point on the same ray
        of the scaled sphere (x/a, y/b, z/c). At a pole u is 0.
        """
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        loc = p[:, list(self._cols)] / np.asarray(self._semi)
        u = np.mod(np.arctan2(loc[:, 1], loc[:, 0]), TWO_PI)
        u = np.where(u >= TWO_PI, 0.0, u)  # mod of -0.0-ish values can round to 2 pi
        v = np.arctan2(loc[:, 2], np.hypot(loc[:, 0], loc[:, 1]))
        return u, v

    # -- implicit form, for work in 3D
    def _inv_sq(self) -> np.ndarray:
        return 1.0 / np.array([self.a, self.b, self.c]) ** 2

    def implicit(self, xyz) -> np.ndarray:
        """x^2/a^2 + y^2/b^2 + z^2/c^2 - 1, (n,); zero on the surface, negative inside."""
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        return (p * p) @ self._inv_sq() - 1.0

    def implicit_gradient(self, xyz) -> np.ndarray:
        """(n, 3) gradient of `implicit` (1/mm); points outward, like this class's normal."""
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        return 2.0 * p * self._inv_sq()

    def implicit_hessian(self, xyz) -> np.ndarray:
        """(n, 3, 3) Hessian of `implicit` (1/mm^2): the constant diag(2/a^2, 2/b^2, 2/c^2)."""
        n = np.atleast_2d(np.asarray(xyz, dtype=float)).shape[0]
        return np.broadcast_to(np.diag(2.0 * self._inv_sq()), (n, 3, 3)).copy()

    def __repr__(self) -> str:
        return f"<Ellipsoid a={self.a:g} b={self.b:g} c={self.c:g} pole_axis={self.pole_axis}>"


# ---------------------------------------------------------------- hyperbolic paraboloid

class HyperbolicParaboloid(Surface):
    """r(u, v) = (u, v, u v / c) in mm over [-half_width, half_width]^2 (a Monge patch).

    r_u x r_v = (-v/c, -u/c, 1) points up (+z). Not periodic.
    """

    name = "hyperbolic_paraboloid"
    periodic = (False, False)

    def __init__(self, c: float, half_width: float):
        self.c = _positive("c", c)
        self.half_width = _positive("half_width", half_width)
        hw = self.half_width
        self.domain = Domain(-hw, hw, -hw, hw)

    def _evaluate(self, u, v, order):
        n = u.shape[0]
        k = 1.0 / self.c
        zero, one = np.zeros(n), np.ones(n)
        values = {(0, 0): np.stack([u, v, u * v * k]),
                  (1, 0): np.stack([one, zero, v * k]),
                  (0, 1): np.stack([zero, one, u * k])}
        if order >= 2:
            r_uv = np.zeros((3, n))
            r_uv[2] = k
            values.update({(2, 0): np.zeros((3, n)), (1, 1): r_uv, (0, 2): np.zeros((3, n))})
        if order >= 3:
            values.update({ij: np.zeros((3, n)) for ij in ((3, 0), (2, 1), (1, 2), (0, 3))})
        return _pack(values)

    def inverse(self, xyz) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) = (x, y) of points xyz (n, 3): the vertical projection onto the surface."""
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        return p[:, 0].copy(), p[:, 1].copy()

    def implicit(self, xyz) -> np.ndarray:
        """z - x y / c in mm, (n,); zero on the surface."""
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        return p[:, 2] - p[:, 0] * p[:, 1] / self.c

    def __repr__(self) -> str:
        return f"<HyperbolicParaboloid c={self.c:g} half_width={self.half_width:g}>"


class PrincipalHyperbolicParaboloid(Surface):
    """z = x y / c (mm) in principal parameters (u, v) = (a, b), over |a| <= a_half, |b| <= b_half:

        x = c sinh((a + b) / 2),  y = c sinh((a - b) / 2),  z = x y / c = c (cosh a - cosh b) / 2.

    a = asinh(x/c) + asinh(y/c) and b = asinh(x/c) - asinh(y/c) (dimensionless), so a = const and
    b = const are the lines of curvature (F = M = 0) and the domain's edges are lines of curvature
    too: every patch of a net on it has four sides and the strips run its full length (the
    architectural layout of paper Fig. 21). The z = x y / c of `HyperbolicParaboloid` over another
    domain; but r_u x r_v = (c^2 / 2) cosh p cosh q (y/c, x/c, -1), p, q = (a +- b) / 2, points
    down (-z), the other way from there. Not periodic.

    Each coordinate is a function of one of p, q, a, b alone, so its derivatives are those of
    sinh and cosh times powers of the inner derivatives 1/2 (and -1/2 for q along b).
    """

    name = "hyperbolic_paraboloid"
    periodic = (False, False)

    def __init__(self, c: float, a_half: float, b_half: float):
        self.c = _positive("c", c)
        self.a_half = _positive_number("a_half", a_half)
        self.b_half = _positive_number("b_half", b_half)
        self.domain = Domain(-self.a_half, self.a_half, -self.b_half, self.b_half)

    def _evaluate(self, u, v, order):
        c = self.c
        p, q = 0.5 * (u + v), 0.5 * (u - v)
        # (sinh, cosh) of each argument, indexed by derivative order % 2 for sinh: its even
        # derivatives are sinh, its odd ones cosh (cosh: the other way round, index 1 - k % 2)
        hyp = {"p": (np.sinh(p), np.cosh(p)), "q": (np.sinh(q), np.cosh(q)),
               "a": (np.sinh(u), np.cosh(u)), "b": (np.sinh(v), np.cosh(v))}
        values = {}
        for i, j in _indices(order):
            k = i + j
            out = np.empty((3, u.shape[0]))
            # x = c sinh p, dp/da = dp/db = 1/2; y = c sinh q, dq/da = 1/2, dq/db = -1/2
            np.multiply(hyp["p"][k % 2], c * 0.5 ** k, out=out[0])
            np.multiply(hyp["q"][k % 2], c * 0.5 ** k * (-1.0) ** j, out=out[1])
            # z = c/2 cosh a - c/2 cosh b: no mixed derivatives
            if i == j == 0:
                np.subtract(hyp["a"][1], hyp["b"][1], out=out[2])
                out[2] *= 0.5 * c
            elif j == 0:
                np.multiply(hyp["a"][1 - i % 2], 0.5 * c, out=out[2])
            elif i == 0:
                np.multiply(hyp["b"][1 - j % 2], -0.5 * c, out=out[2])
            else:
                out[2] = 0.0
            values[(i, j)] = out
        return _pack(values)

    def inverse(self, xyz) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) = (a, b), each (n,), of points xyz (n, 3): the vertical projection onto the surface."""
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        sx, sy = np.arcsinh(p[:, 0] / self.c), np.arcsinh(p[:, 1] / self.c)
        return sx + sy, sx - sy

    def implicit(self, xyz) -> np.ndarray:
        """z - x y / c in mm, (n,); zero on the surface."""
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        return p[:, 2] - p[:, 0] * p[:, 1] / self.c

    def __repr__(self) -> str:
        return (f"<PrincipalHyperbolicParaboloid c={self.c:g} a_half={self.a_half:g} "
                f"b_half={self.b_half:g}>")


# ---------------------------------------------------------------- ring Dupin cyclide

class DupinCyclide(Surface):
    """Ring Dupin cyclide with Pratt's (1990) parameters a, b, mu (mm); c = sqrt(a^2 - b^2).

    With D = a - c cos u cos v:
        x = (mu (c - a cos u cos v) + b^2 cos u) / D
        y = b sin u (a - mu cos v) / D
        z = b sin v (c cos u - mu) / D
    over [0, 2 pi)^2, doubly periodic; u = const and v = const are circles, the lines of
    curvature. Needs 0 < b < a and c < mu < a (at mu = c or mu = a a whole circle of
    parameters collapses to one point).
    """

    name = "dupin_cyclide"
    domain = Domain(0.0, TWO_PI, 0.0, TWO_PI)
    periodic = (True, True)

    def __init__(self, a: float, b: float, mu: float):
        self.a, self.b, self.mu = _positive("a", a), _positive("b", b), _positive("mu", mu)
        if not self.b < self.a:
            raise ValueError(f"b must be < a for a ring Dupin cyclide, got a={self.a:g}, b={self.b:g}")
        self.c = math.sqrt(self.a ** 2 - self.b ** 2)
        if not self.c < self.mu < self.a:
            raise ValueError(f"mu must lie in (c, a) = ({self.c:.6g}, {self.a:g}) for a ring Dupin "
                             f"cyclide, got mu={self.mu:g}")
        a, b, c, mu = self.a, self.b, self.c, self.mu
        # numerator components and denominator as sums of coef * f(u) * g(v)
        self._num = (
            [(mu * c, "1", "1"), (b * b, "c", "1"), (-mu * a, "c", "c")],
            [(a * b, "s", "1"), (-b * mu, "s", "c")],
            [(b * c, "c", "s"), (-b * mu, "1", "s")],
        )
        self._den = [(a, "1", "1"), (-c, "c", "c")]

    def _evaluate(self, u, v, order):
        tp = _TrigProducts(u, v)
        num, den = {}, {}
        for i, j in _indices(order):
            nij = np.empty((3, tp.n))
            for k, terms in enumerate(self._num):
                _trig_poly(terms, tp, i, j, out=nij[k])
            num[(i, j)] = nij
            den[(i, j)] = _trig_poly(self._den, tp, i, j)
        return _pack(_quotient(num, den, order))

    def implicit(self, xyz) -> np.ndarray:
        """(x^2 + y^2 + z^2 - mu^2 + b^2)^2 - 4 (a x - c mu)^2 - 4 b^2 y^2 in mm^4, (n,)."""
        p = np.atleast_2d(np.asarray(xyz, dtype=float))
        x, y = p[:, 0], p[:, 1]
        q = np.einsum("ij,ij->i", p, p) - self.mu ** 2 + self.b ** 2
        return q * q - 4.0 * (self.a * x - self.c * self.mu) ** 2 - 4.0 * self.b ** 2 * y * y

    def __repr__(self) -> str:
        return f"<DupinCyclide a={self.a:g} b={self.b:g} mu={self.mu:g}>"
