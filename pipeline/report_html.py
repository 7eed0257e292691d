"""report.html: one self-contained page to open after a run.

It holds the pictures (PNG files as base64 data URIs), the figures of report.json with their
units, the warnings, every sheet (its SVG inline, with its parts and utilisation), the
assembly picture (assembly.svg inline) and a short guide to reading the labels. Nothing is
linked: no http(s) address, no script, no external style sheet; the page prints cleanly (one
sheet per page).

Units follow report.json: mm, mm2, %, degrees, ms and s (the key's suffix says which);
utilisation is a fraction in report.json and a percentage here.

Entry points: `write_report_html(path_of, report, files)` writes `report.html` atomically
into a job folder; `render_report_html(report, read, files)` returns the page as a string
(no I/O but the `read` callable).
"""
from __future__ import annotations

import base64
import html
import math
import re
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from .files import atomic_open

REPORT_NAME = "report.html"

# (file, caption) of the pictures of a run, in the order a reader wants them
PICTURES = (
    ("surface.png", "The surface"),
    ("net.png", "Lines of curvature (the net): max and min families, umbilics"),
    ("errors.png", "Unfolding errors per principal patch: angle and area"),
    ("strips_max.png", "Max principal strips (X), unfolded"),
    ("strips_min.png", "Min principal strips (N), unfolded"),
)

# units by key suffix (report.json names every length, area, angle and time by its unit)
_SUFFIX_UNITS = (("_mm2", "mm²"), ("_mm", "mm"), ("_pct", "%"), ("_deg", "°"), ("_ms", "ms"), ("_s", "s"))

# readable names of the keys that need more than their words
_NAMES = {
    "area_mm2": "area", "bbox_diag_mm": "bounding-box diagonal", "lambda_f": "λ_f (fairing weight)",
    "e_d_ave_pct": "E_D ave", "e_d_max_pct": "E_D max", "lines_max": "max lines",
    "lines_min": "min lines", "umbilics": "umbilics", "closed": "closed lines",
    "by_sides": "patches by sides", "euler": "Euler characteristic", "area_3d_mm2": "area (3D)",
    "coverage_error_pct": "coverage error", "e_ang_ave_deg": "E_Ang ave", "e_ang_max_deg": "E_Ang max",
    "e_area_pct": "E_Area", "e_area_abs_pct": "|E_Area|", "time_ms": "unfold time",
    "solve_ms": "Newton solve time", "newton_iterations_ave": "Newton iterations (mean)",
    "thickness_mm": "thickness t", "yield_strain": "yield strain ε", "visible": "visible family",
    "offsets_mm": "layer offsets", "elongation_per_crossing_mm": "elongation per crossing (woven)",
    "max": "max", "min": "min", "parts": "parts", "weave_conflicts": "weave conflicts",
    "centre_line_mm": "centre line length", "elongation_total_mm": "elongation in all",
    "overlap_splits": "splits for self-overlap", "single_quad": "one-quad strips",
    "corner_rms_mm": "corner fit rms", "corner_max_mm": "corner fit max",
    "utilisation": "utilisation", "sheet_mm": "sheet (w × h)", "cut_length_mm": "cut length",
    "travel_mm": "travel (tool up)", "dialect": "machine language", "sheets": "sheets",
}

_STAGES = (
    ("surface", "Surface"), ("fairing", "Fairing (paper eq. 1)"), ("net", "Net of lines of curvature"),
    ("patches", "Principal patches"), ("unfold", "Unfolding"), ("strips", "Strips"),
    ("nesting", "Nesting"), ("toolpath", "Cut files"),
)

_CSS = """
:root { --ink: #1d1d1f; --muted: #5f6368; --rule: #d0d4d9; --band: #f4f6f8; --warn: #8a4b00; }
* { box-sizing: border-box; }
body { font: 14px/1.45 -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; color: var(--ink);
       max-width: 1100px; margin: 0 auto; padding: 24px; }
h1 { font-size: 24px; margin: 0 0 4px; }
h2 { font-size: 19px; margin: 32px 0 10px; padding-bottom: 4px; border-bottom: 2px solid var(--rule); }
h3 { font-size: 15px; margin: 18px 0 6px; }
p.sub { color: var(--muted); margin: 0 0 16px; }
table { border-collapse: collapse; margin: 6px 0 14px; font-variant-numeric: tabular-nums; }
th, td { text-align: left; padding: 3px 10px 3px 0; border-bottom: 1px solid var(--rule); vertical-align: top; }
th { font-weight: 600; }
td.num { text-align: right; white-space: nowrap; }
td.unit { color: var(--muted); padding-left: 2px; }
.key { display: grid; grid-template-columns: repeat(auto-fill, minmax(160px, 1fr)); gap: 8px; margin: 12px 0; }
.key div { background: var(--band); border-radius: 6px; padding: 8px 10px; }
.key b { display: block; font-size: 18px; }
.key span { color: var(--muted); font-size: 12px; }
.stages { display: grid; grid-template-columns: repeat(auto-fill, minmax(330px, 1fr)); gap: 0 28px; }
.stages section { break-inside: avoid; }
ul.warn li { color: var(--warn); }
figure { margin: 12px 0 20px; break-inside: avoid; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--rule); }
figcaption { color: var(--muted); font-size: 13px; margin-top: 4px; }
.pics { display: grid; grid-template-columns: repeat(auto-fill, minmax(480px, 1fr)); gap: 0 20px; }
.sheet svg { width: 100%; max-width: 720px; height: auto; border: 1px solid var(--rule); background: white; }
.sheet svg path { vector-effect: non-scaling-stroke; stroke-width: 0.7px; }
.assembly svg { width: 100%; height: auto; border: 1px solid var(--rule); }
.swatch { display: inline-block; width: 12px; height: 12px; border-radius: 2px; vertical-align: -1px; }
code { font: 12px/1.3 ui-monospace, Menlo, Consolas, monospace; background: var(--band); padding: 0 3px; }
ol li, ul li { margin: 3px 0; }
@media print {
  body { max-width: none; padding: 0; font-size: 11pt; }
  h2 { break-after: avoid; }
  section.sheet { break-before: page; }
  .sheet svg { max-width: 100%; }
}
"""


# ------------------------------------------------------------------ public API

def write_report_html(path_of: Callable[[str], Path], report: dict, files: Sequence[str] | None = None, *,
                      name: str = REPORT_NAME) -> Path:
    """Write the job's report page as `path_of(name)`, atomically, and return its path.

    path_of: maps a file name relative to the job folder to its path (`Job.path` while the
    job runs, or `folder.joinpath` afterwards). report: the contents of report.json.
    files: the job's files, relative to its folder ("surface.png", "sheets/sheet_01.svg",
    ...); None lists the folder of `path_of(name)`."""
    target = Path(path_of(name))
    folder = target.parent
    if files is None:
        files = sorted(str(p.relative_to(folder)).replace("\\", "/")
                       for p in folder.rglob("*") if p.is_file() and not p.name.startswith("."))
    files = [f for f in files if f != name]

    def read(rel: str) -> bytes | None:
        p = folder / rel
        return p.read_bytes() if p.is_file() else None

    page = render_report_html(report, read, files)
    with atomic_open(target, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(page)
    return target


def render_report_html(report: dict, read: Callable[[str], bytes | None], files: Iterable[str]) -> str:
    """The page as a string: `read(rel)` gives a file's bytes (or None), `files` are the
    job's files relative to its folder."""
    files = sorted(set(files))
    job = report.get("job") or {}
    title = f"{job.get('name') or report.get('surface', {}).get('name') or 'job'}: principal strips"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{_e(title)}</h1>",
        f'<p class="sub">{_e(_subtitle(report))}</p>',
        _key_figures(report),
        _warnings(report),
        _pictures(read, files),
        _stage_tables(report),
        _sheets(report, read, files),
        _assembly(report, read, files),
        _file_list(files),
        "</body>",
        "</html>",
        "",
    ]
    return "\n".join(p for p in parts if p)


# ------------------------------------------------------------------ formatting

def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _unit(key: str) -> str:
    if key == "utilisation":
        return "%"
    for suffix, unit in _SUFFIX_UNITS:
        if key.endswith(suffix):
            return unit
    return ""


def _name(key: str) -> str:
    if key in _NAMES:
        return _NAMES[key]
    words = key
    for suffix, _ in _SUFFIX_UNITS:
        if words.endswith(suffix):
            words = words[: -len(suffix)]
            break
    return words.replace("_", " ")


def _num(value: Any) -> str:
    """A value as text: 4 significant digits for floats, lists joined, None as a dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}".replace(",", " ") if abs(value) >= 10_000 else str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        if value != 0 and (abs(value) >= 1e9 or abs(value) < 1e-3):
            return f"{value:.3e}"
        if abs(value) >= 1e4:
            return f"{value:,.0f}".replace(",", " ")
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return " × ".join(_num(v) for v in value) if all(isinstance(v, (int, float)) for v in value) \
            else ", ".join(_num(v) for v in value)
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_num(v)}" for k, v in value.items())
    return str(value)


def _value(key: str, value: Any) -> str:
    if key == "utilisation" and isinstance(value, (int, float)):
        return f"{100 * value:.1f}"
    return _num(value)


def _rows(section: dict, skip: Iterable[str] = ()) -> list[tuple[str, str, str]]:
    """(name, value, unit) rows of a report section: scalars and short lists as they are,
    small dicts of scalars inline, nested dicts of dicts as 'outer / inner' rows."""
    skip = set(skip)
    rows = []
    for key, value in section.items():
        if key in skip or key == "warnings" or key == "per_sheet" or key == "failures":
            continue
        if isinstance(value, dict):
            if all(not isinstance(v, (dict, list)) for v in value.values()):
                if key.endswith("_mm") or key.endswith("_pct"):
                    rows.append((_name(key), _num(value), _unit(key)))
                elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value.values()) \
                        and key not in ("by_sides", "offsets_mm", "pieces", "ends"):
                    for k, v in value.items():
                        rows.append((f"{_name(key)} / {_name(k)}", _value(k, v), _unit(k)))
                else:
                    rows.append((_name(key), _num(value), _unit(key)))
            else:
                for k, v in value.items():
                    if isinstance(v, dict):
                        for k2, v2 in v.items():
                            if not isinstance(v2, (dict, list)):
                                rows.append((f"{_name(key)} / {_name(k)} / {_name(k2)}", _value(k2, v2), _unit(k2)))
                    elif not isinstance(v, list):
                        rows.append((f"{_name(key)} / {_name(k)}", _value(k, v), _unit(k)))
        elif isinstance(value, list):
            if len(value) <= 6 and all(not isinstance(v, (dict, list)) for v in value):
                rows.append((_name(key), _num(value), _unit(key)))
        else:
            rows.append((_name(key), _value(key, value), _unit(key)))
    return rows


_NUMERIC = re.compile(r"^[-+]?[\d ]*\.?\d+(e[-+]?\d+)?( × [-+]?[\d ]*\.?\d+)*$")


def _table(rows: Sequence[tuple[str, str, str]]) -> str:
    out = ["<table>"]
    for name, value, unit in rows:
        cls = "num" if _NUMERIC.match(value) else "txt"
        out.append(f'<tr><th scope="row">{_e(name)}</th><td class="{cls}">{_e(value)}</td>'
                   f'<td class="unit">{_e(unit)}</td></tr>')
    out.append("</table>")
    return "\n".join(out)


# ------------------------------------------------------------------ sections

def _subtitle(report: dict) -> str:
    job = report.get("job") or {}
    bits = []
    surf = report.get("surface") or {}
    if surf.get("kind"):
        bits.append(f"surface {surf.get('name', '')} ({surf['kind']})")
    strips = report.get("strips") or {}
    if strips.get("mode"):
        bits.append(f"{strips['mode'].replace('_', ' ')} strips of {strips.get('material', '')}")
    nest = report.get("nesting") or {}
    machine = nest.get("machine") or Path(str(job.get("machine", ""))).stem
    if machine:
        bits.append(f"machine {machine}")
    if job.get("config"):
        bits.append(f"config {Path(str(job['config'])).name}")
    return " · ".join(bits)


def _key_figures(report: dict) -> str:
    cards = []

    def card(value: str, label: str) -> None:
        cards.append(f"<div><b>{_e(value)}</b><span>{_e(label)}</span></div>")

    surf, patches, unfold = report.get("surface") or {}, report.get("patches") or {}, report.get("unfold") or {}
    strips, nest, tool = report.get("strips") or {}, report.get("nesting") or {}, report.get("toolpath") or {}
    if "area_mm2" in surf:
        card(f"{surf['area_mm2'] / 100:.4g} cm²", "surface area")
    if "count" in patches:
        card(str(patches["count"]), "principal patches")
    if "e_ang_max_deg" in unfold:
        card(f"{unfold['e_ang_ave_deg']:.3g}° / {unfold['e_ang_max_deg']:.3g}°", "E_Ang ave / max")
    if "max" in strips and "min" in strips:
        card(f"{strips['max']} + {strips['min']}", "max + min strips")
    if "parts" in strips:
        card(str(strips["parts"]), "parts to cut")
    if "sheets" in nest:
        card(str(nest["sheets"]), "sheets")
        card(f"{100 * nest.get('utilisation', 0.0):.1f} %", "sheet utilisation")
    if "cut_length_mm" in tool:
        card(f"{tool['cut_length_mm'] / 1000:.3g} m", "cut length")
        card(f"{tool['travel_mm'] / 1000:.3g} m", "travel (tool up)")
    timings = report.get("timings_s") or {}
    if timings:
        card(f"{sum(timings.values()):.3g} s", "run time")
    return f'<div class="key">{"".join(cards)}</div>' if cards else ""


def _collect_warnings(report: dict) -> list[str]:
    out: list[str] = []

    def walk(node: Any, where: str) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                if k == "warnings" and isinstance(v, list):
                    out.extend(f"{where}: {w}" for w in v)
                elif k == "failures" and isinstance(v, list):
                    for f in v:
                        if isinstance(f, dict):
                            out.append(f"{where}: patch {f.get('patch')} not unfolded: {f.get('reason')}")
                        else:
                            out.append(f"{where}: {f}")
                else:
                    walk(v, where)

    for key, section in report.items():
        walk(section, key)
    conflicts = (report.get("strips") or {}).get("weave_conflicts")
    if conflicts:
        out.append(f"strips: {conflicts} glued neighbours could not alternate over and under (odd weave cycles)")
    return out


def _warnings(report: dict) -> str:
    found = _collect_warnings(report)
    if not found:
        return "<h2>Warnings</h2>\n<p>None.</p>"
    items = "\n".join(f"<li>{_e(w)}</li>" for w in found)
    return f'<h2>Warnings</h2>\n<ul class="warn">\n{items}\n</ul>'


def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _pictures(read: Callable[[str], bytes | None], files: Sequence[str]) -> str:
    known = [(f, c) for f, c in PICTURES if f in files]
    others = [(f, f) for f in files if f.lower().endswith(".png") and f not in dict(PICTURES)]
    figs = []
    for rel, caption in known + others:
        data = read(rel)
        if not data:
            continue
        figs.append(f'<figure><img src="{_data_uri(data, "image/png")}" alt="{_e(caption)}">'
                    f"<figcaption>{_e(caption)} (<code>{_e(rel)}</code>)</figcaption></figure>")
    if not figs:
        return ""
    return '<h2>Pictures</h2>\n<div class="pics">\n' + "\n".join(figs) + "\n</div>"


def _stage_tables(report: dict) -> str:
    blocks = []
    for key, title in _STAGES:
        section = report.get(key)
        if key == "fairing" and section is None and "surface" in report:
            blocks.append(f"<section><h3>{_e(title)}</h3><p>Not faired.</p></section>")
            continue
        if not isinstance(section, dict):
            continue
        rows = _rows(section)
        if rows:
            blocks.append(f"<section><h3>{_e(title)}</h3>\n{_table(rows)}</section>")
    timings = report.get("timings_s") or {}
    if timings:
        rows = [(stage, f"{s:.3g}", "s") for stage, s in timings.items()]
        rows.append(("total", f"{sum(timings.values()):.3g}", "s"))
        blocks.append(f"<section><h3>Run time per stage</h3>\n{_table(rows)}</section>")
    if not blocks:
        return ""
    return '<h2>Figures</h2>\n<div class="stages">\n' + "\n".join(blocks) + "\n</div>"


_SHEET_SVG = re.compile(r"^sheets/sheet_(\d+)\.svg$")


def _sheets(report: dict, read: Callable[[str], bytes | None], files: Sequence[str]) -> str:
    svgs = sorted((int(m.group(1)), f) for f in files if (m := _SHEET_SVG.match(f)))
    nest = report.get("nesting") or {}
    per = {int(s.get("index", 0)): s for s in nest.get("per_sheet", []) if isinstance(s, dict)}
    if not svgs and not per:
        return ""
    out = ["<h2>Sheets</h2>"]
    sheet_mm = nest.get("sheet_mm")
    head = [f"{len(svgs) or len(per)} sheets"]
    if sheet_mm:
        head.append(f"of {_num(list(sheet_mm))} mm")
    if "utilisation" in nest:
        head.append(f"utilisation {100 * nest['utilisation']:.1f} % in all")
    out.append(f"<p>{_e(', '.join(head))}. Colours: <span class=\"swatch\" style=\"background:#ff0000\"></span> "
               "cut, <span class=\"swatch\" style=\"background:#0000ff\"></span> score, "
               "<span class=\"swatch\" style=\"background:#00a000\"></span> labels; each outline is cut "
               "after everything inside it.</p>")
    rows = ["<table><tr><th>sheet</th><th>parts</th><th>utilisation</th><th>part ids</th><th>files</th></tr>"]
    texts = {k: (read(f) or b"").decode("utf-8", "replace") for k, f in svgs}
    for k in sorted(set(per) | set(texts)):
        s = per.get(k, {})
        ids = _part_ids(texts.get(k, ""))
        n = s.get("parts", len(ids) if ids else "–")
        util = f"{100 * s['utilisation']:.1f} %" if "utilisation" in s else "–"
        stem = f"sheets/sheet_{k:02d}."
        mine = [f for f in files if f.startswith(stem)]
        rows.append(f"<tr><td>{k}</td><td class=\"num\">{_e(n)}</td><td class=\"num\">{_e(util)}</td>"
                    f"<td>{_e(', '.join(ids))}</td><td>{' '.join(f'<code>{_e(f)}</code>' for f in mine)}</td></tr>")
    rows.append("</table>")
    out.append("\n".join(rows))
    for k, _rel in svgs:
        s = per.get(k, {})
        util = f", utilisation {100 * s['utilisation']:.1f} %" if "utilisation" in s else ""
        ids = _part_ids(texts[k])
        out.append(f'<section class="sheet"><h3>Sheet {k}{_e(util)}</h3>'
                   f"<figure>{_inline_svg(texts[k], f'sheet{k:02d}')}"
                   f"<figcaption>{_e(', '.join(ids))}</figcaption></figure></section>")
    return "\n".join(out)


def _part_ids(svg_text: str) -> list[str]:
    """The part ids of a sheet SVG (its data-part attributes): X strips, then N, by number."""
    ids = {html.unescape(pid) for pid in re.findall(r'data-part="([^"]*)"', svg_text)}

    def key(pid: str):
        m = re.match(r"^([A-Za-z]*)(\d*)(.*)$", pid)
        prefix, number, rest = m.groups() if m else (pid, "", "")
        return ({"X": 0, "N": 1}.get(prefix, 2), prefix, int(number) if number else -1, rest)
    return sorted(ids, key=key)


def _inline_svg(text: str, prefix: str) -> str:
    """An SVG file's text made fit to sit inside the page: no XML declaration, doctype or
    comments, no namespace declarations or editor attributes (HTML puts <svg> in the SVG
    namespace itself), no size (CSS sizes it by its viewBox), ids prefixed to stay unique
    in the page, and no link to anything outside it."""
    text = re.sub(r"<\?xml[^>]*\?>", "", text)
    text = re.sub(r"<!DOCTYPE[^>]*>", "", text, flags=re.IGNORECASE)
    text = re.sub(r"<!--.*?-->", "", text, flags=re.DOTALL)
    text = re.sub(r'\s+xmlns(:\w+)?="[^"]*"', "", text)
    text = re.sub(r'\s+(inkscape|sodipodi):[\w-]+="[^"]*"', "", text)
    text = re.sub(r'\s+(xlink:)?href="(?!#|data:)[^"]*"', "", text)
    text = re.sub(r"url\((?!#)[^)]*\)", "none", text)

    def root(m: re.Match) -> str:
        tag = re.sub(r'\s+(width|height)="[^"]*"', "", m.group(0))
        return tag[:-1] + ' role="img">'
    text = re.sub(r"<svg\b[^>]*>", root, text, count=1)
    text = re.sub(r'\bid="([^"]*)"', lambda m: f'id="{prefix}-{m.group(1)}"', text)
    text = re.sub(r'url\(#([^)]*)\)', lambda m: f"url(#{prefix}-{m.group(1)})", text)
    text = re.sub(r'href="#([^"]*)"', lambda m: f'href="#{prefix}-{m.group(1)}"', text)
    return text.strip()


def _assembly(report: dict, read: Callable[[str], bytes | None], files: Sequence[str]) -> str:
    strips = report.get("strips") or {}
    mode = strips.get("mode", "two_layer")
    visible = strips.get("visible", "max")
    outer = "X" if visible == "max" else "N"
    inner = "N" if outer == "X" else "X"
    name = {"X": "max", "N": "min"}
    out = ["<h2>Assembly guide</h2>", "<h3>Reading a part</h3>", "<ul>"]
    out.append("<li><b>Strip ids.</b> <code>X3</code> is max strip 3, <code>N5</code> min strip 5 "
               "(a max strip runs between two neighbouring max lines of curvature, its quads glued "
               "along min lines; a min strip the other way round). A letter after the id, "
               "<code>X3a</code>, <code>X3b</code>, names the pieces of a strip cut in more than one.</li>")
    out.append("<li><b>Quad numbers.</b> Every quad carries <code>X3.7</code>: strip X3, quad 7 "
               "counted along the strip; the numbers run on across its pieces.</li>")
    if mode == "woven":
        out.append("<li><b>over / under.</b> Below the quad number, <code>over N5.2</code> or "
                   "<code>under N5.2</code>: at this quad the strip passes over (or under) quad 2 of "
                   "strip N5. Over and under alternate along every strip.</li>")
    else:
        out.append("<li><b>on.</b> Below the quad number, <code>on N5.2</code>: this quad is glued to "
                   "quad 2 of strip N5, whose label reads <code>on X3.7</code> back. The two glued "
                   "faces are the labelled ones: labels face labels.</li>")
    out.append("<li><b>back.</b> The first quad of every part says <code>back</code>: the labelled "
               "face is the hidden one. Parts lie on the sheet back up, so the visible side of the "
               "finished object faces down while cutting and stays clean.</li>")
    out.append("<li><b>to.</b> Along a free end, <code>to X3.16</code>: that end continues at quad "
               "X3.16 (a closed strip cut open, a strip split so that it does not overlap itself, "
               "or a strip that ends on another at a junction).</li>")
    out.append("<li><b>Ticks.</b> Short score marks at both ends of each glue line inside a part show "
               "where the edges of the crossing strips go: line the crossing strip up with them.</li>")
    out.append("<li><b>Seams.</b> A strip too long for the sheet is cut at a quad edge into pieces; "
               "both sides of the first seam carry one tick, of the second two, and so on: join equal "
               "counts.</li>")
    out.append("<li><b>Colours on the sheets.</b> Red is cut, blue is scored (lightly, not through), "
               "green is drawn or lightly scored text.</li>")
    out.append("</ul>")
    out.append("<h3>Steps</h3><ol>")
    out.append("<li>Cut every sheet; keep the parts of a strip together and check each id against "
               "the sheet list above.</li>")
    if mode == "woven":
        out.append("<li>Lay the max strips (X) side by side in order, X1, X2, ..., labelled face up.</li>")
        out.append("<li>Weave the min strips (N) through them, each quad over or under as its label "
                   "says; keep the ticks of the crossing strips aligned.</li>")
        out.append("<li>Join every <code>to</code> end to the quad it names; bend the woven net into "
                   "shape, the labelled faces inside.</li>")
    else:
        out.append(f"<li>Lay the inner layer, the {name[inner]} strips ({inner}), side by side in "
                   f"order, {inner}1, {inner}2, ..., labelled face up.</li>")
        out.append(f"<li>Glue the outer layer, the {name[outer]} strips ({outer}), labelled face down "
                   f"onto it: each quad on the quad its <code>on</code> label names, edges on the "
                   "ticks. The outer strips cross the inner ones.</li>")
        out.append("<li>Join every <code>to</code> end to the quad it names; let the glue set while "
                   f"the shell is held in shape. The {name[outer]} strips are the visible side.</li>")
    out.append("</ol>")
    if "assembly.svg" in files:
        data = read("assembly.svg")
        if data:
            out.append('<figure class="assembly">' + _inline_svg(data.decode("utf-8", "replace"), "assembly")
                       + "<figcaption>Where each strip goes on the model (<code>assembly.svg</code>)."
                       "</figcaption></figure>")
    return "\n".join(out)


def _file_list(files: Sequence[str]) -> str:
    if not files:
        return ""
    items = " ".join(f"<code>{_e(f)}</code>" for f in files)
    return f"<h2>Files of this job</h2>\n<p>{items}</p>"
