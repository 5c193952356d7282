"""Integrating a free-floating robot with :func:`scipy.integrate.solve_ivp`.

Two kinds of motion:

* **torque-driven**: ``torque(t, x) -> tau`` (a callable, a constant array or
  None for zero), integrated through the forward dynamics (a digital controller's
  zero-order hold is the closed loop's, :mod:`controllers.loop`, which integrates
  each interval of constant torque by :func:`integrate_held`);
* **prescribed**: ``motion(t) -> (q, qd, qdd)`` fixes the joint accelerations
  (a driven joint along a profile, the others locked by brakes, as in the
  identification trials); the base moves freely and the torques the motion
  needs are recorded.

Either way the result is a :class:`Trajectory` with the states at the output
times and the derived signals (hand pose, momentum, energy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

from .budget import check_memory
from .compiled import Columns, Evaluator
from .errors import FrameworkError, SimulationError, SimulationInputError
from .holds import held_function
from .model import Robot


@dataclass
class Trajectory:
    """A simulated motion: ``t`` (N,), states ``x`` (N, nx), inputs ``tau`` (N, n_inputs: the joint torques, then
    with thrusters their wrench on the base), state rates ``xdot``.

    The torque at ``t[k]`` is the one applied (torque-driven) or needed
    (prescribed) at that instant; ``xdot[k]`` is the state derivative there,
    from which base and joint accelerations are read.
    """

    robot: Robot
    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    xdot: np.ndarray
    solver: dict = field(default_factory=dict)

    @property
    def r_B(self) -> np.ndarray:
        """Base frame origin in Σ_I, (N, 3)."""
        return self.robot.split(self.x)["r_B"]

    @property
    def quat_B(self) -> np.ndarray:
        """Base attitude quaternions (x y z w, base frame -> Σ_I), (N, 4)."""
        return self.robot.split(self.x)["quat_B"]

    @property
    def q(self) -> np.ndarray:
        """Joint angles, (N, n)."""
        return self.robot.split(self.x)["q"]

    @property
    def v_B(self) -> np.ndarray:
        """Inertial velocity of the base frame origin in Σ_I, (N, 3)."""
        return self.robot.split(self.x)["v_B"]

    @property
    def w_B(self) -> np.ndarray:
        """Base angular velocity in Σ_I, (N, 3)."""
        return self.robot.split(self.x)["w_B"]

    @property
    def qd(self) -> np.ndarray:
        """Joint rates, (N, n)."""
        return self.robot.split(self.x)["qd"]

    @property
    def qdd(self) -> np.ndarray:
        """Joint accelerations (N, n) at the output samples."""
        return self.robot.split(self.xdot)["qd"]

    @property
    def base_acceleration(self) -> tuple[np.ndarray, np.ndarray]:
        """Inertial acceleration of the base origin and base angular acceleration, in Σ_I."""
        parts = self.robot.split(self.xdot)
        return parts["v_B"], parts["w_B"]

    @cached_property
    def hand(self) -> tuple[np.ndarray, np.ndarray]:
        """Hand positions (N, 3) and rotations (N, 3, 3) in Σ_I."""
        poses = [self.robot.hand_pose(x) for x in self.x]
        return np.array([p for p, _ in poses]), np.array([R for _, R in poses])

    @cached_property
    def momentum(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear momentum P and angular momentum L about Σ_I's origin, (N, 3) each."""
        h = np.array([np.concatenate(self.robot.momentum(x)) for x in self.x])
        return h[:, :3], h[:, 3:]

    @cached_property
    def energy(self) -> np.ndarray:
        """Kinetic energy (N,) at the output samples (J)."""
        return np.array([self.robot.kinetic_energy(x) for x in self.x])

    def momentum_drift(self) -> dict[str, float]:
        """Largest change of P and L from their initial values, absolute and relative.

        The relative figures divide by a momentum scale of the motion: the
        momentum a body with the whole system's mass (or largest principal
        inertia about its mass centre) would have carrying the motion's peak
        kinetic energy. Zero momentum, the usual case, has no scale of its own.
        """
        P, L = self.momentum
        dP = float(np.max(np.linalg.norm(P - P[0], axis=1)))
        dL = float(np.max(np.linalg.norm(L - L[0], axis=1)))
        T = max(float(self.energy.max()), 1e-300)
        m = self.robot.total_mass
        inertia = float(np.linalg.eigvalsh(self.robot.system_inertia(self.x[0])[2]).max())
        P_scale = max(np.linalg.norm(P[0]), np.sqrt(2 * m * T))
        L_scale = max(np.linalg.norm(L[0]), np.sqrt(2 * inertia * T))
        return {"linear_abs": dP, "angular_abs": dL, "linear_rel": dP / P_scale, "angular_rel": dL / L_scale}


def output_times(t_end: float, dt: float) -> np.ndarray:
    """Every ``dt`` from 0, ending exactly on ``t_end`` (``k dt`` can round past it: 24 * 0.05 > 1.2)."""
    t = np.arange(int(np.floor(t_end / dt + 1e-9)) + 1) * dt
    if t_end - t[-1] > 1e-9 * dt:
        return np.append(t, t_end)
    t[-1] = t_end
    return t


def simulate(robot: Robot, x0, t_end: float, torque=None, motion: Callable | None = None, *, method: str = "DOP853",
             rtol: float = 1e-9, atol: float = 1e-12, max_step: float = np.inf, dt: float | None = 0.01, t_eval=None,
             rhs: Callable | None = None, hold: str | None = None) -> Trajectory:
    """Integrate the robot from ``x0`` over ``[0, t_end]``.

    Parameters
    ----------
    robot : Robot
        The plant.
    x0 : array (nx,)
        Initial state (layout in :mod:`framework.model`).
    torque : callable ``(t, x) -> tau``, array (n_inputs,) or None
        The plant's input (torque-driven motion): the joint torques, then for a robot with thrusters their wrench
        on the base (:attr:`Robot.n_inputs`). None is zero.
    motion : callable ``t -> (q, qd, qdd)``, optional
        A prescribed joint motion instead of torques; the initial joint angles
        and rates are taken from ``motion(0)``.
    method, rtol, atol, max_step
        Passed to :func:`scipy.integrate.solve_ivp`.
    dt, t_eval
        Output times: every ``dt`` s (and ``t_end``; ``dt <= t_end``), or ``t_eval`` (increasing, in [0, t_end]).
    rhs : callable ``(t, x) -> x_dot``, optional
        A continuous closed loop as one function (e.g. compiled with the plant); ``torque`` only reports.
        A torque callable offering ``samples(t, X) -> (len(t), n_inputs)`` gives the torques at every output time
        at once (a controller's log: its values there apart from the solver's calls).
    hold : {"attitude_hold", "pose_hold"}, optional
        With ``motion``: the base's actuators hold it while the arm follows the motion (:mod:`framework.holds`;
        the wheels' accelerations are solved, the motion's ignored); None: the base floats free.

    Returns
    -------
    Trajectory
        The states at the output times, and what derives from them (hand, momentum, energy).

    Raises
    ------
    SimulationInputError
        A wrong argument (shape, non-finite value, times), before integrating (also a ValueError).
    ConfigError
        The output samples would exceed the memory budget (:mod:`framework.budget`).
    SimulationError
        The solver failed or the state stopped being finite (the message gives the time).
    """
    x0 = _initial_state(robot, x0)
    t_end = _positive(t_end, "t_end", robot)
    t_eval = _output_grid(robot, t_end, dt, t_eval)
    options = _solver_options(robot, method, rtol, atol, max_step)
    if rhs is not None and motion is not None:
        raise _refuse(robot, "a given right-hand side integrates torque-driven motion only")
    if hold is not None and motion is None:
        raise _refuse(robot, "a held base needs a prescribed motion")
    if motion is not None:
        t, x, tau, xdot, nfev = _run_prescribed(robot, motion, x0, t_end, t_eval, options, hold)
    else:
        t, x, tau, xdot, nfev = _run_torque(robot, torque, x0, t_end, t_eval, options, rhs)
    info = dict(method=method, rtol=rtol, atol=atol, nfev=nfev, control_period=None)
    return Trajectory(robot, t, x, np.array(tau), np.array(xdot), info)


def state_rates(robot: Robot, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The state rates (N, nx) of the robot at the states ``x`` (N, nx) under the inputs ``tau`` (N, n_inputs): its
    forward dynamics at every sample, in one mapped call (up to 1024 samples a chunk)."""
    return robot.columns("forward_dynamics", max(1, min(len(x), 1024)))(x, tau)[0]


def integrate_side_by_side(robot: Robot, x0s, t_end: float, rhs: Callable, *, method: str = "DOP853",
                           rtol: float = 1e-9, atol: float = 1e-12, max_step: float = np.inf, dt: float | None = 0.01,
                           t_eval=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """``K`` torque-driven runs of the robot integrated as one system: ``rhs(t, X) -> X_dot``, ``X`` the ``K``
    states one after another (``K nx`` values), from the rows of ``x0s`` (K, nx). Returns the output times
    (:func:`simulate`'s ``dt``, ``t_eval``), the states there (K, N, nx) and the solver's information as
    :attr:`Trajectory.solver` gives it (the tolerances asked for; ``runs``: ``K``).

    One solver steps every run: one call of ``rhs`` serves all ``K`` (e.g. a compiled map), where ``K`` solvers
    would pay the solver's own overhead ``K`` times. Its error norm is the root mean square over the ``K nx``
    entries, which is at least ``1/sqrt(K)`` of any one run's own; the tolerances are therefore divided by
    ``sqrt(K)``, so that every run's error norm stays within the ``rtol`` and ``atol`` asked for (an 8th-order
    method takes ``K^(1/16)`` times the steps for it). Raises :class:`SimulationError` as :func:`simulate` does,
    for the whole system (which run failed is the caller's to find, e.g. by running it alone)."""
    X0 = np.array([_initial_state(robot, x) for x in np.atleast_2d(np.asarray(x0s, dtype=float))])
    t_end = _positive(t_end, "t_end", robot)
    K = len(X0)
    t_eval = _output_grid(robot, t_end, dt, t_eval, runs=K)
    options = _solver_options(robot, method, rtol, atol, max_step)
    shrink = math.sqrt(K)
    options["rtol"] /= shrink
    options["atol"] = np.tile(options["atol"], K) / shrink if isinstance(options["atol"], np.ndarray) \
        else options["atol"] / shrink
    t, x, nfev = _integrate(rhs, 0.0, t_end, X0.ravel(), t_eval, options, robot.name)
    info = dict(method=method, rtol=rtol, atol=atol, nfev=nfev, control_period=None, runs=K)
    return t, x.reshape(len(t), K, robot.nx).transpose(1, 0, 2), info


def integrate_held(robot: Robot, x, tau, t0: float, t1: float, times=(), *, method: str = "DOP853",
                   rtol: float = 1e-9, atol: float = 1e-12, max_step: float = np.inf,
                   max_evaluations: int | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """The plant from ``x`` at ``t0`` to ``t1`` with the torque ``tau`` held (one ``solve_ivp`` call): the
    times ``times`` (within ``(t0, t1)``) and ``t1``, the states there (from the solver's dense output), and the
    right-hand-side count. More than ``max_evaluations`` evaluations is a :class:`SimulationError` (the step
    size has collapsed)."""
    forward = robot.evaluator("forward_dynamics")
    u = np.asarray(tau, dtype=float)
    count = [0]

    def rhs(t, y):
        count[0] += 1
        if max_evaluations is not None and count[0] > max_evaluations:
            raise _Collapse(t)
        return forward(y, u)

    t_eval = np.unique(np.concatenate([[t0, t1], np.asarray(times, dtype=float)]))
    try:
        t, xs, nfev = _integrate(rhs, t0, t1, np.asarray(x, dtype=float), t_eval,
                                 dict(method=method, rtol=rtol, atol=atol, max_step=max_step), robot.name)
    except _Collapse as exc:
        raise SimulationError(f"{robot.name}: the integrator's step size collapsed at t = {exc.t:.6g} s (more than "
                              f"{max_evaluations} evaluations between t = {t0:.6g} s and {t1:.6g} s)") from None
    return t[1:], xs[1:], nfev


class _Collapse(Exception):
    def __init__(self, t):
        self.t = t


METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")


def _solver_options(robot: Robot, method: str, rtol, atol, max_step) -> dict:
    """solve_ivp's options, checked: a known method, a positive finite rtol, a finite atol >= 0 (one number, or
    one per state entry), a positive max_step (SciPy would warn and clip a negative tolerance, or run with a
    meaningless one)."""
    if method not in METHODS:
        raise _refuse(robot, f"method must be one of {', '.join(METHODS)}, got {method!r}")
    def number(v) -> bool:
        return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)

    if not (number(rtol) and rtol > 0):
        raise _refuse(robot, f"rtol must be a finite number positive, got {rtol!r}")
    per_entry = isinstance(atol, np.ndarray) and atol.shape == (robot.nx,)
    if not (bool(np.all(np.isfinite(atol)) and np.all(atol >= 0)) if per_entry else number(atol) and atol >= 0):
        raise _refuse(robot, f"atol must be a finite number at least 0 (atol: or {robot.nx} of them, one per state "
                      f"entry), got {atol!r}")
    if not (isinstance(max_step, (int, float, np.integer, np.floating)) and max_step > 0):
        raise _refuse(robot, f"max_step must be positive, got {max_step!r}")
    return dict(method=method, rtol=float(rtol), atol=atol if per_entry else float(atol), max_step=max_step)


def _refuse(robot: Robot, message: str) -> SimulationInputError:
    return SimulationInputError(f"{robot.name}: {message}")


def _initial_state(robot: Robot, x0) -> np.ndarray:
    """``x0`` as a new float array: the state's length, finite, with a non-zero base quaternion."""
    try:
        x0 = np.array(x0, dtype=float)
    except (TypeError, ValueError):
        raise _refuse(robot, f"the initial state x0 must be {robot.nx} numbers, got {type(x0).__name__}") from None
    if x0.shape != (robot.nx,):
        raise _refuse(robot, f"the state needs {robot.nx} values, got shape {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise _refuse(robot, "the initial state is not finite")
    quat = robot.view(x0).quat_B
    if not float(quat @ quat) > 1e-12:
        raise _refuse(robot, f"the initial state has a zero base quaternion quat_B = {quat.tolist()}")
    return x0


def _positive(value, name: str, robot: Robot) -> float:
    """A finite positive number of seconds."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _refuse(robot, f"{name} must be a number of seconds, got {type(value).__name__} {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise _refuse(robot, f"{name} must be positive, got {value}")
    return float(value)


def _output_grid(robot: Robot, t_end: float, dt, t_eval, runs: int = 1) -> np.ndarray | None:
    """The output times (None: the solver's own steps), checked against ``t_end`` and the memory budget (for
    ``runs`` runs' samples)."""
    if t_eval is not None:
        t_eval = np.asarray(t_eval, dtype=float)
        if t_eval.ndim != 1 or t_eval.size == 0 or not np.all(np.isfinite(t_eval)):
            raise _refuse(robot, f"t_eval must be a non-empty list of finite times, got shape {t_eval.shape}")
        if t_eval[0] < 0 or t_eval[-1] > t_end or np.any(np.diff(t_eval) <= 0):
            raise _refuse(robot, f"t_eval must increase within [0, t_end = {t_end:g}] s")
        samples = t_eval.size
    elif dt is not None:  # None, not 0, asks for the solver's own steps
        dt = _positive(dt, "dt", robot)
        if dt > t_end:
            raise _refuse(robot, f"the output interval dt = {dt:g} s is longer than t_end = {t_end:g} s: only the "
                                 "two end samples would be kept; choose dt <= t_end")
        samples = math.floor(t_end / dt + 1e-9) + 2
    else:
        return None
    per_sample = runs * _sample_bytes(robot)
    check_memory(samples * per_sample, f"{samples:.3g} output samples of {per_sample} bytes (state, its rate and "
                 "the torque, with the solver's copy)", f"simulate ({robot.name})")
    if t_eval is None and dt is not None:
        t_eval = output_times(t_end, dt)
    return t_eval


def _sample_bytes(robot: Robot) -> int:
    """Memory per output sample: the solver's state, ours and its rate (3 nx floats), the torque (n),
    and the Python objects of the per-sample rate and torque arrays (about 100 bytes each)."""
    return 8 * (3 * robot.nx + robot.n_inputs) + 2 * 100


def _run_prescribed(robot: Robot, motion, x0, t_end, t_eval, options, hold=None):
    """Prescribed joint motion (the base free, or held by its actuators: ``hold``): integrate, then the state rates
    and the inputs at the output times."""
    n = robot.n
    if hold is None or hold == "free_floating":
        prescribed, columns = robot.evaluator("prescribed_dynamics"), None
    else:
        f = held_function(robot, hold)
        prescribed = Evaluator(f, {2: robot.params}).call
        columns = Columns(f, 256, {2: robot.params}, compile=False)
    q0, qd0, qdd0 = (_joint_values(robot, v, f"motion(0)[{k}]") for k, v in enumerate(motion(0.0)))
    view = robot.view(x0)
    view.q[:], view.qd[:] = q0, qd0

    def joint_accelerations(t):
        qdd = motion(t)[2]
        if np.shape(qdd) != (n,):
            raise _refuse(robot, f"motion({t:g}) gives joint accelerations of shape {np.shape(qdd)}, not ({n},)")
        return qdd

    t, x, nfev = _integrate(lambda t, x: prescribed(x, joint_accelerations(t))[0], 0.0, t_end, x0,
                            t_eval, options, robot.name)
    if hasattr(motion, "samples"):  # the motion at every output time at once
        qdd = np.asarray(motion.samples(t)[2], dtype=float)
    else:
        qdd = np.array([joint_accelerations(tk) for tk in t])
    xdot, tau = (columns or robot.columns("prescribed_dynamics", max(1, min(len(t), 1024))))(x, qdd)
    if tau.shape[1] < robot.n_inputs:  # a free base: no thrust
        tau = np.hstack([tau, np.zeros((len(tau), robot.n_inputs - tau.shape[1]))])
    return t, x, tau, xdot, nfev


def _run_torque(robot: Robot, torque, x0, t_end, t_eval, options, rhs=None):
    """Torque-driven motion (``rhs``: a continuous loop's own right-hand side, the torque then only reporting):
    states, torques and state rates."""
    samples = getattr(torque, "samples", None)
    torque = _as_torque(robot, torque)
    forward = robot.evaluator("forward_dynamics")
    rhs = rhs or (lambda t, x: forward(x, torque(t, x)))
    t, x, nfev = _integrate(rhs, 0.0, t_end, x0, t_eval, options, robot.name)
    if callable(samples):  # the torques at every output sample in one call
        tau = np.asarray(samples(t, x), dtype=float)
        if tau.shape != (len(t), robot.n_inputs):
            raise _refuse(robot, f"the torque callable's samples() returned shape {tau.shape} for {len(t)} output "
                                 f"times; it needs ({len(t)}, {robot.n_inputs})")
        return t, x, tau, state_rates(robot, x, tau), nfev
    tau = [np.asarray(torque(tk, xk), dtype=float) for tk, xk in zip(t, x)]
    return t, x, tau, [forward(xk, uk) for xk, uk in zip(x, tau)], nfev


def _joint_values(robot: Robot, value, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (robot.n,) or not np.all(np.isfinite(array)):
        raise _refuse(robot, f"{name} must be {robot.n} finite values (one per joint), got {array.tolist()}")
    return array


def _as_torque(robot: Robot, torque) -> Callable:
    """``(t, x) -> tau`` of shape (n_inputs,): a callable's result is checked at every call (a scalar is refused)."""
    n = robot.n_inputs
    if torque is None:
        zero = np.zeros(n)
        return lambda t, x: zero
    if callable(torque):
        def checked(t, x):
            tau = torque(t, x)
            if np.shape(tau) != (n,):
                raise _refuse(robot, f"the torque callable returned shape {np.shape(tau)} at t = {t:g} s; "
                                     f"the torque needs {n} values ({_inputs(robot)})")
            return tau

        return checked
    constant = np.asarray(torque, dtype=float)
    if constant.shape != (n,):
        raise SimulationInputError(f"torque needs {n} values ({_inputs(robot)}), got shape {constant.shape}")
    return lambda t, x: constant


def _inputs(robot: Robot) -> str:
    return "one per joint" if robot.thrusters is None else f"{robot.n} joint torques and the thrusters' wrench (6)"


class _NonFinite(Exception):
    def __init__(self, t):
        self.t = t


def _integrate(rhs, t0, t1, x0, t_eval, options, name):
    def checked(t, x):
        xd = rhs(t, x)
        if not math.isfinite(xd.dot(xd)):  # NaN or inf anywhere (0.3 µs, against 2-3 µs for the dynamics)
            raise _NonFinite(t)
        return xd

    try:
        sol = solve_ivp(checked, (t0, t1), x0, t_eval=t_eval, **options)
    except _NonFinite as exc:
        raise SimulationError(
            f"{name}: the dynamics became non-finite at t = {exc.t:.6g} s (a non-finite torque, or a singular state)"
        ) from None
    except FrameworkError:  # a refused argument (a torque of the wrong shape), a controller's error: as raised
        raise
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise SimulationError(f"{name}: the right-hand side failed between t = {t0:.6g} s and {t1:.6g} s: {exc}") from None
    if sol.status < 0:  # (sol.t holds only the output times reached: none, for one step of a held torque)
        where = f"at t = {sol.t[-1]:.6g} s" if len(sol.t) else f"between t = {t0:.6g} s and {t1:.6g} s"
        raise SimulationError(f"{name}: integration failed {where} ({options['method']}): {sol.message}")
    return sol.t, sol.y.T, sol.nfev
