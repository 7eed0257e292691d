"""USB cutters (GPGL, CAMM-GL) through pyusb with a fake backend."""
from __future__ import annotations

import pytest
import usb.backend.libusb0
import usb.backend.libusb1
import usb.backend.openusb

from machines.errors import (BackendMissing, DeviceDisconnected, DeviceNotFound, DevicePermission,
                             DeviceTimeout, StreamFault)
from machines.hpgl_stream import split_hpgl
from machines.sim.usb import FakeCutter, FakeUsbBackend
from machines.usb_cutter import UsbCutterStreamer, resume_preamble, split_gpgl, split_long
from machines.usb_link import UsbTransport, find_device, list_usb
from tests.stream_fixtures import (no_leaks,  # noqa: F401 (autouse)
                                   FAST, gpgl_job, gpgl_path, hpgl_job, hpgl_path, profile,
                                   strokes, uncovered_strokes)

SILHOUETTE = profile("silhouette_usb")
ROLAND = profile("roland_camm")


def stream(cutter, data: bytes, prof=SILHOUETTE, **kw):
    with UsbTransport(prof.transport, backend=FakeUsbBackend(cutter)) as t:
        cmds = split_gpgl(data) if prof.dialect == "gpgl" else split_hpgl(data)
        return UsbCutterStreamer(t, cmds, prof, timeouts=FAST, **kw).run()


class Recorder(FakeCutter):
    """Keeps every bulk OUT write."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.writes = []

    def write(self, data, timeout_ms):
        if data not in (b"\x1b\x05", b"\x1b.O"):
            self.writes.append(data)
        return super().write(data, timeout_ms)


def test_gpgl_tool_path_chunks_and_readiness():
    data = gpgl_job()
    with Recorder(time_scale=0.01) as cutter:
        result = stream(cutter, data)
    assert strokes(cutter.machine.strokes) == gpgl_path(data)
    assert cutter.machine.errors == []
    assert all(len(w) <= 1024 for w in cutter.writes)
    assert all(w.endswith(b"\x03") or w.startswith(b"\x1b") for w in cutter.writes)  # whole
    assert b"".join(cutter.writes) == data
    assert cutter.writes_while_busy == 0            # each chunk went to a ready cutter
    assert result.confirmed == len(split_gpgl(data)) and result.polls > len(cutter.writes)


def test_kernel_driver_is_given_back():
    with FakeCutter() as cutter:
        with UsbTransport(SILHOUETTE.transport, backend=FakeUsbBackend(cutter)):
            assert not cutter.kernel_driver and cutter.claimed
        assert cutter.kernel_driver and not cutter.claimed


def test_a_move_longer_than_a_chunk_is_split_between_points():
    data = gpgl_job(parts=1, long_draw=200)
    assert max(len(c) for c in split_gpgl(data)) > 1024
    with Recorder(time_scale=0.001) as cutter:
        stream(cutter, data)
    assert all(len(w) <= 1024 for w in cutter.writes)
    assert strokes(cutter.machine.strokes) == gpgl_path(data)
    long_pd = b"PD" + b",".join([b"1234"] * 60) + b";"
    pieces = split_long(long_pd, 100, "hpgl")
    assert all(len(p) <= 100 for p in pieces) and b"".join(pieces).count(b"1234") == 60


def test_camm_gl_tool_path():
    text = hpgl_job()
    with FakeCutter(vendor_id=0x0BD7, product_id=0x8009, dialect="camm_gl",
                    time_scale=0.01) as cutter:
        result = stream(cutter, text.encode(), ROLAND)
    assert strokes(cutter.machine.strokes) == hpgl_path(text)
    assert result.confirmed == len(split_hpgl(text.encode()))


def test_no_media_is_a_clear_fault():
    with FakeCutter(no_media=True) as cutter, pytest.raises(StreamFault, match="no media") as info:
        stream(cutter, gpgl_job())
    assert info.value.exit_code == 4 and info.value.resume.line == 1


def test_missing_device_names_the_fix():
    with pytest.raises(DeviceNotFound, match="make devices"):
        find_device(0x0B4D, [0x1137], backend=FakeUsbBackend())


def test_permission_problem_gives_the_udev_rule():
    with FakeCutter(permission_denied=True) as cutter:
        with pytest.raises(DevicePermission) as info:
            UsbTransport(SILHOUETTE.transport, backend=FakeUsbBackend(cutter))
    text = str(info.value)
    assert 'ATTR{idVendor}=="0b4d"' in text and "udevadm" in text and "plugdev" in text
    assert info.value.exit_code == 3


def test_missing_libusb_gives_the_install_hint(monkeypatch):
    for module in (usb.backend.libusb1, usb.backend.libusb0, usb.backend.openusb):
        monkeypatch.setattr(module, "get_backend", lambda *a, **k: None)
    with pytest.raises(BackendMissing, match="libusb-1.0"):
        find_device(0x0B4D, [0x1137])
    with pytest.raises(BackendMissing):
        list_usb([("silhouette_usb", 0x0B4D, [0x1137])])


def test_disconnect_resumes_after_the_last_confirmed_chunk():
    data = gpgl_job(parts=8)
    cmds = split_gpgl(data)
    with FakeCutter(time_scale=0.001, disconnect_after=9) as cutter:
        with pytest.raises(DeviceDisconnected) as info:
            stream(cutter, data)
        first = strokes(cutter.machine.strokes)
        done = len(cutter.machine.commands)
    resume = info.value.resume
    assert resume.line <= done + 1 and info.value.exit_code == 5
    with FakeCutter(time_scale=0.001) as cutter:
        with UsbTransport(SILHOUETTE.transport, backend=FakeUsbBackend(cutter)) as t:
            UsbCutterStreamer(t, cmds, SILHOUETTE, start=resume.line - 1, timeouts=FAST,
                              preamble=resume_preamble(cmds, resume.line - 1, "gpgl")).run()
        second = strokes(cutter.machine.strokes)
    assert not uncovered_strokes(gpgl_path(data), first + second)
    # what is cut twice is at most what the cutter ran of the chunk it never confirmed
    redone = len([s for s in first + second if s[0]]) - len([s for s in gpgl_path(data) if s[0]])
    in_flight = gpgl_path(b"".join(cmds[resume.line - 1:done]))
    assert 0 <= redone <= len([s for s in in_flight if s[0]])


def test_silent_cutter_times_out():
    slow = profile("silhouette_usb", timeout_s=0.2)
    with FakeCutter(mute=True) as cutter, pytest.raises(DeviceTimeout, match="ESC ENQ"):
        stream(cutter, gpgl_job(), slow)


def test_garbage_in_status_replies_is_ignored():
    data = gpgl_job()
    with FakeCutter(garbage=True, time_scale=0.001) as cutter:
        stream(cutter, data)
    assert strokes(cutter.machine.strokes) == gpgl_path(data)


def test_list_usb_finds_known_cutters():
    with FakeCutter() as cutter:
        lines = list_usb([("silhouette_usb", 0x0B4D, [0x1137])], backend=FakeUsbBackend(cutter))
    assert len(lines) == 1 and "0b4d:1137" in lines[0] and "silhouette_usb" in lines[0]
