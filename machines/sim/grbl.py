"""A simulated GRBL 1.1 laser controller behind a pty, answering like the firmware.

Units: mm and mm/min (G20 input is converted); positions are work coordinates (no WCS offsets;
G92 is kept as an offset). The model, after GRBL 1.1's documented behaviour:

- bytes arrive at the baud rate into the 128-byte RX ring (127 usable); a byte that finds it
  full is lost and counted in `overflows`; `?` `!` `~` 0x18 and bytes >= 0x80 are picked off on
  arrival; while EEPROM is written (a `$n=` setting) every arriving byte is lost;
- one protocol thread reads a line (LF or CR ends it, so CR LF makes an extra empty line and
  an extra `ok`), parses it with GRBL's error codes, spends `line_delay_s` per motion line
  planning, blocks while the 15-block planner is full, empties it before M3/M4/M5 changes, G4
  and M2/M30, then answers `ok` or `error:N`;
- an executor runs each block for length / feed * time_scale seconds, stops mid-block on a feed
  hold (Hold:1 for `decel_s`, then Hold:0), and records the executed moves in `moves`;
- a soft reset flushes RX and planner, raises ALARM:3 if it came while moving, and reboots with
  the banner; an alarm state survives it ("[MSG:'$H'|'$X' to unlock]").

Faults are injected by line text (see `Faults`). Not modelled: G10, G28, G30, G38, G53, G93,
jogging ($J=), overrides, acceleration (blocks run at their feed).
"""
from __future__ import annotations

import math
import random
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from machines.sim.pty_device import SimDevice

VERSION = "1.1h"
BANNER = f"Grbl {VERSION} ['$' for help]"
RX_USABLE = 127
PLANNER_BLOCKS = 15
LINE_STORED_MAX = 79            # LINE_BUFFER_SIZE 80 minus the terminator
EEPROM_WRITE_S = 0.02           # a setting write stalls the AVR (and its serial RX) this long

DEFAULT_SETTINGS = {
    0: "10", 1: "25", 2: "0", 3: "0", 4: "0", 5: "0", 6: "0", 10: "1", 11: "0.010", 12: "0.002",
    13: "0", 20: "0", 21: "0", 22: "0", 23: "0", 24: "25.000", 25: "500.000", 26: "250",
    27: "1.000", 30: "1000", 31: "0", 32: "1", 100: "80.000", 101: "80.000", 102: "80.000",
    110: "6000.000", 111: "6000.000", 112: "1000.000", 120: "500.000", 121: "500.000",
    122: "100.000", 130: "600.000", 131: "400.000", 132: "50.000",
}
G_GROUP = {0: "motion", 1: "motion", 2: "motion", 3: "motion", 80: "motion", 17: "plane",
           18: "plane", 19: "plane", 20: "units", 21: "units", 90: "distance", 91: "distance",
           94: "feed_mode", 54: "wcs", 55: "wcs", 56: "wcs", 57: "wcs", 58: "wcs", 59: "wcs",
           4: "non_modal", 92: "non_modal", 92.1: "non_modal", 40: "comp", 49: "tlo", 61: "path"}
M_GROUP = {0: "stop", 1: "stop", 2: "stop", 30: "stop", 3: "spindle", 4: "spindle", 5: "spindle",
           7: "coolant", 8: "coolant", 9: "coolant"}
WORD_LETTERS = set("FIJKLNPRSTXYZ")
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)")


@dataclass(frozen=True)
class Move:
    """One executed block, in work coordinates (mm). `power` is S while the laser fires."""
    line: str
    kind: str                     # G0 G1 G2 G3
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    power: float
    feed: float
    center: tuple[float, float] | None = None
    partial: bool = False         # cut short by a reset or an alarm


@dataclass
class Faults:
    """Faults keyed by the text of a line (as sent, stripped)."""
    error_on: dict[str, int] = field(default_factory=dict)   # answer error:N instead of running it
    alarm_on: dict[str, int] = field(default_factory=dict)   # ALARM:N when its move starts
    disconnect_on: str | None = None                          # the cable goes when it arrives
    hang_on: str | None = None                                # silence from then on
    garbage_every: int = 0                                    # line noise before every n-th reply
    mute: bool = False                                        # never answers at all
    seed: int = 0


@dataclass
class _Modal:
    motion: str = "G0"
    plane: str = "G17"
    units: str = "G21"
    distance: str = "G90"
    wcs: str = "G54"
    feed: float = 0.0
    spindle: str = "M5"
    s: float = 0.0
    coolant: tuple = ()


@dataclass
class _Block:
    move: Move
    seconds: float
    done: float = 0.0             # seconds of it already run


class GrblSim(SimDevice):
    """GRBL 1.1 behind a pty (`path` is its tty). Read `moves` (the tool path run),
    `replies` ((line, reply) for every answer that went out), `overflows`, `events`."""

    def __init__(self, *, baudrate: int = 115200, latency_s: float = 0.001,
                 line_delay_s: float = 0.002, time_scale: float = 1.0, decel_s: float = 0.01,
                 settings: dict[int, str] | None = None, faults: Faults | None = None,
                 boot_banner: bool = False):
        super().__init__(baudrate=baudrate, latency_s=latency_s)
        self.line_delay_s, self.time_scale, self.decel_s = line_delay_s, time_scale, decel_s
        self.boot_banner = boot_banner      # False: the board booted long before the host came
        self.settings = {**DEFAULT_SETTINGS, **(settings or {})}
        self.faults = faults or Faults()
        self._rng = random.Random(self.faults.seed)
        self._cond = threading.Condition(threading.RLock())
        self._rx = bytearray()
        self._planner: deque[_Block] = deque()
        self._running_block: tuple[_Block, float] | None = None   # (block, monotonic start)
        self._modal = _Modal()
        self._pos = [0.0, 0.0, 0.0]          # machine position, mm
        self._g92 = [0.0, 0.0, 0.0]
        self._state, self._hold_at, self._gen = "Idle", 0.0, 0
        self._eeprom_until = 0.0
        self._clock = 0.0                    # when the last block was due to end
        self._hung = False
        self._critical = False               # after a limit alarm: nothing but a reset helps
        self._check_pos = [0.0, 0.0, 0.0]
        self._replies_sent = 0
        self.moves: list[Move] = []          # the tool path run, in order
        self.replies: list[tuple[str, str]] = []
        self.overflows = 0                   # bytes lost to a full RX buffer
        self.max_rx = 0                      # the fullest the RX buffer got
        self.eeprom_lost = 0                 # bytes lost while EEPROM was written
        self.crs = 0                         # CR bytes received (each makes an extra line)
        self.status_queries: list[float] = []   # when each `?` arrived
        self.events: list[str] = []

    # ----------------------------------------------------------------- wire side
    def on_start(self) -> None:
        self.spawn(self._protocol_loop, "grbl-protocol")
        self.spawn(self._executor_loop, "grbl-executor")
        if self.boot_banner:
            self._say(f"\r\n{BANNER}")

    def on_byte(self, byte: int) -> None:
        if self.faults.mute or self._hung:
            return
        if time.monotonic() < self._eeprom_until:
            self.eeprom_lost += 1
            return
        if byte == 0x0D:
            self.crs += 1
        if byte == 0x3F:
            self.status_queries.append(time.monotonic())
            self._say(self._report(), noise=False)
        elif byte == 0x21:
            self._feed_hold()
        elif byte == 0x7E:
            self._cycle_start()
        elif byte == 0x18:
            self._soft_reset()
        elif byte < 0x80:
            with self._cond:
                if len(self._rx) >= RX_USABLE:
                    self.overflows += 1
                    return
                if byte in (10, 13) and self._rx.startswith(b"$") and b"=" in self._rx:
                    # GRBL runs a setting write as soon as its line ends: EEPROM from now
                    self._eeprom_until = time.monotonic() + EEPROM_WRITE_S
                self._rx.append(byte)
                self.max_rx = max(self.max_rx, len(self._rx))
                self._cond.notify_all()

    def _say(self, text: str, *, noise: bool = True, on_sent=None) -> None:
        if self.faults.mute or self._hung or not self.connected:
            return
        data = (text + "\r\n").encode("ascii")
        if noise and self.faults.garbage_every:
            self._replies_sent += 1
            if self._replies_sent % self.faults.garbage_every == 0:
                junk = bytes(self._rng.choice([*range(0x80, 0x100), 0x00, 0x07, 0x1B, 0x7F])
                             for _ in range(self._rng.randint(1, 8)))
                data = junk + (b"\r\n" if self._rng.random() < 0.5 else b"") + data
        self.send(data, on_sent)

    def _report(self) -> str:
        with self._cond:
            state = self._state
            if state == "Hold":
                state += ":0" if time.monotonic() - self._hold_at >= self.decel_s else ":1"
            pos = self._current_position()
            mask = int(float(self.settings.get(10, "1")))
            fields = [state]
            if mask & 1:
                fields.append("MPos:" + ",".join(f"{v:.3f}" for v in pos))
            else:
                fields.append("WPos:" + ",".join(f"{p - o:.3f}" for p, o in zip(pos, self._g92)))
            if mask & 2:
                free = (PLANNER_BLOCKS - len(self._planner), RX_USABLE + 1 - len(self._rx))
                fields.append(f"Bf:{free[0]},{free[1]}")
            fields.append(f"FS:{self._modal.feed:g},{self._modal.s:g}")
            if mask & 1 and any(self._g92):
                fields.append("WCO:" + ",".join(f"{v:.3f}" for v in self._g92))
            return "<" + "|".join(fields) + ">"

    def _current_position(self) -> list[float]:
        if self._running_block is None:
            return list(self._pos)
        block, started = self._running_block
        done = block.done if self._state == "Hold" else block.done + time.monotonic() - started
        frac = min(1.0, done / block.seconds) if block.seconds > 0 else 1.0
        m = block.move
        return [a + o + (b - a) * frac for a, b, o in zip(m.start, m.end, self._g92)]

    def _feed_hold(self) -> None:
        """Run: decelerate (Hold:1 for decel_s) and stop mid-block. Idle: Hold:0 at once, and
        nothing planned starts until `~` (as GRBL 1.1 does)."""
        with self._cond:
            if self._state in ("Run", "Idle"):
                if self._running_block is not None:     # freeze the running block where it is
                    block, started = self._running_block
                    block.done = min(block.seconds, block.done + time.monotonic() - started)
                    self._running_block = (block, time.monotonic())
                moving = self._state == "Run"
                self._hold_at = time.monotonic() - (0.0 if moving else self.decel_s)
                self._state = "Hold"
                self.events.append("hold")
                self._cond.notify_all()

    def _cycle_start(self) -> None:
        with self._cond:
            if self._state == "Hold":
                if self._running_block is not None:
                    self._running_block = (self._running_block[0], time.monotonic())
                self._state = "Run" if self._planner else "Idle"
                self.events.append("resume")
                self._cond.notify_all()

    def _soft_reset(self) -> None:
        with self._cond:
            moving = self._state == "Run" or (
                self._state == "Hold" and time.monotonic() - self._hold_at < self.decel_s)
            if self._running_block is not None:
                self._record_partial()
            self._gen += 1
            self._rx.clear()
            self._planner.clear()
            self._running_block = None
            self._modal = _Modal()
            self._g92 = [0.0, 0.0, 0.0]
            locked = moving or self._state == "Alarm"
            self._state = "Alarm" if locked else "Idle"
            self._critical = False
            self.events.append("reset" + (" in motion" if moving else ""))
            self._cond.notify_all()
            if moving:
                self._say("ALARM:3")
            self._say(f"\r\n{BANNER}")
            if locked:
                self._say("[MSG:'$H'|'$X' to unlock]")

    def _record_partial(self) -> None:
        block, started = self._running_block
        here = [p - o for p, o in zip(self._current_position(), self._g92)]
        m = block.move
        self._pos = [h + o for h, o in zip(here, self._g92)]
        if math.dist(m.start, here) > 1e-9:
            self.moves.append(Move(m.line, m.kind, m.start, tuple(here), m.power, m.feed, m.center,
                                  partial=True))

    # ------------------------------------------------------------- protocol side
    def _protocol_loop(self) -> None:
        while self.running:
            with self._cond:
                while self.running and (self._critical or not _has_line(self._rx)):
                    self._cond.wait(0.05)
                if not self.running:
                    return
                end = next(i for i, b in enumerate(self._rx) if b in (10, 13))
                raw = self._rx[:end].decode("latin-1")
                del self._rx[:end + 1]
                gen = self._gen
            if self._hung:
                continue
            reply = self._line(raw, gen)
            with self._cond:                 # (a reset holds the lock: no ok after its banner)
                if reply is None or gen != self._gen:
                    continue                 # flushed by a reset while it was being handled
                entry = (raw.strip(), reply)
                self._say(reply, on_sent=lambda entry=entry: self.replies.append(entry))

    def _line(self, raw: str, gen: int) -> str | None:
        text = raw.strip()
        if text and text == self.faults.disconnect_on:
            self.events.append(f"disconnect at {text!r}")
            with self._cond:                 # the board loses power with the cable
                if self._running_block is not None:
                    self._record_partial()
                self._gen += 1
                self._planner.clear()
                self._running_block = None
            self.pull_cable()
            return None
        if text and text == self.faults.hang_on:
            self.events.append(f"hang at {text!r}")
            self._hung = True
            return None
        line = _clean(raw)
        if len(line) > LINE_STORED_MAX:
            return "error:11"
        if not line:
            return "ok"
        if line.startswith("$"):
            return self._system(line)
        if text in self.faults.error_on:
            return f"error:{self.faults.error_on[text]}"
        if self._state == "Alarm":
            return "error:9"
        here = [p - o for p, o in zip(self._planned_end(), self._g92)]
        parsed = _parse(line, self._modal, here)
        if isinstance(parsed, int):
            return f"error:{parsed}"
        return self._execute(text, parsed, gen)

    def _planned_end(self) -> list[float]:
        """Machine position where the last planned block ends (the parser's current point)."""
        if self._state == "Check":
            return [c + o for c, o in zip(self._check_pos, self._g92)]
        if self._planner:
            return [e + o for e, o in zip(self._planner[-1].move.end, self._g92)]
        if self._running_block is not None:
            return [e + o for e, o in zip(self._running_block[0].move.end, self._g92)]
        return list(self._pos)

    def _execute(self, text: str, p: dict, gen: int) -> str | None:
        checking = self._state == "Check"
        if p["moves"] and not checking:
            time.sleep(self.line_delay_s)                 # parsing and planning on the AVR
        if p["sync"] and not checking and not self._wait_empty(gen):
            return None
        if p.get("dwell") and not checking:
            time.sleep(p["dwell"] * self.time_scale)
        self._modal = p["modal"]
        if p.get("g92_clear"):
            self._check_pos = [c + o for c, o in zip(self._check_pos, self._g92)]
            self._g92 = [0.0, 0.0, 0.0]
        elif "g92_shift" in p:
            self._g92 = [o + d for o, d in zip(self._g92, p["g92_shift"])]
            self._check_pos = [c - d for c, d in zip(self._check_pos, p["g92_shift"])]
        if checking:
            for _, _, end, _ in p["moves"]:
                self._check_pos = list(end)
            return "ok"
        for kind, start, end, center in p["moves"]:
            if not self._plan(text, kind, start, end, center, gen):
                return None
        if p.get("program_end"):
            self._say("[MSG:Pgm End]")
        return "ok"

    def _plan(self, text, kind, start, end, center, gen) -> bool:
        m = self._modal
        if int(float(self.settings[20])) and not all(
                0.0 <= e + o <= float(self.settings[130 + i])
                for i, (e, o) in enumerate(zip(end, self._g92))):
            self._alarm(2)
            return False
        laser = int(float(self.settings[32])) == 1
        firing = m.spindle in ("M3", "M4") and (kind != "G0" or not laser)
        rate = m.feed if kind != "G0" else float(self.settings[110])
        length = _arc_length(start, end, center, kind) if center else math.dist(start, end)
        move = Move(text, kind, tuple(start), tuple(end), m.s if firing else 0.0, rate, center)
        with self._cond:
            while len(self._planner) >= PLANNER_BLOCKS and gen == self._gen and self.running:
                self._cond.wait(0.05)
            if gen != self._gen or not self.running:
                return False
            self._planner.append(_Block(move, length / (rate / 60.0) * self.time_scale))
            if self._state == "Idle":
                self._state = "Run"
            self._cond.notify_all()
        return True

    def _wait_empty(self, gen: int) -> bool:
        with self._cond:
            while (self._planner or self._running_block) and gen == self._gen and self.running:
                self._cond.wait(0.05)
            return gen == self._gen

    def _alarm(self, code: int) -> None:
        with self._cond:
            if self._running_block is not None:
                self._record_partial()
            self._gen += 1                   # the line being planned gets no reply
            self._planner.clear()
            self._running_block = None
            self._state, self._critical = "Alarm", True
            self.events.append(f"ALARM:{code}")
            self._cond.notify_all()
        self._say(f"ALARM:{code}")
        self._say("[MSG:Reset to continue]")

    def _system(self, line: str) -> str:
        cmd = line[1:]
        if cmd == "$":
            for key in sorted(self.settings):
                self._say(f"${key}={self.settings[key]}")
            return "ok"
        if cmd == "C":
            if self._state == "Check":
                self._say("[MSG:Disabled]")
                self._say("ok", on_sent=lambda: self.replies.append(("$C", "ok")))
                self._soft_reset()
                return None
            if self._state != "Idle":
                return "error:8"
            self._state = "Check"
            self._check_pos = [p - o for p, o in zip(self._pos, self._g92)]
            self._say("[MSG:Enabled]")
            return "ok"
        if cmd == "X":
            if self._state == "Alarm":
                self._state = "Idle"
                self._say("[MSG:Caution: Unlocked]")
            return "ok"
        if cmd == "H":
            if int(float(self.settings[22])) != 1:
                return "error:5"
            self._pos, self._state = [0.0, 0.0, 0.0], "Idle"
            return "ok"
        if cmd == "G":
            m = self._modal
            self._say(f"[GC:{m.motion} {m.wcs} {m.plane} {m.units} {m.distance} G94 {m.spindle} "
                      f"{' '.join(m.coolant) or 'M9'} T0 F{m.feed:g} S{m.s:g}]")
            return "ok"
        if cmd == "I":
            self._say(f"[VER:{VERSION}.20190830:]")
            self._say(f"[OPT:V,{PLANNER_BLOCKS},{RX_USABLE + 1}]")
            return "ok"
        key, eq, value = cmd.partition("=")
        if eq and key.isdigit():
            if int(key) not in self.settings:
                return "error:3"
            if not _NUMBER.fullmatch(value):
                return "error:2"
            if self._state not in ("Idle", "Alarm"):
                return "error:8"
            self.settings[int(key)] = value          # the AVR stopped listening at the LF
            time.sleep(max(0.0, self._eeprom_until - time.monotonic()))
            return "ok"
        return "error:3"

    # ------------------------------------------------------------- motion side
    def _executor_loop(self) -> None:
        while self.running:
            with self._cond:
                while self.running and (not self._planner or self._state != "Run"):
                    self._cond.wait(0.05)
                if not self.running:
                    return
                block, gen = self._planner[0], self._gen
                if block.move.line in self.faults.alarm_on:
                    self._alarm(self.faults.alarm_on[block.move.line])   # the lock is re-entrant
                    continue
                # motion is continuous: a block starts when the previous one was due to end,
                # so a late wake-up of this thread does not slow the machine down
                self._running_block = (block, max(self._clock, time.monotonic() - 0.002))
            self._run_block(block, gen)

    def _run_block(self, block: _Block, gen: int) -> None:
        with self._cond:
            while self.running and gen == self._gen and self._running_block is not None:
                if self._state == "Hold":
                    self._cond.wait(0.05)
                    continue
                _, started = self._running_block
                left = block.seconds - block.done - (time.monotonic() - started)
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.005))
            if gen != self._gen or self._running_block is None or not self.running:
                return                       # reset or alarm: already recorded as partial
            _, started = self._running_block
            self._clock = started + block.seconds - block.done
            m = block.move
            self._pos = [e + o for e, o in zip(m.end, self._g92)]
            self.moves.append(m)
            self._planner.popleft()
            self._running_block = None
            if not self._planner and self._state == "Run":
                self._state = "Idle"
            self._cond.notify_all()


# ------------------------------------------------------------------ the parser

def _has_line(rx: bytearray) -> bool:
    return b"\n" in rx or b"\r" in rx


def _clean(raw: str) -> str:
    """What GRBL keeps of a line: no spaces, control characters or comments; upper case."""
    out, depth = [], 0
    for ch in raw:
        if depth:
            depth = 0 if ch == ")" else 1
        elif ch == "(":
            depth = 1
        elif ch == ";":
            break
        elif " " < ch <= "~":
            out.append(ch.upper())
    return "".join(out)


def _parse(line: str, modal: _Modal, here: list[float]) -> dict | int:
    """One block -> {'modal', 'moves', 'sync', ...} or a GRBL error code."""
    words, i = [], 0
    while i < len(line):
        letter = line[i]
        if not letter.isalpha():
            return 1
        match = _NUMBER.match(line, i + 1)
        if not match:
            return 2
        words.append((letter, float(match.group())))
        i = match.end()
    g_seen, m_seen, values = {}, {}, {}
    for letter, v in words:
        if letter == "G":
            code = round(v, 1) if round(v, 1) != int(v) else int(v)
            if code not in G_GROUP:
                return 20
            if G_GROUP[code] in g_seen:
                return 21
            g_seen[G_GROUP[code]] = code
        elif letter == "M":
            if v != int(v):
                return 23
            if int(v) not in M_GROUP:
                return 20
            if M_GROUP[int(v)] in m_seen:
                return 21
            m_seen[M_GROUP[int(v)]] = int(v)
        elif letter not in WORD_LETTERS:
            return 20
        elif letter in values:
            return 25
        elif letter in "FNPST" and v < 0:
            return 4
        else:
            values[letter] = v
    if "N" in values and not 1 <= values.pop("N") <= 9999999:
        return 27
    m = _Modal(**modal.__dict__)
    scale = 25.4 if g_seen.get("units", int(m.units[1:])) == 20 else 1.0
    if "F" in values:
        m.feed = values.pop("F") * scale
    if "S" in values:
        m.s = values.pop("S")
    values.pop("T", None)
    sync = False
    if "spindle" in m_seen and f"M{m_seen['spindle']}" != m.spindle:
        m.spindle, sync = f"M{m_seen['spindle']}", True
    if "coolant" in m_seen:
        c = m_seen["coolant"]
        m.coolant = () if c == 9 else tuple(sorted({*m.coolant, f"M{c}"}))
    for group in ("plane", "units", "distance", "wcs", "motion"):
        if group in g_seen:
            setattr(m, group, f"G{g_seen[group]}")
    axes = {a: values.pop(a) * scale for a in "XYZ" if a in values}
    offsets = {a: values.pop(a) * scale for a in "IJKR" if a in values}
    non_modal = g_seen.get("non_modal")
    out = {"modal": m, "moves": [], "sync": sync}
    if non_modal == 4:
        if "P" not in values:
            return 28
        out["dwell"], out["sync"] = values.pop("P"), True
    if non_modal in (92, 92.1):
        if "motion" in g_seen and axes:
            return 24
        if non_modal == 92 and not axes:
            return 26
        # G92 shifts work coordinates so that the current point reads as the given values
        out["g92_shift"] = [here[k] - axes["XYZ"[k]] if "XYZ"[k] in axes else 0.0 for k in range(3)]
        out["g92_clear"], out["sync"], axes = non_modal == 92.1, True, {}
    if axes:
        if m.motion == "G80":
            return 31
        rel = m.distance == "G91"
        target = [axes[a] + (here[k] if rel else 0.0) if a in axes else here[k]
                  for k, a in enumerate("XYZ")]
        if m.motion != "G0" and m.feed <= 0:
            return 22
        center = None
        if m.motion in ("G2", "G3"):
            center = _arc_center(here, target, offsets, m)
            if isinstance(center, int):
                return center
            offsets = {}
        elif offsets:
            return 36
        if math.dist(here, target) > 1e-9 or center is not None:
            out["moves"].append((m.motion, here, target, center))
    elif offsets:
        return 36
    if values:
        return 36                            # leftover words (P without G4, L, ...)
    if m_seen.get("stop") in (2, 30):
        out["program_end"], out["sync"] = True, True
        m = _Modal(feed=m.feed, s=m.s, motion="G1")
        out["modal"] = m
    elif m_seen.get("stop") in (0, 1):
        out["sync"] = True
    return out


def _arc_center(start, end, offsets, m: _Modal):
    if m.plane != "G17":
        return 20          # the sim traces arcs in XY only
    if "R" in offsets:
        r = offsets["R"]
        dx, dy = end[0] - start[0], end[1] - start[1]
        d2 = dx * dx + dy * dy
        if d2 == 0:
            return 33
        h2 = 4 * r * r - d2
        if h2 < 0:
            return 34
        h = -math.sqrt(h2) / math.sqrt(d2) * (1 if m.motion == "G3" else -1) * (1 if r > 0 else -1)
        return (start[0] + 0.5 * (dx - dy * h), start[1] + 0.5 * (dy + dx * h))
    if "I" not in offsets and "J" not in offsets:
        return 35
    cx, cy = start[0] + offsets.get("I", 0.0), start[1] + offsets.get("J", 0.0)
    r0, r1 = math.dist((cx, cy), start[:2]), math.dist((cx, cy), end[:2])
    if abs(r1 - r0) > 0.005 and abs(r1 - r0) > 0.001 * r0:
        return 33
    return (cx, cy)


def _arc_length(start, end, center, kind) -> float:
    a0 = math.atan2(start[1] - center[1], start[0] - center[0])
    a1 = math.atan2(end[1] - center[1], end[0] - center[0])
    sweep = (a0 - a1) if kind == "G2" else (a1 - a0)
    sweep %= 2 * math.pi
    if sweep < 1e-9:
        sweep = 2 * math.pi
    return math.dist(start[:2], center) * sweep + abs(end[2] - start[2])
