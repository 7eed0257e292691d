"""GRBL streaming against the simulated controller behind a pty (real pyserial, real tty)."""
from __future__ import annotations

import contextlib
import math
import time
from dataclasses import replace

import pytest

from machines.errors import (Aborted, DeviceDisconnected, DeviceTimeout, LineTooLong, Resume,
                             SettingsMismatch, StreamFault)
from machines.grbl import (ALARMS, ERRORS, RX_BUFFER_BYTES, GrblLink, GrblStreamer, classify,
                           prepare_gcode, resume_preamble)
from machines.serial_link import SerialTransport
from machines.sim.grbl import Faults, GrblSim
from machines.transport import StopSwitch
from tests.stream_fixtures import (no_leaks,  # noqa: F401 (autouse)
                                   FAST, gcode_job, gcode_path, long_gcode_job, profile,
                                   same_path, sim_path, uncovered)

LASER = profile("grbl_laser")


@contextlib.contextmanager
def session(timeouts=FAST, **sim_args):
    sim_args.setdefault("time_scale", 0.02)
    with GrblSim(**sim_args) as sim:
        with SerialTransport(sim.path, LASER.transport) as transport:
            yield sim, GrblLink(transport, timeouts=timeouts)


def job_lines(sim) -> list[str]:
    return [text for text, reply in sim.replies if reply == "ok" and not text.startswith("$")]


def streamed(result, lines) -> list[str]:
    by_number = {g.number: g.text for g in lines}
    return [by_number[n] for n in result.acked]


@pytest.mark.parametrize("counting", [True, False], ids=["char-counting", "send-and-wait"])
def test_tool_path_and_acks_match_the_job(counting):
    text = gcode_job()
    lines = prepare_gcode(text)
    with session() as (sim, link):
        link.connect()
        link.check_settings(laser_mode=True)
        result = GrblStreamer(link, lines, counting=counting).run()
    assert same_path(sim_path(sim.moves), gcode_path(text))
    assert job_lines(sim) == streamed(result, lines) == [g.text for g in lines]
    assert sim.overflows == 0 and sim.crs == 0          # lines end in LF alone
    assert sim.max_rx <= RX_BUFFER_BYTES
    if counting:
        assert sim.max_rx > 80          # the RX buffer was really used


def test_naive_streaming_overflows_the_simulated_rx_buffer():
    """The simulator keeps GRBL's limit: writing a job in one go loses bytes."""
    text = long_gcode_job(60)
    with session() as (sim, link):
        link.connect()
        link.transport.write(text.encode(), 5.0)
        deadline = time.monotonic() + 5
        while sim.received < len(text) - sim.overflows and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
    assert sim.overflows > 0


def test_status_polls_at_most_five_times_a_second():
    lines = prepare_gcode(long_gcode_job(150, feed=600.0))
    with session(time_scale=0.2) as (sim, link):
        sent, write = [], link.transport.write

        def spy(data, timeout):
            if data == b"?":
                sent.append(time.monotonic())
            return write(data, timeout)
        link.transport.write = spy
        link.connect()
        GrblStreamer(link, lines).run()
    gaps = [b - a for a, b in zip(sent, sent[1:])]
    assert len(gaps) >= 3 and min(gaps) >= 0.2 and len(sim.status_queries) == len(sent)


def test_line_over_80_characters_is_refused_before_sending():
    long = "G1 X1.000 Y2.000 " + "(" + "x" * 70 + ")"
    prepare_gcode(long)                                # comments do not count
    with pytest.raises(LineTooLong, match="line 2"):
        prepare_gcode("G21\nG1 X1 Y1" + " " * 3 + "F" + "1" * 75)
    longest, too_long = "G4P0." + "0" * 74, "G4P0." + "0" * 75   # 79 and 80 characters
    prepare_gcode(longest)
    with pytest.raises(LineTooLong):
        prepare_gcode(too_long)                         # GRBL keeps 79: error:11
    with session() as (sim, link):                      # the simulator agrees
        link.connect()
        link.request(longest)
        link.send_line(too_long)
        assert link.next_reply(2.0).text == "error:11"


def test_laser_mode_off_is_refused_before_any_gcode():
    with session(settings={32: "0"}) as (sim, link):
        link.connect()
        with pytest.raises(SettingsMismatch, match=r"\$32=1"):
            link.check_settings(laser_mode=True)
    assert job_lines(sim) == []


def test_settings_are_written_one_at_a_time():
    with session() as (sim, link):
        link.connect()
        link.write_settings({32: "1", 30: "1000", 11: "0.020"})
        assert link.settings()[11] == "0.020"
        assert sim.eeprom_lost == 0
        link.transport.write(b"$11=0.030\n$12=0.003\n", 1.0)      # back to back: the AVR drops
        time.sleep(0.2)
    assert sim.eeprom_lost > 0 and sim.settings[12] == "0.002"


def run_fault(sim_args, text=None, timeouts=FAST):
    """Stream a job into a fault: (exception, lines, host's acked, sim's ok'd, moves)."""
    text = text or gcode_job()
    lines = prepare_gcode(text)
    with session(timeouts, **sim_args) as (sim, link):
        link.connect()
        streamer = GrblStreamer(link, lines)
        with pytest.raises(Exception) as info:
            streamer.run()
        return info.value, lines, streamed(streamer.result, lines), job_lines(sim), list(sim.moves)


def resume_run(lines, resume: Resume):
    """A fresh controller, the resume preamble, then the rest of the job; its moves."""
    with session() as (sim, link):
        link.connect()
        start, pre = resume_preamble(lines, resume.line, resume.position)
        GrblStreamer(link, lines, start=start, preamble=pre).run()
        return list(sim.moves)


def test_error_on_a_line_stops_reports_and_resumes_exactly():
    text = gcode_job()
    bad = [g for g in prepare_gcode(text) if g.motion == "G1"][40]
    exc, lines, acked, oked, moves = run_fault({"faults": Faults(error_on={bad.text: 33})}, text)
    assert isinstance(exc, StreamFault) and exc.exit_code == 4
    assert exc.line == bad.number and exc.text == bad.text and exc.code == "error:33"
    assert exc.meaning == ERRORS[33] and ERRORS[33].rstrip(".") in str(exc)
    assert exc.resume.line <= bad.number and f"FROM={exc.resume.line}" in str(exc)
    assert acked == oked and bad.text not in acked
    more = resume_run(lines, exc.resume)
    assert not uncovered(gcode_path(text), sim_path(moves + more))
    after = {g.text for g in lines if g.number > bad.number}
    if any(m.line in after for m in moves):
        # GRBL ran on through its buffer before the hold: said so, and those lines run again
        assert "had already run lines" in str(exc)
    else:      # nothing was cut twice: the cut length equals the job's
        assert cut_length(moves + more) == pytest.approx(cut_length_job(text), abs=1e-3)


def cut_length(moves) -> float:
    return sum(math.dist(m.start, m.end) for m in moves if m.power > 0 and m.kind == "G1")


def cut_length_job(text) -> float:
    return sum(math.dist(s, e) for k, s, e, p in gcode_path(text) if p > 0 and k == "G1")


def test_a_bad_line_gets_grbls_own_error_code():
    text = gcode_job(bad_line="G1 X10 Y10 Q5")
    exc, *_ = run_fault({}, text)
    assert exc.code == "error:20" and "Q5" in exc.text and exc.meaning == ERRORS[20]


def test_alarm_stops_reports_meaning_and_resumes_after_unlock():
    text = gcode_job()
    target = [g for g in prepare_gcode(text) if g.motion == "G1"][40]
    lines = prepare_gcode(text)
    with session(faults=Faults(alarm_on={target.text: 1})) as (sim, link):
        link.connect()
        with pytest.raises(StreamFault) as info:
            GrblStreamer(link, lines).run()
        exc = info.value
        assert exc.code == "ALARM:1" and exc.meaning == ALARMS[1] and "Re-homing" in str(exc)
        assert exc.resume.line == target.number and exc.line == target.number
        link.request("$X")                     # the operator re-homes or unlocks
        sim.faults.alarm_on.clear()
        start, pre = resume_preamble(lines, exc.resume.line, exc.resume.position)
        GrblStreamer(link, lines, start=start, preamble=pre).run()
        moves = list(sim.moves)
    assert not uncovered(gcode_path(text), sim_path(moves))
    assert cut_length(moves) == pytest.approx(cut_length_job(text), abs=1e-3)


def test_disconnect_mid_job_is_resumable_without_gaps():
    text = gcode_job()
    target = [g for g in prepare_gcode(text) if g.motion == "G1"][35]
    exc, lines, acked, oked, moves = run_fault({"faults": Faults(disconnect_on=target.text)}, text)
    assert isinstance(exc, DeviceDisconnected) and exc.exit_code == 5
    assert "went away" in str(exc) and exc.resume.line <= target.number
    assert acked == oked
    more = resume_run(lines, exc.resume)
    assert not uncovered(gcode_path(text), sim_path(moves + more))


def test_silent_controller_times_out_with_a_resume_point():
    text = gcode_job()
    target = [g for g in prepare_gcode(text) if g.motion == "G1"][20]
    exc, lines, acked, oked, moves = run_fault({"faults": Faults(hang_on=target.text)}, text,
                                               replace(FAST, reply_s=1.0))
    assert isinstance(exc, DeviceTimeout) and exc.exit_code == 5
    assert "stopped answering" in str(exc) and exc.resume.line <= target.number
    assert acked == oked
    more = resume_run(lines, exc.resume)
    assert not uncovered(gcode_path(text), sim_path(moves + more))


def test_a_device_that_never_answers_gives_a_clear_timeout():
    with session(replace(FAST, reply_s=1.0), faults=Faults(mute=True)) as (sim, link):
        with pytest.raises(DeviceTimeout, match="wrong port or baud rate"):
            link.connect()


def test_garbage_in_replies_is_ignored():
    text = gcode_job()
    lines = prepare_gcode(text)
    with session(faults=Faults(garbage_every=3, seed=7)) as (sim, link):
        link.connect()
        result = GrblStreamer(link, lines).run()
    assert same_path(sim_path(sim.moves), gcode_path(text))
    assert streamed(result, lines) == job_lines(sim)
    assert result.noise > 0


def test_slow_controller_never_overflows():
    text = gcode_job()
    lines = prepare_gcode(text)
    with session(line_delay_s=0.01) as (sim, link):
        link.connect()
        GrblStreamer(link, lines).run()
    assert same_path(sim_path(sim.moves), gcode_path(text)) and sim.overflows == 0


def test_feed_hold_and_resume_keep_the_path():
    text = gcode_job()
    lines = prepare_gcode(text)
    stop = StopSwitch()
    with session(time_scale=0.03) as (sim, link):
        link.connect()

        def progress(done, total, status):
            if done == 30:
                stop.requested = True
        GrblStreamer(link, lines, stop=stop, on_progress=progress, on_interrupt=lambda: True).run()
        assert "hold" in sim.events and "resume" in sim.events
    assert same_path(sim_path(sim.moves), gcode_path(text))


def test_abort_stops_cleanly_and_resumes_from_the_hold_point():
    text = gcode_job()
    lines = prepare_gcode(text)
    stop = StopSwitch()
    with session(time_scale=0.03) as (sim, link):
        link.connect()

        def progress(done, total, status):
            if done == 40:
                stop.requested = True
        with pytest.raises(Aborted) as info:
            GrblStreamer(link, lines, stop=stop, on_progress=progress).run()
        assert "reset in motion" not in sim.events      # held first, so no ALARM:3
        resume = info.value.resume
        start, pre = resume_preamble(lines, resume.line, resume.position)
        GrblStreamer(link, lines, start=start, preamble=pre).run()
        moves = list(sim.moves)
    assert info.value.exit_code == 130
    assert not uncovered(gcode_path(text), sim_path(moves))
    assert cut_length(moves) == pytest.approx(cut_length_job(text), abs=1e-3)


def test_check_mode_reports_errors_without_moving():
    text = gcode_job(bad_line="G1 X10 Y10 Q5")
    lines = prepare_gcode(text)
    with session() as (sim, link):
        link.connect()
        link.check_mode(True)
        result = GrblStreamer(link, lines, check=True).run()
        link.check_mode(False)
        assert link.query_status().state == "Idle"
    bad = next(g for g in lines if "Q5" in g.text)
    assert result.errors == [(bad.number, 20)] and sim.moves == []


def test_unexpected_banner_is_a_reset_fault():
    lines = prepare_gcode(long_gcode_job(200, feed=600.0))
    with session(time_scale=0.5) as (sim, link):
        link.connect()

        def progress(done, total, status):
            if done == 50:
                sim._soft_reset()        # the reset button, or a DTR pulse
        with pytest.raises(StreamFault, match="[Rr]eset") as info:
            GrblStreamer(link, lines, on_progress=progress).run()
    assert info.value.resume.line <= 55


def test_reply_classification():
    assert classify(b"\xff\x00ok").kind == "ok"
    assert classify(b"error:22").code == 22
    status = classify(b"<Hold:0|MPos:1.000,2.000,0.000|Bf:15,128|FS:0,0>")
    assert status.fields["Bf"] == (15.0, 128.0)
    assert classify(b"Grbl 1.1h ['$' for help]").kind == "banner"
    assert classify(b"#@!").kind == "other"


def test_resume_preamble_restores_state_and_position():
    lines = prepare_gcode("G21 G90\nG0 X10 Y10\nM4 S700\nG1 X20 Y10 F500\nG1 X20 Y20\nM5\n")
    start, pre = resume_preamble(lines, 5, (20.0, 15.0, 0.0))
    assert lines[start].number == 5
    assert pre == ["M5", "G21 G90 G17 G54", "G0 X20.000 Y15.000", "F500", "M4 S700", "G90 G1"]
    start, pre = resume_preamble(lines, 4)
    assert "G0 X10.000 Y10.000" in pre


def test_a_stop_near_the_end_of_a_move_resumes_on_that_move():
    """A status position within the tolerance of a straight move's end, but not at it, resumes
    from that position on the same move (a few hundredths re-cut), never from the next move
    (which would skip them); exactly at the end, or on an arc, the move counts as done."""
    from machines.grbl import POSITION_TOL_MM, GLine, Modal, _on_segment
    nan = math.nan
    g1 = GLine(7, "G1 X10 Y0", Modal(), (0.0, 0.0, nan), (10.0, 0.0, nan), motion="G1")
    arc = replace(g1, text="G2 X10 Y0 I5 J0", motion="G2")
    near = (10.0 - 0.5 * POSITION_TOL_MM, 0.0, 0.0)
    assert _on_segment(near, g1) == "inside"
    assert _on_segment((10.0, 0.0, 0.0), g1) == "end"
    assert _on_segment(near, arc) == "end"
    assert _on_segment((5.0, 0.0, 0.0), g1) == "inside"
    assert _on_segment((0.005, 0.0, 0.0), g1) == "start"
    assert _on_segment((5.0, 1.0, 0.0), g1) is None
