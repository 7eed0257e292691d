"""Shared timing helpers: every pair (ours, baseline) is timed in the same process."""
from __future__ import annotations

import statistics
import time
from typing import Any, Callable


def median_seconds(fn: Callable[[], Any], *, repeat: int = 5, warmup: int = 1) -> float:
    """Median wall time of `repeat` calls after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def row(stage: str, model: str, seconds: float, baseline: str | None = None,
        baseline_seconds: float | None = None, **figures: Any) -> dict:
    """One row of out/bench.json: {stage, model, seconds, baseline, baseline_seconds, speedup, ...}."""
    speedup = (baseline_seconds / seconds) if baseline_seconds and seconds > 0 else None
    return {"stage": stage, "model": model, "seconds": seconds, "baseline": baseline,
            "baseline_seconds": baseline_seconds, "speedup": speedup, **figures}
