"""Streaming to the simulated GRBL over a pty at 115200 baud: character counting against
send-and-wait, in the same run, on a job of short segments (where streaming speed matters).

The simulator paces the wire at 10 bits per byte, keeps GRBL's 128-byte RX buffer, spends
2 ms planning each motion line and adds `latency_s` each way for the USB-serial bridge.
"""
from __future__ import annotations

import math
import statistics

from bench.common import row
from machines.grbl import GrblLink, GrblStreamer, prepare_gcode
from machines.profiles import load_profile
from machines.serial_link import SerialTransport
from machines.sim.grbl import GrblSim
from machines.transport import Timeouts

LINES = 400
REPEAT = 3


def _job() -> str:
    out, x, y = ["G21 G90", "G0 X1 Y1", "M4 S600", "G1 F6000"], 1.0, 1.0
    for i in range(LINES):
        x, y = x + 0.1 * math.cos(i * 0.05), y + 0.1 * math.sin(i * 0.05)
        out.append(f"G1 X{x:.3f} Y{y:.3f} S600")
    return "\n".join(out + ["M5", ""])


def _seconds(lines, *, counting: bool, latency_s: float) -> float:
    """Seconds from the first line sent to the last ok, on a fresh simulator."""
    profile = load_profile("grbl_laser")
    with GrblSim(baudrate=profile.transport.baudrate, latency_s=latency_s, line_delay_s=0.002,
                 time_scale=1.0) as sim:
        with SerialTransport(sim.path, profile.transport) as transport:
            link = GrblLink(transport, timeouts=Timeouts(banner_s=0.2))
            link.connect()
            result = GrblStreamer(link, lines, counting=counting).run()
            assert sim.overflows == 0 and len(result.acked) == len(lines)
            return result.seconds


def run() -> list[dict]:
    lines = prepare_gcode(_job())
    rows = []
    for latency in (0.001, 0.0):
        ours = statistics.median(_seconds(lines, counting=True, latency_s=latency)
                                 for _ in range(REPEAT))
        base = statistics.median(_seconds(lines, counting=False, latency_s=latency)
                                 for _ in range(REPEAT))
        rows.append(row("stream", f"grbl-sim 115200 baud, latency {latency * 1000:g} ms", ours,
                        "send-and-wait", base, lines=len(lines),
                        lines_per_s=len(lines) / ours, baseline_lines_per_s=len(lines) / base))
    return rows
