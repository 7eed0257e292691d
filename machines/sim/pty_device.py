"""Plumbing shared by the simulated serial devices: the wire between a host and a device model.

The device sits behind a pseudo-terminal (os.openpty), so pyserial opens a real tty path, or
behind a socket pair (`SimTransport`, the in-process simulated transport). Either way the wire
is paced like a UART: every byte takes 10 bit times at the baud rate in each direction, plus a
fixed latency for the USB-serial bridge. Flow control is the host's own: XON/XOFF from the
device stop a pty's writer in the kernel when the host enabled IXON (pyserial xonxoff=True);
"CTS low" stops the wire when the host enabled CRTSCTS; a host that ignores either keeps
sending, and the device model sees the overflow, as a real one would.
"""
from __future__ import annotations

import os
import select
import socket
import termios
import threading
import time
import tty
from collections import deque

from machines.errors import DeviceDisconnected
from machines.transport import Transport

XON, XOFF = 0x11, 0x13


class SimDevice:
    """Base of the device models. Subclasses implement `on_byte` and call `send`."""

    def __init__(self, *, baudrate: int = 115200, latency_s: float = 0.0, slack_bytes: int = 16):
        self.baudrate = baudrate
        self.byte_s = 10.0 / baudrate
        self.latency_s = latency_s
        self.slack_bytes = slack_bytes    # bytes a host UART still sends after XOFF / CTS low
        self.path: str | None = None
        self.running = False
        self.connected = False
        self._fd: int | None = None
        self._keep: list[int] = []        # fds to close at the end (the pty's slave copy)
        self._threads: list[threading.Thread] = []
        self._tx: deque[tuple] = deque()      # (time it may leave, bytes, on_sent)
        self._tx_cond = threading.Condition()
        self._held = False
        self._slack = 0
        self._host_flow = "none"
        self.received = 0                 # bytes that came over the wire
        self.tx_lost = 0                  # bytes to a host that did not read them

    # -- for the device models
    def on_byte(self, byte: int) -> None:
        raise NotImplementedError

    def on_start(self) -> None:
        """Called once the wire is up (a power-on banner goes here)."""

    def send(self, data: bytes, on_sent=None) -> None:
        """Queue bytes to the host; they leave at the baud rate after the latency, and
        `on_sent()` runs once they are written to the host's end."""
        with self._tx_cond:
            self._tx.append((time.monotonic() + self.latency_s, bytes(data), on_sent))
            self._tx_cond.notify()

    def send_now(self, data: bytes) -> None:
        """Bytes that jump the queue (XON/XOFF)."""
        try:
            if self._fd is not None:
                os.write(self._fd, data)
        except OSError:
            pass

    def host_flow(self) -> str:
        """The flow control the host enabled on its end: 'xonxoff', 'rtscts' or 'none'."""
        if self.path is None:
            return self._host_flow
        try:
            iflag, _, cflag, *_ = termios.tcgetattr(self._fd)
        except (termios.error, OSError, TypeError):
            return "none"
        if iflag & termios.IXON:
            return "xonxoff"
        return "rtscts" if cflag & termios.CRTSCTS else "none"

    def hold_rx(self, held: bool) -> None:
        """The host was told to stop (XOFF honoured, or CTS low): after `slack_bytes` more
        bytes nothing arrives until released."""
        self._held, self._slack = held, self.slack_bytes

    def spawn(self, target, name: str) -> None:
        thread = threading.Thread(target=self._guard(target), name=name, daemon=True)
        self._threads.append(thread)
        thread.start()

    # -- lifecycle
    def open(self) -> str:
        """Start behind a pty; returns the tty path for pyserial."""
        master, slave = os.openpty()
        tty.setraw(slave)
        self._fd, self._keep, self.path = master, [slave], os.ttyname(slave)
        self._start()
        return self.path

    def transport(self, flow: str = "none") -> "SimTransport":
        """Start behind a socket pair; returns the host's end as a Transport."""
        host, dev = socket.socketpair()
        self._fd, self._keep, self._host_flow = dev.detach(), [], flow
        self._start()
        return SimTransport(host, flow=flow, name=f"sim:{type(self).__name__}")

    def _start(self) -> None:
        os.set_blocking(self._fd, False)
        self.running = self.connected = True
        self.spawn(self._rx_loop, "sim-rx")
        self.spawn(self._tx_loop, "sim-tx")
        self.on_start()

    def pull_cable(self, grace_s: float = 0.05) -> None:
        """A fault: replies already on their way get through, then the cable goes."""
        deadline = time.monotonic() + 1.0
        with self._tx_cond:
            while self._tx and time.monotonic() < deadline:
                self._tx_cond.wait(0.01)
        time.sleep(grace_s)                       # the host reads what it was sent
        self.disconnect()

    def disconnect(self) -> None:
        """The cable is pulled: the host's next read or write fails."""
        if not self.connected:
            return
        self.connected = False
        for fd in [self._fd, *self._keep]:
            try:
                os.close(fd)
            except (OSError, TypeError):
                pass
        self._keep = []

    def close(self) -> None:
        self.running = False
        with self._tx_cond:
            self._tx_cond.notify_all()
        self.disconnect()
        for thread in self._threads:
            thread.join(timeout=5)

    def __enter__(self) -> "SimDevice":
        if not self.running:
            self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the wire
    def _guard(self, target):
        def run():
            try:
                target()
            except OSError:
                pass        # the fd went away: disconnected
        return run

    def _rx_loop(self) -> None:
        pending: deque[list] = deque()      # [time it may arrive, bytearray] read from the fd
        clock = 0.0                         # when the last byte finished arriving
        while self.running and self.connected:
            size = sum(len(b) for _, b in pending)
            if not self._held and size < 256:
                ready, _, _ = select.select([self._fd], [], [], 0 if pending else 0.02)
                if ready:
                    try:
                        data = os.read(self._fd, 256 - size)
                    except BlockingIOError:
                        data = None
                    if data == b"":
                        return                  # the host's end is gone (socket pair)
                    if data:
                        pending.append([time.monotonic() + self.latency_s, bytearray(data)])
            now, delivered = time.monotonic(), False
            while pending and not (self._held and self._slack <= 0):
                clock = max(clock, pending[0][0] - self.byte_s)
                if clock + self.byte_s > now:
                    break
                clock += self.byte_s
                chunk = pending[0][1]
                byte = chunk.pop(0)
                if not chunk:
                    pending.popleft()
                if self._held:
                    self._slack -= 1
                self.received += 1
                delivered = True
                self.on_byte(byte)
            if pending and not delivered:
                wait = clock + self.byte_s - now if not self._held else 0.002
                time.sleep(min(max(wait, 0.0), 0.002))

    def _tx_loop(self) -> None:
        clock = 0.0
        while self.running:
            with self._tx_cond:
                while self.running and not self._tx:
                    self._tx_cond.wait(0.05)
                if not self.running:
                    return
                ready_at, data, on_sent = self._tx[0]
            clock = max(clock, ready_at) + len(data) * self.byte_s
            delay = clock - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with self._tx_cond:
                self._tx.popleft()
                if self.connected:
                    try:
                        os.write(self._fd, data)      # a host that does not read loses replies
                        if on_sent is not None:
                            on_sent()
                    except BlockingIOError:
                        self.tx_lost += len(data)
                self._tx_cond.notify_all()


class SimTransport(Transport):
    """The simulated transport: the host's end of a socket pair to a device model. XON/XOFF
    (when `flow` says so) is handled here, as a tty's IXON would."""

    def __init__(self, sock: socket.socket, *, flow: str = "none", name: str = "sim"):
        self._sock, self._flow, self.name = sock, flow, name
        self._sock.setblocking(False)
        self._stopped = False
        self._inbox = bytearray()

    def _pull(self, timeout: float) -> None:
        ready, _, _ = select.select([self._sock], [], [], max(timeout, 0.0))
        if not ready:
            return
        try:
            data = self._sock.recv(4096)
        except BlockingIOError:
            return
        except OSError as exc:
            raise DeviceDisconnected(f"{self.name}: the device went away ({exc})") from None
        if not data:
            raise DeviceDisconnected(f"{self.name}: the device went away")
        if self._flow == "xonxoff":
            for byte in data:
                if byte in (XON, XOFF):
                    self._stopped = byte == XOFF
                else:
                    self._inbox.append(byte)
        else:
            self._inbox += data

    def read(self, timeout: float) -> bytes:
        if not self._inbox:
            self._pull(timeout)
        data, self._inbox = bytes(self._inbox), bytearray()
        return data

    def write_some(self, data: bytes, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while self._stopped and time.monotonic() < deadline:
            self._pull(min(0.01, deadline - time.monotonic()))
        if self._stopped:
            return 0
        _, ready, _ = select.select([], [self._sock], [], max(deadline - time.monotonic(), 0.0))
        if not ready:
            return 0
        try:
            return self._sock.send(data[:256])
        except BlockingIOError:
            return 0
        except OSError as exc:
            raise DeviceDisconnected(f"{self.name}: the device went away ({exc})") from None

    def close(self) -> None:
        self._sock.close()
