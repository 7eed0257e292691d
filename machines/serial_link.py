"""Serial transport over pyserial, opened without resetting the device.

An Arduino running GRBL resets when DTR is asserted (the auto-reset capacitor), and a reset
mid-job can fire or stop the laser. Windows lets us open with DTR left off. POSIX asserts DTR
in open(2) when it was off, so we never toggle it ourselves and we clear HUPCL, which keeps DTR
asserted after close: only the first open after a reboot or replug can reset the board (once,
`stty -F PORT -hupcl` avoids even that).
"""
from __future__ import annotations

import errno
import os
import select
import time

import serial
import serial.tools.list_ports

from machines.errors import (DeviceBusy, DeviceDisconnected, DeviceNotFound, DevicePermission,
                             DeviceTimeout)
from machines.profiles import SerialSettings
from machines.transport import Transport

_POSIX = os.name == "posix"


class SerialTransport(Transport):
    """One serial port with the profile's baud rate, framing and flow control."""

    def __init__(self, port: str, settings: SerialSettings):
        self.name = port
        ser = serial.Serial()
        ser.port = port
        ser.baudrate = settings.baudrate
        ser.bytesize = settings.bytesize
        ser.parity = settings.parity
        ser.stopbits = settings.stopbits
        ser.xonxoff = settings.flow_control == "xonxoff"
        ser.rtscts = settings.flow_control == "rtscts"
        ser.timeout = 0            # reads poll; waiting happens in select below
        ser.write_timeout = 0 if _POSIX else 30.0
        if _POSIX:
            ser.exclusive = True   # a second sender on the same port fails clearly, not silently
        if not settings.dtr_on_open and not _POSIX:
            ser.dtr = False        # Windows applies this in the open call itself: no pulse
        try:
            ser.open()
        except (serial.SerialException, OSError) as exc:
            raise _open_error(port, exc) from None
        self._ser = ser
        if _POSIX and not settings.dtr_on_open:
            _clear_hupcl(ser.fileno())
        if settings.dtr_on_open:  # the profile asks for a reset on open
            ser.dtr = False
            time.sleep(0.1)
            ser.dtr = True

    def write_some(self, data: bytes, timeout: float) -> int:
        try:
            if not _POSIX:
                return self._ser.write(data) or 0
            _, ready, _ = select.select([], [self._ser.fileno()], [], max(timeout, 0.0))
            if not ready:
                return 0       # held by XOFF/CTS or a full output queue
            try:
                return os.write(self._ser.fileno(), data)
            except BlockingIOError:
                return 0
        except (serial.SerialException, OSError, ValueError) as exc:
            raise self._gone(exc) from None

    def read(self, timeout: float) -> bytes:
        try:
            if _POSIX:
                ready, _, _ = select.select([self._ser.fileno()], [], [], max(timeout, 0.0))
                return self._ser.read(4096) if ready else b""
            deadline = time.monotonic() + timeout
            while not self._ser.in_waiting and time.monotonic() < deadline:
                time.sleep(0.002)
            return self._ser.read(self._ser.in_waiting or 1)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise self._gone(exc) from None

    def drain(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        try:
            while self._ser.out_waiting:
                if time.monotonic() > deadline:
                    raise DeviceTimeout(f"{self.name}: {self._ser.out_waiting} bytes still "
                                        f"queued after {timeout:g} s (flow control held: paused "
                                        f"or stuck?)")
                time.sleep(0.01)
        except (serial.SerialException, OSError) as exc:
            raise self._gone(exc) from None

    def discard_output(self) -> None:
        """Drop bytes still queued in the host (so close does not wait on a stopped device)."""
        try:
            self._ser.reset_output_buffer()
        except (serial.SerialException, OSError):
            pass

    def close(self) -> None:
        ser = getattr(self, "_ser", None)
        if ser is not None and ser.is_open:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    def _gone(self, exc: Exception) -> DeviceDisconnected:
        return DeviceDisconnected(f"{self.name}: the device went away ({exc}); "
                                  f"check the cable and the power")


def _open_error(port: str, exc: Exception) -> Exception:
    code = getattr(exc, "errno", None)
    if code == errno.ENOENT or "No such file" in str(exc) or "FileNotFound" in str(exc):
        return DeviceNotFound(f"{port}: no such serial port (`make devices` lists the ports)")
    if code == errno.EACCES or "ermission" in str(exc):
        return DevicePermission(
            f"{port}: permission denied; add yourself to the group owning it "
            f"(`sudo usermod -aG dialout $USER`, then log out and in again)")
    if code == errno.EBUSY or "busy" in str(exc).lower() or "exclusively lock" in str(exc):
        return DeviceBusy(f"{port}: in use by another program (close other senders or terminals)")
    return DeviceNotFound(f"{port}: cannot open: {exc}")


def _clear_hupcl(fd: int) -> None:
    import termios
    try:
        attrs = termios.tcgetattr(fd)
        attrs[2] &= ~termios.HUPCL
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except termios.error:
        pass     # not a tty we can configure; nothing to keep


def serial_ports() -> list[str]:
    """One line per serial port: device, description and USB vid:pid when known."""
    lines = []
    for port in sorted(serial.tools.list_ports.comports(), key=lambda p: p.device):
        ids = f" [{port.vid:04x}:{port.pid:04x}]" if port.vid is not None else ""
        desc = port.description if port.description and port.description != "n/a" else ""
        lines.append(f"{port.device}  {desc}{ids}".rstrip())
    return lines
