"""Runs the stages of a job in order, times them, and writes the output folder atomically.

Everything is written into a staging folder beside the output folder; only a run that finishes
replaces `OUT` with it. A failed run leaves `OUT` as it was and keeps what it had made in
`<OUT>.failed/` with an `error.txt`, clearly not a finished job.
"""
from __future__ import annotations

import shutil
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from .config import JobConfig
from .files import write_json
from .progress import Console


@dataclass
class Job:
    cfg: JobConfig
    config_path: Path
    out_dir: Path
    console: Console = field(default_factory=Console)
    report: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    artifacts: dict[str, Any] = field(default_factory=dict)   # stage name -> its output artifact
    staging: Path | None = None
    until: str | None = None      # last step to run (a key of stages.STEPS); None runs them all

    @property
    def name(self) -> str:
        return self.config_path.stem

    @contextmanager
    def stage(self, name: str) -> Iterator[dict]:
        """Time a stage; the block puts its one-line summary into the yielded dict."""
        note: dict[str, str] = {}
        t0 = time.perf_counter()
        yield note
        seconds = time.perf_counter() - t0
        self.timings[name] = round(seconds, 4)
        self.console.stage_done(name, note.get("summary", "done"), seconds)

    def path(self, relative: str) -> Path:
        assert self.staging is not None, "files are written only while the job runs"
        target = self.staging / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        return target


def default_out_dir(config_path: Path) -> Path:
    return Path("out") / config_path.stem


def run_job(job: Job) -> dict:
    """Run every stage that exists; return the report (also written as report.json)."""
    out = job.out_dir
    out.parent.mkdir(parents=True, exist_ok=True)
    job.staging = out.parent / f".{out.name}.partial"
    shutil.rmtree(job.staging, ignore_errors=True)
    job.staging.mkdir()
    try:
        _run_stages(job)
        job.report["timings_s"] = dict(job.timings)
        write_json(job.path("report.json"), job.report)
        from .report_html import write_report_html
        write_report_html(job.path, job.report)      # the page a person opens: report.html
    except BaseException as exc:
        _keep_failed(job, exc)
        raise
    _publish(job.staging, out)
    return job.report


def _run_stages(job: Job) -> None:
    from . import stages
    job.report["job"] = {"name": job.name, "config": str(job.config_path),
                         "material": job.cfg.material, "machine": job.cfg.machine}
    for name, step in stages.STEPS.items():
        step(job)
        if name == job.until:
            break


def _publish(staging: Path, out: Path) -> None:
    old = out.parent / f".{out.name}.old"
    shutil.rmtree(old, ignore_errors=True)
    if out.exists():
        out.rename(old)
    staging.rename(out)
    shutil.rmtree(old, ignore_errors=True)
    shutil.rmtree(out.parent / f"{out.name}.failed", ignore_errors=True)


def _keep_failed(job: Job, exc: BaseException) -> None:
    failed = job.out_dir.parent / f"{job.out_dir.name}.failed"
    shutil.rmtree(failed, ignore_errors=True)
    if job.staging is None or not job.staging.exists():
        return
    (job.staging / "error.txt").write_text(
        f"{type(exc).__name__}: {exc}\n\n" + "".join(traceback.format_exception(exc)), encoding="utf-8")
    job.staging.rename(failed)
