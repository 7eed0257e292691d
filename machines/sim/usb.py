"""A fake pyusb backend with a simulated USB cutter (GPGL, or CAMM-GL) behind bulk endpoints.

`usb.core.find(backend=FakeUsbBackend(cutter))` finds it like a real one. Units: GPGL 20 per mm,
"M y,x" / "D y,x,..." (y first, as the Silhouette protocol has it), commands end in ETX 0x03;
ESC ENQ (1b 05) asks for status, answered at once with "0\\x03" ready, "1\\x03" moving or
"2\\x03" no media. CAMM-GL: HPGL commands, ESC . O answers the extended status (8: buffer
empty, 0: busy, 32: no media) as a number and CR. Writes that do not fit the input buffer are
NAKed until they do (USB bulk flow control), so a write can time out but never overflows.
"""
from __future__ import annotations

import errno
import math
import random
import threading
import time
from types import SimpleNamespace

import usb.backend
import usb.core

from machines.sim.plotter import HpglMachine, Stroke, take_command

ETX, ESC = b"\x03", b"\x1b"
STATUS_GPGL, STATUS_CAMM = b"\x1b\x05", b"\x1b.O"
EP_OUT, EP_IN = 0x01, 0x82
GPGL_UNITS_PER_MM = 20.0


class GpglMachine:
    """The GPGL interpreter: knife up moves (M) and cuts (D), settings, strokes as (x, y)."""

    SETTINGS = {"FN", "TB", "FX", "!", "FC", "TG", "FE", "FY", "FU", "L", "\\", "Z", "&", "FO",
                "SO", "FM", "FF", "FG", "FA"}

    def __init__(self, *, travel_mm_s: float = 100.0):
        self.at, self.speed_cm_s, self.travel_mm_s = (0.0, 0.0), 5.0, travel_mm_s
        self.strokes: list[Stroke] = []
        self.errors: list[str] = []
        self.commands: list[bytes] = []

    def execute(self, cmd: bytes) -> tuple[float, bytes | None]:
        self.commands.append(cmd)
        if cmd.startswith(ESC):
            return (0.05 if cmd == b"\x1b\x04" else 0.0), None      # ESC EOT: initialise
        text = cmd.rstrip(ETX).decode("latin-1").strip()
        name = text[0] if text[:1] in ("M", "D", "!", "L", "\\", "Z", "&") else text[:2]
        body = text[len(name):]
        if name in ("M", "D"):
            try:
                vals = [float(v) for v in body.split(",")]
            except ValueError:
                self.errors.append(f"bad coordinates in {text!r}")
                return 0.0, None
            if len(vals) % 2 or not vals or (name == "M" and len(vals) != 2):
                self.errors.append(f"bad coordinate count in {text!r}")
                return 0.0, None
            seconds = 0.0
            for y, x in zip(vals[0::2], vals[1::2]):
                self.strokes.append(Stroke(name == "D", self.at, (x, y)))
                mm = math.dist(self.at, (x, y)) / GPGL_UNITS_PER_MM
                seconds += mm / (self.speed_cm_s * 10.0 if name == "D" else self.travel_mm_s)
                self.at = (x, y)
            return seconds, None
        if text == "H":                                 # home: knife up to the origin
            self.strokes.append(Stroke(False, self.at, (0.0, 0.0)))
            self.at = (0.0, 0.0)
            return 0.1, None
        if name == "!" and body.split(",")[0].strip().isdigit():
            self.speed_cm_s = float(body.split(",")[0])
        if name in self.SETTINGS:
            return 0.0, None
        self.errors.append(f"unknown command {text!r}")
        return 0.0, None


def take_gpgl(buf: bytearray) -> bytes | None:
    """The first complete GPGL command (through its ETX, or an ESC pair), else None."""
    while buf[:1] in (b"\r", b"\n", b" "):
        del buf[:1]
    if not buf:
        return None
    if buf[:1] == ESC:
        if len(buf) < 2:
            return None
        cmd = bytes(buf[:2])
        del buf[:2]
        return cmd
    end = buf.find(ETX)
    if end < 0:
        return None
    cmd = bytes(buf[:end + 1])
    del buf[:end + 1]
    return cmd


class FakeCutter:
    """A USB cutter: input buffer, an interpreter thread, status answers, faults."""

    def __init__(self, *, vendor_id: int = 0x0B4D, product_id: int = 0x1137, dialect: str = "gpgl",
                 buffer_bytes: int = 4096, time_scale: float = 1.0, no_media: bool = False,
                 mute: bool = False, garbage: bool = False, disconnect_after: int | None = None,
                 permission_denied: bool = False, kernel_driver: bool = True, seed: int = 0):
        self.vendor_id, self.product_id, self.dialect = vendor_id, product_id, dialect
        self.buffer_bytes, self.time_scale = buffer_bytes, time_scale
        self.no_media, self.mute, self.garbage = no_media, mute, garbage
        self.disconnect_after, self.permission_denied = disconnect_after, permission_denied
        self.kernel_driver = kernel_driver
        self.machine = GpglMachine() if dialect == "gpgl" else HpglMachine(model="GX-24")
        self.configuration = 1
        self.claimed = False
        self.connected = True
        self.largest_write = 0
        self.status_queries = 0
        self.writes_while_busy = 0
        self._rng = random.Random(seed)
        self._buf, self._out = bytearray(), bytearray()
        self._busy = False
        self._cond = threading.Condition()
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="fake-cutter", daemon=True)
        self._thread.start()

    # -- bulk endpoints
    def write(self, data: bytes, timeout_ms: int) -> int:
        self._check()
        if data in (STATUS_GPGL, STATUS_CAMM):
            self._answer_status()
            return len(data)
        deadline = time.monotonic() + timeout_ms / 1000.0
        with self._cond:
            while len(self._buf) + len(data) > self.buffer_bytes:     # NAK until room
                if time.monotonic() >= deadline:
                    raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)
                self._cond.wait(0.01)
            self.writes_while_busy += bool(self._buf or self._busy)
            self.largest_write = max(self.largest_write, len(data))
            self._buf += data
            self._cond.notify_all()
        return len(data)

    def read(self, size: int, timeout_ms: int) -> bytes:
        self._check()
        deadline = time.monotonic() + timeout_ms / 1000.0
        with self._cond:
            while not self._out:
                if time.monotonic() >= deadline:
                    raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)
                self._cond.wait(0.005)
            data = bytes(self._out[:size])
            del self._out[:size]
            return data

    def _check(self) -> None:
        if not self.connected:
            raise usb.core.USBError("No such device (it may have been disconnected)", -4,
                                    errno.ENODEV)

    def _answer_status(self) -> None:
        self.status_queries += 1
        if self.mute:
            return
        with self._cond:
            busy = bool(self._buf) or self._busy
            if self.dialect == "gpgl":
                answer = b"2\x03" if self.no_media else (b"1\x03" if busy else b"0\x03")
            else:
                answer = b"32\r" if self.no_media else (b"0\r" if busy else b"8\r")
            if self.garbage:
                answer = bytes(self._rng.randint(0x80, 0xFF) for _ in range(2)) + answer
            self._out += answer
            self._cond.notify_all()

    # -- the interpreter
    def _loop(self) -> None:
        done = 0
        take = take_gpgl if self.dialect == "gpgl" else take_command
        while self._running:
            with self._cond:
                cmd = take(self._buf) if self.connected else None
                if cmd is None:
                    self._cond.wait(0.01)
                    continue
                self._busy = True
                self._cond.notify_all()
            seconds, _ = self.machine.execute(cmd)
            time.sleep(seconds * self.time_scale)
            done += 1
            with self._cond:
                self._busy = False
                self._cond.notify_all()
            if self.disconnect_after is not None and done >= self.disconnect_after:
                self.connected = False

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5)

    def __enter__(self) -> "FakeCutter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FakeUsbBackend(usb.backend.IBackend):
    """pyusb's backend interface over FakeCutter objects (one configuration, one interface,
    bulk OUT 0x01 and IN 0x82, 64-byte packets)."""

    def __init__(self, *cutters: FakeCutter):
        self.cutters = list(cutters)

    def enumerate_devices(self):
        return [c for c in self.cutters if c.connected]

    def get_device_descriptor(self, dev):
        return SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0,
            bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=dev.vendor_id, idProduct=dev.product_id,
            bcdDevice=0x0100, iManufacturer=0, iProduct=0, iSerialNumber=0, bNumConfigurations=1,
            address=self.cutters.index(dev) + 2, bus=1, port_number=1, port_numbers=(1,), speed=2)

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(config)
        return SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=32, bNumInterfaces=1,
                               bConfigurationValue=1, iConfiguration=0, bmAttributes=0xC0,
                               bMaxPower=50, extra_descriptors=b"")

    def get_interface_descriptor(self, dev, intf, alt, config):
        if intf != 0 or alt != 0 or config != 0:
            raise IndexError((intf, alt, config))
        return SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=0,
                               bAlternateSetting=0, bNumEndpoints=2, bInterfaceClass=7,
                               bInterfaceSubClass=1, bInterfaceProtocol=2, iInterface=0,
                               extra_descriptors=b"")

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if ep not in (0, 1):
            raise IndexError(ep)
        return SimpleNamespace(bLength=7, bDescriptorType=5, bEndpointAddress=(EP_OUT, EP_IN)[ep],
                               bmAttributes=0x02, wMaxPacketSize=64, bInterval=0, bRefresh=0,
                               bSynchAddress=0, extra_descriptors=b"")

    def open_device(self, dev):
        if dev.permission_denied:
            raise usb.core.USBError("Access denied (insufficient permissions)", -3, errno.EACCES)
        return dev

    def close_device(self, dev_handle):
        pass

    def set_configuration(self, dev_handle, config_value):
        dev_handle.configuration = config_value

    def get_configuration(self, dev_handle):
        return dev_handle.configuration

    def claim_interface(self, dev_handle, intf):
        if dev_handle.kernel_driver:
            raise usb.core.USBError("Resource busy", -6, errno.EBUSY)
        dev_handle.claimed = True

    def release_interface(self, dev_handle, intf):
        dev_handle.claimed = False

    def is_kernel_driver_active(self, dev_handle, intf):
        return dev_handle.kernel_driver

    def detach_kernel_driver(self, dev_handle, intf):
        dev_handle.kernel_driver = False

    def attach_kernel_driver(self, dev_handle, intf):
        dev_handle.kernel_driver = True

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        return dev_handle.write(bytes(data), timeout)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        data = dev_handle.read(len(buff), timeout)
        buff[:len(data)] = type(buff)(buff.typecode, data)
        return len(data)

    def clear_halt(self, dev_handle, ep):
        pass
