"""Tensor-product B-spline and NURBS surfaces, and their control-net files.

Units: control points in mm (a file may say "cm", "m" or "in"; it is converted to mm on
loading). Parameters (u, v) live in the knot domain [knots_u[p], knots_u[-p-1]] x
[knots_v[q], knots_v[-q-1]]; outside it the end polynomial pieces are continued (smoothly),
callers that need the patch only should test `contains` first.

Conventions
-----------
- `control_points` is (nu, nv, 3): index i runs along u, j along v (as in Piegl and Tiller).
  Point grids elsewhere (`Surface.sample`, `pipeline.fairing`) are (n_v, n_u, 3) instead, with
  rows along v: mind the transpose when going from one to the other.
- Knot vectors are clamped: the first p + 1 knots are equal, the last p + 1 are equal, so the
  surface interpolates the corner control points and the domain is the span of the knots.
- `weights` (nu, nv) > 0 make the surface rational; the derivatives then follow from the
  derivatives of the homogeneous surface by the quotient rule (Leibniz).

Evaluation is vectorised over points and chunked (`CHUNK` points at a time), so memory stays
proportional to the output: 10^6 points at order 2 need the 144 MB of the result plus a few
tens of MB of work space.

Control-net file (JSON or YAML)::

    {"name": "hood", "units": "mm", "degree": [3, 3],
     "knots_u": [...nu + p + 1 numbers...], "knots_v": [...nv + q + 1 numbers...],
     "control_points": [[[x, y, z], ... nv entries], ... nu rows],
     "weights": [[w, ... nv], ... nu rows],          # optional, all > 0
     "description": "free text"}                      # optional
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import GeometryError, InputFileError
from .surface import Derivatives, Domain, Surface

#: points evaluated per chunk; bounds the work arrays (about 30 MB at degree 3, order 3)
CHUNK = 32768

#: conversion of the units a control-net file may declare to mm
UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}

_FILE_KEYS = ("name", "units", "degree", "knots_u", "knots_v", "control_points", "weights",
              "description")

# derivative orders (k along u, l along v) in the order they are computed, per surface order
_ORDERS = {1: [(0, 0), (1, 0), (0, 1)],
           2: [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)],
           3: [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3)]}
_FIELD = {(0, 0): "r", (1, 0): "r_u", (0, 1): "r_v", (2, 0): "r_uu", (1, 1): "r_uv",
          (0, 2): "r_vv", (3, 0): "r_uuu", (2, 1): "r_uuv", (1, 2): "r_uvv", (0, 3): "r_vvv"}


class _NetProblem(GeometryError):
    """One malformed field of a control net; `field` names it for file error messages."""

    def __init__(self, field: str, problem: str):
        self.field, self.problem = field, problem
        super().__init__(f"{field}: {problem}")


# ---------------------------------------------------------------- basis functions

def _safe_inverse(a: np.ndarray) -> np.ndarray:
    """1/a where a > 0, else 0 (zero-length knot spans contribute nothing)."""
    out = np.zeros_like(a)
    np.divide(1.0, a, out=out, where=a > 0)
    return out


def find_spans(knots: np.ndarray, degree: int, x: np.ndarray) -> np.ndarray:
    """Index s of the knot span [t_s, t_s+1) holding each x, clipped to the valid spans
    p <= s <= n - 1 (n control points): the last span is closed, outside values extrapolate."""
    n_ctrl = len(knots) - degree - 1
    span = np.searchsorted(knots, x, side="right") - 1
    return np.clip(span, degree, n_ctrl - 1)


def local_basis(knots: np.ndarray, degree: int, x: np.ndarray,
                nderiv: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The p + 1 B-splines that do not vanish at each x, and their derivatives.

    Returns (span (m,) int, ders (nderiv + 1, m, p + 1)): ders[k, :, r] is the k-th derivative
    of N_{span - p + r, p} at x. Degree-d values come from degree d - 1 by the Cox-de Boor
    recursion; the k-th derivative of degree p comes from degree p - k values lifted k times
    by the derivative formula N'_{i,d} = d (N_{i,d-1} / (t_{i+d} - t_i)
    - N_{i+1,d-1} / (t_{i+d+1} - t_{i+1})). Both lifts have the same two-term form, so every
    step is a handful of array operations over all points at once.
    """
    knots = np.asarray(knots, dtype=float)
    x = np.asarray(x, dtype=float).ravel()
    span = find_spans(knots, degree, x)
    m, p = x.shape[0], degree
    window = knots[span[:, None] + np.arange(-p, p + 2)[None, :]]  # t_{s-p} .. t_{s+p+1}
    # per degree d, for the result functions i = s-d .. s (columns r = 0 .. d):
    # t_i = window[:, p-d+r], t_{i+d} = window[:, p+r], t_{i+1}, t_{i+d+1} one further
    inv_a, inv_b, t_lo, t_hi = {}, {}, {}, {}
    for d in range(1, p + 1):
        t_lo[d] = window[:, p - d:p + 1]
        t_hi[d] = window[:, p + 1:p + d + 2]
        inv_a[d] = _safe_inverse(window[:, p:p + d + 1] - t_lo[d])
        inv_b[d] = _safe_inverse(t_hi[d] - window[:, p - d + 1:p + 2])

    def lift(values: np.ndarray, d: int, derivative: bool) -> np.ndarray:
        # values (m, d): functions i = s-d+1 .. s of degree d-1; result (m, d+1): i = s-d .. s
        left = np.zeros((m, d + 1))   # N_{i,d-1}: zero for i = s-d
        right = np.zeros((m, d + 1))  # N_{i+1,d-1}: zero for i = s
        left[:, 1:] = values
        right[:, :-1] = values
        if derivative:
            return d * (left * inv_a[d] - right * inv_b[d])
        return (x[:, None] - t_lo[d]) * inv_a[d] * left + (t_hi[d] - x[:, None]) * inv_b[d] * right

    values = [np.ones((m, 1))]
    for d in range(1, p + 1):
        values.append(lift(values[-1], d, derivative=False))
    ders = np.zeros((nderiv + 1, m, p + 1))
    for k in range(min(nderiv, p) + 1):
        cur = values[p - k]
        for d in range(p - k + 1, p + 1):
            cur = lift(cur, d, derivative=True)
        ders[k] = cur
    return span, ders


def basis_matrices(knots, degree: int, params, nderiv: int = 0) -> list[sp.csr_matrix]:
    """Sparse collocation matrices [B_0, ..., B_nderiv], each (len(params), n_ctrl):
    B_k[i, j] = d^k N_{j,p} / dx^k at params[i]. Used by the fairing (eq. 1) assembly."""
    knots = np.asarray(knots, dtype=float)
    params = np.asarray(params, dtype=float).ravel()
    n_ctrl = len(knots) - degree - 1
    span, ders = local_basis(knots, degree, params, nderiv)
    rows = np.repeat(np.arange(params.size), degree + 1)
    cols = (span[:, None] - degree + np.arange(degree + 1)[None, :]).ravel()
    return [sp.csr_matrix((ders[k].ravel(), (rows, cols)), shape=(params.size, n_ctrl))
            for k in range(nderiv + 1)]


def clamped_uniform_knots(n_ctrl: int, degree: int, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """Clamped knot vector with evenly spaced interior knots: n_ctrl + degree + 1 values."""
    if n_ctrl < degree + 1:
        raise GeometryError(f"need at least {degree + 1} control points for degree {degree}, got {n_ctrl}")
    interior = np.linspace(lo, hi, n_ctrl - degree + 1)
    return np.concatenate([np.full(degree, lo), interior, np.full(degree, hi)])


# ---------------------------------------------------------------- validation

def _check_knots(field: str, knots: np.ndarray, n_ctrl: int, degree: int) -> None:
    expected = n_ctrl + degree + 1
    if knots.ndim != 1:
        raise _NetProblem(field, f"expected a flat list of numbers, got an array of shape {knots.shape}")
    if knots.size != expected:
        raise _NetProblem(field, f"expected {expected} knots for {n_ctrl} control points of degree "
                                 f"{degree}, got {knots.size}")
    bad = np.flatnonzero(~np.isfinite(knots))
    if bad.size:
        raise _NetProblem(field, f"knot {bad[0]} is not a finite number ({knots[bad[0]]})")
    down = np.flatnonzero(np.diff(knots) < 0)
    if down.size:
        i = down[0]
        raise _NetProblem(field, f"knots must be non-decreasing, but knot {i + 1} ({knots[i + 1]:g}) "
                                 f"< knot {i} ({knots[i]:g})")
    if np.ptp(knots[:degree + 1]) != 0 or np.ptp(knots[-degree - 1:]) != 0:
        raise _NetProblem(field, f"must be clamped: the first {degree + 1} and the last {degree + 1} "
                                 f"knots must be equal for degree {degree}")
    if knots[-1] <= knots[0]:
        raise _NetProblem(field, f"the domain [{knots[0]:g}, {knots[-1]:g}] is empty")
    _, counts = np.unique(knots[degree + 1:-degree - 1], return_counts=True)
    if counts.size and counts.max() > degree:
        raise _NetProblem(field, f"an interior knot is repeated {counts.max()} times; at most "
                                 f"{degree} keeps the surface continuous")


def _validate(control_points, knots_u, knots_v, degree, weights):
    """Arrays of a well-formed net, or _NetProblem naming the first bad field."""
    try:
        p, q = (int(d) for d in degree)
    except (TypeError, ValueError):
        raise _NetProblem("degree", f"expected two integers [p, q], got {degree!r}") from None
    if p < 1 or q < 1:
        raise _NetProblem("degree", f"degrees must be >= 1, got [{p}, {q}]")
    ctrl = np.array(control_points, dtype=float)
    if ctrl.ndim != 3 or ctrl.shape[2] != 3:
        raise _NetProblem("control_points", f"expected an nu x nv x 3 array, got shape {ctrl.shape}")
    nu, nv, _ = ctrl.shape
    if nu < p + 1 or nv < q + 1:
        raise _NetProblem("control_points", f"degree [{p}, {q}] needs at least {p + 1} x {q + 1} "
                                            f"control points, got {nu} x {nv}")
    bad = np.argwhere(~np.isfinite(ctrl))
    if bad.size:
        i, j, c = bad[0]
        raise _NetProblem("control_points", f"entry [{i}][{j}][{c}] is not a finite number ({ctrl[i, j, c]})")
    ku, kv = np.array(knots_u, dtype=float), np.array(knots_v, dtype=float)
    _check_knots("knots_u", ku, nu, p)
    _check_knots("knots_v", kv, nv, q)
    w = None
    if weights is not None:
        w = np.array(weights, dtype=float)
        if w.shape != (nu, nv):
            raise _NetProblem("weights", f"expected {nu} x {nv} weights (one per control point), "
                                         f"got shape {w.shape}")
        bad = np.argwhere(~(np.isfinite(w) & (w > 0)))
        if bad.size:
            i, j = bad[0]
            raise _NetProblem("weights", f"entry [{i}][{j}] must be a finite number > 0, got {w[i, j]}")
    return ctrl, ku, kv, (p, q), w


# ---------------------------------------------------------------- the surface

class BSplineSurface(Surface):
    """r(u, v) = sum_ij N_i,p(u) N_j,q(v) w_ij P_ij / sum_ij N_i,p(u) N_j,q(v) w_ij (mm).

    control_points (nu, nv, 3) mm; knots_u (nu + p + 1,), knots_v (nv + q + 1,) clamped;
    degree (p, q); weights (nu, nv) > 0 or None for a polynomial (non-rational) surface.
    Arrays are copied and made read-only. Raises GeometryError (a ValueError) for a
    malformed net, naming the field.
    """

    def __init__(self, control_points, knots_u, knots_v, degree=(3, 3), weights=None,
                 name: str = "bspline"):
        ctrl, ku, kv, deg, w = _validate(control_points, knots_u, knots_v, degree, weights)
        if w is not None and np.all(w == w.flat[0]):
            w = None  # equal weights cancel: keep the cheaper polynomial evaluation
        for a in (ctrl, ku, kv) + ((w,) if w is not None else ()):
            a.setflags(write=False)
        self.control_points, self.knots_u, self.knots_v = ctrl, ku, kv
        self.degree: tuple[int, int] = deg
        self.weights: np.ndarray | None = w
        self.name = name
        p, q = deg
        self.domain = Domain(float(ku[p]), float(ku[-p - 1]), float(kv[q]), float(kv[-q - 1]))
        self.periodic = (False, False)
        if w is None:
            self._homogeneous = ctrl
        else:
            self._homogeneous = np.concatenate([ctrl * w[..., None], w[..., None]], axis=2)

    # ------------------------------------------------------------ constructors

    @classmethod
    def uniform(cls, control_points, degree=(3, 3), weights=None, name: str = "bspline",
                domain: Domain = Domain(0.0, 1.0, 0.0, 1.0)) -> "BSplineSurface":
        """Clamped uniform knots over `domain` (default the unit square)."""
        ctrl = np.asarray(control_points, dtype=float)
        if ctrl.ndim != 3:
            raise _NetProblem("control_points", f"expected an nu x nv x 3 array, got shape {ctrl.shape}")
        p, q = degree
        return cls(ctrl, clamped_uniform_knots(ctrl.shape[0], p, domain.u0, domain.u1),
                   clamped_uniform_knots(ctrl.shape[1], q, domain.v0, domain.v1), degree, weights, name)

    def with_control_points(self, control_points, name: str | None = None) -> "BSplineSurface":
        """Same knots, degrees and weights, new control points (nu, nv, 3)."""
        return BSplineSurface(control_points, self.knots_u, self.knots_v, self.degree, self.weights,
                              name or self.name)

    def scaled(self, factor: float) -> "BSplineSurface":
        """The surface scaled about the origin by `factor` (weights unchanged)."""
        return self.with_control_points(self.control_points * factor)

    @property
    def rational(self) -> bool:
        return self.weights is not None

    @property
    def shape(self) -> tuple[int, int]:
        """(nu, nv): control points along u and along v."""
        return self.control_points.shape[0], self.control_points.shape[1]

    # ------------------------------------------------------------ evaluation

    def _evaluate(self, u: np.ndarray, v: np.ndarray, order: int) -> Derivatives:
        n = u.shape[0]
        wanted = _ORDERS[order]
        out = {kl: np.empty((n, 3)) for kl in wanted}
        for start in range(0, n, CHUNK):
            stop = min(start + CHUNK, n)
            part = self._evaluate_chunk(u[start:stop], v[start:stop], order)
            for kl in wanted:
                out[kl][start:stop] = part[kl]
        return Derivatives(**{_FIELD[kl]: arr for kl, arr in out.items()})

    def _evaluate_chunk(self, u: np.ndarray, v: np.ndarray, order: int) -> dict:
        p, q = self.degree
        su, bu = local_basis(self.knots_u, p, u, order)
        sv, bv = local_basis(self.knots_v, q, v, order)
        iu = su[:, None] - p + np.arange(p + 1)[None, :]
        iv = sv[:, None] - q + np.arange(q + 1)[None, :]
        c = self._homogeneous.shape[2]
        m = u.shape[0]
        # local control points as (m, q+1, (p+1) c): [m, b, a c] = P[iu[m, a], iv[m, b], c];
        # two batched products contract v then u for all derivative orders at once
        local = self._homogeneous[iu[:, None, :], iv[:, :, None]].reshape(m, q + 1, (p + 1) * c)
        t = np.matmul(bv.transpose(1, 0, 2), local)  # (m, order+1 [l], (p+1) c)
        t = t.reshape(m, order + 1, p + 1, c).transpose(0, 2, 1, 3).reshape(m, p + 1, (order + 1) * c)
        full = np.matmul(bu.transpose(1, 0, 2), t).reshape(m, order + 1, order + 1, c)  # [m, k, l, c]
        hom = {(k, l): full[:, k, l, :] for (k, l) in _ORDERS[order]}
        if self.weights is None:
            return hom
        return _rational(hom, _ORDERS[order])

    def __repr__(self) -> str:
        nu, nv = self.shape
        kind = "NURBS" if self.rational else "B-spline"
        return f"<BSplineSurface {self.name}: {kind} {nu}x{nv}, degree {self.degree}>"


def _rational(hom: dict, orders: list[tuple[int, int]]) -> dict:
    """Derivatives of S = A / w from those of the homogeneous (A, w) (Leibniz rule):
    S^(k,l) = (A^(k,l) - sum_{(i,j) != (0,0)} C(k,i) C(l,j) w^(i,j) S^(k-i,l-j)) / w."""
    w0 = hom[(0, 0)][:, 3:4]
    out: dict = {}
    for (k, l) in orders:  # increasing total order, so every S^(k-i, l-j) is already known
        acc = hom[(k, l)][:, :3].copy()
        for i in range(k + 1):
            for j in range(l + 1):
                if i == 0 and j == 0:
                    continue
                acc -= math.comb(k, i) * math.comb(l, j) * hom[(i, j)][:, 3:4] * out[(k - i, l - j)]
        out[(k, l)] = acc / w0
    return out


# ---------------------------------------------------------------- files

def _display(path: Path) -> str:
    """The path as the user is likely to recognise it: relative to cwd when it is below it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _read_mapping(path: Path) -> dict:
    shown = _display(path)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".yaml", ".yml"):
        raise InputFileError(f"{shown}: unsupported control-net format '{path.suffix}'; "
                             f"expected .json, .yaml or .yml")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{shown}: cannot read: {exc}") from None
    if suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputFileError(f"{shown}: not valid JSON: line {exc.lineno}, column {exc.colno}: "
                                 f"{exc.msg}") from None
    else:
        import yaml  # soft import: only YAML nets need it
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
            raise InputFileError(f"{shown}: not valid YAML: {where}"
                                 f"{getattr(exc, 'problem', None) or exc}") from None
    if not isinstance(data, dict):
        raise InputFileError(f"{shown}: expected a mapping with keys degree, knots_u, knots_v, "
                             f"control_points, got {type(data).__name__}")
    return data


def _numbers(shown: str, field: str, value: Any, depth: int) -> np.ndarray:
    """A nested list of numbers of the given depth as a float array, or InputFileError."""
    def bad(what: str) -> InputFileError:
        return InputFileError(f"{shown}: {field}: {what}")

    def walk(item: Any, level: int, where: str) -> None:
        if level == depth:
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise bad(f"entry {where or '(the value)'} must be a number, got {item!r}")
            return
        if not isinstance(item, list):
            raise bad(f"expected a list at {where or 'the top level'}, got {type(item).__name__} {item!r}")
        for i, sub in enumerate(item):
            walk(sub, level + 1, f"{where}[{i}]")

    walk(value, 0, "")
    try:
        return np.array(value, dtype=float)
    except ValueError:
        lengths = sorted({len(x) for x in value}) if depth > 1 else []
        raise bad(f"rows of different lengths ({', '.join(map(str, lengths))}); "
                  f"expected a rectangular nested list") from None


def load_control_net(path: str | Path, scale: float = 1.0) -> BSplineSurface:
    """Read a control-net file (JSON or YAML, see the module docstring) into a surface in mm,
    multiplied by `scale`. Raises InputFileError naming the file and the bad field."""
    path = Path(path)
    shown = _display(path)
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise InputFileError(f"{shown}: scale must be a finite number > 0, got {scale!r}")
    data = _read_mapping(path)
    unknown = [k for k in data if k not in _FILE_KEYS]
    if unknown:
        raise InputFileError(f"{shown}: unknown key {unknown[0]!r}; expected {', '.join(_FILE_KEYS)}")
    for key in ("degree", "knots_u", "knots_v", "control_points"):
        if key not in data:
            raise InputFileError(f"{shown}: {key}: required field is missing")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise InputFileError(f"{shown}: name: must be a non-empty string, got {name!r}")
    units = data.get("units", "mm")
    if units not in UNITS_TO_MM:
        raise InputFileError(f"{shown}: units: must be one of {', '.join(map(repr, UNITS_TO_MM))}, "
                             f"got {units!r}")
    degree = data["degree"]
    if isinstance(degree, int) and not isinstance(degree, bool):
        degree = [degree, degree]
    if (not isinstance(degree, list) or len(degree) != 2
            or not all(isinstance(d, int) and not isinstance(d, bool) for d in degree)):
        raise InputFileError(f"{shown}: degree: expected two integers [p, q], got {data['degree']!r}")
    ctrl = _numbers(shown, "control_points", data["control_points"], 3)
    ku = _numbers(shown, "knots_u", data["knots_u"], 1)
    kv = _numbers(shown, "knots_v", data["knots_v"], 1)
    weights = data.get("weights")
    if weights is not None:
        weights = _numbers(shown, "weights", weights, 2)
    try:
        return BSplineSurface(ctrl * (UNITS_TO_MM[units] * scale), ku, kv, degree, weights, name=name)
    except _NetProblem as exc:
        raise InputFileError(f"{shown}: {exc.field}: {exc.problem}") from None


def control_net_dict(surface: BSplineSurface, description: str | None = None) -> dict:
    """The file mapping of a surface (mm), as `load_control_net` reads it."""
    data: dict[str, Any] = {"name": surface.name, "units": "mm", "degree": list(surface.degree),
                            "knots_u": surface.knots_u.tolist(), "knots_v": surface.knots_v.tolist(),
                            "control_points": surface.control_points.tolist()}
    if surface.weights is not None:
        data["weights"] = surface.weights.tolist()
    if description:
        data["description"] = description
    return data


def save_control_net(surface: BSplineSurface, path: str | Path, description: str | None = None) -> Path:
    """Write the surface as JSON (or YAML for .yaml/.yml) atomically: temp file, then rename."""
    path = Path(path)
    data = control_net_dict(surface, description)
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml
        text = yaml.safe_dump(data, sort_keys=False)
    else:
        text = _compact_json(data)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a data file should be readable as usual
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _compact_json(data: dict) -> str:
    """JSON with one control-point row per line: readable diffs, exact float round trip."""
    lines = ["{"]
    items = list(data.items())
    for n, (key, value) in enumerate(items):
        comma = "," if n < len(items) - 1 else ""
        if key in ("control_points", "weights"):
            rows = [json.dumps(row) for row in value]
            body = ",\n    ".join(rows)
            lines.append(f"  {json.dumps(key)}: [\n    {body}\n  ]{comma}")
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value)}{comma}")
    lines.append("}")
    return "\n".join(lines) + "\n"
