"""GRBL 1.1 over a transport: replies, settings, check mode and the character-counting streamer.

Units: mm (the job's G21, or G20 inches converted to mm) and mm/min; positions are work
coordinates (WPos = MPos - WCO, GRBL reports mm with $13=0).

Facts of GRBL 1.1's documented interface this relies on: a 128-byte serial RX buffer (we keep
the bytes of unacknowledged lines, LF included, at or below 127); an 80-character line buffer;
exactly one `ok` or `error:N` per line, in order; `?` `!` `~` and 0x18 are real-time bytes that
never enter the RX buffer; `ALARM:N` can come at any time; a banner means the board (re)booted;
settings writes stall the AVR while it writes EEPROM, so they go one at a time.
"""
from __future__ import annotations

import math
import re
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Callable

from machines.errors import (Aborted, DeviceBusy, DeviceDisconnected, DeviceTimeout, JobError,
                             LineTooLong, MachineError, Resume, SettingsMismatch, StreamFault)
from machines.transport import LineSplitter, StopSwitch, Timeouts, Transport

RX_BUFFER_BYTES = 127        # of the 128-byte ring buffer (one slot always stays empty)
LINE_MAX = 80                # GRBL's line buffer (it keeps 79 characters, spaces dropped)
STATUS_PERIOD_S = 0.2        # `?` at most 5 times a second (the interface docs' advice)
POSITION_TOL_MM = 0.02       # a status position on a segment (3 decimals, 80 steps/mm)
STATUS, HOLD, START, RESET = b"?", b"!", b"~", b"\x18"

ERRORS = {
    1: "G-code words consist of a letter and a value. Letter was not found.",
    2: "Numeric value format is not valid or missing an expected value.",
    3: "Grbl '$' system command was not recognized or supported.",
    4: "Negative value received for an expected positive value.",
    5: "Homing cycle is not enabled via settings.",
    6: "Minimum step pulse time must be greater than 3usec.",
    7: "EEPROM read failed. Reset and restored to default values.",
    8: "Grbl '$' command cannot be used unless Grbl is IDLE.",
    9: "G-code locked out during alarm or jog state.",
    10: "Soft limits cannot be enabled without homing also enabled.",
    11: "Max characters per line exceeded. Line was not processed and executed.",
    12: "Grbl '$' setting value exceeds the maximum step rate supported.",
    13: "Safety door detected as opened and door state initiated.",
    14: "Build info or startup line exceeded EEPROM line length limit.",
    15: "Jog target exceeds machine travel. Command ignored.",
    16: "Jog command with no '=' or contains prohibited g-code.",
    17: "Laser mode disabled. Requires PWM output.",
    20: "Unsupported or invalid g-code command found in block.",
    21: "More than one g-code command from same modal group found in block.",
    22: "Feed rate has not yet been set or is undefined.",
    23: "G-code command in block requires an integer value.",
    24: "Two G-code commands that both require the use of the XYZ axis words were detected in the block.",
    25: "A G-code word was repeated in the block.",
    26: "A G-code command implicitly or explicitly requires XYZ axis words in the block, but none were detected.",
    27: "N line number value is not within the valid range of 1 - 9,999,999.",
    28: "A G-code command was sent, but is missing some required P or L value words in the line.",
    29: "Grbl supports six work coordinate systems G54-G59. G59.1, G59.2, and G59.3 are not supported.",
    30: "The G53 G-code command requires either a G0 seek or G1 feed motion mode to be active.",
    31: "There are unused axis words in the block and G80 motion mode cancel is active.",
    32: "A G2 or G3 arc was commanded but there are no XYZ axis words in the selected plane to trace the arc.",
    33: "The motion command has an invalid target (an impossible arc, or a probe target at the current position).",
    34: "A G2 or G3 arc, traced with the radius definition, had a mathematical error when computing the arc geometry.",
    35: "A G2 or G3 arc, traced with the offset definition, is missing the IJK offset word in the selected plane.",
    36: "There are unused, leftover G-code words that aren't used by any command in the block.",
    37: "The G43.1 dynamic tool length offset command cannot apply an offset to an axis other than its configured axis.",
    38: "Tool number greater than max supported value.",
}
ALARMS = {
    1: "Hard limit triggered. Machine position is likely lost due to sudden and immediate halt. Re-homing is highly recommended.",
    2: "G-code motion target exceeds machine travel. Machine position safely retained. Alarm may be unlocked.",
    3: "Reset while in motion. Grbl cannot guarantee position. Lost steps are likely. Re-homing is highly recommended.",
    4: "Probe fail. The probe is not in the expected initial state before starting probe cycle.",
    5: "Probe fail. Probe did not contact the workpiece within the programmed travel for G38.2 and G38.4.",
    6: "Homing fail. Reset during active homing cycle.",
    7: "Homing fail. Safety door was opened during active homing cycle.",
    8: "Homing fail. Cycle failed to clear limit switch when pulling off. Try increasing pull-off setting or check wiring.",
    9: "Homing fail. Could not find limit switch within search distance.",
    10: "Homing fail. On dual axis machines, could not find the second limit switch for self-squaring.",
}


def meaning(kind: str, code: int) -> str:
    table = ERRORS if kind == "error" else ALARMS
    return table.get(code, f"unknown {kind} code {code} (not in GRBL 1.1's table)")


# ---------------------------------------------------------------------------------- replies

@dataclass(frozen=True)
class Status:
    """One `<...>` report: state (Idle Run Hold Jog Alarm Door Check Home Sleep), sub-state,
    work position (mm) and, when $10 enables them, free planner blocks and RX bytes."""
    state: str
    sub: int | None = None
    wpos: tuple[float, float, float] | None = None
    planner_free: int | None = None
    rx_free: int | None = None

    def stopped(self) -> bool:
        """Motion has stopped: hold complete, idle, alarm or check mode."""
        return self.state in ("Idle", "Alarm", "Check", "Sleep") or self.held()

    def held(self) -> bool:
        """A feed hold has taken effect (GRBL 1.1 enters Hold even from Idle) or an alarm
        stopped everything: the position is where the machine stopped."""
        return self.state in ("Alarm", "Sleep") or (self.state in ("Hold", "Door")
                                                   and self.sub == 0)


@dataclass(frozen=True)
class Reply:
    kind: str        # ok error alarm status banner msg setting other
    text: str
    code: int | None = None
    fields: dict = field(default_factory=dict)


_BANNER = re.compile(r"Grbl (\S+) \[.*\]")
_NUM3 = re.compile(r"^-?\d+(\.\d+)?(,-?\d+(\.\d+)?)*$")


def classify(raw: bytes) -> Reply:
    """One reply line; bytes outside printable ASCII (line noise) are dropped first."""
    text = bytes(b for b in raw if 32 <= b < 127).decode("ascii").strip()
    if text == "ok":
        return Reply("ok", text)
    for prefix, kind in (("error:", "error"), ("ALARM:", "alarm")):
        if text.startswith(prefix) and text[len(prefix):].isdigit():
            return Reply(kind, text, int(text[len(prefix):]))
    if text.startswith("<") and text.endswith(">"):
        parts = text[1:-1].split("|")
        fields = {}
        for part in parts[1:]:
            key, _, value = part.partition(":")
            if _NUM3.match(value):
                fields[key] = tuple(float(v) for v in value.split(","))
        return Reply("status", text, fields={"state": parts[0], **fields})
    if _BANNER.fullmatch(text):
        return Reply("banner", text)
    if text.startswith("$") and "=" in text:
        key, _, value = text[1:].partition("=")
        if key.isdigit():
            return Reply("setting", text, int(key), {"value": value})
    if text.startswith("[") and text.endswith("]"):
        return Reply("msg", text)
    return Reply("other", text)


class GrblLink:
    """Talks GRBL over a transport: lines out, classified replies in, status and WCO tracking."""

    def __init__(self, transport: Transport, *, timeouts: Timeouts = Timeouts(),
                 log: Callable[[str], None] = lambda msg: None):
        self.transport, self.timeouts, self.log = transport, timeouts, log
        self._split = LineSplitter()
        self._backlog: deque[Reply] = deque()   # read but not yet handed out
        self._wco = (0.0, 0.0, 0.0)
        self.version: str | None = None
        self.status: Status | None = None
        self.status_time = 0.0
        self.last_rx = time.monotonic()
        self.last_poll = -1e9
        self.noise = 0                 # reply lines that were not GRBL's

    # -- bytes
    def send_line(self, text: str) -> int:
        data = (text + "\n").encode("ascii")
        self.transport.write(data, self.timeouts.write_s)
        return len(data)

    def realtime(self, byte: bytes) -> None:
        self.transport.write(byte, self.timeouts.write_s)

    def poll_status(self) -> float:
        """Send `?` unless one went less than STATUS_PERIOD_S ago; returns seconds to the next."""
        wait = self.last_poll + STATUS_PERIOD_S - time.monotonic()
        if wait <= 0:
            self.realtime(STATUS)
            self.last_poll = time.monotonic()
            return STATUS_PERIOD_S
        return wait

    def next_reply(self, timeout: float) -> Reply | None:
        """The next reply, in order, waiting up to `timeout` s for one; None if none came.
        Status reports update `status` as they are handed out, so state follows the stream."""
        if not self._backlog:
            self._read(timeout)
        if not self._backlog:
            return None
        reply = self._backlog.popleft()
        if reply.kind == "status":
            self._track(reply)
        return reply

    def replies(self, timeout: float) -> list[Reply]:
        """Every reply that is there, or that comes within `timeout` s."""
        out, reply = [], self.next_reply(timeout)
        while reply is not None:
            out.append(reply)
            reply = self.next_reply(0.0)
        return out

    def _read(self, timeout: float) -> None:
        data = self.transport.read(timeout)
        if not data:
            return
        self.last_rx = time.monotonic()
        for raw in self._split.feed(data):
            if not raw.strip():
                continue                       # GRBL puts an empty line before its banner
            reply = classify(raw)
            if reply.kind == "other":
                self.noise += 1
                if reply.text:
                    self.log(f"ignored reply {reply.text!r}")
            else:
                self._backlog.append(reply)

    def _track(self, reply: Reply) -> None:
        f = reply.fields
        if "WCO" in f:
            self._wco = _xyz(f["WCO"])
        wpos = _xyz(f["WPos"]) if "WPos" in f else (
            tuple(m - o for m, o in zip(_xyz(f["MPos"]), self._wco)) if "MPos" in f else None)
        state, _, sub = f["state"].partition(":")
        bf = f.get("Bf")
        self.status = Status(state, int(sub) if sub.isdigit() else None, wpos,
                             int(bf[0]) if bf else None,
                             int(bf[1]) if bf and len(bf) > 1 else None)
        self.status_time = time.monotonic()

    # -- request/response (never during a stream)
    def request(self, line: str, *, timeout: float | None = None) -> list[Reply]:
        """Send one line and wait for its ok (send-and-wait); return the replies before it."""
        self.send_line(line)
        deadline = time.monotonic() + (timeout or self.timeouts.reply_s)
        got: list[Reply] = []
        while time.monotonic() < deadline:
            reply = self.next_reply(0.05)
            if reply is None:
                continue
            if reply.kind == "ok":
                return got
            if reply.kind == "error":
                raise StreamFault(f"GRBL refused {line!r}: error:{reply.code} "
                                  f"({meaning('error', reply.code)})",
                                  text=line, code=f"error:{reply.code}",
                                  meaning=meaning("error", reply.code))
            if reply.kind == "alarm":
                text = meaning("alarm", reply.code)
                raise StreamFault(f"GRBL ALARM:{reply.code} ({text})",
                                  code=f"ALARM:{reply.code}", meaning=text)
            got.append(reply)
        raise DeviceTimeout(f"{self.transport.name}: no ok from GRBL for {line!r} within "
                            f"{timeout or self.timeouts.reply_s:.0f} s")

    def query_status(self, timeout: float = 2.0,
                     on_reply: Callable[[Reply], None] = lambda reply: None) -> Status:
        """A fresh status report (asked again if GRBL drops a `?`, as during a reset); other
        replies meanwhile go to `on_reply`."""
        self.status = None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            reply = self.next_reply(min(self.poll_status(), 0.05))
            if reply is not None and reply.kind != "status":
                on_reply(reply)
            if self.status is not None:
                return self.status
        raise DeviceTimeout(f"{self.transport.name}: no status report from GRBL within "
                            f"{timeout:.1f} s (wrong port or baud rate, or not a GRBL controller?)")

    def wait_banner(self, timeout: float,
                    on_reply: Callable[[Reply], None] = lambda reply: None) -> bool:
        """Wait for GRBL's banner; replies before it go to `on_reply`. False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            reply = self.next_reply(0.05)
            if reply is None:
                continue
            if reply.kind != "banner":
                on_reply(reply)
                continue
            self.version = _BANNER.fullmatch(reply.text).group(1)
            self.log(f"banner {reply.text}")
            self._settle()
            return True
        return False

    def _settle(self, quiet_s: float = 0.05) -> None:
        """Read what follows a banner ([MSG:'$H'|'$X' to unlock], startup lines) until quiet."""
        while True:
            got = self.replies(quiet_s)
            if not got:
                return
            for reply in got:
                self.log(f"after banner: {reply.text}")

    def connect(self, *, allow_alarm: bool = False) -> str:
        """Wait for a banner; if the board did not reboot (DTR untouched), check it is idle and
        soft-reset it into a known state. Returns GRBL's version ('1.1h')."""
        if not self.wait_banner(self.timeouts.banner_s):
            status = self.query_status(min(self.timeouts.reply_s, 2.0))
            if status.state in ("Run", "Hold", "Jog", "Home", "Door"):
                raise DeviceBusy(f"{self.transport.name}: GRBL is busy ({status.state}): another "
                                 f"sender may be running a job; stop it first")
            self.realtime(RESET)
            if not self.wait_banner(self.timeouts.reset_s):
                raise DeviceTimeout(f"{self.transport.name}: GRBL did not answer a soft reset "
                                    f"with its banner within {self.timeouts.reset_s:.1f} s")
        status = self.query_status()
        if status.state == "Alarm" and not allow_alarm:
            tool = f"python -m machines.jobs grbl --port {self.transport.name}"
            raise DeviceBusy(f"{self.transport.name}: GRBL is in alarm (locked): home it "
                             f"(`{tool} --home`), or unlock it (`{tool} --unlock`) only if you "
                             f"know the position is still right")
        return self.version or "?"

    def settings(self) -> dict[int, str]:
        return {r.code: r.fields["value"] for r in self.request("$$") if r.kind == "setting"}

    def write_settings(self, values: dict[int, str]) -> None:
        """Write `$n=value` one at a time, each after the previous ok (EEPROM writes stall GRBL)."""
        for key, value in values.items():
            self.request(f"${key}={value}")
            self.log(f"wrote ${key}={value}")

    def check_settings(self, *, laser_mode: bool) -> dict[int, str]:
        values = self.settings()
        if laser_mode and _num(values.get(32)) != 1:
            raise SettingsMismatch(
                f"GRBL $32={values.get(32, '?')}: laser mode is off, so the laser would stay on "
                f"during G0 moves and at stops; set $32=1 once with `python -m machines.jobs "
                f"grbl --port {self.transport.name} 32=1` (nothing was sent)")
        return values

    def check_mode(self, on: bool) -> None:
        """$C toggles check mode; leaving it soft-resets GRBL (its banner follows)."""
        self.request("$C")
        if not on and not self.wait_banner(self.timeouts.reset_s):
            raise DeviceTimeout(f"{self.transport.name}: no banner after leaving check mode")


def _xyz(values: tuple) -> tuple[float, float, float]:
    return tuple((list(values) + [0.0, 0.0, 0.0])[:3])


def _num(text: str | None) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


# ----------------------------------------------------------------------- the job's G-code

@dataclass(frozen=True)
class Modal:
    """The parser state a resume must restore (units, modes, feed in job units/min, spindle)."""
    units: str = "G21"
    distance: str = "G90"
    plane: str = "G17"
    wcs: str = "G54"
    motion: str = "G0"
    feed: float | None = None
    spindle: str = "M5"
    s: float = 0.0
    coolant: tuple[str, ...] = ()


@dataclass(frozen=True)
class GLine:
    """One line to send: `number` in the file (1-based), its text as sent, the modal state and
    work position (mm) before it, where it ends, and whether it moves or syncs the planner."""
    number: int
    text: str
    modal: Modal
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    motion: str | None = None     # G0 G1 G2 G3 for a line that moves the tool
    sync: bool = False            # GRBL empties the planner before its ok (M3/M4/M5 change, G4, M2)
    dwell_s: float = 0.0


_WORD = re.compile(r"([A-Z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")
_COMMENT = re.compile(r"\([^)]*\)|;.*$")


def strip_line(raw: str) -> str:
    return _COMMENT.sub("", raw).strip()


def prepare_gcode(text: str) -> list[GLine]:
    """The lines of a G-code file to send, with their state; blank and comment-only lines are
    left out (their numbers are kept). Raises LineTooLong before anything is sent."""
    lines, modal, pos, g92 = [], Modal(), (math.nan,) * 3, [0.0, 0.0, 0.0]   # nan: not set yet
    for number, raw in enumerate(text.splitlines(), start=1):
        line = strip_line(raw)
        if not line:
            continue
        kept = len(line.replace(" ", "").replace("\t", ""))     # what GRBL stores of it
        if len(line) > LINE_MAX or kept > LINE_MAX - 1:
            raise LineTooLong(f"line {number}: {len(line)} characters, but GRBL's line buffer "
                              f"holds {LINE_MAX}; split it (nothing was sent)")
        if not line.isascii():
            raise JobError(f"line {number}: non-ASCII characters in {line!r} (nothing was sent)")
        new_modal, end, motion, sync, dwell = _step(line.upper(), modal, pos, g92)
        lines.append(GLine(number, line, modal, pos, end, motion, sync, dwell))
        modal, pos = new_modal, end
    return lines


def _step(line: str, m: Modal, pos: tuple, g92: list) -> tuple:
    """Apply one block to (modal, position): a tolerant reading (GRBL itself is the judge)."""
    words = [(k, float(v)) for k, v in _WORD.findall(line)]
    g_codes = [round(v, 1) for k, v in words if k == "G"]
    m_codes = [int(v) for k, v in words if k == "M"]
    axes = {k: v for k, v in words if k in "XYZ"}
    upd: dict = {}
    for g in g_codes:
        name = f"G{g:g}"
        if g in (0, 1, 2, 3, 80):
            upd["motion"] = name
        elif g in (17, 18, 19):
            upd["plane"] = name
        elif g in (20, 21):
            upd["units"] = name
        elif g in (90, 91):
            upd["distance"] = name
        elif 54 <= g <= 59:
            upd["wcs"] = name
    coolant = set(m.coolant)
    for code in m_codes:
        if code in (3, 4, 5):
            upd["spindle"] = f"M{code}"
        elif code in (7, 8):
            coolant.add(f"M{code}")
        elif code == 9:
            coolant.clear()
    upd["coolant"] = tuple(sorted(coolant))
    for k, v in words:
        if k == "F":
            upd["feed"] = v
        elif k == "S":
            upd["s"] = v
    new = replace(m, **upd)
    if 2 in m_codes or 30 in m_codes:      # program end restores GRBL's defaults
        new = replace(Modal(), feed=new.feed, s=new.s)
    scale = 25.4 if new.units == "G20" else 1.0
    end, motion = list(pos), None
    non_modal = [g for g in g_codes if g in (10, 28, 30, 53, 92, 92.1, 28.1, 30.1)]
    if 92 in non_modal:                    # G92: the current point gets the given coordinates
        for i, a in enumerate("XYZ"):
            if a in axes:
                g92[i] += pos[i] - axes[a] * scale
                end[i] = axes[a] * scale
    elif 92.1 in non_modal:
        end = [p + o for p, o in zip(pos, g92)]
        g92[:] = [0.0, 0.0, 0.0]
    elif non_modal and axes:               # G28/G30/G53 moves: we cannot follow them
        end = [math.nan] * 3
    elif axes and new.motion in ("G0", "G1", "G2", "G3"):
        for i, a in enumerate("XYZ"):
            if a in axes:
                end[i] = axes[a] * scale + (pos[i] if new.distance == "G91" else 0.0)
        if any(not abs(end[i] - pos[i]) <= 1e-9 for i, a in enumerate("XYZ") if a in axes):
            motion = new.motion            # a zero-length move makes no planner block
    dwell = next((v for k, v in words if k == "P"), 0.0) if 4 in g_codes else 0.0
    sync = new.spindle != m.spindle or 4 in g_codes or bool({0, 1, 2, 30} & set(m_codes))
    return new, tuple(end), motion, sync, dwell


def resume_preamble(lines: list[GLine], from_line: int,
                    position: tuple[float, ...] | None = None) -> tuple[int, list[str]]:
    """(index of the first line to send, lines that restore state and position before it).

    The tool goes to `position` (a point part-way along that line, G90 linear moves only) or to
    where the previous line ended, with the laser off, then modes, feed and spindle come back."""
    index = next((i for i, g in enumerate(lines) if g.number >= from_line), None)
    if index is None:
        raise JobError(f"FROM={from_line}: the file has no line to send at or after it")
    first = lines[index]
    m = first.modal
    target = first.start
    if position is not None and first.motion in ("G0", "G1") and m.distance == "G90":
        # axes the job never set (Z of a 2D laser job) stay where they are
        target = tuple(p if not math.isnan(s) else math.nan for p, s in zip(position, first.start))
    if index and all(math.isnan(v) for v in target) and any(g.motion for g in lines[:index]):
        raise JobError(f"FROM={from_line}: the position before that line is unknown "
                       f"(after G28/G30/G53); resume from an earlier line")
    xyz = " ".join(f"{a}{v:.3f}" for a, v in zip("XYZ", target) if not math.isnan(v))
    out = ["M5", f"G21 G90 {m.plane} {m.wcs}"] + ([f"G0 {xyz}"] if xyz else [])
    if m.coolant:
        out.append(" ".join(m.coolant))
    if m.units == "G20":
        out.append("G20")
    if m.feed is not None:
        out.append(f"F{m.feed:g}")
    if m.spindle != "M5":
        out.append(f"{m.spindle} S{m.s:g}")
    out.append(f"{m.distance} {m.motion}")
    return index, out


# --------------------------------------------------------------------------- the streamer


@dataclass
class StreamResult:
    acked: list[int] = field(default_factory=list)              # file lines with their ok
    errors: list[tuple[int, int]] = field(default_factory=list)  # (line, code), check mode
    seconds: float = 0.0           # first byte sent to last ok
    noise: int = 0


class GrblStreamer:
    """Streams prepared lines to GRBL and stops cleanly on any fault.

    counting=True keeps as many lines in GRBL's RX buffer as fit in 127 bytes (character
    counting); counting=False sends a line only after the previous one's ok (send-and-wait).
    In check mode ($C on, see `GrblLink.check_mode`) errors are collected instead of stopping.
    """

    def __init__(self, link: GrblLink, lines: list[GLine], *, start: int = 0,
                 preamble: list[str] = (), counting: bool = True, check: bool = False,
                 on_progress: Callable[[int, int, Status | None], None] = lambda *a: None,
                 on_interrupt: Callable[[], bool] = lambda: False, stop: StopSwitch | None = None,
                 sheet: str | None = None):
        self.link, self.check, self.counting, self.sheet = link, check, counting, sheet
        self.stop = stop
        pre = [GLine(0, text, Modal(), (math.nan,) * 3, (math.nan,) * 3) for text in preamble]
        self.items = pre + list(lines[start:])
        self.total = len(lines) - start
        self.on_progress, self.on_interrupt = on_progress, on_interrupt
        self.result = StreamResult()
        self._inflight: deque[tuple[GLine, int]] = deque()
        self._bytes = 0
        self._acked_moves: list[GLine] = []
        self._done_moves = 0          # acked moves known finished (a sync ok or an Idle report)
        self._acked_at_status = 0     # acked moves when the last status report was read
        self._stopping = False
        self._idle_since: float | None = None
        self._sent_at = 0.0
        self._planner_total = 0
        self._ran_after: tuple[int, int] | None = None

    # -- main loop
    def run(self) -> StreamResult:
        t0 = time.monotonic()
        nxt = 0
        try:
            while nxt < len(self.items) or self._inflight:
                try:
                    if self.stop is not None and self.stop.requested:
                        self._interrupted()
                    nxt = self._fill(nxt)
                    reply = self.link.next_reply(min(self.link.poll_status(), 0.05))
                    while reply is not None:         # one at a time: a fault leaves the rest
                        self._on_reply(reply)
                        reply = self.link.next_reply(0.0)
                    self._watchdog()
                except KeyboardInterrupt:
                    self._interrupted()
            self.result.seconds = time.monotonic() - t0
            while not self.check:
                try:
                    if self.stop is not None and self.stop.requested:
                        self._interrupted()
                    if self._idle_now():
                        break
                except KeyboardInterrupt:
                    self._interrupted()
        except (DeviceDisconnected, DeviceTimeout) as exc:
            if isinstance(exc, DeviceTimeout):
                self._best_effort_stop()
            if exc.resume is None:
                exc.resume = self._resume(self.link.status, None)
            raise
        self.result.noise = self.link.noise
        return self.result

    def _best_effort_stop(self) -> None:
        """A silent controller may still be moving: ask it to hold and reset, without waiting."""
        for byte in (HOLD, RESET):
            try:
                self.link.transport.write(byte, 1.0)
            except MachineError:
                return

    def _fill(self, nxt: int) -> int:
        while nxt < len(self.items):
            size = len(self.items[nxt].text) + 1
            if self.counting and self._bytes + size > RX_BUFFER_BYTES:
                break
            if not self.counting and self._inflight:
                break
            self.link.send_line(self.items[nxt].text)
            self._inflight.append((self.items[nxt], size))
            self._bytes += size
            self._sent_at = time.monotonic()
            nxt += 1
        return nxt

    def _on_reply(self, reply: Reply) -> None:
        if reply.kind in ("ok", "error"):
            if not self._inflight:
                self.link.log(f"unexpected {reply.text} with nothing in flight")
                return
            line, size = self._inflight.popleft()
            self._bytes -= size
            if reply.kind == "error":
                if self.check or self._stopping:
                    self.result.errors.append((line.number, reply.code))
                    return
                self._fault("error", reply.code, line)
            if line.number:
                self.result.acked.append(line.number)
                if line.motion:
                    self._acked_moves.append(line)
                if line.sync:
                    self._done_moves = len(self._acked_moves)
                self.on_progress(len(self.result.acked), self.total, self.link.status)
        elif reply.kind == "alarm":
            if not self._stopping:
                self._fault("alarm", reply.code, None)
        elif reply.kind == "status":
            status = self.link.status
            self._acked_at_status = len(self._acked_moves)
            if status.planner_free is not None:
                self._planner_total = max(self._planner_total, status.planner_free)
            # Idle proves the planner empty only with no line in flight: GRBL can report Idle
            # between planning a block and starting the cycle while it still reads lines.
            if status.state == "Idle" and (not self._inflight or
                                           status.planner_free == self._planner_total):
                self._done_moves = len(self._acked_moves)
            self.on_progress(len(self.result.acked), self.total, status)
        elif reply.kind == "banner" and not self._stopping:
            self._fault("reset", None, None)
        elif reply.kind == "msg":
            self.link.log(reply.text)

    def _watchdog(self) -> None:
        now = time.monotonic()
        if now - self.link.last_rx > self.link.timeouts.reply_s:
            raise DeviceTimeout(f"{self.link.transport.name}: GRBL stopped answering (no reply to "
                                f"status queries for {self.link.timeouts.reply_s:.0f} s)")
        status = self.link.status
        idle = (status is not None and status.state == "Idle" and self._inflight
                and self.link.status_time > self._sent_at)
        if not idle:
            self._idle_since = None
            return
        self._idle_since = self._idle_since or now
        patience = (1.0 if status.rx_free == RX_BUFFER_BYTES + 1 else 3.0)
        if now - self._idle_since > patience + sum(g.dwell_s for g, _ in self._inflight):
            self._fault("lost", None, self._inflight[0][0])

    def _idle_now(self) -> bool:
        """After the last ok: one status poll; True once the planner's moves are done."""
        status = self.link.query_status(self.link.timeouts.reply_s, self._on_reply)
        if status.state == "Idle":
            self._done_moves = len(self._acked_moves)
            return True
        if status.state == "Alarm":
            self._fault("alarm", None, None)
        self.on_progress(len(self.result.acked), self.total, status)
        return False

    # -- stopping
    def _interrupted(self) -> None:
        """Ctrl-C: feed hold at once, then go on (~) or stop cleanly, as `on_interrupt` says."""
        self.link.realtime(HOLD)
        try:
            go_on = self.on_interrupt()
        except KeyboardInterrupt:
            go_on = False
        if go_on:
            if self.stop is not None:
                self.stop.requested = False
            self.link.realtime(START)
            return
        status = self._stop()
        raise Aborted("stopped by the user (feed hold, then soft reset)",
                      resume=self._resume(status, None))

    def _stop(self) -> Status | None:
        """Feed hold, wait until motion has stopped (Hold:0), then soft reset; every reply that
        comes meanwhile is still accounted for. Returns the status at the stop."""
        self._stopping = True
        status = None
        try:
            self.link.realtime(HOLD)
            held_at = time.monotonic()
            deadline = held_at + self.link.timeouts.hold_s
            while time.monotonic() < deadline:
                reply = self.link.next_reply(min(self.link.poll_status(), 0.02))
                if reply is not None:
                    self._on_reply(reply)
                st = self.link.status
                if st is not None and self.link.status_time > held_at and st.held():
                    status = st
                    break
            self.link.realtime(RESET)
            # replies sent before the reset still arrive (and count); then the banner
            if not self.link.wait_banner(self.link.timeouts.reset_s, self._on_reply):
                self.link.log("no banner after the soft reset")
            self._inflight.clear()      # what was still in GRBL's RX buffer is flushed unread
            self._bytes = 0
        except (DeviceTimeout, DeviceDisconnected) as exc:
            self.link.log(f"could not confirm the stop: {exc}")
        return status

    def _fault(self, kind: str, code: int | None, line: GLine | None) -> None:
        status = self._stop() if kind != "reset" else self.link.status
        resume = self._resume(status, line if kind == "error" else None)
        where = line or self._line_at(resume.line)
        ref = (f"line {where.number}: {where.text!r}" if where and where.number else
               f"the resume preamble's {where.text!r}" if where else "the job")
        if kind == "error":
            code_s, text = f"error:{code}", meaning("error", code)
            msg = f"GRBL {code_s} on {ref}: {text.rstrip('.')}. Stopped (feed hold, soft reset)"
            if self._ran_after:
                msg += (f"; GRBL had already run lines {self._ran_after[0]}-{self._ran_after[1]} "
                        f"after it, which will run again")
        elif kind == "alarm":
            code_s = f"ALARM:{code}" if code is not None else "Alarm"
            text = meaning("alarm", code) if code is not None else "GRBL entered the alarm state"
            msg = (f"GRBL {code_s} while running {ref}: {text.rstrip('.')}. Stopped; clear it "
                   f"($H or $X) first")
        elif kind == "reset":
            code_s, text = "reset", "GRBL printed its banner again: it rebooted"
            msg = (f"GRBL reset itself during {ref} (power, a DTR pulse, or the reset button); the "
                   f"planner was lost")
        else:
            code_s, text = "lost ok", "GRBL is idle but lines were never acknowledged"
            msg = (f"GRBL is idle but never acknowledged {ref} (a reply lost to line noise?); "
                   f"stopped")
        raise StreamFault(msg, line=where.number if where else None,
                          text=where.text if where else "", code=code_s, meaning=text,
                          resume=resume)

    # -- where to go on
    def _line_at(self, number: int) -> GLine | None:
        return next((g for g in self.items if g.number == number), None)

    def _resume(self, status: Status | None, error_line: GLine | None) -> Resume:
        """The first line not known to be done, and the point to restart it from.

        Moves that got their ok may still have been waiting in GRBL's planner: the candidates are
        the acked moves after the last one known finished, and the stop position (or, after a
        disconnect, the last reported one) tells which of them it was on."""
        acked = set(self.result.acked)
        first_unacked = next((g.number for g in self.items if g.number and g.number not in acked),
                             None)
        pending = self._acked_moves[self._done_moves:]
        if (status is not None and status.planner_free is not None and self._planner_total
                and status.stopped() and status.state != "Alarm"):
            # GRBL goes on planning (and acking) lines during a hold: the report's planner count
            # covers only the moves acked before it; those acked after it come after them
            at = max(self._done_moves, min(self._acked_at_status, len(self._acked_moves)))
            planned, later = self._acked_moves[self._done_moves:at], self._acked_moves[at:]
            left = max(0, self._planner_total - status.planner_free)   # blocks still planned
            pending = (planned[max(0, len(planned) - left):] if left else []) + later
        line, position = None, None
        if pending:
            line = pending[0].number            # conservative: may redo, never skips
            pos = status.wpos if status is not None else None
            if pos is not None:
                for g in pending:
                    where = _on_segment(pos, g)
                    if where == "end":
                        continue
                    if where is not None:
                        line = g.number
                        if where == "inside":
                            position = pos
                        break
                else:
                    if _on_segment(pos, pending[-1]) == "end":
                        line = None               # every pending move had finished
        if line is None:
            line = first_unacked
        if error_line is not None and error_line.number and (line is None
                                                             or error_line.number < line):
            last_ran = (line - 1 if position is None else line) if line else self.items[-1].number
            if last_ran > error_line.number:
                # GRBL kept running what was in its buffer (the interface docs' "reservation")
                self._ran_after = (error_line.number + 1, last_ran)
            line, position = error_line.number, None       # a refused line ran nothing
        if line is None:     # everything was acknowledged and finished
            line = self.items[-1].number + 1 if self.items else 1
        return Resume(line, position, self.sheet)


def _on_segment(p: tuple, g: GLine) -> str | None:
    """'start', 'end' or 'inside' when point p (mm) lies on the move of g (its chord for arcs)."""
    axes = [i for i in range(3) if not (math.isnan(g.start[i]) or math.isnan(g.end[i]))]
    if not axes or any(math.isnan(p[i]) for i in axes):
        return None     # axes the job never set (Z of a 2D laser job) do not count
    a, b, p = ([v[i] for i in axes] for v in (g.start, g.end, p))
    if math.dist(p, b) <= POSITION_TOL_MM:
        # a straight move only nearly at its end resumes from p: it may re-cut a few
        # hundredths of a millimetre, never skip them
        exact = math.dist(p, b) <= 1e-6
        return "inside" if g.motion in ("G0", "G1") and not exact else "end"
    if math.dist(p, a) <= POSITION_TOL_MM:
        return "start"
    ab = [bi - ai for ai, bi in zip(a, b)]
    t = sum((pi - ai) * c for pi, ai, c in zip(p, a, ab)) / sum(c * c for c in ab)
    closest = [ai + t * c for ai, c in zip(a, ab)]
    if 0.0 < t < 1.0 and math.dist(p, closest) <= POSITION_TOL_MM:
        return "inside" if g.motion in ("G0", "G1") else "start"
    return None
