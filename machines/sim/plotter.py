"""A simulated HPGL plotter-cutter behind a pty: a finite input buffer, its handshake, and the
pen-up and pen-down moves it cut.

Units: plotter units as received (40 per mm), y up; speeds VS in cm/s as HPGL has them.
Bytes arrive at the baud rate into a `buffer_bytes` buffer; one that finds it full is lost
(`overflows`). With handshake "xonxoff" the plotter sends XOFF at the high-water mark and XON
below the low-water mark; with "rtscts" it drops and raises CTS. Whether the host obeys is the
host's setting (see pty_device). Commands run one at a time for their cutting time times
`time_scale`; `OS;` `OI;` `OA;` are answered when reached, unless the plotter is `mute`.
"""
from __future__ import annotations

import math
import random
import re
import threading
import time
from dataclasses import dataclass

from machines.sim.pty_device import XOFF, XON, SimDevice

_PARAM = re.compile(r"^\s*([-+]?(\d+\.?\d*|\.\d+)\s*([,\s]\s*[-+]?(\d+\.?\d*|\.\d+)\s*)*)?$")
UNITS_PER_MM = 40.0


@dataclass(frozen=True)
class Stroke:
    """One straight move: pen (knife) down or up, from start to end (plotter units)."""
    down: bool
    start: tuple[float, float]
    end: tuple[float, float]


class HpglMachine:
    """The interpreter: state, strokes, and answers to output requests. Also used by the USB
    fake for CAMM-GL."""

    SETTINGS = {"SP", "VS", "FS", "IP", "SC", "DF", "LT", "CT", "TB", "SI", "DT", "VA"}

    def __init__(self, *, model: str = "CE6000-60", travel_mm_s: float = 200.0):
        self.model, self.travel_mm_s = model, travel_mm_s
        self.down, self.absolute, self.at = False, True, (0.0, 0.0)
        self.speed_cm_s = 20.0
        self.strokes: list[Stroke] = []
        self.labels: list[str] = []
        self.errors: list[str] = []
        self.commands: list[bytes] = []

    def execute(self, cmd: bytes) -> tuple[float, bytes | None]:
        """Run one command; returns (its cutting time in s, the answer to send or None)."""
        self.commands.append(cmd)
        text = cmd.decode("latin-1")
        name, body = text[:2].upper(), text[2:]
        if name == "LB":
            self.labels.append(body.split("\x03")[0])
            return 0.01, None
        body = body.rstrip(";")
        if not _PARAM.match(body):
            self.errors.append(f"bad parameters in {text!r}")
            return 0.0, None
        vals = [float(v) for v in re.split(r"[,\s]+", body.strip()) if v]
        if name == "IN":
            self.down, self.absolute, self.speed_cm_s = False, True, 20.0
            return 0.05, None
        if name in ("PU", "PD", "PA", "PR"):
            return self._move(name, vals), None
        if name == "VS" and vals:
            self.speed_cm_s = vals[0]
            return 0.0, None
        if name in self.SETTINGS:
            return 0.0, None
        if name == "OS":
            return 0.0, b"24\r"                   # initialised + ready for data
        if name == "OI":
            return 0.0, self.model.encode() + b"\r"
        if name == "OA":
            return 0.0, f"{self.at[0]:g},{self.at[1]:g},{int(self.down)}\r".encode()
        self.errors.append(f"unknown command {text!r}")
        return 0.0, None

    def _move(self, name: str, vals: list[float]) -> float:
        if len(vals) % 2:
            self.errors.append(f"odd coordinate count in {name}{vals}")
            return 0.0
        if name in ("PU", "PD"):
            self.down = name == "PD"
        else:
            self.absolute = name == "PA"
        seconds = 0.0
        for x, y in zip(vals[0::2], vals[1::2]):
            end = (x, y) if self.absolute else (self.at[0] + x, self.at[1] + y)
            self.strokes.append(Stroke(self.down, self.at, end))
            mm = math.dist(self.at, end) / UNITS_PER_MM
            seconds += mm / (self.speed_cm_s * 10.0 if self.down else self.travel_mm_s)
            self.at = end
        return seconds


def take_command(buf: bytearray) -> bytes | None:
    """Cut the first complete command off the buffer (`;`, or ETX for LB), else None."""
    while buf[:1].isspace():
        del buf[:1]
    if not buf:
        return None
    if bytes(buf[:2]).upper() == b"LB":
        end = buf.find(b"\x03")
        if end < 0:
            return None
        end += 2 if buf[end + 1:end + 2] == b";" else 1
    else:
        end = buf.find(b";") + 1
        if end <= 0:
            return None
    cmd = bytes(buf[:end])
    del buf[:end]
    return cmd


@dataclass
class PlotterFaults:
    stall_after: int | None = None         # stop taking commands after this many (stuck)
    disconnect_after: int | None = None    # the cable goes after this many commands
    garbage: bool = False                  # line noise around every answer
    seed: int = 0


class PlotterSim(SimDevice):
    """An HPGL cutter behind a pty. Read `machine.strokes`, `overflows`, `xoffs`, `cts_drops`."""

    def __init__(self, *, baudrate: int = 9600, handshake: str = "xonxoff",
                 buffer_bytes: int = 1024, time_scale: float = 1.0, mute: bool = False,
                 travel_mm_s: float = 200.0, faults: PlotterFaults | None = None):
        super().__init__(baudrate=baudrate)
        self.handshake, self.buffer_bytes, self.time_scale = handshake, buffer_bytes, time_scale
        self.high, self.low = buffer_bytes - max(64, buffer_bytes // 8), buffer_bytes // 2
        self.mute, self.faults = mute, faults or PlotterFaults()
        self.machine = HpglMachine(travel_mm_s=travel_mm_s)
        self._rng = random.Random(self.faults.seed)
        self._buf = bytearray()
        self._cond = threading.Condition()
        self._told_stop = False
        self._busy = False
        self.overflows = self.xoffs = self.cts_drops = 0

    def on_start(self) -> None:
        self.spawn(self._process_loop, "plotter")

    def on_byte(self, byte: int) -> None:
        with self._cond:
            if len(self._buf) >= self.buffer_bytes:
                self.overflows += 1
                return
            self._buf.append(byte)
            if len(self._buf) >= self.high and not self._told_stop:
                self._signal(stop=True)
            self._cond.notify_all()

    def _signal(self, *, stop: bool) -> None:
        """XOFF/XON or CTS low/high, as the plotter's handshake setting says."""
        if self.handshake == "none":
            return
        self._told_stop = stop
        if self.handshake == "xonxoff":
            self.send_now(bytes([XOFF if stop else XON]))
            self.xoffs += stop
        else:
            self.cts_drops += stop
        if self.host_flow() == self.handshake:    # the host obeys; else it keeps sending
            self.hold_rx(stop)

    def wait_idle(self, timeout: float, received: int = 0) -> bool:
        """Wait until `received` bytes came over the wire and every complete command among
        them has run (for hosts that get no answers). False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while time.monotonic() < deadline:
                if (self.received >= received and not self._busy
                        and take_command(bytearray(self._buf)) is None):
                    return True
                self._cond.wait(0.02)
            return False

    def _process_loop(self) -> None:
        done = 0
        while self.running:
            with self._cond:
                cmd = None
                stalled = self.faults.stall_after is not None and done >= self.faults.stall_after
                if not stalled:
                    cmd = take_command(self._buf)
                if cmd is None:
                    self._cond.wait(0.02)
                    continue
                self._busy = True
                if self._told_stop and len(self._buf) <= self.low:
                    self._signal(stop=False)
            seconds, answer = self.machine.execute(cmd)
            time.sleep(seconds * self.time_scale)
            if answer is not None and not self.mute:
                if self.faults.garbage:
                    answer = bytes(self._rng.randint(0x80, 0xFF) for _ in range(3)) + answer
                self.send(answer)
            done += 1
            with self._cond:
                self._busy = False
                self._cond.notify_all()
            if self.faults.disconnect_after is not None and done >= self.faults.disconnect_after:
                self.pull_cable()
                return
