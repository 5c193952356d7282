"""A memory budget and a time budget: refuse a run whose arrays would not fit, or which would take longer
than the time budget, before starting it.

A config can ask for far more memory than a machine has (``[simulation] t_end = 1e9`` with
``dt = 0.01`` is 1e11 output samples, hundreds of GiB). Code that is about to allocate a large
array estimates its size and calls :func:`check_memory` first, so the run stops at once with a
message that gives the estimate, instead of dying in NumPy (or in the kernel's OOM killer).

The budget is :data:`DEFAULT_GIB` GiB (2^30 bytes) unless the environment variable
``FFSR_MEMORY_BUDGET_GB`` gives another number of GiB (e.g. ``FFSR_MEMORY_BUDGET_GB=32``).
It bounds one allocation site's estimate, not the whole process.

The time budget is :data:`DEFAULT_TIME_S` seconds of CPU per study (or sweep) unless
``FFSR_TIME_BUDGET_S`` gives another number of seconds. A study's estimate
(:mod:`framework.studies.costs`) counts the work its config asks for at unit costs measured on a
fast machine (a lower bound: a run refused is surely over), and :func:`check_time` refuses it
before anything runs.
"""

from __future__ import annotations

import math
import os

from .errors import ConfigError

DEFAULT_GIB = 4.0
ENVIRONMENT = "FFSR_MEMORY_BUDGET_GB"
GIB = 2**30
DEFAULT_TIME_S = 4 * 3600.0
TIME_ENVIRONMENT = "FFSR_TIME_BUDGET_S"


def _positive(variable: str, default: float, unit: str) -> float:
    """The positive number the environment variable ``variable`` gives, else ``default``."""
    text = os.environ.get(variable, "").strip()
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"environment variable {variable}={text!r}: expected a positive number of {unit}")
    return value


def memory_budget() -> float:
    """The budget in bytes: ``FFSR_MEMORY_BUDGET_GB`` GiB if set, else :data:`DEFAULT_GIB` GiB."""
    return _positive(ENVIRONMENT, DEFAULT_GIB, "GiB") * GIB


def size_text(nbytes: float) -> str:
    """``nbytes`` in readable units (``745 GiB``, ``12.3 MiB``)."""
    for unit, scale in (("TiB", 2**40), ("GiB", GIB), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} B"


def check_memory(nbytes: float, what: str, where: str) -> None:
    """Refuse (:class:`~framework.errors.ConfigError`) an allocation of about ``nbytes`` bytes over the budget.

    ``what`` says what would be allocated (``"1e11 output samples x 56 values"``), ``where`` who asks
    (a config file and key, or a function); both appear in the message with the estimate and the budget.
    """
    budget = memory_budget()
    if not nbytes <= budget:  # also refuses NaN
        raise ConfigError(f"{where}: {what} would need about {size_text(nbytes)} of memory, over the budget of "
                          f"{size_text(budget)} (set {ENVIRONMENT} to a number of GiB to allow more)")


def time_budget() -> float:
    """The time budget in seconds: ``FFSR_TIME_BUDGET_S`` if set, else :data:`DEFAULT_TIME_S`."""
    return _positive(TIME_ENVIRONMENT, DEFAULT_TIME_S, "seconds")


def duration_text(seconds: float) -> str:
    """``seconds`` in readable units (``3.2 h``, ``45 s``)."""
    for unit, scale in (("years", 3.15e7), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds:.3g} s"


def check_time(seconds: float, what: str, where: str) -> None:
    """Refuse (:class:`~framework.errors.ConfigError`) work estimated at ``seconds`` over the time budget;
    ``what`` and ``where`` as for :func:`check_memory`."""
    budget = time_budget()
    if not seconds <= budget:
        raise ConfigError(f"{where}: {what} would take at least {duration_text(seconds)} of CPU time, over the budget "
                          f"of {duration_text(budget)} (set {TIME_ENVIRONMENT} to a number of seconds to allow more)")
