"""GPGL (Silhouette) and CAMM-GL (Roland) cutters over USB: chunks of at most 1 KiB cut at
command boundaries, each sent only once the cutter reports it is ready.

Units: device units as the file has them: GPGL 20 per mm, "M y,x" / "D y,x" (y first), each
command ended by ETX; CAMM-GL is HPGL (40 per mm, `;`). A "line" of such a job is a command,
numbered from 1.

Readiness: GPGL answers ESC ENQ with "0" ready, "1" moving, "2" no media (then ETX). CAMM-GL is
asked with ESC . O, the extended status of HP's RS-232 device control (bit 3 = buffer empty,
bit 5 = no media), which Roland documents for CAMM-GL III. "Ready" before every chunk means
the cutter finished the previous one, so every command before it is confirmed, nothing can
overflow, and a fault resumes exactly after the last confirmed chunk.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import Callable

from machines.errors import Aborted, DeviceTimeout, MachineError, Resume, StreamFault
from machines.hpgl_stream import resume_preamble as hpgl_resume_preamble
from machines.hpgl_stream import split_hpgl
from machines.profiles import MachineProfile
from machines.transport import StopSwitch, Timeouts, Transport, command_chunks

USB_CHUNK_MAX = 1024
READY, MOVING, NO_MEDIA = 0, 1, 2
POLL_S = 0.05
_PAIR = re.compile(rb"[-+]?\d+(?:\.\d*)?")


def split_gpgl(data: bytes) -> list[bytes]:
    """GPGL commands with their ETX (ESC x pairs alone); line breaks between them dropped."""
    out, i = [], 0
    while i < len(data):
        if data[i:i + 1] in (b"\r", b"\n", b" ", b"\t"):
            i += 1
        elif data[i:i + 1] == b"\x1b":
            out.append(data[i:i + 2])
            i += 2
        else:
            end = data.find(b"\x03", i)
            end = len(data) if end < 0 else end + 1
            out.append(data[i:end])
            i = end
    return out


def gpgl_position(commands: list[bytes]) -> tuple[float, float]:
    """Where the knife is after `commands`, as (y, x) the way GPGL writes it."""
    at = (0.0, 0.0)
    for cmd in commands:
        if cmd[:1] in (b"M", b"D"):
            vals = [float(v) for v in _PAIR.findall(cmd[1:])]
            if len(vals) >= 2:
                at = (vals[-2], vals[-1])
    return at


def gpgl_resume_preamble(commands: list[bytes], index: int) -> list[bytes]:
    """Settings before commands[index] again, then a knife-up move to where it left off."""
    setup = [c for c in commands[:index] if c[:1] not in (b"M", b"D") and c != b"\x1b\x05"]
    y, x = gpgl_position(commands[:index])
    return setup + [f"M{y:g},{x:g}".encode() + b"\x03"]


def split_long(cmd: bytes, limit: int, dialect: str) -> list[bytes]:
    """A move command longer than `limit` as several of the same kind, split between points."""
    if len(cmd) <= limit:
        return [cmd]
    if dialect == "gpgl":
        head, tail, body = cmd[:1], b"\x03", cmd[1:].rstrip(b"\x03")
    else:
        head, tail, body = cmd[:2], b";", cmd[2:].rstrip(b";")
    if head.upper() not in (b"D", b"PD", b"PU", b"PA", b"PR"):
        raise MachineError(f"a {len(cmd)}-byte command does not fit a {limit}-byte USB chunk")
    vals = body.split(b",")
    pieces, cur, size = [], [], len(head) + len(tail)
    for x, y in zip(vals[0::2], vals[1::2]):
        pair = len(x) + len(y) + 2                      # the two values and their commas
        if cur and size + pair > limit:
            pieces.append(head + b",".join(cur) + tail)
            cur, size = [], len(head) + len(tail)
        cur += [x, y]
        size += pair
    pieces.append(head + b",".join(cur) + tail)
    return pieces


@dataclass
class UsbResult:
    written: int = 0
    confirmed: int = 0
    polls: int = 0
    seconds: float = 0.0


class UsbCutterStreamer:
    """Streams commands[start:] (after `preamble`) to a USB cutter of `profile.dialect`."""

    def __init__(self, transport: Transport, commands: list[bytes], profile: MachineProfile, *,
                 start: int = 0, preamble: list[bytes] = (), timeouts: Timeouts = Timeouts(),
                 on_progress: Callable[[int, int, object], None] = lambda *a: None,
                 on_interrupt: Callable[[], bool] = lambda: False, stop: StopSwitch | None = None,
                 sheet: str | None = None, log: Callable[[str], None] = lambda msg: None):
        self.t, self.profile, self.timeouts = transport, profile, timeouts
        self.dialect, self.commands, self.start = profile.dialect, commands, start
        self.sheet, self.stop, self.log = sheet, stop, log
        self.on_progress, self.on_interrupt = on_progress, on_interrupt
        self.limit = min(USB_CHUNK_MAX, getattr(profile.transport, "chunk_bytes", USB_CHUNK_MAX))
        self.reply_s = getattr(profile.transport, "timeout_s", 5.0)
        items = [(0, c) for c in preamble] + [(start + i + 1, c)
                                             for i, c in enumerate(commands[start:])]
        self.items = [(n, piece) for n, c in items
                      for piece in split_long(c, self.limit, self.dialect)]
        self.total = len(commands) - start
        self.result = UsbResult()
        self._written = self._confirmed = start

    def chunks(self) -> list[tuple[int, int]]:
        """(first, end) item ranges of whole commands, each at most `limit` bytes long."""
        return command_chunks([cmd for _, cmd in self.items], self.limit)

    def run(self) -> UsbResult:
        t0 = time.monotonic()
        try:
            for first, end in self.chunks():
                if self.stop is not None and self.stop.requested:
                    self._interrupted()
                self._wait_ready()
                self.t.write(b"".join(c for _, c in self.items[first:end]), self.timeouts.write_s)
                self._written = max(self._written, self.items[end - 1][0])
                self.result.written = self._written - self.start
            self._wait_ready()
        except MachineError as exc:
            if exc.resume is None:
                exc.resume = Resume(self._confirmed + 1, None, self.sheet)
            raise
        self.result.seconds = time.monotonic() - t0
        return self.result

    def status(self) -> int | None:
        """One readiness query: READY, MOVING, NO_MEDIA, or None when it does not answer."""
        query, end = (b"\x1b\x05", b"\x03") if self.dialect == "gpgl" else (b"\x1b.O", b"\r")
        self.t.write(query, self.timeouts.write_s)
        self.result.polls += 1
        deadline, got = time.monotonic() + self.reply_s, b""
        while time.monotonic() < deadline and end not in got:
            got += self.t.read(min(0.2, max(deadline - time.monotonic(), 0.001)))
        digits = bytes(b for b in got.split(end)[0] if 48 <= b <= 57)   # line noise dropped
        if end not in got or not digits:
            return None
        value = int(digits)
        if self.dialect == "gpgl":
            return {0: READY, 1: MOVING, 2: NO_MEDIA}.get(value, MOVING)
        return NO_MEDIA if value & 32 else (READY if value & 8 else MOVING)

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.timeouts.move_s
        while True:
            state = self.status()
            if state is None:
                query = "ESC ENQ" if self.dialect == "gpgl" else "ESC.O"
                raise DeviceTimeout(f"{self.t.name}: the cutter did not answer its status query "
                                    f"({query}) within {self.reply_s:g} s")
            if state == NO_MEDIA:
                raise StreamFault(f"{self.t.name}: the cutter reports no media loaded: load the "
                                  f"mat or roll", code="status 2", meaning="no media")
            if state == READY:
                self._confirmed = self._written
                self.result.confirmed = self._confirmed - self.start
                self.on_progress(self.result.confirmed, self.total, None)
                return
            if time.monotonic() > deadline:
                raise DeviceTimeout(f"{self.t.name}: the cutter stayed busy for "
                                    f"{self.timeouts.move_s:g} s")
            time.sleep(POLL_S)

    def _interrupted(self) -> None:
        """A stop request between chunks: let the cutter finish, lift the knife, stop."""
        if self.on_interrupt():
            self.stop.requested = False
            return
        self._wait_ready()
        if self.dialect == "gpgl":       # a knife-up move to where it is lifts the knife
            y, x = gpgl_position(self.commands[:self._written])
            lift = f"M{y:g},{x:g}".encode() + b"\x03"
        else:
            lift = b"PU;"
        self.t.write(lift, self.timeouts.write_s)
        self._wait_ready()
        raise Aborted("stopped by the user after a whole chunk; the knife is up",
                      resume=Resume(self._confirmed + 1, None, self.sheet))


def split_commands(data: bytes, dialect: str) -> list[bytes]:
    return split_gpgl(data) if dialect == "gpgl" else split_hpgl(data)


def resume_preamble(commands: list[bytes], index: int, dialect: str) -> list[bytes]:
    if dialect == "gpgl":
        return gpgl_resume_preamble(commands, index)
    return hpgl_resume_preamble(commands, index)
