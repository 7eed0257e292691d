"""`machines.jobs.cut` / `devices` (what `make cut` and `make devices` run) on job folders."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

import machines.jobs as jobs
from machines.grbl import ERRORS
from machines.sim.grbl import Faults, GrblSim
from machines.sim.plotter import PlotterSim
from machines.sim.usb import FakeCutter, FakeUsbBackend
from tests.stream_fixtures import (no_leaks,  # noqa: F401 (autouse)
                                   FAST, gcode_job, gcode_path, gpgl_job, gpgl_path, hpgl_job,
                                   sim_path, strokes, uncovered, write_job)

ARGS = dict(port=None, usb=None, sheet=None, all_sheets=False, from_line=None, dry_run=False,
            machine=None, interactive=False)


def run_cut(job, **kw):
    return jobs.cut(str(job), **{**ARGS, "timeouts": FAST, **kw})


@pytest.fixture
def grbl():
    with GrblSim(time_scale=0.01) as sim:
        yield sim


def test_one_sheet_job_streams_logs_and_reports(tmp_path, grbl, capsys):
    text = gcode_job()
    job = write_job(tmp_path / "hood", "grbl_laser", [("gcode", text)])
    assert run_cut(job, port=grbl.path) == 0
    assert sim_path(grbl.moves) and not uncovered(gcode_path(text), sim_path(grbl.moves))
    err = capsys.readouterr().err
    assert "sheet_01.gcode" in err and "lines acknowledged" in err
    log = (job / "cut.log").read_text()
    assert "GRBL 1.1h" in log and "machine=grbl_laser" in log


def test_a_sheet_file_works_as_the_job(tmp_path, grbl):
    job = write_job(tmp_path / "j", "grbl_laser", [("gcode", gcode_job(parts=1))])
    assert run_cut(job / "sheets" / "sheet_01.gcode", port=grbl.path) == 0
    assert grbl.moves


def test_several_sheets_need_a_choice_when_not_on_a_terminal(tmp_path, capsys):
    job = write_job(tmp_path / "j", "grbl_laser", [("gcode", gcode_job(parts=1))] * 2)
    assert run_cut(job, port="/dev/null") == 2
    err = capsys.readouterr().err
    assert "SHEET=n" in err and "ALL=1" in err
    assert run_cut(job, port="/dev/null", from_line=3) == 2
    assert "FROM=3 needs SHEET=n" in capsys.readouterr().err


def test_all_sheets_and_one_sheet(tmp_path, grbl):
    one, two = gcode_job(parts=1), gcode_job(parts=2)
    job = write_job(tmp_path / "j", "grbl_laser", [("gcode", one), ("gcode", two)])
    assert run_cut(job, port=grbl.path, sheet=2) == 0
    assert len(grbl.moves) == len(gcode_path(two))
    grbl.moves.clear()
    assert run_cut(job, port=grbl.path, all_sheets=True) == 0
    assert len(grbl.moves) == len(gcode_path(one)) + len(gcode_path(two))


def test_asks_before_each_next_sheet_on_a_terminal(tmp_path, grbl, monkeypatch):
    asked = []
    monkeypatch.setattr(jobs, "_ask", lambda prompt: asked.append(prompt) or "s")
    job = write_job(tmp_path / "j", "grbl_laser", [("gcode", gcode_job(parts=1))] * 3)
    assert run_cut(job, port=grbl.path, interactive=True) == 0
    assert len(asked) == 2 and "sheet 2/3" in asked[0]        # sheets 2 and 3 skipped
    assert len(grbl.moves) == len(gcode_path(gcode_job(parts=1)))


def test_machine_comes_from_the_report_or_the_argument(tmp_path, capsys):
    job = write_job(tmp_path / "j", None, [("gcode", gcode_job(parts=1))])
    assert run_cut(job, port="/dev/null") == 2
    assert "MACHINE=" in capsys.readouterr().err
    assert run_cut(job, port="/dev/null", machine="grbl_laser", dry_run=True) == 3   # no such port


def test_fault_writes_a_resume_state_and_from_resumes(tmp_path, capsys):
    text = gcode_job()
    job = write_job(tmp_path / "j", "grbl_laser", [("gcode", text)])
    bad = [line for line in text.splitlines() if line.startswith("G1")][25]
    with GrblSim(time_scale=0.02, faults=Faults(error_on={bad: 22})) as sim:
        assert run_cut(job, port=sim.path) == 4
        first = list(sim.moves)
    err = capsys.readouterr().err
    assert "error:22" in err and ERRORS[22] in err and "FROM=" in err
    state = json.loads((job / "cut.resume.json").read_text())
    assert state["sheet"] == "sheet_01.gcode" and state["line"] >= 1
    with GrblSim(time_scale=0.02) as sim:
        assert run_cut(job, port=sim.path, from_line=state["line"]) == 0
        second = list(sim.moves)
    assert not uncovered(gcode_path(text), sim_path(first + second))
    assert not (job / "cut.resume.json").exists()


def test_line_too_long_sends_nothing(tmp_path, grbl, capsys):
    job = write_job(tmp_path / "j", "grbl_laser", [("gcode", "G21\nG1 X1 Y1 F" + "9" * 90 + "\n")])
    assert run_cut(job, port=grbl.path) == 2
    assert "line 2" in capsys.readouterr().err and grbl.received == 0


def test_dry_run_uses_check_mode(tmp_path, grbl, capsys):
    job = write_job(tmp_path / "j", "grbl_laser", [("gcode", gcode_job(bad_line="G1 X10 Y10 Q5"))])
    assert run_cut(job, port=grbl.path, dry_run=True) == 4
    err = capsys.readouterr().err
    assert "error:20" in err and ERRORS[20] in err and grbl.moves == []


def test_hpgl_job_over_serial_and_its_dry_run(tmp_path, capsys):
    text = hpgl_job(parts=2)
    job = write_job(tmp_path / "j", "graphtec_hpgl", [("hpgl", text)])
    assert run_cut(job, dry_run=True) == 0
    assert "nothing sent" in capsys.readouterr().err
    with PlotterSim(baudrate=9600, time_scale=0.01) as sim:
        assert run_cut(job, port=sim.path) == 0
    assert sim.machine.strokes and sim.machine.errors == []


def test_usb_job_with_the_profiles_ids(tmp_path):
    data = gpgl_job(parts=2)
    job = write_job(tmp_path / "j", "silhouette_usb", [("gpgl", data)])
    with FakeCutter(time_scale=0.001) as cutter:
        assert run_cut(job, usb_backend=FakeUsbBackend(cutter)) == 0
        assert run_cut(job, usb="0b4d:1137", usb_backend=FakeUsbBackend(cutter)) == 0
    assert strokes(cutter.machine.strokes) == gpgl_path(data) * 2
    assert run_cut(job, port="/dev/ttyUSB0") == 2              # a USB cutter has no PORT


def test_devices_lists_ports_and_usb_cutters():
    with FakeCutter() as cutter:
        text = jobs.devices(usb_backend=FakeUsbBackend(cutter))
    assert text.startswith("serial ports:") and "silhouette_usb" in text and "0b4d:1137" in text


def test_module_entry_point_runs():
    done = subprocess.run([sys.executable, "-m", "machines.jobs", "cut", "--help"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "--from" in done.stdout


def test_alarmed_grbl_is_refused_then_unlocked_with_the_grbl_command(tmp_path, capsys):
    job = write_job(tmp_path / "j", "grbl_laser", [("gcode", gcode_job(parts=1))])
    with GrblSim(time_scale=0.01) as sim:
        sim._alarm(1)                                   # a limit switch tripped earlier
        sim._soft_reset()
        assert run_cut(job, port=sim.path) == 3
        assert "--unlock" in capsys.readouterr().err and sim.moves == []
        assert jobs.grbl_command(sim.path, settings={32: "1"}, unlock=True, timeouts=FAST) == 0
        assert run_cut(job, port=sim.path) == 0
    assert sim.moves


def test_progress_bar_shows_lines_percent_and_eta():
    import io
    from machines.progress import Progress
    out = io.StringIO()
    bar = Progress("sheet_01.gcode", stream=out, tty=True)
    for done in range(0, 101, 10):
        bar(done, 100, None)
        bar._drawn = 0.0                   # as if 0.1 s had passed between updates
    line = bar.finish("100 lines acknowledged")
    text = out.getvalue()
    assert "[" + "#" * 24 + "] 100/100 100.0%" in text and "ETA" in text
    assert line.startswith("sheet_01.gcode: 100 lines acknowledged in ")
