"""Progress on stderr (lines, percent, rate, ETA, machine state) and the job log `cut.log`.

On a terminal the bar redraws in place at most 10 times a second; elsewhere (a CI log, a pipe)
it prints one line per 10 % so logs stay short.
"""
from __future__ import annotations

import sys
import time
from collections import deque
from pathlib import Path
from typing import TextIO


def _clock(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    h, rest = divmod(seconds, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


class Progress:
    """Call with (done, total, status) as the streamers do; `status` may be a GRBL Status."""

    def __init__(self, label: str, *, unit: str = "lines", stream: TextIO | None = None,
                 tty: bool | None = None, width: int = 24):
        self.label, self.unit, self.width = label, unit, width
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self._t0 = time.monotonic()
        self._window: deque[tuple[float, int]] = deque(maxlen=50)
        self._drawn = 0.0
        self._decile = -1
        self._state = ""

    def __call__(self, done: int, total: int, status=None) -> None:
        now = time.monotonic()
        if status is not None:
            pos = getattr(status, "wpos", None)
            where = f" X{pos[0]:.1f} Y{pos[1]:.1f}" if pos else ""
            self._state = f" {status.state}{where}"
        if not self._window or self._window[-1][1] != done:
            self._window.append((now, done))
        pct = 100.0 * done / total if total else 100.0
        if self.tty:
            if now - self._drawn < 0.1 and done < total:
                return
            self._drawn = now
            fill = int(self.width * done / total) if total else self.width
            bar = "#" * fill + "-" * (self.width - fill)
            self.stream.write(f"\r{self.label} [{bar}] {done}/{total} {pct:5.1f}% "
                              f"ETA {self.eta(done, total)}{self._state}\x1b[K")
            self.stream.flush()
        elif int(pct // 10) > self._decile:
            self._decile = int(pct // 10)
            self.stream.write(f"{self.label}: {done}/{total} {self.unit} {pct:.0f}% "
                              f"ETA {self.eta(done, total)}\n")

    def eta(self, done: int, total: int) -> str:
        """From the rate over the last updates; '?' until there is one."""
        if len(self._window) < 2 or done >= total:
            return "0:00" if done >= total else "?"
        (t_a, d_a), (t_b, d_b) = self._window[0], self._window[-1]
        rate = (d_b - d_a) / (t_b - t_a) if t_b > t_a else 0.0
        return _clock((total - done) / rate) if rate > 0 else "?"

    def finish(self, message: str) -> str:
        """Replace the bar with one line: the message and the time taken; returns the line."""
        line = f"{self.label}: {message} in {_clock(time.monotonic() - self._t0)}"
        if self.tty:
            self.stream.write("\r\x1b[K")
        self.stream.write(line + "\n")
        self.stream.flush()
        return line


class JobLog:
    """Appends timestamped lines to <job>/cut.log; call it with one message."""

    def __init__(self, path: Path):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = path.open("a", encoding="utf-8")

    def __call__(self, message: str) -> None:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        self._fh.write(f"{stamp} {message}\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> "JobLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
