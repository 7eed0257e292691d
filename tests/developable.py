"""Developable test surfaces with closed-form derivatives to third order (mm): their exact
developments are known, so flattening and unfolding on them have a truth of their own."""
from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.surface import Derivatives, Domain, Surface


class Plane(Surface):
    """r = (u, v, 0): (u, v) are plane coordinates in mm, normal +z."""
    name = "plane"
    domain = Domain(-1e3, 1e3, -1e3, 1e3)

    def _evaluate(self, u, v, order):
        z, o = np.zeros_like(u), np.ones_like(u)
        zero = np.zeros((len(u), 3))
        d = {"r": np.c_[u, v, z], "r_u": np.c_[o, z, z], "r_v": np.c_[z, o, z]}
        if order >= 2:
            d.update(r_uu=zero, r_uv=zero, r_vv=zero)
        if order >= 3:
            d.update(r_uuu=zero, r_uuv=zero, r_uvv=zero, r_vvv=zero)
        return Derivatives(**d)


class Cylinder(Surface):
    """r = (R cos u, R sin u, v), outward normal; developed by (x, y) = (R u, v). Its u = const
    rulings are straight and its v = const circles have kappa = -1/R."""
    name = "cylinder"

    def __init__(self, R: float, domain: Domain = Domain(-math.pi, math.pi, -500.0, 500.0),
                 periodic: tuple[bool, bool] = (False, False)):
        self.R = R
        self.domain = domain
        self.periodic = periodic

    def _evaluate(self, u, v, order):
        R = self.R
        cu, su, z, o = np.cos(u), np.sin(u), np.zeros_like(u), np.ones_like(u)
        zero = np.zeros((len(u), 3))
        d = {"r": np.c_[R * cu, R * su, v], "r_u": np.c_[-R * su, R * cu, z], "r_v": np.c_[z, z, o]}
        if order >= 2:
            d.update(r_uu=np.c_[-R * cu, -R * su, z], r_uv=zero, r_vv=zero)
        if order >= 3:
            d.update(r_uuu=np.c_[R * su, -R * cu, z], r_uuv=zero, r_uvv=zero, r_vvv=zero)
        return Derivatives(**d)
