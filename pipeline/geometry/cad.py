"""NURBS surfaces from CAD exchange files: STEP and IGES (OpenCascade), Rhino 3DM (rhino3dm).

Units: every surface comes out in mm. The file's own length unit is honoured: STEP's LENGTH_UNIT
(SI_UNIT with a prefix, or a CONVERSION_BASED_UNIT such as INCH), IGES's global-section unit
flag (1 inch, 2 mm, 3 named, 4 ft, ... 6 m, 10 cm), the 3DM model unit system; OpenCascade
converts STEP and IGES to mm while reading, the 3DM factor is rhino3dm's `UnitSystem.UnitScale`.
`scale` multiplies after that. Axes are the file's, unchanged.

Faces are numbered from 0: STEP and IGES in the order OpenCascade explores the faces of the
transferred shape (TopExp_Explorer), 3DM in object-table order, a Brep's faces in their order.
A face is chosen by index or by name (STEP: the ADVANCED_FACE or surface name; IGES: the name
property 406-15 or the entity label; 3DM: the object name). A file with one face needs none.

What is read: B-spline surfaces, rational or not, of any degree, with non-uniform knots and
multiplicities (STEP B_SPLINE_SURFACE_WITH_KNOTS and its rational complex form, IGES entity
128, Rhino NurbsSurface and NURBS Brep faces; Bezier surfaces as a special case). Other
surfaces (planes, cylinders, surfaces of revolution, offsets, ...) are refused with the name of
their entity. Each surface becomes a `BSplineSurface`:

- knot vectors: OpenCascade gives distinct knots with multiplicities (expanded here); Rhino
  omits the two superfluous end knots (n + p - 1 knots, added back with
  `SuperfluousKnot`). Unclamped and periodic vectors are clamped to the domain
  [t_p, t_n] by knot insertion (Boehm), which leaves the surface unchanged; periodic
  OpenCascade surfaces are first made non-periodic (`SetUNotPeriodic`). A closed surface
  comes out as an open patch with a seam.
- weights: OpenCascade and IGES give Euclidean poles and weights; rhino3dm's
  `NurbsSurfacePointList[i, j]` is the homogeneous point (x w, y w, z w, w), divided out here.
- trimming: a face whose boundary runs along parameter lines only is exact: the surface is
  cut to that rectangle (or kept whole for the natural boundary). A face trimmed by other
  curves or with holes keeps its untrimmed surface, cut to the parameter box of its trimming
  curves where known (OpenCascade), and a warning says the trimming curves were ignored.
- orientation: a face reversed in its shell gets its u direction reversed, so that
  r_u x r_v is the face's normal (the side the file calls outside).

Heavy libraries are imported inside the reader functions only; a missing one is an
InputFileError that names the package to install.
"""
from __future__ import annotations

import math
import re
import warnings as _warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import GeometryError, InputFileError
from .bspline import BSplineSurface

#: suffixes read, and their format
FORMATS = {".step": "step", ".stp": "step", ".iges": "iges", ".igs": "iges", ".3dm": "3dm"}

#: the package that reads each format, for the message when it is missing
_PACKAGES = {"step": "cadquery-ocp-novtk", "iges": "cadquery-ocp-novtk", "3dm": "rhino3dm"}

#: knots this close (relative to the knot span) to a requested parameter are taken as equal
KNOT_SNAP = 1e-10
#: pcurve samples per edge when classifying a trim (OpenCascade)
TRIM_SAMPLES = 33
#: a pcurve sample lies on a side of the trim's parameter box when this close (fraction of the domain)
TRIM_ON_SIDE = 1e-7
#: faces named in an error message at most
LISTED_FACES = 40
#: a 3D edge lies on the surface boundary when this close (fraction of the bbox diagonal, 3DM)
EDGE_ON_BOUNDARY = 1e-6

#: IGES 5.3 entity type numbers (section 4) of the entities that can carry a face
IGES_ENTITIES = {
    100: "circular arc", 102: "composite curve", 104: "conic arc", 106: "copious data", 108: "plane",
    110: "line", 112: "parametric spline curve", 114: "parametric spline surface", 116: "point",
    118: "ruled surface", 120: "surface of revolution", 122: "tabulated cylinder",
    124: "transformation matrix", 126: "rational B-spline curve", 128: "rational B-spline surface",
    130: "offset curve", 140: "offset surface", 141: "boundary", 142: "curve on a parametric surface",
    143: "bounded surface", 144: "trimmed surface", 186: "manifold solid B-rep object",
    190: "plane surface", 192: "right circular cylindrical surface",
    194: "right circular conical surface", 196: "spherical surface", 198: "toroidal surface",
    308: "subfigure definition", 402: "associativity instance", 406: "property",
    408: "singular subfigure instance", 502: "vertex list", 504: "edge list", 508: "loop",
    510: "face", 514: "shell",
}

_NURBS_KINDS = ("B-spline", "rational B-spline", "Bezier", "rational Bezier")


class CadImportWarning(UserWarning):
    """A CAD import that went on with a simplification (trimming ignored, units assumed)."""


@dataclass(frozen=True)
class CadFace:
    """One face of a CAD file, as `list_faces` reports it.

    index: position in the file's face order (see the module docstring); name: "" when the file
    gives none; kind: "B-spline", "rational B-spline", "Bezier", or what else the surface is
    ("plane", "cylinder", "surface of revolution", ...); source: where it comes from in the
    file (STEP entity, IGES entity numbers, 3DM object).
    """
    index: int
    name: str
    kind: str
    source: str

    @property
    def supported(self) -> bool:
        return self.kind in _NURBS_KINDS

    def label(self) -> str:
        """`0 'hood' (B-spline)`, or `2 (plane)` for a face without a name."""
        name = f" {self.name!r}" if self.name else ""
        return f"{self.index}{name} ({self.kind})"


@dataclass
class _Nurbs:
    """A surface as read, before conversion: full knot vectors (n + p + 1 values each),
    Euclidean control points (nu, nv, 3) in mm, weights (nu, nv) or None."""
    degree: tuple[int, int]
    knots_u: np.ndarray
    knots_v: np.ndarray
    points: np.ndarray
    weights: np.ndarray | None
    box: tuple[float, float, float, float] | None = None  # cut to [u0, u1] x [v0, v1]
    reverse_u: bool = False


@dataclass
class _Face:
    info: CadFace
    load: Callable[[list[str]], _Nurbs]  # appends its warnings to the list given


# ---------------------------------------------------------------- public API

def list_faces(path: str | Path) -> list[CadFace]:
    """The faces of a STEP, IGES or 3DM file, in file order. Raises InputFileError."""
    path = Path(path)
    return [f.info for f in _open(path, _display(path))]


def read_cad(path: str | Path, face: int | str | None = None, scale: float = 1.0, *,
             notes: list[str] | None = None) -> BSplineSurface:
    """The NURBS surface of one face of a STEP (.step/.stp), IGES (.iges/.igs) or Rhino (.3dm)
    file as a clamped `BSplineSurface` in mm, multiplied by `scale`.

    face: index or name; may be left out when the file has one face. notes: a list that
    collects warnings (trimming curves ignored, units assumed); without it they go out as
    `CadImportWarning`s. Raises InputFileError naming the file and the problem: a file with
    several faces and no `face` lists them; an unsupported surface names its entity.
    """
    path = Path(path)
    shown = _display(path)
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise InputFileError(f"{shown}: scale must be a finite number > 0, got {scale!r}")
    faces = _open(path, shown)
    chosen = _choose(faces, face, shown)
    info = chosen.info
    if not info.supported:
        raise InputFileError(f"{shown}: face {info.index} ({info.kind}) is not a NURBS surface: "
                             f"{info.source}; supported are {_supported_text(path)}"
                             f"{_others(faces, info.index)}")
    found: list[str] = []
    nurbs = chosen.load(found)
    try:
        surface = _to_bspline(nurbs, name=info.name or path.stem, scale=float(scale))
    except GeometryError as exc:
        raise InputFileError(f"{shown}: face {info.label()}: {exc}") from None
    for msg in found:
        msg = f"{shown}: face {info.label()}: {msg}"
        if notes is not None:
            notes.append(msg)
        else:
            _warnings.warn(msg, CadImportWarning, stacklevel=2)
    return surface


# ---------------------------------------------------------------- choosing a face

def _choose(faces: list[_Face], face: int | str | None, shown: str) -> _Face:
    listing = _listing([f.info for f in faces])
    if face is None:
        if len(faces) == 1:
            return faces[0]
        raise InputFileError(f"{shown}: {len(faces)} faces, give surface.face: {listing}")
    if isinstance(face, bool) or not isinstance(face, (int, str)):
        raise InputFileError(f"{shown}: face must be an index or a name, got {face!r}")
    if isinstance(face, str):
        named = [f for f in faces if f.info.name == face]
        if len(named) == 1:
            return named[0]
        if len(named) > 1:
            indices = ", ".join(str(f.info.index) for f in named)
            raise InputFileError(f"{shown}: {len(named)} faces are named {face!r} ({indices}); "
                                 f"give the index: {listing}")
        if not face.strip().isdigit():
            raise InputFileError(f"{shown}: no face named {face!r}; the faces are: {listing}")
        face = int(face)
    if not 0 <= face < len(faces):
        raise InputFileError(f"{shown}: face {face} is out of range (the file has {len(faces)}): {listing}")
    return faces[face]


def _listing(faces: list[CadFace]) -> str:
    """`0 'hood' (B-spline), 1 (plane)`; long lists end with how many more there are."""
    shown = ", ".join(f.label() for f in faces[:LISTED_FACES])
    more = len(faces) - LISTED_FACES
    return shown + (f", ... and {more} more (see pipeline.geometry.cad.list_faces)" if more > 0 else "")


def _others(faces: list[_Face], index: int) -> str:
    usable = [f.info for f in faces if f.info.supported and f.info.index != index]
    return f"; B-spline faces in the file: {_listing(usable)}" if usable else ""


def _supported_text(path: Path) -> str:
    return {"step": "STEP B_SPLINE_SURFACE_WITH_KNOTS, rational or not",
            "iges": "IGES entity 128, alone or under 144, 143 or a B-rep face 510",
            "3dm": "Rhino NURBS surfaces and NURBS Brep faces"}[FORMATS[path.suffix.lower()]]


def _display(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _open(path: Path, shown: str) -> list[_Face]:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputFileError(f"{shown}: unsupported CAD format '{path.suffix}'; expected "
                             f"{', '.join(FORMATS)}")
    if not path.is_file():
        raise InputFileError(f"{shown}: no such file")
    try:
        faces = _read_3dm(path, shown) if fmt == "3dm" else _read_occ(path, shown, fmt)
    except ImportError as exc:
        raise InputFileError(f"{shown}: reading {fmt.upper()} files needs the Python package "
                             f"{_PACKAGES[fmt]} (pip install {_PACKAGES[fmt]}): {exc}") from None
    return faces


# ---------------------------------------------------------------- conversion to BSplineSurface

def _to_bspline(n: _Nurbs, name: str, scale: float) -> BSplineSurface:
    p, q = n.degree
    if p < 1 or q < 1:
        raise GeometryError(f"degree ({p}, {q}): each degree must be at least 1")
    w = np.ones(n.points.shape[:2]) if n.weights is None else np.asarray(n.weights, dtype=float)
    if not np.all(np.isfinite(w) & (w > 0)):
        raise GeometryError("weights must be finite and > 0")
    hom = np.concatenate([n.points * w[..., None], w[..., None]], axis=2)
    ku, kv = np.asarray(n.knots_u, dtype=float), np.asarray(n.knots_v, dtype=float)
    for axis, (knots, deg) in enumerate(((ku, p), (kv, q))):
        if knots.size != hom.shape[axis] + deg + 1 or np.any(np.diff(knots) < 0):
            raise GeometryError(f"knots along {'uv'[axis]}: expected {hom.shape[axis] + deg + 1} "
                                f"non-decreasing values, got {knots.size}")
    box = n.box or (ku[p], ku[-p - 1], kv[q], kv[-q - 1])
    hom, ku = restrict(hom, ku, p, box[0], box[1], axis=0)
    hom, kv = restrict(hom, kv, q, box[2], box[3], axis=1)
    if n.reverse_u:
        ku = ku[0] + ku[-1] - ku[::-1]
        hom = hom[::-1]
    w = hom[..., 3]
    points = hom[..., :3] / w[..., None] * scale
    weights = None if np.ptp(w) <= 1e-15 * np.abs(w).max() else w
    return BSplineSurface(points, ku, kv, (p, q), weights, name=name)


def insert_knot(hom: np.ndarray, knots: np.ndarray, degree: int, t: float,
                axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Insert the knot t once (Boehm): the same surface, one more row of control points.

    hom: homogeneous control points (..., 4) with the knot direction on `axis`; knots: the
    full vector (n + p + 1,); t inside the span [t_p, t_n]. With t_k <= t < t_k+1 and s the
    multiplicity of t, points k - p + 1 .. k - s become affine combinations of their neighbours
    (weights (t - t_i) / (t_i+p - t_i)), the rest shift by one.
    """
    P = np.moveaxis(hom, axis, 0)
    n = P.shape[0]
    k = int(np.searchsorted(knots, t, side="right")) - 1
    s = int(np.count_nonzero(knots == t))
    Q = np.empty((n + 1,) + P.shape[1:])
    Q[:k - degree + 1] = P[:k - degree + 1]
    for i in range(k - degree + 1, k - s + 1):
        a = (t - knots[i]) / (knots[i + degree] - knots[i])
        Q[i] = a * P[i] + (1.0 - a) * P[i - 1]
    Q[k - s + 1:] = P[k - s:]
    return np.moveaxis(Q, 0, axis), np.insert(knots, k + 1, t)


def restrict(hom: np.ndarray, knots: np.ndarray, degree: int, a: float, b: float,
             axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The piece over [a, b] of one direction, with clamped knots: insert a and b until each
    has multiplicity p + 1, then drop the control points and knots outside. With [a, b] the
    domain [t_p, t_n] this clamps an unclamped vector. Exact: the surface is unchanged on
    [a, b]. Parameters within KNOT_SNAP of a knot are taken as that knot."""
    knots = np.asarray(knots, dtype=float)
    tol = KNOT_SNAP * (knots[-1] - knots[0])
    lo, hi = knots[degree], knots[-degree - 1]
    a, b = _snap(a, knots, tol), _snap(b, knots, tol)
    if not lo - tol <= a < b <= hi + tol:
        raise GeometryError(f"parameter range [{a:.9g}, {b:.9g}] is not inside the knot domain "
                            f"[{lo:.9g}, {hi:.9g}]")
    a, b = max(a, lo), min(b, hi)
    for t in (a, b):
        for _ in range(degree + 1 - int(np.count_nonzero(knots == t))):
            hom, knots = insert_knot(hom, knots, degree, t, axis)
    start = int(np.flatnonzero(knots == a)[-1]) - degree
    stop = int(np.flatnonzero(knots == b)[0]) + degree  # index of the last knot kept
    hom = np.take(hom, np.arange(start, stop - degree), axis=axis)
    return hom, knots[start:stop + 1].copy()


def _snap(t: float, knots: np.ndarray, tol: float) -> float:
    near = knots[np.abs(knots - t) <= tol]
    return float(near[0]) if near.size else float(t)


# ---------------------------------------------------------------- STEP and IGES (OpenCascade)

_OCC_KINDS = {"GeomAbs_Plane": "plane", "GeomAbs_Cylinder": "cylinder", "GeomAbs_Cone": "cone",
              "GeomAbs_Sphere": "sphere", "GeomAbs_Torus": "torus", "GeomAbs_BezierSurface": "Bezier",
              "GeomAbs_BSplineSurface": "B-spline", "GeomAbs_SurfaceOfRevolution": "surface of revolution",
              "GeomAbs_SurfaceOfExtrusion": "surface of extrusion", "GeomAbs_OffsetSurface": "offset surface",
              "GeomAbs_OtherSurface": "other surface"}


def _occ_setup(fmt: str) -> None:
    """Quiet OpenCascade's console output and set the reading parameters we rely on."""
    from OCP.Interface import Interface_Static
    from OCP.Message import Message, Message_Gravity
    for printer in Message.DefaultMessenger_s().Printers():
        printer.SetTraceLevel(Message_Gravity.Message_Fail)
    if fmt == "iges":
        from OCP.IGESControl import IGESControl_Controller
        IGESControl_Controller.Init_s()
        # 1 (the default) splits C0 B-spline surfaces into C1 pieces: keep each surface whole
        Interface_Static.SetIVal_s("read.iges.bspline.continuity", 0)
    else:
        from OCP.STEPControl import STEPControl_Controller
        STEPControl_Controller.Init_s()
    Interface_Static.SetCVal_s("xstep.cascade.unit", "MM")  # the unit the readers convert to


def _read_occ(path: Path, shown: str, fmt: str) -> list[_Face]:
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    _occ_setup(fmt)
    if fmt == "iges":
        from OCP.IGESControl import IGESControl_Reader
        reader = IGESControl_Reader()
    else:
        from OCP.STEPControl import STEPControl_Reader
        reader = STEPControl_Reader()
    status = reader.ReadFile(str(path))
    if status != IFSelect_RetDone:
        raise InputFileError(f"{shown}: not a readable {fmt.upper()} file (OpenCascade: "
                             f"{getattr(status, 'name', status)})")
    reader.TransferRoots()
    shape = reader.OneShape()
    transfer = reader.WS().TransferReader()
    model = reader.IGESModel() if fmt == "iges" else None
    parents = _iges_parents(model) if fmt == "iges" else {}
    faces: list[_Face] = []
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        face = TopoDS.Face(explorer.Current())
        explorer.Next()
        adaptor = BRepAdaptor_Surface(face, False)
        kind = _OCC_KINDS.get(adaptor.GetType().name, "other surface")
        if kind in ("B-spline", "Bezier") and (adaptor.IsURational() or adaptor.IsVRational()):
            kind = f"rational {kind}"
        entity = transfer.EntityFromShapeResult(face, 1)
        name, source = (_iges_source(entity, parents, model) if fmt == "iges" else _step_source(entity))
        info = CadFace(index=len(faces), name=name, kind=kind, source=source)
        faces.append(_Face(info, _occ_loader(face)))
    if not faces:
        raise InputFileError(f"{shown}: no faces found{_iges_contents(reader) if fmt == 'iges' else ''}")
    return faces


def _text(handle) -> str:
    """A TCollection string handle (or None) as a Python string."""
    if handle is None:
        return ""
    try:
        return str(handle.ToCString()).strip()
    except (AttributeError, RuntimeError):
        return ""


def _step_source(entity) -> tuple[str, str]:
    """(name, description) of a STEP face entity (ADVANCED_FACE) and its surface."""
    if entity is None:
        return "", "a STEP face"
    geometry = entity.FaceGeometry() if hasattr(entity, "FaceGeometry") else None
    name = _text(entity.Name()) or (_text(geometry.Name()) if geometry is not None else "")
    target = geometry if geometry is not None else entity
    step_type = re.sub(r"(?<!^)(?=[A-Z])", "_", target.DynamicType().Name().removeprefix("StepGeom_")
                       .removeprefix("StepShape_")).upper()
    return name, f"STEP {step_type}"


def _iges_name(entity) -> str:
    if entity is None:
        return ""
    if entity.HasName():
        return _text(entity.NameValue())
    return _text(entity.ShortLabel()) if entity.HasShortLabel() else ""


def _iges_describe(entity) -> str:
    number = entity.TypeNumber()
    return f"entity {number} ({IGES_ENTITIES.get(number, 'unknown entity')})"


_IGES_TRIMMING = (143, 144, 510)  # bounded surface, trimmed surface, B-rep face: each has a Surface()


def _iges_parents(model) -> dict:
    """Directory-entry number of each surface -> the trimming entity (143, 144, 510) using it."""
    parents = {}
    for i in range(1, model.NbEntities() + 1):
        entity = model.Entity(i)
        if entity.TypeNumber() in _IGES_TRIMMING and hasattr(entity, "Surface"):
            parents[model.DNum(entity.Surface())] = entity
    return parents


def _iges_source(entity, parents: dict, model) -> tuple[str, str]:
    """(name, description) of the IGES entity a face came from: `entity 144 (trimmed surface)
    on entity 128 (rational B-spline surface)`. OpenCascade maps a face to its surface entity;
    the trimming entity that uses that surface is looked up in `parents`."""
    if entity is None:
        return "", "an IGES face"
    if entity.TypeNumber() in _IGES_TRIMMING and hasattr(entity, "Surface"):
        parent, basis = entity, entity.Surface()
    else:
        parent, basis = parents.get(model.DNum(entity)), entity
    if parent is None:
        return _iges_name(basis), _iges_describe(basis)
    return (_iges_name(parent) or _iges_name(basis),
            f"{_iges_describe(parent)} on {_iges_describe(basis)}")


def _iges_contents(reader) -> str:
    """`; the file holds entities 110 (line) x 3, 116 (point)` for a file without faces."""
    model = reader.IGESModel()
    counts: dict[int, int] = {}
    for i in range(1, model.NbEntities() + 1):
        number = model.Entity(i).TypeNumber()
        counts[number] = counts.get(number, 0) + 1
    if not counts:
        return ""
    parts = [f"{n} ({IGES_ENTITIES.get(n, 'unknown entity')})" + (f" x {c}" if c > 1 else "")
             for n, c in sorted(counts.items())]
    return f"; the file holds entities {', '.join(parts)}"


def _occ_loader(face) -> Callable[[list[str]], _Nurbs]:
    def load(found: list[str]) -> _Nurbs:
        from OCP.BRep import BRep_Tool
        from OCP.Geom import Geom_BSplineSurface, Geom_RectangularTrimmedSurface
        from OCP.GeomConvert import GeomConvert
        from OCP.TopAbs import TopAbs_REVERSED

        geom = BRep_Tool.Surface_s(face)  # with the face's location applied
        bounds = None
        if isinstance(geom, Geom_RectangularTrimmedSurface):
            bounds = geom.Bounds()
            geom = geom.BasisSurface()
        if not isinstance(geom, Geom_BSplineSurface):  # Bezier: convert exactly
            geom = GeomConvert.SurfaceToBSplineSurface_s(geom)
        geom = geom.Copy()
        periods = (geom.UPeriod() if geom.IsUPeriodic() else None,
                   geom.VPeriod() if geom.IsVPeriodic() else None)
        if geom.IsUPeriodic():
            geom.SetUNotPeriodic()
        if geom.IsVPeriodic():
            geom.SetVNotPeriodic()
        nurbs = _occ_arrays(geom)
        domain = tuple(geom.Bounds())
        box, exact = _occ_trim_box(face, domain)
        if bounds is not None:  # a rectangular trim of the surface itself
            box = (max(box[0], bounds[0]), min(box[1], bounds[1]),
                   max(box[2], bounds[2]), min(box[3], bounds[3]))
        box = _into_period(box, domain, periods)
        usable = box[0] < box[1] and box[2] < box[3] and _inside(box, domain)
        nurbs.box = box if usable else domain
        if not exact:
            where = (f"the surface is cut to their parameter box u [{box[0]:.6g}, {box[1]:.6g}] x "
                     f"v [{box[2]:.6g}, {box[3]:.6g}]" if usable else "the whole surface is used")
            found.append(f"trimmed by curves that are not parameter lines: trimming curves ignored, {where}")
        elif not usable:
            found.append("its boundary lies outside the surface's parameter domain: "
                         "the whole surface is used")
        nurbs.reverse_u = face.Orientation() == TopAbs_REVERSED
        return nurbs
    return load


def _into_period(box, domain, periods):
    """Shift a box given in another period of a periodic direction into the domain."""
    box = list(box)
    for axis, period in enumerate(periods):
        if period:
            lo = domain[2 * axis]
            k = math.floor((box[2 * axis] - lo) / period + KNOT_SNAP)
            box[2 * axis] -= k * period
            box[2 * axis + 1] -= k * period
    return tuple(box)


def _inside(box, domain, rel: float = 1e-9) -> bool:
    tol_u = rel * (domain[1] - domain[0])
    tol_v = rel * (domain[3] - domain[2])
    return (box[0] >= domain[0] - tol_u and box[1] <= domain[1] + tol_u
            and box[2] >= domain[2] - tol_v and box[3] <= domain[3] + tol_v)


def _occ_arrays(geom) -> _Nurbs:
    """Poles, weights and the full knot vectors of a non-periodic Geom_BSplineSurface."""
    nu, nv = geom.NbUPoles(), geom.NbVPoles()
    points = np.array([[geom.Pole(i, j).Coord() for j in range(1, nv + 1)] for i in range(1, nu + 1)])
    weights = None
    if geom.IsURational() or geom.IsVRational():
        weights = np.array([[geom.Weight(i, j) for j in range(1, nv + 1)] for i in range(1, nu + 1)])

    def flat(count, knot, mult):
        return np.repeat([knot(i) for i in range(1, count + 1)], [mult(i) for i in range(1, count + 1)])

    ku = flat(geom.NbUKnots(), geom.UKnot, geom.UMultiplicity)
    kv = flat(geom.NbVKnots(), geom.VKnot, geom.VMultiplicity)
    return _Nurbs((geom.UDegree(), geom.VDegree()), ku, kv, points, weights)


def _occ_trim_box(face, domain) -> tuple[tuple[float, float, float, float], bool]:
    """The parameter box of the face's boundary, and whether the face is exactly that box
    (one wire whose pcurves all run along the box's sides: natural or rectangular trim)."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve2d
    from OCP.BRepTools import BRepTools
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_WIRE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    wires = 0
    explorer = TopExp_Explorer(face, TopAbs_WIRE)
    while explorer.More():
        wires += 1
        explorer.Next()
    if wires == 0:
        return tuple(domain), True
    uv = []
    explorer = TopExp_Explorer(face, TopAbs_EDGE)
    try:
        while explorer.More():
            curve = BRepAdaptor_Curve2d(TopoDS.Edge(explorer.Current()), face)
            for t in np.linspace(curve.FirstParameter(), curve.LastParameter(), TRIM_SAMPLES):
                uv.append(curve.Value(float(t)).Coord())
            explorer.Next()
    except Exception:  # an edge without a usable pcurve (OpenCascade raises Standard_Failure kinds)
        return tuple(domain), False
    uv = np.array(uv)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    tol = TRIM_ON_SIDE * np.array([domain[1] - domain[0], domain[3] - domain[2]])
    on_side = ((np.abs(uv[:, 0] - lo[0]) <= tol[0]) | (np.abs(uv[:, 0] - hi[0]) <= tol[0])
               | (np.abs(uv[:, 1] - lo[1]) <= tol[1]) | (np.abs(uv[:, 1] - hi[1]) <= tol[1]))
    if wires == 1 and bool(on_side.all()):
        box = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
        # snap to the domain where the sides are the natural boundary
        box = tuple(d if abs(b - d) <= t else b for b, d, t in zip(box, domain, np.repeat(tol, 2)))
        return box, True
    return tuple(BRepTools.UVBounds_s(face)), False


# ---------------------------------------------------------------- 3DM (rhino3dm)

def _read_3dm(path: Path, shown: str) -> list[_Face]:
    import rhino3dm

    model = rhino3dm.File3dm.Read(str(path))
    if model is None:
        raise InputFileError(f"{shown}: not a readable 3DM file (rhino3dm could not open it)")
    units = model.Settings.ModelUnitSystem
    unit_notes: list[str] = []
    if units == rhino3dm.UnitSystem.CustomUnits:
        raise InputFileError(f"{shown}: the model has custom units, which rhino3dm does not report; "
                             f"set the model units in Rhino (Units in the document properties) "
                             f"and save again")
    if units in (getattr(rhino3dm.UnitSystem, "None"), rhino3dm.UnitSystem.Unset):
        factor = 1.0
        unit_notes.append("the model has no unit system: taken as mm")
    else:
        factor = float(rhino3dm.UnitSystem.UnitScale(units, rhino3dm.UnitSystem.Millimeters))
    tolerance_mm = float(model.Settings.ModelAbsoluteTolerance) * factor
    faces: list[_Face] = []
    skipped: dict[str, int] = {}
    for number, obj in enumerate(model.Objects):
        geometry, name = obj.Geometry, obj.Attributes.Name or ""
        if isinstance(geometry, rhino3dm.Brep):
            single = len(geometry.Faces) == 1
            for k in range(len(geometry.Faces)):
                brep_face = geometry.Faces[k]
                surface = _rhino_typed(brep_face.UnderlyingSurface())
                source = f"object {number} (Brep face {k})"
                info = CadFace(len(faces), name, _rhino_kind(surface), source)
                untrimmed = single and geometry.IsSurface
                faces.append(_Face(info, _rhino_loader(surface, factor, unit_notes, geometry, brep_face,
                                                       untrimmed, tolerance_mm)))
        elif isinstance(geometry, rhino3dm.Extrusion):
            faces.append(_Face(CadFace(len(faces), name, "extrusion", f"object {number} (extrusion)"),
                               _rhino_loader(None, factor, unit_notes)))
        elif isinstance(geometry, rhino3dm.Surface):
            surface = _rhino_typed(geometry)
            info = CadFace(len(faces), name, _rhino_kind(surface), f"object {number} (surface)")
            faces.append(_Face(info, _rhino_loader(surface, factor, unit_notes)))
        else:
            kind = type(geometry).__name__
            skipped[kind] = skipped.get(kind, 0) + 1
    if not faces:
        held = ", ".join(f"{n} {k}" for k, n in sorted(skipped.items()))
        raise InputFileError(f"{shown}: no surfaces found" + (f"; the file holds {held}" if held else ""))
    return faces


def _rhino_typed(surface):
    """rhino3dm hands out Brep surfaces as the base `Surface`; its own Encode/Decode round
    trip gives back the actual class (NurbsSurface, RevSurface, ...)."""
    import rhino3dm
    if isinstance(surface, rhino3dm.NurbsSurface):
        return surface
    decoded = rhino3dm.CommonObject.Decode(surface.Encode())
    return decoded if decoded is not None else surface


def _rhino_kind(surface) -> str:
    import rhino3dm
    if isinstance(surface, rhino3dm.NurbsSurface):
        return "rational B-spline" if surface.IsRational else "B-spline"
    for cls, kind in (("RevSurface", "surface of revolution"), ("PlaneSurface", "plane"),
                      ("SumSurface", "sum surface"), ("Extrusion", "extrusion")):
        if isinstance(surface, getattr(rhino3dm, cls, ())):
            return kind
    if surface.IsPlanar():
        return "plane"
    return f"{type(surface).__name__} (not NURBS)"


def _rhino_arrays(ns, factor: float) -> _Nurbs:
    """Control points, weights and full knot vectors of a rhino3dm NurbsSurface."""
    p, q = ns.OrderU - 1, ns.OrderV - 1
    nu, nv = ns.Points.CountU, ns.Points.CountV
    hom = np.array([[tuple(_xyzw(ns.Points[i, j])) for j in range(nv)] for i in range(nu)])
    if ns.IsRational:
        weights = hom[..., 3]
        points = hom[..., :3] / weights[..., None]
    else:
        weights, points = None, hom[..., :3]

    def full(knots):  # Rhino keeps n + p - 1 knots: add the superfluous first and last back
        return np.concatenate([[knots.SuperfluousKnot(True)], np.asarray(knots.ToList(), dtype=float),
                               [knots.SuperfluousKnot(False)]])

    return _Nurbs((p, q), full(ns.KnotsU), full(ns.KnotsV), points * factor, weights)


def _xyzw(point) -> tuple[float, float, float, float]:
    return point.X, point.Y, point.Z, point.W


def _rhino_loader(surface, factor: float, unit_notes: list[str], brep=None, brep_face=None,
                  untrimmed: bool = True, tolerance_mm: float = 0.0) -> Callable[[list[str]], _Nurbs]:
    def load(found: list[str]) -> _Nurbs:
        found.extend(unit_notes)
        nurbs = _rhino_arrays(surface, factor)
        if brep_face is not None:
            nurbs.reverse_u = bool(brep_face.OrientationIsReversed)
            if not untrimmed and not _rhino_natural(nurbs, brep, brep_face, factor, tolerance_mm):
                found.append("trimmed (its edges are not the surface's boundary): trimming curves "
                             "ignored, the whole untrimmed surface is used")
        return nurbs
    return load


def _rhino_natural(nurbs: _Nurbs, brep, brep_face, factor: float, tolerance_mm: float) -> bool:
    """Whether a Brep face is bounded by its surface's own boundary: one loop whose edges all
    lie on the four boundary curves (rhino3dm gives no 2D trims, so this is checked in 3D)."""
    if len(brep_face.Loops) != 1:
        return False
    surface = _to_bspline(nurbs, name="check", scale=1.0)
    d = surface.domain
    s = np.linspace(0.0, 1.0, 2001)
    sides = [surface.points(d.u0 + s * d.width, np.full_like(s, d.v0)),
             surface.points(d.u0 + s * d.width, np.full_like(s, d.v1)),
             surface.points(np.full_like(s, d.u0), d.v0 + s * d.height),
             surface.points(np.full_like(s, d.u1), d.v0 + s * d.height)]
    tol = max(EDGE_ON_BOUNDARY * surface.bbox_diagonal(), tolerance_mm)
    for trim in brep_face.OuterLoop.Trims:
        edge = brep.Edges[trim.EdgeIndex]
        span = edge.Domain
        pts = np.array([_xyz(edge.PointAt(t)) for t in np.linspace(span.T0, span.T1, 9)]) * factor
        if not any(_polyline_distance(pts, side).max() <= tol for side in sides):
            return False
    return True


def _xyz(point) -> tuple[float, float, float]:
    return point.X, point.Y, point.Z


def _polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (m,) from each point (m, 3) to the polyline (k, 3)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("kc,kc->k", ab, ab), 1e-300)
    t = np.einsum("mkc,kc->mk", points[:, None, :] - a[None], ab) / length2
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - foot, axis=2).min(axis=1)
