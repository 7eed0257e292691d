"""Benchmarks: each `bench_<topic>.py` has `run() -> list[dict]`; `python -m bench.run` runs them all."""
