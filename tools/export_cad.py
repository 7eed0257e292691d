"""Write B-spline surfaces as STEP, IGES or Rhino 3DM files with the CAD libraries' own writers.

    .venv/bin/python tools/export_cad.py configs/surfaces/hood.json configs/surfaces/hood.step
    .venv/bin/python tools/export_cad.py configs/surfaces/hood.json out/hood.igs --units in

The format follows the suffix (.step/.stp, .iges/.igs, .3dm). Used to make the sample files in
configs/surfaces/ and, by tests/test_cad_import.py, to write files for the readers of
`pipeline.geometry.cad` with a different tool than the one under test (OpenCascade's STEP and
IGES writers, rhino3dm's 3DM writer; the reader is our conversion of the library's data).

Units: the surfaces given are in mm; `units` is the length unit of the file ("mm" or "in"). STEP
and IGES: OpenCascade scales the geometry into that unit and records it in the header (STEP
LENGTH_UNIT, IGES global-section unit flag); 3DM: the control points are divided by 25.4 here
and the model unit system is set to inches. Reals are written with 17 significant digits (the
libraries' defaults keep 12 in STEP and 9 in IGES), so a file round-trips to double precision.

Faces are given as (name, geometry) pairs: a `BSplineSurface`, or a geometry of the writing
library (an OpenCascade `TopoDS_Face` for STEP and IGES, a rhino3dm surface or Brep for 3DM), so
tests can also write trimmed faces and planes. Names go where each format keeps them: STEP the
ADVANCED_FACE name, IGES the entity label (8 characters), 3DM the object name.
"""
from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.geometry.bspline import BSplineSurface, load_control_net  # noqa: E402

#: file units the writers know, and their size in mm
UNITS_TO_MM = {"mm": 1.0, "in": 25.4}
_OCC_UNIT = {"step": {"mm": "MM", "in": "INCH"}, "iges": {"mm": "MM", "in": "INCH"}}
_FORMATS = {".step": "step", ".stp": "step", ".iges": "iges", ".igs": "iges", ".3dm": "3dm"}
#: real number format of the STEP and IGES writers: 17 significant digits round-trip a double
_FLOAT_FORMAT = "%.16E"

Faces = Sequence[tuple[str, Any]]


# ---------------------------------------------------------------- OpenCascade (STEP, IGES)

def _occ_quiet() -> None:
    """OpenCascade prints its transfer statistics to stdout; keep only failures."""
    from OCP.Message import Message, Message_Gravity
    for printer in Message.DefaultMessenger_s().Printers():
        printer.SetTraceLevel(Message_Gravity.Message_Fail)


def occ_surface(surface: BSplineSurface):
    """The surface as an OpenCascade `Geom_BSplineSurface` (knots with multiplicities)."""
    from OCP.collections import Array1_double, Array1_int, Array2_double, Array2_gp_Pnt
    from OCP.Geom import Geom_BSplineSurface
    from OCP.gp import gp_Pnt

    def array1(values, cls):
        out = cls(1, len(values))
        for i, x in enumerate(values):
            out.SetValue(i + 1, x)
        return out

    nu, nv = surface.shape
    poles = Array2_gp_Pnt(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            poles.SetValue(i + 1, j + 1, gp_Pnt(*map(float, surface.control_points[i, j])))
    ku, mu = np.unique(surface.knots_u, return_counts=True)
    kv, mv = np.unique(surface.knots_v, return_counts=True)
    args = (array1([float(k) for k in ku], Array1_double), array1([float(k) for k in kv], Array1_double),
            array1([int(m) for m in mu], Array1_int), array1([int(m) for m in mv], Array1_int),
            *surface.degree)
    if surface.weights is None:
        return Geom_BSplineSurface(poles, *args)
    weights = Array2_double(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            weights.SetValue(i + 1, j + 1, float(surface.weights[i, j]))
    return Geom_BSplineSurface(poles, weights, *args)


def occ_face(surface: BSplineSurface):
    """An untrimmed OpenCascade face on the surface (its natural parameter rectangle)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    return BRepBuilderAPI_MakeFace(occ_surface(surface), 1e-7).Face()


def _xcaf_document(faces: Faces):
    """An XCAF document holding the faces as one compound, each face named."""
    from OCP.BRep import BRep_Builder
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDocStd import TDocStd_Document
    from OCP.TopoDS import TopoDS_Compound
    from OCP.XCAFDoc import XCAFDoc_DocumentTool

    shapes = [(name, occ_face(g) if isinstance(g, BSplineSurface) else g) for name, g in faces]
    doc = TDocStd_Document(TCollection_ExtendedString("XmlXCAF"))
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    builder, compound = BRep_Builder(), TopoDS_Compound()
    builder.MakeCompound(compound)
    for _, shape in shapes:
        builder.Add(compound, shape)
    label = tool.AddShape(compound, False)
    TDataStd_Name.Set_s(label, TCollection_ExtendedString(" ".join(n for n, _ in shapes if n) or "faces"))
    for name, shape in shapes:
        if name:
            TDataStd_Name.Set_s(tool.AddSubShape(label, shape), TCollection_ExtendedString(name))
    return doc


class _StaticParams:
    """Set OpenCascade's global exchange parameters for one write and restore them after."""

    def __init__(self, **values: str | int):
        self.values = {k.replace("__", "."): v for k, v in values.items()}
        self.saved: dict[str, Any] = {}

    def __enter__(self):
        from OCP.Interface import Interface_Static
        for key, value in self.values.items():
            if isinstance(value, int):
                self.saved[key] = Interface_Static.IVal_s(key)
                ok = Interface_Static.SetIVal_s(key, value)
            else:
                self.saved[key] = Interface_Static.CVal_s(key)
                ok = Interface_Static.SetCVal_s(key, value)
            if not ok:
                raise ValueError(f"OpenCascade refused the parameter {key} = {value!r}")
        return self

    def __exit__(self, *exc):
        from OCP.Interface import Interface_Static
        for key, value in self.saved.items():
            (Interface_Static.SetIVal_s if isinstance(value, int) else Interface_Static.SetCVal_s)(key, value)


def step_bytes(faces: Faces, *, units: str = "mm", timestamp: str | None = None) -> bytes:
    """The faces as a STEP AP214 file (one shell-based surface model), reals with 17 digits.
    timestamp: the header's FILE_NAME time stamp (default now), fixed for reproducible files."""
    from OCP.STEPCAFControl import STEPCAFControl_Controller, STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_AsIs
    from OCP.StepData import StepData_StepWriter

    _occ_quiet()
    STEPCAFControl_Controller.Init_s()
    doc = _xcaf_document(faces)
    with _StaticParams(write__step__unit=_OCC_UNIT["step"][units], write__stepcaf__subshapes__name=1):
        writer = STEPCAFControl_Writer()
        if not writer.Transfer(doc, STEPControl_AsIs):
            raise RuntimeError("OpenCascade could not transfer the faces to STEP")
        step = writer.ChangeWriter()
        if timestamp is not None:
            from OCP.APIHeaderSection import APIHeaderSection_MakeHeader
            from OCP.TCollection import TCollection_HAsciiString
            APIHeaderSection_MakeHeader(step.Model()).SetTimeStamp(TCollection_HAsciiString(timestamp))
        out = StepData_StepWriter(step.Model())
        out.FloatWriter().SetFormat(_FLOAT_FORMAT)
        out.SendModel(step.WS().Protocol())
        buf = io.BytesIO()
        if not out.Print(buf):
            raise RuntimeError("OpenCascade could not write the STEP file")
    return buf.getvalue()


def iges_bytes(faces: Faces, *, units: str = "mm", timestamp: str | None = None,
               brep: bool = False) -> bytes:
    """The faces as an IGES 5.3 file, reals with 17 digits: each face an entity 144 (trimmed
    surface) on its entity 128 (rational B-spline surface), or with `brep` a manifold solid
    B-rep object (186) whose faces (510) lie on the 128s. timestamp: the global section's
    dates, as IGES writes them (15H)YYYYMMDD.HHNNSS."""
    from OCP.IGESCAFControl import IGESCAFControl_Writer
    from OCP.IGESControl import IGESControl_Controller
    from OCP.IGESData import IGESData_IGESWriter

    _occ_quiet()
    IGESControl_Controller.Init_s()
    doc = _xcaf_document(faces)
    with _StaticParams(write__iges__unit=_OCC_UNIT["iges"][units], write__iges__brep__mode=int(brep)):
        writer = IGESCAFControl_Writer()
        if not writer.Transfer(doc):
            raise RuntimeError("OpenCascade could not transfer the faces to IGES")
        model = writer.Model()
        if timestamp is not None:
            from OCP.TCollection import TCollection_HAsciiString
            section = model.GlobalSection()
            section.SetDate(TCollection_HAsciiString(timestamp))
            section.SetLastChangeDate(TCollection_HAsciiString(timestamp))
            model.SetGlobalSection(section)
        out = IGESData_IGESWriter(model)
        out.FloatWriter().SetFormat(_FLOAT_FORMAT)
        out.SendModel(model.Protocol())
        buf = io.BytesIO()
        if not out.Print(buf):
            raise RuntimeError("OpenCascade could not write the IGES file")
    return buf.getvalue()


# ---------------------------------------------------------------- rhino3dm (3DM)

def rhino_surface(surface: BSplineSurface, factor: float = 1.0):
    """The surface as a rhino3dm `NurbsSurface`, control points multiplied by `factor`.

    Rhino's knot vectors omit the two superfluous end knots (n + p - 1 knots); control points
    are set in homogeneous form (x w, y w, z w, w), as `NurbsSurfacePointList.__setitem__` takes.
    """
    import rhino3dm
    p, q = surface.degree
    nu, nv = surface.shape
    rational = surface.weights is not None
    ns = rhino3dm.NurbsSurface.Create(3, rational, p + 1, q + 1, nu, nv)
    for i, k in enumerate(surface.knots_u[1:-1]):
        ns.KnotsU[i] = float(k)
    for i, k in enumerate(surface.knots_v[1:-1]):
        ns.KnotsV[i] = float(k)
    w = surface.weights if rational else np.ones((nu, nv))
    for i in range(nu):
        for j in range(nv):
            x, y, z = (surface.control_points[i, j] * factor * w[i, j]).tolist()
            ns.Points[i, j] = rhino3dm.Point4d(x, y, z, float(w[i, j]))
    if not ns.IsValid:
        raise ValueError(f"rhino3dm finds the surface {surface.name!r} invalid")
    return ns


def dm_bytes(faces: Faces, *, units: str = "mm", as_brep: bool = True, timestamp: str | None = None) -> bytes:
    """The faces as a Rhino 3DM file (version 7), one named object each. A `BSplineSurface`
    becomes a one-face Brep when `as_brep` (how Rhino itself stores a surface), else a bare
    NurbsSurface object."""
    import rhino3dm
    model = rhino3dm.File3dm()
    model.Settings.ModelUnitSystem = {"mm": rhino3dm.UnitSystem.Millimeters,
                                      "in": rhino3dm.UnitSystem.Inches}[units]
    factor = 1.0 / UNITS_TO_MM[units]
    for name, geometry in faces:
        attributes = rhino3dm.ObjectAttributes()
        attributes.Name = name
        if isinstance(geometry, BSplineSurface):
            geometry = rhino_surface(geometry, factor)
            if as_brep:
                geometry = rhino3dm.Brep.CreateFromSurface(geometry)
        if isinstance(geometry, rhino3dm.Brep):
            model.Objects.AddBrep(geometry, attributes)
        else:
            model.Objects.AddSurface(geometry, attributes)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "model.3dm")
        if not model.Write(path, 7):
            raise RuntimeError("rhino3dm could not write the 3DM file")
        return Path(path).read_bytes()


# ---------------------------------------------------------------- files

def export(path: str | Path, faces: Faces, *, units: str = "mm", reproducible: bool = False) -> Path:
    """Write the faces to `path` in the format of its suffix, atomically (temp file, rename).
    reproducible: fixed header dates (STEP, IGES), so the same faces give the same bytes."""
    path = Path(path)
    fmt = _FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ValueError(f"{path}: unknown CAD suffix {path.suffix!r}; expected one of {', '.join(_FORMATS)}")
    if units not in UNITS_TO_MM:
        raise ValueError(f"units must be one of {', '.join(UNITS_TO_MM)}, got {units!r}")
    stamps = {"step": "2000-01-01T00:00:00", "iges": "20000101.000000", "3dm": None}
    stamp = stamps[fmt] if reproducible else None
    data = {"step": step_bytes, "iges": iges_bytes, "3dm": dm_bytes}[fmt](faces, units=units, timestamp=stamp)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("net", type=Path, help="control-net file (JSON or YAML, mm)")
    parser.add_argument("out", type=Path, help="file to write: .step/.stp, .iges/.igs or .3dm")
    parser.add_argument("--units", choices=sorted(UNITS_TO_MM), default="mm", help="length unit of the file")
    parser.add_argument("--name", help="face name (default: the net's name)")
    parser.add_argument("--reproducible", action="store_true",
                        help="fixed header dates, so that the same net gives the same file")
    args = parser.parse_args(argv)
    surface = load_control_net(args.net)
    path = export(args.out, [(args.name or surface.name, surface)], units=args.units,
                  reproducible=args.reproducible)
    print(f"{path}: {surface.name} {surface.shape[0]}x{surface.shape[1]} degree {surface.degree}, "
          f"units {args.units}, {path.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
