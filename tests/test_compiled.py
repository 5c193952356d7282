"""Compiled functions: libraries of several functions, Columns' maps (full chunks and the tail), flags."""

import casadi as ca
import numpy as np
import pytest

from framework import compiled
from framework.compiled import Columns, Evaluator, compile_function, compile_library


def _function():
    """``(x (3), p (2)) -> (v (3), M (3 x 2))``, nonlinear in both."""
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    return ca.Function("probe", [x, p], [ca.sin(x) * p[0] + p[1], ca.cos(x) @ ca.exp(p).T], ["x", "p"], ["v", "M"])


def _pointwise(f, X, p):
    outs = [f(row, p) for row in X]
    return np.array([np.array(o[0]).ravel() for o in outs]), np.array([np.array(o[1]) for o in outs])


@pytest.mark.parametrize("c_order", [False, True])
def test_columns_match_the_function_point_by_point(c_order):
    """Every count of points (empty, inside the tail map, at and across chunk boundaries, through several
    chunks) gives the function's values point by point, exactly; the shapes are (N, rows) and (N, rows, cols),
    C-ordered with ``c_order``; the shared input is bound once."""
    f, p = _function(), np.array([0.7, -0.2])
    cols = Columns(f, 32, {1: p}, "test_compiled", c_order=c_order)
    assert cols.tail == 2
    X = np.random.default_rng(0).normal(size=(150, 3))
    for N in (0, 1, 2, 3, 15, 16, 17, 31, 32, 33, 48, 49, 64, 65, 97, 150):
        v, M = cols(X[:N])
        v0, M0 = _pointwise(f, X[:N], p)
        assert v.shape == (N, 3) and M.shape == (N, 3, 2)
        if N:
            assert np.array_equal(v, v0) and np.array_equal(M, M0)
        assert M.flags.c_contiguous == c_order or N <= 1
    point = cols.point(X[5], p)
    assert np.array_equal(np.array(point[1]), _pointwise(f, X[5:6], p)[1][0])


def test_a_library_holds_every_function_it_is_given(tmp_path, monkeypatch):
    """compile_library: one library file for a function and its map, each callable by name; flags go into the
    cache key (another file at -O0), the values are the same; FFSR_OPT=0 (the test suite's) builds the default
    flags' functions at -O0 (no third file)."""
    monkeypatch.setenv("FFSR_CACHE", str(tmp_path))
    monkeypatch.delenv("FFSR_OPT", raising=False)  # the default, -O1
    if compiled._compiler() is None:
        pytest.skip("no C compiler")
    f = _function()
    mapped = f.map("map4_probe", "serial", 4, [1], [], {})
    fast = compile_library([mapped, f], "test_compiled")
    slow = compile_library([mapped, f], "test_compiled", flags=["-O0"])
    assert [g.name() for g in fast] == ["map4_probe", "probe"]
    assert len(list(tmp_path.glob("test_compiled-map4_probe-*.so"))) == 2
    X, p = np.random.default_rng(1).normal(size=(3, 4)), np.array([0.3, 1.1])
    for a, b in zip(fast[0](X, p), slow[0](X, p)):
        assert np.array_equal(np.array(a), np.array(b))
    assert np.array_equal(np.array(fast[1](X[:, 0], p)[1]), np.array(f(X[:, 0], p)[1]))
    monkeypatch.setenv("FFSR_OPT", "0")
    compile_library([mapped, f], "test_compiled")
    assert len(list(tmp_path.glob("test_compiled-map4_probe-*.so"))) == 2


def _every_operation():
    """A function with every operation the project's compiled code calls (sin and cos of one argument, which gcc
    turns into sincos at -O1; sqrt, atan2, fmin, fmax, exp, a branch-free if_else, divisions and squares)."""
    x, y = ca.SX.sym("x", 4), ca.SX.sym("y", 4)
    r = ca.sqrt(ca.sumsqr(x) + y[0] ** 2)
    a = ca.atan2(x[1], x[0]) + ca.sin(y) * ca.cos(y) / (1 + r)
    b = ca.fmin(ca.fmax(x * y, -0.5), 0.5) + ca.if_else(x > y, ca.exp(-y * y), x / (2 + y * y))
    return ca.Function("every_operation", [x, y], [a, b, ca.cos(a) @ ca.sin(b).T])


@pytest.mark.parametrize("name", ["forward_dynamics", "control_terms", "every_operation"])
def test_o0_and_o1_give_the_same_bits(paper, name):
    """-O0 (FFSR_OPT=0: the test suite's builds) and -O1 (the default) agree bit for bit on random inputs: on the
    paper robot's dynamics and control terms (its largest function) and on every operation the compiled code
    uses. No reassociation without fast-math, no FMA contraction at the default x86-64 target, the same libm."""
    if compiled._compiler() is None:
        pytest.skip("no C compiler")
    f = _every_operation() if name == "every_operation" else paper._functions.symbolic[name]
    bound = {} if name == "every_operation" else {f.n_in() - 1: paper.params}
    label = "test_compiled" if name == "every_operation" else "robot"  # (the suite's own -O0 build of the robot's)
    slow, fast = (Evaluator(compile_function(f, label, flags=[o]), bound) for o in ("-O0", "-O1"))
    rng = np.random.default_rng(3)
    for _ in range(50):
        args = [rng.normal(size=f.nnz_in(i)) for i in range(f.n_in() - len(bound))]
        a, b = slow(*args), fast(*args)
        assert all(np.array_equal(u, v) for u, v in zip(a if isinstance(a, tuple) else [a],
                                                        b if isinstance(b, tuple) else [b], strict=True))
