"""G-code for GRBL lasers: golden strings per option, an independent parser (gcodeparser from
PyPI) traces the beam-on moves, kerf offset, bed check. Units: mm, G21 G90."""
from __future__ import annotations

import io

import numpy as np
import pytest
import shapely
from gcodeparser import parse_gcode_lines

from machines.dialects import kerf_offset, machine_strokes, to_machine
from machines.gcode import write_gcode
from machines.profiles import load_profile
from pipeline.toolpath import Path, Toolpath, ToolpathError
from tests.cut_jobs import SQUARE, tiny_toolpath


@pytest.fixture(scope="module")
def laser():
    return load_profile("grbl_laser")


def gcode(tp, profile, **kw) -> str:
    buf = io.StringIO()
    write_gcode(buf, tp, profile, **kw)
    return buf.getvalue()


GOLDEN = """; principal-strips sheet 1: 100 x 80 mm, machine grbl_laser
; expects GRBL laser mode ($32=1)
G21 G90
M5 S0
M8
M4 S0
; layer score: F1500 S200
G0 X12 Y15
G1 X18 Y15 F1500 S200
; layer cut: F480 S800
G0 X10 Y10
G1 X20 Y10 F480 S800
G1 X20 Y20
G1 X10 Y20
G1 X10 Y10
M5 S0
M9
G0 X0 Y0
M2
"""


def test_golden_no_kerf(laser):
    assert gcode(tiny_toolpath(), laser.model_copy(update={"kerf_mm": 0.0})) == GOLDEN


def test_golden_without_air_assist_or_laser_mode(laser):
    prof = laser.model_copy(update={"kerf_mm": 0.0, "air_assist": False, "laser_mode_required": False})
    want = GOLDEN.replace("M8\n", "").replace("M9\n", "").replace("; expects GRBL laser mode ($32=1)\n", "")
    assert gcode(tiny_toolpath(), prof) == want


def test_golden_spindle_max_and_passes(laser):
    cut = laser.cut.model_copy(update={"passes": 2})
    out = gcode(tiny_toolpath(), laser.model_copy(update={"kerf_mm": 0.0, "cut": cut}), spindle_max=255)
    assert "G1 X18 Y15 F1500 S51\n" in out
    assert out.count("G1 X20 Y10 F480 S204\n") == 2


def test_golden_kerf(laser):
    out = gcode(tiny_toolpath(), laser)
    assert "G0 X10 Y9.925\nG1 X20 Y9.925 F480 S800\n" in out
    assert "G1 X20.075 Y10\nG1 X20.075 Y20\n" in out


def _trace(text: str):
    """Beam-on polylines and travel from an independent G-code parser."""
    strokes, pos, units, absolute, laser_on, power = [], np.zeros(2), None, None, False, 0.0
    current = None
    seen = []
    for line in parse_gcode_lines(text):
        cmd = line.command_str
        seen.append(cmd)
        if cmd == "G21":
            units = "mm"
        elif cmd == "G90":
            absolute = True
        elif cmd in ("M3", "M4"):
            laser_on = True
            power = float(line.get_param("S", default=power))
        elif cmd == "M5":
            laser_on = False
        elif cmd in ("G0", "G1"):
            target = np.array([float(line.get_param("X", default=pos[0])),
                               float(line.get_param("Y", default=pos[1]))])
            power = float(line.get_param("S", default=power))
            if cmd == "G1" and laser_on and power > 0:
                if current is None:
                    current = [pos.copy()]
                current.append(target)
            else:
                if current is not None:
                    strokes.append(np.array(current))
                current = None
            pos = target
    if current is not None:
        strokes.append(np.array(current))
    return strokes, seen, units, absolute


def test_independent_parser_traces_the_toolpath(laser):
    from machines.cutfiles import toolpath_of
    from pipeline.nesting import nest, synthetic_parts
    parts = synthetic_parts(4, seed=3, rectangles=3, length=200)
    sheets = nest(parts, sheet_size=(600, 400), margin_mm=5, gap_mm=2,
                  allowed_rotations_deg=None, time_budget_s=1, seed=0, strict=True)
    tp = toolpath_of(sheets[0])
    text = gcode(tp, laser)
    strokes, seen, units, absolute = _trace(text)
    assert units == "mm" and absolute
    assert seen[:2] == ["G21", "G90"] and "M4" in seen
    assert seen[-3:] == ["M9", "G0", "M2"] and "M5" in seen[-4:]
    want = machine_strokes(tp, laser)
    assert len(strokes) == len(want)
    for got, ref in zip(strokes, want):
        m = shapely.LineString(to_machine(ref.points, tp, laser))
        assert shapely.LineString(got).hausdorff_distance(m) <= 1e-3 * 1.0001
    pts = np.vstack(strokes)
    assert pts.min() >= 0 and pts[:, 0].max() <= 600 and pts[:, 1].max() <= 400


def test_kerf_offset_outward_for_outlines_inward_for_holes():
    outline = Path("cut", SQUARE, True, "A", "outline")
    hole = Path("cut", SQUARE, True, "A", "hole")
    grown = shapely.Polygon(kerf_offset(outline, 0.4))
    shrunk = shapely.Polygon(kerf_offset(hole, 0.4))
    nominal = shapely.Polygon(SQUARE)
    assert grown.contains(nominal) and nominal.contains(shrunk)
    assert nominal.exterior.hausdorff_distance(grown.exterior) == pytest.approx(0.2, abs=1e-3)
    assert shrunk.area == pytest.approx(9.6 ** 2, rel=1e-6)
    assert np.allclose(kerf_offset(outline, 0.4)[0], [10, 9.8], atol=0.01)   # starts near the entry


def test_hole_narrower_than_kerf_is_an_error():
    tiny = Path("cut", SQUARE * 0.01, True, "A", "hole")
    with pytest.raises(ToolpathError, match="kerf"):
        kerf_offset(tiny, 0.4)


def test_out_of_bed_raises(laser):
    with pytest.raises(ToolpathError, match="larger than the bed"):
        gcode(tiny_toolpath(700, 300), laser)
    edge = Toolpath(0, 600, 400, 0.0, (Path("cut", np.array([[0, 0], [50, 0], [50, 50], [0, 50]], float),
                                             True, "E", "outline"),))
    with pytest.raises(ToolpathError, match="outside the bed"):
        gcode(edge, laser)


def test_laser_profile_needs_power(laser):
    cut = laser.cut.model_copy(update={"power_pct": None})
    with pytest.raises(ToolpathError, match="power_pct"):
        gcode(tiny_toolpath(), laser.model_copy(update={"cut": cut}))
