"""Strips (paper 5): rows from the patch graph, gluing, self-overlap splits, weave, parts."""
from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

import nets
from pipeline.flatten import flatten_edges
from pipeline.geometry.analytic import DupinCyclide
from pipeline.geometry.surface import Derivatives, Domain, Surface
from pipeline.materials import load_material
from pipeline.patch_types import iso_grid_patches, unique_edges
from pipeline.strips import (_counts, TOL, build_strips, edge_points, patch_sides, strips_stage,
                             write_strips_files)
from pipeline.thickness import weave_elongation
from pipeline.toolpath import Part
from pipeline.unfold import unfold

CYCLIDE = DupinCyclide(100.0, 95.0, 60.0)
M, N = 16, 14          # circles u = const (max lines) and v = const (min lines), as in nets.cyclide_net


def _cyclide_grid(m=M, n=N, samples=33):
    us = np.linspace(0, 2 * np.pi, m, endpoint=False)
    vs = np.linspace(0, 2 * np.pi, n, endpoint=False)
    # kinds = (v = const curves, u = const curves): u = const circles are the max lines
    patches = iso_grid_patches(CYCLIDE, us, vs, samples=samples, kinds=("min", "max"))
    flat = flatten_edges(CYCLIDE, unique_edges(patches))
    return patches, flat, unfold(patches, flat)


@pytest.fixture(scope="module")
def grid():
    return _cyclide_grid()


@pytest.fixture(scope="module")
def grid_strips(grid):
    patches, flat, quads = grid
    return {f: build_strips(patches, quads, flat, f, surface=CYCLIDE) for f in ("max", "min")}


def _circle_length(u=None, v=None, n=40000):
    """3D length of a cyclide circle from the closed form alone (tests/nets.py)."""
    t = np.linspace(0, 2 * np.pi, n + 1)
    pts = nets.cyclide_point(100.0, 95.0, 60.0, np.full_like(t, u) if u is not None else t,
                             t if u is not None else np.full_like(t, v))
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


# ---------------------------------------------------------------- rows

def test_cyclide_rows(grid, grid_strips):
    """A max strip lies between two neighbouring max lines (u circles) and crosses all N min
    lines: M closed rings of N quads, each cut open once; and the other way round."""
    patches, _, _ = grid
    for fam, count, length in (("max", M, N), ("min", N, M)):
        fs = grid_strips[fam]
        assert len(fs.strips) == count and fs.stats()["closed_cut"] == count
        assert all(len(s) == length and s.closed and len(s.pieces) == 1 for s in fs.strips)
        assert [s.id for s in fs.strips] == [f"{'X' if fam == 'max' else 'N'}{k}" for k in range(1, count + 1)]
        # every patch in exactly one strip of the family, numbered 1..n along it
        seen = sorted(q.patch for s in fs.strips for q in s.quads)
        assert seen == sorted(p.id for p in patches)
        for s in fs.strips:
            assert [q.number for q in s.quads] == list(range(1, len(s) + 1))


def test_cuts_of_neighbouring_rings_are_staggered(grid, grid_strips):
    """No two rings of a family are cut at edges sharing a vertex (the shell stays connected)."""
    patches, _, _ = grid
    for fam in ("max", "min"):
        ends = []
        for s in grid_strips[fam].strips:
            lk = s.row.links[-1]                             # the cut: last -> first
            a = lk.a
            e = patches[a].edges[lk.occ_a[0]][0]
            ends.append({tuple(np.round(CYCLIDE.points(e.uv[[0, -1], 0], e.uv[[0, -1], 1]), 6)[k]) for k in range(2)})
        for i in range(len(ends)):
            for j in range(i + 1, len(ends)):
                assert not (ends[i] & ends[j])


def test_shared_edges_coincide_and_keep_their_length(grid, grid_strips):
    """Glued quads: the shared edge is the same curve in both (lengths within 1e-9) and after
    the rigid motions its samples coincide within 1e-9 mm."""
    patches, flat, _ = grid
    worst = worst_len = 0.0
    for fs in grid_strips.values():
        for piece in fs.pieces:
            for qa, qb in zip(piece.quads[:-1], piece.quads[1:]):
                lk = next(l for l in fs.strips[[s.id for s in fs.strips].index(piece.strip)].row.links
                          if l.a == qa.index and l.b == qb.index)
                for ka, kb in zip(lk.occ_a, lk.occ_b):
                    pa = qa.motion.points(edge_points(qa.quad, ka))
                    pb = qb.motion.points(edge_points(qb.quad, kb))[::-1]
                    worst = max(worst, float(np.abs(pa - pb).max()))
                    la = np.linalg.norm(np.diff(pa, axis=0), axis=1).sum()
                    lb = np.linalg.norm(np.diff(pb, axis=0), axis=1).sum()
                    worst_len = max(worst_len, abs(la - lb))
                    eid = patches[qa.index].edges[ka][0].id
                    src = flat.curve(eid)
                    lf = np.linalg.norm(np.diff(src, axis=0), axis=1).sum()
                    worst_len = max(worst_len, abs(la - lf))
    assert worst < 1e-9 and worst_len < 1e-9


def test_centre_lines_add_up_to_the_3d_lines(grid_strips):
    """Each quad's share of its strip's centre line is half its own-family edges, so on the
    closed cyclide the max strips' centre lines add up to the M max circles and the min strips'
    to the N min circles, measured on the closed form alone."""
    max_lines = sum(_circle_length(u=2 * np.pi * i / M) for i in range(M))
    min_lines = sum(_circle_length(v=2 * np.pi * j / N) for j in range(N))
    assert grid_strips["max"].stats()["centre_line_mm"] == pytest.approx(max_lines, rel=1e-8)
    assert grid_strips["min"].stats()["centre_line_mm"] == pytest.approx(min_lines, rel=1e-8)


def test_pieces_never_overlap_themselves(grid_strips):
    """Independent check with shapely: any two quads of a piece that are not consecutive
    share no area beyond a vertex sliver."""
    for fs in grid_strips.values():
        for piece in fs.pieces:
            polys = [shapely.Polygon(q.outline) for q in piece.quads]
            for i in range(len(polys)):
                for j in range(i + 2, len(polys)):
                    assert _counts(polys[i].intersection(polys[j]), TOL, 1.0) == 0.0
            assert shapely.Polygon(piece.outline, piece.holes).is_valid


# ---------------------------------------------------------------- patches of every kind

@pytest.fixture(scope="module", params=["ellipsoid_net", "paraboloid_net", "bspline_net"])
def traced(request):
    from pipeline.patches import build_patches
    surface, net, truth = getattr(nets, request.param)()
    P = build_patches(surface, net)
    flat = flatten_edges(surface, P.unique_edges())
    quads = unfold(P.patches, flat, on_failure="report")
    return request.param, surface, P, flat, quads


def test_no_patch_is_dropped(traced):
    """Two-sided lenses, three-, five- and six-sided patches and boundary patches end or join
    strips; every patch is in exactly one strip of each family."""
    name, surface, P, flat, quads = traced
    for fam in ("max", "min"):
        fs = build_strips(P.patches, quads, flat, fam, surface=surface)
        ids = sorted(q.patch for s in fs.strips for q in s.quads)
        assert ids == sorted(p.id for p in P.patches), name
        assert sum(p.elongation_mm for p in fs.pieces) == 0.0
        if name == "ellipsoid_net":
            # 2p = 8 rings between the 9 max lines, 2 caps ending at the lenses; 2q - 1 = 9 min rings
            st = fs.stats()
            assert (st["strips"], st["closed_cut"], st["ends"]) == (
                (10, 8, {"end": 4}) if fam == "max" else (11, 9, {"end": 4}))
            lens = [i for i, p in enumerate(P.patches) if p.sides == 2]
            assert len(lens) == 4
            for i in lens:      # the two halves of each split curve are one side
                assert len(patch_sides(P.patches[i], "min")) == len(patch_sides(P.patches[i], "max")) == 1
            for s in fs.strips:
                for i in lens:
                    if i in s.row.patches:
                        assert s.row.patches.index(i) in (0, len(s) - 1)     # a lens ends its strip
        if name == "bspline_net":
            assert "junction" in fs.stats()["ends"]


# ---------------------------------------------------------------- self-overlap

class Helicoid(Surface):
    """r = (v cos u, v sin u, c u): orthogonal iso-lines; a strip along u winds round the axis
    and, laid flat, overlaps itself after one turn."""
    name = "helicoid"

    def __init__(self, c: float, turns: float, r0: float, r1: float):
        self.c = c
        self.domain = Domain(0.0, 2 * math.pi * turns, r0, r1)

    def _evaluate(self, u, v, order):
        cu, su, c = np.cos(u), np.sin(u), self.c
        z, o = np.zeros_like(u), np.ones_like(u)

        def st(a, b, cc):
            return np.stack([a, b, cc], -1)

        d = dict(r=st(v * cu, v * su, c * u), r_u=st(-v * su, v * cu, c * o), r_v=st(cu, su, z))
        if order >= 2:
            d.update(r_uu=st(-v * cu, -v * su, z), r_uv=st(-su, cu, z), r_vv=st(z, z, z))
        if order >= 3:
            d.update(r_uuu=st(v * su, -v * cu, z), r_uuv=st(-cu, -su, z), r_uvv=st(z, z, z), r_vvv=st(z, z, z))
        return Derivatives(**d)


@pytest.fixture(scope="module")
def helicoid():
    s = Helicoid(2.0, 1.6, 30.0, 45.0)
    patches = iso_grid_patches(s, np.linspace(0, s.domain.u1, 33), [30.0, 45.0], kinds=("max", "min"))
    flat = flatten_edges(s, unique_edges(patches))
    return s, patches, flat, unfold(patches, flat)


def test_overlapping_strip_is_split_at_as_few_places_as_possible(helicoid):
    """1.6 turns of a helicoid strip: one split (two pieces), as even as possible, labelled."""
    s, patches, flat, quads = helicoid
    fs = build_strips(patches, quads, flat, "max", surface=s)
    [strip] = fs.strips
    assert strip.splits == 1 and [p.id for p in strip.pieces] == ["X1a", "X1b"]
    assert [len(p.quads) for p in strip.pieces] == [16, 16]
    assert [q.number for q in strip.quads] == list(range(1, 33))
    assert all(p.overlap_mm2 == 0 for p in strip.pieces)
    # the unsplit strip does overlap: the first and last quads of piece a plus one more
    a, b = strip.pieces
    assert a.free[-1].reason == "split" and b.free[0].reason == "split"
    r = strips_stage(s, patches, quads, mode="two_layer", material=load_material("paper").model_copy(
        update={"thickness_mm": 0.0}), flat=flat, reconstruction=False)
    part_a = next(p for p in r.parts if p.id == "X1a")
    part_b = next(p for p in r.parts if p.id == "X1b")
    assert any(lb.text == "to X1.17" for lb in part_a.labels)
    assert any(lb.text == "to X1.16" for lb in part_b.labels)


# ---------------------------------------------------------------- the stage: modes and parts

THIN = load_material("paper").model_copy(update={"thickness_mm": 0.0})


@pytest.fixture(scope="module")
def woven(grid):
    patches, flat, quads = grid
    return strips_stage(CYCLIDE, patches, quads, mode="woven", material="paper", flat=flat,
                        reconstruction=False)


@pytest.fixture(scope="module")
def two_layer(grid):
    patches, flat, quads = grid
    return strips_stage(CYCLIDE, patches, quads, mode="two_layer", material="pet", flat=flat,
                        reconstruction=False)


def test_zero_thickness_reproduces_the_thin_strips_exactly(grid, grid_strips):
    patches, flat, quads = grid
    for mode in ("two_layer", "woven"):
        r = strips_stage(CYCLIDE, patches, quads, mode=mode, material=THIN, flat=flat, reconstruction=False)
        assert r.elongation_mm == 0.0 and r.offsets_mm == {"max": 0.0, "min": 0.0}
        for f in ("max", "min"):
            for a, b in zip(r.family(f).pieces, grid_strips[f].pieces):
                assert a.id == b.id and np.array_equal(a.outline, b.outline)


def test_woven_over_under_alternates_at_every_crossing(woven):
    """Along every piece of every strip the strip goes over, then under, ...; at each patch
    exactly one of the two strips is on top, and the parts say so."""
    assert woven.weave_conflicts == 0
    for f in ("max", "min"):
        for piece in woven.family(f).pieces:
            over = [woven.over[q.patch] == (f == "max") for q in piece.quads]
            assert all(a != b for a, b in zip(over[:-1], over[1:]))
    for part in woven.parts:
        flags = part.meta["over"]
        assert all(a != b for a, b in zip(flags[:-1], flags[1:]))
        texts = [lb.text for lb in part.labels]
        for (number, _), on_top in zip(part.meta["quads"], flags):
            word = "over" if on_top else "under"
            assert any(t.startswith(word + " ") for t in texts)


def test_woven_elongation_lengthens_every_quad(woven, grid_strips):
    """delta per crossing: every cut ring of n quads gets n - 1 bands of delta and two half
    bands at its ends, so the centre lines grow by 224 delta per family, nothing else changes."""
    delta = weave_elongation(0.2, 0.01)
    assert woven.elongation_mm == pytest.approx(delta)
    for f in ("max", "min"):
        thin = grid_strips[f].stats()["centre_line_mm"]
        st = woven.family(f).stats()
        assert st["elongation_total_mm"] == pytest.approx(224 * delta, rel=1e-12)
        assert st["centre_line_mm"] == pytest.approx(thin + 224 * delta, rel=1e-12)
        for piece in woven.family(f).pieces:
            assert len(piece.bands) == len(piece.quads) + 1
            assert all(p.overlap_mm2 == 0 for p in woven.family(f).pieces)


def test_two_layer_partners_and_sides(two_layer):
    """Every quad is labelled with its number and the quad it is glued to, both ways; the
    outer (max) layer is mirrored so that every part shows its back, the inner is not; the
    offsets are +-t/2 and the outer quads are the larger."""
    r = two_layer
    assert r.offsets_mm == {"max": 0.175, "min": -0.175}
    partner = {}
    for part in r.parts:
        assert isinstance(part, Part) and part.meta["mirrored"] == (part.meta["family"] == "max")
        assert any(lb.text == "back" for lb in part.labels)
        texts = {lb.text for lb in part.labels}
        for number, pid in part.meta["quads"]:
            assert f"{part.meta['strip']}.{number}" in texts
        for lb in part.labels:
            if lb.text.startswith("on "):
                partner.setdefault(part.meta["family"], set()).add(lb.text[3:])
    assert len(partner["max"]) == len(partner["min"]) == 224
    a_out = sum(p.area for p in r.parts if p.meta["family"] == "max")
    a_in = sum(p.area for p in r.parts if p.meta["family"] == "min")
    assert a_out > a_in


def test_labels_lie_inside_their_quads(two_layer):
    from pipeline.parts import _box
    for part in two_layer.parts:
        poly = shapely.Polygon(part.outline)
        for lb in part.labels:
            assert poly.contains(_box(lb)), (part.id, lb.text)
        for seg in part.meta["split_candidates"]:
            mid = np.mean(seg, axis=0)
            assert poly.buffer(1e-6).contains(shapely.Point(*mid))


def test_report_and_files(two_layer, tmp_path):
    rep = two_layer.report
    import json
    json.dumps(rep)             # report.json material: plain types only
    assert (rep["max"], rep["min"]) == (M, N)
    assert rep["mode"] == "two_layer" and rep["material"] == "pet" and rep["parts"] == M + N
    names = write_strips_files(two_layer, lambda n: tmp_path / n)
    assert names == ["strips_max.png", "strips_min.png", "assembly.svg"]
    for n in names:
        assert (tmp_path / n).stat().st_size > 1000
    import xml.etree.ElementTree as ET
    root = ET.parse(tmp_path / "assembly.svg").getroot()
    texts = {t.text for t in root.iter("{http://www.w3.org/2000/svg}text")}
    assert "X1" in texts and "N1" in texts


def test_bad_options_list_the_choices(grid):
    patches, flat, quads = grid
    with pytest.raises(ValueError, match="two_layer"):
        strips_stage(CYCLIDE, patches, quads, mode="braided", material="paper", flat=flat)
    with pytest.raises(ValueError, match="max"):
        strips_stage(CYCLIDE, patches, quads, mode="two_layer", material="paper", visible="top", flat=flat)


def test_quads_that_failed_on_a_layer_fall_back(grid):
    """A quad that does not unfold on an offset layer is replaced by its offset-0 quad (with a
    warning), so no patch loses its part; without a fallback it is reported and left out."""
    patches, flat, quads = grid
    bad = unfold(patches, flat, max_iterations=1, on_failure="report")
    assert bad.failures
    fs = build_strips(patches, bad, flat, "max", fallback=quads)
    assert sum(len(s) for s in fs.strips) == len(patches) and all(s.pieces for s in fs.strips)
    assert any("offset-0 quad is used" in w for w in fs.warnings)
    lost = build_strips(patches, bad, flat, "max")
    assert any("left out of the strips" in w for w in lost.warnings)
    assert sum(len(p.quads) for p in lost.pieces) == int(bad.converged.sum())


def test_a_label_goes_where_it_fits_or_nowhere():
    """A concave L-shaped quad whose centroid region is too thin for the number: the label moves
    to the widest place (polylabel); a sliver with no room for even the smallest number gets no
    label instead of one the cutter would run off the part."""
    from pipeline.parts import STYLE, _best_stack, _box
    ell = shapely.Polygon([(0, 0), (30, 0), (30, 3), (3, 3), (3, 30), (0, 30)]).union(
        shapely.Polygon([(18, 0), (30, 0), (30, 12), (18, 12)]))
    region = ell.buffer(-STYLE.margin_mm)
    shapely.prepare(region)
    centroid = np.asarray(region.centroid.coords[0])
    pole = np.asarray(shapely.ops.polylabel(region, tolerance=0.25).coords[0])
    labels = _best_stack(region, [centroid, pole], 0.0, ["X1.12", "back"], STYLE)
    assert labels and all(region.contains(_box(lb)) for lb in labels)
    sliver = shapely.Polygon([(0, 0), (40, 0), (40, 1.2), (0, 1.2)]).buffer(-0.2)
    shapely.prepare(sliver)
    assert _best_stack(sliver, [np.array([20.0, 0.6])], 0.0, ["X1.12"], STYLE) == []
