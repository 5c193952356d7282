"""Study ``estimators``: how close each estimator comes to the Cramér-Rao bound.

The config is an identification config (robot, unknown link, trials, sensors,
preprocessing) plus ``[estimators]``. The run simulates the trials once, then

* computes the Cramér-Rao bound of the trials for the *MC data* (base
  velocities) and the *EM data* (velocities and accelerations), with the
  joint motion known (it is commanded);
* draws the sensor noise ``monte_carlo.draws`` times and, on each draw's same
  records, runs every estimator for each method's data: the paper's procedure
  (least squares on a few fitted samples), the weighted least squares on all
  fitted samples, instrumental variables, maximum likelihood (output error)
  and its physically consistent form;
* reports each estimator's RMS error per parameter beside the bound, its
  efficiency (RMS / bound) and how often its estimate is not a physical body;
* repeats a shorter Monte Carlo at several noise levels (the error-against-noise figure).

Errors are the relative errors of :func:`framework.inertia.relative_error`: percentages of each parameter's
true value, or, for a parameter whose true value is below a tenth of its group's scale, of that scale (the
distance to the mass centre for a, the largest principal moment for I).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..budget import check_memory
from ..config import Key, check, read_toml
from ..errors import ConfigError, IdentificationError
from ..identification import likelihood as lk
from ..identification import regression
from ..identification.registry import labels
from ..inertia import error_scales, is_physical
from ..memo import memo, stored
from ..progress import Progress, say
from . import identification as ident
from .result import StudyResult

DESCRIPTION = "identification estimators against the Cramér-Rao bound (Monte Carlo)"

ESTIMATORS = labels()  # the identification estimators' one registry (framework.identification.registry)

def identification_schema(drop: dict) -> dict:
    """The identification study's schema without the keys a likelihood study does not read (so that a
    config giving them is refused, not silently ignored): ``drop`` maps a section to the keys dropped
    from it, or to None to drop the whole section."""
    out = {}
    for section, keys in ident.SCHEMA.items():
        if section in drop and drop[section] is None:
            continue
        out[section] = {k: v for k, v in keys.items() if k not in drop.get(section, ())} if isinstance(keys, dict) \
            else keys
    return out


# the likelihood's weights assume Gaussian noise only (no quantum); the Monte Carlo's seeds replace the single
# draw's (sensors.seed is accepted, so that an identification config's [sensors] reads as it is, and unused)
NOT_READ = {"compare": None, "sequences": None, "output": None, "monte_carlo": ("error_budget",),
            "sensors": ("quantum",)}
SCHEMA = {
    **identification_schema(NOT_READ),
    "estimators": {
        "use": Key("strs", list(ESTIMATORS), doc="estimators to compare: " + ", ".join(ESTIMATORS)),
        "instants": Key("int", 60, doc="instants per trial at which wls, iv and tls evaluate the fitted curves "
                        "(a fit of degree d has d + 1 coefficients per signal: 60 gives the RMS errors of 200 to "
                        "three digits, at a third of the cost)", minimum=2),
        "nodes": Key("int", 40, doc="interpolation nodes per trial (the Gauss nodes of its record's instants) at "
                     "which the likelihood's model is evaluated "
                     "and interpolated to every record instant (doubled until it matches the simulated records "
                     "to 1e-8)", minimum=8),
        "noise_levels": Key("floats", [0.25, 0.5, 1.0, 2.0], doc="noise multiples for the error-against-noise figure "
                            "(positive)", minimum=1e-6),
        "level_draws": Key("int", 40, doc="noise draws per level of that figure (0: no figure)", minimum=0),
    },
}


def config_of(path: Path, where: str) -> dict:
    """The checked config of an estimators study at ``path``, or of an identification study there (its keys this
    study does not read dropped: sequences, compare, output, the error budget; a quantization refused)."""
    data = read_toml(path)
    kind = data.get("study")
    if kind not in ("estimators", "identification"):
        raise ConfigError(f"{where}: {path} is a {kind!r} study; give an estimators or identification study's config "
                          "(its robot, trials, sensors and preprocessing)")
    data = {k: v for k, v in data.items() if k not in ("study", "title", "needs", "name")}
    if kind == "identification":
        sensors = data.get("sensors", {})
        quantum = sensors.get("quantum", {}) if isinstance(sensors, dict) else {}
        if isinstance(quantum, dict) and any(v for v in quantum.values()):
            raise ConfigError(f"{path} [sensors.quantum]: the likelihood estimators assume Gaussian noise: no "
                              "quantization (set it to 0 or drop it)")
        data = _without(data, NOT_READ)
    config = check(data, SCHEMA, str(path), path.parent)
    config["_source"] = str(path)
    return config


def _without(data: dict, drop: dict) -> dict:
    out = {}
    for section, value in data.items():
        if section in drop and drop[section] is None:
            continue
        keys = drop.get(section, ())
        out[section] = {k: v for k, v in value.items() if k not in keys} if isinstance(value, dict) and keys else value
    return out


REGRESSION = {"wls": regression.weighted_all_samples, "iv": regression.instrumental_variables,
              "tls": regression.total_least_squares}


MEMO_BLOCK = 10  # the seeds 10 b .. 10 b + 9 asked together: one memo entry per estimator


class Estimators:
    """Every estimator on one experiment; a draw's dataset is shared by all of them."""

    def __init__(self, exp: ident.Experiment, trials: list[int], names: list[str], nodes: int, instants: int = 60):
        samples = max((len(exp.data.trials[k].record.t) for k in trials), default=0)
        check_memory(8.0 * samples * nodes * 3 * len(trials), f"{nodes} likelihood nodes x {samples} instants x "
                     f"{len(trials)} trials", f"{exp.where} [estimators] key 'nodes'")
        bad = [n for n in names if n not in ESTIMATORS]
        if bad:
            raise ConfigError(f"[estimators] key 'use': unknown estimators {bad} (known: {', '.join(ESTIMATORS)})")
        if exp.camera is not None or exp.planar:
            raise ConfigError("[estimators]: the likelihood estimators need the inertial sensor suite and all ten "
                              "parameters")
        self.exp, self.trials, self.names, self.instants = exp, trials, names, instants
        bases = sorted({exp.trials[k].base for k in trials})
        if len(bases) > 1:
            raise ConfigError(f"[trials]: the likelihood needs one base mode for all trials, got {', '.join(bases)}")
        self.model = lk.signal_model(exp.regressors.robot, exp.regressors.link, bases[0])
        self.truth = lk.theta_of_phi(exp.truth)
        exact = exp.data.subset(trials)
        self.setup = None
        if set(REGRESSION) & set(names):
            if not exp.prep["fit"]:
                raise IdentificationError("the estimators of framework.identification.regression fit the records "
                                          "(preprocess.fit = false is not supported)")
            self.setup = regression.prepare(exp.regressors, exact, exp.prep["degree"], instants)
        # the fewest nodes (from ``nodes``, doubling) at which the interpolated model reproduces the
        # simulator's exact records: the model and its interpolation, checked on every run
        while True:
            self.grids = lk.grids_of(exact, nodes)
            self.nodes, self.agreement = nodes, self._agreement(exact)
            if self.agreement < 1e-8:
                break
            if nodes >= 1024:
                raise IdentificationError(f"the likelihood's model differs from the simulated records by "
                                          f"{self.agreement:.2g} of their peaks even with {nodes} nodes per trial")
            nodes *= 2

    def _agreement(self, exact) -> float:
        """Largest gap between the likelihood's interpolated model (true parameters) and the simulator's
        exact base signals, relative to each signal's peak (over its three components and every trial: a signal
        that one trial leaves at round-off, 1e-19 against 0.1 in the others, is not compared with itself)."""
        predicted = lk.predict(self.model, self.grids, self.truth)
        measured = self.model.measured(exact)
        errors = [np.abs(grid.E @ yn - signals).reshape(-1, 4, 3).max(axis=(0, 2))  # per signal (3-vector)
                  for grid, signals, (yn, _) in zip(self.grids, measured, predicted)]
        peak = np.max([np.abs(signals).reshape(-1, 4, 3).max(axis=(0, 2)) for signals in measured], axis=0)
        return float(np.max(np.array(errors) / np.maximum(peak, 1e-12 * peak.max() + 1e-300)))

    def bound(self, method: str, sigma: dict | None = None, grids=None) -> lk.Bound:
        """The Cramér-Rao bound of the trials (or of ``grids``, a subset) for ``method``'s data."""
        return lk.cramer_rao(self.model, self.grids if grids is None else grids, self.truth,
                             sigma or self.exp.sensors["sigma"], self.model.data[method], self.exp.rank_rtol)

    def starts(self, least_squares: list, datasets: list, channels, others: list | None = None) -> list[np.ndarray]:
        """Where maximum likelihood starts on each dataset: its least-squares estimate, unless the robot file's
        own (nominal) parameters of the link fit the data better, or ``others`` (per dataset, e.g. its estimate
        from the other data kind; None: none) does. (On rich motions the paper's five fitted samples per trial
        can give a negative mass, and Gauss-Newton started there finds the mirror minimum of negative mass.)
        Every candidate's cost in one model call."""
        body = self.exp.regressors.robot.inertial(self.exp.regressors.link)
        nominal = lk.theta_of(body.mass, body.com, body.inertia)
        candidates = [([ls] if np.all(np.isfinite(ls)) and ls[0] > 0 else []) + [nominal] +
                      ([o] if o is not None and np.all(np.isfinite(o)) else [])
                      for ls, o in zip(least_squares, others or [None] * len(least_squares), strict=True)]
        problems = []
        for data, cands in zip(datasets, candidates):
            projected = lk.project_data(self.model, self.grids, data)
            w = self.model.weights(projected.sigma, channels)
            problems += [(projected.weighted(w), w)] * len(cands)
        costs = lk._evaluate_batch(self.model, self.grids, np.vstack([c for cands in candidates for c in cands]),
                                   problems, jacobian=False)
        out, k = [], 0
        for cands in candidates:
            out.append(cands[int(np.argmin(costs[k : k + len(cands)]))])
            k += len(cands)
        return out

    def start(self, least_squares, data, channels) -> np.ndarray:
        """:meth:`starts` of one dataset."""
        return self.starts([least_squares], [data], channels)[0]

    def run(self, method: str, seed: int | None, sigma: dict | None = None) -> dict[str, np.ndarray]:
        """θ of every estimator for one draw."""
        return {name: v[0] for name, v in self.run_many([method], [seed], sigma)[method].items()}

    def run_many(self, methods, seeds, sigma: dict | None = None) -> dict[str, dict[str, np.ndarray]]:
        """``{method: {estimator: θ of every draw (draws, 10)}}`` for the noise draws ``seeds``: each draw's
        records made once for every method, its projection onto the likelihood's nodes once, and the maximum
        likelihood of every draw iterated side by side (:func:`~framework.identification.likelihood.
        maximum_likelihood_many`); each estimate is the one :meth:`run` gives alone (a later method's maximum
        likelihood, started from the earlier one's estimate when that fits better, to its convergence
        tolerance). A draw already run (same
        seed and noise; e.g. the error-against-noise figure's draws at the config's own noise, which are the
        main Monte Carlo's first draws) is not run again."""
        seeds = list(seeds)
        noise = tuple(sorted((sigma or self.exp.sensors["sigma"]).items()))
        known = self.__dict__.setdefault("_memo", {})
        todo = [s for s in seeds if s is None or any((s, noise, m) not in known for m in methods)]
        if todo:
            fresh = self._stored_or_run(methods, todo, sigma, noise)
            for k, seed in enumerate(todo):
                for m in methods:
                    known[(seed, noise, m)] = {n: v[k] for n, v in fresh[m].items()}
        return {m: {n: np.array([known[(s, noise, m)][n] for s in seeds]) for n in self.names} for m in methods}

    def _stored_or_run(self, methods, seeds, sigma, noise) -> dict[str, dict[str, np.ndarray]]:
        """:meth:`_run_many` of ``seeds``, through the disk memo (:mod:`framework.memo`): per block of seeds
        (those of one :data:`MEMO_BLOCK`) and estimator, what any study stored for the same experiment
        (:meth:`fingerprint`), methods and noise is read; the blocks missing an estimator are run in one batch
        and stored. (A draw's estimates are the same bits whatever else its batch holds: tests/test_memo.py.)"""
        if None in seeds:  # (the exact, noise-free data)
            return self._run_many(methods, seeds, sigma)
        blocks: dict[int, list] = {}
        for s in sorted(set(seeds)):  # (a block's entry holds its seeds in order, whatever order they were asked in)
            blocks.setdefault(s // MEMO_BLOCK, []).append(s)
        base = {"experiment": self.fingerprint(), "methods": list(methods), "noise": [list(p) for p in noise]}
        keys = {(b, n): {**base, "seeds": block, "estimator": n} for b, block in blocks.items() for n in self.names}
        found = {bn: stored("estimates", key) for bn, key in keys.items()}
        missing = [b for b in blocks if any(found[(b, n)] is None for n in self.names)]
        if missing:
            fresh = self._run_many(methods, [s for b in missing for s in blocks[b]], sigma)
            start = 0
            for b in missing:
                rows = slice(start, start + len(blocks[b]))
                start = rows.stop
                for n in self.names:
                    found[(b, n)] = memo("estimates", keys[(b, n)], lambda: {m: fresh[m][n][rows] for m in methods})
        at = {s: (b, k) for b, block in blocks.items() for k, s in enumerate(block)}  # seed -> (block, row)
        return {m: {n: np.array([found[at[s][0], n][m][at[s][1]] for s in seeds]) for n in self.names}
                for m in methods}

    def fingerprint(self) -> str:
        """A hash of what this object's estimates of a noise draw depend on besides its seed and the code: the
        trials' exact records and base modes, the noise model, the preprocessing, the unknown link, the
        estimated parameters, the robot file's parameters of the known bodies, the estimators' settings (the
        likelihood's nodes, the regressions' instants)."""
        if "_fingerprint" not in self.__dict__:
            exp, digest = self.exp, hashlib.sha256()
            for k in self.trials:
                record = exp.data.trials[k].record
                digest.update(np.ascontiguousarray(record.t, dtype=float).tobytes())
                for name in sorted(record.signals):
                    digest.update(name.encode())
                    digest.update(np.ascontiguousarray(record.signals[name], dtype=float).tobytes())
            digest.update(np.ascontiguousarray(exp.regressors.robot.params, dtype=float).tobytes())
            sensors = {k: v for k, v in exp.sensors.items() if k != "seed"}  # (the study's own draw's seed)
            digest.update(json.dumps([[exp.trials[k].base for k in self.trials], sensors, exp.prep,
                                      exp.regressors.link, list(exp.parameters), exp.rows, exp.rank_rtol,
                                      self.nodes, self.instants], sort_keys=True, default=str).encode())
            self._fingerprint = digest.hexdigest()
        return self._fingerprint

    def _run_many(self, methods, seeds, sigma: dict | None = None) -> dict[str, dict[str, np.ndarray]]:
        exp = self.exp
        datasets = [exp.draw(seed, sigma).subset(self.trials) for seed in seeds]
        projected = lk.project_datasets(self.model, self.grids, datasets) if self._likelihood else None
        regressions = self._regressions(methods, datasets)
        least_squares = [exp.least_squares_by_method(d, self.trials, methods) for d in datasets]
        out, earlier = {}, None
        for method in methods:
            values: dict[str, list] = {n: [] for n in self.names}
            papers = [lk.theta_of_phi(e[method].phi) for e in least_squares]
            if "paper" in self.names:
                values["paper"] = papers
            values.update(regressions[method])
            if self._likelihood:
                channels = self.model.data[method]
                # a draw's ML estimate from the data kind before (MC) is a start for the next (EM) if it fits
                # better than least squares (it does: 3 Gauss-Newton iterations instead of 7 on the designed trials)
                starts = self.starts(papers, projected, channels, earlier)
                if "ml" in self.names:
                    fits = lk.maximum_likelihood_many(self.model, self.grids, projected, channels, starts)
                    values["ml"] = [f.theta for f in fits]
                    earlier = [f.theta if f.converged else None for f in fits]
                    # a converged physical ML estimate is the physical one's optimum too: started there, the
                    # physical iteration stops at once (it took 2/3 of the excitation's Monte Carlo from LS)
                    starts = [f.theta if f.converged and is_physical(f.theta) else s for f, s in zip(fits, starts)]
                if "ml_physical" in self.names:
                    values["ml_physical"] = [f.theta for f in lk.physical_maximum_likelihood_many(
                        self.model, self.grids, projected, channels, starts)]
            out[method] = {n: np.array(v) for n, v in values.items()}
        return out

    def _regressions(self, methods, datasets) -> dict[str, dict[str, list]]:
        """``{method: {estimator: [θ of each dataset]}}`` of the regression estimators, dataset by dataset (their
        estimates alone, :func:`~framework.identification.regression.estimate_phis`): each dataset's cache shares
        its fitted measurements and its regressors with their Jacobians (one compiled call gives both methods')
        between the methods, and is dropped after them."""
        exp, names = self.exp, [n for n in REGRESSION if n in self.names]
        values = {m: {n: [] for n in names} for m in methods}
        for data in datasets if names else ():
            cache = {} if len(methods) > 1 else None
            for method in methods:
                phis = regression.estimate_phis(self.setup, data, method, names, cache, parameters=exp.parameters,
                                                rows=exp.rows, rank_rtol=exp.rank_rtol)
                for name, phi in phis.items():
                    values[method][name].append(lk.theta_of_phi(phi))
        return values

    @property
    def _likelihood(self) -> bool:
        return "ml" in self.names or "ml_physical" in self.names


def monte_carlo(est: Estimators, seeds, methods, progress, sigma=None, batch: int = 20) -> dict:
    """``{method: {estimator: θ (draws, 10)}}`` over the noise draws ``seeds``, ``batch`` draws at a time."""
    seeds = list(seeds)
    parts = []
    for k in range(0, len(seeds), batch):
        chunk = seeds[k : k + batch]
        parts.append(est.run_many(methods, chunk, sigma))
        progress.step(len(chunk) * len(methods))
    return {m: {n: np.concatenate([p[m][n] for p in parts]) for n in est.names} for m in methods}


def statistics(draws: np.ndarray, truth: np.ndarray, bound: lk.Bound) -> dict:
    scale = error_scales(truth)
    err = draws - truth
    rms = 100 * np.sqrt(np.mean(err**2, axis=0)) / scale
    return {
        "rms_error_percent": dict(zip(lk.THETA, rms.tolist())),
        "bias_percent": dict(zip(lk.THETA, (100 * err.mean(axis=0) / scale).tolist())),
        "rms_over_bound": dict(zip(lk.THETA, (rms / bound.percent).tolist())),
        "physically_inconsistent_draws": int(sum(not is_physical(t) for t in draws)),
    }


@dataclass
class EstimatorsResult(StudyResult):
    """Every estimator on the same noise draws, beside the Cramér-Rao bound.

    ``truth`` and ``scale`` per parameter (θ coordinates, :data:`framework.likelihood.THETA`);
    ``bound.<data>``: the bound's ``std``, ``percent`` (of scale), ``rank``, ``determined`` and
    ``undetermined`` directions; ``monte_carlo.<data>.<estimator>``: its RMS error % and RMS / bound
    per parameter and its physically inconsistent draws; ``best.<data>``: the estimator whose worst
    RMS / bound is smallest; ``noise_levels.<level>.<data>``: the bound and each estimator's RMS error %
    at that multiple of the config's noise.
    """

    robot: str
    unknown_link: str
    truth: dict
    scale: dict
    noise_sigma: dict
    draws: int
    first_seed: int
    samples: int
    estimators: dict
    bound: dict
    monte_carlo: dict
    best: dict
    noise_levels: dict


def _noise_levels(cfg: dict, exp, est, truth, first: int, stem: str) -> dict:
    """The bound and each estimator's RMS error % at each multiple of the config's noise."""
    levels = {}
    if not (cfg["level_draws"] > 0 and cfg["noise_levels"]):
        return levels
    progress = Progress(len(cfg["noise_levels"]) * cfg["level_draws"] * len(exp.methods),
                        f"[{stem}] error against noise level")
    for level in cfg["noise_levels"]:
        sigma = {k: v * level for k, v in exp.sensors["sigma"].items()}
        levels[level] = {}
        draws = monte_carlo(est, range(first, first + cfg["level_draws"]), exp.methods, progress, sigma)
        for m in exp.methods:
            b = est.bound(m, sigma)
            levels[level][m] = {"bound_percent": dict(zip(lk.THETA, b.percent.tolist())),
                                **{n: statistics(v, truth, b)["rms_error_percent"] for n, v in draws[m].items()}}
    return levels


def _experiment(config: dict, stem: str):
    exp = ident.Experiment(ident.experiment_spec(config), label=stem)
    if not exp.noisy:
        raise ConfigError(f"{config['_source']} [sensors.sigma]: the estimators study needs noisy sensors")
    if config["monte_carlo"]["draws"] < 2:
        raise ConfigError(f"{config['_source']} [monte_carlo] key 'draws': the estimators study needs at least 2")
    return exp


def run(config: dict) -> EstimatorsResult:
    stem = Path(config["_source"]).stem
    cfg = config["estimators"]
    exp = _experiment(config, stem)
    est = Estimators(exp, list(range(len(exp.trials))), cfg["use"], cfg["nodes"], cfg["instants"])
    draws, first = config["monte_carlo"]["draws"], config["monte_carlo"]["first_seed"]
    truth, scale = est.truth, error_scales(est.truth)
    total = draws + len(cfg["noise_levels"]) * cfg["level_draws"]
    check_memory(8.0 * 10 * total * len(est.names) * len(exp.methods), f"{total:g} draws x {len(est.names)} "
                 f"estimators x {len(exp.methods)} methods of 10 parameters",
                 f"{config['_source']} [monte_carlo] key 'draws' and [estimators] key 'level_draws'")
    bounds = {m: est.bound(m) for m in exp.methods}
    progress = Progress(draws * len(exp.methods), f"[{stem}] Monte Carlo of {len(est.names)} estimators")
    arrays = monte_carlo(est, range(first, first + draws), exp.methods, progress)
    results = {m: {name: statistics(v, truth, bounds[m]) for name, v in arrays[m].items()} for m in exp.methods}
    levels = _noise_levels(cfg, exp, est, truth, first, stem)
    efficient = {m: _best(results[m], bounds[m]) for m in exp.methods}
    for m, best in efficient.items():
        say(f"[{stem}] {m} data: best estimator {best['estimator']} (worst RMS / bound "
            f"{best['worst_ratio']:.2f} over {draws} draws)")
    return EstimatorsResult(
        robot=exp.plant.name, unknown_link=config["identify"]["link"],
        truth=dict(zip(lk.THETA, truth.tolist())), scale=dict(zip(lk.THETA, scale.tolist())),
        noise_sigma=exp.sensors["sigma"], draws=draws, first_seed=first, samples=bounds[exp.methods[0]].samples,
        estimators={n: ESTIMATORS[n] for n in est.names},
        bound={m: {"std": dict(zip(lk.THETA, b.std.tolist())), "percent": dict(zip(lk.THETA, b.percent.tolist())),
                   "rank": b.rank, "determined": b.determined, "undetermined": b.undetermined}
               for m, b in bounds.items()},
        monte_carlo=results, best=efficient, noise_levels={str(k): v for k, v in levels.items()})


def _best(stats: dict, bound: lk.Bound) -> dict:
    """The estimator whose worst RMS / bound over the determined parameters is smallest."""
    determined = [p for p, d in bound.determined.items() if d]
    worst = {n: max(s["rms_over_bound"][p] for p in determined) for n, s in stats.items()}
    name = min(worst, key=worst.get)
    return {"estimator": name, "worst_ratio": worst[name], "worst_ratio_by_estimator": worst}


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Per parameter (panel) and estimator or bound (line): the RMS error %; undetermined ones left out."""
    out = {}

    def number(v) -> bool:
        return isinstance(v, (int, float)) and math.isfinite(v)

    for m, stats in summary["monte_carlo"].items():
        for name, s in stats.items():
            for p, v in s["rms_error_percent"].items():
                if number(v):
                    out[(f"{p}: RMS error %", f"{m} {name}")] = v
        for p, v in summary["bound"][m]["percent"].items():
            if number(v):
                out[(f"{p}: RMS error %", f"{m} bound")] = v
    return out
