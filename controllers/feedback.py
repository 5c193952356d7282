"""What the controller sees: sensors, a state estimator and a computation delay between the plant and the law.

:class:`Feedback` describes the loop's measurement side; :meth:`Feedback.observer` makes, per run, an
:class:`Observer` that turns the plant's true state at a control instant into the state the controller is
called with. Ideal feedback (the default) passes the plant's state through, as the paper's simulation does.

Sensors (the suites of the identification, :mod:`framework.identification.sensors`):

* ``inertial``: base velocities and accelerations in the base frame (``v_B``, ``w_B``, ``a_B``, ``alpha_B``)
  and joint angles, rates and accelerations, each with zero-mean Gaussian noise (``sigma``, drawn by
  :func:`framework.identification.sensors.add_noise` in blocks of :data:`BLOCK` steps) and quantization
  (``quantum``). No sensor measures the base pose:
  it is dead-reckoned from the (estimated) base velocities, from the known start pose.
* ``camera``: a tracker gives the base position and attitude at its frame rate (two markers ``baseline`` apart,
  ``marker_sigma`` per axis: position noise ``marker_sigma / sqrt 2``, attitude noise ``sqrt 2 marker_sigma /
  baseline`` per axis, a 3-D reading of the planar tracker), the frame of a control step taken as the state at
  that step (its latency ignored); encoders give joint angles quantized to ``encoder_step``; no rate is
  measured.

Estimators:

* ``none``: the measurements as they come (camera: rates by differences of consecutive frames and encoder
  readings);
* ``kalman``: a kinematic Kalman filter, per channel and independent of any inertial model: a joint's
  ``(q, qd, qdd)``, a base axis' linear ``(v, a)`` and angular ``(w, alpha)`` in Σ_I (camera: a base
  axis' position and the attitude's rotation vector from the start, ``(r, v, a)``) follow white jerk of
  density ``jerk`` (``(unit/s^3)^2 / Hz``); the measured signals are rotated into Σ_I with the estimated
  attitude. Its assumptions: white, independent measurement noise (quantization as uniform noise of
  variance ``step^2 / 12``), slowly varying accelerations, a known start at rest. It starts from the
  exact start state with zero covariance. The pose is integrated from the filtered velocities.

The delay: the command computed at a control instant reaches the plant ``delay_s`` later (zero torque
before the first command arrives); the loop (:mod:`controllers.closed_loop`) applies it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from framework.errors import ConfigError
from framework.identification.regressors import MEASUREMENTS
from framework.identification.sensors import Record, add_noise, quantize

SUITES = ("ideal", "inertial", "camera")
BLOCK = 1000  # control steps of noise drawn at once
ESTIMATORS = ("none", "kalman")


@dataclass(frozen=True)
class Feedback:
    """The measurement side of the loop (see the module docstring).

    ``sigma``/``quantum``: per inertial signal (names of :data:`MEASUREMENTS`); ``camera``: ``rate_hz``,
    ``marker_sigma``, ``baseline``, ``encoder_step``; ``jerk``: the filter's white-jerk densities for
    ``joint``, ``linear`` and ``angular`` channels; ``seed``: the noise's seed (a run's draw is
    ``default_rng([seed, draw])``).
    """

    suite: str = "ideal"
    sigma: dict = field(default_factory=dict)
    quantum: dict = field(default_factory=dict)
    camera: dict = field(default_factory=dict)
    estimator: str = "none"
    jerk: dict = field(default_factory=lambda: {"joint": 1.0, "linear": 0.01, "angular": 0.01, "floor": 1e-3})
    delay_s: float = 0.0
    seed: int = 1

    def __post_init__(self):
        problems = []
        if self.suite not in SUITES:
            problems.append(f"suite {self.suite!r} is not one of {', '.join(SUITES)}")
        if self.estimator not in ESTIMATORS:
            problems.append(f"estimator {self.estimator!r} is not one of {', '.join(ESTIMATORS)}")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            problems.append(f"delay_s must be a finite number >= 0, got {self.delay_s}")
        if self.suite == "camera" and not self.camera.get("rate_hz", 0) > 0:
            problems.append("the camera suite needs a tracker rate > 0")
        if problems:
            raise ValueError("; ".join(problems))

    @property
    def ideal(self) -> bool:
        """The plant's exact state, undelayed: today's loop."""
        return self.suite == "ideal" and self.delay_s == 0

    @property
    def exact_state(self) -> bool:
        return self.suite == "ideal"

    def observer(self, n: int, period: float, draw: int | None = None) -> "Observer":
        """A fresh observer for one run at control ``period`` with the noise of ``default_rng([seed, draw])``:
        ``observe(t, x, xdot)`` on one state (nx,)."""
        if self.suite == "camera":
            return CameraObserver(self, n, period, self._rng(draw))
        return _One(self.observers(n, period, [draw]))

    def observers(self, n: int, period: float, draws: list) -> "Observer":
        """Fresh observers of runs stepping side by side, one per draw of ``draws`` (each as :meth:`observer`
        makes it): ``observe(t, X, Xdot)`` on the runs' states (K, nx), each run with its own noise."""
        if self.suite == "ideal":
            return Observer(n, period)
        if self.suite == "inertial":
            return InertialObserver(self, n, period, [self._rng(d) for d in draws])
        return _PerRun([CameraObserver(self, n, period, self._rng(d)) for d in draws])

    def _rng(self, draw: int | None) -> np.random.Generator:
        return np.random.default_rng([self.seed] if draw is None else [self.seed, draw])


class Observer:
    """Ideal feedback: the controller sees the plant's state. ``observe(t, x, xdot) -> x_seen``, on one
    state or on the states (K, nx) of runs side by side."""

    def __init__(self, n: int, period: float):
        self.n, self.period = n, period

    def reset(self, x0: np.ndarray) -> None:
        self.x = np.array(x0, dtype=float)

    def observe(self, t: float, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        return x


class _One(Observer):
    """One run through an observer of runs side by side."""

    def __init__(self, batch: Observer):
        self.batch = batch

    def reset(self, x0: np.ndarray) -> None:
        self.batch.reset(np.asarray(x0, dtype=float)[None, :])

    def observe(self, t: float, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        return self.batch.observe(t, x[None, :], xdot[None, :])[0]


class _PerRun(Observer):
    """Runs side by side through a single-run observer each."""

    def __init__(self, observers: list):
        self.observers = observers

    def reset(self, x0: np.ndarray) -> None:
        for observer, x in zip(self.observers, x0, strict=True):
            observer.reset(x)

    def observe(self, t: float, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        return np.array([o.observe(t, a, b) for o, a, b in zip(self.observers, x, xdot, strict=True)])


def kinematic_model(h: float, order: int, density: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F`` and process covariance ``Q`` of a chain of ``order`` integrators driven by white
    noise of ``density`` in its last derivative, over ``h`` (the discretised continuous white-noise model)."""
    F = np.array([[h ** (j - i) / math.factorial(j - i) if j >= i else 0.0 for j in range(order)]
                  for i in range(order)])
    Q = np.array([[density * h ** (2 * order - 1 - i - j) / ((order - 1 - i + order - 1 - j + 1)
                   * math.factorial(order - 1 - i) * math.factorial(order - 1 - j)) for j in range(order)]
                  for i in range(order)])
    return F, Q


class Channels:
    """A Kalman filter shared by ``k`` identical independent channels: states ``(order, k)`` (a value and its
    derivatives), one covariance. ``measured``: which states are measured, with noise ``variance``.

    Driven by a measured input (``input_variance`` given: the derivative after the last state, e.g. an
    accelerometer, held over the step: ``x+ = F x + G u``, its noise the process noise, plus ``floor`` for its
    variation within a step) or by white noise of ``density`` in that derivative (no input)."""

    def __init__(self, h: float, order: int, measured: list[int], variance: list[float], k: int,
                 density: float = 0.0, input_variance: float | None = None, floor: float = 0.0):
        self.F, self.Q = kinematic_model(h, order, density)
        self.G = None
        if input_variance is not None:
            self.G = np.array([h ** (order - i) / math.factorial(order - i) for i in range(order)])
            self.Q = np.outer(self.G, self.G) * (input_variance + floor**2)
        self.H = np.eye(order)[measured]
        self.R = np.diag(np.maximum(variance, 1e-20))
        self.state, self.P = np.zeros((order, k)), np.zeros((order, order))
        # the gains do not depend on the data: one sequence per filter design, shared by every run
        key = b"".join(np.ascontiguousarray(a).tobytes() for a in (self.F, self.Q, self.H, self.R))
        self.design, self.steps = _GAINS.setdefault(key, {"K": [], "P": np.zeros((order, order))}), 0

    def predict(self, u: np.ndarray | None = None) -> None:
        self.state = self.F @ self.state + (0.0 if self.G is None else self.G[:, None] * u[None, :])

    def update(self, z: np.ndarray) -> None:
        """``z``: (measured, k). The gain of this step: the covariance recursion from zero (the start is known)."""
        design = self.design
        if self.steps == len(design["K"]):
            P = self.F @ design["P"] @ self.F.T + self.Q
            K = np.linalg.solve(self.H @ P @ self.H.T + self.R, self.H @ P).T
            design["P"] = (np.eye(len(P)) - K @ self.H) @ P
            design["K"].append(K)
        K = design["K"][self.steps]
        self.steps += 1
        self.state = self.state + K @ (z - self.H @ self.state)


_GAINS: dict[bytes, dict] = {}


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (K, 3, 3) of quaternions (K, 4) ``(x, y, z, w)`` (normalised here)."""
    x, y, z, w = (q / np.sqrt(np.sum(q * q, axis=1))[:, None]).T
    R = np.empty((len(q), 9))
    R[:, 0], R[:, 1], R[:, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    R[:, 3], R[:, 4], R[:, 5] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    R[:, 6], R[:, 7], R[:, 8] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    return R.reshape(-1, 3, 3)


def rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R_k v_k`` for rotations (K, 3, 3) and vectors (K, 3)."""
    return np.matmul(R, v[:, :, None])[:, :, 0]


def turn(v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The quaternions (K, 4) of ``exp(v) R(q)``: each ``q`` turned by its rotation vector ``v`` (Σ_I)."""
    angle = np.sqrt(np.sum(v * v, axis=1))
    small = angle < 1e-8
    half = np.where(small, 0.5, np.sin(0.5 * angle) / np.where(small, 1.0, angle))
    a, aw = half[:, None] * v, np.cos(0.5 * angle)
    b, bw = q[:, :3], q[:, 3]
    cross = np.column_stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                             a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]])
    out = np.column_stack([aw[:, None] * b + bw[:, None] * a + cross, aw * bw - np.sum(a * b, axis=1)])
    return out / np.sqrt(np.sum(out * out, axis=1))[:, None]


def _variance(sigma: float, step: float) -> float:
    return sigma**2 + step**2 / 12.0


class InertialObserver(Observer):
    """The inertial suite with the estimator ``none`` or ``kalman`` (module docstring), for runs side by side:
    states (K, nx), one noise generator per run (``rngs``); the filters' channels of every run share one gain."""

    def __init__(self, fb: Feedback, n: int, period: float, rngs: list[np.random.Generator]):
        super().__init__(n, period)
        self.fb, self.rngs, K = fb, rngs, len(rngs)
        if fb.estimator == "kalman":
            v = {s: _variance(fb.sigma.get(s, 0.0), fb.quantum.get(s, 0.0)) for s in MEASUREMENTS}
            floor = fb.jerk["floor"]
            self.joints = Channels(period, 2, [0, 1], [v["q"], v["qd"]], n * K, input_variance=v["qdd"],
                                   floor=floor)
            self.linear = Channels(period, 2, [1], [v["v_B"]], 3 * K, input_variance=v["a_B"], floor=floor)
            self.angular = Channels(period, 2, [1], [v["w_B"]], 3 * K, input_variance=v["alpha_B"], floor=floor)

    def reset(self, x0: np.ndarray) -> None:
        self.x, n = np.array(x0, dtype=float), self.n
        q = self.x[:, 3:7]
        self.quat = q / np.sqrt(np.sum(q * q, axis=1))[:, None]
        self.noise, self.drawn = {}, BLOCK
        self.steps, self.turned = 0, np.zeros((len(self.x), 3))
        if self.fb.estimator == "kalman":
            flat = lambda a: a.reshape(-1)  # noqa: E731  (run-major: run k's channels together)
            self.joints.state[0], self.joints.state[1] = flat(self.x[:, 7 : 7 + n]), flat(self.x[:, 13 + n :])
            self.linear.state[0], self.linear.state[1] = flat(self.x[:, 0:3]), flat(self.x[:, 7 + n : 10 + n])
            self.angular.state[1] = flat(self.x[:, 10 + n : 13 + n])  # state 0: the rotation vector turned since the start

    def measure(self, x: np.ndarray, xdot: np.ndarray) -> dict[str, np.ndarray]:
        """One noisy sample (K, dim) of every inertial signal (base ones in the base frame)."""
        n = self.n
        Rt = quat_matrix(x[:, 3:7]).transpose(0, 2, 1)  # Σ_I -> base frame
        exact = {"q": x[:, 7 : 7 + n], "qd": x[:, 13 + n :], "qdd": xdot[:, 13 + n :],
                 "v_B": rotate(Rt, x[:, 7 + n : 10 + n]), "w_B": rotate(Rt, x[:, 10 + n : 13 + n]),
                 "a_B": rotate(Rt, xdot[:, 7 + n : 10 + n]), "alpha_B": rotate(Rt, xdot[:, 10 + n : 13 + n])}
        if self.drawn >= BLOCK:  # the next block of noise of every run (the identification's draw, on zeros)
            zeros = Record(np.zeros(BLOCK), {k: np.zeros((BLOCK, v.shape[1])) for k, v in exact.items()})
            blocks = [add_noise(zeros, self.fb.sigma, rng).signals for rng in self.rngs]
            self.noise, self.drawn = {k: np.stack([b[k] for b in blocks], axis=1) for k in exact}, 0
        k, self.drawn = self.drawn, self.drawn + 1
        return {name: quantize(value + self.noise[name][k], self.fb.quantum.get(name, 0.0))
                for name, value in exact.items()}

    def observe(self, t: float, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        m, n, h, K = self.measure(x, xdot), self.n, self.period, len(x)
        if self.steps == 0:  # the start state is known: at rest in the start pose
            self.steps = 1
            return self.x.copy()
        # the attitude first (the gyro's signals turned by the last attitude: an error of second order), then
        # the other base signals turned into Σ_I by the new attitude; the accelerations measured now (just
        # before the new command) are those of the torque held over the step, the filters' inputs
        if self.fb.estimator == "kalman":
            R = quat_matrix(self.quat)
            self.angular.predict(rotate(R, m["alpha_B"]).reshape(-1))
            self.angular.update(rotate(R, m["w_B"]).reshape(1, -1))
            turned, w = self.angular.state[0].reshape(K, 3).copy(), self.angular.state[1].reshape(K, 3)
            self.quat = turn(turned - self.turned, self.quat)
            self.turned, R = turned, quat_matrix(self.quat)
            self.joints.predict(m["qdd"].reshape(-1))
            self.joints.update(np.stack([m["q"].reshape(-1), m["qd"].reshape(-1)]))
            self.linear.predict(rotate(R, m["a_B"]).reshape(-1))
            self.linear.update(rotate(R, m["v_B"]).reshape(1, -1))
            j, b = self.joints.state.reshape(2, K, n), self.linear.state.reshape(2, K, 3)
            q, qd, r, v = j[0], j[1], b[0], b[1]
        else:
            w = rotate(quat_matrix(self.quat), m["w_B"])
            self.quat = turn(0.5 * h * (self.x[:, 10 + n : 13 + n] + w), self.quat)
            q, qd, v, r = m["q"], m["qd"], rotate(quat_matrix(self.quat), m["v_B"]), None
        return self._state(q, qd, v, w, r, h)

    def _state(self, q, qd, v, w, r, h) -> np.ndarray:
        """The states seen: the position dead-reckoned over ``h`` with the mean of the last and the new
        velocities (or the filter's ``r``), the attitude as turned."""
        n, x = self.n, self.x
        x[:, 0:3] = x[:, 0:3] + 0.5 * h * (x[:, 7 + n : 10 + n] + v) if r is None else r
        x[:, 3:7], x[:, 7 : 7 + n], x[:, 7 + n : 10 + n], x[:, 10 + n : 13 + n], x[:, 13 + n :] = \
            self.quat, q, v, w, qd
        return x.copy()


class CameraObserver(Observer):
    """The camera suite: tracked base pose at the tracker's rate, quantized encoders (module docstring)."""

    def __init__(self, fb: Feedback, n: int, period: float, rng: np.random.Generator):
        super().__init__(n, period)
        self.fb, self.rng = fb, rng
        c = fb.camera
        self.position_sigma = c["marker_sigma"] / math.sqrt(2.0)
        self.attitude_sigma = math.sqrt(2.0) * c["marker_sigma"] / c["baseline"]
        self.frame_period = 1.0 / c["rate_hz"]
        if fb.estimator == "kalman":
            step = c["encoder_step"]
            self.joints = Channels(period, 3, [0], [_variance(0.0, step)], n, fb.jerk["joint"])
            self.base = Channels(period, 3, [0], [self.position_sigma**2], 3, fb.jerk["linear"])
            self.turn = Channels(period, 3, [0], [self.attitude_sigma**2], 3, fb.jerk["angular"])

    def reset(self, x0: np.ndarray) -> None:
        self.x, n = np.array(x0, dtype=float), self.n
        self.start = Rotation.from_quat(self.x[3:7])
        self.last = None
        self.frames = 0
        if self.fb.estimator == "kalman":
            self.joints.state[0], self.base.state[0] = self.x[7 : 7 + n], self.x[0:3]

    def _frame(self, t: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The tracker's reading if a frame fell in the last control period: position, rotation vector from the start."""
        count = int(math.floor(t / self.frame_period + 1e-9))  # the latest frame at or before t
        if count < self.frames:  # seen already
            return None
        self.frames = count + 1
        r = x[0:3] + self.rng.normal(0.0, self.position_sigma, 3)
        turn = Rotation.from_rotvec(self.rng.normal(0.0, self.attitude_sigma, 3)) * Rotation.from_quat(x[3:7])
        return r, (turn * self.start.inv()).as_rotvec()

    def observe(self, t: float, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        n, step = self.n, self.fb.camera["encoder_step"]
        q = quantize(x[7 : 7 + n], step)
        frame = self._frame(t, x)
        if t == 0:
            self.last = (q, self.x[0:3].copy(), np.zeros(3))
            return self.x.copy()
        if self.fb.estimator == "kalman":
            return self._filtered(q, frame)
        r, phi = (self.last[1], self.last[2]) if frame is None else frame
        h = self.period
        qd, v = (q - self.last[0]) / h, (r - self.last[1]) / h
        w = _angular_velocity(self.last[2], phi, h)
        self.last = (q, r, phi)
        return self._state(q, qd, r, phi, v, w)

    def _filtered(self, q, frame) -> np.ndarray:
        for filt in (self.joints, self.base, self.turn):
            filt.predict()
        self.joints.update(q[None, :])
        if frame is not None:
            self.base.update(frame[0][None, :])
            self.turn.update(frame[1][None, :])
        phi, phi_rate = self.turn.state[0], self.turn.state[1]
        w = _angular_velocity(phi - self.period * phi_rate, phi, self.period)
        return self._state(self.joints.state[0], self.joints.state[1], self.base.state[0], phi,
                           self.base.state[1], w)

    def _state(self, q, qd, r, phi, v, w) -> np.ndarray:
        n, x = self.n, self.x
        x[0:3], x[3:7], x[7 : 7 + n] = r, (Rotation.from_rotvec(phi) * self.start).as_quat(), q
        x[7 + n : 10 + n], x[10 + n : 13 + n], x[13 + n :] = v, w, qd
        return x.copy()


def _angular_velocity(phi0, phi1, h) -> np.ndarray:
    """The angular velocity (Σ_I) turning the rotation ``exp(phi0)`` into ``exp(phi1)`` in ``h``."""
    return (Rotation.from_rotvec(phi1) * Rotation.from_rotvec(phi0).inv()).as_rotvec() / h


def from_config(cfg: dict, where: str) -> Feedback:
    """The :class:`Feedback` of a checked ``[feedback]`` table; a bad combination is one ConfigError line."""
    scale = cfg["noise_scale"]
    camera = {**cfg["camera"], "marker_sigma": cfg["camera"]["marker_sigma"] * scale}
    try:
        fb = Feedback(cfg["suite"], {k: v * scale for k, v in cfg["sigma"].items()}, dict(cfg["quantum"]), camera,
                      cfg["estimator"], dict(cfg["kalman"]), cfg["delay_s"], cfg["seed"])
    except ValueError as exc:
        raise ConfigError(f"{where} [feedback]: {exc}") from None
    if fb.suite == "ideal" and fb.estimator != "none":
        raise ConfigError(f"{where} [feedback] key 'estimator': the ideal suite passes the plant's state; an "
                          "estimator needs sensors (suite = 'inertial' or 'camera')")
    return fb
