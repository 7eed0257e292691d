"""The one small interface every link to a device implements: serial, USB and simulated.

A transport moves bytes and nothing else; the protocols (GRBL, HPGL, GPGL) live on top of it.
Reads never block longer than their timeout and return b"" when nothing came; writes raise
`DeviceTimeout` when flow control (XOFF, CTS, a USB NAK) holds them longer than theirs, and
`DeviceDisconnected` when the device went away.
"""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

from machines.errors import DeviceTimeout


@dataclass(frozen=True)
class Timeouts:
    """Every wait on a device, in seconds, in one place (tests shorten them)."""
    banner_s: float = 2.5      # GRBL: a banner after open (an Arduino boots in ~1.5 s)
    reset_s: float = 5.0       # GRBL: its banner after a soft reset we sent
    reply_s: float = 10.0      # no byte at all from a device we keep polling
    write_s: float = 30.0      # one write held by flow control (XOFF, CTS low, USB NAK)
    hold_s: float = 20.0       # a feed hold decelerating to Hold:0
    probe_s: float = 1.0       # does an HPGL plotter answer an output request (OS;)?
    move_s: float = 300.0      # the longest a device may stay busy with one chunk of moves


class Transport(ABC):
    """Bytes to and from one device. Use as a context manager; `close` is idempotent."""

    name: str = "?"

    @abstractmethod
    def write_some(self, data: bytes, timeout: float) -> int:
        """Write a prefix of `data` within `timeout` s; return its length (0 when held)."""

    @abstractmethod
    def read(self, timeout: float) -> bytes:
        """The bytes that arrive within `timeout` s (at least one if any came), else b""."""

    @abstractmethod
    def close(self) -> None:
        """Release the device."""

    def drain(self, timeout: float) -> None:
        """Wait until written bytes have left the host (a UART's tcdrain); default: no-op."""

    def write(self, data: bytes, timeout: float) -> None:
        """Write all of `data`, raising DeviceTimeout when held longer than `timeout` s."""
        deadline = time.monotonic() + timeout
        view = memoryview(data)
        while view:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeout(
                    f"{self.name}: the device accepted no data for {timeout:.0f} s "
                    f"(flow control held: paused, out of media, or wrong flow-control setting)")
            view = view[self.write_some(bytes(view), left):]

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LineSplitter:
    """Splits a byte stream into lines ended by LF (a CR before it is dropped), keeping partials."""

    def __init__(self, limit: int = 4096):
        self._buf = bytearray()
        self._limit = limit

    def feed(self, data: bytes) -> list[bytes]:
        self._buf += data
        *lines, rest = self._buf.split(b"\n")
        self._buf = bytearray(rest[-self._limit:])   # a device spewing garbage never grows it
        return [line.rstrip(b"\r") for line in lines]

    def clear(self) -> None:
        self._buf.clear()


class StopSwitch:
    """Ctrl-C as a request the streamers honour at a safe point (between lines or chunks).

    Inside `with StopSwitch() as stop:` the first SIGINT sets `stop.requested`; a second one
    raises KeyboardInterrupt as usual. Outside the main thread it installs nothing.
    """

    def __init__(self):
        self.requested = False
        self._old = None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> "StopSwitch":
        import signal
        import threading
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        import signal
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


def command_chunks(commands: list, limit: int) -> list[tuple[int, int]]:
    """(first, end) index ranges of whole commands, each range at most `limit` bytes long
    (a single longer command gets a range of its own; callers split those beforehand)."""
    out, first, size = [], 0, 0
    for i, cmd in enumerate(commands):
        if size and size + len(cmd) > limit:
            out.append((first, i))
            first, size = i, 0
        size += len(cmd)
    if first < len(commands):
        out.append((first, len(commands)))
    return out
