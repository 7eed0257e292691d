"""HPGL (and CAMM-GL) to a plotter-cutter: commands, chunks, pacing, confirmation, clean stop.

Units: plotter units as the file has them (HPGL 40 per mm, y up); a "line" of an HPGL job is
one command (`;`-terminated, `LB` text ends at ETX), numbered from 1.

A job that stops short is the classic complaint about cutter software: bytes written faster
than the cutter's buffer empties are lost when nothing holds the host back, and a port closed
before the cutter read everything drops the tail. So writes are whole commands in chunks of at
most the profile's chunk_bytes; with XON/XOFF or RTS/CTS the driver holds them back; if the
plotter answers output requests (`OS;`, probed once), an `OS;` follows every chunk and at most
`WINDOW` chunks are unanswered, which bounds what sits in its buffer even without flow control,
confirms every command it took, and tells when the last one ran. A silent plotter without flow
control is paced by an estimate of its cutting time.
"""
from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass
from typing import Callable

from machines.errors import Aborted, DeviceTimeout, MachineError, Resume
from machines.profiles import MachineProfile
from machines.transport import LineSplitter, StopSwitch, Timeouts, Transport, command_chunks

WINDOW = 2                   # chunks that may await their OS; answer
QUERY = b"OS;"
SAFETY = 1.25                # a silent plotter gets 25 % more time than estimated
MOVES = {"PU", "PD", "PA", "PR"}
OUTPUTS = {"OS", "OI", "OA", "OE", "OH", "OC", "OF", "OW", "OP", "OO"}
_NUM = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)")


def split_hpgl(data: bytes) -> list[bytes]:
    """Commands with their terminator; whitespace between commands is dropped."""
    out, i = [], 0
    while i < len(data):
        while i < len(data) and data[i:i + 1].isspace():
            i += 1
        if i >= len(data):
            break
        if data[i:i + 2].upper() == b"LB":
            end = data.find(b"\x03", i)
            end = len(data) if end < 0 else end + 1
            if data[end:end + 1] == b";":
                end += 1
        else:
            end = data.find(b";", i)
            end = len(data) if end < 0 else end + 1
        out.append(data[i:end].strip(b"\r\n"))
        i = end
    return out


def mnemonic(cmd: bytes) -> str:
    return cmd[:2].decode("latin-1").upper()


def numbers(cmd: bytes) -> list[float]:
    return [float(v) for v in _NUM.findall(cmd[2:])]


@dataclass
class PenState:
    """Pen up or down, absolute or relative, and where the pen is (plotter units)."""
    down: bool = False
    absolute: bool = True
    at: tuple[float, float] = (0.0, 0.0)

    def apply(self, cmd: bytes) -> list[tuple[bool, tuple, tuple]]:
        """Update for one command; returns its strokes (pen_down, start, end)."""
        name, vals = mnemonic(cmd), numbers(cmd)
        if name == "IN":
            self.down, self.absolute = False, True
            return []
        if name not in MOVES:
            return []
        if name in ("PU", "PD"):
            self.down = name == "PD"
        elif name in ("PA", "PR"):
            self.absolute = name == "PA"
        strokes = []
        for x, y in zip(vals[0::2], vals[1::2]):
            end = (x, y) if self.absolute else (self.at[0] + x, self.at[1] + y)
            strokes.append((self.down, self.at, end))
            self.at = end
        return strokes


def resume_preamble(commands: list[bytes], index: int) -> list[bytes]:
    """Commands that restore settings, pen position and pen state before commands[index]."""
    state, setup = PenState(), []
    for cmd in commands[:index]:
        state.apply(cmd)
        if mnemonic(cmd) not in MOVES | OUTPUTS | {"LB"}:
            setup.append(cmd)
    x, y = state.at
    out = setup + [b"PU;", f"PA{x:g},{y:g};".encode()]
    if not state.absolute:
        out.append(b"PR;")
    if state.down:
        out.append(b"PD;")
    return out


def estimate_seconds(commands: list[bytes], profile: MachineProfile) -> list[float]:
    """Cutting time of each command (s): pen-down moves at VS (cm/s) or the profile's cut
    speed, pen-up moves at the travel speed, 5 ms per command."""
    state, per_mm = PenState(), profile.units_per_mm
    down_speed, up_speed = profile.cut.speed_mm_s, profile.travel_speed_mm_s
    out = []
    for cmd in commands:
        if mnemonic(cmd) == "VS" and numbers(cmd):
            down_speed = numbers(cmd)[0] * 10.0
        t = 0.005
        for down, a, b in state.apply(cmd):
            t += math.dist(a, b) / per_mm / (down_speed if down else up_speed)
        out.append(t)
    return out


@dataclass
class HpglResult:
    written: int = 0             # job commands written (the preamble not counted)
    confirmed: int = 0           # job commands the plotter answered for (0 if it never answers)
    answers: bool = False
    seconds: float = 0.0


class HpglStreamer:
    """Streams commands[start:] (after `preamble`) to a serial plotter-cutter.

    Faults raise with `resume` set: the first command not confirmed (or, for a plotter that
    never answers, not written: then up to one chunk in its buffer may be lost with it)."""

    def __init__(self, transport: Transport, commands: list[bytes], profile: MachineProfile, *,
                 start: int = 0, preamble: list[bytes] = (), timeouts: Timeouts = Timeouts(),
                 on_progress: Callable[[int, int, object], None] = lambda *a: None,
                 on_interrupt: Callable[[], bool] = lambda: False, stop: StopSwitch | None = None,
                 sheet: str | None = None, log: Callable[[str], None] = lambda msg: None,
                 confirm: bool | None = None):
        self.t, self.profile, self.timeouts = transport, profile, timeouts
        self.start, self.sheet, self.log, self.stop = start, sheet, log, stop
        self.on_progress, self.on_interrupt = on_progress, on_interrupt
        self.items = [(0, c) for c in preamble] + [(start + i + 1, c)
                                                  for i, c in enumerate(commands[start:])]
        self.est = [0.0] * len(preamble) + estimate_seconds(commands, profile)[start:]
        self.total = len(commands) - start
        self.confirm = confirm
        self.result = HpglResult()
        self._split = LineSplitter()
        self._pending: list[int] = []      # last command number of each unanswered chunk
        self._done = start                 # last job command known taken (written, if silent)
        self._written = start

    def chunks(self) -> list[tuple[int, int]]:
        """(first, end) item ranges of whole commands, each at most chunk_bytes long."""
        return command_chunks([cmd for _, cmd in self.items], self.profile.transport.chunk_bytes)

    def run(self) -> HpglResult:
        t0 = time.monotonic()
        try:
            if self.confirm is None:
                self.confirm = self._probe()
            self.result.answers = self.confirm
            flow = getattr(self.profile.transport, "flow_control", "none")
            busy_until: list[float] = []
            for first, end in self.chunks():
                if self.stop is not None and self.stop.requested:
                    self._interrupted()
                if self.confirm:
                    self._await_answers(WINDOW - 1)
                elif flow == "none" and len(busy_until) >= WINDOW:
                    time.sleep(max(0.0, busy_until[-WINDOW] - time.monotonic()))
                self._write_chunk(first, end)
                if not self.confirm:
                    busy = SAFETY * sum(self.est[first:end])
                    base = max(busy_until[-1] if busy_until else 0.0, time.monotonic())
                    busy_until.append(base + busy)
                time.sleep(self.profile.transport.chunk_pause_s)
            if self.confirm:
                self._await_answers(0)
            else:
                self.t.drain(self.timeouts.write_s)
        except KeyboardInterrupt:
            raise Aborted("interrupted in the middle of a write: the plotter may hold part of a "
                          "command; pause or reset it on its panel",
                          resume=Resume(self._done + 1, None, self.sheet)) from None
        except MachineError as exc:
            if exc.resume is None:
                exc.resume = Resume(self._done + 1, None, self.sheet)
            raise
        self.result.seconds = time.monotonic() - t0
        return self.result

    def _write_chunk(self, first: int, end: int) -> None:
        self.t.write(b"".join(cmd for _, cmd in self.items[first:end]), self.timeouts.write_s)
        last = max(self._written, self.items[end - 1][0])
        self._written = last
        self.result.written = last - self.start
        if self.confirm:
            self.t.write(QUERY, self.timeouts.write_s)
            self._pending.append(last)
        else:
            self._done = last
            self.on_progress(last - self.start, self.total, None)

    def _probe(self) -> bool:
        """Does the plotter answer output requests? (a bidirectional cable and firmware)"""
        self.t.write(QUERY, self.timeouts.write_s)
        deadline = time.monotonic() + self.timeouts.probe_s
        while time.monotonic() < deadline:
            if self._answers(0.05):
                self.log("the plotter answers OS; so every chunk is confirmed")
                return True
        self.log("the plotter does not answer OS; relying on flow control and pacing")
        return False

    def _answers(self, timeout: float) -> int:
        """Answers (digits, then CR) that arrived; other bytes (line noise) are ignored."""
        data = self.t.read(timeout)
        lines = self._split.feed(data.replace(b"\r", b"\n"))
        return sum(1 for raw in lines if any(48 <= b <= 57 for b in raw))

    def _await_answers(self, keep: int) -> None:
        """Wait until at most `keep` chunks are unanswered."""
        last = time.monotonic()
        while len(self._pending) > keep:
            got = self._answers(0.05)
            if got:
                last = time.monotonic()
            for _ in range(min(got, len(self._pending))):
                self._done = max(self._done, self._pending.pop(0))
                self.result.confirmed = self._done - self.start
                self.on_progress(self.result.confirmed, self.total, None)
            if time.monotonic() - last > self.timeouts.move_s:
                raise DeviceTimeout(f"{self.t.name}: the plotter stopped answering OS; for "
                                    f"{self.timeouts.move_s:g} s")

    def _interrupted(self) -> None:
        """A stop request at a chunk boundary: go on, or lift the knife and wait for the
        plotter to finish what it has."""
        if self.on_interrupt():
            self.stop.requested = False
            return
        self.t.write(b"PU;", self.timeouts.write_s)
        if self.confirm:
            self.t.write(QUERY, self.timeouts.write_s)
            self._pending.append(self._written)
            self._await_answers(0)
        raise Aborted("stopped by the user after a whole command; the knife is up",
                      resume=Resume(self._done + 1, None, self.sheet))
