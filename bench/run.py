"""Run every benchmark module, print one table, write out/bench.json.

`python -m bench.run [topic ...]` runs only the named topics (bench_<topic>.py).
"""
from __future__ import annotations

import importlib
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _topics(selected: list[str]) -> list[str]:
    found = sorted(p.stem[len("bench_"):] for p in Path(__file__).parent.glob("bench_*.py"))
    return [t for t in found if not selected or t in selected]


def _format(rows: list[dict]) -> str:
    head = ["stage", "model", "seconds", "baseline", "baseline_s", "speedup", "figures"]
    lines = []
    for r in rows:
        extra = {k: v for k, v in r.items()
                 if k not in ("stage", "model", "seconds", "baseline", "baseline_seconds", "speedup")}
        figs = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in extra.items())
        lines.append([r["stage"], r["model"], _num(r["seconds"]), r["baseline"] or "-",
                      _num(r["baseline_seconds"]), _num(r["speedup"], "x"), figs])
    widths = [max(len(str(x)) for x in col) for col in zip(head, *lines)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths)),
                      *(fmt.format(*map(str, line)) for line in lines)])


def _num(value, suffix: str = "") -> str:
    if value is None:
        return "-"
    return f"{value:.4g}{suffix}"


def main(argv: list[str]) -> int:
    rows: list[dict] = []
    for topic in _topics(argv):
        module = importlib.import_module(f"bench.bench_{topic}")
        print(f"bench: {topic} ...", file=sys.stderr, flush=True)
        rows.extend(module.run())
    print(_format(rows))
    out = ROOT / "out" / "bench.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(rows, fh, indent=2)
    os.replace(tmp, out)
    print(f"wrote {out.relative_to(ROOT)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
