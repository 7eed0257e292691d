"""`make cut` and `make devices`: stream a job's sheets to a cutter or laser, list devices.

    python -m machines.jobs cut out/hood --port /dev/ttyUSB0 [--sheet 2 | --all] [--from 120]
    python -m machines.jobs cut out/hood --usb 0b4d:1137        (or no --usb: the profile's ids)
    python -m machines.jobs cut out/hood --port sim             (a simulated device, for a try)
    python -m machines.jobs devices
    python -m machines.jobs grbl --port /dev/ttyUSB0 32=1       (GRBL settings, one at a time;
                                                                --home, --unlock after an alarm)

A job is a folder written by the output stage (<job>/sheets/sheet_NN.<ext>, <job>/report.json
whose "machine" names the profile) or one sheet's file. Lines are the file's lines for G-code
and its commands for HPGL, CAMM-GL and GPGL, numbered from 1; FROM=n starts at line n after
restoring the machine's state. Progress goes to stderr, a log to <job>/cut.log, and after a
fault <job>/cut.resume.json says where to go on.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from contextlib import ExitStack
from pathlib import Path

from machines.errors import JobError, MachineError, Resume, StreamFault
from machines.profiles import PROFILES_DIR, MachineProfile, ProfileError, UsbSettings, load_profile
from machines.progress import JobLog, Progress
from machines.transport import StopSwitch, Timeouts

EXTENSIONS = {"gcode": (".gcode", ".nc", ".gc"), "hpgl": (".hpgl", ".plt"),
              "camm_gl": (".hpgl", ".plt", ".camm"), "gpgl": (".gpgl",)}


# ------------------------------------------------------------------------ the job

def job_folder(job: Path) -> Path:
    if job.is_dir():
        return job
    return job.parent.parent if job.parent.name == "sheets" else job.parent


def pick_profile(folder: Path, machine: str | None) -> MachineProfile:
    """The profile named by report.json's "machine" key, else by `machine`."""
    name = None
    report = folder / "report.json"
    if report.is_file():
        try:
            value = json.loads(report.read_text(encoding="utf-8")).get("machine")
        except (OSError, ValueError, AttributeError) as exc:
            raise JobError(f"{report}: not readable JSON ({exc})") from None
        name = value.get("name") if isinstance(value, dict) else value
    name = name or machine
    if not name:
        known = ", ".join(sorted(p.stem for p in PROFILES_DIR.glob("*.yaml")))
        raise JobError(f"{folder}: no machine: report.json names none; give MACHINE=name "
                       f"(known: {known})")
    try:
        return load_profile(name, base_dir=folder)
    except ProfileError as exc:
        raise JobError(str(exc)) from None


def sheet_files(job: Path, profile: MachineProfile) -> list[Path]:
    exts = EXTENSIONS[profile.dialect]
    if job.is_file():
        if job.suffix.lower() not in exts:
            raise JobError(f"{job}: a {job.suffix} file, but {profile.name} takes {'/'.join(exts)}")
        return [job]
    if not job.is_dir():
        raise JobError(f"{job}: no such job folder or file")
    files = sorted(p for p in (job / "sheets").glob("sheet_*") if p.suffix.lower() in exts)
    if not files:
        raise JobError(f"{job}: no sheets/sheet_*{exts[0]} for {profile.name} "
                       f"(run `make fabricate` first, or give MACHINE=)")
    return files


def choose_sheets(files: list[Path], *, sheet: int | None, all_sheets: bool,
                  from_line: int | None, interactive: bool) -> list[Path]:
    if sheet is not None:
        if not 1 <= sheet <= len(files):
            raise JobError(f"SHEET={sheet}: the job has sheets 1..{len(files)}")
        return [files[sheet - 1]]
    if from_line is not None and len(files) > 1:
        raise JobError(f"FROM={from_line} needs SHEET=n (the job has {len(files)} sheets)")
    if len(files) == 1 or all_sheets or interactive:
        return files
    raise JobError(f"the job has {len(files)} sheets: give SHEET=n for one, or ALL=1 for all "
                   f"(from a terminal it asks before each)")


# ------------------------------------------------------------------ the devices

def _serial(port: str, profile: MachineProfile, stack: ExitStack):
    from machines.serial_link import SerialTransport
    if port == "sim":
        port = _start_sim(profile, stack)
    return stack.enter_context(SerialTransport(port, profile.transport))


def _start_sim(profile: MachineProfile, stack: ExitStack) -> str:
    if profile.dialect == "gcode":
        from machines.sim.grbl import GrblSim
        sim = GrblSim(baudrate=profile.transport.baudrate, time_scale=0.05)
    else:
        from machines.sim.plotter import PlotterSim
        sim = PlotterSim(baudrate=profile.transport.baudrate, time_scale=0.05,
                         handshake=profile.transport.flow_control)
    stack.callback(sim.close)
    print(f"cut: streaming to a simulated {profile.dialect} device", file=sys.stderr)
    return sim.open()


def _usb(usb: str | None, profile: MachineProfile, stack: ExitStack, backend=None):
    from machines.usb_link import UsbTransport, parse_usb_id
    vid = pids = None
    if usb == "sim":
        from machines.sim.usb import FakeCutter, FakeUsbBackend
        cutter = FakeCutter(vendor_id=profile.transport.vendor_id, dialect=profile.dialect,
                            product_id=profile.transport.product_ids[0], time_scale=0.05)
        stack.callback(cutter.close)
        backend = FakeUsbBackend(cutter)
    elif usb:
        vid, pid = parse_usb_id(usb)
        pids = [pid] if pid is not None else None
    return stack.enter_context(UsbTransport(profile.transport, vendor_id=vid, product_ids=pids,
                                            backend=backend))


# -------------------------------------------------------------------- streaming

def _ask(prompt: str) -> str:
    print(prompt, end="", file=sys.stderr, flush=True)
    try:
        return sys.stdin.readline().strip().lower()
    except (KeyboardInterrupt, EOFError):
        return "q"


def _stream_sheet(path: Path, profile: MachineProfile, *, transport, from_line: int | None,
                  position, dry_run: bool, timeouts: Timeouts, log, stop: StopSwitch,
                  interactive: bool, sheet_label: str) -> str:
    """Streams one sheet; returns its one-line summary. Raises MachineError on faults."""
    gcode = profile.dialect == "gcode"
    progress = Progress(path.name, unit="lines" if gcode else "commands")
    ask = lambda: _ask("\npaused: [r]esume or [a]bort? ") == "r"      # noqa: E731
    common = dict(on_progress=progress, on_interrupt=ask if interactive else (lambda: False),
                  stop=stop, sheet=sheet_label)
    args = dict(transport=transport, from_line=from_line, dry_run=dry_run, timeouts=timeouts,
                log=log, progress=progress, common=common)
    if gcode:
        return _stream_gcode(path, profile, position=position, **args)
    return _stream_commands(path, profile, **args)


def _stream_gcode(path, profile, *, transport, from_line, position, dry_run, timeouts, log,
                  progress, common) -> str:
    from machines.grbl import GrblLink, GrblStreamer, meaning, prepare_gcode, resume_preamble
    lines = prepare_gcode(path.read_text(encoding="ascii", errors="replace"))
    link = GrblLink(transport, timeouts=timeouts, log=log)
    log(f"GRBL {link.connect()} on {transport.name}")
    link.check_settings(laser_mode=profile.laser_mode_required)
    if dry_run:                              # GRBL's check mode: parsed, nothing moves
        link.check_mode(True)
        result = GrblStreamer(link, lines, check=True, **common).run()
        link.check_mode(False)
        for number, code in result.errors:
            text = next(g.text for g in lines if g.number == number)
            print(f"{path.name}:{number}: error:{code} {meaning('error', code)} [{text}]",
                  file=sys.stderr)
        if result.errors:
            progress.finish("check mode done")
            number, code = result.errors[0]
            raise StreamFault(f"check mode: GRBL would refuse {len(result.errors)} line(s), "
                              f"the first is line {number} (error:{code})", line=number,
                              code=f"error:{code}", meaning=meaning("error", code))
        return progress.finish(f"check mode: GRBL accepts all {len(lines)} lines")
    start, preamble = 0, []
    if from_line and from_line > 1:
        start, preamble = resume_preamble(lines, from_line, position)
        log(f"resume preamble: {preamble}")
    result = GrblStreamer(link, lines, start=start, preamble=preamble, **common).run()
    noise = f", {result.noise} noise lines ignored" if result.noise else ""
    return progress.finish(f"{len(result.acked)} lines acknowledged{noise}")


def _stream_commands(path, profile, *, transport, from_line, dry_run, timeouts, log, progress,
                     common) -> str:
    """HPGL or CAMM-GL over serial, GPGL or CAMM-GL over USB."""
    from machines.hpgl_stream import HpglStreamer, estimate_seconds
    from machines.usb_cutter import UsbCutterStreamer, resume_preamble, split_commands
    data = path.read_bytes()
    commands = split_commands(data, "gpgl" if profile.dialect == "gpgl" else "hpgl")
    start = (from_line or 1) - 1
    if start >= len(commands):
        raise JobError(f"FROM={from_line}: {path.name} has {len(commands)} commands")
    preamble = resume_preamble(commands, start, profile.dialect) if start else []
    if dry_run:
        est = sum(estimate_seconds(commands[start:], profile)) if profile.dialect != "gpgl" else 0
        return progress.finish(f"dry run: {len(commands) - start} commands, {len(data)} bytes"
                               + (f", about {est / 60:.1f} min of cutting" if est else "")
                               + "; nothing sent")
    kw = dict(start=start, preamble=preamble, timeouts=timeouts, log=log, **common)
    if isinstance(profile.transport, UsbSettings):
        result = UsbCutterStreamer(transport, commands, profile, **kw).run()
        return progress.finish(f"{result.confirmed} commands confirmed by the cutter")
    result = HpglStreamer(transport, commands, profile, **kw).run()
    if result.answers:
        return progress.finish(f"{result.confirmed} commands confirmed")
    return progress.finish(f"{result.written} commands written (the plotter does not answer, "
                           f"so it may still be cutting)")


def _fresh_line() -> str:
    """A newline when a progress bar may be standing on the terminal's last line."""
    return "\n" if sys.stderr.isatty() else ""


def _resume_file(folder: Path) -> Path:
    return folder / "cut.resume.json"


def _saved_position(folder: Path, sheet: str, line: int):
    try:
        state = json.loads(_resume_file(folder).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if state.get("sheet") == sheet and state.get("line") == line and state.get("position"):
        return tuple(state["position"])
    return None


def cut(job: str, *, port: str | None, usb: str | None, sheet: int | None, all_sheets: bool,
        from_line: int | None, dry_run: bool, machine: str | None, interactive: bool,
        timeouts: Timeouts = Timeouts(), usb_backend=None) -> int:
    """Stream a job (folder or one sheet's file) to the device; returns the exit status.

    Progress and one-line errors go to stderr, a log to <job>/cut.log."""
    path = Path(job)
    folder = job_folder(path)
    try:
        profile = pick_profile(folder, machine)
        files = sheet_files(path, profile)
        chosen = choose_sheets(files, sheet=sheet, all_sheets=all_sheets, from_line=from_line,
                               interactive=interactive)
        if from_line is not None and from_line < 1:
            raise JobError(f"FROM={from_line}: lines are numbered from 1")
    except MachineError as exc:
        print(f"cut: {exc}", file=sys.stderr)
        return exc.exit_code
    with JobLog(folder / "cut.log") as log, StopSwitch() as stop:
        log(f"cut {job} machine={profile.name} port={port} usb={usb} sheets="
            f"{[p.name for p in chosen]} from={from_line} dry_run={dry_run}")
        for k, sheet_path in enumerate(chosen):
            number = files.index(sheet_path) + 1
            label = str(number) if len(files) > 1 else None
            if k and interactive:
                answer = _ask(f"sheet {number}/{len(files)} ({sheet_path.name}): load the material "
                              f"and press Enter (s: skip, q: quit) ")
                if answer == "q":
                    log("quit before " + sheet_path.name)
                    return 0
                if answer == "s":
                    log("skipped " + sheet_path.name)
                    continue
            position = _saved_position(folder, sheet_path.name, from_line) if from_line else None
            try:
                summary = _run_one(sheet_path, profile, port=port, usb=usb, from_line=from_line,
                                   position=position, dry_run=dry_run, timeouts=timeouts, log=log,
                                   stop=stop, interactive=interactive, label=label,
                                   usb_backend=usb_backend)
            except MachineError as exc:
                log(f"{sheet_path.name}: {type(exc).__name__}: {exc}")
                if exc.resume is not None:
                    _write_resume(folder, sheet_path.name, exc.resume, str(exc))
                print(f"{_fresh_line()}cut: {sheet_path.name}: {exc}", file=sys.stderr)
                return exc.exit_code
            except KeyboardInterrupt:
                log(f"{sheet_path.name}: hard interrupt")
                print("\ncut: interrupted; check the machine before the next job", file=sys.stderr)
                return 130
            log(f"{sheet_path.name}: {summary}")
            from_line = None
            if not dry_run:
                _resume_file(folder).unlink(missing_ok=True)
    return 0


def _run_one(path: Path, profile: MachineProfile, *, port, usb, from_line, position, dry_run,
             timeouts, log, stop, interactive, label, usb_backend) -> str:
    with ExitStack() as stack:
        transport = None
        needs_device = not dry_run or profile.dialect == "gcode"
        if needs_device:
            if isinstance(profile.transport, UsbSettings):
                if port:
                    raise JobError(f"{profile.name} is a USB cutter: give USB=vid:pid (or "
                                   f"nothing for its usual ids), not PORT=")
                transport = _usb(usb, profile, stack, usb_backend)
            else:
                if usb:
                    raise JobError(f"{profile.name} is a serial device: give PORT=, not USB=")
                if not port:
                    raise JobError("PORT= is needed (`make devices` lists the serial ports)")
                transport = _serial(port, profile, stack)
        return _stream_sheet(path, profile, transport=transport, from_line=from_line,
                             position=position, dry_run=dry_run, timeouts=timeouts, log=log,
                             stop=stop, interactive=interactive, sheet_label=label)


def _write_resume(folder: Path, sheet: str, resume: Resume, reason: str) -> None:
    state = {"sheet": sheet, "sheet_number": resume.sheet, "line": resume.line,
             "position": list(resume.position) if resume.position else None, "reason": reason}
    tmp = _resume_file(folder).with_suffix(".tmp")
    tmp.write_text(json.dumps(state, indent=2), encoding="utf-8")
    os.replace(tmp, _resume_file(folder))


# ---------------------------------------------------------------------- devices

def devices(*, usb_backend=None) -> str:
    """Serial ports, and connected USB devices that match a known profile."""
    from machines.errors import BackendMissing
    from machines.serial_link import serial_ports
    from machines.usb_link import list_usb
    out = ["serial ports:"] + ([f"  {line}" for line in serial_ports()] or ["  (none found)"])
    known = []
    for path in sorted(PROFILES_DIR.glob("*.yaml")):
        try:
            profile = load_profile(path)
        except ProfileError:
            continue
        if isinstance(profile.transport, UsbSettings):
            known.append((profile.name, profile.transport.vendor_id, profile.transport.product_ids))
    out.append("USB cutters (" + ", ".join(name for name, _, _ in known) + "):")
    try:
        out += [f"  {line}" for line in list_usb(known, backend=usb_backend)] or ["  (none found)"]
    except BackendMissing as exc:
        out.append(f"  {exc}")
    return "\n".join(out)


def grbl_command(port: str, *, settings: dict[int, str], home: bool = False, unlock: bool = False,
                 machine: str = "grbl_laser", timeouts: Timeouts = Timeouts()) -> int:
    """Home ($H), unlock ($X) and write settings ($n=value, one at a time) on a GRBL board."""
    from machines.grbl import GrblLink
    from machines.serial_link import SerialTransport
    profile = load_profile(machine)
    try:
        with SerialTransport(port, profile.transport) as transport:
            link = GrblLink(transport, timeouts=timeouts)
            link.connect(allow_alarm=True)
            for command, wanted in (("$H", home), ("$X", unlock)):
                if wanted:
                    link.request(command, timeout=120.0 if command == "$H" else None)
                    print(f"grbl: {command} done", file=sys.stderr)
            link.write_settings(settings)
            if settings:
                print(f"grbl: wrote {', '.join(f'${k}={v}' for k, v in settings.items())}",
                      file=sys.stderr)
    except MachineError as exc:
        print(f"grbl: {exc}", file=sys.stderr)
        return exc.exit_code
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m machines.jobs",
                                     description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("cut", help="stream a job to a cutter or laser")
    c.add_argument("job")
    c.add_argument("--port")
    c.add_argument("--usb", help="vid:pid in hex; without it the profile's ids")
    c.add_argument("--sheet", type=int)
    c.add_argument("--all", action="store_true", dest="all_sheets")
    c.add_argument("--from", type=int, dest="from_line")
    c.add_argument("--dry-run", action="store_true")
    c.add_argument("--machine")
    c.add_argument("--no-input", action="store_true", help="never ask (as when not on a terminal)")
    sub.add_parser("devices", help="list serial ports and known USB cutters")
    g = sub.add_parser("grbl", help="GRBL: --home, --unlock, settings N=VALUE (e.g. 32=1)")
    g.add_argument("--port", required=True)
    g.add_argument("--machine", default="grbl_laser")
    g.add_argument("--home", action="store_true", help="run the homing cycle ($H)")
    g.add_argument("--unlock", action="store_true", help="clear an alarm lock ($X)")
    g.add_argument("values", nargs="*", metavar="N=VALUE")
    args = parser.parse_args(argv)
    if args.command == "devices":
        print(devices())
        return 0
    if args.command == "grbl":
        try:
            values = {int(k): v for k, eq, v in (item.partition("=") for item in args.values)
                      if eq and v}
        except ValueError:
            parser.error("settings are N=VALUE, e.g. 32=1")
        if len(values) != len(args.values):
            parser.error("settings are N=VALUE, e.g. 32=1")
        return grbl_command(args.port, settings=values, home=args.home, unlock=args.unlock,
                            machine=args.machine)
    interactive = not args.no_input and sys.stdin.isatty() and sys.stderr.isatty()
    return cut(args.job, port=args.port, usb=args.usb, sheet=args.sheet, all_sheets=args.all_sheets,
               from_line=args.from_line, dry_run=args.dry_run, machine=args.machine,
               interactive=interactive)


if __name__ == "__main__":
    sys.exit(main())
