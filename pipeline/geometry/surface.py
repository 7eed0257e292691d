"""The `Surface` interface every later stage uses.

Units: model space in mm, parameters (u, v) in each surface's own domain. All evaluation is
vectorised: `u` and `v` are arrays of the same shape (n,) and every returned array is (n, 3).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Domain:
    """Rectangle [u0, u1] x [v0, v1] of parameters."""
    u0: float
    u1: float
    v0: float
    v1: float

    @property
    def width(self) -> float:
        return self.u1 - self.u0

    @property
    def height(self) -> float:
        return self.v1 - self.v0

    def to_unit(self, u, v):
        """Map (u, v) to the unit square; section 3.3 seeds in unit coordinates."""
        return (np.asarray(u) - self.u0) / self.width, (np.asarray(v) - self.v0) / self.height

    def from_unit(self, s, t):
        return self.u0 + np.asarray(s) * self.width, self.v0 + np.asarray(t) * self.height


@dataclass(frozen=True)
class Derivatives:
    """Position and partial derivatives at n points, each (n, 3); third order only when asked."""
    r: np.ndarray
    r_u: np.ndarray
    r_v: np.ndarray
    r_uu: np.ndarray | None = None
    r_uv: np.ndarray | None = None
    r_vv: np.ndarray | None = None
    r_uuu: np.ndarray | None = None
    r_uuv: np.ndarray | None = None
    r_uvv: np.ndarray | None = None
    r_vvv: np.ndarray | None = None


class Surface(ABC):
    """A parametric surface r(u, v) in mm.

    Subclasses implement `_evaluate(u, v, order)` for 1-D float arrays; `evaluate` takes
    care of shapes and periodic wrapping.
    """

    name: str
    domain: Domain
    periodic: tuple[bool, bool] = (False, False)

    @abstractmethod
    def _evaluate(self, u: np.ndarray, v: np.ndarray, order: int) -> Derivatives:
        """Derivatives up to `order` (1, 2 or 3) at the 1-D arrays u, v (already wrapped)."""

    def evaluate(self, u, v, order: int = 2) -> Derivatives:
        """r and its partial derivatives up to `order` at arrays u, v of equal shape (n,)."""
        if order not in (1, 2, 3):
            raise ValueError(f"order must be 1, 2 or 3, got {order}")
        u, v = self.wrap(np.atleast_1d(np.asarray(u, dtype=float)),
                         np.atleast_1d(np.asarray(v, dtype=float)))
        u, v = np.broadcast_arrays(u, v)
        return self._evaluate(u.ravel(), v.ravel(), order)

    def points(self, u, v) -> np.ndarray:
        """(n, 3) positions."""
        return self.evaluate(u, v, order=1).r

    def wrap(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bring periodic parameters into the domain; leave the others as they are."""
        d = self.domain
        if self.periodic[0]:
            u = d.u0 + np.mod(u - d.u0, d.width)
        if self.periodic[1]:
            v = d.v0 + np.mod(v - d.v0, d.height)
        return u, v

    def unwrap(self, uv: np.ndarray) -> np.ndarray:
        """A copy of the samples uv (n, 2) of a curve without the jumps of a whole period
        between consecutive samples (periodic directions), so that it can be interpolated."""
        uv = np.array(uv, dtype=float)
        for k, (periodic, width) in enumerate(zip(self.periodic, (self.domain.width, self.domain.height))):
            if periodic:
                uv[:, k] = np.unwrap(uv[:, k], period=width)
        return uv

    def contains(self, u, v, tol: float = 0.0) -> np.ndarray:
        """True where (u, v) lies in the domain (periodic directions always do)."""
        u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
        d = self.domain
        inside_u = np.ones(u.shape, bool) if self.periodic[0] else (u >= d.u0 - tol) & (u <= d.u1 + tol)
        inside_v = np.ones(v.shape, bool) if self.periodic[1] else (v >= d.v0 - tol) & (v <= d.v1 + tol)
        return inside_u & inside_v

    def grid(self, nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
        """(nv, nu) arrays of evenly spaced parameters covering the domain (periodic: no duplicate end)."""
        d = self.domain
        us = np.linspace(d.u0, d.u1, nu, endpoint=not self.periodic[0])
        vs = np.linspace(d.v0, d.v1, nv, endpoint=not self.periodic[1])
        return np.meshgrid(us, vs)

    def sample(self, nu: int = 80, nv: int = 80) -> np.ndarray:
        """(nv, nu, 3) points on a parameter grid."""
        uu, vv = self.grid(nu, nv)
        return self.points(uu.ravel(), vv.ravel()).reshape(nv, nu, 3)

    def bbox(self, n: int = 120) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (min corner, max corner) from a dense sample."""
        pts = self.sample(n, n).reshape(-1, 3)
        return pts.min(axis=0), pts.max(axis=0)

    def bbox_diagonal(self, n: int = 120) -> float:
        lo, hi = self.bbox(n)
        return float(np.linalg.norm(hi - lo))

    def area(self, n: int = 256) -> float:
        """Surface area by Gauss-Legendre quadrature of |r_u x r_v| (n x n nodes over the domain)."""
        x, w = np.polynomial.legendre.leggauss(n)
        d = self.domain
        us = d.u0 + (x + 1) * d.width / 2
        vs = d.v0 + (x + 1) * d.height / 2
        uu, vv = np.meshgrid(us, vs)
        der = self.evaluate(uu.ravel(), vv.ravel(), order=1)
        da = np.linalg.norm(np.cross(der.r_u, der.r_v), axis=1).reshape(n, n)
        return float(w @ da @ w * d.width * d.height / 4)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name}>"
