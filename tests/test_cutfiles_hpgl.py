"""HPGL / CAMM-GL output: golden strings per option, read-back within one plotter unit, a
drag-knife simulation for the blade offset, and the bed check. Units: mm, plotter units."""
from __future__ import annotations

import io

import numpy as np
import pytest
import shapely

from machines.dialects import (blade_offset, machine_strokes, to_machine, with_overcut)
from machines.hpgl import read_hpgl, write_hpgl
from machines.profiles import load_profile
from pipeline.toolpath import Path, Toolpath, ToolpathError
from tests.cut_jobs import SQUARE, tiny_toolpath


@pytest.fixture(scope="module")
def graphtec():
    return load_profile("graphtec_hpgl")


@pytest.fixture(scope="module")
def plain(graphtec):
    return graphtec.model_copy(update={"blade_offset_mm": 0.0, "overcut_mm": 0.0})


def hpgl(toolpath, profile) -> str:
    buf = io.StringIO()
    write_hpgl(buf, toolpath, profile)
    return buf.getvalue()


GOLDEN_PLAIN = """IN;
SP1;
VS3;FS40;
PU480,600;
PD720,600;
VS2;FS120;
PU400,400;
PD800,400,800,800,400,800,400,400;
PU;SP0;
"""


def test_golden_plain(plain):
    assert hpgl(tiny_toolpath(), plain) == GOLDEN_PLAIN


def test_golden_overcut(plain):
    out = hpgl(tiny_toolpath(), plain.model_copy(update={"overcut_mm": 1.0}))
    assert "PD800,400,800,800,400,800,400,400,440,400;\n" in out
    assert out.replace("400,400,440,400;", "400,400;") == GOLDEN_PLAIN


def test_golden_without_force(plain):
    layers = {k: getattr(plain, k).model_copy(update={"force_g": None}) for k in ("cut", "score", "label")}
    out = hpgl(tiny_toolpath(), plain.model_copy(update=layers))
    assert "FS" not in out
    assert out == GOLDEN_PLAIN.replace("FS40;", "").replace("FS120;", "")


def test_golden_1021_units_per_inch(plain):
    out = hpgl(tiny_toolpath(), plain.model_copy(update={"units_per_mm": 1021 / 25.4}))
    assert out == """IN;
SP1;
VS3;FS40;
PU482,603;
PD724,603;
VS2;FS120;
PU402,402;
PD804,402,804,804,402,804,402,402;
PU;SP0;
"""


def test_golden_passes(plain):
    cut = plain.cut.model_copy(update={"passes": 2})
    out = hpgl(tiny_toolpath(), plain.model_copy(update={"cut": cut}))
    assert out.count("PU400,400;\nPD800,400,800,800,400,800,400,400;\n") == 2


def test_golden_camm_gl():
    roland = load_profile("roland_camm").model_copy(update={"blade_offset_mm": 0.0, "overcut_mm": 0.0})
    out = hpgl(tiny_toolpath(), roland)
    assert out == GOLDEN_PLAIN.replace("IN;\n", "IN;PA;\n").replace("FS120;", "FS100;")


def test_golden_blade_offset(graphtec):
    out = hpgl(tiny_toolpath(), graphtec)
    lines = out.splitlines()
    # the score line is shifted forward by the blade offset (0.25 mm = 10 units)
    assert lines[3:5] == ["PU490,600;", "PD730,600;"]
    # the outline starts a blade offset behind its first corner (closing direction -y),
    # swings round it, and ends past the start by overcut + offset
    assert lines[6] == "PU400,390;"
    assert lines[7].startswith("PD402,390,403,391,")
    assert lines[7].endswith(",400,400,430,400;") or lines[7].endswith(",410,400,430,400;")
    assert lines[-1] == "PU;SP0;"


def test_clean_start_and_end(graphtec):
    trace = read_hpgl(hpgl(tiny_toolpath(), graphtec), graphtec.units_per_mm)
    assert trace.commands[:2] == ["IN", "SP"]
    assert trace.commands[-2:] == ["PU", "SP"]
    assert not trace.final_pen_down and trace.final_pen == 0
    assert {s.speed for s in trace.strokes} == {2.0, 3.0}
    assert {s.force for s in trace.strokes} == {120.0, 40.0}


@pytest.mark.parametrize("name", ["graphtec_hpgl", "roland_camm"])
def test_read_back_within_one_unit(name):
    from pipeline.nesting import synthetic_parts, nest
    from machines.cutfiles import toolpath_of
    profile = load_profile(name)
    parts = synthetic_parts(3, seed=4, rectangles=2, length=150)
    sheets = nest(parts, sheet_size=(304.8, 304.8), margin_mm=6, gap_mm=2,
                  allowed_rotations_deg=[0, 90, 180, 270], time_budget_s=1, seed=0, strict=True)
    tp = toolpath_of(sheets[0])
    text = hpgl(tp, profile)
    trace = read_hpgl(text, profile.units_per_mm)
    strokes = machine_strokes(tp, profile)
    assert len(trace.strokes) == len(strokes)
    unit = 1.0 / profile.units_per_mm
    for got, want in zip(trace.strokes, strokes):
        ref = to_machine(want.points, tp, profile)
        # every traced vertex is within one unit of the toolpath and vice versa
        line_ref = shapely.LineString(ref)
        line_got = shapely.LineString(got.points)
        assert line_ref.hausdorff_distance(line_got) <= unit * 1.0001
    x_max, y_max = profile.bed.width_mm, profile.bed.height_mm
    allpts = np.vstack([s.points for s in trace.strokes])
    assert allpts.min() >= 0 and allpts[:, 0].max() <= x_max and allpts[:, 1].max() <= y_max


def _drag(axis: np.ndarray, tip0: np.ndarray, r: float, step: float = 0.005) -> np.ndarray:
    """Where a drag knife's tip goes when its axis follows `axis`: it trails at distance r."""
    tip = np.array(tip0, dtype=float)
    out = [tip.copy()]
    for a, b in zip(axis[:-1], axis[1:]):
        n = max(1, int(np.linalg.norm(b - a) / step))
        for k in range(1, n + 1):
            p = a + (b - a) * k / n
            v = p - tip
            d = np.linalg.norm(v)
            if d > r:
                tip = p - r * v / d
            out.append(tip.copy())
    return np.array(out)


@pytest.mark.parametrize("shape", [
    SQUARE,
    np.array([[0, 0], [30, 0], [15, 6], [30, 12], [0, 12]], dtype=float),     # concave, sharp
])
def test_blade_offset_puts_the_tip_on_the_contour(shape):
    r = 0.25
    drawn = np.vstack([shape, shape[:1]])
    ring = shapely.LinearRing(shape)
    comp = blade_offset(drawn, r, 10.0, closed=True)
    tip = _drag(comp, shape[0], r)
    dev = max(ring.distance(shapely.Point(p)) for p in tip[::10])
    plain_tip = _drag(drawn, shape[0] - r * (shape[0] - shape[-1]) / np.linalg.norm(shape[0] - shape[-1]), r)
    plain_dev = max(ring.distance(shapely.Point(p)) for p in plain_tip[::10])
    assert dev < 0.01
    assert plain_dev > 0.05


def test_small_turns_get_no_swivel_arc():
    gentle = np.array([[0, 0], [10, 0], [20, 0.5]], dtype=float)      # ~2.9 degree turn
    comp = blade_offset(gentle, 0.25, 10.0)
    assert len(comp) <= 4
    sharp = np.array([[0, 0], [10, 0], [10, 10]], dtype=float)
    assert len(blade_offset(sharp, 0.25, 10.0)) >= 10


def test_overcut_runs_on_along_the_contour():
    drawn = np.vstack([SQUARE, SQUARE[:1]])
    out = with_overcut(drawn, 12.0)       # past the first corner
    assert np.allclose(out[-3:], [[10, 10], [20, 10], [20, 12]])


def test_out_of_bed_raises(graphtec):
    with pytest.raises(ToolpathError, match="larger than the bed"):
        hpgl(tiny_toolpath(400, 400), graphtec)
    edge = Toolpath(0, 300, 300, 0.0, (Path("cut", np.array([[0, 0], [50, 0], [50, 50], [0, 50]], float),
                                             True, "E", "outline"),))
    with pytest.raises(ToolpathError, match="outside the bed"):
        hpgl(edge, graphtec)        # the blade offset reaches below y = 0


def test_reader_rejects_unknown_commands():
    with pytest.raises(ValueError, match="XX"):
        read_hpgl("IN;XX1;", 40)
    trace = read_hpgl("IN;PU0,0;PD40,0,40,40;PR;PD-40,0;PU;", 40)
    assert np.allclose(trace.strokes[0].points, [[0, 0], [1, 0], [1, 1], [0, 1]])
