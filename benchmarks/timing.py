"""Timing helpers shared by the benchmarks: medians and spread over repeats, one printed row each."""

from __future__ import annotations

import statistics
import time


def per_call(f, calls=20000, repeat=7):
    """Median and (min, max) microseconds per call over ``repeat`` batches."""
    f()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(calls):
            f()
        times.append((time.perf_counter() - t) / calls * 1e6)
    return statistics.median(times), min(times), max(times)


def wall(f, repeat=7):
    """Median and (min, max) seconds of ``repeat`` calls (after one warm-up)."""
    f()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times), max(times)


def cpu(f, repeat=7):
    """Median and (min, max) CPU seconds of the process over ``repeat`` calls (after one warm-up): what a
    shared machine's load does not inflate as it does wall time."""
    f()
    times = []
    for _ in range(repeat):
        t = time.process_time()
        f()
        times.append(time.process_time() - t)
    return statistics.median(times), min(times), max(times)


def row(label, stats, unit, scale=1.0):
    med, lo, hi = (v * scale for v in stats)
    print(f"  {label:<52} {med:10.3f} {unit}   (min {lo:.3f}, max {hi:.3f})")
