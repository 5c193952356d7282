"""The closed loop: one engine of composable parts, over K runs stepping side by side.

    plant (the true Robot) --x, x_dot--> sensors --readings (each at its rate, after its latency)-->
        state estimator --x_hat--> controller --tau--> delay --> zero-order hold --> plant

At a control rate (a digital loop), at every control instant ``k / rate``: the plant's state and its rate
feed the sensors (:mod:`framework.sensing`); the readings that reach the state estimator then
(:mod:`controllers.estimators`) give the state the controller is called with; its command reaches the plant
``delay_s`` later and is held until the next one arrives. The plant is integrated between those events by
one of two **integrator seams**: ``"scipy"`` (``solve_ivp`` over each interval of constant torque, the
output times inside it from its dense output: the reference) or ``"rk4"`` (the plant's compiled RK4 step,
:data:`SUBSTEPS` per interval between events, every run in one mapped call).

Without a control rate (continuous), a controller that is a pure function of the state
(``continuous = True``) is evaluated at every right-hand-side call of SciPy's integrator, one run at a time;
with ``compiled``, the runs whose controllers offer the same compiled law are integrated side by side, as one
system whose right-hand side is the law fused with the plant, mapped over the runs
(:func:`framework.simulate.integrate_side_by_side`: every run within the tolerances asked for).

**Controllers side by side.** Controllers that offer the same compiled law (``compiled_law()``, a
:class:`CompiledLaw`) are called in one mapped call for every run; where a law's check says it does not stand
for its controller (the built-in RAC near a singularity, where its Python call damps), that controller's own
call decides for that run and step. This fallback is written once, in :class:`Laws`. A controller class may
step its instances together (a class method ``group(controllers)`` returning a :class:`Group`: the adaptive
RAC's stacked least squares). Any other controller is called once per run.

**Every run ends with a status**: ``"ok"``; ``"diverged"`` (its state became non-finite, its hand position
error exceeded :attr:`Watch.diverged_above_m` or its orientation error :attr:`Watch.diverged_above_rad`
(each where its task tracks it), or the integrator's work exploded: step-size collapse);
``"failed"`` (its controller, sensor or estimator raised, or returned what the contract forbids). A run that
ended keeps its samples up to its end; the others go on unaffected.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, NamedTuple, Protocol

import casadi as ca
import numpy as np
from scipy.integrate import trapezoid
from scipy.spatial.transform import Rotation

from framework.compiled import Columns, CompiledFunctions, Evaluator
from framework.errors import ControlError, FrameworkError, SimulationError
from framework.model import Robot
from framework.sensing import is_stacked, schedule
from framework.simulate import (Trajectory, integrate_held, integrate_side_by_side, output_times, simulate,
                                state_rates)

from .discrete import SUBSTEPS, plant_step_function
from .feedback import Feedback

INTEGRATORS = ("scipy", "rk4")
# what a part's call may raise that ends its own run, not the runs stepping beside it
STEP_FAILURES = (FrameworkError, ValueError, ArithmeticError, np.linalg.LinAlgError)
STATUSES = ("ok", "diverged", "failed")


class PartFailure(Exception):
    """A part of one run failed (kept as that run's message)."""


def _failure(what: str, t: float, exc: BaseException) -> PartFailure:
    return PartFailure(f"{what} at t = {t:.6g} s: {type(exc).__name__}: {exc}")


# --- what the engine is given ------------------------------------------------------------------------------


class CompiledLaw(NamedTuple):
    """A controller's law as one compiled function, for the loop to call for many runs at once.

    ``function(t, x, *inputs) -> (tau, *outputs)`` (a :class:`casadi.Function`, already compiled: one
    function serves every controller of its structure); ``inputs`` this controller's numbers after
    ``(t, x)`` (its model's parameters, path, gains, ...); ``check(outputs, *limits) -> (valid, diagnostics)``
    says, for the rows of K runs (``outputs`` each (K, ...), ``limits`` this controller's ``limits`` stacked),
    where the law stands for the controller's own call (``valid`` (K,) bool; elsewhere the loop calls the
    controller) and the step's diagnostics (name -> (K,) array). ``symbolic``: the same function as an
    expression (SX), which a continuous loop fuses with the plant's dynamics (None: no fused loop)."""

    function: ca.Function
    inputs: list
    check: Callable
    limits: list
    symbolic: ca.Function | None = None


class Group(Protocol):
    """Controllers stepped together: ``reset(t0, X0) -> failures`` (per controller, None or the
    :class:`PartFailure` of its reset), then ``step(t, X, rows) -> answers``, one per row of ``rows`` (indices
    of the runs still going): ``(tau, diagnostics, wall_s, cpu_s)`` or the :class:`PartFailure` of that run."""

    def reset(self, t0: float, X0: np.ndarray) -> list:
        ...

    def step(self, t: float, X: np.ndarray, rows: list[int]) -> list:
        ...


@dataclass(frozen=True)
class Watch:
    """When a run has diverged: ``diverged_above_m`` the hand position error (m) and ``diverged_above_rad`` the
    hand orientation error angle (rad) beyond which it has lost its task (None: not checked), each checked only
    where the run's controller tracks it (its ``task``, :class:`controllers.task.Task`; a controller without one
    tracks the pose), every ``every_s`` of simulated time (a sampled loop, which ends the run there) or at every
    output sample (a continuous loop, judged after integrating: its samples kept); ``max_evaluations_per_s`` the
    integrator's right-hand-side evaluations per simulated second beyond which its step size has collapsed (a stiff
    or exploding loop)."""

    diverged_above_m: float | None = None
    diverged_above_rad: float | None = None
    every_s: float = 0.1
    max_evaluations_per_s: float = 2e4  # the Fig. 5 run takes about 270 a second, near a singularity 1 100

    def bounds(self, controller) -> tuple[float | None, float | None]:
        """The position and orientation bounds that judge ``controller``'s runs: a bound of a component its task
        leaves free is None."""
        rows = set(getattr(getattr(controller, "task", None), "rows", range(6)))
        return (self.diverged_above_m if rows & {0, 1, 2} else None,
                self.diverged_above_rad if rows & {3, 4, 5} else None)


# --- what the engine gives back ----------------------------------------------------------------------------


@dataclass
class StepLog:
    """What the controller did, recorded as the loop ran: one row per control step.

    ``t`` (K,) the step times, ``tau`` (K, n) the commands, ``compute_s`` (K,) the wall time of each call,
    ``cpu_s`` (K,) its CPU time, ``diagnostics`` the controller's own numbers per step (each a (K,) or (K, m)
    array). A continuous controller (evaluated at every solver step) logs every call of the integrator here.
    """

    t: np.ndarray
    tau: np.ndarray
    compute_s: np.ndarray
    diagnostics: dict[str, np.ndarray]
    cpu_s: np.ndarray | None = None


@dataclass
class ClosedLoopRun:
    """A closed-loop simulation and what the controller did along it.

    ``error`` (N, 6) is ``e1..e6``: the hand position error ``p - p_d`` in Σ_I (m) and ``φ``, the rotation
    vector of the orientation error ``R R_d^T`` (desired to actual attitude, in Σ_I; rad): the error the RAC law
    feeds back; ``orientation_error`` its angle ``|φ|``. ``steps`` is the controller's log (:class:`StepLog`); ``diagnostics`` its numbers
    at the output samples (the step in force there; for a continuous controller, its value at that state).
    ``control_period`` is None for a continuous controller. ``status`` is ``"ok"``, ``"diverged"`` or
    ``"failed"`` (``message`` says why); a run that ended early has its samples up to its end. ``estimator``: what
    a state estimator that measures its own consistency reported per control step (``nees`` and ``nees_dof``,
    its normalised estimation error squared against the true state and its degrees of freedom), else empty.
    """

    controller: object
    trajectory: Trajectory
    error: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray
    steps: StepLog
    diagnostics: dict[str, np.ndarray]
    control_period: float | None = None
    status: str = "ok"
    message: str = ""
    estimator: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def t(self) -> np.ndarray:
        return self.trajectory.t

    @property
    def sigma_min(self) -> np.ndarray:
        return self.diagnostics["sigma_min"]

    @property
    def damping(self) -> np.ndarray:
        return self.diagnostics["damping"]

    @cached_property
    def base_rotation(self) -> np.ndarray:
        """Angle (rad) of the base's rotation from its start attitude, at every output sample."""
        q = self.trajectory.quat_B
        return (Rotation.from_quat(q) * Rotation.from_quat(q[0]).inv()).magnitude()

    @cached_property
    def metrics(self) -> dict:
        """Peak, RMS and final errors (RMS over the output samples), the controller's diagnostics' summaries
        where it reports them, peak torques, momentum drift, integrator evaluations, and the run's status."""
        rms = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
        out = {
            "status": self.status,
            "max_position_error_m": float(self.position_error.max()),
            "rms_position_error_m": rms(self.position_error),
            "final_position_error_m": float(self.position_error[-1]),
            "max_orientation_error_rad": float(self.orientation_error.max()),
            "rms_orientation_error_rad": rms(self.orientation_error),
            "final_orientation_error_rad": float(self.orientation_error[-1]),
            **diagnostic_summary(self.diagnostics, self.steps.diagnostics),
            "max_abs_torque_Nm": np.abs(self.trajectory.tau).max(axis=0).tolist(),
            "momentum_drift": self.trajectory.momentum_drift(),
            "nfev": int(self.trajectory.solver["nfev"]),
        }
        if self.message:
            out["message"] = self.message
        return out

    @cached_property
    def effort(self) -> dict:
        """Base rotation, peak torque, control effort and the controller's compute time per step (wall and CPU;
        the first call, which loads or compiles, apart as ``first_call_s``)."""
        t, tau = self.trajectory.t, self.trajectory.tau
        wall, cpu = self.steps.compute_s, self.steps.cpu_s
        rest, cpu_rest = (wall[1:], cpu[1:]) if len(wall) > 1 else (wall, cpu)
        stats = lambda v: ({"median": float(np.median(v)), "max": float(v.max())} if len(v) else  # noqa: E731
                           {"median": math.nan, "max": math.nan})
        return {
            "max_base_rotation_rad": float(self.base_rotation.max()),
            "peak_torque_Nm": float(np.abs(tau).max()),
            "control_effort_N2m2s": float(trapezoid(np.sum(tau**2, axis=1), t)),
            "control_steps": int(len(wall)),
            "first_call_s": float(wall[0]) if len(wall) else None,
            "compute_time_per_step_s": stats(rest),
            "cpu_time_per_step_s": None if cpu_rest is None else stats(cpu_rest),
            "real_time_factor": float(t[-1] / max(rest.sum() * len(wall) / max(len(rest), 1), 1e-300)),
        }


def diagnostic_summary(diagnostics: dict, steps: dict) -> dict:
    """The summaries of the diagnostics a controller reports, at the output samples (``diagnostics``: the
    smallest singular value and the damping of a Jacobian inverse, the saturated fraction) and over its steps
    (``steps``: an iterative controller's ``converged_fraction``, the steps whose solve converged, from
    ``converged``, and ``fallback_steps``, from ``fallback``)."""
    out = {}
    if "sigma_min" in diagnostics and np.isfinite(diagnostics["sigma_min"]).any():
        out["min_singular_value"] = float(np.nanmin(diagnostics["sigma_min"]))
    if "damping" in diagnostics:
        damping = diagnostics["damping"]
        out["damped_fraction"] = float(np.mean(damping > 0))
        out["max_damping"] = float(np.nanmax(damping)) if np.isfinite(damping).any() else 0.0
    if "saturated" in diagnostics:
        out["saturated_fraction"] = float(np.mean(diagnostics["saturated"] > 0))
    if "converged" in steps:
        out["converged_fraction"] = float(np.mean(steps["converged"] > 0))
    if "fallback" in steps:
        out["fallback_steps"] = int(np.sum(steps["fallback"] > 0))
    return out


# --- controllers: one by one, one compiled law for many, or a class's own group -------------------------------


class _Log:
    """One run's controller log as it grows (rows of :class:`StepLog`)."""

    def __init__(self, n: int):
        self.n, self.t, self.tau, self.wall, self.cpu, self.diagnostics = n, [], [], [], [], []

    def add(self, t: float, tau: np.ndarray, diagnostics: dict, wall: float, cpu: float) -> None:
        self.t.append(t)
        self.tau.append(tau)
        self.diagnostics.append(diagnostics)
        self.wall.append(wall)
        self.cpu.append(cpu)

    def log(self) -> StepLog:
        keys = list(dict.fromkeys(k for d in self.diagnostics for k in d))
        diagnostics = {k: np.array([d.get(k, np.nan) for d in self.diagnostics], dtype=float) for k in keys}
        return StepLog(np.array(self.t), np.array(self.tau).reshape(-1, self.n), np.array(self.wall), diagnostics,
                       np.array(self.cpu))


def answer(controller, t: float, out, n: int) -> tuple[np.ndarray, dict]:
    """A controller's return value checked against the contract: ``tau`` (n finite numbers) or ``(tau,
    diagnostics)`` with a dict of finite numbers (scalars, or arrays of a fixed shape); PartFailure otherwise."""
    name = type(controller).__name__
    tau, diagnostics = out if isinstance(out, tuple) and len(out) == 2 else (out, {})
    try:
        tau = np.array(tau, dtype=float)
    except (TypeError, ValueError):
        raise PartFailure(f"controller {name} at t = {t:.6g} s returned {type(tau).__name__}, not {n} joint "
                          "torques") from None
    if tau.shape != (n,):
        raise PartFailure(f"controller {name} at t = {t:.6g} s returned shape {tau.shape}; it must return {n} "
                          "finite joint torques")
    if not np.all(np.isfinite(tau)):
        raise PartFailure(f"controller {name} at t = {t:.6g} s returned a non-finite torque")
    if not isinstance(diagnostics, dict):
        raise PartFailure(f"controller {name} at t = {t:.6g} s returned diagnostics of type "
                          f"{type(diagnostics).__name__}; they must be a dict of numbers")
    checked = {}
    for key, value in diagnostics.items():
        try:
            number = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise PartFailure(f"controller {name} at t = {t:.6g} s: diagnostic {key!r} is {value!r}, not a "
                              "number") from None
        if number.ndim != 0:
            raise PartFailure(f"controller {name} at t = {t:.6g} s: diagnostic {key!r} has shape "
                              f"{number.shape}; a diagnostic is one number per step")
        checked[str(key)] = float(number)
    return tau, checked


def call(controller, t: float, x: np.ndarray, n: int):
    """One call of a controller's own law, timed and checked: ``(tau, diagnostics, wall_s, cpu_s)``; what it
    raises (anything but Ctrl-C) becomes the run's :class:`PartFailure`."""
    view = x.copy()
    view.flags.writeable = False  # a controller may not change the state it is shown
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        out = controller(t, view)
    except (KeyboardInterrupt, SimulationError):
        raise
    except PartFailure:
        raise
    except BaseException as exc:  # a user's controller may fail in any way, sys.exit included
        raise _failure(f"controller {type(controller).__name__}", t, exc) from None
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    tau, diagnostics = answer(controller, t, out, n)
    return tau, diagnostics, wall, cpu


class Each:
    """Controllers called one by one, each on its run's state (the default group)."""

    def __init__(self, controllers: list, n: int):
        self.controllers, self.n = controllers, n

    def reset(self, t0: float, X0: np.ndarray) -> list:
        return reset_all(self.controllers, t0, X0)

    def step(self, t: float, X: np.ndarray, rows: list[int]) -> list:
        out = []
        for k in rows:
            try:
                out.append(call(self.controllers[k], t, X[k], self.n))
            except PartFailure as exc:
                out.append(exc)
        return out


def reset(controller, t0: float, x0: np.ndarray) -> None:
    """A controller's optional ``reset(t0, x0)``, its failure a :class:`PartFailure`."""
    if not hasattr(controller, "reset"):
        return
    try:
        controller.reset(t0, np.array(x0, dtype=float))
    except KeyboardInterrupt:
        raise
    except BaseException as exc:
        raise _failure(f"controller {type(controller).__name__}.reset", t0, exc) from None


def reset_all(controllers: list, t0: float, X0: np.ndarray) -> list:
    """Each controller reset on its start state: None, or the :class:`PartFailure` of its reset."""
    failures = []
    for c, x in zip(controllers, X0):
        try:
            reset(c, t0, x)
            failures.append(None)
        except PartFailure as exc:
            failures.append(exc)
    return failures


class Laws:
    """Controllers offering one compiled law (:class:`CompiledLaw`, the same function and check), called for
    every run in one mapped call; where the law's check fails for a run, that controller's own call decides
    (the one fallback of the engine). A step's compute time is the mapped call's over the runs."""

    def __init__(self, controllers: list, laws: list[CompiledLaw], n: int):
        self.controllers, self.n, self.check = controllers, n, laws[0].check
        self.columns = Columns(laws[0].function, len(controllers), compile=False)
        self.inputs = [np.array([law.inputs[i] for law in laws]) for i in range(len(laws[0].inputs))]
        self.limits = [np.array([law.limits[i] for law in laws]) for i in range(len(laws[0].limits))]

    def refresh(self, k: int, law: CompiledLaw) -> None:
        """Run ``k``'s law inputs replaced (its controller's model changed)."""
        for stacked, value in zip(self.inputs, law.inputs):
            stacked[k] = value

    def reset(self, t0: float, X0: np.ndarray) -> list:
        return reset_all(self.controllers, t0, X0)

    def step(self, t: float, X: np.ndarray, rows: list[int]) -> list:
        wall, cpu = time.perf_counter(), time.process_time()
        outputs = self.columns(np.array([t]), X[rows], *[v[rows] for v in self.inputs])
        valid, diagnostics = self.check(outputs, *[v[rows] for v in self.limits])
        wall, cpu = (time.perf_counter() - wall) / len(rows), (time.process_time() - cpu) / len(rows)
        columns = {name: np.asarray(v, dtype=float).tolist() for name, v in diagnostics.items()}  # (floats, at once)
        out = []
        for i, k in enumerate(rows):
            if not valid[i]:
                try:
                    out.append(call(self.controllers[k], t, X[k], self.n))
                except PartFailure as exc:
                    out.append(exc)
                continue
            out.append((outputs[0][i], {name: v[i] for name, v in columns.items()}, wall, cpu))
        return out


def offers(controller, capability: str):
    """The optional parts of the controller contract (:mod:`controllers.registry`), asked in one place:
    ``"law"`` its compiled law or None, ``"group"`` its class's ``group`` or None, ``"continuous"``,
    ``"loop_gain"`` its linearised loop gain or None."""
    if capability == "law":
        law = getattr(controller, "compiled_law", None)
        return law() if callable(law) else None
    if capability == "group":
        group = getattr(type(controller), "group", None)
        return group if callable(group) else None
    if capability == "continuous":
        return bool(getattr(controller, "continuous", False))
    if capability == "loop_gain":
        gain = getattr(controller, "loop_gain", None)
        return gain if callable(gain) else None
    raise ValueError(f"unknown controller capability {capability!r}")


def groups(controllers: list, n: int, compiled: bool) -> list[tuple[list[int], Group]]:
    """The controllers' groups, each with the indices of its runs: a class's own ``group``, the controllers of
    one compiled law (``compiled``), the rest one by one."""
    keys = []
    laws = {}
    for k, c in enumerate(controllers):
        group = offers(c, "group")
        law = offers(c, "law") if compiled and group is None else None
        if group is not None:
            keys.append(("group", group))
        elif law is not None:
            laws[k] = law
            keys.append(("law", id(law.function), id(law.check)))
        else:
            keys.append(("each",))
    out = []
    for key in dict.fromkeys(keys):
        rows = [k for k, other in enumerate(keys) if other == key]
        members = [controllers[k] for k in rows]
        if key[0] == "group":
            out.append((rows, key[1](members)))
        elif key[0] == "law":
            out.append((rows, Laws(members, [laws[k] for k in rows], n)))
        else:
            out.append((rows, Each(members, n)))
    return out


# --- sensing and estimation --------------------------------------------------------------------------------


class Sensing:
    """The sensors of K runs: each due at its rate, its readings delivered after its latency; the noise of run
    ``k`` from ``default_rng([seed, draws[k]])``, one generator per run and sensor."""

    def __init__(self, plant: Robot, feedback: Feedback, draws: list, period: float):
        self.K, self.period = len(draws), period
        self.sensors = []
        for j, part in enumerate(feedback.sensors):
            made = part.make(plant, part.options)
            stacked = is_stacked(made)
            instances = [made] if stacked else [made] + [part.make(plant, part.options) for _ in draws[1:]]
            rate, latency = schedule(made)
            rngs = [feedback.rng(d, j) for d in draws]
            self.sensors.append({"part": part, "each": instances, "stacked": stacked, "rate": rate,
                                 "latency": latency, "rngs": rngs, "next": 0})
        self.pending: list = []

    def measure(self, t: float, X: np.ndarray, Xdot: np.ndarray, rows: list[int]) -> dict[str, np.ndarray]:
        """The readings (signal -> (K, width)) delivered at ``t``: those measured now or earlier whose latency
        has passed. A run whose sensor failed gets a :class:`PartFailure` in ``self.failures``."""
        X, Xdot = X.copy(), Xdot.copy()
        X.flags.writeable = Xdot.flags.writeable = False
        for s in self.sensors:
            if s["rate"] is not None:
                frame = int(math.floor(t * s["rate"] + 1e-9))
                if frame < s["next"]:
                    continue
                s["next"] = frame + 1
            readings = self._read(s, t, X, Xdot)
            self.pending.append((t + s["latency"], readings))
        delivered: dict[str, np.ndarray] = {}
        eps = 1e-9 * self.period
        due = [readings for arrival, readings in self.pending if arrival <= t + eps]  # in the order they were taken
        self.pending = [(arrival, readings) for arrival, readings in self.pending if arrival > t + eps]
        for readings in due:
            delivered.update(readings)
        return delivered

    def _read(self, s: dict, t: float, X: np.ndarray, Xdot: np.ndarray) -> dict[str, np.ndarray]:
        name = s["part"].name
        try:
            if s["stacked"]:
                return {k: np.asarray(v, dtype=float) for k, v in s["each"][0].measure(t, X, Xdot, s["rngs"]).items()}
            rows = [s["each"][k].measure(t, X[k], Xdot[k], s["rngs"][k]) for k in range(self.K)]
            return {key: np.array([np.asarray(r[key], dtype=float) for r in rows]) for key in rows[0]}
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # a user's sensor may fail in any way
            raise _failure(f"sensor {name}", t, exc) from None


class Estimation:
    """The state estimators of K runs (one stacked instance per model, or one per run), each given its run's
    controller model. ``noise``: what the loop adds to the estimator's options (rule 1 of the StateEstimator
    contract): the sensors' ``variances``, ``biases`` and ``latencies`` and the actuators' ``torque_variance``
    (:func:`noise_model`), a dict of variances alone, and per run ``identify`` (the link a controller learns) and
    ``groups`` (a key per run: runs of one model and controller class, and the controller's ``estimation_group``,
    may share what does not depend on their data)."""

    def __init__(self, feedback: Feedback, models: list, period: float, noise: dict):
        part = feedback.estimator
        noise = noise if "variances" in noise else {"variances": noise}
        per_run = {k: list(noise.get(k) or [None] * len(models)) for k in ("identify", "groups")}
        options = {**part.options, "period_s": period, **{k: v for k, v in noise.items() if k not in per_run}}
        self.name, self.K = part.name, len(models)
        cls = part.cls
        self.stacked = bool(getattr(cls, "stacked", False))
        self.each = [part.make(models, {**options, **per_run})] if self.stacked else \
            [part.make(m, {**options, **{k: v[j] for k, v in per_run.items()}}) for j, m in enumerate(models)]

    def reset(self, t0: float, X0: np.ndarray) -> None:
        self._guard(t0, lambda: [e.reset(t0, X0 if self.stacked else X0[k]) for k, e in enumerate(self.each)])

    def update(self, t: float, readings: dict, U: np.ndarray) -> np.ndarray:
        def run():
            if self.stacked:
                return np.asarray(self.each[0].update(t, readings, U), dtype=float)
            return np.array([e.update(t, {k: v[j] for k, v in readings.items()}, U[j])
                             for j, e in enumerate(self.each)], dtype=float)
        X = self._guard(t, run)
        if X.ndim != 2 or X.shape[0] != self.K:
            raise PartFailure(f"state estimator {self.name} at t = {t:.6g} s returned shape {X.shape}")
        return X  # (a run whose row is not finite ends alone: _Sampled.control)

    def _guard(self, t: float, run):
        try:
            return run()
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            raise _failure(f"state estimator {self.name}", t, exc) from None

    def _each(self, method: str) -> list | None:
        """Per run, what an optional method of the estimators gives (None if they have none)."""
        if not callable(getattr(self.each[0], method, None)):
            return None
        if self.stacked:
            return getattr(self.each[0], method)()
        return [getattr(e, method)() for e in self.each]

    def ended(self, t: float, runs: list[int]) -> None:
        """Tell a stacked estimator at ``t`` that runs ``runs`` ended (its optional ``ended(k)``, rule 7 of the
        StateEstimator contract: what they shared with the runs going on no longer stands for them)."""
        told = getattr(self.each[0], "ended", None) if self.stacked else None
        for k in runs if callable(told) else ():
            self._guard(t, lambda: told(k))

    def inform(self, t: float, controllers: list, rows: list[int]) -> None:
        """Pass each run's identified body (an estimator's optional ``identified()``: per run None or an estimate with
        ``theta``, ``covariance``, ``ratio`` and ``in_force``) to its controller's ``adopt(t, estimate)`` (rule 11 of
        the controller contract: the controller decides)."""
        found = self._guard(t, lambda: self._each("identified"))
        for k in rows if found else ():
            adopt = getattr(controllers[k], "adopt", None)
            taken = adopt(t, found[k]) if found[k] is not None and callable(adopt) else None
            told = getattr(self.each[0] if self.stacked else self.each[k], "adopted", None)
            if taken is not None and callable(told):  # what the controller took, its estimator's model takes too
                self._guard(t, lambda: told(k if self.stacked else 0, np.asarray(taken, dtype=float)))

    def nees(self, X: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """For the runs ``rows`` the NEES of the estimate against their true states ``X[rows]`` and its degrees of
        freedom, from an estimator's optional ``nees(X, rows)`` (a diagnostic: the estimators never see the truth
        otherwise); None if it has none or ``rows`` is empty."""
        if not len(rows) or not callable(getattr(self.each[0], "nees", None)):
            return None
        if self.stacked:
            return self.each[0].nees(X, rows)
        pairs = [self.each[k].nees(X[k][None, :], np.zeros(1, dtype=int)) for k in rows]
        return np.array([p[0][0] for p in pairs]), np.array([p[1][0] for p in pairs])


def noise_model(plant: Robot, feedback: Feedback) -> dict:
    """What the sensors declare of their errors (rules 3, 4 and 6 of the Sensor contract): each signal's
    ``variances``, ``biases`` and ``latencies`` (s), and the actuators' ``torque_variance`` (per joint)."""
    out = {"variances": {}, "biases": {}, "latencies": {}, "torque_variance": feedback.torque_sigma**2}
    for part in feedback.sensors:
        made = part.make(plant, part.options)
        declared = made.variances() if callable(getattr(made, "variances", None)) else {}
        out["variances"].update(declared)
        if callable(getattr(made, "biases", None)):
            out["biases"].update(made.biases())
        latency = schedule(made)[1]
        out["latencies"].update({signal: latency for signal in declared})
    return out


def variances(plant: Robot, feedback: Feedback) -> dict[str, float]:
    """Each measured signal's error variance, from the sensors that declare it (rule 3 of the Sensor contract)."""
    return noise_model(plant, feedback)["variances"]


# --- the integrator seams ----------------------------------------------------------------------------------


class RK4:
    """The compiled seam: every run's plant advanced by :data:`SUBSTEPS` RK4 steps per interval, in one
    mapped call (a run's torque held over the interval)."""

    name = "rk4"

    def __init__(self, plant: Robot, K: int, solver: dict, watch: Watch):
        self.columns = Columns(plant_step_function(plant), K, {3: plant.params}, compile=False)

    def advance(self, X: np.ndarray, U: np.ndarray, t0: float, t1: float, rows: list[int], times=()):
        """The states at ``t1`` (rows of ``X``), the right-hand-side evaluations it took, the runs that failed
        (none), and the states at ``times`` (none: the loop steps to each output time)."""
        out = X.copy()
        out[rows] = self.columns(X[rows], U[rows], np.array([t1 - t0]))[0]
        return out, 4 * SUBSTEPS, {}, []


class SciPy:
    """The reference seam: each run's plant integrated by ``solve_ivp`` over each interval of constant torque
    (:func:`framework.simulate.integrate_held`), the output times inside it from the solver's dense output; a
    run whose integration fails or whose step size collapses ends there (its message)."""

    name = "scipy"

    def __init__(self, plant: Robot, K: int, solver: dict, watch: Watch):
        self.plant, self.watch = plant, watch
        self.options = {k: solver[k] for k in ("method", "rtol", "atol", "max_step") if k in solver}

    def advance(self, X: np.ndarray, U: np.ndarray, t0: float, t1: float, rows: list[int], times=()):
        """As :meth:`RK4.advance`, with the states at ``times`` (within ``(t0, t1)``) from the dense output."""
        out, nfev, failures = X.copy(), 0, {}
        states = [X.copy() for _ in times]
        budget = max(1000, int(self.watch.max_evaluations_per_s * (t1 - t0)) + 1000)
        for k in rows:
            try:
                _, xs, f = integrate_held(self.plant, X[k], U[k], t0, t1, times, max_evaluations=budget,
                                          **self.options)
            except SimulationError as exc:
                failures[k] = str(exc)
                out[k] = np.nan
                continue
            out[k], nfev = xs[-1], max(nfev, f)
            for state, x in zip(states, xs[:-1]):
                state[k] = x
        return out, nfev, failures, states


# --- the loop ----------------------------------------------------------------------------------------------


@dataclass
class _Run:
    """One run's bookkeeping: its status, message and end time."""

    status: str = "ok"
    message: str = ""
    ended: float = math.inf


def simulate_runs(plant: Robot, controllers: list, x0, t_end: float, rate_hz: float | None = None,
                  feedback: Feedback | None = None, draws: list | None = None, *, integrator: str = "scipy",
                  compiled: bool = False, watch: Watch = Watch(), consistency: list | None = None,
                  **solver) -> list[ClosedLoopRun]:
    """Closed-loop runs of ``controllers`` on the plant from ``x0``, side by side (module docstring).

    ``rate_hz``: the control rate (None or 0: continuous, one run at a time, or with ``compiled`` those of one
    compiled law side by side); ``feedback``: what the controllers see (default ideal), run ``k`` with the noise of
    ``draws[k]``; ``integrator``: ``"scipy"`` or ``"rk4"`` (a control rate only); ``compiled``: call compiled laws
    where controllers offer them; ``watch``: when a run has diverged; ``consistency``: per run, whether its state
    estimator's consistency is measured (its NEES per step, where the estimator offers one:
    ``ClosedLoopRun.estimator``; default every run's); ``solver``: keywords of :func:`framework.simulate` (``method``,
    ``rtol``, ``atol``, ``dt``: the output interval; none: the control instants).
    """
    feedback = feedback or Feedback()
    draws = list(draws) if draws is not None else [None] * len(controllers)
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    if len(draws) != len(controllers):
        raise ValueError(f"{len(controllers)} controllers for {len(draws)} draws")
    x0 = np.array(x0, dtype=float)
    if not rate_hz:
        if not feedback.ideal:
            raise ControlError("feedback through sensors or with a delay needs a control rate ([control] rate_hz)")
        return _continuous_runs(plant, controllers, x0, t_end, compiled, watch, solver)
    return _sampled(plant, controllers, x0, t_end, 1.0 / rate_hz, feedback, draws, integrator, compiled, watch,
                    solver, consistency)


def _sampled(plant, controllers, x0, t_end, period, feedback, draws, integrator, compiled, watch, solver,
             consistency=None):
    loop = _Sampled(plant, controllers, x0, t_end, period, feedback, draws, integrator, compiled, watch, solver,
                    consistency)
    for k in range(loop.steps + 1):
        if not loop.alive():
            break
        loop.control(k)
        loop.advance(k)
        loop.watch_errors(k)
    return [loop.result(k) for k in range(len(controllers))]


class _Sampled:
    """The state of K runs stepping side by side at one control rate: the parts, the held and pending
    commands, the output samples so far (``out``: ``(t, X, U)``), each run's bookkeeping."""

    def __init__(self, plant, controllers, x0, t_end, period, feedback, draws, integrator, compiled, watch, solver,
                 consistency=None):
        K, n = len(controllers), plant.n_inputs
        self.plant, self.controllers, self.x0, self.t_end, self.period = plant, controllers, x0, t_end, period
        self.feedback, self.watch, self.K = feedback, watch, K
        self.runs, self.logs = [_Run() for _ in controllers], [_Log(n) for _ in controllers]
        self._alive = list(range(K))
        self.steps = int(math.ceil(t_end / period - 1e-9))
        self.t_out = output_times(t_end, solver["dt"]) if solver.get("dt") else \
            np.linspace(0.0, t_end, self.steps + 1)
        self.seam = (RK4 if integrator == "rk4" else SciPy)(plant, K, solver, watch)
        self.forward = plant.columns("forward_dynamics", K)
        self.sensing = Sensing(plant, feedback, draws, period)
        models = [getattr(c, "model", plant) for c in controllers]  # (rule 3; a controller without one: the plant's)
        identify = [getattr(c, "identifies", None) for c in controllers]  # a controller learning a body's parameters
        shared = [(id(m), type(c).__name__, getattr(c, "estimation_group", None)) for m, c in zip(models, controllers)]
        self.estimation = Estimation(feedback, models, period, {**noise_model(plant, feedback), "identify": identify,
                                                                 "groups": shared})
        self.stepping = groups(controllers, n, compiled)
        self.X, self.current, self.pending = np.tile(x0, (K, 1)), np.zeros((K, n)), deque()
        self.commanded = self.current  # what the controllers commanded (the plant gets it with the actuators' noise)
        self.actuators = None if not feedback.torque_sigma else feedback.torque_sigma * np.stack(
            [feedback.actuator_rng(d).standard_normal((self.steps + 1, n)) for d in draws], axis=1)
        self.ended: list[int] = []  # the runs ended since the state estimator was last told
        self.nees: list = []  # per step, the NEES of the runs measured (self.measured) and its degrees of freedom
        self.measured = np.flatnonzero(np.ones(K, bool) if consistency is None else np.asarray(consistency, bool))
        self.place = {int(k): i for i, k in enumerate(self.measured)}
        self.out, self.j, self.nfev, self.eps = [], 0, 0, 1e-12 * period
        self.check_every = max(1, int(round(watch.every_s / period)))
        self.bounds = [watch.bounds(c) for c in controllers]
        self.targets: dict = {}  # per path (kept with it): its targets at the output samples
        try:
            self.estimation.reset(0.0, self.X)
        except PartFailure as exc:
            self.end_all(str(exc), 0.0)
        for members, group in self.stepping:
            for k, failure in zip(members, group.reset(0.0, self.X[members])):
                if failure is not None:
                    self.end(k, "failed", str(failure), 0.0)

    def alive(self) -> list[int]:
        return self._alive

    def end(self, k: int, status: str, message: str, t: float) -> None:
        """Run ``k`` ends at ``t`` (its first end only counts)."""
        if self.runs[k].status == "ok":
            self.runs[k].status, self.runs[k].message, self.runs[k].ended = status, message, t
            self._alive = [r for r in self._alive if r != k]
            self.ended.append(k)  # (the state estimator is told at the next instant)

    def end_non_finite(self, X: np.ndarray, t: float) -> None:
        """End the runs whose row of ``X`` is not finite."""
        for r in np.flatnonzero(~np.isfinite(X).all(axis=1)):
            if r in self._alive:
                self.end(int(r), "diverged", f"the closed loop became non-finite at t = {t:.6g} s", t)

    def end_all(self, message: str, t: float) -> None:
        for k in self.alive():
            self.end(k, "failed", message, t)

    def control(self, k: int) -> None:
        """Control instant ``k``: the plant's rates, the sensors, the estimator, the controllers; the new
        commands pending for their arrival ``delay_s`` later."""
        if k == self.steps:
            return
        t0 = k * self.period
        Xdot = self.forward(self.X, self.current)[0]
        self.end_non_finite(Xdot, t0)
        rows, X_live, Xdot_live = self.alive(), self.X, Xdot
        if len(rows) < self.K:  # the parts of the runs that ended see their start (ignored)
            dead = np.ones(self.K, bool)
            dead[rows] = False
            X_live, Xdot_live = self.X.copy(), Xdot.copy()
            X_live[dead], Xdot_live[dead] = self.x0, 0.0
        try:
            self.estimation.ended(t0, self.ended)
            self.ended = []
            X_seen = self.estimation.update(t0, self.sensing.measure(t0, X_live, Xdot_live, rows), self.commanded)
            self.estimation.inform(t0, self.controllers, rows)
        except PartFailure as exc:
            self.end_all(str(exc), t0)
            return
        for r in np.flatnonzero(~np.isfinite(X_seen).all(axis=1)):
            if r in rows:
                self.end(int(r), "failed", f"state estimator {self.estimation.name} at t = {t0:.6g} s returned a "
                                           "non-finite state", t0)
        rows = self.alive()
        consistency = self.estimation.nees(X_live, self.measured)
        if consistency is not None:
            self.nees.append(consistency)
        command, live = self.current.copy(), set(rows)
        for members, group in self.stepping:
            mine = [(r, i) for i, r in enumerate(members) if r in live]
            if not mine:
                continue
            for (r, _), a in zip(mine, group.step(t0, X_seen[members], [i for _, i in mine])):
                if isinstance(a, PartFailure):
                    self.end(r, "failed", str(a), t0)
                    continue
                command[r] = a[0]
                self.logs[r].add(t0, *a)
        noisy = command if self.actuators is None else command + self.actuators[k]
        self.pending.append((t0 + self.feedback.delay_s, noisy, command))

    def advance(self, k: int) -> None:
        """Through control period ``k``: commands arriving and output times in order, the plant integrated
        between them by the seam (the SciPy seam over each interval of constant torque, its outputs inside)."""
        t1, start, eps = min((k + 1) * self.period, self.t_end), min(k * self.period, self.t_end), self.eps
        while True:
            while self.pending and self.pending[0][0] <= start + eps:
                _, self.current, self.commanded = self.pending.popleft()
            while self.j < len(self.t_out) and self.t_out[self.j] <= start + eps:
                self.out.append((self.t_out[self.j], self.X.copy(), self.current.copy()))
                self.j += 1
            if k == self.steps or not self.alive():
                return
            arrival = self.pending[0][0] if self.pending else math.inf
            following = min(t1, arrival)
            rest = self.t_out[self.j:]
            inside = [] if self.seam.name == "rk4" else [t for t in rest if start + eps < t < following - eps]
            if self.seam.name == "rk4" and len(rest):
                following = min(following, rest[0])
            self.X, f, failures, states = self.seam.advance(self.X, self.current, start, following, self.alive(),
                                                            inside)
            for tk, Xk in zip(inside, states):
                self.out.append((tk, Xk, self.current.copy()))
                self.j += 1
            for r, message in failures.items():
                self.end(r, "diverged", message, start)
            self.nfev += f
            self.end_non_finite(self.X, following)
            start = following
            if following >= t1 - eps:
                return

    def result(self, k: int) -> ClosedLoopRun:
        """The :class:`ClosedLoopRun` of run ``k``: its samples up to its end (its start if it never started)."""
        run = self.runs[k]
        t, X, U = self.samples
        x, tau = X[:, k], U[:, k]
        keep = (t <= run.ended + 1e-12) & np.isfinite(x).all(axis=1)
        t, x, tau = (t[keep], x[keep], tau[keep]) if keep.any() else \
            (np.zeros(1), self.x0[None, :], np.zeros((1, self.plant.n_inputs)))
        steps = self.logs[k].log()
        info = dict(method=self.seam.name, nfev=self.nfev, control_period=self.period)
        path = self.controllers[k].path
        whole = len(t) == len(self.samples[0])  # (the runs that went to the end share their path's targets)
        if whole and id(path) not in self.targets:
            self.targets[id(path)] = (path, path_targets(path, t))
        out = _assemble(self.plant, self.controllers[k], t, x, tau, steps, _at_samples(steps, t, self.period),
                        self.period, info, run, targets=self.targets[id(path)][1] if whole else None)
        if self.nees and k in self.place:
            i = self.place[k]
            out.estimator = {"nees": np.array([v[i] for v, _ in self.nees]),
                             "nees_dof": np.array([dof[i] for _, dof in self.nees])}
        return out

    @cached_property
    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The output samples so far as arrays: times (N,), states (N, K, nx), held commands (N, K, n)."""
        n = self.plant.n_inputs
        return (np.array([sample[0] for sample in self.out]),
                np.array([sample[1] for sample in self.out]).reshape(len(self.out), self.K, -1),
                np.array([sample[2] for sample in self.out]).reshape(len(self.out), self.K, n))

    def watch_errors(self, k: int) -> None:
        """Every ``watch.every_s``: end the runs whose hand is further from its path than the watch's bounds of
        what their tasks track (:meth:`Watch.bounds`)."""
        rows = self.alive()
        if (self.watch.diverged_above_m is None and self.watch.diverged_above_rad is None) or not rows or \
                (k % self.check_every and k != self.steps):
            return
        t = min((k + 1) * self.period, self.t_end)
        p, R, _ = self.plant.columns("hand_state", max(1, len(rows)))(self.X[rows])
        targets = {}  # (the runs' paths are mostly one: each asked once)
        for r in rows:
            path = self.controllers[r].path
            if id(path) not in targets:
                targets[id(path)] = path(t)
        near = np.linalg.norm(p - np.array([targets[id(self.controllers[r].path)].p for r in rows]), axis=1)
        for i, r in enumerate(rows):
            bounds = self.bounds[r]
            if bounds[1] is None and (bounds[0] is None or near[i] <= bounds[0]):
                continue  # (within its bound: the rest judges the runs beyond it, or whose orientation is bounded)
            target = targets[id(self.controllers[r].path)]
            distance = [np.linalg.norm(p[i] - target.p)] if bounds[0] is not None else None
            angle = [Rotation.from_matrix(R[i] @ target.R.T).magnitude()] if bounds[1] is not None else None
            found = _beyond(bounds, [t], distance, angle)
            if found is not None:
                self.end(r, "diverged", found[1], t)


def _assemble(plant, controller, t, x, tau, steps, diagnostics, period, info, run: _Run,
              watch: Watch | None = None, xdot: np.ndarray | None = None, targets=None) -> ClosedLoopRun:
    """The one place a :class:`ClosedLoopRun` is made: the trajectory's rates (``xdot``, if simulate gave them; else
    computed when first read, :class:`_Rated`), the tracking errors (against ``targets``, the path's at ``t``, if
    known); a continuous run (``watch`` given) judged by the watch's bounds at every output sample."""
    traj = Trajectory(plant, t, x, tau, xdot, info) if xdot is not None else _Rated(plant, t, x, tau, None, info)
    error, angle = tracking_errors(plant, controller.path, t, x, targets)
    found = _beyond(watch.bounds(controller), t, np.linalg.norm(error[:, :3], axis=1), angle) \
        if watch is not None and run.status == "ok" else None
    if found is not None:  # (its samples kept to the end it was integrated to)
        run.status, run.ended, run.message = "diverged", *found
    return ClosedLoopRun(controller, traj, error, np.linalg.norm(error[:, :3], axis=1), angle, steps, diagnostics,
                         period, run.status, run.message)


class _Rated(Trajectory):
    """A sampled loop's :class:`~framework.simulate.Trajectory`, its rates ``xdot`` (the plant's forward dynamics at
    its samples) computed when first read (a study of the errors alone never reads them)."""

    @property
    def xdot(self) -> np.ndarray:
        if self._xdot is None:
            self._xdot = state_rates(self.robot, self.x, self.tau)
        return self._xdot

    @xdot.setter
    def xdot(self, value) -> None:
        self._xdot = value


def _beyond(bounds: tuple, t, distance, angle) -> tuple[float, str] | None:
    """The first sample (times ``t``) at which the hand is further from its path than ``bounds``
    (:meth:`Watch.bounds`; ``distance`` and ``angle`` per sample, each needed only where its bound is set; the
    position judged first), as ``(time, message)``; None within them."""
    for values, bound, text, unit in ((distance, bounds[0], "{:.3g} m from its path", "m"),
                                      (angle, bounds[1], "turned {:.3g} rad from its path", "rad")):
        beyond = np.flatnonzero(~(np.asarray(values) <= bound)) if bound is not None else ()
        if len(beyond):
            k = int(beyond[0])
            return float(t[k]), (f"the hand is {text.format(float(values[k]))} at t = {t[k]:.6g} s (diverged above "
                                 f"{bound:g} {unit})")
    return None


def path_targets(path, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The desired hand positions (N, 3) and rotations (N, 3, 3) of ``path`` at times ``t``."""
    if callable(getattr(path, "samples", None)):  # a path that gives every sample at once
        return path.samples(t)
    targets = [path(tk) for tk in t]
    return np.array([g.p for g in targets]), np.array([g.R for g in targets])


def tracking_errors(plant: Robot, path, t: np.ndarray, x: np.ndarray, targets=None) -> tuple[np.ndarray, np.ndarray]:
    """``e1..e6`` (N, 6) and the orientation error angle (N,) of the hand against ``path`` at times ``t``:
    ``e1..e3 = p - p_d`` and ``e4..e6 = φ``, the rotation vector of ``R R_d^T`` (Σ_I); the angle is ``|φ|``.
    ``targets``: :func:`path_targets` of ``path`` at ``t`` if known."""
    p, R, _ = plant.columns("hand_state", max(1, min(len(t), 1024)))(x)
    p_d, R_d = path_targets(path, t) if targets is None else targets
    errors, angle = np.full((len(t), 6), np.inf), np.full(len(t), np.inf)
    finite = np.isfinite(R).all(axis=(1, 2)) & np.isfinite(p).all(axis=1)  # a huge state's hand may overflow
    R_error = Rotation.from_matrix(R[finite] @ R_d[finite].transpose(0, 2, 1)) if finite.any() else None
    if R_error is not None:
        errors[finite] = np.column_stack([p[finite] - p_d[finite], R_error.as_rotvec()])
        angle[finite] = R_error.magnitude()
    return errors, angle


def _at_samples(log: StepLog, t: np.ndarray, period: float) -> dict[str, np.ndarray]:
    """Each diagnostic at the output times: the value of the control step in force there."""
    if not len(log.t):
        return {}
    index = np.minimum(np.floor(t / period + 1e-9).astype(int), len(log.t) - 1)
    return {k: v[index] for k, v in log.diagnostics.items()}


# --- continuous ---------------------------------------------------------------------------------------------


class _Collapse(Exception):
    pass


def _continuous(plant, controller, x0, t_end, compiled, watch, solver) -> ClosedLoopRun:
    """One continuous run: the controller evaluated at every right-hand-side call (its compiled law fused with
    the plant where it offers one and its check holds at every output sample; else its own call)."""
    if not offers(controller, "continuous"):
        raise ControlError(f"controller {type(controller).__name__} is not a pure function of the state (it has "
                           "no 'continuous = True'): give it a control rate ([control] rate_hz)")
    run = _Run()
    try:
        reset(controller, 0.0, x0)
    except PartFailure as exc:
        run.status, run.message = "failed", str(exc)
        return _stopped(plant, controller, x0, run)
    law = offers(controller, "law") if compiled else None
    if law is not None and law.symbolic is not None:
        result = _fused([controller], [law], plant, x0, t_end, watch, solver)[0]
        if result is not None:
            return result
    log, probe = _Log(plant.n_inputs), _Log(plant.n_inputs)
    budget = watch.max_evaluations_per_s * t_end + 1000

    def torque(t, x):
        if len(log.t) > budget:
            raise _Collapse()
        tau, diagnostics, wall, cpu = call(controller, t, x, plant.n_inputs)
        log.add(t, tau, diagnostics, wall, cpu)
        return tau

    def at_samples(t, X):  # the commands at the output samples, with their diagnostics there (not the solver's)
        for tk, xk in zip(t, X):
            probe.add(tk, *call(controller, tk, xk, plant.n_inputs))
        return np.array(probe.tau).reshape(-1, plant.n_inputs)

    torque.samples = at_samples
    try:
        traj = simulate(plant, x0, t_end, torque=torque, **solver)
    except _Collapse:
        run.status, run.message = "diverged", (f"the integrator's step size collapsed: more than {budget:.3g} "
                                               f"evaluations for {t_end:g} s")
        return _stopped(plant, controller, x0, run, log)
    except PartFailure as exc:
        run.status, run.message = "failed", str(exc)
        return _stopped(plant, controller, x0, run, log)
    except SimulationError as exc:
        run.status, run.message = "diverged", str(exc)
        return _stopped(plant, controller, x0, run, log)
    return _assemble(plant, controller, traj.t, traj.x, traj.tau, log.log(), probe.log().diagnostics, None,
                     traj.solver, run, watch, traj.xdot)


SIDE_BY_SIDE_FROM = 8  # continuous runs of one law integrated side by side from this many (at 2-4 the tighter
#                        tolerances cost about what the shared steps save: 44 and 31 ms a Fig. 5 run, 34 alone)


def _continuous_runs(plant, controllers, x0, t_end, compiled, watch, solver) -> list[ClosedLoopRun]:
    """The continuous runs: those whose controllers offer the same compiled law side by side (:func:`_fused`),
    every other one, and every one the side-by-side runs do not stand for, by :func:`_continuous`."""
    runs: list[ClosedLoopRun | None] = [None] * len(controllers)
    laws: dict[int, list[tuple[int, CompiledLaw]]] = {}
    for k, controller in enumerate(controllers if compiled and len(controllers) > 1 else ()):
        law = offers(controller, "law") if offers(controller, "continuous") else None
        if law is not None and law.symbolic is not None:
            try:
                reset(controller, 0.0, x0)
            except PartFailure:  # (its own run says so)
                continue
            laws.setdefault(id(law.symbolic), []).append((k, law))
    tried = set()  # the runs whose fused loop was tried: their own call is what is left
    for members in laws.values():
        if len(members) >= SIDE_BY_SIDE_FROM:
            for (k, _), run in zip(members, _fused([controllers[k] for k, _ in members], [law for _, law in members],
                                                   plant, x0, t_end, watch, solver)):
                runs[k] = run
                tried.add(k)
    return [run or _continuous(plant, c, x0, t_end, compiled and k not in tried, watch, solver)
            for k, (run, c) in enumerate(zip(runs, controllers))]


def _stopped(plant, controller, x0, run: _Run, log: _Log | None = None) -> ClosedLoopRun:
    """A run that could not start or did not finish: its start sample, its status and message."""
    tau = np.zeros((1, plant.n_inputs))
    steps = (log or _Log(plant.n_inputs)).log()
    return _assemble(plant, controller, np.zeros(1), x0[None, :], tau, steps, {}, None,
                     dict(method="none", nfev=0, control_period=None), run)


_FUSED: dict[tuple, CompiledFunctions] = {}


def fused_function(plant: Robot, law: CompiledLaw) -> ca.Function:
    """``rhs(t, x, plant_params, *law_inputs) -> (x_dot, *law outputs)``: the plant under the law, as one
    expression (the law's and the dynamics' common terms shared), compiled once per law and plant structure."""
    key = (id(law.symbolic), id(plant._functions))
    if key not in _FUSED:
        f, forward = law.symbolic, plant.symbolic("forward_dynamics")
        t, x = ca.SX.sym("t"), ca.SX.sym("x", plant.nx)
        P = ca.SX.sym("plant", forward.nnz_in(2))
        inputs = [ca.SX.sym(f"in{i}", f.sparsity_in(2 + i)) for i in range(f.n_in() - 2)]
        outs = f(t, x, *inputs)
        rhs = ca.Function("loop_rhs", [t, x, P, *inputs], [forward(x, outs[0], P), *outs[1:]], {"cse": True})
        _FUSED[key] = CompiledFunctions([rhs], f"loop-{f.name()}")
    return _FUSED[key]["loop_rhs"]


class _LawAtSamples:
    """The fused loop's law at the output samples: ``samples(t, X)`` its torques at all of them in one mapped call,
    its check's verdict (``valid``) and its log (``log``: the diagnostics, the call's time shared by the samples)."""

    CHUNK = 64
    _columns: dict[int, tuple] = {}  # per law function (kept alive with it): its map over CHUNK points

    def __init__(self, law: CompiledLaw, n: int):
        self.law, self.n, self.valid, self.log = law, n, True, None
        key = id(law.function)
        if key not in self._columns:
            self._columns[key] = (law.function, Columns(law.function, self.CHUNK, compile=False))
        self.columns = self._columns[key][1]

    def __call__(self, t, x):  # (simulate's torque callable: only samples() is called with a right-hand side)
        return self.samples(np.array([t]), x[None, :])[0]

    def samples(self, t: np.ndarray, X: np.ndarray) -> np.ndarray:
        wall, cpu = time.perf_counter(), time.process_time()
        outputs = self.columns(t[:, None], X, *[np.ravel(np.asarray(v, dtype=float)) for v in self.law.inputs])
        ok, diagnostics = self.law.check(outputs, *[np.asarray(v, dtype=float)[None, :] for v in self.law.limits])
        self.valid = bool(np.all(ok))
        tau = outputs[0]
        share = np.full(len(t), (time.perf_counter() - wall) / len(t))
        self.log = StepLog(np.array(t, dtype=float), tau.reshape(-1, self.n), share,
                           {k: np.asarray(v, dtype=float) for k, v in diagnostics.items()},
                           np.full(len(t), (time.process_time() - cpu) / len(t)))
        return tau


def _fused(controllers: list, laws: list[CompiledLaw], plant, x0, t_end, watch, solver) -> list[ClosedLoopRun | None]:
    """Continuous runs through the fused right-hand side (:func:`fused_function`, the laws' common function), side
    by side (:func:`~framework.simulate.integrate_side_by_side`; one run: :func:`~framework.simulate.simulate`),
    each law logged at the output samples (all in one mapped call); None for a run whose law's check fails at any
    of them, and for a run whose integration fails (undamped through a singularity, say; where runs side by side
    fail, each half is run on its own, down to the run alone): the controller's own call then decides the whole
    run."""
    fused, at_samples = fused_function(plant, laws[0]), [_LawAtSamples(law, plant.n_inputs) for law in laws]
    try:
        if len(laws) == 1:
            bound = {2 + i: np.asarray(v, dtype=float) for i, v in enumerate([plant.params, *laws[0].inputs])}
            one = Evaluator(fused, bound).call
            traj = simulate(plant, x0, t_end, torque=at_samples[0], rhs=lambda t, x: one(t, x)[0], **solver)
            t, xs, taus, rates, info = traj.t, [traj.x], [traj.tau], [traj.xdot], traj.solver
        else:
            t, xs, info = integrate_side_by_side(plant, np.tile(x0, (len(laws), 1)), t_end,
                                                 _side_by_side(fused, plant, laws), **solver)
            taus, rates = [law_at.samples(t, x) for law_at, x in zip(at_samples, xs)], [None] * len(laws)
    except SimulationError:  # one run's step size collapsed, say: each half on its own, down to the one alone
        if len(laws) == 1:
            return [None]
        h = len(laws) // 2
        return [*_fused(controllers[:h], laws[:h], plant, x0, t_end, watch, solver),
                *_fused(controllers[h:], laws[h:], plant, x0, t_end, watch, solver)]
    return [_assemble(plant, controller, t, x, tau, law_at.log, law_at.log.diagnostics, None, info, _Run(), watch,
                      xdot) if law_at.valid else None
            for controller, law_at, x, tau, xdot in zip(controllers, at_samples, xs, taus, rates)]


def _side_by_side(fused: ca.Function, plant, laws: list[CompiledLaw]) -> Callable:
    """``rhs(t, X) -> X_dot`` of the runs under ``laws`` (one each) stacked: ``fused`` mapped over them."""
    K = len(laws)
    columns = Columns(fused, K, shared={2: plant.params}, compile=False)
    inputs = [np.array([np.ravel(np.asarray(law.inputs[i], dtype=float)) for law in laws])
              for i in range(len(laws[0].inputs))]
    T = np.empty((K, 1))

    def rhs(t, X):
        T[:] = t
        return columns(T, X.reshape(K, plant.nx), *inputs)[0].ravel()

    return rhs
