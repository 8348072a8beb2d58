"""Benchmarks behind `effgrasp-bench`; each module has `run(...) -> dict`."""
