"""Study ``before_after``: the hand error before and after identification, as a distribution over noise draws.

Each *setup* is an identification followed by the Fig. 5 task with its estimate injected into the RAC:
the trials (the paper's, from an identification config, or those the ``excitation`` study designed), the data
(MC or EM) and an estimator of the ``estimators`` study (``paper`` least squares, ``ml``, ...). A setup of kind
``adaptive`` identifies online instead (:class:`controllers.adaptive.AdaptiveRAC`, no trials). The nominal and
true models are the references, under the same feedback (``[feedback]``, :mod:`controllers.feedback`).

For each draw ``d`` (seeds ``first_seed``, ``first_seed + 1``, ...): the identification's sensor noise of seed
``d`` (the estimators study's draw), the estimate (a non-physical one projected onto its nearest physical
neighbour, or replaced by the nominal model, as ``[identification] physical`` says; counted either way), the
closed loop with the feedback noise of ``[feedback] seed`` and ``d``, and its peak and RMS hand errors. With ideal
feedback the references and the adaptive setup do not depend on the draw and run once. A setup of kind ``online``
identifies online through the loop's state estimator (:class:`controllers.online.OnlineRAC`: with the ``ekf``, its
momentum fit; with another estimator, the adaptive RAC's own least squares).

With ``[[feedbacks]]`` (each a named ``[feedback]`` table) every setup runs under each of them: one identification
per draw for all (the same estimates), the loops of each feedback side by side.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.closed_loop import runs as loop_runs
from controllers.ekf import in_band

from ..budget import check_memory
from ..config import Key, in_results, read_toml
from ..errors import ConfigError, FrameworkError
from ..inertia import from_sharp, is_physical
from ..memo import memo
from ..progress import Progress, say
from ..setups import control
from . import estimators as estimators_study
from . import identification as ident
from . import tracking
from .common import study_spec
from .result import StudyResult, series

PARALLEL = True  # run(config, executor): chunks of draws on the runner's executor

DESCRIPTION = "hand error before and after identification over many noise draws (identify, inject, control)"

BATCH = 10  # draws identified together (the designed trials' records: about 14 MB a draw)
SIDE_BY_SIDE = 5 * BATCH  # draws whose runs step side by side (the per-step costs shared; more cost memory): whole
# blocks of BATCH, within which the runs of one model share their EKF covariance (Runner.tag)
MEASURES = ("max_position_error_m", "rms_position_error_m", "max_orientation_error_rad", "rms_orientation_error_rad")

SETUP = {
    "name": Key("str", doc="label in the figure, tables and summary.json"),
    "kind": Key("str", "identified", choices=("identified", "adaptive", "online"),
                doc="identified: identify from trials, then control; adaptive: identified online in the loop from its "
                    "states (the adaptive RAC's least squares); online: identified online by the loop's state "
                    "estimator (the online RAC: the ekf's momentum fit)"),
    "trials": Key("str", "paper", choices=("paper", "designed"),
                  doc="the identification config's trials, or those of [identification] designed"),
    "data": Key("str", "MC", choices=("MC", "EM"), doc="MC (base velocities) or EM (with the accelerometers)"),
    "estimator": Key("str", "paper", choices=tuple(estimators_study.ESTIMATORS),
                     doc="an estimator of the estimators study"),
    "controller": Key("str", "rac", doc="identified: the controller the estimate is injected into, a built-in "
                      "(rac, computed_torque, nmpc, reactionless) or 'module:Class'; it is compared with the nominal "
                      "and true models under the same controller (adaptive setups: the adaptive RAC)"),
    "rate_hz": Key("float", None, unit="Hz", minimum=0.0, doc="the setup's control rate (default: the loop's; "
                   "adaptive: else 100 Hz)"),
    "options": Key("table", {}, doc="the controller's options (adaptive: link defaults to [robot.payload] link)"),
    "draws": Key("int", None, minimum=1, doc="how many of the draws this setup runs (the first ones; default all): "
                 "for a slow controller"),
    "diverged_allowed": Key("float", 0.0, minimum=0.0, doc="the fraction of this setup's runs that may diverge or "
                            "fail (counted in its diverged_fraction, their errors infinite) before the study exits 1 "
                            "(0: none may); for a setup whose divergence is the finding"),
}

_SIMULATION = dict(tracking.SCHEMA["simulation"])
_SIMULATION["loop"] = dataclasses.replace(_SIMULATION["loop"], default="compiled")

SCHEMA = {
    **{k: v for k, v in tracking.SCHEMA.items() if k != "identified"},
    "simulation": _SIMULATION,
    "identification": {
        "config": Key("path", doc="an estimators or identification study's config (robot, identify.link, trials, "
                      "sensors, preprocess): the paper's trials and their noise, e.g. estimators.toml or table3.toml"),
        "designed": Key("str", None, doc="the designed trials (the excitation study's designed_trials.toml), "
                        "relative to this config; needed by setups with trials = 'designed'"),
        "nodes": Key("int", 40, minimum=8, doc="Chebyshev nodes per trial of the likelihood (paper trials)"),
        "nodes_designed": Key("int", 320, minimum=8, doc="the same for the designed trials (160 match the simulated "
                              "trials only to ~3e-5: the model check would double them on every run)"),
        "physical": Key("str", "project", choices=("project", "nominal"),
                        doc="a non-physical estimate: its nearest physical neighbour (a non-positive mass: the "
                            "nominal model), or the nominal model; counted either way"),
    },
    "draws": {
        "count": Key("int", 100, minimum=1, doc="noise draws (identification and feedback) per setup"),
        "first_seed": Key("int", 1000, minimum=0, doc="seeds first_seed, first_seed + 1, ..."),
        "chunks": Key("int", 2, minimum=1, doc="with --workers or --scheduler: the draws split into at most this many "
                      "tasks of whole blocks of 10 draws (each simulates its own trials)"),
    },
    "setups": Key("tables", doc="the identify-then-control (or adaptive, online) setups", item=SETUP),
    "feedbacks": Key("tables", None, item={"name": Key("str", doc="the feedback setup's name (summary.json's "
                                                              "feedback.<name>)"), **tracking.FEEDBACK},
                     doc="several feedback setups, each a [feedback] table with a name: every setup runs under each "
                         "(instead of the one [feedback])"),
}


class Identifications:
    """The experiments of the setups' trials (simulated once) and their estimators, one draw at a time."""

    def __init__(self, config: dict, where: str):
        cfg = config["identification"]
        base = identification_config(config, where)
        self.setups = [s for s in config["setups"] if s["kind"] == "identified"]
        self.where, self.kinds, self.specs = where, {}, {}
        for trials in dict.fromkeys(s["trials"] for s in self.setups):
            names = list(dict.fromkeys(s["estimator"] for s in self.setups if s["trials"] == trials))
            methods = list(dict.fromkeys(s["data"] for s in self.setups if s["trials"] == trials))
            designed = trials == "designed"
            if designed:  # every data kind, as the excitation study identifies them (a draw's EM likelihood
                # started from its MC one): its identifications of the same draws are read from the memo, not run
                methods = list(dict.fromkeys([*base["identify"]["methods"], *methods]))
            sub = {**base, "identify": {**base["identify"], "methods": methods},
                   "trials": base["_designed"] if designed else base["trials"]}
            nodes = cfg["nodes_designed" if designed else "nodes"]
            instants = base["estimators"]["instants"]
            key = {"experiment": {k: v for k, v in sub.items() if k not in ("_source", "title", "study")},
                   "robot_file": hashlib.sha256(Path(sub["robot"]["urdf"]).read_bytes()).hexdigest(),
                   "estimators": names, "methods": methods, "nodes": nodes, "instants": instants}
            self.specs[trials] = (sub, names, methods, nodes, instants, key)  # (key: the memo's, less the seeds)
        self.link = base["identify"]["link"]

    def _estimators(self, trials: str) -> estimators_study.Estimators:
        """The experiment (its trials simulated) and estimators of ``trials``, made when first needed."""
        if trials not in self.kinds:
            sub, names, _, nodes, instants, _ = self.specs[trials]
            exp = ident.Experiment(ident.experiment_spec(sub), label=f"{Path(self.where).stem} {trials} trials")
            self.kinds[trials] = estimators_study.Estimators(exp, list(range(len(exp.trials))), names, nodes,
                                                             instants)
        return self.kinds[trials]

    def draws(self, seeds: list[int]) -> list[dict[str, np.ndarray]]:
        """θ of every identified setup for each noise draw of ``seeds``: the estimators study's batch (each
        draw's records made once for every method, the maximum likelihoods of the draws iterated together;
        each estimate the one a draw alone gives). A block of draws another study identified alike (the same
        trials, sensors, estimators and seeds, by this code) is read from the memo (:mod:`framework.memo`)."""
        batches = {}
        for trials, (_, _, methods, _, _, key) in self.specs.items():
            batches[trials] = memo("identifications", {**key, "seeds": seeds},
                                   lambda: self._batch(trials, methods, seeds))
        return [{s["name"]: batches[s["trials"]][s["data"]][s["estimator"]][k] for s in self.setups}
                for k in range(len(seeds))]

    def _batch(self, trials: str, methods: list[str], seeds: list[int]) -> dict:
        est = self._estimators(trials)
        batch = est.run_many(methods, seeds)
        est.__dict__.pop("_memo", None)  # (the batch's memo of draws: not needed again)
        return batch


def identification_config(config: dict, where: str) -> dict:
    """The checked estimators config of ``[identification] config`` (an estimators or an identification
    study's config: its robot, trials, sensors and preprocessing), with the designed trials (``_designed``)
    when a setup uses them: every error found here, before any draw runs."""
    cfg = config["identification"]
    base = estimators_study.config_of(Path(cfg["config"]), f"{where} [identification] key 'config'")
    uses = {s["trials"] for s in config["setups"] if s["kind"] == "identified"}
    base["_designed"] = _designed(cfg["designed"], where, Path(where).parent) if "designed" in uses else None
    return base


def _designed(name: str | None, where: str, base: Path) -> list[dict]:
    """The ``[[trials]]`` of the designed-trials file, checked as an identification config's trials."""
    if name is None:
        raise ConfigError(f"{where} [identification] key 'designed': a setup uses trials = 'designed'; give the "
                          "excitation study's designed_trials.toml")
    path = in_results((base / name).resolve())
    if not path.is_file():
        raise ConfigError(f"{where} [identification] key 'designed': {path} not found; run the excitation study "
                          "first (ffsr run studies/excitation.toml)")
    return ident.checked_trials(read_toml(path), str(path), path.parent)


def inject(s: control.Setup, theta: np.ndarray, link: str, how: str) -> tuple[object, bool]:
    """The controller model of an estimate θ, and whether the estimate was not physical (then projected, or
    the nominal model, as ``how`` says)."""
    nominal = s.models["nominal"]
    mass, com, inertia = float(theta[0]), theta[1:4], from_sharp(theta[4:])
    if is_physical(theta):
        return nominal.with_payload(link, mass, com, inertia), False
    if how == "project" and mass > 0 and np.all(np.isfinite(theta)):
        try:
            return nominal.with_payload(link, mass, com, control.physical_inertia(mass, com, inertia)), True
        except (ValueError, ConfigError):
            pass
    return nominal, True


def _control(config: dict, spec: dict) -> tuple:
    """What a setup's controller is (its type, options and rate): setups with the same share their references."""
    return spec["controller"], tuple(sorted(spec["options"].items())), spec["rate_hz"]


def references(config: dict) -> dict[tuple, dict[str, str]]:
    """The nominal and true reference runs of every controller the identified setups use: ``{control: {"nominal":
    name, "true": name}}``; the built-in RAC's (always there) are ``nominal`` and ``true``."""
    default = ("rac", (), None)
    controls = list(dict.fromkeys([default] + [_control(config, x) for x in config["setups"]
                                               if x["kind"] == "identified"]))
    out = {}
    for k, key in enumerate(controls):
        suffix = "" if key == default else f" · {key[0]}" + (f" #{k}" if [c[0] for c in controls].count(
            key[0]) > 1 else "")
        out[key] = {"nominal": f"nominal{suffix}", "true": f"true{suffix}"}
    return out


def base_spec(config: dict):
    """The control spec of the study's runs: its config with the references' and setups' controllers
    (:func:`_specs`) and no identified model (each draw injects its own)."""
    return study_spec(tracking.BASE, {**config, "controllers": _specs(config),
                                      "identified": {k: None for k in tracking.SCHEMA["identified"]}}, "BeforeAfter")


def _specs(config: dict) -> list[dict]:
    """The controllers the control setup checks: the references of every controller the setups use, the
    identified setups' controllers (on the nominal model, the estimate injected per draw) and the adaptive
    setups."""
    link = config["robot"]["payload"]["link"]
    rate = config["feedback"]["rate_hz"] or config["control"]["rate_hz"] or 100.0
    specs = []
    for (kind, options, rate_hz), names in references(config).items():
        specs += [{"name": names[m], "model": m, "type": kind, "jacobian": None, "options": dict(options),
                   "rate_hz": rate_hz} for m in ("nominal", "true")]
    for x in config["setups"]:
        if x["kind"] in ("adaptive", "online"):
            specs.append({"name": x["name"], "model": "nominal", "type": x["kind"], "jacobian": None,
                          "options": {"link": link, **x["options"]}, "rate_hz": x["rate_hz"] or rate})
        else:
            specs.append({"name": x["name"], "model": "nominal", "type": x["controller"], "jacobian": None,
                          "options": dict(x["options"]), "rate_hz": x["rate_hz"]})
    return specs


class Runner:
    """The closed-loop runs of the controllers and draws, through the study's feedback: at one control rate
    with the compiled loop, the runs of a batch of draws step side by side (the loop engine, :mod:`controllers.loop`)."""

    def __init__(self, config: dict, s: control.Setup):
        self.config, self.s = config, s
        sim = config["simulation"]
        self.solver = dict(method=sim["method"], rtol=sim["rtol"], atol=sim["atol"], dt=sim["dt"])
        self.choices = {c.name: c for c in s.choices}
        self.watch = control.watch(s)
        self.references = [n for names in references(config).values() for n in names.values()]
        self.true = {names["true"] for names in references(config).values()}

    def measures(self, run) -> dict:
        """A run's error measures; a run that did not end ok (diverged, failed) has infinite errors. With a state
        estimator that measures its consistency, its steps whose NEES lies in the 95 % chi-square band
        (``nees_in_band``) of its steps with a NEES (``nees_steps``). With a controller that learns its model
        (its ``updated`` diagnostic), when its model first changed (``learned_at_s``; infinite if never)."""
        extra = {}
        if run.estimator:
            v, dof = run.estimator["nees"], run.estimator["nees_dof"]
            counted = np.isfinite(v) & (dof > 0)
            extra = {"nees_in_band": float(np.sum(in_band(v[counted], dof[counted]))),
                     "nees_steps": float(np.sum(counted))}
        if "updated" in run.steps.diagnostics:  # (the controller's log: every step, whatever the output samples)
            changed = np.flatnonzero(np.asarray(run.steps.diagnostics["updated"]) > 0)
            extra["learned_at_s"] = float(run.steps.t[changed[0]]) if len(changed) else math.inf
        if not run.ok:
            return {**{k: math.inf for k in MEASURES}, "diverged": 1.0, **extra}
        p, o = run.position_error, run.orientation_error  # as ClosedLoopRun.metrics, without its bookkeeping
        return {"max_position_error_m": float(p.max()), "rms_position_error_m": float(np.sqrt(np.mean(p**2))),
                "max_orientation_error_rad": float(o.max()), "rms_orientation_error_rad": float(np.sqrt(np.mean(o**2))),
                "diverged": 0.0, **extra}

    def named(self, name: str, draw: int) -> dict:
        choice = self.choices[name]
        return self.many([(self.s.controller(choice), draw)], control.control_rate(self.s.spec, choice.rate_hz))[0]



    def injected(self, name: str, model, block: int = 0):
        """Setup ``name``'s controller on ``model`` (its estimate injected), and its control rate (:meth:`tag`)."""
        choice = self.choices[name]
        return self.tag(self.s.controller(choice, model), name, block), control.control_rate(self.s.spec,
                                                                                           choice.rate_hz)

    @staticmethod
    def tag(controller, name: str, block: int):
        """``controller`` of setup ``name`` in block ``block`` of draws: the runs of one model (the references',
        or one estimate's) in one block share what their state estimator may share (``estimation_group``: the ekf's
        covariance, computed at the block's first run's estimate)."""
        controller.estimation_group = (name, block)
        return controller

    def many(self, jobs: list[tuple[object, int]], rate: float, consistency: list[bool] | None = None) -> list[dict]:
        """The measures of the runs ``(controller, draw)`` at control ``rate``, side by side (the loop engine);
        ``consistency``: the runs whose state estimator's consistency is measured (default all)."""
        if not jobs:
            return []
        sim = self.config["simulation"]
        done = loop_runs(self.s.plant, [c for c, _ in jobs], self.s.x0, sim["t_end"], rate or None, self.s.feedback,
                         sim["loop"], [d for _, d in jobs], self.watch, consistency, **self.solver)
        return [self.measures(r) for r in done]


def _percentile(v: np.ndarray, q: float) -> float:
    """The ``q``-th percentile (linear interpolation), infinite where it falls among diverged (infinite) runs."""
    finite = np.where(np.isfinite(v), v, np.finfo(float).max)
    value = float(np.percentile(finite, q))
    return math.inf if value > 1e300 else value


def _percentiles(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median": _percentile(v, 50), "p05": _percentile(v, 5), "p95": _percentile(v, 95)}


def median_interval(values, level: float = 0.95) -> list[float]:
    """The distribution-free ``level`` confidence interval of the median of ``values``: the order statistics
    ``x_(k)`` and ``x_(n+1-k)``, ``k`` the largest with ``P(B(n, 1/2) < k) <= (1 - level) / 2`` (the sign test's
    interval: it holds whatever the distribution); ``[-inf, inf]`` where ``n`` is too small for any (fewer than 6
    at 95 %). Where two setups' intervals are disjoint, their medians differ beyond the draws' sampling error."""
    v = np.sort(np.asarray(values, dtype=float))
    n, tail, k = len(v), 0.0, 0
    while k < n and tail + math.comb(n, k) / 2.0**n <= (1.0 - level) / 2.0:
        tail += math.comb(n, k) / 2.0**n
        k += 1
    return [float(v[k - 1]), float(v[n - k])] if k >= 1 else [-math.inf, math.inf]


def _statistics(rows: list[dict], nominal: list[dict], non_physical: int) -> dict:
    out = {m: _percentiles([r[m] for r in rows]) for m in MEASURES}
    out["max_position_error_m"]["median_ci95"] = median_interval([r["max_position_error_m"] for r in rows])
    ratio = [n["max_position_error_m"] / max(r["max_position_error_m"], 1e-300) for r, n in zip(rows, nominal)]
    out["ratio_to_nominal"] = {k: v for k, v in _percentiles(ratio).items() if k in ("median", "p05")}
    out["non_physical_fraction"] = non_physical / len(rows)
    out["diverged_fraction"] = float(np.mean([r["diverged"] for r in rows]))
    out["draws"] = len(rows)
    if all("learned_at_s" in r for r in rows):  # a setup that learns its model in the loop
        at = np.array([r["learned_at_s"] for r in rows])
        out["learned_fraction"], out["learned_at_s"] = float(np.mean(np.isfinite(at))), _percentiles(at)
    return out


@dataclass
class BeforeAfterResult(StudyResult):
    """Per setup (``setups.<name>``): ``max_position_error_m``, ``rms_position_error_m``,
    ``max_orientation_error_rad``, ``rms_orientation_error_rad`` (each ``median``, ``p05``, ``p95`` over the
    draws), ``ratio_to_nominal`` (the nominal controller's peak position error over the setup's, per draw:
    ``median``, ``p05``), ``non_physical_fraction`` (of the draws' estimates), ``diverged_fraction`` (runs whose
    loop diverged or failed: their errors are infinite; more than the setup's ``diverged_allowed``, and the study
    exits 1), ``diverged_allowed``, ``draws``; and the setup's ``kind``, ``trials``, ``data``,
    ``estimator``, ``controller``, ``control_rate_hz``; a setup that learns its model in the loop (``adaptive``,
    ``online``) also ``learned_fraction`` (of the draws whose model changed) and ``learned_at_s`` (when it first
    changed: ``median``, ``p05``, ``p95``, infinite for a draw where it never did). The references ``nominal`` and ``true`` (the built-in
    RAC on the nominal and true models; ``nominal · <controller>`` and ``true · <controller>`` for every other
    controller a setup uses, each setup's ratio taken to its controller's nominal run) are setups too. ``feedback`` says what the controllers saw; ``run_time_s`` the study's own time.

    With ``[[feedbacks]]``, ``setups`` is empty and ``feedback.<name>`` holds each feedback setup: what the
    controllers saw (``suite``, ``estimator``, ``delay_s``, ``rate_hz``, ``noise_scale``, ``torque_sigma``), its
    ``setups`` (as above) and ``nees_in_band_fraction``: of the true model's filter's steps, pooled over the draws,
    the fraction whose NEES lies in its 95 % chi-square band (None for an estimator that does not measure it)."""

    title: str
    draws: int
    first_seed: int
    feedback: dict
    loop: str
    setups: dict
    run_time_s: float
    samples: dict = series()

    def runs_not_ok(self) -> list[str]:
        """The setups with more runs diverged or failed than their ``diverged_allowed`` lets pass."""
        def allowed(v):
            return f" (more than the {v['diverged_allowed']:g} allowed)" if v.get("diverged_allowed") else ""
        return [f"{'' if label is None else f'feedback {label!r} '}setup {name!r}: "
                f"{round(v['diverged_fraction'] * v['draws'])} of {v['draws']} runs diverged or failed{allowed(v)}"
                for label, setups in feedback_setups(self.summary()).items() for name, v in setups.items()
                if v["diverged_fraction"] > v.get("diverged_allowed", 0.0)]


def _describe(study, setup: dict | None, spec: dict) -> dict:
    """What a setup (or a reference: ``setup`` None) is: its kind, trials, data and estimator, its controller and
    its control rate (None: continuous); ``study`` the control spec of the runs (:func:`base_spec`), ``spec`` its
    controller (of :func:`_specs`)."""
    common = {"controller": spec["type"],
              "control_rate_hz": control.control_rate(study, spec["rate_hz"]) or None}
    if setup is None:
        return {"kind": "reference", "trials": None, "data": None, "estimator": None, "model": spec["model"],
                "diverged_allowed": 0.0, **common}
    identified = setup["kind"] == "identified"
    return {"kind": setup["kind"], "trials": setup["trials"] if identified else None,
            "data": setup["data"] if identified else None, "estimator": setup["estimator"] if identified else None,
            "diverged_allowed": setup["diverged_allowed"], **common}


def _draws(config, loops, ids, seeds, stem) -> tuple[dict, dict]:
    """Per feedback setup (``loops``: its name, :class:`~framework.setups.control.Setup` and :class:`Runner`),
    every setup's error measures per draw it runs, and its non-physical count; each draw identified once for all
    (in blocks of :data:`BATCH` draws), then every run of the draws at one control rate side by side (the runs of
    one model in a block of draws sharing what their state estimator may share: :meth:`Runner.tag`)."""
    first = config["draws"]["first_seed"]
    learners = [x["name"] for x in config["setups"] if x["kind"] in ("adaptive", "online")]
    limit = {x["name"]: x["draws"] or math.inf for x in config["setups"]}
    rows = {label: {n: [] for n in (*runner.references, *[x["name"] for x in config["setups"]])}
            for label, _, runner in loops}
    bad = {label: {n: 0 for n in rows[label]} for label in rows}
    once = {label: {n: runner.named(n, seeds[0]) for n in (*runner.references, *learners)} if s.feedback.ideal else {}
            for label, s, runner in loops}  # with ideal feedback the references and learners do not depend on the draw
    progress = Progress(len(seeds) * (1 + len(loops)), f"[{stem}] identify, inject, control")
    thetas = []
    for start in range(0, len(seeds), BATCH):
        block = seeds[start : start + BATCH]
        thetas += ids.draws(block) if ids else [{} for _ in block]
        progress.step(len(block))
    for (label, s, runner), start in itertools.product(loops, range(0, len(seeds), SIDE_BY_SIDE)):
        jobs = {}  # per control rate, the runs (setup, controller, draw), stepped side by side
        part = slice(start, start + SIDE_BY_SIDE)
        for seed, estimates in zip(seeds[part], thetas[part]):
            block = (seed - first) // BATCH
            for n in (*runner.references, *learners):
                if once[label]:
                    rows[label][n].append(once[label][n])
                elif seed - first < limit.get(n, math.inf):
                    choice = runner.choices[n]
                    jobs.setdefault(control.control_rate(s.spec, choice.rate_hz), []).append(
                        (n, runner.tag(s.controller(choice), n, block), seed))
            for name, theta in estimates.items():
                if seed - first >= limit[name]:
                    continue
                model, non_physical = inject(s, theta, ids.link, config["identification"]["physical"])
                bad[label][name] += non_physical
                controller, rate = runner.injected(name, model, block)
                jobs.setdefault(rate, []).append((name, controller, seed))
        for rate, runs in jobs.items():  # (the true model's filter's consistency is the one the summary reports)
            done = runner.many([(c, d) for _, c, d in runs], rate, [n in runner.true for n, _, _ in runs])
            for (name, _, _), row in zip(runs, done, strict=True):
                rows[label][name].append(row)
        progress.step(len(seeds[part]))
    return rows, bad


def feedback_views(config: dict) -> list[tuple[str | None, dict]]:
    """The study's feedback setups: ``[[feedbacks]]`` (each name with the config under that ``[feedback]``), or the
    one ``[feedback]`` (name None)."""
    if not config.get("feedbacks"):
        return [(None, config)]
    return [(f["name"], {**config, "feedback": {k: v for k, v in f.items() if k != "name"}})
            for f in config["feedbacks"]]


def draw_chunk(config: dict, seeds: list[int]) -> tuple[dict, dict]:
    """The rows and non-physical counts of the draws ``seeds``, per feedback setup (a task of the runner's executor:
    it builds its own plant, trials and estimators)."""
    loops = []
    for label, cfg in feedback_views(config):
        s = control.setup(base_spec(cfg))
        loops.append((label, s, Runner(cfg, s)))
    ids = Identifications(config, config["_source"]) if any(x["kind"] == "identified" for x in config["setups"]) \
        else None
    return _draws(config, loops, ids, seeds, Path(config["_source"]).stem)


def _merge(chunks: list) -> tuple[dict, dict]:
    failed = [c["error"] for c in chunks if isinstance(c, dict)]
    if failed:
        raise FrameworkError(f"before_after: a task of draws failed: {failed[0]}")
    first_rows, first_bad = chunks[0]
    rows = {label: {n: [r for chunk, _ in chunks for r in chunk[label][n]] for n in v} for label, v in first_rows.items()}
    return rows, {label: {n: sum(bad[label][n] for _, bad in chunks) for n in v} for label, v in first_bad.items()}


def _feedback_summary(config: dict, cfg: dict, rows: dict, bad: dict, stem: str, label: str | None) -> dict:
    """One feedback setup's part of the summary: what the controllers saw, every setup's statistics, and the true
    model's filter's NEES in band (the fraction of its steps, pooled over the draws; None without a NEES)."""
    specs = {x["name"]: x for x in config["setups"]}
    refs = references(cfg)
    reference_of = {n: names["nominal"] for names in refs.values() for n in names.values()}
    reference_of.update({x["name"]: refs[_control(cfg, x)]["nominal"] if x["kind"] == "identified" else "nominal"
                         for x in config["setups"]})
    controllers, study = {spec["name"]: spec for spec in _specs(cfg)}, base_spec(cfg)
    setups = {n: {**_describe(study, specs.get(n), controllers[n]), **_statistics(r, rows[reference_of[n]], bad[n])}
              for n, r in rows.items()}
    for n, v in setups.items():
        say(f"[{stem}]{'' if label is None else ' ' + label} {n:>24}: peak position error median "
            f"{v['max_position_error_m']['median']:.3g} m, p95 {v['max_position_error_m']['p95']:.3g} m; ratio to "
            f"nominal {v['ratio_to_nominal']['median']:.3g}")
    fb = cfg["feedback"]
    true = rows["true"]
    steps = sum(r.get("nees_steps", 0.0) for r in true)
    return {"suite": fb["suite"], "estimator": fb["estimator"]["type"], "delay_s": fb["delay_s"],
            "rate_hz": fb["rate_hz"] or cfg["control"]["rate_hz"], "noise_scale": fb["noise_scale"],
            "torque_sigma": fb["torque_sigma"],
            "nees_in_band_fraction": sum(r.get("nees_in_band", 0.0) for r in true) / steps if steps else None,
            "setups": setups}


def run(config: dict, executor=None) -> BeforeAfterResult:
    """The study; ``executor(task, calls)`` (the runner's, on local processes or Dask) runs chunks of draws in
    parallel, each reproducible from its seeds; without one, every draw here in turn."""
    start = time.perf_counter()
    where = config["_source"]
    stem = Path(where).stem
    names = [x["name"] for x in config["setups"]]
    reserved = {n for refs in references(config).values() for n in refs.values()}
    if not names or len(set(names)) != len(names) or reserved & set(names):
        raise ConfigError(f"{where} key 'setups': need at least one, with distinct names other than the references' "
                          f"({', '.join(sorted(reserved))}) (got {names})")
    labels = [f["name"] for f in config.get("feedbacks") or []]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"{where} key 'feedbacks': their names must be distinct (got {labels})")
    first, count = config["draws"]["first_seed"], config["draws"]["count"]
    runs = (len(config["setups"]) + 2) * max(len(labels), 1)  # the setups and the two references
    check_memory(count * (36.0 + runs * (len(MEASURES) * 32.0 + 64)), f"{count:g} draws x {runs} runs' error "
                 "measures", f"{where} [draws] key 'count'")
    seeds = list(range(first, first + count))
    for _, cfg in feedback_views(config):
        control.setup(base_spec(cfg))  # config errors before any task
    if any(x["kind"] == "identified" for x in config["setups"]):
        identification_config(config, where)
    if executor is None:
        rows, bad = draw_chunk(config, seeds)
    else:
        chunks = _chunks(seeds, config["draws"])
        progress = Progress(len(seeds), f"[{stem}] identify, inject, control")  # the chunks' own lines are off
        rows, bad = _merge(executor(draw_chunk, [(config, chunk) for chunk in chunks], progress,
                                    [len(chunk) for chunk in chunks]))
    views = feedback_views(config)
    parts = {label: _feedback_summary(config, cfg, rows[label], bad[label], stem, label) for label, cfg in views}
    samples = {label: {n: {m: [row[m] for row in r] for m in MEASURES} for n, r in rows[label].items()}
               for label, _ in views}
    common = dict(title=config["title"] or DESCRIPTION, draws=len(seeds), first_seed=seeds[0],
                  loop=config["simulation"]["loop"], run_time_s=time.perf_counter() - start)
    if labels:
        return BeforeAfterResult(**common, feedback=parts, setups={}, samples=samples)
    part = parts[None]
    return BeforeAfterResult(**common, feedback={k: part[k] for k in ("suite", "estimator", "delay_s", "rate_hz",
                                                                      "noise_scale")},
                             setups=part["setups"], samples=samples[None])


def _chunks(seeds: list[int], cfg: dict) -> list[list[int]]:
    """At most ``chunks`` tasks of whole blocks of :data:`BATCH` draws (a block's runs of one model share their EKF
    covariance: the numbers do not depend on the tasks)."""
    size = BATCH * max(1, -(-len(seeds) // (max(1, cfg["chunks"]) * BATCH)))
    return [seeds[k : k + size] for k in range(0, len(seeds), size)]


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Per measure (panel) and setup (line): the median over the draws, and the median ratio to nominal."""
    out = {}
    for label, setups in feedback_setups(summary).items():
        prefix = "" if label is None else f"{label}: "
        for name, v in setups.items():
            out[("median peak position error [m]", prefix + name)] = v["max_position_error_m"]["median"]
            out[("p95 peak position error [m]", prefix + name)] = v["max_position_error_m"]["p95"]
            out[("median peak orientation error [rad]", prefix + name)] = v["max_orientation_error_rad"]["median"]
            out[("median ratio to nominal", prefix + name)] = v["ratio_to_nominal"]["median"]
    return out


def feedback_setups(summary: dict) -> dict:
    """The setups of a summary per feedback setup: ``{name: setups}`` with ``[[feedbacks]]``, else ``{None:
    setups}``."""
    if summary["setups"] or not all(isinstance(v, dict) and "setups" in v for v in summary["feedback"].values()):
        return {None: summary["setups"]}
    return {name: v["setups"] for name, v in summary["feedback"].items()}
