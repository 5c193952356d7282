"""What the controller sees: the loop's sensors, its state estimator and a computation delay, as one spec.

A :class:`Feedback` names its parts (:class:`Part`: a class and its options) and is turned into running
parts by the loop (:mod:`controllers.loop`) per batch of runs. Ideal feedback (the default) measures the
plant's exact state and passes it on: the paper's simulation.

The built-in suites of ``[feedback] suite`` (:func:`suite`):

* ``ideal``: the ``state`` sensor (:mod:`framework.sensing`), the ``exact`` estimator;
* ``inertial``: the ``inertial`` sensors (base velocities and accelerations in the base frame, joint angles,
  rates and accelerations, each with Gaussian noise ``sigma`` and quantization ``quantum``). No sensor
  measures the base pose: it is dead-reckoned from the (estimated) base velocities, from the known start;
* ``camera``: the ``tracker`` (markers on the base at the tracker's rate, ``marker_sigma`` per marker and
  axis, the pose by least squares) and ``encoders`` (joint angles quantized to ``encoder_step``); no rate is
  measured;
* ``spacecraft``: a flight suite at datasheet levels (:data:`SPACECRAFT`; each value overridable): a
  ``star_tracker`` (the base attitude), a ``gyro`` and an ``accelerometer`` on the base (white noise and a
  walking bias), joint ``encoders`` at a stated resolution with the drives' joint-rate estimates, and
  ``relative_navigation`` for the base position, each at its own rate and latency.

With the estimator ``none`` (the measurements as they come), ``kalman`` (a kinematic Kalman filter per
channel; inertial and camera suites), :mod:`controllers.estimators`, or ``ekf`` (an extended Kalman filter on the
controller's own model, :mod:`controllers.ekf`; any suite). Or any sensors and estimator of one's own: ``sensors = [{ type =
"module:Class", options = {...} }, ...]`` and ``estimator = { type = "module:Class", options = {...} }``
(the contracts :class:`framework.sensing.Sensor` and :class:`controllers.estimators.StateEstimator`).

The delay: the command computed at a control instant reaches the plant ``delay_s`` later (zero torque
before the first command arrives); the loop applies it, and the actuators' noise ``torque_sigma``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from framework.config import spec_dict
from framework.errors import ConfigError
from framework.registry import Registry
from framework.sensing import SENSORS, Sensor

from .estimators import ESTIMATORS, JERK, StateEstimator

# The spacecraft suite's typical values (SI units; the config reference, [feedback.spacecraft], names the source of
# each): per sensor of framework.sensing, its options
ARCSEC, DEG_PER_HOUR, MICRO_G = math.radians(1 / 3600), math.radians(1) / 3600, 9.80665e-6
SPACECRAFT = {
    "star_tracker": {"cross_sigma": 2 * ARCSEC, "roll_sigma": 10 * ARCSEC, "rate_hz": 10.0, "latency_s": 0.03},
    "gyro": {"noise_density": 0.07 * math.radians(1) / 60, "bias_sigma": 1 * DEG_PER_HOUR,
             "bias_walk": 1 * DEG_PER_HOUR / 10, "rate_hz": 100.0},
    "accelerometer": {"noise_density": 50 * MICRO_G, "bias_sigma": 300 * MICRO_G, "bias_walk": 300 * MICRO_G / 10,
                      "rate_hz": 100.0},
    "encoders": {"step": 2 * math.pi / 2**20, "rate_sigma": 2 * math.pi / 2**20 / (math.sqrt(6) * 0.01),
                 "rate_hz": 100.0},
    "relative_navigation": {"sigma": 0.01, "rate_hz": 5.0, "latency_s": 0.1},
}
NOISES = {"cross_sigma", "roll_sigma", "noise_density", "bias_sigma", "bias_walk", "rate_sigma", "sigma"}  # scaled
ESTIMATES = ("none", "kalman", "ekf")

SUITES = ("ideal", "inertial", "camera", "spacecraft")
ACTUATORS = 1_000_000  # the actuators' generator: [seed, draw, ACTUATORS] (no sensor has this index)
SENSOR_REGISTRY = Registry("sensor", SENSORS, Sensor)
ESTIMATOR_REGISTRY = Registry("state estimator", ESTIMATORS, StateEstimator)


@dataclass(frozen=True)
class Part:
    """A sensor or state estimator of the loop: its class, its options and its name (for messages)."""

    cls: type
    options: dict = field(default_factory=dict)
    name: str = ""

    def make(self, model, options: dict | None = None):
        """``cls(model, options)``: a sensor's ``model`` is the plant, a state estimator's the controller's model
        (a stacked estimator's, the list of the runs' models)."""
        return self.cls(model, dict(self.options if options is None else options))


@dataclass(frozen=True)
class Feedback:
    """The measurement side of the loop (module docstring): ``sensors``, ``estimator``, ``delay_s``, ``seed``
    (run ``d``'s sensor ``j`` draws from ``default_rng([seed, d])``, ``[seed, d, j]`` for ``j > 0``) and
    ``torque_sigma``: the actuators' noise (N m per joint, white over control steps: each command reaches the plant
    with it, drawn from ``default_rng([seed, d, ACTUATORS])``; the estimator is told the command)."""

    sensors: tuple = (Part(SENSORS["state"], {}, "state"),)
    estimator: Part = Part(ESTIMATORS["exact"], {}, "exact")
    delay_s: float = 0.0
    seed: int = 1
    suite: str = "ideal"
    torque_sigma: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError(f"delay_s must be a finite number >= 0, got {self.delay_s}")
        if not (math.isfinite(self.torque_sigma) and self.torque_sigma >= 0):
            raise ValueError(f"torque_sigma must be a finite number >= 0, got {self.torque_sigma}")

    @property
    def exact_state(self) -> bool:
        """The controller sees the plant's exact state (at the control instants)."""
        return [p.cls for p in self.sensors] == [SENSORS["state"]] and self.estimator.cls is ESTIMATORS["exact"]

    @property
    def ideal(self) -> bool:
        """The plant's exact state, undelayed, exact torques: the paper's loop."""
        return self.exact_state and self.delay_s == 0 and self.torque_sigma == 0

    def rng(self, draw: int | None, sensor: int = 0) -> np.random.Generator:
        """The noise generator of sensor ``sensor`` in the run of ``draw``."""
        key = [self.seed] if draw is None else [self.seed, draw]
        return np.random.default_rng(key if sensor == 0 else [*key, sensor])

    def actuator_rng(self, draw: int | None) -> np.random.Generator:
        """The actuators' noise generator in the run of ``draw``."""
        return self.rng(draw, ACTUATORS)

    def check(self, plant, period: float | None, t_end: float) -> None:
        """Build every part once for ``plant`` (what the loop will do), so that a bad option is refused before
        any run: ValueError naming the part."""
        if self.delay_s >= t_end:
            raise ValueError(f"delay_s = {self.delay_s:g} s is not shorter than the run (t_end = {t_end:g} s): "
                             "no command would reach the plant")
        variances = {}
        for part in self.sensors:
            sensor = _built(part, lambda: part.make(plant))
            if callable(getattr(sensor, "variances", None)):
                variances.update(sensor.variances())
        if period is not None:
            options = {**self.estimator.options, "period_s": period, "variances": variances}
            model = [plant] if getattr(self.estimator.cls, "stacked", False) else plant
            _built(self.estimator, lambda: self.estimator.make(model, options))


def _built(part: Part, make):
    try:
        return make()
    except (KeyError, TypeError, ValueError, ArithmeticError) as exc:
        raise ValueError(f"{part.name}: {type(exc).__name__ + ': ' if isinstance(exc, KeyError) else ''}{exc}") \
            from None


def spacecraft_sensors(values: dict | None = None, scale: float = 1.0) -> tuple:
    """The spacecraft suite's sensors: :data:`SPACECRAFT` with ``values`` (sensor -> option -> value) over it, every
    noise (not the encoders' step, the rates or the latencies) times ``scale``."""
    values = values or {}
    unknown = sorted(set(values) - set(SPACECRAFT))
    if unknown:
        raise ValueError(f"spacecraft: no sensor {unknown[0]!r} (sensors: {', '.join(SPACECRAFT)})")
    out = []
    for sensor, defaults in SPACECRAFT.items():
        options = {**defaults, **{k: v for k, v in values.get(sensor, {}).items() if v is not None}}
        out.append(Part(SENSORS[sensor], {k: v * scale if k in NOISES else v for k, v in options.items()}, sensor))
    return tuple(out)


def suite(name: str = "ideal", sigma: dict | None = None, quantum: dict | None = None, camera: dict | None = None,
          estimator: str = "none", jerk: dict | None = None, delay_s: float = 0.0, seed: int = 1,
          spacecraft: dict | None = None, ekf: dict | None = None, torque_sigma: float = 0.0,
          scale: float = 1.0) -> Feedback:
    """The :class:`Feedback` of a built-in suite (module docstring) with a built-in estimator (``ekf``: its options;
    ``scale``: the spacecraft suite's noise multiplier)."""
    if name not in SUITES:
        raise ValueError(f"suite {name!r} is not one of {', '.join(SUITES)}")
    if name == "ideal":
        if estimator not in ("none", "exact"):
            raise ValueError("key 'estimator': the ideal suite passes the plant's state; an estimator needs "
                             "sensors (suite = 'inertial', 'camera' or 'spacecraft')")
        return Feedback(delay_s=delay_s, seed=seed, torque_sigma=torque_sigma)
    if estimator not in ESTIMATES:
        raise ValueError(f"estimator {estimator!r} is not one of {', '.join(ESTIMATES)}")
    if name == "spacecraft" and estimator == "kalman":
        raise ValueError("key 'estimator': the kinematic Kalman filter reads the inertial or the camera suite; the "
                         "spacecraft suite needs ekf (or none)")
    if name == "inertial":
        sensors = (Part(SENSORS["inertial"], {"sigma": dict(sigma or {}), "quantum": dict(quantum or {})},
                        "inertial"),)
    elif name == "spacecraft":
        sensors = spacecraft_sensors(spacecraft, scale)
    else:
        c = dict(camera or {})
        if not c.get("rate_hz", 0) > 0:
            raise ValueError("the camera suite needs a tracker rate > 0")
        sensors = (Part(SENSORS["tracker"], {"marker_sigma": c.get("marker_sigma", 0.0),
                                             "baseline": c.get("baseline", 0.3), "rate_hz": c["rate_hz"]}, "tracker"),
                   Part(SENSORS["encoders"], {"step": c.get("encoder_step", 0.0)}, "encoders"))
    options = dict(ekf or {}) if estimator == "ekf" else {"jerk": {**JERK, **(jerk or {})}}
    return Feedback(sensors, Part(ESTIMATORS[estimator], options, estimator), delay_s, seed, name, torque_sigma)


def from_config(cfg, where: str, folder: Path | None = None) -> Feedback:
    """The :class:`Feedback` of a ``[feedback]`` spec (the checked table as a frozen dataclass,
    :func:`framework.config.spec_of`): a built-in suite with a built-in estimator, or any ``sensors`` and
    ``estimator`` (each a built-in name or ``"module:Class"`` with its ``options``); a bad combination is one
    ConfigError line."""
    scale, spec = cfg.noise_scale, cfg.estimator
    sigma = {k: v * scale for k, v in spec_dict(cfg.sigma).items()}
    camera = {**spec_dict(cfg.camera), "marker_sigma": cfg.camera.marker_sigma * scale}
    quantum, kalman, ekf = spec_dict(cfg.quantum), spec_dict(cfg.kalman), spec_dict(cfg.ekf)
    spacecraft = {sensor: spec_dict(values) for sensor, values in spec_dict(cfg.spacecraft).items()}
    builtin = spec["type"] in ("none", "kalman", "exact", "ekf") and not spec["options"]
    common = dict(delay_s=cfg.delay_s, seed=cfg.seed, spacecraft=spacecraft, ekf=ekf,
                  torque_sigma=cfg.torque_sigma * scale, scale=scale)
    try:
        if cfg.sensors is None and builtin:
            return suite(cfg.suite, sigma, quantum, camera, spec["type"], kalman, **common)
        sensors = suite(cfg.suite, sigma, quantum, camera, "none", **common).sensors if cfg.sensors is None else None
    except ValueError as exc:
        raise ConfigError(f"{where} [feedback]{'' if str(exc).startswith('key ') else ':'} {exc}") from None
    if sensors is None:
        sensors = tuple(_part(SENSOR_REGISTRY, {"type": item.type, "options": item.options},
                              f"{where} [feedback] sensors #{k + 1}", folder) for k, item in enumerate(cfg.sensors))
    estimator = _part(ESTIMATOR_REGISTRY, spec, f"{where} [feedback] estimator", folder)
    if estimator.cls in (ESTIMATORS["none"], ESTIMATORS["kalman"]):
        estimator = Part(estimator.cls, {"jerk": {**JERK, **kalman}, **estimator.options}, estimator.name)
    if estimator.cls is ESTIMATORS["ekf"]:
        estimator = Part(estimator.cls, {**ekf, **estimator.options}, estimator.name)
    try:
        return Feedback(sensors, estimator, cfg.delay_s, cfg.seed, "custom", cfg.torque_sigma * scale)
    except ValueError as exc:
        raise ConfigError(f"{where} [feedback]: {exc}") from None


def _part(registry: Registry, item: dict, where: str, folder: Path | None) -> Part:
    """A checked ``{ type, options }`` table as a :class:`Part` (its options checked against the class's
    ``OPTIONS``)."""
    cls = registry.get(item["type"], where, folder)
    return Part(cls, registry.options(cls, dict(item["options"]), where, folder), item["type"])
