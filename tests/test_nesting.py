"""Nesting with spyrrow on true shapes (mm, sheet frame: origin bottom-left, y up).

spyrrow's time budgets are kept small here: a few seconds for the whole module.
"""
from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.errors import GeometryError
from pipeline.nesting import (NestingError, fitting_rotation, layout_summary, nest,
                              split_to_fit, synthetic_parts, synthetic_rectangle,
                              synthetic_strip, validate_sheets)
from pipeline.toolpath import Part, PlacedPart, Sheet

MAT = (304.8, 304.8)
A4 = (297.0, 210.0)
GRAIN_FREE = [0.0, 90.0, 180.0, 270.0]


def assert_layout(sheets, gap, parts_in):
    """Independent check: inside the printable area, pairwise gap, every part once."""
    seen = []
    for s in sheets:
        x0, y0, x1, y1 = s.printable
        box = shapely.box(x0 - 1e-6, y0 - 1e-6, x1 + 1e-6, y1 + 1e-6)
        polys = [shapely.Polygon(pp.placed().outline) for pp in s.placed]
        for pp, poly in zip(s.placed, polys):
            assert box.contains(poly), f"{pp.part.id} outside sheet {s.index}"
            assert pp.sheet == s.index
            seen.append(pp.part.id)
        for i in range(len(polys)):
            for j in range(i):
                assert polys[i].intersection(polys[j]).area < 1e-6
                assert polys[i].distance(polys[j]) >= gap - 1e-3
        assert 0 < s.utilisation < 1
    assert sorted(seen) == sorted(p.id for p in parts_in)


@pytest.fixture(scope="module")
def one_sheet():
    parts = synthetic_parts(5, seed=2, rectangles=3, length=180)
    sheets = nest(parts, sheet_size=MAT, margin_mm=6, gap_mm=2, allowed_rotations_deg=GRAIN_FREE,
                  time_budget_s=1, seed=1, strict=True)
    return parts, sheets


def test_small_job_fits_one_sheet(one_sheet):
    parts, sheets = one_sheet
    assert len(sheets) == 1
    assert_layout(sheets, 2.0, parts)
    summary = layout_summary(sheets)
    assert summary["sheets"] == 1
    assert summary["per_sheet"][0]["parts"] == len(parts)
    assert summary["utilisation"] == pytest.approx(sheets[0].utilisation)


def test_placed_rotations_are_allowed(one_sheet):
    _, sheets = one_sheet
    for pp in sheets[0].placed:
        assert min(abs((pp.rotation_deg - a + 180) % 360 - 180) for a in GRAIN_FREE) < 1e-3


def test_grain_restricts_rotations():
    parts = synthetic_parts(4, seed=5, length=150)
    sheets = nest(parts, sheet_size=MAT, margin_mm=5, gap_mm=3, allowed_rotations_deg=[0.0, 180.0],
                  time_budget_s=1, seed=0, strict=True)
    assert_layout(sheets, 3.0, parts)
    for s in sheets:
        for pp in s.placed:
            assert min(abs(pp.rotation_deg - 0.0), abs(pp.rotation_deg - 180.0)) < 1e-3


def test_many_strips_need_few_sheets():
    """About 1.2 sheets of part area: true-shape nesting gets it onto two mats."""
    parts = synthetic_parts(20, seed=1, rectangles=6)
    sheets = nest(parts, sheet_size=MAT, margin_mm=6, gap_mm=2, allowed_rotations_deg=GRAIN_FREE,
                  time_budget_s=8, seed=0, strict=True)
    assert_layout(sheets, 2.0, parts)
    area = sum(p.area for p in parts) / (292.8 * 292.8)
    assert area > 1.0
    assert len(sheets) <= 3
    assert [s.index for s in sheets] == list(range(len(sheets)))


def test_clearance_widens_the_gap():
    parts = [synthetic_rectangle(f"R{i}", 40, 30) for i in range(6)]
    sheets = nest(parts, sheet_size=(150, 120), margin_mm=5, gap_mm=0.5, clearance_mm=2.0,
                  allowed_rotations_deg=GRAIN_FREE, time_budget_s=1, seed=0, strict=True)
    assert_layout(sheets, 2.5, parts)


def test_over_long_strip_is_split_at_quad_edges():
    strip = synthetic_strip("S3", quads=10, length=420, width=22, curvature=1 / 900)
    w, h = A4[0] - 10, A4[1] - 10
    assert fitting_rotation(strip.outline, w, h, [0, 180]) is None
    pieces = split_to_fit(strip, w, h, [0.0, 180.0])
    assert [p.id for p in pieces] == ["S3a", "S3b"]
    assert sum(p.area for p in pieces) == pytest.approx(strip.area, rel=1e-9)
    for p in pieces:
        assert fitting_rotation(p.outline, w, h, [0, 180]) is not None
        assert p.meta["split_from"] == "S3"
        assert len(p.meta["marks"]) == 1                      # one tick each side of seam 1
        assert any(lb.text == p.id for lb in p.labels)
        poly = shapely.Polygon(p.outline)
        for mark in p.meta["marks"]:
            assert poly.contains(shapely.LineString(mark))
    # the two ticks face each other across the seam
    ta, tb = pieces[0].meta["marks"][0], pieces[1].meta["marks"][0]
    assert np.linalg.norm(ta[0] - tb[0]) == pytest.approx(1.0, abs=1e-6)
    # the score line on the seam was dropped, the others kept
    assert len(pieces[0].score) + len(pieces[1].score) == len(strip.score) - 1


def test_very_long_strip_splits_recursively_with_numbered_seams():
    strip = synthetic_strip("S9", quads=16, length=800, width=20, curvature=0.0, taper=0.0)
    pieces = split_to_fit(strip, 287, 200, [0.0, 180.0])
    assert [p.id for p in pieces] == ["S9a", "S9b", "S9c", "S9d"]
    ticks = [len(p.meta["marks"]) for p in pieces]
    # seams 1, 2, 3 along the strip carry 1, 2, 3 ticks on both sides
    assert ticks == [1, 1 + 2, 2 + 3, 3]


def test_split_pieces_nest_and_validate():
    strip = synthetic_strip("S3", quads=10, length=420, width=22, curvature=1 / 900)
    sheets = nest([strip], sheet_size=A4, margin_mm=5, gap_mm=2, allowed_rotations_deg=[0, 180],
                  time_budget_s=1, seed=0, strict=True)
    ids = sorted(pp.part.id for s in sheets for pp in s.placed)
    assert ids == ["S3a", "S3b"]


def test_part_that_cannot_fit_is_named():
    big = synthetic_rectangle("R-huge", 400, 260)
    with pytest.raises(NestingError, match="R-huge") as info:
        nest([big], sheet_size=A4, margin_mm=5, gap_mm=2, allowed_rotations_deg=None,
             time_budget_s=1, seed=0)
    assert info.value.part_id == "R-huge"
    assert isinstance(info.value, GeometryError) and isinstance(info.value, ValueError)


def test_strip_too_wide_even_when_split_is_named():
    strip = synthetic_strip("S7", quads=4, length=400, width=230, curvature=0)
    with pytest.raises(NestingError, match="S7"):
        nest([strip], sheet_size=A4, margin_mm=5, gap_mm=2, allowed_rotations_deg=[0],
             time_budget_s=1, seed=0)


def test_free_rotation_fits_a_diagonal_part():
    long_thin = Part("D", np.array([[0, 0], [330, 0], [330, 8], [0, 8]], dtype=float))
    assert fitting_rotation(long_thin.outline, 287, 200, [0, 90]) is None
    assert fitting_rotation(long_thin.outline, 287, 200, None) is not None


def test_diagonal_part_nests_with_free_rotation():
    long_thin = Part("D", np.array([[0, 0], [320, 0], [320, 8], [0, 8]], dtype=float))
    others = [synthetic_rectangle(f"R{i}", 30, 20) for i in range(4)]
    sheets = nest([long_thin] + others, sheet_size=A4, margin_mm=5, gap_mm=2,
                  allowed_rotations_deg=None, time_budget_s=1, seed=0, strict=True)
    assert_layout(sheets, 2.0, [long_thin] + others)
    d = next(pp for s in sheets for pp in s.placed if pp.part.id == "D")
    assert 1.0 < d.rotation_deg % 180.0 < 179.0          # it had to lie on the diagonal


def test_same_seed_and_evaluation_budget_repeat():
    parts = synthetic_parts(4, seed=9, rectangles=2, length=150)

    def run():
        sheets = nest(parts, sheet_size=MAT, margin_mm=6, gap_mm=2, allowed_rotations_deg=GRAIN_FREE,
                      time_budget_s=3, seed=4, max_evaluations=3000, num_workers=1, strict=True)
        return [(pp.part.id, pp.sheet, round(pp.x, 9), round(pp.y, 9), pp.rotation_deg)
                for s in sheets for pp in s.placed]
    assert run() == run()


def test_duplicate_ids_and_bad_margins_are_errors():
    r = synthetic_rectangle("R1", 10, 10)
    with pytest.raises(NestingError, match="R1"):
        nest([r, r], sheet_size=A4, margin_mm=5, gap_mm=2, allowed_rotations_deg=None,
             time_budget_s=1, seed=0)
    with pytest.raises(NestingError, match="printable"):
        nest([r], sheet_size=(10, 10), margin_mm=5, gap_mm=2, allowed_rotations_deg=None,
             time_budget_s=1, seed=0)
    assert nest([], sheet_size=A4, margin_mm=5, gap_mm=2, allowed_rotations_deg=None,
                time_budget_s=1, seed=0) == []


def test_validation_catches_overlap_outside_and_gap():
    a = synthetic_rectangle("A", 20, 20)
    b = synthetic_rectangle("B", 20, 20)
    overlapping = Sheet(0, 100, 100, 5, (PlacedPart(a, 0, 10, 10, 0), PlacedPart(b, 0, 20, 20, 0)))
    with pytest.raises(NestingError, match="overlap"):
        validate_sheets([overlapping])
    outside = Sheet(0, 100, 100, 5, (PlacedPart(a, 0, 90, 10, 0),))
    with pytest.raises(NestingError, match="outside"):
        validate_sheets([outside])
    close = Sheet(0, 100, 100, 5, (PlacedPart(a, 0, 10, 10, 0), PlacedPart(b, 0, 31, 10, 0)))
    validate_sheets([close], gap_mm=2)                    # not strict: the gap is not checked
    with pytest.raises(NestingError, match="apart"):
        validate_sheets([close], gap_mm=2, strict=True)


@settings(max_examples=4, deadline=None)
@given(st.lists(st.tuples(st.floats(10, 80), st.floats(10, 80)), min_size=1, max_size=8),
       st.integers(0, 100))
def test_property_no_overlap_after_nesting(sizes, seed):
    parts = [synthetic_rectangle(f"R{i}", w, h) for i, (w, h) in enumerate(sizes)]
    sheets = nest(parts, sheet_size=(200, 150), margin_mm=4, gap_mm=1.5,
                  allowed_rotations_deg=GRAIN_FREE, time_budget_s=1, seed=seed, strict=True)
    assert_layout(sheets, 1.5, parts)


def test_drop_in_puts_a_part_into_free_room_with_the_gap():
    """The cheap repair of the sheet-count search: a part placed into the free room of a sheet
    without moving what is there, keeping the gap from it and from the edges."""
    import time

    from pipeline.nesting import _drop_in, _item, _Layout, _Packing, _Solver
    from pipeline.toolpath import rotate_translate
    gap, width, height = 2.0, 200.0, 100.0
    big = synthetic_rectangle("B", 120, 90)
    small = synthetic_strip("S", quads=4, length=60, width=12, curvature=1 / 80)
    solver = _Solver(strip_height=height + 2 * gap, gap=gap, seed=0, deadline=time.perf_counter() + 5,
                     max_evaluations=None, workers=1)
    pk = _Packing(limit=width + gap, sheet_area=width * height, solver=solver)
    a, b = _item("0", big, None), _item("1", small, None, 0.25)
    layout = _Layout([a], {"0": (0.0, gap + 60.0, gap + 45.0)}, width + 2 * gap)
    out = _drop_in(layout, b, pk)
    assert out is not None and [it.key for it in out.items] == ["0", "1"]
    polys = [shapely.Polygon(rotate_translate(np.asarray(it.shape), *out.poses[it.key])) for it in out.items]
    assert polys[0].distance(polys[1]) >= gap - 1e-9
    assert shapely.box(gap, gap, width + gap, height + gap).contains(polys[1])
    # no room: a sheet the big part fills
    full = _Layout([a], {"0": (0.0, gap + 60.0, gap + 45.0)}, 120 + 2 * gap)
    pk_small = _Packing(limit=120 + gap, sheet_area=120 * height, solver=solver)
    assert _drop_in(full, b, pk_small) is None
