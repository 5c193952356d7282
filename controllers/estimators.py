"""State estimators of the loop: the measurements of a control instant -> the state the controller is called with.

The contract (:class:`StateEstimator`) is what a user's own estimator obeys, named in a config as
``estimator = { type = "module:Class", options = { ... } }``. Built-in estimators (:data:`ESTIMATORS`):

* ``exact``: the ideal feedback's: the state measured by the ``state`` sensor, as it is;
* ``none``: the measurements as they come: measured joint angles and rates (rates by differences of
  consecutive readings where none is measured); the base attitude integrated from the gyros' angular
  velocity (turned into Σ_I by the attitude so far, trapezoidal), or the tracker's attitude as read; the
  base position integrated from the measured base velocity, or the tracker's position as read (its rate by
  differences of consecutive readings). A tracker reading is held between its frames;
* ``kalman``: a kinematic Kalman filter per channel, independent of any inertial model: a joint's ``(q,
  qd)`` with its measured acceleration as the input, or ``(q, qd, qdd)`` driven by white jerk where only
  angles are measured; a base axis' linear ``(r, v)`` with the accelerometer as input, or ``(r, v, a)``
  driven by white jerk when a tracker measures ``r``; the angular ``(phi, w)`` (``phi`` the rotation vector
  turned since the start, Σ_I) with the angular accelerometer as input, or ``(phi, phi_dot, phi_ddot)`` when
  a tracker measures the attitude. The measured base signals are rotated into Σ_I with the estimated
  attitude. Its assumptions: white, independent measurement noise (quantization as uniform noise of
  variance ``step^2 / 12``), slowly varying accelerations (the input's variation within a step as process
  noise ``floor``), a known start at rest. It starts from the exact start state with zero covariance; a
  channel's covariance is shared by every run and axis (the same model and measurements);
* ``ekf``: an extended Kalman filter on the controller's own model (:mod:`controllers.ekf`).
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.spatial.transform import Rotation

from framework.sensing import quat_matrix, rotate, turn

from .ekf import ExtendedKalman

JERK = {"joint": 1.0, "linear": 0.01, "angular": 0.01, "floor": 1e-3}


@runtime_checkable
class StateEstimator(Protocol):
    """What a state estimator of the loop is.

    1. It is constructed as ``Class(model, options)``: ``model`` the controller's own
       :class:`~framework.model.Robot` (nominal, identified or true: a model-based estimator shows a wrong
       model), ``options`` the dict of its config table, to which the loop adds ``period_s`` (the control
       period), ``variances`` (each measured signal's error variance, from the sensors' ``variances()``),
       ``biases`` (the sensors' ``biases()``), ``latencies`` (each signal's sensor latency, s), ``torque_variance``
       (the actuators' noise per joint), and per run ``identify`` (the link its controller learns, or None) and
       ``groups`` (a key per run: runs of one model, controller class and ``estimation_group`` may share what does
       not depend on their data).
    2. ``reset(t0, x0) -> None`` starts it at the known start state ``x0`` (nx,) at ``t0``.
    3. ``update(t, measurements, tau) -> x_hat`` is called at every control instant ``t`` (the first at
       ``t0``) with the signals that reached it then (a dict of name -> 1-D array; a sensor that did not
       measure is absent) and ``tau``, the command applied to the plant since the previous instant; it
       returns the state estimate (nx,) in the layout of :mod:`framework.layout`, which the controller is
       called with. It must not keep references to ``measurements`` (the loop reuses them).
    4. ``stacked = True`` (optional class attribute): one instance serves the K runs stepping side by side. It
       is constructed as ``Class(models, options)`` with the list of the runs' models, and ``reset`` and
       ``update`` take the K runs' arrays: ``x0`` (K, nx), measurements (K, width), ``tau`` (K, n), returning
       (K, nx) (the built-ins do).
    5. ``nees(x, rows) -> (values, dof)`` (optional, a diagnostic): the normalised estimation error squared of the
       estimate against the true state ``x`` and its degrees of freedom, for the runs ``rows`` (indices into the
       stacked runs, whose consistency the loop measures; ``[0]`` for an instance of one run); the loop records it
       per step (``ClosedLoopRun.estimator``). The estimate never depends on it.
    6. ``identified() -> list`` (optional): per run None or an estimate of the body its controller identifies
       (``theta``, ``covariance``, ``ratio``, ``in_force``, ``momentum``: :class:`controllers.ekf.Identified`), which
       the loop hands to the controller's ``adopt`` (rule 11 of the controller contract); ``adopted(k, theta)``
       (optional) is then told what run ``k``'s controller took.
    7. ``ended(k)`` (optional, stacked): run ``k`` ended (diverged or failed) and the loop no longer uses its
       estimate; what the estimator shares between runs (the ``ekf``'s covariance of a group) must no longer depend
       on it. Called at the next control instant, before ``update``.
    """

    def reset(self, t0: float, x0: np.ndarray) -> None:
        ...

    def update(self, t: float, measurements: dict[str, np.ndarray], tau: np.ndarray) -> np.ndarray:
        ...


class Exact:
    """The measured state as it is (the ``state`` sensor's ``x``): the ideal feedback."""

    stacked = True

    def __init__(self, model, options: dict | None = None):
        pass

    def reset(self, t0: float, x0: np.ndarray) -> None:
        pass

    def update(self, t: float, measurements: dict, tau: np.ndarray) -> np.ndarray:
        return measurements["x"]


class _Estimate:
    """What the built-in estimators share: the layout, the control period and the start (the first update
    returns the known start state)."""

    stacked = True

    def __init__(self, model, options: dict | None = None):
        options = options or {}
        models = model if isinstance(model, list) else [model]  # stacked: the runs' models (one structure)
        self.layout, self.h = models[0].layout, float(options["period_s"])
        self.variances = dict(options.get("variances", {}))
        jerk = options.get("jerk") or {}
        self.jerk = {**JERK, **jerk}

    def reset(self, t0: float, x0: np.ndarray) -> None:
        self.x = np.array(x0, dtype=float)
        self.single = self.x.ndim == 1
        self.x = np.atleast_2d(self.x)
        view = self.layout.view(self.x)
        self.quat = view.quat_B / np.sqrt(np.sum(view.quat_B**2, axis=1))[:, None]
        self.started = False

    def update(self, t: float, measurements: dict, tau) -> np.ndarray:
        if not self.started:  # the start state is known: at rest in the start pose
            self.started = True
            self._start({k: np.atleast_2d(v) for k, v in measurements.items()})
            out = self.x.copy()
        else:
            out = self._update({k: np.atleast_2d(v) for k, v in measurements.items()})
        return out[0] if self.single else out

    def _start(self, m: dict) -> None:
        pass

    def _state(self, q, qd, r, quat, v, w) -> np.ndarray:
        view = self.layout.view(self.x)
        view.r_B[:], view.quat_B[:], view.q[:], view.v_B[:], view.w_B[:], view.qd[:] = r, quat, q, v, w, qd
        return self.x.copy()


def _angular_velocity(q0: np.ndarray, q1: np.ndarray, h: float) -> np.ndarray:
    """The angular velocities (Σ_I) turning attitudes ``q0`` into ``q1`` (quaternions (K, 4)) in ``h``."""
    return (Rotation.from_quat(q1) * Rotation.from_quat(q0).inv()).as_rotvec() / h


class Raw(_Estimate):
    """``none``: the measurements as they come (module docstring)."""

    def _start(self, m: dict) -> None:
        view = self.layout.view(self.x)
        self.last = {"q": view.q.copy(), "r_B": view.r_B.copy(), "quat_B": self.quat.copy()}

    def _update(self, m: dict) -> np.ndarray:
        h, view = self.h, self.layout.view(self.x)
        q = m.get("q", view.q)
        qd = m["qd"] if "qd" in m else (q - self.last["q"]) / h
        if "w_B" in m:  # gyros: the attitude turned by the mean of the last and the new angular velocity
            w = rotate(quat_matrix(self.quat), m["w_B"])
            self.quat = turn(0.5 * h * (view.w_B + w), self.quat)
        else:  # a tracker's attitude, held between its frames
            reading = m.get("quat_B", self.last["quat_B"])
            w, self.quat = _angular_velocity(self.last["quat_B"], reading, h), reading
        if "v_B" in m:  # accelerometers' velocity: the position dead-reckoned with the mean velocity
            v = rotate(quat_matrix(self.quat), m["v_B"])
            r = view.r_B + 0.5 * h * (view.v_B + v)
        else:
            r = m.get("r_B", self.last["r_B"])
            v = (r - self.last["r_B"]) / h
        self.last = {"q": np.array(q), "r_B": np.array(r), "quat_B": self.quat.copy()}
        return self._state(q, qd, r, self.quat, v, w)


class Channel:
    """A Kalman filter shared by ``k`` identical independent channels: states ``(order, k)`` (a value and its
    derivatives), one covariance. ``order`` 2 with a measured input (the derivative after the last state,
    held over the step: ``x+ = F x + G u``, its noise ``input_variance`` plus ``floor^2`` the process noise),
    else ``order`` 3 driven by white noise of ``density`` in its last derivative. ``variance``: of the value
    and of its rate when measured (the measurements of a step: any of them)."""

    def __init__(self, h: float, k: int, variance: dict[int, float], density: float = 0.0,
                 input_variance: float | None = None, floor: float = 0.0):
        order = 2 if input_variance is not None else 3
        self.F, self.Q = kinematic_model(h, order, density)
        self.G = None
        if input_variance is not None:
            self.G = np.array([h ** (order - i) / math.factorial(order - i) for i in range(order)])
            self.Q = np.outer(self.G, self.G) * (input_variance + floor**2)
        self.variance = {i: max(v, 1e-20) for i, v in variance.items()}
        self.state, self.P = np.zeros((order, k)), np.zeros((order, order))
        # the gains depend on the design and on which states were measured when, not on the data: one sequence per
        # design and history of measurements, shared by every run (the history's key grows step by step)
        self.key = b"".join(np.ascontiguousarray(a).tobytes() for a in (self.F, self.Q)) + repr(self.variance).encode()

    def predict(self, u: np.ndarray | None = None) -> None:
        self.state = self.F @ self.state + (0.0 if self.G is None else self.G[:, None] * u[None, :])

    def update(self, z: dict[int, np.ndarray]) -> None:
        """After each :meth:`predict`: ``z`` the measured states' values (k,) by index (0 the value, 1 its rate);
        none: prediction only. The covariance of this step: predicted from the last (zero at the exact start),
        then updated."""
        rows = tuple(sorted(z))
        self.key = hash((self.key, rows))
        if self.key not in _GAINS:
            P = self.F @ self.P @ self.F.T + self.Q
            K = None
            if rows:
                H, R = np.eye(len(P))[list(rows)], np.diag([self.variance[i] for i in rows])
                K = np.linalg.solve(H @ P @ H.T + R, H @ P).T
                P = (np.eye(len(P)) - K @ H) @ P
            _GAINS[self.key] = (K, P)
        K, self.P = _GAINS[self.key]
        if K is not None:
            self.state = self.state + K @ (np.stack([z[i] for i in rows]) - np.eye(len(self.P))[list(rows)] @ self.state)


_GAINS: dict[int, tuple] = {}


def kinematic_model(h: float, order: int, density: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F`` and process covariance ``Q`` of a chain of ``order`` integrators driven by white
    noise of ``density`` in its last derivative, over ``h`` (the discretised continuous white-noise model)."""
    F = np.array([[h ** (j - i) / math.factorial(j - i) if j >= i else 0.0 for j in range(order)]
                  for i in range(order)])
    Q = np.array([[density * h ** (2 * order - 1 - i - j) / ((order - 1 - i + order - 1 - j + 1)
                   * math.factorial(order - 1 - i) * math.factorial(order - 1 - j)) for j in range(order)]
                  for i in range(order)])
    return F, Q


class Kinematic(_Estimate):
    """``kalman``: kinematic Kalman filters per channel (module docstring). Options: ``jerk`` (the white-jerk
    densities ``joint``, ``linear``, ``angular`` where a channel has no measured input, and ``floor``).

    A channel without process noise (all of its densities, or its input's noise and ``floor``, zero) is
    refused: started exactly, its covariance would stay zero and the filter would never use a measurement."""

    def __init__(self, model, options: dict | None = None):
        super().__init__(model, options)
        v, j = self.variances, self.jerk
        rates = "w_B" in v  # gyros and accelerometers, or a tracker's poses
        noise = {"joint": v.get("qdd", 0.0) + j["floor"] ** 2 if "qd" in v else j["joint"],
                 "linear": v.get("a_B", 0.0) + j["floor"] ** 2 if rates else j["linear"],
                 "angular": v.get("alpha_B", 0.0) + j["floor"] ** 2 if rates else j["angular"]}
        still = [k for k, value in noise.items() if not value > 0]
        if still:
            what = "the accelerations' noise and kalman.floor" if rates else "the white-jerk densities kalman." + \
                ", kalman.".join(still)
            raise ValueError(f"kalman: the {', '.join(still)} channel(s) have no process noise ({what} are zero): "
                             "started exactly, the filter would never use a measurement; give a positive density")

    def _start(self, m: dict) -> None:
        K, n, view, v, j = len(self.x), self.layout.n, self.layout.view(self.x), self.variances, self.jerk
        self.rates = "w_B" in m  # gyros and accelerometers (inputs), or a tracker's poses (white jerk)
        flat = lambda a: a.reshape(-1)  # noqa: E731  (run-major: run k's channels together)
        if "qd" in m:
            self.joints = Channel(self.h, n * K, {0: v["q"], 1: v["qd"]}, input_variance=v["qdd"], floor=j["floor"])
        else:
            self.joints = Channel(self.h, n * K, {0: v["q"]}, j["joint"])
        self.joints.state[0], self.joints.state[1] = flat(view.q), flat(view.qd)
        if self.rates:
            self.linear = Channel(self.h, 3 * K, {1: v["v_B"]}, input_variance=v["a_B"], floor=j["floor"])
            self.angular = Channel(self.h, 3 * K, {1: v["w_B"]}, input_variance=v["alpha_B"], floor=j["floor"])
            self.linear.state[1] = flat(view.v_B)
            self.angular.state[1] = flat(view.w_B)  # state 0: the rotation vector turned since the start
            self.turned = np.zeros((K, 3))
        else:
            self.linear = Channel(self.h, 3 * K, {0: v["r_B"]}, j["linear"])
            self.angular = Channel(self.h, 3 * K, {0: v["quat_B"]}, j["angular"])
            self.start = Rotation.from_quat(self.quat)
        self.linear.state[0] = flat(view.r_B)

    def _update(self, m: dict) -> np.ndarray:
        K, n, h = len(self.x), self.layout.n, self.h
        flat = lambda a: a.reshape(-1)  # noqa: E731
        if self.rates:
            # the attitude first (the gyro's signals turned by the last attitude: an error of second order), then
            # the other base signals turned into Σ_I by the new attitude; the accelerations measured now (just
            # before the new command) are those of the torque held over the step, the filters' inputs
            R = quat_matrix(self.quat)
            self.angular.predict(flat(rotate(R, m["alpha_B"])))
            self.angular.update({1: flat(rotate(R, m["w_B"]))})
            turned, w = self.angular.state[0].reshape(K, 3).copy(), self.angular.state[1].reshape(K, 3)
            self.quat = turn(turned - self.turned, self.quat)
            self.turned, R = turned, quat_matrix(self.quat)
            self.joints.predict(flat(m["qdd"]) if "qdd" in m else None)
            self.joints.update({0: flat(m["q"]), 1: flat(m["qd"])} if "qd" in m else {0: flat(m["q"])})
            self.linear.predict(flat(rotate(R, m["a_B"])))
            self.linear.update({1: flat(rotate(R, m["v_B"]))})
        else:
            for channel in (self.joints, self.linear, self.angular):
                channel.predict()
            self.joints.update({0: flat(m["q"])} if "q" in m else {})
            self.linear.update({0: flat(m["r_B"])} if "r_B" in m else {})
            self.angular.update({0: flat((Rotation.from_quat(m["quat_B"]) * self.start.inv()).as_rotvec())}
                                if "quat_B" in m else {})
            phi, rate = self.angular.state[0].reshape(K, 3), self.angular.state[1].reshape(K, 3)
            self.quat = (Rotation.from_rotvec(phi) * self.start).as_quat()
            w = _angular_velocity((Rotation.from_rotvec(phi - h * rate) * self.start).as_quat(), self.quat, h)
        joints, base = self.joints.state.reshape(-1, K, n), self.linear.state.reshape(-1, K, 3)
        return self._state(joints[0], joints[1], base[0], self.quat, base[1], w)


ESTIMATORS = {"exact": Exact, "none": Raw, "kalman": Kinematic, "ekf": ExtendedKalman}
