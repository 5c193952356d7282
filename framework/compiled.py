"""Compiled CasADi functions and a low-overhead way to call them.

A model's functions are generated as C once, compiled with the system's C
compiler and cached on disk under a hash of the generated code (so a changed
model or CasADi version compiles anew, an unchanged one loads in
milliseconds). Calls go through CasADi's function buffers: the inputs and
outputs are NumPy arrays bound once, so a call costs well under a microsecond
of overhead. Where no compiler works, the same functions run in CasADi's
virtual machine (slower, same results) and a warning says so once.

Environment: ``FFSR_CACHE`` (cache folder, default ``~/.cache/ffsr``),
``FFSR_JIT=0`` (never compile), ``FFSR_OPT=0`` (compile at -O0 what would be
compiled at -O1: the same results, compiled 2-4x faster, run 2-3x slower; the
test suite's setting, whose calls are too few to pay for -O1), ``CC``
(compiler, default ``cc``).
"""

from __future__ import annotations

import fcntl
import hashlib
import math
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from .errors import InputError
from .memo import cache_dir

# -O1: as fast as -O2 on this straight-line code (measured), and compiles in half the time
CFLAGS = ["-O1", "-fPIC", "-shared", "-fno-math-errno"]
_warned = False


def _compiler() -> str | None:
    if os.environ.get("FFSR_JIT", "1") == "0":
        return None
    cc = os.environ.get("CC", "cc")
    return cc if shutil.which(cc) else None


class CompiledFunctions:
    """A model's functions by name, each compiled on first use and cached on disk.

    Compiling one function at a time keeps the first run of a study short: it
    compiles only what the study calls (about 0.4 s for the forward dynamics
    of a six-joint robot, 1.5 s for the biggest function). ``functions``: the CasADi functions, or their names
    and a ``build(name)`` that makes one (called on first use: building a function can cost more than loading
    its compiled library). ``flags``: optimisation flags by function name (:func:`compile_function`'s; the
    others get :data:`CFLAGS`' ``-O1``).
    """

    def __init__(self, functions: list[ca.Function] | list[str], label: str, flags: dict[str, list[str]] | None = None,
                 build=None):
        if build is None:
            made = {f.name(): f for f in functions}
            names, build = list(made), made.__getitem__
        else:
            names = list(functions)
        self.symbolic = _Built(names, build)
        self.label = label
        self.flags = dict(flags or {})
        self._ready: dict[str, ca.Function] = {}
        self._expanded: dict[str, ca.Function] = {}

    def __getitem__(self, name: str) -> ca.Function:
        if name not in self._ready:
            self._ready[name] = compile_function(self.symbolic[name], self.label, flags=self.flags.get(name))
        return self._ready[name]

    def expanded(self, name: str) -> ca.Function:
        """The function ``name`` as an SX function (an MX one expanded, once), e.g. to call on SX symbols."""
        if name not in self._expanded:
            f = self.symbolic[name]
            self._expanded[name] = f.expand() if f.is_a("MXFunction") else f
        return self._expanded[name]

    def __contains__(self, name: str) -> bool:
        return name in self.symbolic.names

    def __iter__(self):
        return iter(self.symbolic.names)


class _Built(dict):
    """CasADi functions by name, each made by ``build(name)`` on first use."""

    def __init__(self, names: list[str], build):
        super().__init__()
        self.names, self._build = names, build

    def __missing__(self, name: str) -> ca.Function:
        if name not in self.names:
            raise KeyError(name)
        function = self[name] = self._build(name)
        return function


def compile_function(function: ca.Function, label: str, reverse: bool = False, flags=None) -> ca.Function:
    """The function compiled to C where a compiler works, else the function itself (interpreted).

    ``reverse``: its reverse derivative (``adj1_<name>``) goes into the same library, where CasADi finds it
    when differentiating the compiled function (e.g. inside an NLP). ``flags``: the optimisation flags
    (default :data:`CFLAGS`' ``-O1``; ``["-O0"]`` compiles a large function in a fifth of the time, and runs it
    about half as fast)."""
    return compile_library([function], label, flags, reverse)[0]


def compile_library(functions: list[ca.Function], label: str, flags=None, reverse: bool = False) -> list[ca.Function]:
    """Several functions compiled into one library (named after the first), each returned as
    :func:`compile_function` returns one. The C of a function that several of them call (e.g. a point function
    and its maps) is generated and compiled once. ``reverse``: the first function's reverse derivative too."""
    global _warned
    cc = _compiler()
    if cc is not None:
        try:
            library = str(_build_library(functions, label, cc, reverse, flags))
            return [ca.external(f.name(), library) for f in functions]
        except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:
            reason = getattr(exc, "stderr", None) or str(exc)
            if not _warned:
                warnings.warn(f"ffsr: compiling the model failed, using CasADi's interpreter instead: {reason}")
                _warned = True
    elif not _warned and os.environ.get("FFSR_JIT", "1") != "0":
        warnings.warn("ffsr: no C compiler found; model functions run in CasADi's interpreter (slower)")
        _warned = True
    return list(functions)


def _build_library(functions: list[ca.Function], label: str, cc: str, reverse: bool = False, flags=None) -> Path:
    if flags is None and os.environ.get("FFSR_OPT") == "0":
        flags = ["-O0"]  # the same bits as -O1 (tests/test_compiled.py)
    cflags = CFLAGS if flags is None else [*flags, *CFLAGS[1:]]
    first = functions[0]
    with tempfile.TemporaryDirectory() as tmp:
        name = f"{first.name()}.c"
        generator = ca.CodeGenerator(name, {"with_header": False})
        for function in functions:
            generator.add(function)
        if reverse:
            generator.add(first.reverse(1))
        generator.generate(tmp + os.sep)
        source = Path(tmp, name).read_text()
    digest = hashlib.sha256((source + " ".join(cflags) + cc + ca.__version__ + sys.platform).encode()).hexdigest()[:20]
    folder = cache_dir()
    library = folder / f"{label}-{first.name()}-{digest}.so"
    if library.exists():
        return library
    folder.mkdir(parents=True, exist_ok=True)
    # one builder per library: a second process (ffsr all runs studies side by side) waits for the first's
    # compile instead of repeating it on the same cores
    with open(folder / f".{library.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if library.exists():
            return library
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            c_file = Path(tmp, name)
            c_file.write_text(source)
            out = Path(tmp, library.name)
            subprocess.run([cc, *cflags, str(c_file), "-o", str(out), "-lm"], check=True, capture_output=True,
                           text=True)
            os.replace(out, library)  # atomic: concurrent builders never see half a library
    return library


class Evaluator:
    """Calls one CasADi function with some inputs bound once (e.g. the inertial parameters).

    ``evaluator(*free_inputs)`` copies the free inputs into the bound buffers,
    runs the function and returns fresh NumPy arrays (a single output is
    returned bare, several as a tuple), shaped as the function's outputs.
    The call is a closure specialised to the number of inputs: at about a
    microsecond, the copy-in/copy-out overhead is comparable to the compiled
    function itself, so it is kept to a few NumPy operations.
    """

    def __init__(self, function: ca.Function, bound: dict[int, np.ndarray] | None = None):
        bound = bound or {}
        self.function = function
        self._buffer, trigger = function.buffer()
        inputs, self._keep = [], []
        for i in range(function.n_in()):
            if i in bound:
                array = np.ascontiguousarray(bound[i], dtype=float).ravel()
                if array.size != function.nnz_in(i):
                    raise ValueError(f"{function.name()}: input {i} needs {function.nnz_in(i)} values, got {array.size}")
                self._keep.append(array)
            else:
                array = np.zeros(function.nnz_in(i))
                inputs.append(array)
            self._buffer.set_arg(i, memoryview(array))
        outputs, shapes = [], []
        for i in range(function.n_out()):
            array = np.zeros(function.nnz_out(i))
            self._buffer.set_res(i, memoryview(array))
            outputs.append(array)
            rows, cols = function.size_out(i)
            shapes.append((rows,) if cols == 1 else (rows, cols))
        self._parts = trigger, inputs, outputs, shapes
        self.call = _caller(trigger, inputs, outputs, shapes)
        # the closure must keep the buffer (and the bound arrays) alive: they own the memory it writes
        self.call.keep = (self._buffer, self._keep, function)

    def __call__(self, *args):
        return self.call(*args)

    def checked(self, refuse, probe: tuple[int, int | None] = (0, -1)):
        """The call checking its two free inputs on the way, for a public method (a few tenths of a microsecond).

        Each argument must have as many entries as its input (``len``) and copy into its buffer (NumPy refuses
        every other shape but a broadcast one, which the length excludes, and anything that is not numbers).
        Where either fails, ``refuse(*args)`` is called, which must raise naming the argument. The result is
        examined at ``probe`` (output, entry; entry ``None``: every entry): if that is not finite, ``refuse`` is
        called too, and the result returned if it returns (finite inputs, a result that is not: the caller's to
        report). The probe entry must depend on every input for a non-finite input to be noticed."""
        trigger, (a, b), outputs, shapes = self._parts
        size_a, size_b = len(a), len(b)
        finish = _finisher(outputs, shapes)
        out, entry = outputs[probe[0]], probe[1]
        finite = (lambda: math.isfinite(out.dot(out))) if entry is None else (lambda: math.isfinite(out[entry]))

        def call(x, y):
            try:
                if len(x) != size_a or len(y) != size_b:
                    raise ValueError
                a[:] = x
                b[:] = y
            except (TypeError, ValueError):
                refuse(x, y)
                raise InputError(f"{self.function.name()}: the arguments must be arrays of numbers") from None
            trigger()
            if not finite():
                refuse(x, y)
            return finish()

        call.keep = self.call.keep
        return call


class Columns:
    """Calls a function of one point on many points at once, through its map over ``chunk`` points.

    ``function`` takes column inputs (one value per point) and returns column outputs; ``shared`` inputs
    (index -> array) are the same for every point (e.g. the inertial parameters). A call takes each
    point-wise input as a C-ordered ``(N, rows)`` array (or one row for all points) and returns each output
    as ``(N, rows, cols)`` (``(N, rows)`` for a column output; with ``c_order`` a C-ordered array, else the
    transposed view of one), point by point as the function itself would, ``chunk`` points per compiled call
    through bound buffers (no CasADi matrices are built). The last points of a call, when they fill at most half
    a chunk, go through a map over ``chunk // TAIL`` points instead (a map evaluates all its points: 30 points
    cost 32 evaluations, not 256). Both maps and ``point``, the function itself (compiled), are in one library,
    where the function's C is compiled once (with ``flags``: see :func:`compile_function`). ``compile=False``
    maps an already compiled function (the maps call its library point by point: nothing new to compile).
    """

    TAIL = 16

    def __init__(self, function: ca.Function, chunk: int, shared: dict[int, np.ndarray] | None = None,
                 label: str = "columns", c_order: bool = False, flags=None, compile: bool = True):
        shared = shared or {}
        if any(function.nnz_out(i) != function.numel_out(i) for i in range(function.n_out())):
            symbols = function.sx_in()  # the buffers hold dense blocks
            function = ca.Function(function.name(), symbols, [ca.densify(e) for e in function.call(symbols)],
                                   function.name_in(), function.name_out(), {"cse": True})
        self.chunk, self.tail, self.c_order = chunk, max(1, chunk // self.TAIL), c_order
        sizes = (chunk, self.tail) if self.tail < chunk else (chunk,)
        maps = [function.map(f"map{n}_{function.name()}", "serial", n, sorted(shared), [], {}) for n in sizes]
        if compile:
            *compiled, self.point = compile_library([*maps, function], label, flags)
        else:  # an already compiled function: its maps call the library point by point, nothing new to compile
            compiled, self.point = maps, function
        self.function = compiled[0]
        self._keep = {}
        for i, value in shared.items():
            array = np.ascontiguousarray(value, dtype=float).ravel()
            if array.size != function.nnz_in(i):
                raise ValueError(f"{function.name()}: input {i} needs {function.nnz_in(i)} values, got {array.size}")
            self._keep[i] = array
        self._maps = [_MapBuffers(f, function, n, self._keep, c_order) for f, n in zip(compiled, sizes)]
        self.shapes = [function.size_out(i) for i in range(function.n_out())]

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        arrays = [np.asarray(a, dtype=float) for a in inputs]
        N = max([len(a) for a in arrays if a.ndim == 2], default=1)
        outputs = [np.empty((N, rows)) if cols == 1 else np.empty((N, rows, cols) if self.c_order else (N, cols, rows))
                   for rows, cols in self.shapes]
        rest = N % self.chunk if len(self._maps) > 1 and N % self.chunk <= self.chunk // 2 else 0
        for start in range(0, N - rest, self.chunk):
            self._maps[0].run(arrays, start, min(start + self.chunk, N - rest), outputs)
        for start in range(N - rest, N, self.tail):
            self._maps[1].run(arrays, start, min(start + self.tail, N), outputs)
        return [o if cols == 1 or self.c_order else o.transpose(0, 2, 1) for o, (_, cols) in zip(outputs, self.shapes)]


class _MapBuffers:
    """The bound buffers of one map (over ``points`` points) of ``function``; ``shared``: its bound inputs;
    ``c_order``: :class:`Columns`' layout of the outputs."""

    def __init__(self, mapped: ca.Function, function: ca.Function, points: int, shared: dict[int, np.ndarray],
                 c_order: bool):
        self.function = mapped  # the buffers write into memory this function's library owns
        self._buffer, self._trigger = mapped.buffer()
        self._in, self._out = [], []
        for i in range(function.n_in()):
            array = shared[i] if i in shared else np.zeros((points, function.nnz_in(i)))
            if i not in shared:
                self._in.append(array)
            self._buffer.set_arg(i, memoryview(array.reshape(-1)))
        for i in range(function.n_out()):
            rows, cols = function.size_out(i)
            array = np.zeros((points, cols, rows))  # column-major (rows x cols) blocks, one per point
            self._buffer.set_res(i, memoryview(array.reshape(-1)))
            self._out.append(array[:, 0, :] if cols == 1 else array.transpose(0, 2, 1) if c_order else array)

    def run(self, arrays: list[np.ndarray], start: int, stop: int, outputs: list[np.ndarray]) -> None:
        """Points ``start:stop`` of the inputs ``arrays`` (a 1-D array: the same for every point) into
        ``outputs``."""
        for buffer, a in zip(self._in, arrays, strict=True):
            buffer[: stop - start] = a[start:stop] if a.ndim == 2 else a
        self._trigger()
        for out, buffer in zip(outputs, self._out):
            out[start:stop] = buffer[: stop - start]


def _finisher(outputs, shapes):
    """The copy of the output buffers a call returns (one array bare, several as a tuple)."""
    if len(outputs) == 1 and len(shapes[0]) == 1:
        return outputs[0].copy
    views = [o.reshape(s, order="F") for o, s in zip(outputs, shapes)]  # views of the buffers, made once
    if len(views) == 1:
        return views[0].copy

    def finish():
        return tuple([v.copy() for v in views])

    return finish


def _caller(trigger, inputs, outputs, shapes):
    """The fastest plain-Python closure for this arity (see :class:`Evaluator`)."""
    finish = _finisher(outputs, shapes)
    if len(inputs) == 1:
        (a,) = inputs

        def call(x):
            a[:] = x
            trigger()
            return finish()
    elif len(inputs) == 2:
        a, b = inputs

        def call(x, y):
            a[:] = x
            b[:] = y
            trigger()
            return finish()
    else:
        def call(*args):
            for target, value in zip(inputs, args, strict=True):
                target[:] = value
            trigger()
            return finish()
    return call
