"""Peak memory (max RSS) of whole runs, each in a fresh child process.

Goals from the project brief: a whole hood run under 1 GiB; a 1M-point scan check under 2 GiB
(that row appears once the scan check exists).
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GIB = 1024 ** 3


def _peak_of(argv: list[str]) -> tuple[float, float]:
    """(seconds, peak RSS bytes) of one child process (ru_maxrss is in KiB on Linux)."""
    code = ("import resource, subprocess, sys, time; t=time.perf_counter(); "
            "r=subprocess.run(sys.argv[1:]); "
            "print(time.perf_counter()-t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); "
            "sys.exit(r.returncode)")
    out = subprocess.run([sys.executable, "-c", code, *argv], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed:\n{out.stderr[-2000:]}")
    seconds, kib = out.stdout.split()[-2:]
    return float(seconds), float(kib) * 1024


def run() -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        seconds, peak = _peak_of([sys.executable, "-m", "pipeline.cli", "fabricate", "hood.yaml",
                                  "--out", str(Path(tmp) / "hood"), "-q"])
    rows.append({"stage": "memory", "model": "hood (whole fabricate run)", "seconds": seconds,
                 "baseline": None, "baseline_seconds": None, "speedup": None,
                 "peak_rss_mib": peak / 2**20, "limit_mib": 1024, "within_limit": peak < GIB})
    return rows
