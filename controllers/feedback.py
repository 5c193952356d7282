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
  measured.

With the estimator ``none`` (the measurements as they come) or ``kalman`` (a kinematic Kalman filter per
channel), :mod:`controllers.estimators`. Or any sensors and estimator of one's own: ``sensors = [{ type =
"module:Class", options = {...} }, ...]`` and ``estimator = { type = "module:Class", options = {...} }``
(the contracts :class:`framework.sensing.Sensor` and :class:`controllers.estimators.StateEstimator`).

The delay: the command computed at a control instant reaches the plant ``delay_s`` later (zero torque
before the first command arrives); the loop applies it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from framework.errors import ConfigError
from framework.registry import Registry
from framework.sensing import SENSORS, Sensor

from .estimators import ESTIMATORS, JERK, StateEstimator

SUITES = ("ideal", "inertial", "camera")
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
    """The measurement side of the loop (module docstring): ``sensors``, ``estimator``, ``delay_s`` and
    ``seed`` (run ``d``'s sensor ``j`` draws from ``default_rng([seed, d])``, ``[seed, d, j]`` for ``j > 0``)."""

    sensors: tuple = (Part(SENSORS["state"], {}, "state"),)
    estimator: Part = Part(ESTIMATORS["exact"], {}, "exact")
    delay_s: float = 0.0
    seed: int = 1
    suite: str = "ideal"

    def __post_init__(self):
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError(f"delay_s must be a finite number >= 0, got {self.delay_s}")

    @property
    def exact_state(self) -> bool:
        """The controller sees the plant's exact state (at the control instants)."""
        return [p.cls for p in self.sensors] == [SENSORS["state"]] and self.estimator.cls is ESTIMATORS["exact"]

    @property
    def ideal(self) -> bool:
        """The plant's exact state, undelayed: the paper's loop."""
        return self.exact_state and self.delay_s == 0

    def rng(self, draw: int | None, sensor: int = 0) -> np.random.Generator:
        """The noise generator of sensor ``sensor`` in the run of ``draw``."""
        key = [self.seed] if draw is None else [self.seed, draw]
        return np.random.default_rng(key if sensor == 0 else [*key, sensor])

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


def suite(name: str = "ideal", sigma: dict | None = None, quantum: dict | None = None, camera: dict | None = None,
          estimator: str = "none", jerk: dict | None = None, delay_s: float = 0.0, seed: int = 1) -> Feedback:
    """The :class:`Feedback` of a built-in suite (module docstring) with a built-in estimator."""
    if name not in SUITES:
        raise ValueError(f"suite {name!r} is not one of {', '.join(SUITES)}")
    if name == "ideal":
        if estimator not in ("none", "exact"):
            raise ValueError("key 'estimator': the ideal suite passes the plant's state; an estimator needs "
                             "sensors (suite = 'inertial' or 'camera')")
        return Feedback(delay_s=delay_s, seed=seed)
    if estimator not in ("none", "kalman"):
        raise ValueError(f"estimator {estimator!r} is not one of none, kalman")
    if name == "inertial":
        sensors = (Part(SENSORS["inertial"], {"sigma": dict(sigma or {}), "quantum": dict(quantum or {})},
                        "inertial"),)
    else:
        c = dict(camera or {})
        if not c.get("rate_hz", 0) > 0:
            raise ValueError("the camera suite needs a tracker rate > 0")
        sensors = (Part(SENSORS["tracker"], {"marker_sigma": c.get("marker_sigma", 0.0),
                                             "baseline": c.get("baseline", 0.3), "rate_hz": c["rate_hz"]}, "tracker"),
                   Part(SENSORS["encoders"], {"step": c.get("encoder_step", 0.0)}, "encoders"))
    options = {"jerk": {**JERK, **(jerk or {})}}
    return Feedback(sensors, Part(ESTIMATORS[estimator], options, estimator), delay_s, seed, name)


def from_config(cfg: dict, where: str, folder: Path | None = None) -> Feedback:
    """The :class:`Feedback` of a checked ``[feedback]`` table: a built-in suite with a built-in estimator, or
    any ``sensors`` and ``estimator`` (each a built-in name or ``"module:Class"`` with its ``options``); a bad
    combination is one ConfigError line."""
    scale, spec = cfg["noise_scale"], cfg["estimator"]
    sigma = {k: v * scale for k, v in cfg["sigma"].items()}
    camera = {**cfg["camera"], "marker_sigma": cfg["camera"]["marker_sigma"] * scale}
    builtin = spec["type"] in ("none", "kalman", "exact") and not spec["options"]
    try:
        if cfg["sensors"] is None and builtin:
            return suite(cfg["suite"], sigma, dict(cfg["quantum"]), camera, spec["type"], dict(cfg["kalman"]),
                         cfg["delay_s"], cfg["seed"])
        sensors = suite(cfg["suite"], sigma, dict(cfg["quantum"]), camera, "none", delay_s=cfg["delay_s"]).sensors \
            if cfg["sensors"] is None else None
    except ValueError as exc:
        raise ConfigError(f"{where} [feedback]{'' if str(exc).startswith('key ') else ':'} {exc}") from None
    if sensors is None:
        sensors = tuple(_part(SENSOR_REGISTRY, item, f"{where} [feedback] sensors #{k + 1}", folder)
                        for k, item in enumerate(cfg["sensors"]))
    estimator = _part(ESTIMATOR_REGISTRY, spec, f"{where} [feedback] estimator", folder)
    if estimator.cls in (ESTIMATORS["none"], ESTIMATORS["kalman"]):
        estimator = Part(estimator.cls, {"jerk": {**JERK, **cfg["kalman"]}, **estimator.options}, estimator.name)
    try:
        return Feedback(sensors, estimator, cfg["delay_s"], cfg["seed"], "custom")
    except ValueError as exc:
        raise ConfigError(f"{where} [feedback]: {exc}") from None


def _part(registry: Registry, item: dict, where: str, folder: Path | None) -> Part:
    """A checked ``{ type, options }`` table as a :class:`Part` (its options checked against the class's
    ``OPTIONS``)."""
    cls = registry.get(item["type"], where, folder)
    return Part(cls, registry.options(cls, item["options"], where, folder), item["type"])
