"""Progress lines for long runs: items done, time spent, time left."""

from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager

_PREFIXES: list[str] = []  # the study being run (innermost last): every line it prints starts with it


def silenced() -> bool:
    """True under ``FFSR_QUIET=1`` (``-q``, and sweep points: their progress would interleave)."""
    return os.environ.get("FFSR_QUIET") == "1"


@contextmanager
def quieted(on: bool = True):
    """Within it (if ``on``): no progress or status lines, as under ``FFSR_QUIET=1``; restored after."""
    previous = os.environ.get("FFSR_QUIET")
    if on:
        os.environ["FFSR_QUIET"] = "1"
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("FFSR_QUIET", None)
        else:
            os.environ["FFSR_QUIET"] = previous


@contextmanager
def prefixed(name: str):
    """Within it, every progress and status line starts with ``[name]`` (``ffsr all`` runs studies side by side)."""
    _PREFIXES.append(f"[{name}]")
    try:
        yield
    finally:
        _PREFIXES.pop()


def _prefixed(line: str) -> str:
    if not _PREFIXES or line.startswith(_PREFIXES[-1]):
        return line
    return f"{_PREFIXES[-1]} {line.lstrip()}"


class Progress:
    """Reports ``done/total`` with elapsed and estimated remaining time on stderr.

    On a terminal the line is rewritten in place; otherwise a line is printed
    at most every ``every`` seconds (and at the end), so logs stay short.
    """

    def __init__(self, total: int, label: str, stream=None, every: float = 5.0, quiet: bool = False):
        self.total, self.label, self.done = total, label, 0
        self.stream = stream or sys.stderr
        self.every, self.quiet = every, quiet or silenced()
        self.start = self.last = time.perf_counter()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def step(self, n: int = 1, note: str = "") -> None:
        self.done += n
        now = time.perf_counter()
        finished = self.done >= self.total
        if self.quiet or not (finished or self.tty or now - self.last >= self.every):
            return
        self.last = now
        elapsed = now - self.start
        left = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        line = _prefixed(f"{self.label}: {self.done}/{self.total} ({100 * self.done / max(self.total, 1):.0f} %), "
                         f"{elapsed:.1f} s")
        line += "" if finished else f", about {left:.0f} s left"
        line += f" {note}" if note else ""
        end = "\n" if finished or not self.tty else ""
        self.stream.write(("\r" if self.tty else "") + line.ljust(70 if self.tty else 0) + end)
        self.stream.flush()


def say(message: str) -> None:
    """A one-line status message on stderr."""
    if not silenced():
        print(_prefixed(message), file=sys.stderr, flush=True)
