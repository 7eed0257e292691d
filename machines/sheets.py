"""SVG and DXF files of a sheet (the nominal, uncorrected geometry), and atomic file helpers.

Units: mm. The toolpath is in the sheet frame (origin bottom-left, y up). DXF keeps that frame
($INSUNITS = 4, mm). SVG's y axis points down, so y_svg = height - y; the document is
width x height mm with a viewBox in mm.

Layers: CUT (red), SCORE (blue), LABEL (green), in both formats; label text is already
single-stroke polylines. SVG layers are Inkscape layers (<g inkscape:groupmode="layer">).
"""
from __future__ import annotations

import os
import pathlib
import tempfile
from contextlib import contextmanager
from typing import IO, Iterator, TextIO

import numpy as np

from pipeline.toolpath import LAYERS, Toolpath

SVG_COLOURS = {"cut": "#ff0000", "score": "#0000ff", "label": "#00a000"}
DXF_LAYERS = {"cut": ("CUT", 1), "score": ("SCORE", 5), "label": ("LABEL", 3)}   # ACI colours
SVG_STROKE_MM = 0.1


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs) -> Iterator[IO]:
    """Open a temporary file next to `path` and rename it onto `path` when the block succeeds;
    on an error the temporary file is removed and `path` is left as it was."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _num(v: float) -> str:
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def write_svg(out: TextIO, toolpath: Toolpath) -> None:
    """Write the sheet as SVG: one layer per toolpath layer, paths in cut order."""
    w, h = toolpath.width, toolpath.height
    out.write('<?xml version="1.0" encoding="UTF-8"?>\n')
    out.write('<svg xmlns="http://www.w3.org/2000/svg" '
              'xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape" '
              f'width="{_num(w)}mm" height="{_num(h)}mm" viewBox="0 0 {_num(w)} {_num(h)}">\n')
    out.write(f"  <title>sheet {toolpath.sheet_index + 1}</title>\n")
    for layer in LAYERS:
        out.write(f'  <g id="{layer}" inkscape:groupmode="layer" inkscape:label="{layer.upper()}" '
                  f'fill="none" stroke="{SVG_COLOURS[layer]}" stroke-width="{SVG_STROKE_MM}" '
                  'stroke-linecap="round" stroke-linejoin="round">\n')
        for p in toolpath.paths:
            if p.layer != layer:
                continue
            pts = p.points
            coords = " L".join(f"{_num(x)},{_num(h - y)}" for x, y in pts)
            d = f"M{coords}" + (" Z" if p.closed else "")
            attrs = f' data-part="{p.part_id}"' if p.part_id else ""
            out.write(f'    <path d="{d}"{attrs}/>\n')
        out.write("  </g>\n")
    out.write("</svg>\n")


def dxf_document(toolpath: Toolpath):
    """The sheet as an ezdxf document (R2010, mm, layers CUT, SCORE, LABEL)."""
    import ezdxf
    from ezdxf import units

    doc = ezdxf.new("R2010", setup=False)
    doc.units = units.MM
    doc.header["$MEASUREMENT"] = 1
    doc.header["$EXTMIN"] = (0, 0, 0)
    doc.header["$EXTMAX"] = (toolpath.width, toolpath.height, 0)
    for name, colour in DXF_LAYERS.values():
        doc.layers.add(name, color=colour)
    msp = doc.modelspace()
    for p in toolpath.paths:
        name = DXF_LAYERS[p.layer][0]
        msp.add_lwpolyline([(float(x), float(y)) for x, y in p.points], format="xy",
                           close=p.closed, dxfattribs={"layer": name})
    return doc


def write_dxf(out: TextIO, toolpath: Toolpath) -> None:
    """Write the sheet as DXF to a text stream."""
    dxf_document(toolpath).write(out)


def read_dxf_paths(path: str | os.PathLike) -> list[tuple[str, np.ndarray, bool]]:
    """(layer, (n, 2) points mm, closed) of every LWPOLYLINE of a DXF file, in file order."""
    import ezdxf
    doc = ezdxf.readfile(path)
    out = []
    for e in doc.modelspace().query("LWPOLYLINE"):
        pts = np.array([(x, y) for x, y in e.get_points("xy")], dtype=float)
        out.append((e.dxf.layer, pts, bool(e.closed)))
    return out
