"""Small realistic cut jobs, parsed here on their own (sharing no code with machines/) so the
simulators' recorded tool paths can be checked against them.

Units: G-code mm (G21 G90); HPGL 40 units/mm; GPGL 20 units/mm with "y,x" pairs.
"""
from __future__ import annotations

import json
import math
import os
import re
import threading
import time
from pathlib import Path

import pytest

from machines.profiles import load_profile
from machines.transport import Timeouts

FAST = Timeouts(banner_s=0.05, reply_s=2.0, write_s=2.0, hold_s=5.0, probe_s=0.3, move_s=5.0)


@pytest.fixture(autouse=True)
def no_leaks():
    """Every simulator thread and pty (or socket) a test opened is closed when it ends."""
    threads, fds = threading.active_count(), len(os.listdir("/proc/self/fd"))
    yield
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and (threading.active_count() > threads
                                           or len(os.listdir("/proc/self/fd")) > fds):
        time.sleep(0.02)
    assert threading.active_count() <= threads, [t.name for t in threading.enumerate()]
    assert len(os.listdir("/proc/self/fd")) <= fds


def profile(name: str, **transport):
    """A stock profile with transport fields changed (a faster baud rate for quick tests)."""
    p = load_profile(name)
    return p.model_copy(update={"transport": p.transport.model_copy(update=transport)})


# ---------------------------------------------------------------------------- G-code

def _contour(cx: float, cy: float, r: float, n: int, phase: float = 0.0) -> list[tuple]:
    angles = [phase + 2 * math.pi * k / n for k in range(n + 1)]
    return [(cx + r * math.cos(a), cy + r * math.sin(a)) for a in angles]


def gcode_job(parts: int = 3, points: int = 24, *, bad_line: str | None = None,
              arc: bool = True) -> str:
    """A laser sheet: comments, G21 G90, per part a rapid, M4 S.. then G1 moves at F, M5; a
    score pass at low power; one G2 arc; a rapid home and M2. `bad_line` goes mid-job."""
    out = ["; principal strips - sheet 1 (test job)", "G21 G90 G17", "G0 X0 Y0", ""]
    for p in range(parts):
        pts = _contour(40 + 35 * p, 40 + 5 * p, 12 + 3 * p, points, phase=0.3 * p)
        out.append(f"(part {p + 1})")
        out.append(f"G0 X{pts[0][0]:.3f} Y{pts[0][1]:.3f}")
        out.append("M4 S800")
        for i, (x, y) in enumerate(pts[1:]):
            out.append(f"G1 X{x:.3f} Y{y:.3f}" + (" F480" if i == 0 else ""))
            if bad_line and p == parts // 2 and i == points // 2:
                out.append(bad_line)
        out.append("M5")
    out += ["G0 X20 Y120", "M4 S150", "G1 X60 Y120 F1500 ; score line", "G1 X60 Y130"]
    if arc:
        out.append("G2 X80 Y130 I10 J0")
    out += ["M5", "G0 X0 Y0", "M2", ""]
    return "\n".join(out)


def long_gcode_job(lines: int, step: float = 0.1, feed: float = 6000.0) -> str:
    """Many short segments (the case where streaming speed matters)."""
    out, x, y = ["G21 G90", "G0 X1 Y1", "M4 S600", f"G1 F{feed:g}"], 1.0, 1.0
    for i in range(lines):
        a = i * 0.05
        x, y = x + step * math.cos(a), y + step * math.sin(a)
        out.append(f"G1 X{x:.3f} Y{y:.3f} S600")
    return "\n".join(out + ["M5", ""])


def gcode_path(text: str) -> list[tuple]:
    """(kind, start, end, power) per move, work coordinates in mm; power is S while a laser
    (M3/M4) fires on G1/G2/G3. Independent of machines/grbl.py."""
    pos, mode, units, rel, spindle, s = [0.0, 0.0, 0.0], "G0", 1.0, False, False, 0.0
    moves = []
    for raw in text.splitlines():
        line = re.sub(r"\(.*?\)", "", raw.split(";")[0]).upper()
        words = re.findall(r"([A-Z])([-+]?[\d.]+)", line.replace(" ", ""))
        axes = {}
        for letter, value in words:
            v = float(value)
            if letter == "G" and v in (0, 1, 2, 3):
                mode = f"G{int(v)}"
            elif letter == "G" and v in (20, 21):
                units = 25.4 if v == 20 else 1.0
            elif letter == "G" and v in (90, 91):
                rel = v == 91
            elif letter == "M" and v in (3, 4, 5):
                spindle = v != 5
            elif letter == "M" and v in (2, 30):
                spindle, mode = False, "G1"
            elif letter == "S":
                s = v
            elif letter in "XYZ":
                axes["XYZ".index(letter)] = v * units
        if axes:
            end = list(pos)
            for k, v in axes.items():
                end[k] = pos[k] + v if rel else v
            if end != pos:
                fire = spindle and mode != "G0"
                moves.append((mode, tuple(pos), tuple(end), s if fire else 0.0))
                pos = end
    return moves


def sim_path(moves) -> list[tuple]:
    return [(m.kind, m.start, m.end, m.power) for m in moves]


def same_path(a: list[tuple], b: list[tuple], tol: float = 1e-6) -> bool:
    if len(a) != len(b):
        return False
    for (ka, sa, ea, pa), (kb, sb, eb, pb) in zip(a, b):
        if ka != kb or pa != pb or math.dist(sa, sb) > tol or math.dist(ea, eb) > tol:
            return False
    return True


def uncovered(job: list[tuple], done: list[tuple], tol: float = 2e-3) -> list[tuple]:
    """Cutting moves of `job` (power > 0) not fully covered by cutting moves in `done`: five
    sample points of each must lie on a done move of the same power."""
    cuts = [(s, e, p) for _, s, e, p in done if p > 0]

    def on(pt, s, e):
        ab = [b - a for a, b in zip(s, e)]
        l2 = sum(c * c for c in ab)
        t = sum((p - a) * c for p, a, c in zip(pt, s, ab)) / l2 if l2 else 0.0
        t = max(0.0, min(1.0, t))
        return math.dist(pt, [a + t * c for a, c in zip(s, ab)]) <= tol

    missing = []
    for kind, s, e, p in job:
        if p <= 0:
            continue
        samples = [[a + t * (b - a) for a, b in zip(s, e)] for t in (0, 0.25, 0.5, 0.75, 1)]
        if kind in ("G2", "G3"):
            samples = [s, e]      # arcs are compared by their ends
        if not all(any(on(pt, cs, ce) and cp == p for cs, ce, cp in cuts) for pt in samples):
            missing.append((kind, s, e, p))
    return missing


# ------------------------------------------------------------------------------ HPGL

def hpgl_job(parts: int = 4, points: int = 16, *, one_line: bool = False) -> str:
    """IN; SP1; VS; FS; per part PU to its start and one PD with all its points; a label; SP0."""
    cmds = ["IN;", "SP1;", "VS20;", "FS120;"]
    for p in range(parts):
        ring = _contour(30 + 40 * p, 40, 10 + 2 * p, points)
        pts = [(round(x * 40), round(y * 40)) for x, y in ring]
        cmds.append(f"PU{pts[0][0]},{pts[0][1]};")
        cmds.append("PD" + ",".join(f"{x},{y}" for x, y in pts[1:]) + ";")
    cmds += ["PU400,4000;", "LBstrip 1\x03", "PU0,0;", "SP0;"]
    return "".join(cmds) if one_line else "\n".join(cmds) + "\n"


def hpgl_path(text: str) -> list[tuple]:
    """(down, start, end) per straight move, plotter units. Independent of hpgl_stream."""
    down, rel, at, out = False, False, (0.0, 0.0), []
    for cmd in re.split(r";|\x03", text):
        cmd = cmd.strip()
        name, args = cmd[:2].upper(), cmd[2:]
        if name == "LB" or not name:
            continue
        vals = [float(v) for v in re.findall(r"[-+]?[\d.]+", args)]
        if name == "IN":
            down, rel = False, False
        if name in ("PU", "PD"):
            down = name == "PD"
        if name in ("PA", "PR"):
            rel = name == "PR"
        if name in ("PU", "PD", "PA", "PR"):
            for x, y in zip(vals[0::2], vals[1::2]):
                end = (at[0] + x, at[1] + y) if rel else (x, y)
                out.append((down, at, end))
                at = end
    return out


def strokes(recorded) -> list[tuple]:
    return [(s.down, tuple(s.start), tuple(s.end)) for s in recorded]


def uncovered_strokes(job: list[tuple], done: list[tuple]) -> list[tuple]:
    """Knife-down moves of `job` missing from the knife-down moves in `done`."""
    cut = {(s, e) for d, s, e in done if d}
    return [(d, s, e) for d, s, e in job if d and (s, e) not in cut]


# ------------------------------------------------------------------------------ GPGL

def gpgl_job(parts: int = 5, points: int = 20, *, long_draw: int = 0) -> bytes:
    """ESC EOT, settings, per part M to its start and one D with its points (y,x pairs)."""
    cmds = [b"\x1b\x04", b"FN0\x03", b"TB71\x03", b"FX10,0\x03", b"!5,0\x03", b"FC18\x03"]
    for p in range(parts):
        pts = [(round(x * 20), round(y * 20)) for x, y in _contour(25 + 45 * p, 60, 12 + p, points)]
        cmds.append(f"M{pts[0][1]},{pts[0][0]}\x03".encode())
        cmds.append(("D" + ",".join(f"{y},{x}" for x, y in pts[1:]) + "\x03").encode())
    if long_draw:
        pts = [(1000 + (k % 2) * 500, 2000 + 3 * k) for k in range(long_draw)]
        cmds.append(f"M{pts[0][1]},{pts[0][0]}\x03".encode())
        cmds.append(("D" + ",".join(f"{y},{x}" for x, y in pts[1:]) + "\x03").encode())
    cmds.append(b"M0,0\x03")
    return b"".join(cmds)


def gpgl_path(data: bytes) -> list[tuple]:
    """(down, start, end) per move as (x, y) device units. Independent of usb_cutter."""
    at, out = (0.0, 0.0), []
    for cmd in re.split(rb"\x03|\x1b.", data):
        cmd = cmd.strip()
        if cmd == b"H":
            out.append((False, at, (0.0, 0.0)))
            at = (0.0, 0.0)
        if cmd[:1] in (b"M", b"D"):
            vals = [float(v) for v in cmd[1:].split(b",")]
            for y, x in zip(vals[0::2], vals[1::2]):
                out.append((cmd[:1] == b"D", at, (x, y)))
                at = (x, y)
    return out


# ------------------------------------------------------------------------- job folder

def write_job(root: Path, machine: str | None, sheets: list[tuple[str, str | bytes]]) -> Path:
    """<root>/report.json ({"machine": ...}) and <root>/sheets/sheet_NN.<ext>."""
    (root / "sheets").mkdir(parents=True, exist_ok=True)
    report = {"surface": {"name": "test"}, **({"machine": machine} if machine else {})}
    (root / "report.json").write_text(json.dumps(report))
    for k, (ext, content) in enumerate(sheets, start=1):
        path = root / "sheets" / f"sheet_{k:02d}.{ext}"
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
    return root
