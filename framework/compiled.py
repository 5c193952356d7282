"""Compiled CasADi functions and a low-overhead way to call them.

A model's functions are generated as C once, compiled with the system's C
compiler and cached on disk under a hash of the generated code (so a changed
model or CasADi version compiles anew, an unchanged one loads in
milliseconds). Calls go through CasADi's function buffers: the inputs and
outputs are NumPy arrays bound once, so a call costs well under a microsecond
of overhead. Where no compiler works, the same functions run in CasADi's
virtual machine (slower, same results) and a warning says so once.

Environment: ``FFSR_CACHE`` (cache folder, default ``~/.cache/ffsr``),
``FFSR_JIT=0`` (never compile), ``CC`` (compiler, default ``cc``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

CFLAGS = ["-O2", "-fPIC", "-shared", "-fno-math-errno"]
_warned = False


def cache_dir() -> Path:
    return Path(os.environ.get("FFSR_CACHE", Path.home() / ".cache" / "ffsr"))


def _compiler() -> str | None:
    if os.environ.get("FFSR_JIT", "1") == "0":
        return None
    cc = os.environ.get("CC", "cc")
    return cc if shutil.which(cc) else None


def compile_functions(functions: list[ca.Function], label: str) -> dict[str, ca.Function]:
    """Return the functions by name, compiled to C where a compiler works."""
    global _warned
    cc = _compiler()
    if cc is not None:
        try:
            library = _build_library(functions, label, cc)
            return {f.name(): ca.external(f.name(), str(library)) for f in functions}
        except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:
            reason = getattr(exc, "stderr", None) or str(exc)
            if not _warned:
                warnings.warn(f"ffsr: compiling the model failed, using CasADi's interpreter instead: {reason}")
                _warned = True
    elif not _warned and os.environ.get("FFSR_JIT", "1") != "0":
        warnings.warn("ffsr: no C compiler found; model functions run in CasADi's interpreter (slower)")
        _warned = True
    return {f.name(): f for f in functions}


def _build_library(functions: list[ca.Function], label: str, cc: str) -> Path:
    with tempfile.TemporaryDirectory() as tmp:
        name = "model.c"
        generator = ca.CodeGenerator(name, {"with_header": False})
        for f in functions:
            generator.add(f)
        generator.generate(tmp + os.sep)
        source = Path(tmp, name).read_text()
    digest = hashlib.sha256((source + " ".join(CFLAGS) + cc + ca.__version__ + sys.platform).encode()).hexdigest()[:20]
    folder = cache_dir()
    library = folder / f"{label}-{digest}.so"
    if library.exists():
        return library
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        c_file = Path(tmp, f"{label}.c")
        c_file.write_text(source)
        out = Path(tmp, library.name)
        subprocess.run([cc, *CFLAGS, str(c_file), "-o", str(out), "-lm"], check=True, capture_output=True, text=True)
        os.replace(out, library)  # atomic: concurrent builders never see half a library
    return library


class Evaluator:
    """Calls one CasADi function with some inputs bound once (e.g. the inertial parameters).

    ``evaluator(*free_inputs)`` copies the free inputs into the bound buffers,
    runs the function and returns fresh NumPy arrays (a single output is
    returned bare, several as a tuple), shaped as the function's outputs.
    """

    def __init__(self, function: ca.Function, bound: dict[int, np.ndarray] | None = None):
        bound = bound or {}
        self.function = function
        self._buffer, self._trigger = function.buffer()
        self._inputs = []
        self._keep = []
        for i in range(function.n_in()):
            if i in bound:
                array = np.ascontiguousarray(bound[i], dtype=float).ravel()
                if array.size != function.nnz_in(i):
                    raise ValueError(f"{function.name()}: input {i} needs {function.nnz_in(i)} values, got {array.size}")
                self._keep.append(array)
            else:
                array = np.zeros(function.nnz_in(i))
                self._inputs.append(array)
            self._buffer.set_arg(i, memoryview(array))
        self._outputs = []
        self._shapes = []
        for i in range(function.n_out()):
            array = np.zeros(function.nnz_out(i))
            self._buffer.set_res(i, memoryview(array))
            self._outputs.append(array)
            rows, cols = function.size_out(i)
            self._shapes.append((rows,) if cols == 1 else (rows, cols))
        self._single = function.n_out() == 1 and cols == 1

    def __call__(self, *args):
        for target, value in zip(self._inputs, args, strict=True):
            target[:] = value
        self._trigger()
        if self._single:
            return self._outputs[0].copy()
        result = tuple(out.reshape(shape, order="F").copy() for out, shape in zip(self._outputs, self._shapes))
        return result[0] if len(result) == 1 else result
