"""GPGL output for Silhouette-style cutters: golden bytes, ETX framing, y before x, and the
traced geometry within one device unit (0.05 mm)."""
from __future__ import annotations

import io

import numpy as np
import pytest
import shapely

from machines.dialects import machine_strokes, to_machine
from machines.gpgl import ETX, force_level, read_gpgl, speed_level, write_gpgl
from machines.profiles import load_profile
from pipeline.toolpath import ToolpathError
from tests.cut_jobs import tiny_toolpath


@pytest.fixture(scope="module")
def silhouette():
    return load_profile("silhouette_usb")


def gpgl(tp, profile) -> bytes:
    buf = io.BytesIO()
    write_gpgl(buf, tp, profile)
    return buf.getvalue()


def test_golden_bytes(silhouette):
    out = gpgl(tiny_toolpath(), silhouette.model_copy(update={"overcut_mm": 0.0}))
    # sheet 80 mm high, origin top-left, y down: (12, 15) -> x 12 mm, y 65 mm -> M1300,240
    assert out == (b"\x1b\x04FN0\x03FC18\x03!1\x03FX7\x03M1300,240\x03D1300,360\x03"
                   b"!1\x03FX20\x03M1400,200\x03D1400,400,1200,400,1200,200,1400,200\x03"
                   b"M0,0\x03H\x03")


def test_golden_overcut_and_settings(silhouette):
    prof = silhouette.model_copy(update={
        "overcut_mm": 1.0, "blade_offset_mm": 0.3,
        "cut": silhouette.cut.model_copy(update={"speed_mm_s": 80.0, "force_g": 500.0})})
    out = gpgl(tiny_toolpath(), prof)
    assert b"FC30\x03" in out
    assert b"!8\x03FX33\x03" in out                    # 80 mm/s = 8 cm/s; force clamped to 33
    assert b"D1400,400,1200,400,1200,200,1400,200,1400,220\x03" in out


def test_every_command_ends_with_etx(silhouette):
    out = gpgl(tiny_toolpath(), silhouette)
    assert out.startswith(b"\x1b\x04") and out.endswith(ETX)
    for cmd in out[2:].split(ETX)[:-1]:
        assert cmd and cmd[:1].isalpha() or cmd[:1] in (b"!",)


def test_levels():
    assert speed_level(5) == 1 and speed_level(100) == 10 and speed_level(1000) == 10
    assert force_level(1) == 1 and force_level(140) == 20 and force_level(1000) == 33


def test_read_back_within_one_unit(silhouette):
    from machines.cutfiles import toolpath_of
    from pipeline.nesting import nest, synthetic_parts
    parts = synthetic_parts(3, seed=8, rectangles=2, length=150)
    sheets = nest(parts, sheet_size=(304.8, 304.8), margin_mm=10, gap_mm=2,
                  allowed_rotations_deg=[0, 90, 180, 270], time_budget_s=1, seed=0, strict=True)
    tp = toolpath_of(sheets[0])
    traced = read_gpgl(gpgl(tp, silhouette), silhouette.units_per_mm)
    strokes = machine_strokes(tp, silhouette)
    assert len(traced) == len(strokes)
    unit = 1.0 / silhouette.units_per_mm
    for got, want in zip(traced, strokes):
        ref = shapely.LineString(to_machine(want.points, tp, silhouette))
        assert shapely.LineString(got).hausdorff_distance(ref) <= unit * 1.0001
    pts = np.vstack(traced)
    assert pts.min() >= 0 and pts.max() <= 304.8


def test_wrong_dialect_is_refused():
    with pytest.raises(ToolpathError, match="gpgl"):
        gpgl(tiny_toolpath(), load_profile("graphtec_hpgl"))
