"""A disk memo of what one study computes and another would compute again, under the cache folder.

``memo(kind, key, compute)`` returns ``compute()``'s value, stored under ``FFSR_CACHE/memo/<kind>/`` by a hash
of ``key`` and of the code: every ``.py`` file of the ``framework`` package and the versions of Python, NumPy,
SciPy and CasADi (any change of either computes afresh). The before/after studies identify the same noise
draws from the same trials (``before_after``, ``before_after_noisy`` and ``before_after_realistic`` all start
at seed 1000): the first to reach a block of draws identifies it, the others read it. Below them, every
estimate of the estimators' batches is stored by its experiment's content and its seeds
(:meth:`framework.studies.estimators.Estimators.run_many`): the estimators study's Monte Carlo and the
before/after studies identify the paper's trials alike, and one computes what the other reads. A second process asking
for a key being computed waits for it (one builder per key, as the compile cache's). An entry that cannot be
read is computed again. ``FFSR_MEMO=0`` turns the memo off (every call computes).

Environment: ``FFSR_CACHE`` (the cache folder, default ``~/.cache/ffsr``; shared with the compiled functions),
``FFSR_MEMO``.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import pickle
import sys
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Callable, TypeVar

import casadi
import numpy
import scipy

T = TypeVar("T")


def cache_dir() -> Path:
    """The cache folder: ``FFSR_CACHE``, default ``~/.cache/ffsr``."""
    return Path(os.environ.get("FFSR_CACHE", Path.home() / ".cache" / "ffsr"))


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """A hash of the ``framework`` package's sources and of the numerical libraries' versions."""
    digest = hashlib.sha256(" ".join([sys.version, numpy.__version__, scipy.__version__,
                                      casadi.__version__]).encode())
    root = Path(__file__).parent
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _on() -> bool:
    return os.environ.get("FFSR_MEMO", "1") != "0"


def _path(kind: str, key) -> Path:
    text = json.dumps([kind, key, code_fingerprint()], sort_keys=True, default=str)
    return cache_dir() / "memo" / kind / f"{hashlib.sha256(text.encode()).hexdigest()[:32]}.pickle"


def stored(kind: str, key):
    """The value stored for ``kind`` and ``key`` by this code, or None (none, or the memo is off): for a caller
    that computes what is missing of several keys in one batch, then stores each by :func:`memo`."""
    value = _read(_path(kind, key)) if _on() else None
    return None if value is None else value[0]


def memo(kind: str, key, compute: Callable[[], T]) -> T:
    """``compute()``, or the value stored for ``kind`` and ``key`` (JSON-able: a dict, list, numbers and
    strings; other values by their ``str``) by this code; stored after computing."""
    if not _on():
        return compute()
    path = _path(kind, key)
    folder = path.parent
    value = _read(path)
    if value is not None:
        return value[0]
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f".{path.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one builder per key: another process waits, then reads
        value = _read(path)
        if value is not None:
            return value[0]
        result = compute()
        with tempfile.NamedTemporaryFile(dir=folder, delete=False) as tmp:
            pickle.dump((result,), tmp, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp.name, path)  # atomic: a reader never sees half an entry
    return result


def _read(path: Path):
    """The stored ``(value,)``, or None (absent, or unreadable: computed again)."""
    try:
        with open(path, "rb") as f:
            value = pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError, ValueError, TypeError):
        return None
    return value if isinstance(value, tuple) and len(value) == 1 else None
