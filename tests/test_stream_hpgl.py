"""HPGL streaming to the simulated plotter-cutter behind a pty."""
from __future__ import annotations

import contextlib
from dataclasses import replace

import pytest

from machines.errors import Aborted, DeviceDisconnected, DeviceTimeout
from machines.hpgl_stream import HpglStreamer, resume_preamble, split_hpgl
from machines.serial_link import SerialTransport
from machines.sim.plotter import PlotterFaults, PlotterSim
from machines.transport import StopSwitch
from tests.stream_fixtures import (no_leaks,  # noqa: F401 (autouse)
                                   FAST, hpgl_job, hpgl_path, profile, strokes,
                                   uncovered_strokes)

BAUD = 115200


def graphtec(flow="xonxoff", **kw):
    return profile("graphtec_hpgl", baudrate=BAUD, flow_control=flow, **kw)


@contextlib.contextmanager
def session(prof, **sim_args):
    sim_args.setdefault("time_scale", 0.02)
    sim_args.setdefault("handshake", prof.transport.flow_control)
    with PlotterSim(baudrate=BAUD, **sim_args) as sim:
        with SerialTransport(sim.path, prof.transport) as transport:
            yield sim, transport


def sent_bytes(text: str) -> int:
    """What a silent plotter receives: the job and the one OS; probing it."""
    return len(b"".join(split_hpgl(text.encode()))) + len(b"OS;")


def job_commands(sim) -> list[bytes]:
    return [c for c in sim.machine.commands if c not in (b"OS;",)]


def test_split_keeps_commands_and_labels():
    cmds = split_hpgl(b"IN;\nSP1;PU10,20;\r\nPD30,40,50,60;LBa;b\x03PU0,0;")
    assert cmds == [b"IN;", b"SP1;", b"PU10,20;", b"PD30,40,50,60;", b"LBa;b\x03", b"PU0,0;"]


@pytest.mark.parametrize("one_line", [False, True], ids=["line-per-command", "one-line"])
def test_tool_path_and_confirmations_match_the_job(one_line):
    text = hpgl_job(one_line=one_line)
    prof = graphtec()
    with session(prof) as (sim, t):
        result = HpglStreamer(t, split_hpgl(text.encode()), prof, timeouts=FAST).run()
    assert strokes(sim.machine.strokes) == hpgl_path(text)
    assert result.answers and result.confirmed == len(split_hpgl(text.encode()))
    assert job_commands(sim) == split_hpgl(text.encode())
    assert sim.machine.errors == [] and sim.overflows == 0
    assert sim.machine.labels == ["strip 1"]


@pytest.mark.parametrize("flow", ["xonxoff", "rtscts"])
def test_slow_plotter_is_held_back_by_flow_control(flow):
    """A small buffer and slow cutting: the handshake must stop the host, nothing is lost.
    (The simulated plotter needs a whole command in its buffer: 400 bytes hold the longest.)"""
    text = hpgl_job(parts=3)
    prof = graphtec(flow, chunk_bytes=128)
    with session(prof, buffer_bytes=400, time_scale=0.5, mute=True) as (sim, t):
        result = HpglStreamer(t, split_hpgl(text.encode()), prof, timeouts=FAST).run()
        assert sim.wait_idle(10, sent_bytes(text))
    assert not result.answers
    assert (sim.xoffs if flow == "xonxoff" else sim.cts_drops) > 0
    assert sim.overflows == 0 and strokes(sim.machine.strokes) == hpgl_path(text)


def test_plotter_without_flow_control_is_paced_by_confirmations():
    text = hpgl_job(parts=3)
    prof = graphtec("none", chunk_bytes=128)
    with session(prof, buffer_bytes=400, time_scale=0.5) as (sim, t):
        HpglStreamer(t, split_hpgl(text.encode()), prof, timeouts=FAST).run()
    assert sim.overflows == 0 and strokes(sim.machine.strokes) == hpgl_path(text)


def test_silent_plotter_without_flow_control_is_paced_by_time():
    text = hpgl_job(parts=2)
    prof = graphtec("none", chunk_bytes=128)
    # the estimate uses the profile's speeds; this plotter is four times faster than that
    with session(prof, buffer_bytes=400, time_scale=0.25, mute=True) as (sim, t):
        HpglStreamer(t, split_hpgl(text.encode()), prof, timeouts=FAST).run()
        assert sim.wait_idle(10, sent_bytes(text))
    assert sim.overflows == 0 and strokes(sim.machine.strokes) == hpgl_path(text)


def test_unpaced_host_overflows_the_simulated_plotter():
    """The simulator is honest: a host that ignores the plotter loses data (the short job)."""
    text = hpgl_job(parts=3)
    prof = graphtec("none")
    with session(prof, buffer_bytes=400, time_scale=0.5, mute=True) as (sim, t):
        t.write(text.encode(), 5.0)
        assert sim.wait_idle(10, len(text))
    assert sim.overflows > 0 and strokes(sim.machine.strokes) != hpgl_path(text)


def test_disconnect_is_resumable_without_gaps():
    text = hpgl_job(parts=5)
    cmds = split_hpgl(text.encode())
    prof = graphtec(chunk_bytes=64)
    with session(prof, faults=PlotterFaults(disconnect_after=9)) as (sim, t):
        with pytest.raises(DeviceDisconnected) as info:
            HpglStreamer(t, cmds, prof, timeouts=FAST).run()
        first = strokes(sim.machine.strokes)
    resume = info.value.resume
    assert info.value.exit_code == 5 and f"FROM={resume.line}" in str(info.value)
    assert 1 < resume.line <= 9
    with session(prof) as (sim, t):
        HpglStreamer(t, cmds, prof, start=resume.line - 1, timeouts=FAST,
                     preamble=resume_preamble(cmds, resume.line - 1)).run()
        second = strokes(sim.machine.strokes)
    assert not uncovered_strokes(hpgl_path(text), first + second)


def test_stuck_plotter_times_out():
    """XOFF for good: once the host's own buffers are full (a pty holds ~64 KiB) the write
    times out with a clear message."""
    text = hpgl_job(parts=500)
    prof = graphtec(chunk_bytes=256)
    with session(prof, faults=PlotterFaults(stall_after=4), mute=True) as (sim, t):
        with pytest.raises(DeviceTimeout, match="flow control held") as info:
            HpglStreamer(t, split_hpgl(text.encode()), prof,
                         timeouts=replace(FAST, write_s=0.5)).run()
        t.discard_output()
    assert info.value.exit_code == 5 and info.value.resume.line >= 1


def test_plotter_that_stops_answering_times_out():
    text = hpgl_job(parts=6)
    prof = graphtec(chunk_bytes=128)
    with session(prof, faults=PlotterFaults(stall_after=6)) as (sim, t):
        with pytest.raises(DeviceTimeout, match="stopped answering") as info:
            HpglStreamer(t, split_hpgl(text.encode()), prof,
                         timeouts=replace(FAST, move_s=0.5)).run()
        t.discard_output()
    assert info.value.resume.line <= 7


def test_garbage_around_answers_is_ignored():
    text = hpgl_job()
    prof = graphtec()
    with session(prof, faults=PlotterFaults(garbage=True)) as (sim, t):
        result = HpglStreamer(t, split_hpgl(text.encode()), prof, timeouts=FAST).run()
    assert result.confirmed == len(split_hpgl(text.encode()))
    assert strokes(sim.machine.strokes) == hpgl_path(text)


def test_clean_stop_lifts_the_knife_and_resumes_exactly():
    text = hpgl_job(parts=5)
    cmds = split_hpgl(text.encode())
    prof = graphtec(chunk_bytes=64)
    stop = StopSwitch()

    def progress(done, total, status):
        if done >= 6:
            stop.requested = True
    with session(prof) as (sim, t):
        with pytest.raises(Aborted) as info:
            HpglStreamer(t, cmds, prof, timeouts=FAST, stop=stop, on_progress=progress).run()
        assert sim.machine.commands[-2:] == [b"PU;", b"OS;"] and not sim.machine.down
        first = strokes(sim.machine.strokes)
        resume = info.value.resume
        HpglStreamer(t, cmds, prof, start=resume.line - 1, confirm=True,
                     preamble=resume_preamble(cmds, resume.line - 1), timeouts=FAST).run()
        both = strokes(sim.machine.strokes)
    cuts = [s for s in both if s[0]]
    assert sorted(cuts) == sorted(s for s in hpgl_path(text) if s[0])     # each cut exactly once
    assert first == both[:len(first)]


def test_resume_preamble_restores_settings_position_and_pen():
    cmds = split_hpgl(b"IN;SP1;VS20;PU100,100;PD200,100;PR;PD0,50;OS;")
    assert resume_preamble(cmds, 6) == [b"IN;", b"SP1;", b"VS20;", b"PU;", b"PA200,100;",
                                        b"PR;", b"PD;"]
    assert resume_preamble(cmds, 7)[4] == b"PA200,150;"
