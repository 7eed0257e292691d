"""CAD import (pipeline.geometry.cad): STEP, IGES and Rhino 3DM.

Every file read here was written by another tool than the reader: OpenCascade's STEP and IGES
writers and rhino3dm's 3DM writer (through tools/export_cad.py), or a minimal IGES 5.3 writer
in this file that follows the spec's entity 128 layout with nothing from OpenCascade. The read
surface is compared with the one written on a grid: points to 1e-9 of the bbox diagonal, unit
normals to 1e-9, second derivatives to 1e-9 of their size; and with the libraries' own
evaluators (OpenCascade's D2, rhino3dm's PointAt and NormalAt) and a closed form (the cylinder).
"""
from __future__ import annotations

import importlib.util
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import BSpline

from pipeline.config import JobConfig, load_config
from pipeline.errors import ConfigError, InputFileError
from pipeline.geometry import cad
from pipeline.geometry.bspline import BSplineSurface, load_control_net
from pipeline.geometry.cad import CadImportWarning, list_faces, read_cad

ROOT = Path(__file__).resolve().parent.parent
SURFACES = ROOT / "configs" / "surfaces"
TOL = 1e-9
RADIUS = 40.0

_spec = importlib.util.spec_from_file_location("export_cad", ROOT / "tools" / "export_cad.py")
export_cad = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(export_cad)

SUFFIX = {"step": ".step", "iges": ".igs", "3dm": ".3dm"}


# ---------------------------------------------------------------- sample surfaces

def hood() -> BSplineSurface:
    return load_control_net(SURFACES / "hood.json")


def half_cylinder() -> BSplineSurface:
    """Exact half cylinder x^2 + y^2 = R^2 (rational: two quarter arcs with weights sqrt(1/2),
    a double knot at u = 0.5) swept along z by a cubic with non-uniform knots."""
    w = math.sqrt(0.5)
    arc = np.array([[RADIUS, 0], [RADIUS, RADIUS], [0, RADIUS], [-RADIUS, RADIUS], [-RADIUS, 0]])
    z = np.array([0.0, 8.0, 30.0, 45.0, 70.0, 90.0])
    ctrl = np.array([[[x, y, zj] for zj in z] for x, y in arc])
    weights = np.repeat(np.array([1, w, 1, w, 1])[:, None], len(z), axis=1)
    return BSplineSurface(ctrl, [0, 0, 0, 0.5, 0.5, 1, 1, 1], [0, 0, 0, 0, 0.3, 0.7, 1, 1, 1, 1],
                          (2, 3), weights, name="fender")


SAMPLES = {"hood": hood, "fender": half_cylinder}


def grid(surface: BSplineSurface, n=(24, 19)) -> tuple[np.ndarray, np.ndarray]:
    """A grid over the domain, its edges included, that misses the interior knots of both
    samples (at a knot one-sided derivatives may differ)."""
    d = surface.domain
    u, v = np.meshgrid(np.linspace(d.u0, d.u1, n[0]), np.linspace(d.v0, d.v1, n[1]))
    return u.ravel(), v.ravel()


def unit_normals(d) -> np.ndarray:
    n = np.cross(d.r_u, d.r_v)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def assert_same_surface(read: BSplineSurface, ref: BSplineSurface, u=None, v=None) -> None:
    """Points to TOL of the bbox diagonal, unit normals to TOL, 2nd derivatives to TOL of their size."""
    if u is None:
        u, v = grid(ref)
    a, b = read.evaluate(u, v, order=2), ref.evaluate(u, v, order=2)
    diag = ref.bbox_diagonal()
    assert np.abs(a.r - b.r).max() <= TOL * diag
    assert np.abs(unit_normals(a) - unit_normals(b)).max() <= TOL
    for field in ("r_uu", "r_uv", "r_vv"):
        ref_d = getattr(b, field)
        assert np.abs(getattr(a, field) - ref_d).max() <= TOL * max(1.0, np.abs(ref_d).max()), field


def write(tmp_path: Path, fmt: str, faces, units: str = "mm", stem: str = "model", **kw) -> Path:
    path = tmp_path / f"{stem}{SUFFIX[fmt]}"
    if fmt == "3dm" and kw:
        path.write_bytes(export_cad.dm_bytes(faces, units=units, **kw))
        return path
    return export_cad.export(path, faces, units=units)


# ---------------------------------------------------------------- round trips

@pytest.mark.parametrize("sample", sorted(SAMPLES))
@pytest.mark.parametrize("fmt", sorted(SUFFIX))
def test_round_trip(tmp_path, fmt, sample):
    ref = SAMPLES[sample]()
    path = write(tmp_path, fmt, [(sample, ref)])
    notes: list[str] = []
    read = read_cad(path, notes=notes)
    assert notes == []
    assert read.name == sample
    assert read.rational == ref.rational and read.degree == ref.degree
    assert read.domain == ref.domain
    assert_same_surface(read, ref)


def test_round_trip_3dm_bare_surface_object(tmp_path):
    """A 3DM NurbsSurface object (not wrapped in a Brep, as other tools may write it)."""
    ref = half_cylinder()
    path = write(tmp_path, "3dm", [("fender", ref)], as_brep=False)
    assert list_faces(path)[0].source == "object 0 (surface)"
    assert_same_surface(read_cad(path), ref)


def test_cylinder_is_exact(tmp_path):
    """Closed-form check for the rational sample: every point on x^2 + y^2 = R^2."""
    surface = read_cad(write(tmp_path, "step", [("fender", half_cylinder())]))
    u, v = grid(surface)
    r = surface.points(u, v)
    assert np.abs(np.hypot(r[:, 0], r[:, 1]) - RADIUS).max() <= 1e-12 * RADIUS * 10


def _occ_surface_of(path: Path):
    from OCP.BRep import BRep_Tool
    from OCP.IGESControl import IGESControl_Reader
    from OCP.STEPControl import STEPControl_Reader
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS
    reader = STEPControl_Reader() if path.suffix == ".step" else IGESControl_Reader()
    reader.ReadFile(str(path))
    reader.TransferRoots()
    explorer = TopExp_Explorer(reader.OneShape(), TopAbs_FACE)
    return BRep_Tool.Surface_s(TopoDS.Face(explorer.Current()))


@pytest.mark.parametrize("fmt", ["step", "iges"])
def test_opencascade_evaluates_the_same(tmp_path, fmt):
    """Our conversion of OpenCascade's poles, weights, knots and multiplicities against
    OpenCascade's own evaluation of the surface it read (D2: up to second derivatives)."""
    from OCP.gp import gp_Pnt, gp_Vec
    ref = half_cylinder()
    path = write(tmp_path, fmt, [("fender", ref)])
    ours, theirs = read_cad(path), _occ_surface_of(path)
    u, v = grid(ref, (9, 7))
    d = ours.evaluate(u, v, order=2)
    out = [gp_Pnt()] + [gp_Vec() for _ in range(5)]
    diag = ref.bbox_diagonal()
    for k in range(u.size):
        theirs.D2(float(u[k]), float(v[k]), *out)
        values = [np.array(o.Coord()) for o in out]  # P, D1U, D1V, D2U, D2V, D2UV
        ours_k = [d.r[k], d.r_u[k], d.r_v[k], d.r_uu[k], d.r_vv[k], d.r_uv[k]]
        for mine, other in zip(ours_k, values):
            assert np.abs(mine - other).max() <= TOL * max(diag, np.abs(other).max())


def test_rhino_evaluates_the_same(tmp_path):
    """Homogeneous control points and the superfluous knots: ours against rhino3dm's PointAt
    and NormalAt on the surface it read."""
    import rhino3dm
    ref = half_cylinder()
    path = write(tmp_path, "3dm", [("fender", ref)])
    ours = read_cad(path)
    face = rhino3dm.File3dm.Read(str(path)).Objects[0].Geometry.Faces[0]
    u, v = grid(ref, (9, 7))
    d = ours.evaluate(u, v, order=1)
    normals = unit_normals(d)
    for k in range(u.size):
        p, n = face.PointAt(u[k], v[k]), face.NormalAt(u[k], v[k])
        assert np.abs(d.r[k] - [p.X, p.Y, p.Z]).max() <= TOL * ref.bbox_diagonal()
        assert np.abs(normals[k] - [n.X, n.Y, n.Z]).max() <= TOL


def test_rhino_periodic_surface_is_clamped(tmp_path):
    """A periodic (unclamped) Rhino surface: knot insertion clamps it without changing it."""
    import rhino3dm
    nu, nv, p = 9, 4, 3
    ns = rhino3dm.NurbsSurface.Create(3, False, p + 1, 2, nu, nv)
    ns.KnotsU.CreatePeriodicKnots(1.0)
    ns.KnotsV.CreateUniformKnots(1.0)
    for i in range(nu):
        a = 2 * math.pi * (i % (nu - p)) / (nu - p)  # the last p points repeat the first p
        for j in range(nv):
            r = 30.0 + 5.0 * math.cos(3 * a) + 2.0 * j
            ns.Points[i, j] = rhino3dm.Point4d(r * math.cos(a), r * math.sin(a), 10.0 * j, 1.0)
    assert ns.IsPeriodic(0) and ns.IsValid
    path = write(tmp_path, "3dm", [("ring", ns)])
    ours = read_cad(path)
    du, dv = ns.Domain(0), ns.Domain(1)
    assert (ours.domain.u0, ours.domain.u1) == pytest.approx((du.T0, du.T1), abs=1e-12)
    u, v = np.meshgrid(np.linspace(du.T0, du.T1, 31), np.linspace(dv.T0, dv.T1, 7))
    r = ours.points(u.ravel(), v.ravel())
    theirs = np.array([[q.X, q.Y, q.Z] for q in (ns.PointAt(a, b) for a, b in zip(u.ravel(), v.ravel()))])
    assert np.abs(r - theirs).max() <= TOL * ours.bbox_diagonal()
    assert np.abs(r[0] - r[30]).max() <= TOL * ours.bbox_diagonal()  # closed: the seam meets


# ---------------------------------------------------------------- IGES written from the spec

def _hollerith(text: str) -> str:
    return f"{len(text)}H{text}"


def _lines(tokens: list[str], width: int) -> list[str]:
    """Free-format parameters cut into lines of at most `width` characters between tokens."""
    lines, line = [], ""
    for token in tokens:
        if line and len(line) + len(token) > width:
            lines.append(line)
            line = ""
        line += token
    return lines + [line]


def write_iges_by_hand(path: Path, entities: list[tuple[str, BSplineSurface | None]], *,
                       unit_flag: int = 1, unit_name: str = "INCH", mm_per_unit: float = 25.4) -> Path:
    """An IGES 5.3 file written from the spec, without OpenCascade: each entity a 128 (rational
    B-spline surface, form 0) with its label in the directory entry, or for None a 116 point.
    Parameters of 128: K1, K2, M1, M2, PROP1-5, knots S then T, weights and control points with
    the first index running fastest, then U0, U1, V0, V1. Coordinates in the file's unit."""
    real = "{:.17E}".format
    glob = ["1H,", "1H;", _hollerith("tests"), _hollerith(path.name), _hollerith("test_cad_import"),
            _hollerith("1.0"), "32", "38", "6", "308", "15", _hollerith("tests"), "1.0", str(unit_flag),
            _hollerith(unit_name), "1", "0.1", _hollerith("20000101.000000"), "1.0E-08", "1000.0",
            _hollerith("tests"), _hollerith("principal strips"), "11", "0", _hollerith("20000101.000000")]
    glob = [t + ("," if i < len(glob) - 1 else ";") for i, t in enumerate(glob)]
    g_lines = _lines(glob, 72)
    d_lines, p_lines = [], []
    for n, (label, surface) in enumerate(entities):
        de = 2 * n + 1
        if surface is None:
            number, params = 116, ["116", real(1.0), real(2.0), real(3.0), "0"]
        else:
            number = 128
            (nu, nv), (p, q) = surface.shape, surface.degree
            w = surface.weights if surface.weights is not None else np.ones((nu, nv))
            xyz = surface.control_points / mm_per_unit
            d = surface.domain
            params = (["128", str(nu - 1), str(nv - 1), str(p), str(q), "0", "0",
                       "0" if surface.rational else "1", "0", "0"]
                      + [real(k) for k in surface.knots_u] + [real(k) for k in surface.knots_v]
                      + [real(w[i, j]) for j in range(nv) for i in range(nu)]
                      + [real(c) for j in range(nv) for i in range(nu) for c in xyz[i, j]]
                      + [real(d.u0), real(d.u1), real(d.v0), real(d.v1)])
        params = [t + ("," if i < len(params) - 1 else ";") for i, t in enumerate(params)]
        body = _lines(params, 64)
        start = len(p_lines) + 1
        p_lines += [f"{line:<64}{de:>8}" for line in body]
        d_lines.append(f"{number:>8}{start:>8}{0:>8}{0:>8}{0:>8}{0:>8}{0:>8}{0:>8}{'00000000':>8}")
        d_lines.append(f"{number:>8}{0:>8}{0:>8}{len(body):>8}{0:>8}{'':>8}{'':>8}{label[:8]:>8}{'':>8}")
    s_lines = ["written by tests/test_cad_import.py from the IGES 5.3 spec"]
    out = []
    for letter, lines in (("S", s_lines), ("G", g_lines), ("D", d_lines), ("P", p_lines)):
        out += [f"{line:<72}{letter}{k:>7}" for k, line in enumerate(lines, start=1)]
    counts = f"S{len(s_lines):>7}G{len(g_lines):>7}D{len(d_lines):>7}P{len(p_lines):>7}"
    out.append(f"{counts:<72}T{1:>7}")
    path.write_text("\n".join(out) + "\n", encoding="ascii")
    return path


@pytest.mark.parametrize("unit", [(1, "INCH", 25.4), (2, "MM", 1.0), (6, "M", 1000.0)])
def test_hand_written_iges_128_in_file_units(tmp_path, unit):
    """Entity 128 laid out by the spec (rational, non-uniform knots, a double knot), in inches,
    mm or metres by the global-section unit flag: back in mm."""
    flag, name, mm = unit
    ref = half_cylinder()
    path = write_iges_by_hand(tmp_path / "fender.igs", [("FENDER", ref)], unit_flag=flag,
                              unit_name=name, mm_per_unit=mm)
    faces = list_faces(path)
    assert [(f.name, f.kind, f.source) for f in faces] == [
        ("FENDER", "rational B-spline", "entity 128 (rational B-spline surface)")]
    assert_same_surface(read_cad(path), ref)


def test_iges_without_surfaces_names_its_entities(tmp_path):
    path = write_iges_by_hand(tmp_path / "points.igs", [("P1", None), ("P2", None)])
    with pytest.raises(InputFileError, match=r"points\.igs: no faces found; the file holds entities "
                                             r"116 \(point\) x 2"):
        read_cad(path)


# ---------------------------------------------------------------- units

def test_inch_files_come_back_in_mm(tmp_path):
    """Files whose header says inches (STEP CONVERSION_BASED_UNIT, IGES unit flag 1, 3DM model
    units) hold coordinates in inches and read back in mm."""
    import rhino3dm
    ref = hood()
    x_in = ref.control_points[0, 1, 1] / 25.4  # -520.238 mm
    for fmt in SUFFIX:
        path = write(tmp_path, fmt, [("hood", ref)], units="in")
        if fmt == "step":
            text = path.read_text()
            assert re.search(r"CONVERSION_BASED_UNIT\('INCH'", text)
            coords = [float(x) for x in re.findall(r"[-+]?\d+\.\d*E[-+]\d+", text)]
        elif fmt == "iges":
            text = path.read_text()
            globs = "".join(line[:72] for line in text.splitlines() if line[72:73] == "G")
            assert ",1,4HINCH," in globs
            coords = [float(x) for x in re.findall(r"[-+]?\d\.\d+E[-+]\d+", text)]
        else:
            model = rhino3dm.File3dm.Read(str(path))
            assert model.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Inches
            srf = model.Objects[0].Geometry.Faces[0].ToNurbsSurface()
            coords = [srf.Points[0, 1].Y]
        assert min(abs(c - x_in) for c in coords) <= 1e-12 * abs(x_in), fmt
        assert_same_surface(read_cad(path), ref)


@pytest.mark.parametrize("prefix, mm", [("$", 1000.0), (".CENTI.", 10.0), (".MICRO.", 1e-3)])
def test_step_si_prefixes(tmp_path, prefix, mm):
    """The sample STEP file with its SI_UNIT prefix edited by hand (metres, cm, microns)."""
    text = (SURFACES / "hood.step").read_text()
    assert text.count("SI_UNIT(.MILLI.,.METRE.)") == 1
    path = tmp_path / "hood.step"
    path.write_text(text.replace("SI_UNIT(.MILLI.,.METRE.)", f"SI_UNIT({prefix},.METRE.)"))
    assert_same_surface(read_cad(path), hood().scaled(mm))


# ---------------------------------------------------------------- several faces, unsupported ones

def _plane_face():
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.gp import gp_Pln
    return BRepBuilderAPI_MakeFace(gp_Pln(), 0.0, 100.0, 0.0, 50.0).Face()


def _three_faces(fmt: str):
    if fmt == "3dm":
        import rhino3dm
        plane = rhino3dm.PlaneSurface(rhino3dm.Plane.WorldXY(), rhino3dm.Interval(0, 100),
                                      rhino3dm.Interval(0, 50))
        return [("hood", hood()), ("fender", export_cad.rhino_surface(half_cylinder())), ("", plane)]
    return [("hood", hood()), ("fender", half_cylinder()), ("", _plane_face())]


UNSUPPORTED = {"step": "STEP PLANE", "iges": "entity 144 (trimmed surface) on entity 108 (plane)",
               "3dm": "object 2 (surface)"}


@pytest.mark.parametrize("fmt", sorted(SUFFIX))
def test_several_faces_are_listed_and_chosen(tmp_path, fmt):
    path = write(tmp_path, fmt, _three_faces(fmt), stem="x")
    with pytest.raises(InputFileError) as err:
        read_cad(path)
    assert str(err.value) == (f"{path}: 3 faces, give surface.face: 0 'hood' (B-spline), "
                              f"1 'fender' (rational B-spline), 2 (plane)")
    assert_same_surface(read_cad(path, face="fender"), half_cylinder())
    assert_same_surface(read_cad(path, face=0), hood())
    assert_same_surface(read_cad(path, face="0"), hood())
    with pytest.raises(InputFileError, match=r"no face named 'roof'; the faces are: 0 'hood'"):
        read_cad(path, face="roof")
    with pytest.raises(InputFileError, match=r"face 3 is out of range \(the file has 3\)"):
        read_cad(path, face=3)


@pytest.mark.parametrize("fmt", sorted(SUFFIX))
def test_unsupported_surface_names_itself(tmp_path, fmt):
    path = write(tmp_path, fmt, _three_faces(fmt), stem="x")
    with pytest.raises(InputFileError) as err:
        read_cad(path, face=2)
    msg = str(err.value)
    expected = f"{path}: face 2 (plane) is not a NURBS surface: {UNSUPPORTED[fmt]}; supported are "
    assert msg.startswith(expected), msg
    assert msg.endswith("B-spline faces in the file: 0 'hood' (B-spline), 1 'fender' (rational B-spline)")


# ---------------------------------------------------------------- trimmed faces

def _trimmed_faces():
    """The hood on [0.1, 0.9] x [0.2, 0.7] (trimmed along parameter lines) and inside the circle
    (u - 0.5)^2 + (v - 0.5)^2 = 0.3^2 of its parameter plane (a curved trim)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeWire
    from OCP.BRepLib import BRepLib
    from OCP.Geom2d import Geom2d_Circle
    from OCP.gp import gp_Ax2d, gp_Dir2d, gp_Pnt2d
    surface = export_cad.occ_surface(hood())
    rectangle = BRepBuilderAPI_MakeFace(surface, 0.1, 0.9, 0.2, 0.7, 1e-7).Face()
    circle = Geom2d_Circle(gp_Ax2d(gp_Pnt2d(0.5, 0.5), gp_Dir2d(1.0, 0.0)), 0.3)
    wire = BRepBuilderAPI_MakeWire(BRepBuilderAPI_MakeEdge(circle, surface).Edge()).Wire()
    disc = BRepBuilderAPI_MakeFace(surface, wire, True).Face()
    BRepLib.BuildCurves3d_s(disc)
    return [("rectangle", rectangle), ("disc", disc)]


@pytest.mark.parametrize("fmt", ["step", "iges"])
def test_trimmed_faces(tmp_path, fmt):
    path = write(tmp_path, fmt, _trimmed_faces())
    ref = hood()
    notes: list[str] = []
    rect = read_cad(path, face="rectangle", notes=notes)
    assert notes == []  # a trim along parameter lines is exact: the surface is cut there
    d = rect.domain
    assert (d.u0, d.u1, d.v0, d.v1) == pytest.approx((0.1, 0.9, 0.2, 0.7), abs=1e-9)
    assert_same_surface(rect, ref, *grid(rect))
    with pytest.warns(CadImportWarning, match=r"face 1 'disc' \(B-spline\): trimmed by curves that are "
                                              r"not parameter lines: trimming curves ignored"):
        disc = read_cad(path, face="disc")
    d = disc.domain
    assert d.u0 <= 0.2 + 1e-9 and d.u1 >= 0.8 - 1e-9 and d.v0 <= 0.2 + 1e-9 and d.v1 >= 0.8 - 1e-9
    assert d.u1 - d.u0 < 0.61 and d.v1 - d.v0 < 0.61
    assert_same_surface(disc, ref, *grid(disc))


def test_iges_brep_faces(tmp_path):
    """Faces of an IGES B-rep (entity 510 on 128) instead of trimmed surfaces (144)."""
    path = tmp_path / "brep.igs"
    path.write_bytes(export_cad.iges_bytes([("hood", hood()), ("fender", half_cylinder())], brep=True))
    faces = list_faces(path)
    assert [(f.name, f.source) for f in faces] == [
        ("hood", "entity 510 (face) on entity 128 (rational B-spline surface)"),
        ("fender", "entity 510 (face) on entity 128 (rational B-spline surface)")]
    assert_same_surface(read_cad(path, face="fender"), half_cylinder())


def test_reversed_face_reverses_u(tmp_path):
    """A face reversed in the file (STEP same_sense .F.): u runs backwards, so that
    r_u x r_v is the face's normal."""
    face = export_cad.occ_face(hood()).Reversed()
    path = write(tmp_path, "step", [("hood", face)])
    assert "ADVANCED_FACE('hood',(#18),#39,.F.)" in path.read_text()
    read, ref = read_cad(path), hood()
    u, v = grid(ref)
    a, b = read.evaluate(1.0 - u, v), ref.evaluate(u, v)
    assert np.abs(a.r - b.r).max() <= TOL * ref.bbox_diagonal()
    assert np.abs(unit_normals(a) + unit_normals(b)).max() <= TOL


@pytest.mark.parametrize("fmt", ["step", "iges"])
def test_located_face(tmp_path, fmt):
    """A face placed by a location (rotation and translation, as in assemblies) comes out
    where the file puts it: the hood with its control points moved the same way."""
    from OCP.gp import gp_Ax1, gp_Dir, gp_Pnt, gp_Trsf, gp_Vec
    from OCP.TopLoc import TopLoc_Location
    trsf = gp_Trsf()
    trsf.SetRotation(gp_Ax1(gp_Pnt(0, 0, 0), gp_Dir(1, 2, 3)), 0.7)
    trsf.SetTranslationPart(gp_Vec(100.0, -50.0, 25.0))
    face = export_cad.occ_face(hood()).Moved(TopLoc_Location(trsf))
    rotation = np.array([[trsf.Value(i, j) for j in (1, 2, 3)] for i in (1, 2, 3)])
    ref = hood()
    moved = ref.with_control_points(ref.control_points @ rotation.T + [100.0, -50.0, 25.0])
    assert_same_surface(read_cad(write(tmp_path, fmt, [("hood", face)])), moved)


def _periodic_occ_face(n: int = 8):
    """A periodic OpenCascade surface (a wavy ring: n periodic poles in u, uniform knots)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.collections import Array1_double, Array1_int, Array2_gp_Pnt
    from OCP.Geom import Geom_BSplineSurface
    from OCP.gp import gp_Pnt

    def array(values, cls):
        out = cls(1, len(values))
        for i, x in enumerate(values):
            out.SetValue(i + 1, x)
        return out

    poles = Array2_gp_Pnt(1, n, 1, 4)
    for i in range(n):
        a = 2 * math.pi * i / n
        for j in range(4):
            r = 30.0 + 5.0 * math.cos(3 * a) + 2.0 * j
            poles.SetValue(i + 1, j + 1, gp_Pnt(r * math.cos(a), r * math.sin(a), 10.0 * j))
    surface = Geom_BSplineSurface(poles, array([float(k) for k in range(n + 1)], Array1_double),
                                  array([0.0, 2.0], Array1_double), array([1] * (n + 1), Array1_int),
                                  array([4, 4], Array1_int), 3, 3, True, False)
    return surface, BRepBuilderAPI_MakeFace(surface, 1e-7).Face()


@pytest.mark.parametrize("fmt", ["step", "iges"])
def test_opencascade_periodic_surface(tmp_path, fmt):
    """Periodic in OpenCascade: made non-periodic, clamped, and equal to the original."""
    surface, face = _periodic_occ_face()
    assert surface.IsUPeriodic()
    read = read_cad(write(tmp_path, fmt, [("ring", face)]))
    assert (read.domain.u0, read.domain.u1) == (0.0, 8.0)
    u, v = np.meshgrid(np.linspace(0, 8, 41), np.linspace(0, 2, 9))
    theirs = np.array([surface.Value(float(a), float(b)).Coord() for a, b in zip(u.ravel(), v.ravel())])
    assert np.abs(read.points(u.ravel(), v.ravel()) - theirs).max() <= TOL * read.bbox_diagonal()


def test_rhino_face_boundary_check(tmp_path):
    """A Brep face whose edges are its surface's boundary is untrimmed; edges elsewhere are not."""
    import rhino3dm
    ns = export_cad.rhino_surface(hood())
    brep = rhino3dm.Brep.CreateFromSurface(ns)
    nurbs = cad._rhino_arrays(ns, 1.0)
    assert cad._rhino_natural(nurbs, brep, brep.Faces[0], 1.0, 0.0)
    bigger = cad._rhino_arrays(export_cad.rhino_surface(hood().scaled(1.01)), 1.0)
    assert not cad._rhino_natural(bigger, brep, brep.Faces[0], 1.0, 0.0)


# ---------------------------------------------------------------- knot insertion

def test_clamping_and_cutting_leave_the_surface_unchanged():
    """Unclamped knots with a double knot, rational, against scipy's B-splines on the
    homogeneous coordinates; then a sub-box and a reversed u."""
    rng = np.random.default_rng(7)
    (p, q), (nu, nv) = (3, 2), (8, 6)
    ku = np.sort(rng.uniform(0, 5, nu + p + 1))
    ku[5] = ku[6]
    kv = np.sort(rng.uniform(-1, 1, nv + q + 1))
    pts, w = rng.normal(size=(nu, nv, 3)), rng.uniform(0.5, 2.0, (nu, nv))
    hom = np.concatenate([pts * w[..., None], w[..., None]], axis=2)

    def reference(u, v):
        bu = BSpline.design_matrix(u, ku, p).toarray()
        bv = BSpline.design_matrix(v, kv, q).toarray()
        h = np.einsum("mi,mj,ijc->mc", bu, bv, hom)
        return h[:, :3] / h[:, 3:]

    raw = cad._Nurbs((p, q), ku, kv, pts, w)
    clamped = cad._to_bspline(raw, "t", 1.0)
    assert (clamped.domain.u0, clamped.domain.u1) == (ku[p], ku[nu])
    u, v = rng.uniform(ku[p], ku[nu], 300), rng.uniform(kv[q], kv[nv], 300)
    assert np.abs(clamped.points(u, v) - reference(u, v)).max() < 1e-12
    raw.box = (ku[p] + 0.1, ku[nu] - 0.2, kv[q] + 0.05, kv[nv] - 0.05)
    cut = cad._to_bspline(raw, "t", 1.0)
    u, v = rng.uniform(raw.box[0], raw.box[1], 300), rng.uniform(raw.box[2], raw.box[3], 300)
    assert np.abs(cut.points(u, v) - reference(u, v)).max() < 1e-12
    raw.box, raw.reverse_u = None, True
    flipped = cad._to_bspline(raw, "t", 1.0)
    assert np.abs(flipped.points(ku[p] + ku[nu] - u, v) - reference(u, v)).max() < 1e-12


# ---------------------------------------------------------------- errors

def test_file_errors(tmp_path):
    with pytest.raises(InputFileError, match=r"x\.dxf: unsupported CAD format '\.dxf'; expected \.step"):
        read_cad(tmp_path / "x.dxf")
    with pytest.raises(InputFileError, match=r"missing\.step: no such file"):
        read_cad(tmp_path / "missing.step")
    (tmp_path / "junk.step").write_text("not a step file\n")
    with pytest.raises(InputFileError, match=r"junk\.step: not a readable STEP file"):
        read_cad(tmp_path / "junk.step")
    (tmp_path / "junk.3dm").write_bytes(b"\0" * 64)
    with pytest.raises(InputFileError, match=r"junk\.3dm: not a readable 3DM file"):
        read_cad(tmp_path / "junk.3dm")
    with pytest.raises(InputFileError, match=r"scale must be a finite number > 0"):
        read_cad(SURFACES / "hood.step", scale=0)


# ---------------------------------------------------------------- the hood, end to end

def test_sample_files_are_the_hood():
    """configs/surfaces/hood.step (mm), hood.igs (inches) and hood.3dm are hood.json."""
    for name in ("hood.step", "hood.igs", "hood.3dm"):
        surface = read_cad(SURFACES / name, scale=0.2)
        assert surface.name == "hood"
        assert_same_surface(surface, hood().scaled(0.2))


def test_config_kind_cad(tmp_path):
    cfg, _ = load_config("hood_from_step.yaml")
    assert (cfg.surface.kind, cfg.surface.face, cfg.surface.scale) == ("cad", None, 0.2)
    assert cfg.surface.file == (SURFACES / "hood.step").resolve()
    for face in (2, "hood"):
        data = {"surface": {"kind": "cad", "file": "surfaces/hood.step", "face": face}}
        assert JobConfig.model_validate(data).surface.face == face
    path = tmp_path / "job.yaml"
    path.write_text("surface:\n  kind: cad\n  file: surfaces/hood.step\n  face: -1\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert err.value.problems == [f"{path}: surface.face: must be a face index >= 0 or a face name, got -1"]


def test_hood_from_step_gives_the_same_net_and_patches():
    """The hood exported to STEP and read back: same faired surface, same net line counts and
    patch count as configs/hood.yaml."""
    from pipeline.patches import build_patches
    from pipeline.surfaces import surface_stage
    from pipeline.tracing import build_net
    results = []
    for name in ("hood.yaml", "hood_from_step.yaml"):
        cfg, _ = load_config(name)
        surface = surface_stage(cfg).surface
        net = build_net(surface, cfg.net)
        results.append((surface, net.counts(), len(build_patches(surface, net))))
    (a, net_a, patches_a), (b, net_b, patches_b) = results
    assert np.abs(a.control_points - b.control_points).max() <= TOL * a.bbox_diagonal()
    assert net_b == net_a
    assert patches_b == patches_a
