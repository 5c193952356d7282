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


def _timed(f, repeat, clock):
    f()
    times = []
    for _ in range(repeat):
        t = clock()
        f()
        times.append(clock() - t)
    return statistics.median(times), min(times), max(times)


def wall(f, repeat=7):
    """Median and (min, max) seconds of ``repeat`` calls (after one warm-up)."""
    return _timed(f, repeat, time.perf_counter)


def cpu(f, repeat=7):
    """Median and (min, max) CPU seconds of the process over ``repeat`` calls (after one warm-up): what a
    shared machine's load does not inflate as it does wall time."""
    return _timed(f, repeat, time.process_time)


def row(label, stats, unit, scale=1.0):
    med, lo, hi = (v * scale for v in stats)
    print(f"  {label:<52} {med:10.3f} {unit}   (min {lo:.3f}, max {hi:.3f})")
