"""Toolpath types and the cut-order optimiser (mm, sheet frame: origin bottom-left, y up)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.errors import GeometryError
from pipeline.nesting import synthetic_rectangle, synthetic_strip
from pipeline.toolpath import (Label, Part, Path, PlacedPart, Sheet, Toolpath, ToolpathError,
                               check_order, order_paths, part_paths, sheet_toolpath,
                               toolpath_stats, travel_length)


def _square(x, y, s=10.0):
    return np.array([[x, y], [x + s, y], [x + s, y + s], [x, y + s]], dtype=float)


def _no_labels(label):
    return [np.array([[label.x - 1, label.y], [label.x + 1, label.y]])]


# ------------------------------------------------------------------ types

def test_part_drops_closing_vertex_and_orients_ccw():
    cw = np.array([[0, 0], [0, 10], [10, 10], [10, 0], [0, 0]], dtype=float)
    p = Part("A", cw)
    assert p.outline.shape == (4, 2)
    assert p.area == pytest.approx(100.0)
    hole = Part("B", _square(0, 0, 10), holes=(_square(2, 2, 2),))
    assert hole.area == pytest.approx(96.0)


@pytest.mark.parametrize("bad", [np.zeros((2, 2)), np.array([[0, 0], [1, 1], [2, 2]]),
                                 np.array([[0, 0], [1, np.nan], [2, 0]]), np.zeros((3, 3))])
def test_part_rejects_degenerate_outlines(bad):
    with pytest.raises(GeometryError):
        Part("X", bad)


def test_label_requires_text_and_height():
    with pytest.raises(GeometryError):
        Label("", 0, 0)
    with pytest.raises(GeometryError):
        Label("A", 0, 0, height_mm=0)


def test_placed_part_rotates_then_translates():
    part = Part("A", _square(0, 0, 10), labels=(Label("A", 5, 5, 2, 0),),
                meta={"split_candidates": [np.array([[5, 0], [5, 10]])]})
    pp = PlacedPart(part, 0, 100.0, 50.0, 90.0)
    got = pp.placed()
    expected = np.array([[100, 50], [100, 60], [90, 60], [90, 50]], dtype=float)
    assert np.allclose(got.outline, expected)
    assert got.labels[0].x == pytest.approx(95.0) and got.labels[0].y == pytest.approx(55.0)
    assert got.labels[0].angle_deg == pytest.approx(90.0)
    assert np.allclose(got.meta["split_candidates"][0], [[100, 55], [90, 55]])


def test_sheet_utilisation_and_printable():
    part = Part("A", _square(0, 0, 10))
    sheet = Sheet(0, 100.0, 50.0, 5.0, (PlacedPart(part, 0, 10, 10, 0),))
    assert sheet.utilisation == pytest.approx(100.0 / 5000.0)
    assert sheet.printable == (5.0, 5.0, 95.0, 45.0)


def test_path_validation():
    with pytest.raises(ToolpathError, match="layer"):
        Path("engrave", np.zeros((2, 2)) + [[0, 0], [1, 1]])
    p = Path("cut", _square(0, 0), closed=True)
    assert p.length == pytest.approx(40.0)
    assert np.allclose(p.end, p.start)


def test_stats_on_a_known_toolpath():
    a = Path("cut", _square(10, 0), closed=True)
    b = Path("score", np.array([[30.0, 0.0], [30.0, 10.0]]))
    c = Path("label", np.array([[30.0, 20.0], [35.0, 20.0]]))
    tp = Toolpath(0, 100, 100, 5, (a, b, c))
    s = toolpath_stats(tp)
    assert s.cut_length_mm == pytest.approx(40.0)
    assert s.score_length_mm == pytest.approx(10.0)
    assert s.label_length_mm == pytest.approx(5.0)
    # origin -> (10, 0), back at (10, 0) -> (30, 0), (30, 10) -> (30, 20)
    assert s.travel_mm == pytest.approx(10.0 + 20.0 + 10.0)
    assert s.paths == 3


# ------------------------------------------------------------------ ordering

def test_inner_features_come_before_their_outline():
    part = synthetic_strip("S1", quads=6, length=150, width=20)
    paths = part_paths(part, text_strokes=_no_labels)
    # put the outline first to make sure the optimiser moves it
    paths = [paths[-1]] + paths[:-1]
    ordered = order_paths(paths)
    check_order(ordered)
    assert ordered[-1].role == "outline"


def test_check_order_raises_on_a_late_feature():
    out = Path("cut", _square(0, 0), True, "A", "outline")
    hole = Path("cut", _square(2, 2, 2), True, "A", "hole")
    with pytest.raises(ToolpathError, match="A"):
        check_order([out, hole])


def test_closed_paths_are_entered_at_their_nearest_vertex():
    far = Path("cut", _square(50, 50), True, "A", "outline")
    ordered = order_paths([far], start=(0, 0))
    assert np.allclose(ordered[0].start, [50, 50])
    ordered = order_paths([far], start=(100, 100))
    assert np.allclose(ordered[0].start, [60, 60])


def test_open_paths_may_be_reversed():
    line = Path("score", np.array([[10.0, 0.0], [0.0, 0.0]]))
    ordered = order_paths([line], start=(0, 0))
    assert np.allclose(ordered[0].start, [0, 0])


def test_two_opt_does_not_lengthen_nearest_neighbour():
    rng = np.random.default_rng(3)
    paths = [Path("score", rng.uniform(0, 300, size=(2, 2))) for _ in range(120)]
    nn = order_paths(paths, two_opt=False)
    opt = order_paths(paths, two_opt=True)
    assert travel_length(opt) <= travel_length(nn) + 1e-9
    assert travel_length(opt) < 0.97 * travel_length(paths)


def _signature(p: Path):
    pts = np.round(p.points, 9)
    if p.closed:
        rows = sorted(map(tuple, pts))
    else:
        rows = min(list(map(tuple, pts)), list(map(tuple, pts[::-1])))
    return (p.layer, p.closed, p.part_id, p.role, tuple(rows))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 8))
def test_ordering_is_a_permutation_that_keeps_precedence(seed, parts):
    rng = np.random.default_rng(seed)
    paths = []
    for k in range(parts):
        x, y = rng.uniform(0, 200, size=2)
        pid = f"P{k}"
        paths.append(Path("cut", _square(x, y, 20), True, pid, "outline"))
        for _ in range(int(rng.integers(0, 4))):
            a = np.array([x, y]) + rng.uniform(2, 18, size=(2, 2))
            paths.append(Path("score", a, False, pid, "score"))
        if rng.random() < 0.5:
            paths.append(Path("cut", _square(x + 5, y + 5, 5), True, pid, "hole"))
    rng.shuffle(paths)
    ordered = order_paths(paths, time_limit_s=0.5)
    check_order(ordered)
    assert sorted(map(_signature, ordered)) == sorted(map(_signature, paths))


def test_sheet_toolpath_needs_a_font_for_labels():
    part = synthetic_rectangle("R1", 30, 20)
    sheet = Sheet(0, 100, 100, 5, (PlacedPart(part, 0, 10, 10, 0),))
    with pytest.raises(ToolpathError, match="text_strokes"):
        sheet_toolpath(sheet)
    tp = sheet_toolpath(sheet, text_strokes=_no_labels)
    assert [p.role for p in tp.paths][-1] == "outline"
    assert math.isclose(tp.width, 100)


def test_marks_and_split_candidates_move_with_the_part():
    import numpy as np
    from pipeline.toolpath import Part
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    tick = np.array([[5, 0], [5, 2]], float)
    part = Part("P", square, meta={"marks": [tick], "split_candidates": [tick]})
    moved = part.transformed(90.0, 100.0, 0.0)
    for key in ("marks", "split_candidates"):
        np.testing.assert_allclose(moved.meta[key][0], [[100, 5], [98, 5]], atol=1e-12)


def test_label_strokes_stay_inside_their_part():
    """A label too big for its part (a strip's pointed tip) is clipped, never drawn across the
    cut onto a neighbour: what is left lies inside the outline, outside the hole."""
    import shapely
    from machines.font import label_strokes
    tip = np.array([[0, 0], [12, 1.5], [0, 3]], dtype=float)
    part = Part("T", tip, labels=(Label("X9.11", 6.0, 1.5, 3.0, 0.0),))
    paths = part_paths(part, text_strokes=label_strokes)
    labels = [p for p in paths if p.layer == "label"]
    assert labels and len(labels) < 40
    region = shapely.Polygon(tip).buffer(-0.19)
    for p in labels:
        assert region.contains(shapely.LineString(p.points))
    holed = Part("H", _square(0, 0, 20), holes=(_square(8, 8, 4),), labels=(Label("OOO", 10, 10, 6, 0),))
    inner = shapely.Polygon(_square(8, 8, 4)).buffer(0.19)
    for p in part_paths(holed, text_strokes=label_strokes):
        if p.layer == "label":
            assert not inner.intersects(shapely.LineString(p.points))
    # a label that fits is kept whole
    roomy = Part("R", _square(0, 0, 60), labels=(Label("R1", 30, 30, 3, 0),))
    assert len([p for p in part_paths(roomy, text_strokes=label_strokes) if p.layer == "label"]) == \
        len(label_strokes(roomy.labels[0]))
