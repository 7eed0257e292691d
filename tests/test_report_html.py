"""report.html: self-contained (no links, images as data URIs), the figures of report.json with
their units, well-formed markup, atomic writing."""
from __future__ import annotations

import base64
import copy
import re
import struct
import zlib
from html.parser import HTMLParser

import numpy as np
import pytest

import pipeline.report_html as rh
from machines.sheets import write_svg
from pipeline.report_html import render_report_html, write_report_html
from pipeline.toolpath import Path, Toolpath

REPORT = {
    "job": {"name": "hood", "config": "/x/configs/hood.yaml", "material": "/x/paper.yaml",
            "machine": "/x/graphtec_hpgl.yaml"},
    "surface": {"name": "hood", "kind": "bspline", "area_mm2": 76332.49, "bbox_diag_mm": 406.2308},
    "fairing": {"lambda_f": 0.01, "e_d_ave_pct": 0.007117, "e_d_max_pct": 0.1061},
    "net": {"lines_max": 12, "lines_min": 10, "umbilics": 0, "closed": 0,
            "spacing": {"max": {"min_mm": 16.6, "mean_mm": 24.29, "max_mm": 27.07, "count": 88}}},
    "patches": {"count": 121, "by_sides": {"3": 6, "4": 109, "5": 6}, "vertices": 146, "euler": 1,
                "area_3d_mm2": 76332.49, "coverage_error_pct": 1.4e-7, "warnings": ["patch 7 is thin"]},
    "unfold": {"e_ang_ave_deg": 0.020214, "e_ang_max_deg": 0.27864, "e_area_pct": 0.0147,
               "time_ms": 8.65, "newton_iterations_ave": 2.49,
               "failures": [{"patch": 42, "reason": "no convergence"}]},
    "strips": {"mode": "two_layer", "material": "paper", "thickness_mm": 0.2, "visible": "max",
               "max": 13, "min": 11, "parts": 24, "weave_conflicts": None,
               "warnings": ["labels: 11 quads too small <for all> their label lines"]},
    "nesting": {"sheets": 2, "utilisation": 0.41084, "sheet_mm": [304.8, 304.8], "machine": "graphtec_hpgl",
                "per_sheet": [{"index": 1, "parts": 2, "utilisation": 0.434},
                              {"index": 2, "parts": 1, "utilisation": 0.385}]},
    "toolpath": {"cut_length_mm": 13654.56, "travel_mm": 15279.93, "dialect": "hpgl"},
    "timings_s": {"surface": 1.04, "nesting": 9.25, "toolpath": 3.22},
}

VOID = {"meta", "img", "br", "hr", "input", "link", "source", "col", "wbr", "area", "base"}


def _png(width: int = 2, height: int = 1) -> bytes:
    """A tiny valid PNG (RGB), written by hand."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    raw = b"".join(b"\x00" + b"\xff\x00\x00" * width for _ in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def _sheet_svg(index: int, part_ids: list[str]) -> str:
    import io
    paths = []
    for k, pid in enumerate(part_ids):
        x = 10.0 + 40 * k
        sq = np.array([[x, 10], [x + 30, 10], [x + 30, 40], [x, 40]], float)
        paths.append(Path("label", np.array([[x + 5, 20], [x + 10, 25]]), False, pid, "label"))
        paths.append(Path("score", np.array([[x + 2, 12], [x + 2, 14]]), False, pid, "mark"))
        paths.append(Path("cut", sq, True, pid, "outline"))
    buf = io.StringIO()
    write_svg(buf, Toolpath(index - 1, 304.8, 304.8, 6.0, tuple(paths)))
    return buf.getvalue()


ASSEMBLY = ('<svg xmlns="http://www.w3.org/2000/svg" width="300" height="200" viewBox="0 0 300 200">'
            '<rect width="300" height="200" fill="white"/><polygon points="10,10 50,10 50,40" '
            'fill="#c59d00"/><text x="20" y="30">X1</text></svg>')


@pytest.fixture()
def job(tmp_path):
    (tmp_path / "sheets").mkdir()
    for name in ("surface.png", "net.png", "errors.png", "strips_max.png", "strips_min.png"):
        (tmp_path / name).write_bytes(_png())
    (tmp_path / "sheets" / "sheet_01.svg").write_text(_sheet_svg(1, ["X2", "N10"]), encoding="utf-8")
    (tmp_path / "sheets" / "sheet_02.svg").write_text(_sheet_svg(2, ["X1a"]), encoding="utf-8")
    (tmp_path / "sheets" / "sheet_01.hpgl").write_text("IN;\n")
    (tmp_path / "assembly.svg").write_text(ASSEMBLY, encoding="utf-8")
    (tmp_path / "report.json").write_text("{}")
    return tmp_path


class _Checker(HTMLParser):
    """Well-formedness as far as html.parser sees it: every opened element closed in order."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.imgs: list[dict] = []
        self.ids: list[str] = []
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.handle_startendtag(tag, attrs)
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):       # <tag/>: nothing to close
        a = dict(attrs)
        self.tags.append(tag)
        if "id" in a:
            self.ids.append(a["id"])
        if tag == "img":
            self.imgs.append(a)

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1] if self.stack else 'nothing'}")
            return
        self.stack.pop()


def _parse(page: str) -> _Checker:
    c = _Checker()
    c.feed(page)
    c.close()
    return c


def test_page_is_self_contained(job):
    path = write_report_html(job.joinpath, REPORT)
    assert path == job / "report.html"
    page = path.read_text(encoding="utf-8")
    assert "http://" not in page and "https://" not in page
    for banned in ("<script", "<link", "<iframe", "@import", "src=\"file:", "href="):
        assert banned not in page.lower(), banned
    c = _parse(page)
    assert len(c.imgs) == 5
    for img in c.imgs:
        assert img["src"].startswith("data:image/png;base64,")
        assert base64.b64decode(img["src"].split(",", 1)[1]) == _png()
        assert img.get("alt")
    # the two sheets and the assembly drawing are inline, not referenced
    assert c.tags.count("svg") == 3
    assert "<?xml" not in page


def test_markup_is_well_formed_with_unique_ids(job):
    page = write_report_html(job.joinpath, REPORT).read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>")
    c = _parse(page)
    assert not c.errors, c.errors[:5]
    assert not c.stack, c.stack
    assert len(c.ids) == len(set(c.ids)), "duplicate ids"
    # each sheet's layers survive with prefixed ids
    assert {"sheet01-cut", "sheet01-score", "sheet01-label", "sheet02-cut"} <= set(c.ids)


def test_figures_units_warnings_and_sheets_are_shown(job):
    page = write_report_html(job.joinpath, REPORT).read_text(encoding="utf-8")
    text = re.sub(r"<[^>]+>", " ", page)
    text = re.sub(r"\s+", " ", text)
    for figure in ("76 332", "406.2", "0.02021", "0.2786", "121", "3: 6, 4: 109, 5: 6",
                   "13 655", "15 280", "304.8 × 304.8", "41.1 %", "43.4 %", "38.5 %", "9.25"):
        assert figure in text, figure
    assert "mm²" in page and "°" in page and ">%<" in page and ">ms<" in page and ">s<" in page
    # warnings of every section, escaped
    assert "patch 7 is thin" in text
    assert "patch 42 not unfolded: no convergence" in text
    assert "small &lt;for all&gt; their" in page
    # sheet list: parts per sheet, by family and number; files named, not linked
    assert "X2, N10" in text and "X1a" in text
    assert "sheets/sheet_01.hpgl" in text
    # assembly guide for two layers: the glue partner, the hidden face, the ticks
    for words in ("on N5.2", "back", "to X3.16", "Ticks", "inner layer, the min strips (N)"):
        assert words in text, words


def test_woven_guide_and_missing_sections():
    report = {"surface": {"name": "egg", "kind": "ellipsoid", "area_mm2": 44618.3, "bbox_diag_mm": 215.4},
              "fairing": None, "strips": {"mode": "woven", "visible": "max", "weave_conflicts": 2},
              "timings_s": {"surface": 0.1}}
    page = render_report_html(report, lambda rel: None, [])
    text = re.sub(r"<[^>]+>", " ", page)
    assert "over N5.2" in text and "Not faired" in text
    assert "2 glued neighbours could not alternate" in text
    assert "<h2>Sheets</h2>" not in page and "<img" not in page
    c = _parse(page)
    assert not c.errors and not c.stack


def test_inline_svg_drops_outside_references():
    svg = ('<?xml version="1.0"?><!-- made by hand --><svg xmlns="http://www.w3.org/2000/svg" '
           'xmlns:xlink="http://www.w3.org/1999/xlink" width="10mm" height="5mm" viewBox="0 0 10 5">'
           '<defs><clipPath id="c"><rect width="5" height="5"/></clipPath></defs>'
           '<image xlink:href="https://example.com/x.png"/><g clip-path="url(#c)" '
           'style="fill:url(https://example.com/p.svg)"><use href="#c"/></g></svg>')
    out = rh._inline_svg(svg, "p")
    assert "http" not in out and "<?xml" not in out and "<!--" not in out
    assert 'width="10mm"' not in out and 'viewBox="0 0 10 5"' in out
    assert 'id="p-c"' in out and "url(#p-c)" in out and 'href="#p-c"' in out


def test_write_is_atomic(job, monkeypatch):
    first = write_report_html(job.joinpath, REPORT).read_text(encoding="utf-8")
    changed = copy.deepcopy(REPORT)
    changed["nesting"]["sheets"] = 99
    # the page fails while being written: the old report stays, no temporary file is left
    monkeypatch.setattr(rh, "render_report_html", lambda *a, **k: b"not text")
    with pytest.raises(TypeError):
        write_report_html(job.joinpath, changed)
    assert (job / "report.html").read_text(encoding="utf-8") == first
    assert not [p for p in job.iterdir() if p.name.endswith(".tmp")]


def test_files_listed_from_the_folder_skip_the_page_itself(job):
    write_report_html(job.joinpath, REPORT)
    page = write_report_html(job.joinpath, REPORT).read_text(encoding="utf-8")
    listing = page[page.index("<h2>Files of this job</h2>"):]
    assert "report.html" not in listing and "report.json" in listing
    assert "sheets/sheet_02.svg" in listing
