"""The net's data types, JSON, spacing, crossings, editing (paper 3.4) and net.png."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.config import NetConfig, SeedEdit
from pipeline.errors import GeometryError
from pipeline.geometry.analytic import Ellipsoid, HyperbolicParaboloid
from pipeline.net import Line, Net, crossings, edit_net
from pipeline.net_plot import plot_net, view_angles
from pipeline.tracing import Tracer, build_net

COARSE = NetConfig(rows=4, cols=4, min_interval=0.5)


def straight(p0, p1, family, n=21):
    xyz = np.linspace(p0, p1, n)
    return Line(family=family, closed=False, uv=xyz[:, :2], xyz=xyz)


@pytest.fixture(scope="module")
def saddle():
    surface = HyperbolicParaboloid(100.0, 100.0)
    return surface, build_net(surface, COARSE)


# ---------------------------------------------------------------- data types

def test_line_validates_and_freezes():
    ln = straight((0, 0, 0), (1, 0, 0), "max")
    assert not ln.xyz.flags.writeable and not ln.uv.flags.writeable
    with pytest.raises(ValueError, match="family must be one of"):
        Line(family="maximum", closed=False, uv=[[0, 0]], xyz=[[0, 0, 0]])
    with pytest.raises(ValueError, match="points"):
        Line(family="min", closed=False, uv=[[0, 0], [1, 1]], xyz=[[0, 0, 0]])
    assert ln.length == pytest.approx(1.0)
    assert ln.arclength()[-1] == pytest.approx(1.0)


def test_net_json_round_trip(saddle):
    _, net = saddle
    data = json.loads(json.dumps(net.to_json()))
    assert set(data) >= {"lines", "umbilics"}
    assert set(data["lines"][0]) >= {"family", "closed", "uv", "xyz"}
    back = Net.from_json(data)
    assert back.counts() == net.counts()
    for a, b in zip(back.lines, net.lines):
        assert a.family == b.family and a.closed == b.closed and a.ends == b.ends
        np.testing.assert_array_equal(a.xyz, b.xyz)
        np.testing.assert_array_equal(a.uv, b.uv)


def test_minimal_json_as_in_design_md():
    data = {"lines": [{"family": "min", "closed": False, "uv": [[0, 0], [1, 0]],
                       "xyz": [[0, 0, 0], [1, 0, 0]]}], "umbilics": [[1, 2, 3]]}
    net = Net.from_json(data)
    assert net.counts() == {"lines_max": 0, "lines_min": 1, "umbilics": 1}
    np.testing.assert_array_equal(net.umbilics_xyz, [[1, 2, 3]])


def test_report_keys(saddle):
    _, net = saddle
    rep = net.report()
    assert set(rep) == {"lines_max", "lines_min", "umbilics", "closed", "spacing"}
    assert set(rep["spacing"]["max"]) == {"min_mm", "mean_mm", "max_mm", "count"}
    json.dumps(rep)


# ---------------------------------------------------------------- crossings and spacing

def test_crossings_of_straight_lines():
    a = straight((0, 0, 0), (10, 0, 0), "max", n=11)
    b = straight((3.5, -5, 0), (3.5, 5, 0), "min", n=11)
    c = crossings(a, b)
    assert len(c["s_a"]) == 1
    np.testing.assert_allclose(c["xyz"][0], [3.5, 0, 0], atol=1e-12)
    assert c["s_a"][0] == pytest.approx(3.5) and c["s_b"][0] == pytest.approx(5.0)
    # a crossing at a shared vertex is found once
    d = straight((4.0, -5, 0), (4.0, 5, 0), "min", n=11)
    assert len(crossings(a, d)["s_a"]) == 1
    # parallel lines do not cross
    assert len(crossings(a, straight((0, 1, 0), (10, 1, 0), "min"))["s_a"]) == 0


def test_crossings_of_a_closed_loop_at_its_closing_point():
    t = np.linspace(0, 2 * np.pi, 73)
    xyz = np.stack([10 * np.cos(t), 10 * np.sin(t), 0 * t], -1)
    xyz[-1] = xyz[0]
    loop = Line(family="min", closed=True, uv=xyz[:, :2], xyz=xyz)
    through_start = straight((10, -3, 0), (10, 3, 0), "max")   # crosses at the closing vertex
    assert len(crossings(through_start, loop)["s_a"]) == 1
    across = straight((-20, 0.3, 0), (20, 0.3, 0), "max", n=81)
    assert len(crossings(across, loop)["s_a"]) == 2


def test_spacing_along_the_other_family():
    """Max lines x = 0, 10, 30 and min lines y = 0, 20, 40: along every min line the max lines
    are 10 and 20 apart; along every max line the min lines are 20 apart."""
    lines = [straight((x, -5, 0), (x, 45, 0), "max", n=51) for x in (0.0, 10.0, 30.0)]
    lines += [straight((-5, y, 0), (35, y, 0), "min", n=41) for y in (0.0, 20.0, 40.0)]
    sp = Net(tuple(lines)).spacing()
    assert sp["max"]["min_mm"] == pytest.approx(10) and sp["max"]["max_mm"] == pytest.approx(20)
    assert sp["max"]["mean_mm"] == pytest.approx(15) and sp["max"]["count"] == 6
    assert sp["min"]["min_mm"] == pytest.approx(20) and sp["min"]["max_mm"] == pytest.approx(20)
    empty = Net(tuple(lines[:3])).spacing()
    assert empty["max"] == {"min_mm": None, "mean_mm": None, "max_mm": None, "count": 0}


# ---------------------------------------------------------------- editing (section 3.4)

def test_delete_removes_the_nearest_line_of_that_family(saddle):
    surface, net = saddle
    target = net.family("max")[len(net.family("max")) // 2]
    u, v = target.uv[len(target.uv) // 3]
    edited = edit_net(net, surface, delete=[SeedEdit(u=u, v=v, family="max")])
    assert edited.counts()["lines_max"] == net.counts()["lines_max"] - 1
    assert edited.counts()["lines_min"] == net.counts()["lines_min"]
    assert all(ln is not target for ln in edited.lines)


def test_add_traces_a_seed_both_ways(saddle):
    surface, net = saddle
    edited = edit_net(net, surface, add=[{"u": 12.0, "v": -34.0, "family": "min"}])
    assert edited.counts()["lines_min"] == net.counts()["lines_min"] + 1
    new = edited.lines[-1]
    assert new.family == "min" and new.ends == ("boundary", "boundary") and new.seed == (12.0, -34.0)
    assert np.min(np.linalg.norm(new.uv - [12.0, -34.0], axis=1)) < 1e-9


def test_edit_errors_name_the_point():
    surface = HyperbolicParaboloid(100.0, 100.0)
    net = Net(())
    with pytest.raises(GeometryError, match=r"net.delete \(u, v\) = \(1, 2\): no max line"):
        edit_net(net, surface, delete=[SeedEdit(u=1, v=2, family="max")])
    with pytest.raises(GeometryError, match=r"\(u, v\) = \(150, 2\)"):
        edit_net(net, surface, add=[SeedEdit(u=150, v=2, family="min")])


def test_build_net_applies_config_edits():
    surface = HyperbolicParaboloid(100.0, 100.0)
    base = build_net(surface, COARSE)
    line = base.family("min")[0]
    u, v = line.uv[len(line.uv) // 2]
    cfg = COARSE.model_copy(update={"delete": [SeedEdit(u=u, v=v, family="min")],
                                    "add": [SeedEdit(u=-5.0, v=5.0, family="max")]})
    net = build_net(surface, cfg)
    assert net.counts()["lines_min"] == base.counts()["lines_min"] - 1
    assert net.counts()["lines_max"] == base.counts()["lines_max"] + 1


def test_spacing_is_validated_with_its_choices():
    from pydantic import ValidationError
    assert NetConfig().spacing == "parameter"
    assert NetConfig(spacing="curvature").spacing == "curvature"
    with pytest.raises(ValidationError, match="'parameter', 'arc_length' or 'curvature'"):
        NetConfig(spacing="curvy")


@pytest.mark.parametrize("spacing", ["arc_length", "curvature"])
def test_warped_spacing_builds_a_complete_net(spacing):
    """Every spacing keeps the net's contract: lines from boundary to boundary, both families,
    and (on the saddle) about as many lines as unit parameters give."""
    surface = HyperbolicParaboloid(100.0, 100.0)
    plain = build_net(surface, COARSE)
    net = build_net(surface, COARSE.model_copy(update={"spacing": spacing}))
    assert all(ln.ends == ("boundary", "boundary") for ln in net.lines)
    counts, base = net.counts(), plain.counts()
    for fam in ("lines_max", "lines_min"):
        assert counts[fam] > 0 and abs(counts[fam] - base[fam]) <= max(2, base[fam] // 2)


def test_added_seed_on_an_umbilic_is_refused():
    surface = Ellipsoid(80.0, 60.0, 40.0)
    tracer = Tracer(surface)
    u, v = tracer.umbilics_uv[1]
    with pytest.raises(GeometryError, match="umbilic"):
        edit_net(Net(()), surface, add=[SeedEdit(u=u, v=v, family="max")], tracer=tracer)


# ---------------------------------------------------------------- net.png

@pytest.mark.parametrize("surface", [HyperbolicParaboloid(100.0, 100.0), Ellipsoid(80.0, 60.0, 40.0)],
                         ids=["saddle", "ellipsoid"])
def test_plot_net_writes_a_png(tmp_path, surface):
    net = build_net(surface, COARSE)
    path = tmp_path / "net.png"
    plot_net(surface, net, path, n=24)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    elev, azim = view_angles(surface)
    assert 0 < elev < 90 and -180 <= azim <= 180


def test_a_net_without_lines_says_which_fields_to_change():
    from pipeline.config import NetConfig
    from pipeline.errors import GeometryError
    from pipeline.geometry.analytic import Ellipsoid
    from pipeline.tracing import build_net
    with pytest.raises(GeometryError, match=r"net: no lines \(rows 1 and cols 1 .*net\.add"):
        build_net(Ellipsoid(80.0, 60.0, 40.0), NetConfig(rows=1, cols=1))
