"""What a checked config asks of the machine, before it runs: a lower bound of its CPU time.

Each study kind's work is counted in units whose cost was measured on a fast machine and rounded down
(:data:`UNIT`): simulated output samples, sampled control steps, noise draws per estimator, drawn poses,
IPOPT rows, sweep points. :func:`check` refuses a config whose estimate is over the time budget
(:func:`framework.budget.check_time`, ``FFSR_TIME_BUDGET_S``), naming the key that asks for most of it. The
estimate is a lower bound: a refused run is surely over the budget; one that is accepted may still take longer
(a solver's steps depend on the dynamics), but every loop it runs is bounded (iterations, rows, draws).
"""

from __future__ import annotations


from ..budget import check_time
from ..errors import ConfigError

UNIT = {  # seconds of CPU, rounded down from what was measured
    "sample": 2e-6,  # an output sample of a simulation (dense output, arrays)
    "step": 1e-5,  # a sampled control step (compiled RK4 step and a law call)
    "pose": 2e-3,  # a robot pose drawn in one projection
    "frame": 5e-3,  # an animation frame
    "least_squares": 1e-3,  # a least-squares estimate of one noise draw and method
    "likelihood": 2e-3,  # an estimate of one noise draw, method and estimator (the estimators study: 7 ms)
    "loop": 5e-3,  # one closed loop of before_after (6 s, compiled)
    "ipopt_row": 1e-6,  # a limit row of the excitation design, per IPOPT iteration
    "reading": 2e-4,  # a reading's noise-free checks (reconstruction)
    "point": 5e-2,  # a sweep point's own overhead (its process, its summary)
}


def _runs(config: dict) -> int:
    return max(len(config.get("controllers") or [None]), 1)


def _simulation(config: dict) -> list[tuple[float, str, str]]:
    sim = config.get("simulation", {})
    t_end, dt = sim.get("t_end"), sim.get("dt")
    out = []
    if t_end and dt:
        samples = t_end / dt * _runs(config)
        out.append((samples * UNIT["sample"], f"{samples:.3g} output samples", "[simulation] key 't_end' (over dt)"))
    rates = [c.get("rate_hz") for c in config.get("controllers") or []] + \
        [config.get("feedback", {}).get("rate_hz"), config.get("control", {}).get("rate_hz")]
    rate = max((r for r in rates if r), default=0.0)
    if t_end and rate:
        steps = t_end * rate * _runs(config)
        out.append((steps * UNIT["step"], f"{steps:.3g} control steps", "the control rate_hz (times t_end)"))
    return out


MAX_POSES = 1000  # drawn poses per panel of fig4: more overlap into a blot and take minutes to draw


def _drawing(config: dict) -> list[tuple[float, str, str]]:
    d, t_end = config["drawing"], config["simulation"]["t_end"]
    if not t_end / d["every"] + 1 <= MAX_POSES:
        raise ConfigError(f"{config['_source']} [drawing] key 'every': {d['every']:g} s over t_end = {t_end:g} s "
                          f"draws {t_end / d['every'] + 1:.3g} poses per panel, more than a figure shows "
                          f"({MAX_POSES}): draw every {t_end / (MAX_POSES - 1):.3g} s or more")
    poses = (t_end / d["every"] + 1) * _runs(config) * max(len(d["projections"]), 1)
    out = [(poses * UNIT["pose"], f"{poses:.3g} drawn poses", "[drawing] key 'every'")]
    if d["animation"]:
        frames = t_end * d["fps"]
        out.append((frames * _runs(config) * UNIT["frame"], f"{frames:.3g} animation frames", "[drawing] key 'fps'"))
    return out


def _trials(config: dict) -> float:
    """Record samples of the trials (the simulation of each)."""
    default = config.get("trial_defaults", {}).get("duration") or 0.0
    durations = [t.get("duration") or default for t in config.get("trials", [])]
    return config.get("sensors", {}).get("rate_hz", 0.0) * sum(durations)


def _identification(config: dict, per_draw: str = "least_squares") -> list[tuple[float, str, str]]:
    methods = len(config["identify"]["methods"])
    mc = config.get("monte_carlo", {})
    draws = mc.get("draws", 0) * (2 if mc.get("error_budget") else 1)
    samples = _trials(config)
    return [(samples * UNIT["sample"], f"{samples:.3g} record samples", "[sensors] key 'rate_hz' (times the "
             "trials' durations)"),
            (draws * methods * UNIT[per_draw], f"{draws:g} noise draws x {methods} methods", "[monte_carlo] key "
             "'draws'")]


def _estimators(config: dict) -> list[tuple[float, str, str]]:
    cfg = config["estimators"]
    methods, names = len(config["identify"]["methods"]), len(cfg["use"])
    draws = config["monte_carlo"]["draws"] + len(cfg["noise_levels"]) * cfg["level_draws"]
    return _identification(config)[:1] + [
        (draws * methods * names * UNIT["likelihood"], f"{draws:g} noise draws x {methods} methods x {names} "
         "estimators", "[monte_carlo] key 'draws' and [estimators] key 'level_draws'")]


def _excitation(config: dict) -> list[tuple[float, str, str]]:
    d = config["design"]
    rows = 3 * 6 * max(50, 8 * d["harmonics"]) * d["trials"]  # six joints at least, the paper's robot
    out = _estimators({**config, "estimators": {**config["estimators"], "noise_levels": [], "level_draws": 0}})
    samples = d["trials"] * d["duration"] * config["sensors"]["rate_hz"]
    return out + [(rows * d["max_iter"] * UNIT["ipopt_row"], f"{rows:.3g} limit rows x {d['max_iter']} IPOPT "
                   "iterations", "[design] key 'harmonics' (and max_iter)"),
                  (samples * UNIT["sample"], f"{samples:.3g} samples of the designed trials", "[design] key 'duration'")]


def _before_after(config: dict) -> list[tuple[float, str, str]]:
    draws, setups = config["draws"]["count"], len(config["setups"]) + 2
    return [(draws * setups * UNIT["loop"], f"{draws:g} draws x {setups} closed loops", "[draws] key 'count'"),
            (draws * UNIT["likelihood"], f"{draws:g} identifications", "[draws] key 'count'")]


def _reconstruction(config: dict) -> list[tuple[float, str, str]]:
    mc, sweep = config["monte_carlo"], config["mc_vs_em"]
    settings = len(mc["noise"]) * len(mc["degrees"]) + 1
    candidates = (mc["readings"] + 2) * settings
    points = len(sweep["amplitudes"]) * len(sweep["durations"]) * len(mc["noise"]) * 3
    return [(3 ** 6 * 4 * UNIT["reading"], "the readings' noise-free checks", "[readings]"),
            (candidates * mc["draws"] * UNIT["least_squares"], f"{candidates} candidates x {mc['draws']} draws",
             "[monte_carlo] key 'draws'"),
            (points * sweep["draws"] * UNIT["least_squares"], f"{points} sweep points x {sweep['draws']} draws",
             "[mc_vs_em] key 'draws'")]


def _base_modes(config: dict) -> list[tuple[float, str, str]]:
    modes = len(config["modes"])
    loops = modes * (4 + bool(config["fixed_base"]))  # nominal, paper_ls, ml, true (and fixed_base) per mode
    samples = _trials(config) * modes
    return _simulation({**config, "controllers": [{}] * loops}) + [
        (samples * UNIT["sample"], f"{samples:.3g} record samples", "key 'modes' (times the trials' samples)")]


ESTIMATES = {
    "joint_drive": _simulation,
    "fig5": _simulation,
    "controllers": _simulation,
    "fig4": lambda c: _simulation(c) + _drawing(c),
    "identification": _identification,
    "estimators": _estimators,
    "excitation": _excitation,
    "before_after": lambda c: _simulation({**c, "controllers": None}) + _before_after(c),
    "reconstruction": _reconstruction,
    "base_modes": _base_modes,
    "records": lambda c: [],  # its size is the logs' (read, then bounded by the fit and the iterations)
}


def estimate(config: dict) -> list[tuple[float, str, str]]:
    """The terms of a checked config's CPU time: ``(seconds, what, key)`` each."""
    return ESTIMATES[config["study"]](config)


def check(config: dict, points: int = 1) -> float:
    """Refuse a config (``points`` of them: a sweep's) whose estimated time is over the budget; its estimate."""
    terms = estimate(config)
    total = points * (sum(s for s, _, _ in terms) + (UNIT["point"] if points > 1 else 0.0))
    seconds, what, key = max(terms, default=(0.0, "the study", ""))
    where = f"{config['_source']} {key}" if key and points == 1 else config["_source"]
    if points > 1:
        what = f"{points:g} sweep points, each with {what}" + (f" ({key})" if key else "")
    check_time(total, what, where)
    return total
