"""SVG and DXF files of a sheet, the single-stroke font and write_sheet_files.
Units: mm; sheet frame origin bottom-left, y up (SVG: y down)."""
from __future__ import annotations

import io
import xml.etree.ElementTree as ET

import ezdxf
import numpy as np
import pytest

from machines.cutfiles import EXTENSIONS, toolpath_of, write_job_files, write_sheet_files
from machines.font import GLYPHS, label_box, label_strokes, text_strokes, text_width
from machines.profiles import load_profile
from machines.sheets import atomic_open, read_dxf_paths, write_dxf, write_svg
from pipeline.nesting import nest, synthetic_parts
from pipeline.toolpath import Label, Path, Toolpath

SVG_NS = {"svg": "http://www.w3.org/2000/svg"}


@pytest.fixture(scope="module")
def sheet():
    parts = synthetic_parts(3, seed=6, rectangles=2, length=160)
    sheets = nest(parts, sheet_size=(297, 210), margin_mm=5, gap_mm=2,
                  allowed_rotations_deg=[0, 90, 180, 270], time_budget_s=1, seed=0, strict=True)
    assert len(sheets) == 1
    return sheets[0]


@pytest.fixture(scope="module")
def toolpath(sheet):
    return toolpath_of(sheet)


# ------------------------------------------------------------------ SVG

def test_svg_layers_colours_and_geometry(toolpath):
    buf = io.StringIO()
    write_svg(buf, toolpath)
    root = ET.fromstring(buf.getvalue())
    assert root.get("width") == "297mm" and root.get("viewBox") == "0 0 297 210"
    groups = root.findall("svg:g", SVG_NS)
    assert [g.get("id") for g in groups] == ["cut", "score", "label"]
    colours = [g.get("stroke") for g in groups]
    assert len(set(colours)) == 3
    for g in groups:
        paths = g.findall("svg:path", SVG_NS)
        assert len(paths) == sum(p.layer == g.get("id") for p in toolpath.paths)
    # first cut path: same points, y flipped
    first = next(p for p in toolpath.paths if p.layer == "cut")
    d = groups[0].findall("svg:path", SVG_NS)[0].get("d")
    assert d.endswith(" Z")
    coords = np.array([[float(v) for v in tok.split(",")]
                       for tok in d[1:-2].replace(" L", " ").split()])
    assert np.allclose(coords[:, 0], first.points[:, 0], atol=1e-4)
    assert np.allclose(210 - coords[:, 1], first.points[:, 1], atol=1e-4)


# ------------------------------------------------------------------ DXF

def test_dxf_audits_clean_and_reads_back(toolpath, tmp_path):
    path = tmp_path / "s.dxf"
    with atomic_open(path, "w", encoding="utf-8") as fh:
        write_dxf(fh, toolpath)
    doc = ezdxf.readfile(path)
    auditor = doc.audit()
    assert not auditor.has_errors, [str(e) for e in auditor.errors]
    assert doc.header["$INSUNITS"] == 4          # mm
    assert {"CUT", "SCORE", "LABEL"} <= {layer.dxf.name for layer in doc.layers}
    back = read_dxf_paths(path)
    assert len(back) == len(toolpath.paths)
    for (layer, pts, closed), p in zip(back, toolpath.paths):
        assert layer == p.layer.upper()
        assert closed == p.closed
        assert np.allclose(pts, p.points, atol=1e-9)


def test_atomic_open_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "x.txt"
    with pytest.raises(RuntimeError):
        with atomic_open(target, "w") as fh:
            fh.write("partial")
            raise RuntimeError("boom")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ font

def test_font_covers_letters_digits_and_symbols():
    import string
    for ch in string.ascii_letters + string.digits + "-_.:/+()#":
        assert ch in GLYPHS
        g = GLYPHS[ch]
        for s in g.strokes:
            assert s.shape[1] == 2 and len(s) >= 2
            assert s[:, 1].min() >= -2 and s[:, 1].max() <= 6
    with pytest.raises(ValueError, match="glyph"):
        text_strokes("é", height_mm=3)


def test_text_is_centred_scaled_and_rotated():
    strokes = text_strokes("HN", x=50, y=20, height_mm=6)
    pts = np.vstack(strokes)
    w = text_width("HN", 6)
    assert pts[:, 0].min() == pytest.approx(50 - w / 2)
    assert pts[:, 0].max() == pytest.approx(50 + w / 2)
    assert pts[:, 1].min() == pytest.approx(17) and pts[:, 1].max() == pytest.approx(23)
    assert text_width("HN", 3) == pytest.approx(w / 2)
    turned = np.vstack(label_strokes(Label("HN", 0, 0, 6, 90)))
    assert np.ptp(turned[:, 0]) == pytest.approx(6) and np.ptp(turned[:, 1]) == pytest.approx(w)
    box = label_box(Label("S3a", 0, 0, 3, 0))
    allp = np.vstack(text_strokes("S3a", height_mm=3))
    assert allp[:, 0].min() >= box[:, 0].min() - 1e-9 and allp[:, 1].min() >= box[:, 1].min() - 1e-9


# ------------------------------------------------------------------ files of a sheet

@pytest.mark.parametrize("name", ["graphtec_hpgl", "roland_camm", "silhouette_usb", "grbl_laser"])
def test_write_sheet_files_per_machine(toolpath, tmp_path, name):
    profile = load_profile(name)
    files = write_sheet_files(toolpath, profile, tmp_path, 1)
    assert [f.name for f in files] == ["sheet_01.svg", "sheet_01.dxf", f"sheet_01{EXTENSIONS[profile.dialect]}"]
    assert all(f.parent == tmp_path / "sheets" and f.stat().st_size > 0 for f in files)
    assert not [p for p in (tmp_path / "sheets").iterdir() if p.name.endswith(".tmp")]


def test_nothing_is_written_when_the_sheet_exceeds_the_bed(tmp_path):
    big = Toolpath(0, 400, 400, 5, (Path("cut", np.array([[10, 10], [20, 10], [20, 20]], float), True, "A",
                                         "outline"),))
    with pytest.raises(Exception, match="bed"):
        write_sheet_files(big, load_profile("graphtec_hpgl"), tmp_path, 1)
    assert not (tmp_path / "sheets").exists() or not list((tmp_path / "sheets").iterdir())


def test_write_job_files_numbers_sheets(sheet, tmp_path):
    files = write_job_files([sheet], load_profile("grbl_laser"), tmp_path)
    assert sorted(f.name for f in files) == ["sheet_01.dxf", "sheet_01.gcode", "sheet_01.svg"]
