"""The cut files of a sheet: sheets/sheet_NN.svg, .dxf and the machine's .hpgl, .gpgl or .gcode.

Units: mm in the sheet frame (origin bottom-left, y up) until each writer maps to its device
frame. Every file is written atomically (temporary file, then rename).
"""
from __future__ import annotations

import io
import pathlib
from typing import Sequence

from pipeline.toolpath import Sheet, Toolpath, sheet_toolpath

from .font import label_strokes
from .gcode import write_gcode
from .gpgl import write_gpgl
from .hpgl import write_hpgl
from .profiles import MachineProfile
from .sheets import atomic_open, write_dxf, write_svg

EXTENSIONS = {"hpgl": ".hpgl", "camm_gl": ".hpgl", "gpgl": ".gpgl", "gcode": ".gcode"}


def toolpath_of(sheet: Sheet, profile: MachineProfile | None = None, *,
                time_limit_s: float | None = None) -> Toolpath:
    """The ordered toolpath of a sheet, labels drawn with the single-stroke font; travel
    starts at the machine's origin corner when a profile is given, else at the sheet's (0, 0).
    time_limit_s: cap on the order's improvement (None: in proportion to the path count,
    `pipeline.toolpath.time_limit_for`)."""
    start = (0.0, 0.0)
    if profile is not None:
        corner = {"bottom_left": (0.0, 0.0), "top_left": (0.0, sheet.height),
                  "bottom_right": (sheet.width, 0.0), "top_right": (sheet.width, sheet.height)}
        start = corner[profile.bed.origin]
    return sheet_toolpath(sheet, text_strokes=label_strokes, start=start, time_limit_s=time_limit_s)


def sheet_stem(index: int) -> str:
    """File stem of the sheet numbered `index` (1-based): sheet_01, sheet_02, ..."""
    return f"sheet_{index:02d}"


def write_sheet_files(sheet_toolpath: Toolpath, profile: MachineProfile,
                      out_dir: str | pathlib.Path, index: int) -> list[pathlib.Path]:
    """Write out_dir/sheets/sheet_NN.{svg,dxf,<machine ext>} for the 1-based sheet `index`.

    The machine file is checked against the bed before anything is written; returns the paths
    written, machine file last."""
    folder = pathlib.Path(out_dir) / "sheets"
    stem = sheet_stem(index)
    ext = EXTENSIONS[profile.dialect]
    machine_path = folder / f"{stem}{ext}"
    # render the machine file first: a path outside the bed raises before any file exists
    if profile.dialect == "gpgl":
        buf_b = io.BytesIO()
        write_gpgl(buf_b, sheet_toolpath, profile)
        machine_data: bytes | str = buf_b.getvalue()
    else:
        buf = io.StringIO()
        (write_gcode if profile.dialect == "gcode" else write_hpgl)(buf, sheet_toolpath, profile)
        machine_data = buf.getvalue()
    written = []
    svg_path = folder / f"{stem}.svg"
    with atomic_open(svg_path, "w", encoding="utf-8", newline="\n") as fh:
        write_svg(fh, sheet_toolpath)
    written.append(svg_path)
    dxf_path = folder / f"{stem}.dxf"
    with atomic_open(dxf_path, "w", encoding="utf-8", newline="\n") as fh:
        write_dxf(fh, sheet_toolpath)
    written.append(dxf_path)
    if isinstance(machine_data, bytes):
        with atomic_open(machine_path, "wb") as fh:
            fh.write(machine_data)
    else:
        with atomic_open(machine_path, "w", encoding="ascii", newline="\n") as fh:
            fh.write(machine_data)
    written.append(machine_path)
    return written


def write_job_files(sheets: Sequence[Sheet], profile: MachineProfile,
                    out_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """Toolpaths and files of every sheet of a job; returns every path written."""
    paths: list[pathlib.Path] = []
    for sheet in sheets:
        paths += write_sheet_files(toolpath_of(sheet, profile), profile, out_dir, sheet.index + 1)
    return paths
