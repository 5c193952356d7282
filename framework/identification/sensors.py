"""Records of a trial: what the robot's sensors (:mod:`framework.sensing`) measured, and the polynomial
preprocessing.

Two sensor suites:

* **inertial** (the paper's simulations): accelerometers and rate gyros on
  the base give ``^B p̈_B``, ``^B ṗ_B``, ``^B ω̇_B``, ``^B ω_B`` (inertial
  quantities expressed in the base frame), joint encoders and tachometers give
  θ, θ̇, θ̈. Each signal gets zero-mean Gaussian noise of its own standard
  deviation and, optionally, quantization.
* **camera** (the hardware experiment): a tracker sees two markers on the
  base (position noise per marker) at its frame rate; the base position and
  attitude come from the markers, rates from differentiating fitted curves;
  joint angles come from quantized encoders.

Preprocessing (both): each time history is fitted by a least-squares
polynomial and samples are taken from the fitted curves. Because the fit is
linear in the data, fitting and sampling is one matrix per trial
(:func:`fit_operator`), which makes a Monte Carlo over noise draws cheap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.spatial.transform import Rotation

from ..budget import check_memory
from ..errors import IdentificationError
from ..sensing import Encoders, Tracker, gaussian, inertial_signals
from ..simulate import Trajectory
from .regressors import measurement_names

# the paper's Table 3 noise (standard deviations, SI units)
TABLE3_NOISE = {"a_B": 0.031, "v_B": 0.031, "alpha_B": 0.1, "w_B": 0.1, "qdd": 0.1, "qd": 0.1, "q": 0.1}


@dataclass
class Record:
    """Time histories of the measured signals: ``t`` (N,) and ``signals[name]`` (N, k).

    Signal names are those of :data:`~framework.identification.regressors.MEASUREMENTS` (and, for a robot with
    thrusters, :data:`~framework.identification.regressors.EXTERNAL`: the commanded wrench ``F_B``, ``N_B`` and
    its impulse ``P_B``, ``L_B``).
    """

    t: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        """The signals of its measurement rows: :data:`~.regressors.MEASUREMENTS`, then the thrusters' when it
        has them (``F_B``)."""
        return measurement_names("F_B" in self.signals)

    def measurements(self) -> np.ndarray:
        """Rows in the regressors' layout ``[q, qd, qdd, v_B, w_B, a_B, alpha_B]`` (then ``F_B, N_B, P_B, L_B``)."""
        missing = [s for s in self.names if s not in self.signals]
        if missing:
            raise IdentificationError(f"the record lacks the signals {missing}")
        return np.hstack([self.signals[s] for s in self.names])

    def at(self, index) -> "Record":
        """The record at the instants ``index`` (an index array, slice or mask)."""
        return Record(self.t[index], {k: v[index] for k, v in self.signals.items()})


def exact_record(traj: Trajectory) -> Record:
    """The noise-free inertial-suite signals at the trajectory's output times (:mod:`framework.sensing`); with
    thrusters also the commanded wrench ``F_B``, ``N_B`` (the trajectory's inputs after the joint torques) and its
    impulse ``P_B``, ``L_B``: the momentum it gave the robot from rest, in the base frame, the angular part about
    the base origin (the integral of the commanded wrench, exact here: a test checks the two agree)."""
    robot = traj.robot
    signals = inertial_signals(robot.layout, traj.x, traj.xdot)
    if robot.thrusters is not None:
        n, view = robot.n, robot.view(traj.x)
        h = robot.columns("momentum", max(1, min(len(traj.t), 1024)))(traj.x)[0]
        to_base = Rotation.from_quat(view.quat_B).inv()
        P, L = h[:, :3], h[:, 3:] - np.cross(view.r_B, h[:, :3])  # L about the base origin
        signals.update(F_B=traj.tau[:, n : n + 3].copy(), N_B=traj.tau[:, n + 3 :].copy(), P_B=to_base.apply(P),
                       L_B=to_base.apply(L))
    return Record(traj.t.copy(), signals)


def add_noise(record: Record, sigma: dict[str, float], rng: np.random.Generator,
              quantum: dict[str, float] | None = None) -> Record:
    """A copy with zero-mean Gaussian noise (standard deviation per signal) and quantization: the inertial
    suite's noise (:func:`framework.sensing.gaussian`; signals drawn in a fixed order, so a seed gives the same
    noise whatever the dict order). The impulse ``P_B``, ``L_B`` is the integral of the commanded wrench, so it
    gets the integral of the wrench's noise (trapezoid rule over the record's instants), not noise of its own."""
    noisy = gaussian({k: v for k, v in record.signals.items() if k not in ("P_B", "L_B")}, sigma, rng, quantum)
    for impulse, wrench in (("P_B", "F_B"), ("L_B", "N_B")):
        if impulse in record.signals:
            error = noisy[wrench] - record.signals[wrench]
            noisy[impulse] = record.signals[impulse] + cumulative_trapezoid(error, record.t, axis=0, initial=0.0)
    return Record(record.t.copy(), noisy)


FIT_CONDITION = 1e6  # a polynomial fit whose basis at the samples is worse conditioned than this is refused


def _fit_basis(t, degree: int, t_samples, derivative: int):
    """The SVD ``(U, s, Vt)`` of the Legendre basis at ``t`` (time scaled to [-1, 1]) and the basis (or its
    ``derivative``-th time derivative) at ``t_samples``, checked: enough samples, a well-conditioned basis."""
    t = np.asarray(t, dtype=float)
    if degree < 0:
        raise IdentificationError(f"a polynomial fit needs a degree of at least 0, got {degree}")
    if len(t) <= degree:
        raise IdentificationError(f"a degree-{degree} fit needs more than {degree} samples, the trial has {len(t)}")
    lo, hi = t[0], t[-1]
    if hi <= lo:
        raise IdentificationError("a trial of zero length cannot be fitted")
    check_memory(8.0 * len(t) * (degree + 1) * 3, f"a degree-{degree} fit of {len(t)} samples", "fit")
    scale = 2.0 / (hi - lo)
    V = np.polynomial.legendre.legvander(scale * (t - lo) - 1.0, degree)
    gram = np.linalg.eigvalsh(V.T @ V)  # the condition first, cheaply (a high degree's SVD takes seconds)
    if not gram[0] * FIT_CONDITION**2 > gram[-1]:
        condition = np.sqrt(gram[-1] / gram[0]) if gram[0] > 0 else np.inf
        raise IdentificationError(f"a degree-{degree} fit of {len(t)} samples is ill-conditioned (condition "
                                  f"{condition:.2g} > {FIT_CONDITION:g}): the polynomial follows the noise "
                                  "between its samples; lower the degree")
    basis = np.eye(degree + 1)
    Vs = np.column_stack([
        np.polynomial.legendre.legval(scale * (np.asarray(t_samples) - lo) - 1.0,
                                      np.polynomial.legendre.legder(basis[k], derivative) * scale**derivative
                                      if derivative else basis[k])
        for k in range(degree + 1)
    ])
    U, sv, Vt = np.linalg.svd(V, full_matrices=False)  # np.linalg.pinv's own factorisation
    return U, sv, Vt, Vs


def fit_operator(t: np.ndarray, degree: int, t_samples: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Matrix W such that ``W @ y`` is the degree-``degree`` least-squares polynomial fit of the
    samples ``y(t)`` (or its ``derivative``-th time derivative) evaluated at ``t_samples``.

    The polynomial is in the time scaled to [-1, 1] (Legendre basis) to keep the
    fit well conditioned; a fit with too few samples, or one whose basis is ill-conditioned at them
    (condition above :data:`FIT_CONDITION`: a degree too high for the samples), is refused. W has a row
    per sample instant and a column per record instant: for many instants apply the fit with
    :func:`fit_values` instead.
    """
    U, sv, Vt, Vs = _fit_basis(t, degree, t_samples, derivative)
    return Vs @ (Vt.T @ ((1.0 / sv)[:, None] * U.T))  # Vs @ pinv(V), as np.linalg.pinv forms it


def fit_values(t: np.ndarray, degree: int, y: np.ndarray, t_samples: np.ndarray, derivative: int = 0) -> np.ndarray:
    """``fit_operator(t, degree, t_samples, derivative) @ y`` without forming the operator (its memory and
    time are linear in the instants, not quadratic); the same to round-off."""
    return _apply(_fit_basis(t, degree, t_samples, derivative), y)


def _apply(fit, y) -> np.ndarray:
    U, sv, Vt, Vs = fit
    return Vs @ (Vt.T @ ((U.T @ np.asarray(y, dtype=float)) / sv.reshape(-1, *([1] * (np.ndim(y) - 1)))))


def fit_noise_gain(t: np.ndarray, degree: int, t_samples: np.ndarray, derivative: int = 0) -> float:
    """The RMS over ``t_samples`` of the norm of each row of :func:`fit_operator` (how white noise of unit
    variance on the samples passes into a fitted value), without forming the operator."""
    U, sv, Vt, Vs = _fit_basis(t, degree, t_samples, derivative)
    rows = Vs @ (Vt.T / sv)  # a row of the operator is this row times U.T, whose rows are orthonormal
    return float(np.sqrt(np.mean(np.sum(rows * rows, axis=1))))


def fit_record(record: Record, degree: int, t_samples: np.ndarray) -> Record:
    """Fit every signal by a polynomial and sample the fitted curves at ``t_samples``."""
    fit = _fit_basis(record.t, degree, t_samples, 0)
    return Record(np.asarray(t_samples, dtype=float), {k: _apply(fit, v) for k, v in record.signals.items()})


def interior_samples(t0: float, t1: float, count: int) -> np.ndarray:
    """``count`` evenly spaced interior instants of [t0, t1] (the ends excluded)."""
    return t0 + (t1 - t0) * np.arange(1, count + 1) / (count + 1)


@dataclass(frozen=True)
class Sampling:
    """The paper's preprocessing: ``samples_per_trial`` evenly spaced interior instants of each record,
    taken from its polynomial fit of degree ``degree`` (``fit``) or from the record itself (its next
    instant at or after each); ``samples_per_trial = None``: every instant of the record, as it is."""

    fit: bool = True
    degree: int = 7
    samples_per_trial: int | None = 5


class Sampler:
    """:class:`Sampling` of records with given times, its operators made once (they depend on the times
    alone): the measurement rows of each record, in the regressors' layout."""

    def __init__(self, times, sampling: Sampling):
        """``times``: one array of record instants per trial (a list of arrays, e.g. ``[r.t for r in records]``)."""
        self.sampling = sampling
        self.plans = [self._plan(_instants(t, k)) for k, t in enumerate(_per_trial(times))]

    def _plan(self, t: np.ndarray):
        s = self.sampling
        if s.samples_per_trial is None:
            return len(t), None
        t_samples = interior_samples(t[0], t[-1], s.samples_per_trial)
        if s.fit:
            return len(t), fit_operator(t, s.degree, t_samples)
        return len(t), np.searchsorted(t, t_samples)

    def subset(self, indices) -> "Sampler":
        out = Sampler.__new__(Sampler)
        out.sampling, out.plans = self.sampling, [self.plans[k] for k in indices]
        return out

    def rows(self, records) -> np.ndarray:
        """The stacked measurement rows of ``records`` (one per trial, with the times this was made for)."""
        records = list(records)
        if len(records) != len(self.plans):
            raise IdentificationError(f"{len(records)} records for a sampler of {len(self.plans)} trials")
        return np.vstack([self._rows(plan, rec) for plan, rec in zip(self.plans, records)])

    def noise(self, noise, widths: dict, rng: np.random.Generator) -> np.ndarray:
        """A draw of what the noise model ``noise`` (a :class:`~.data.NoiseModel`; quantization as its
        variance) adds to :meth:`rows`: each trial's sampled noise, Gaussian with the covariance the
        preprocessing gives white noise (``σ² W Wᵀ`` for the fit ``W``); ``widths``: each signal's columns, in the
        order of a measurement row."""
        sigma = np.concatenate([np.full(width, np.sqrt(noise.variance(name))) for name, width in widths.items()])
        out = []
        for k, (size, operator) in enumerate(self.plans):
            if operator is None or not self.sampling.fit:
                count = size if operator is None else len(operator)
                out.append(rng.standard_normal((count, len(sigma))) * sigma)
                continue
            if not hasattr(self, "_factors"):
                self._factors = {}
            if k not in self._factors:
                self._factors[k] = np.linalg.cholesky(operator @ operator.T)
            out.append((self._factors[k] @ rng.standard_normal((len(operator), len(sigma)))) * sigma)
        return np.vstack(out)

    def _rows(self, plan, record: Record) -> np.ndarray:
        size, operator = plan
        if len(record.t) != size:
            raise IdentificationError(f"a record of {len(record.t)} instants for a sampler made for {size}")
        if operator is None:
            return record.measurements()
        if self.sampling.fit:
            return np.hstack([operator @ record.signals[name] for name in record.names])
        return record.at(operator).measurements()


def _per_trial(times) -> list:
    """``times`` as a list of per-trial arrays; one flat array of numbers is refused with what to pass instead."""
    if isinstance(times, np.ndarray) and times.ndim == 1 or \
            isinstance(times, (list, tuple)) and times and all(np.ndim(t) == 0 for t in times):
        raise IdentificationError(f"Sampler takes one array of times per trial (a list of arrays), got one array of "
                                  f"{len(times)} numbers: pass [t] for a single trial")
    return list(times)


def _instants(t, k: int) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise IdentificationError(f"Sampler: trial {k}'s times must be a 1-D array of at least two instants, got shape "
                                  f"{t.shape}")
    return t


# --- camera suite (hardware experiment) ------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """The hardware experiment's camera suite: planar base tracking from two markers on the base x axis,
    ``baseline`` apart (the planar case of :class:`framework.sensing.Tracker`), each marker's position with
    Gaussian noise ``marker_sigma`` per axis in the plane, and joint encoders quantized to ``encoder_step``
    (:class:`framework.sensing.Encoders`)."""

    rate_hz: float = 60.0
    marker_sigma: float = 1.6e-3
    baseline: float = 0.30
    encoder_step: float = 1.57e-4

    def observe(self, traj: Trajectory, rng: np.random.Generator | None) -> dict[str, np.ndarray]:
        """Raw tracker and encoder data at the trajectory's output times: base xy, yaw, joint angles
        (``rng`` None: exact)."""
        tracker = Tracker(traj.robot, {"marker_sigma": self.marker_sigma, "baseline": self.baseline, "planar": True})
        encoders = Encoders(traj.robot, {"step": self.encoder_step})
        return {**tracker.measure(traj.t, traj.x, traj.xdot, rng), **encoders.measure(traj.t, traj.x, traj.xdot, rng)}

    def record(self, raw: dict[str, np.ndarray], t_samples: np.ndarray, operators) -> Record:
        """Fitted curves and their derivatives at ``t_samples`` as inertial-suite signals in the base frame.

        ``operators``: the fit operators ``(W0, W1, W2)`` of the record's times for the value and the
        first and second derivatives at ``t_samples`` (:func:`fit_operator`).
        """
        W0, W1, W2 = operators
        yaw, dyaw, ddyaw = W0 @ raw["yaw"], W1 @ raw["yaw"], W2 @ raw["yaw"]
        c, s = np.cos(yaw), np.sin(yaw)

        def to_base(u):  # an inertial in-plane vector expressed in the base frame (rotation by -yaw)
            return np.column_stack([c * u[:, 0] + s * u[:, 1], -s * u[:, 0] + c * u[:, 1], np.zeros(len(u))])

        z = np.zeros(len(t_samples))
        return Record(np.asarray(t_samples, dtype=float), {
            "q": W0 @ raw["q"], "qd": W1 @ raw["q"], "qdd": W2 @ raw["q"],
            "v_B": to_base(W1 @ raw["xy"]), "w_B": np.column_stack([z, z, dyaw]),
            "a_B": to_base(W2 @ raw["xy"]), "alpha_B": np.column_stack([z, z, ddyaw]),
        })
