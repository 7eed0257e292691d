"""USB transport over pyusb: find the cutter by vendor/product id, claim one interface, bulk I/O.

Hobby cutters enumerate as USB printers, so on Linux the `usblp` driver often holds the interface;
we detach it while cutting and give it back on close. A missing libusb, a missing device or a
permission problem becomes one clear message with the fix, never a traceback.
"""
from __future__ import annotations

import errno

import usb.core
import usb.util

from machines.errors import (BackendMissing, DeviceBusy, DeviceDisconnected, DeviceNotFound,
                             DevicePermission)
from machines.profiles import UsbSettings
from machines.transport import Transport

LIBUSB_HINT = ("libusb-1.0 is missing: install it (Debian/Ubuntu `sudo apt-get install "
               "libusb-1.0-0`, Fedora `sudo dnf install libusb1`, macOS `brew install libusb`), "
               "or run `make setup`")


def udev_hint(vendor_id: int) -> str:
    return (f"permission denied on the USB device; allow your user with a udev rule: "
            f"echo 'SUBSYSTEM==\"usb\", ATTR{{idVendor}}==\"{vendor_id:04x}\", MODE=\"0660\", "
            f"GROUP=\"plugdev\"' | sudo tee /etc/udev/rules.d/60-cutter.rules && "
            f"sudo udevadm control --reload-rules && sudo udevadm trigger; then "
            f"`sudo usermod -aG plugdev $USER` and log in again (or replug the cutter)")


def parse_usb_id(text: str) -> tuple[int, int | None]:
    """'0b4d:1137' -> (0x0b4d, 0x1137); '0b4d' -> (0x0b4d, None). Hex, as lsusb prints them."""
    vid, _, pid = text.partition(":")
    try:
        return int(vid, 16), (int(pid, 16) if pid else None)
    except ValueError:
        raise DeviceNotFound(f"USB={text!r}: expected vid:pid in hex, e.g. USB=0b4d:1137") from None


def find_device(vendor_id: int, product_ids: list[int], *, backend=None) -> usb.core.Device:
    """The first connected device with `vendor_id` and one of `product_ids`."""
    try:
        for pid in product_ids:
            dev = usb.core.find(idVendor=vendor_id, idProduct=pid, backend=backend)
            if dev is not None:
                return dev
    except usb.core.NoBackendError:
        raise BackendMissing(LIBUSB_HINT) from None
    except usb.core.USBError as exc:
        raise _usb_error(exc, vendor_id) from None
    pids = ", ".join(f"{p:04x}" for p in product_ids)
    raise DeviceNotFound(f"no USB device {vendor_id:04x}:[{pids}] connected: check the cable and "
                         f"that the cutter is on (`make devices` lists what is connected)")


class UsbTransport(Transport):
    """Bulk OUT/IN endpoints of one interface of the device."""

    def __init__(self, settings: UsbSettings, *, vendor_id: int | None = None,
                 product_ids: list[int] | None = None, backend=None):
        self._vid = settings.vendor_id if vendor_id is None else vendor_id
        self._dev = find_device(self._vid, product_ids or settings.product_ids, backend=backend)
        self._intf = settings.interface
        self._detached = False
        self.name = f"usb {self._vid:04x}:{self._dev.idProduct:04x}"
        try:
            self._claim()
        except usb.core.USBError as exc:
            usb.util.dispose_resources(self._dev)
            raise _usb_error(exc, self._vid) from None

    def _claim(self) -> None:
        dev = self._dev
        try:
            if dev.is_kernel_driver_active(self._intf):
                dev.detach_kernel_driver(self._intf)
                self._detached = True
        except NotImplementedError:
            pass       # not on this OS: nothing holds the interface
        try:
            cfg = dev.get_active_configuration()
        except usb.core.USBError:
            dev.set_configuration()
            cfg = dev.get_active_configuration()
        intf = cfg[(self._intf, 0)]
        usb.util.claim_interface(dev, self._intf)

        def bulk(direction):
            return lambda ep: (
                usb.util.endpoint_direction(ep.bEndpointAddress) == direction
                and usb.util.endpoint_type(ep.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK)
        self._out = usb.util.find_descriptor(intf, custom_match=bulk(usb.util.ENDPOINT_OUT))
        self._in = usb.util.find_descriptor(intf, custom_match=bulk(usb.util.ENDPOINT_IN))
        if self._out is None:
            raise DeviceNotFound(f"{self.name}: interface {self._intf} has no bulk OUT endpoint")

    def write_some(self, data: bytes, timeout: float) -> int:
        try:
            return self._out.write(data, timeout=max(1, int(timeout * 1000)))
        except usb.core.USBTimeoutError:
            return 0
        except usb.core.USBError as exc:
            raise _usb_error(exc, self._vid) from None

    def read(self, timeout: float) -> bytes:
        if self._in is None:
            return b""
        try:
            data = self._in.read(self._in.wMaxPacketSize or 64, timeout=max(1, int(timeout * 1000)))
            return bytes(data)
        except usb.core.USBTimeoutError:
            return b""
        except usb.core.USBError as exc:
            raise _usb_error(exc, self._vid) from None

    def close(self) -> None:
        dev, self._dev = getattr(self, "_dev", None), None
        if dev is None:
            return
        try:
            usb.util.release_interface(dev, self._intf)
            if self._detached:
                dev.attach_kernel_driver(self._intf)
        except (usb.core.USBError, NotImplementedError):
            pass
        usb.util.dispose_resources(dev)


def _usb_error(exc: usb.core.USBError, vendor_id: int) -> Exception:
    code = exc.errno
    if code == errno.EACCES:
        return DevicePermission(udev_hint(vendor_id))
    if code == errno.EBUSY:
        return DeviceBusy("the USB cutter is claimed by another program (close the vendor's "
                          "software or other senders)")
    if code in (errno.ENODEV, errno.EIO, errno.EPIPE, errno.ENOENT):
        return DeviceDisconnected(f"the USB cutter went away ({exc}); check the cable and the "
                                  f"power")
    return DeviceDisconnected(f"USB error: {exc}")


def list_usb(known: list[tuple[str, int, list[int]]], *, backend=None) -> list[str]:
    """One line per connected device matching a (profile name, vendor id, product ids) entry."""
    lines = []
    try:
        for name, vid, pids in known:
            for dev in usb.core.find(find_all=True, idVendor=vid, backend=backend):
                if dev.idProduct in pids:
                    ids = f"{vid:04x}:{dev.idProduct:04x}"
                    lines.append(f"usb {ids}  bus {dev.bus} address {dev.address}  -> profile "
                                 f"{name} (USB={ids})")
    except usb.core.NoBackendError:
        raise BackendMissing(LIBUSB_HINT) from None
    return lines
