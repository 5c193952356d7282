"""Sensors: what a free-floating robot measures of its own motion, with noise. One module for both uses:

* the **identification**'s records: a sensor applied to a simulated trajectory (every record instant at once;
  :func:`framework.identification.sensors.exact_record` and ``add_noise`` are the inertial suite's two steps);
* the **closed loop**'s measurements (:mod:`controllers.loop`): a sensor applied at each control instant to
  the plant's state, for the runs stepping side by side.

The contract (:class:`Sensor`, with numbered rules as SciPy's ``OdeSolver``) is what a user's own sensor
obeys, named in a config as ``{ type = "module:Class", options = { ... } }``. Built-in sensors
(:data:`SENSORS`):

* ``state``: the plant's exact state (``x``), the ideal feedback of the paper's loop;
* ``inertial``: accelerometers and rate gyros on the base (``a_B``, ``v_B``, ``alpha_B``, ``w_B``: inertial
  quantities expressed in the base frame) and joint encoders and tachometers (``q``, ``qd``, ``qdd``), each
  with zero-mean Gaussian noise of its own standard deviation (``sigma``) and quantization (``quantum``);
* ``tracker``: a camera tracking markers on the base: each marker's position in Σ_I with Gaussian noise
  ``marker_sigma`` per axis, at the tracker's frame rate. ``planar = true``: two markers ``baseline`` apart on
  the base x axis, seen in the Σ_I x-y plane (the paper's hardware experiment): ``xy`` and ``yaw``.
  Otherwise the pose from the markers by least squares (Kabsch): ``r_B``, ``quat_B``. The planar tracker is
  the 3-D one's two-marker case projected on the plane;
* ``encoders``: joint angles quantized to ``step`` (``q``), and with ``rate_sigma`` the joint rates (``qd``) with
  Gaussian noise (the drive's rate estimate);
* the spacecraft's own (``suite = "spacecraft"`` of :mod:`controllers.feedback`): ``star_tracker`` (the base
  attitude ``quat_B`` turned by a small rotation of noise in the base frame, ``cross_sigma`` across the boresight
  and ``roll_sigma`` about it), ``gyro`` (``w_B``) and ``accelerometer`` (``a_B``) in the base frame, each with
  white noise of its random-walk density and a bias that starts at ``bias_sigma`` and walks (``bias_walk``: the
  bias instability over a run, a random walk), and ``relative_navigation`` (the base position ``r_B`` with noise
  ``sigma`` per axis). These carry state (their biases), one per run.

Noise is drawn per signal in the fixed order of :data:`SIGNAL_ORDER`, for all rows of a call at once
(``rng.standard_normal((rows, width))``), so that a seed gives the same noise whatever the dict order. In
the loop, a stacked call (one row per run, each run its own generator) draws each run's noise in blocks of
:data:`BLOCK` instants: the numbers a record of ``BLOCK`` instants would get.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.spatial.transform import Rotation

from .layout import StateLayout

SIGNAL_ORDER = ("q", "qd", "qdd", "v_B", "w_B", "a_B", "alpha_B")  # the regressors' measurement layout
BLOCK = 1000  # instants of a loop run's noise drawn at once


@runtime_checkable
class Sensor(Protocol):
    """What a sensor of the loop (and of the identification's records) is.

    1. It is constructed as ``Class(model, options)``: ``model`` the robot it is mounted on (the plant, a
       :class:`~framework.model.Robot`: a sensor measures the truth; ``model.layout`` says where each part of
       the state sits, ``model.n`` the joint count), ``options`` the dict of its config table (checked against ``OPTIONS``, a dict of
       :class:`framework.config.Key`, if the class declares one).
    2. ``measure(t, x, xdot, rng) -> dict[str, ndarray]`` gives its named signals for the state ``x`` (nx,)
       and its rate ``xdot`` at time ``t``: each a 1-D array (its width). All randomness comes from ``rng``
       (a :class:`numpy.random.Generator` of the run), so a seed reproduces the run; ``rng = None`` asks for
       the exact signals (no noise, no quantization). It must not modify ``x`` or ``xdot`` (the loop passes
       read-only arrays).
    3. ``variances() -> dict[str, float]`` (optional): the variance of each signal's white error (noise and
       quantization), for a state estimator to weigh it; a signal's value may instead be one variance per
       component (the star tracker's ``quat_B``: per base-frame axis of its rotation-vector error).
    4. ``rate_hz`` (optional attribute, default every control step) and ``latency_s`` (default 0): it
       measures only at its own instants (the first control instant at or after each multiple of
       ``1 / rate_hz``), and a reading reaches the estimator ``latency_s`` later (at the first control instant
       at or after that time).
    5. ``stacked = True`` (optional class attribute): ``measure`` also takes the states of K runs stepping side
       by side, ``x`` (K, nx) and ``xdot`` (K, nx), with a list of their K generators, and returns (K, width)
       arrays (the built-ins do; the loop calls any other sensor once per run).
    6. ``biases() -> dict[str, tuple[float, float]]`` (optional): the signals that carry a slowly varying bias
       besides their white error, each ``(sigma, walk)``: the bias's standard deviation at the start and the
       density of its random walk (unit/s/sqrt(s) for a rate's bias), for a state estimator to estimate it.
    """

    def measure(self, t: float, x: np.ndarray, xdot: np.ndarray, rng) -> dict[str, np.ndarray]:
        ...


def quantize(values, step: float) -> np.ndarray:
    """``values`` rounded to multiples of ``step`` (a copy as they are for ``step`` 0: no quantization)."""
    return np.round(values / step) * step if step > 0 else np.array(values, dtype=float)


def inertial_signals(layout: StateLayout, x: np.ndarray, xdot: np.ndarray) -> dict[str, np.ndarray]:
    """The exact inertial-suite signals of states ``x`` (N, nx) with rates ``xdot``: joint angles, rates and
    accelerations, and the base velocities and accelerations in Σ_I re-expressed in the base frame."""
    s, d = layout.view(np.array(x, dtype=float)), layout.view(np.array(xdot, dtype=float))  # (SciPy needs writeable)
    to_base = Rotation.from_quat(s.quat_B).inv()
    return {"q": s.q, "qd": s.qd, "qdd": d.qd, "v_B": to_base.apply(s.v_B), "w_B": to_base.apply(s.w_B),
            "a_B": to_base.apply(d.v_B), "alpha_B": to_base.apply(d.w_B)}


def gaussian(signals: dict[str, np.ndarray], sigma: dict[str, float], rng: np.random.Generator,
             quantum: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """``signals`` with zero-mean Gaussian noise (standard deviation per signal) and quantization: per signal
    in the order of :data:`SIGNAL_ORDER` (then any others in their order), all rows at once."""
    order = [k for k in SIGNAL_ORDER if k in signals] + [k for k in signals if k not in SIGNAL_ORDER]
    out = {}
    for name in order:
        values, s, step = signals[name], sigma.get(name, 0.0), (quantum or {}).get(name, 0.0)
        if s > 0:  # values + s z (rng.normal(0, s)'s numbers), in place in the fresh draw z
            noisy = rng.standard_normal(values.shape)
            noisy *= s
            noisy += values
        else:
            noisy = values + 0.0
        out[name] = quantize(noisy, step) if step > 0 else noisy
    return out


class _Streams:
    """Per run of a stacked call, its noise drawn :data:`BLOCK` instants at a time (the first call fixes the
    runs: one generator each, in the same order at every call): ``next(rngs)`` the next instant's noise of
    every run, per signal (K, width)."""

    def __init__(self, draw):
        self.draw, self.blocks, self.used = draw, None, BLOCK

    def next(self, rngs: list) -> dict[str, np.ndarray]:
        if self.used >= BLOCK:
            drawn = [self.draw(rng) for rng in rngs]
            self.blocks = {name: np.stack([d[name] for d in drawn], axis=1) for name in drawn[0]}  # (BLOCK, K, w)
            self.used = 0
        k, self.used = self.used, self.used + 1
        return {name: v[k] for name, v in self.blocks.items()}


class ExactState:
    """The plant's exact state as the one signal ``x``: the ideal feedback (the paper's loop)."""

    stacked = True

    def __init__(self, model, options: dict | None = None):
        self.layout = model.layout

    def measure(self, t, x, xdot, rng) -> dict[str, np.ndarray]:
        return {"x": np.array(x, dtype=float)}

    def variances(self) -> dict[str, float]:
        return {"x": 0.0}


class Inertial:
    """The inertial suite (module docstring): ``sigma`` and ``quantum`` per signal of :data:`SIGNAL_ORDER`."""

    stacked = True

    def __init__(self, model, options: dict | None = None):
        options = options or {}
        self.layout = layout = model.layout
        self.sigma = {k: float(v) for k, v in options.get("sigma", {}).items()}
        self.quantum = {k: float(v) for k, v in options.get("quantum", {}).items()}
        self.rate_hz, self.latency_s = options.get("rate_hz"), options.get("latency_s", 0.0)
        widths = {"q": layout.n, "qd": layout.n, "qdd": layout.n}
        self._streams = _Streams(lambda rng: self._noise(rng, widths))

    def _noise(self, rng: np.random.Generator, widths: dict) -> dict[str, np.ndarray]:
        zeros = {k: np.zeros((BLOCK, widths.get(k, 3))) for k in SIGNAL_ORDER}
        return gaussian(zeros, self.sigma, rng)  # (the quantization applies to the signal, below)

    def exact(self, x: np.ndarray, xdot: np.ndarray) -> dict[str, np.ndarray]:
        """The signals without noise, of states ``x`` (N, nx) or one state."""
        single = np.ndim(x) == 1
        out = inertial_signals(self.layout, np.atleast_2d(x), np.atleast_2d(xdot))
        return {k: v[0] for k, v in out.items()} if single else out

    def corrupt(self, signals: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Exact signals (rows) with this suite's noise and quantization, all rows drawn at once."""
        return gaussian(signals, self.sigma, rng, self.quantum)

    def measure(self, t, x, xdot, rng) -> dict[str, np.ndarray]:
        exact = self.exact(x, xdot)
        if rng is None:
            return exact
        if not isinstance(rng, list):  # one run, or a record of rows: the rows' noise drawn now
            return self.corrupt(exact, rng)
        noise = self._streams.next(rng)  # runs side by side: each run's next instant of its block
        return {k: quantize(v + noise[k], self.quantum.get(k, 0.0)) for k, v in exact.items()}

    def variances(self) -> dict[str, float]:
        """Noise variance plus the quantization's uniform variance ``step^2 / 12``, per signal."""
        return {k: self.sigma.get(k, 0.0) ** 2 + self.quantum.get(k, 0.0) ** 2 / 12.0 for k in SIGNAL_ORDER}


def _kabsch(body: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (N, 3, 3) and origins (N, 3) that best map marker positions ``body`` (M, 3) in the base frame
    onto those ``seen`` (N, M, 3) in Σ_I (least squares)."""
    b0, s0 = body.mean(axis=0), seen.mean(axis=1)
    H = np.einsum("mi,nmj->nij", body - b0, seen - s0[:, None, :])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("nij,njk->nik", Vt.transpose(0, 2, 1), U.transpose(0, 2, 1))))
    D = np.zeros((len(H), 3, 3))
    D[:, 0, 0], D[:, 1, 1], D[:, 2, 2] = 1.0, 1.0, d
    R = Vt.transpose(0, 2, 1) @ D @ U.transpose(0, 2, 1)
    return R, s0 - np.einsum("nij,j->ni", R, b0)


class Tracker:
    """A camera tracking markers on the base (module docstring). Options: ``marker_sigma`` (m, per axis),
    ``baseline`` (m), ``planar`` (bool), ``markers`` (positions (M, 3) in the base frame; default: the planar
    pair ``(+-baseline/2, 0, 0)``, or for 3-D tracking those and ``(0, +-baseline/2, 0)``), ``rate_hz``."""

    stacked = True

    def __init__(self, model, options: dict | None = None):
        options = options or {}
        self.layout = model.layout
        self.sigma = float(options.get("marker_sigma", 0.0))
        self.planar = bool(options.get("planar", False))
        half = 0.5 * float(options.get("baseline", 0.3))
        default = [[half, 0, 0], [-half, 0, 0]] + ([] if self.planar else [[0, half, 0], [0, -half, 0]])
        self.markers = np.array(options.get("markers") or default, dtype=float)
        if not self.planar and np.linalg.matrix_rank(self.markers - self.markers.mean(axis=0)) < 2:
            raise ValueError("3-D tracking needs at least three markers that are not on one line")
        self.rate_hz, self.latency_s = options.get("rate_hz"), options.get("latency_s", 0.0)

    def _seen(self, x: np.ndarray, rngs) -> np.ndarray:
        """Marker positions in Σ_I with noise, (N, M, 3) (planar: their x-y, (N, M, 2))."""
        s = self.layout.view(np.array(x, dtype=float))  # (SciPy needs writeable arrays)
        R = Rotation.from_quat(s.quat_B)
        axes = 2 if self.planar else 3
        seen = []
        for k, b in enumerate(self.markers):
            m = (s.r_B + R.apply(b))[:, :axes]
            if rngs is not None and self.sigma > 0:
                m = m + (rngs.normal(0.0, self.sigma, m.shape) if not isinstance(rngs, list) else
                         np.array([rng.normal(0.0, self.sigma, axes) for rng in rngs]))
            seen.append(m)
        return np.stack(seen, axis=1)

    def measure(self, t, x, xdot, rng) -> dict[str, np.ndarray]:
        single = np.ndim(x) == 1
        seen = self._seen(np.atleast_2d(x), rng)
        if self.planar:  # the paper's tracker: two markers on the base x axis
            d = seen[:, 0] - seen[:, 1]
            out = {"xy": 0.5 * (seen[:, 0] + seen[:, 1]), "yaw": np.unwrap(np.arctan2(d[:, 1], d[:, 0]))}
        else:
            R, r = _kabsch(self.markers, seen)
            out = {"r_B": r, "quat_B": Rotation.from_matrix(R).as_quat()}
        return {k: v[0] for k, v in out.items()} if single else out

    def variances(self) -> dict[str, float]:
        """Per axis: the position's ``sigma^2 / M``; the attitude's (rotation vector) ``sigma^2 / sum |b - b0|^2``
        times 2 (the least-squares spread of ``M`` markers about their centre, per axis)."""
        spread = float(np.sum((self.markers - self.markers.mean(axis=0)) ** 2))
        return {"r_B": self.sigma**2 / len(self.markers), "xy": self.sigma**2 / len(self.markers),
                "quat_B": 2.0 * self.sigma**2 / spread, "yaw": 2.0 * self.sigma**2 / spread}


class Encoders:
    """Joint angles quantized to ``step`` (rad), with optional Gaussian noise ``sigma`` (rad); with ``rate_sigma``
    (rad/s) also the joint rates ``qd`` with Gaussian noise of that standard deviation (the drive's estimate)."""

    stacked = True

    def __init__(self, model, options: dict | None = None):
        options = options or {}
        self.layout = model.layout
        self.step, self.sigma = float(options.get("step", 0.0)), float(options.get("sigma", 0.0))
        self.rate_sigma = options.get("rate_sigma")
        self.rate_hz, self.latency_s = options.get("rate_hz"), options.get("latency_s", 0.0)

    def measure(self, t, x, xdot, rng) -> dict[str, np.ndarray]:
        s = self.layout.view(np.asarray(x, dtype=float))
        q, out = s.q, {}
        if self.rate_sigma is not None:
            out["qd"] = s.qd + (0.0 if rng is None else _normal(rng, s.qd.shape, self.rate_sigma))
        if rng is None:
            return {"q": q.copy(), **out}
        if self.sigma > 0:
            q = q + _normal(rng, q.shape, self.sigma)
        return {"q": quantize(q, self.step), **out}

    def variances(self) -> dict[str, float]:
        out = {"q": self.sigma**2 + self.step**2 / 12.0}
        if self.rate_sigma is not None:
            out["qd"] = float(self.rate_sigma) ** 2
        return out


def _normal(rng, shape, sigma):
    """Gaussian noise of ``sigma`` for rows of one generator, or one row per run of a list of generators."""
    if not isinstance(rng, list):
        return rng.normal(0.0, sigma, shape)
    return np.array([r.normal(0.0, sigma, shape[-1]) for r in rng])


def _schedule(options: dict, rate: float | None = None) -> tuple[float | None, float]:
    return options.get("rate_hz", rate), float(options.get("latency_s", 0.0))


class StarTracker:
    """The base attitude from a star tracker (module docstring). Options: ``cross_sigma`` and ``roll_sigma``
    (rad, 1 sigma: across and about the boresight), ``boresight`` (the base axis it looks along: 0, 1, 2 for x, y,
    z; default z), ``rate_hz``, ``latency_s``. The measured attitude is ``R exp([n x])``, ``n`` Gaussian in the
    base frame."""

    stacked = True

    def __init__(self, model, options: dict | None = None):
        options = options or {}
        self.layout = model.layout
        sigma = np.full(3, float(options.get("cross_sigma", 0.0)))
        sigma[int(options.get("boresight", 2))] = float(options.get("roll_sigma", 0.0))
        self.sigma = sigma
        self.rate_hz, self.latency_s = _schedule(options)

    def measure(self, t, x, xdot, rng) -> dict[str, np.ndarray]:
        quat = self.layout.view(np.asarray(x, dtype=float)).quat_B
        single = quat.ndim == 1
        quat = np.atleast_2d(quat)
        if rng is not None:
            noise = self.sigma * (np.array([r.standard_normal(3) for r in rng]) if isinstance(rng, list) else
                                  rng.standard_normal(quat.shape[:1] + (3,)))
            quat = (Rotation.from_quat(quat) * Rotation.from_rotvec(noise)).as_quat()
        quat = np.array(quat, dtype=float)
        return {"quat_B": quat[0] if single else quat}

    def variances(self) -> dict[str, np.ndarray]:
        return {"quat_B": self.sigma**2}


class BiasedRate:
    """A rate sensor in the base frame with white noise and a walking bias (module docstring): ``signal`` the
    gyro's ``w_B`` or the accelerometer's ``a_B``. Options: ``noise_density`` (the white noise's density: the
    angular or velocity random walk, unit/sqrt(Hz)), ``bias_sigma`` (the bias's standard deviation at the start),
    ``bias_walk`` (its random-walk density, unit/sqrt(s)), ``rate_hz`` (the sample rate, default 100 Hz: a
    sample's white noise is ``noise_density * sqrt(rate_hz)``, the mean over a sample interval), ``latency_s``.
    Each run's bias is drawn at its first measurement and walks between measurements (over the time elapsed)."""

    stacked = True
    signal = ""

    def __init__(self, model, options: dict | None = None):
        options = options or {}
        self.layout = model.layout
        self.density = float(options.get("noise_density", 0.0))
        self.bias_sigma, self.bias_walk = float(options.get("bias_sigma", 0.0)), float(options.get("bias_walk", 0.0))
        self.rate_hz, self.latency_s = _schedule(options, 100.0)
        self.bias, self.last = None, None
        self._streams = _Streams(lambda rng: {"walk": rng.standard_normal((BLOCK, 3)),
                                              "white": rng.standard_normal((BLOCK, 3))})

    def exact(self, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        s, d = self.layout.view(np.atleast_2d(x)), self.layout.view(np.atleast_2d(xdot))
        u = s.w_B if self.signal == "w_B" else d.v_B
        return rotate(quat_matrix(s.quat_B).transpose(0, 2, 1), np.asarray(u, dtype=float))

    def measure(self, t, x, xdot, rng) -> dict[str, np.ndarray]:
        single = np.ndim(x) == 1
        value = self.exact(x, xdot)
        if rng is not None:
            rngs = rng if isinstance(rng, list) else [rng]
            if self.bias is None:  # each run's bias at the start, then its noise in blocks of instants
                self.bias = np.array([self.bias_sigma * r.standard_normal(3) for r in rngs])
                noise = self._streams.next(rngs)
            else:
                noise = self._streams.next(rngs)
                self.bias = self.bias + math.sqrt(max(t - self.last, 0.0)) * self.bias_walk * noise["walk"]
            self.last = t
            value = value + self.bias + self.density * math.sqrt(self.rate_hz) * noise["white"]
        return {self.signal: value[0] if single else value}

    def variances(self) -> dict[str, float]:
        return {self.signal: self.density**2 * self.rate_hz}

    def biases(self) -> dict[str, tuple[float, float]]:
        return {self.signal: (self.bias_sigma, self.bias_walk)}


class Gyro(BiasedRate):
    """Rate gyros on the base: ``w_B`` in the base frame (:class:`BiasedRate`; ``noise_density`` is the angular
    random walk, rad/sqrt(s))."""

    signal = "w_B"


class Accelerometer(BiasedRate):
    """Accelerometers at the base origin: ``a_B``, its inertial acceleration in the base frame (free fall: no
    gravity; :class:`BiasedRate`; ``noise_density`` is the velocity random walk, (m/s)/sqrt(s))."""

    signal = "a_B"


class RelativeNavigation:
    """The base position ``r_B`` in Σ_I from relative navigation to a target at rest in Σ_I (a lidar or camera
    solution): Gaussian noise ``sigma`` (m) per axis; with ``velocity_sigma`` (m/s) also the base velocity, in the
    base frame (``v_B``: the solution's range rates); ``rate_hz``, ``latency_s``."""

    stacked = True

    def __init__(self, model, options: dict | None = None):
        options = options or {}
        self.layout, self.sigma = model.layout, float(options.get("sigma", 0.0))
        self.velocity_sigma = options.get("velocity_sigma")
        self.rate_hz, self.latency_s = _schedule(options)

    def measure(self, t, x, xdot, rng) -> dict[str, np.ndarray]:
        s = self.layout.view(np.atleast_2d(np.asarray(x, dtype=float)))
        out = {"r_B": np.array(s.r_B, dtype=float)}
        if self.velocity_sigma is not None:
            out["v_B"] = rotate(quat_matrix(s.quat_B).transpose(0, 2, 1), np.array(s.v_B, dtype=float))
        if rng is not None:
            out["r_B"] = out["r_B"] + _normal(rng, out["r_B"].shape, self.sigma)
            if "v_B" in out:
                out["v_B"] = out["v_B"] + _normal(rng, out["v_B"].shape, self.velocity_sigma)
        return {k: v[0] for k, v in out.items()} if np.ndim(x) == 1 else out

    def variances(self) -> dict[str, float]:
        out = {"r_B": self.sigma**2}
        if self.velocity_sigma is not None:
            out["v_B"] = float(self.velocity_sigma) ** 2
        return out


SENSORS = {"state": ExactState, "inertial": Inertial, "tracker": Tracker, "encoders": Encoders,
           "star_tracker": StarTracker, "gyro": Gyro, "accelerometer": Accelerometer,
           "relative_navigation": RelativeNavigation}


def is_stacked(sensor) -> bool:
    """Whether a sensor (or state estimator) takes the runs side by side in one call (rule 5 of :class:`Sensor`)."""
    return bool(getattr(type(sensor), "stacked", False))


def schedule(sensor) -> tuple[float | None, float]:
    """A sensor's frame rate (None: every control step) and latency (s) (rule 4 of :class:`Sensor`)."""
    rate, latency = getattr(sensor, "rate_hz", None), getattr(sensor, "latency_s", 0.0) or 0.0
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"a sensor's rate_hz must be a positive number of Hz, got {rate}")
    if not (math.isfinite(latency) and latency >= 0):
        raise ValueError(f"a sensor's latency_s must be >= 0, got {latency}")
    return rate, float(latency)


# --- rotations of rows (the estimators' and the online identification's arithmetic) -------------------------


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
