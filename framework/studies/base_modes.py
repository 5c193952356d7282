"""Study ``base_modes``: the Fig. 5 task before and after identification, with the base free, its attitude held
by reaction wheels, or its pose held by thrusters and wheels.

A robot with reaction wheels and thrusters (``[robot] wheels``, ``[robot.thrusters]``). In each mode (the words
of ``[trial_defaults] base``: ``free_floating``, ``attitude_hold``, ``pose_hold``):

* the identification trials run with the base as the mode says (:mod:`framework.holds`), sensed with the same
  seeded noise (``[sensors] seed``: trial ``k`` draws ``default_rng([seed, k])`` in every mode), and the paper's
  least squares and the maximum likelihood (``[identification] data``: MC or EM) identify the payload;
* the built-in ``coordinated`` controller (:mod:`controllers.coordinated`) tracks the hand task and holds what the
  mode holds (``base`` = free, attitude, pose) with the ``nominal``, ``paper_ls``, ``ml`` and ``true`` models; the
  decoupled fixed-base baseline (``fixed_base``: the arm as if the base were still, the base as if the arm were)
  with the true model runs beside them.

Each run gives its peak and RMS hand errors, the base's peak rotation and position change, the wheels' peak speed
against their limit, the thrusters' impulse (and the Δv and fuel it stands for), the ratio of the nominal model's
peak error to its own, and its status: the loop's (ok, diverged, failed: its errors then infinite), or
``limit_exceeded`` when an input or a wheel speed went beyond its limit. The Cramér-Rao bound of each mode's trials (MC and EM data) says what
information each mode keeps.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.closed_loop import simulate_closed_loop

from ..config import Key, check
from ..errors import ConfigError, IdentificationError
from ..holds import MODES
from ..identification import likelihood as lk
from ..progress import say
from ..setups import control
from ..setups.identification import Experiment
from . import estimators as estimators_study
from . import identification as ident
from . import tracking
from .before_after import inject
from .result import StudyResult, series

DESCRIPTION = "the Fig. 5 task before and after identification with the base free, attitude-held or pose-held"

MODELS = ("nominal", "paper_ls", "ml", "true")  # the controller's models; fixed_base (true model) runs beside
CONTROLLED = {"free_floating": "free", "attitude_hold": "attitude", "pose_hold": "pose"}  # coordinated's base
ESTIMATES = {"paper_ls": "paper", "ml": "ml"}  # a model of an estimate: the estimators study's estimator
LIMIT_TOLERANCE = 1e-6  # a limit counts as exceeded beyond this fraction of it (integration and round-off)

_IDENT = estimators_study.identification_schema({"compare": None, "sequences": None, "output": None,
                                                 "monte_carlo": None, "simulation": None, "trial_defaults": ("base",)})
_IDENT["trials"] = dataclasses.replace(_IDENT["trials"], item={k: v for k, v in _IDENT["trials"].item.items()
                                                                if k != "base"})  # (the study sets every trial's)

SCHEMA = {
    **_IDENT,
    **{k: v for k, v in tracking.SCHEMA.items() if k not in ("robot", "identified", "feedback")},
    "identification": {
        "data": Key("str", "MC", choices=("MC", "EM"), doc="the data the paper's least squares and the maximum "
                    "likelihood use: MC (velocities; held modes: the wheels' rates, the commanded force) or EM "
                    "(accelerations too)"),
        "nodes": Key("int", 40, minimum=8, doc="interpolation nodes per trial of the likelihood's model"),
        "physical": Key("str", "project", choices=("project", "nominal"),
                        doc="a non-physical estimate: its nearest physical neighbour, or the nominal model"),
        "rtol": Key("float", 1e-11, minimum=1e-14, doc="solver relative tolerance of the trials"),
        "atol": Key("float", 1e-13, minimum=0.0, doc="solver absolute tolerance of the trials"),
    },
    "modes": Key("strs", list(MODES), doc="the modes compared, of: " + ", ".join(MODES)),
    "fixed_base": Key("bool", True, doc="also run the decoupled fixed-base baseline (true model) in each mode"),
}
SCHEMA["simulation"] = {**SCHEMA["simulation"], "loop": Key("str", "compiled", choices=("reference", "compiled"),
                        doc="compiled: the coordinated law compiled with the plant (a thruster layout runs the "
                            "Python law); reference: the Python law")}


@dataclass
class BaseModesResult(StudyResult):
    """Per mode (``modes.<mode>``, the words of ``[trial_defaults] base``) and model (``nominal``, ``paper_ls``,
    ``ml``, ``true``, and ``fixed_base``: the decoupled baseline on the true model): ``max_position_error_m``,
    ``rms_position_error_m``, ``max_orientation_error_rad``, ``max_base_rotation_rad``, ``max_base_position_m``
    (the base origin's largest distance from its start), ``max_wheel_speed_rad_s`` (and
    ``wheel_speed_limit_rad_s``), ``wheel_saturated_fraction`` (of the output samples), ``thruster_impulse_Ns``
    (the time integral of the total thruster force), ``delta_v_m_s`` (that impulse over the robot's mass),
    ``fuel_kg`` (at ``isp_s``), ``ratio_to_nominal`` (the nominal model's peak position error over this one's),
    ``status`` (ok, diverged, failed, or limit_exceeded) and ``message``. ``identification.<mode>``: the
    estimates' errors (percent of each parameter's scale) per estimator and the Cramér-Rao bound of the mode's
    trials (MC and EM data)."""

    title: str
    robot: str
    data: str
    noise_seed: int | None
    wheels: dict
    thrusters: dict | None
    modes: dict
    identification: dict
    run_time_s: float
    runs: dict = series()
    move_duration_s: float = series(0.0)

    def runs_not_ok(self) -> list[str]:
        return [f"mode {mode!r}, model {model!r}: {v['status']} ({v.get('message', '')})"
                for mode, models in self.modes.items() for model, v in models.items() if v["status"] != "ok"]


def _experiment(config: dict, mode: str) -> Experiment:
    """The identification trials of ``mode``, simulated on the plant."""
    sub = {**config, "trial_defaults": {**config["trial_defaults"], "base": mode},
           "simulation": {"rtol": config["identification"]["rtol"], "atol": config["identification"]["atol"]},
           "identify": {**config["identify"], "methods": [config["identification"]["data"]]}}
    return Experiment(ident.experiment_spec(sub), label=f"{Path(config['_source']).stem} {mode}")


def _identify(config: dict, exp: Experiment, seed) -> tuple[dict, dict]:
    """θ of the paper's least squares and the maximum likelihood on the seeded draw, and what they say: their
    errors (percent of scale) and the Cramér-Rao bound of the trials, MC and EM data."""
    method = config["identification"]["data"]
    est = estimators_study.Estimators(exp, list(range(len(exp.trials))), list(ESTIMATES.values()),
                                      config["identification"]["nodes"])
    thetas = est.run_many([method], [seed])[method]
    truth = lk.theta_of_phi(exp.truth)
    scale = lk.scales(truth)
    estimates = {name: thetas[estimator][0] for name, estimator in ESTIMATES.items()}
    summary = {"errors_percent": {name: dict(zip(lk.THETA, (100 * (theta - truth) / scale).tolist()))
                                  for name, theta in estimates.items()},
               "bound_percent": {}, "model_agreement": est.agreement, "nodes": est.nodes}
    sigma = exp.sensors["sigma"]
    for data in ("MC", "EM"):
        try:
            summary["bound_percent"][data] = dict(zip(lk.THETA, est.bound(data, sigma).percent.tolist()))
        except IdentificationError as exc:  # a channel without noise: no bound
            summary["bound_percent"][data] = f"no bound: {exc}"
    return estimates, summary


def _specs(config: dict, mode: str) -> list[dict]:
    """The ``[[controllers]]`` of one mode: the coordinated controller on each model (the estimates' on the nominal
    model, injected later) and the fixed-base baseline."""
    base = CONTROLLED[mode]
    out = [{"name": f"{mode} {m}", "model": "true" if m == "true" else "nominal", "type": "coordinated",
            "jacobian": None, "options": {"base": base}, "rate_hz": None} for m in MODELS]
    if config["fixed_base"]:
        out.append({"name": f"{mode} fixed_base", "model": "true", "type": "coordinated", "jacobian": None,
                    "options": {"base": base, "jacobian": "fixed_base"}, "rate_hz": None})
    return out


def _measures(plant, run, limits: dict) -> dict:
    """A run's measures (module docstring) and its status."""
    tr, W = run.trajectory, list(plant.wheels)
    m = run.metrics
    out = {"max_position_error_m": m["max_position_error_m"], "rms_position_error_m": m["rms_position_error_m"],
           "max_orientation_error_rad": m["max_orientation_error_rad"],
           "max_base_rotation_rad": float(run.base_rotation.max()),
           "max_base_position_m": float(np.linalg.norm(tr.r_B - tr.r_B[0], axis=1).max())}
    speed = np.abs(tr.qd[:, W]) if W else np.zeros((len(tr.t), 0))
    out["max_wheel_speed_rad_s"] = float(speed.max()) if W else 0.0
    out["wheel_speed_limit_rad_s"] = float(limits["speed"].min()) if W else None
    saturated = run.diagnostics.get("wheel_saturated")
    out["wheel_saturated_fraction"] = float(np.mean(saturated > 0)) if saturated is not None else 0.0
    thrusters = plant.thrusters
    impulse = 0.0
    if thrusters is not None:
        thrust = thrusters.thrust(tr.tau[:, plant.n:])
        impulse = float(np.sum(0.5 * (thrust[1:] + thrust[:-1]) * np.diff(tr.t)))
    out.update(thruster_impulse_Ns=impulse, delta_v_m_s=impulse / plant.total_mass,
               fuel_kg=thrusters.fuel_kg(impulse) if thrusters is not None else 0.0)
    out["status"], out["message"] = run.status, run.message
    if not run.ok:  # its samples end where it stopped: its errors are not measured, they are infinite
        out.update({k: math.inf for k in ("max_position_error_m", "rms_position_error_m", "max_orientation_error_rad")})
    else:
        exceeded = _exceeded(plant, tr, speed, limits)
        if exceeded:
            out["status"], out["message"] = "limit_exceeded", exceeded
    return out


def _exceeded(plant, tr, speed: np.ndarray, limits: dict) -> str:
    """What went beyond its limit along a trajectory (empty: nothing)."""
    W, slack = list(plant.wheels), 1 + LIMIT_TOLERANCE
    if W and np.any(speed > limits["speed"] * slack):
        return f"a wheel's speed reached {speed.max():.4g} rad/s (limit {limits['speed'].min():.4g} rad/s)"
    if W and np.any(np.abs(tr.tau[:, W]) > limits["torque"] * slack):
        return f"a wheel's torque reached {np.abs(tr.tau[:, W]).max():.4g} N m (limit {limits['torque'].min():.4g})"
    if plant.thrusters is not None and not plant.thrusters.layout:
        bound = np.r_[plant.thrusters.max_force, plant.thrusters.max_torque]
        if np.any(np.abs(tr.tau[:, plant.n:]) > bound * slack):
            return "the thrusters' wrench went beyond its limits"
    return ""


def _run_mode(config: dict, s: control.Setup, mode: str, estimates: dict) -> tuple[dict, dict]:
    """Every controller of one mode in closed loop: the measures and the runs."""
    sim = config["simulation"]
    limits = {"speed": s.plant.actuators.max_speed, "torque": s.plant.actuators.max_torque}
    link = config["robot"]["payload"]["link"]
    out, runs = {}, {}
    watch = control.watch(s)
    for choice in [c for c in s.choices if c.name.startswith(f"{mode} ")]:
        model = choice.name[len(mode) + 1:]
        injected, projected = inject(s, estimates[model], link, config["identification"]["physical"]) \
            if model in estimates else (None, False)
        controller = s.controller(choice, injected)
        run = simulate_closed_loop(s.plant, controller, s.x0, sim["t_end"], None, feedback=s.feedback,
                                   loop=sim["loop"], watch=watch, method=sim["method"], rtol=sim["rtol"],
                                   atol=sim["atol"], dt=sim["dt"])
        out[model] = _measures(s.plant, run, limits)
        if model in estimates:
            out[model]["estimate_projected"] = bool(projected)
        runs[(mode, model)] = run
        say(f"  {mode:>13} {model:>10}: peak {out[model]['max_position_error_m']:.3g} m, base "
            f"{out[model]['max_base_rotation_rad']:.3g} rad / {out[model]['max_base_position_m']:.3g} m, wheels "
            f"{out[model]['max_wheel_speed_rad_s']:.3g} rad/s, impulse {out[model]['thruster_impulse_Ns']:.3g} N s"
            + ("" if out[model]["status"] == "ok" else f" [{out[model]['status']}: {out[model]['message']}]"))
    nominal = out["nominal"]["max_position_error_m"]
    for v in out.values():
        v["ratio_to_nominal"] = nominal / max(v["max_position_error_m"], 1e-300)
    return out, runs


def run(config: dict) -> BaseModesResult:
    start = time.perf_counter()
    where = config["_source"]
    modes = config["modes"]
    bad = [m for m in modes if m not in MODES]
    if bad or not modes or len(set(modes)) != len(modes):
        raise ConfigError(f"{where} key 'modes': distinct modes of {', '.join(MODES)}, got {modes}")
    specs = [spec for mode in modes for spec in _specs(config, mode)]
    s = tracking.setup({**config, "controllers": specs, "identified": {}, "feedback": _IDEAL})
    if config["control"]["rate_hz"]:
        raise ConfigError(f"{where} [control] key 'rate_hz': base_modes runs its loops continuous (rate 0)")
    results, identification, runs = {}, {}, {}
    seed = None
    for mode in modes:
        exp = _experiment(config, mode)
        seed = exp.sensors["seed"] if exp.noisy else None
        estimates, identification[mode] = _identify(config, exp, seed)
        results[mode], mode_runs = _run_mode(config, s, mode, estimates)
        runs.update(mode_runs)
    act, thrusters = s.plant.actuators, s.plant.thrusters
    return BaseModesResult(
        title=config["title"] or DESCRIPTION, robot=s.plant.name, data=config["identification"]["data"],
        noise_seed=seed, wheels={"names": list(act.wheels), "max_speed_rad_s": act.max_speed.tolist(),
                                 "max_torque_Nm": act.max_torque.tolist()},
        thrusters=None if thrusters is None else {
            "layout": len(thrusters.layout), "max_force_N": thrusters.max_force.tolist(),
            "max_torque_Nm": thrusters.max_torque.tolist(), "isp_s": thrusters.isp_s},
        modes=results, identification=identification, run_time_s=time.perf_counter() - start, runs=runs,
        move_duration_s=config["path"]["duration"])


_IDEAL = check({}, tracking.FEEDBACK, "[feedback]", Path("."))  # the paper's loop: the plant's exact state


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Per mode (panel) and model (line): the peak hand error, and the ratio to nominal."""
    out = {}
    for mode, models in summary["modes"].items():
        for model, v in models.items():
            out[(f"{mode}: peak position error [m]", model)] = v["max_position_error_m"]
            out[(f"{mode}: ratio to nominal", model)] = v["ratio_to_nominal"]
    return out
