"""The identification's experiment, below the study layer: the trials of an identification spec simulated
once on the true robot, and how they are sensed (the exact dataset, its noise draws) and solved by the paper's
least squares. Built by the identification study kinds (``identification``, ``estimators``, ``excitation``,
``before_after``) from their spec (:func:`framework.config.spec_of`), never from a config dict.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..budget import check_memory
from ..config import spec_dict
from ..errors import ConfigError, IdentificationError, ModelError
from ..holds import check_mode
from ..identification import (PARAMETERS, PLANAR_PARAMETERS, PLANAR_ROWS, Camera, IdentificationData, NoiseModel,
                              Regressors, Sampler, Sampling, Trial, TrialData, exact_record, fit_operator,
                              interior_samples, least_squares, phi_of, run_trial)
from ..identification.estimate import least_squares_by_method
from ..identification.logs import log_file_name
from ..identification.regressors import measurement_size
from ..identification.trials import limit_violation, record_times
from ..inertia import BodyInertia
from ..progress import Progress
from .robots import angles_rad, robot_of


class Experiment:
    """The trials of a config, simulated once on the true robot, and how they are sensed: the exact
    dataset (``data``), its noise draws (:meth:`draw`) and the paper's least squares on them."""

    def __init__(self, spec, trials: list[Trial] | None = None, label: str | None = None):
        """``spec``: the identification spec (the checked config of an identification study, or of a study
        that identifies alike, as a frozen dataclass: :func:`framework.config.spec_of`); ``trials`` replaces
        the spec's own (e.g. designed ones); ``label`` prefixes progress lines (default: the config file's
        name)."""
        where = self.where = spec.source
        self.label = Path(where).stem if label is None else label
        known, loaded = robot_of(spec.robot, where)
        self.plant = loaded or known
        self._identify(spec.identify, known, where)
        self._sensing(spec, where)
        self.trials = self._trials(spec, where) if trials is None else list(trials)
        self.names = [t.name for t in self.trials]
        self._check_memory(spec, where)  # first: the limit check samples the motions at the record rate
        if getattr(getattr(spec, "limits", None), "check", None) != "ignore":
            self._check_limits(where)
        if self.planar:
            self._check_planar(spec.identify.link, where)
        times = [record_times(t, self.sensors["rate_hz"]) for t in self.trials]  # the fits checked before simulating
        try:
            self._sampling(times)
        except IdentificationError as exc:
            raise ConfigError(f"{where} [preprocess] key 'degree': {exc}") from None
        self.records = self._simulate(spec.simulation)
        self.data = IdentificationData(self.regressors.link,
                                       [TrialData(t.name, rec, t.motion(self.plant)) for t, (_, rec) in
                                        zip(self.trials, self.records)],
                                       NoiseModel(self.sensors["sigma"], self.sensors["quantum"]),
                                       BodyInertia.of(self.plant.inertial(self.regressors.link)))
        self._draw, self._drawn = None, None

    def _sampling(self, times) -> None:
        """The preprocessing of records at ``times`` (one array per trial)."""
        if self.camera is None:
            self.sampler = Sampler(times, Sampling(self.prep["fit"], self.prep["degree"],
                                                   self.prep["samples_per_trial"]))
        else:  # the camera's records are already the fitted samples
            self._camera_samples = [interior_samples(t[0], t[-1], self.prep["samples_per_trial"]) for t in times]
            self._camera_operators = [[fit_operator(t, self.prep["degree"], ts, d) for d in (0, 1, 2)]
                                      for t, ts in zip(times, self._camera_samples)]
            self.sampler = Sampler(self._camera_samples, Sampling(fit=False, samples_per_trial=None))

    def _identify(self, ident, known, where: str) -> None:
        bad = [m for m in ident.methods if m not in ("MC", "EM")]
        if bad or not ident.methods:
            raise ConfigError(f"{where} [identify] key 'methods': expected a list of 'MC' and/or 'EM', got "
                              f"{list(ident.methods)}")
        self.methods = list(ident.methods)
        self.regressors = Regressors(known, ident.link)
        body = self.plant.inertial(ident.link)
        self.truth = phi_of(body.mass, body.com, body.inertia)
        self.planar = ident.parameters == "planar"
        self.parameters = PLANAR_PARAMETERS if self.planar else PARAMETERS
        self.rows = PLANAR_ROWS if self.planar else None
        self.rank_rtol = ident.rank_rtol

    def _sensing(self, spec, where: str) -> None:
        """``sensors``: the suite, rate, seed and noise (sigma scaled, quantum; a study without a key: none), and
        ``prep``: the preprocessing, as this experiment's own dicts."""
        s = spec.sensors
        scale = s.noise_scale
        self.sensors = {"suite": s.suite, "rate_hz": s.rate_hz, "seed": s.seed, "noise_scale": scale,
                        "sigma": {k: (v or 0.0) * scale for k, v in spec_dict(s.sigma).items()},
                        "quantum": {k: v or 0.0 for k, v in spec_dict(s.quantum).items()},
                        "camera": spec_dict(s.camera)}
        marker = (self.sensors["camera"].get("marker_sigma") or 0.0) * scale
        for name, value in [*self.sensors["sigma"].items(), ("camera.marker_sigma", marker)]:
            if not np.isfinite(value * value):  # its variance: what every estimator and draw uses
                raise ConfigError(f"{where} [sensors] key 'noise_scale': {scale:g} times sigma.{name} is {value:g}, "
                                  "whose variance is beyond the floating-point numbers")
        self.prep = spec_dict(spec.preprocess)
        self.camera = None
        if self.sensors["suite"] == "camera":
            if self.prep["fit"] is False:
                raise ConfigError(f"{where} [preprocess] key 'fit': the camera suite needs fitted curves (rates come "
                                  "from differentiating them)")
            c = self.sensors["camera"]
            self.camera = Camera(self.sensors["rate_hz"], c["marker_sigma"] * scale, c["baseline"], c["encoder_step"])
        if self.prep["fit"] is None:
            self.prep["fit"] = self.noisy  # exact signals need no smoothing, and a fit would only bias them

    def _check_memory(self, spec, where: str) -> None:
        """Refuse, before simulating, records or Monte Carlo arrays beyond the memory budget."""
        samples = sum(self.sensors["rate_hz"] * t.duration + 2 for t in self.trials)
        n = self.plant.n
        per_sample = 8 * (3 * self.plant.nx + n + measurement_size(n, self.plant.thrusters is not None))  # (record)
        check_memory(2 * samples * per_sample, f"{samples:.3g} record samples of {len(self.trials)} trials",
                     f"{where} [sensors] key 'rate_hz'")
        draws = getattr(getattr(spec, "monte_carlo", None), "draws", 0) or 0
        check_memory(8 * 10 * len(self.methods) * (draws or 0) * 2, f"{draws:.3g} noise draws x 10 parameters",
                     f"{where} [monte_carlo] key 'draws'")

    def _simulate(self, sim) -> list:
        """Every trial on the true robot: ``(trajectory, exact record)`` per trial."""
        progress = Progress(len(self.trials), f"[{self.label}] simulating trials")
        records = []
        for trial in self.trials:
            traj = run_trial(self.plant, trial, self.sensors["rate_hz"], sim.rtol, sim.atol)
            records.append((traj, exact_record(traj)))
            progress.step()
        return records

    def _check_limits(self, where: str) -> None:
        """Refuse a trial that leaves a joint's position or velocity limit of the robot file."""
        for trial in self.trials:
            problem = limit_violation(self.plant, trial, self.sensors["rate_hz"])
            if problem is not None:
                raise ConfigError(f"{where} [[trials]] {problem} (the robot file's <limit>; [limits] check = "
                                  "\"ignore\" runs it anyway)")

    def _check_planar(self, link: str, where: str) -> None:
        """The planar equations assume every joint turns about U's z axis (the plane's normal) in every trial."""
        u = self.plant.description.body_index(link)
        for trial in self.trials:
            x = self.plant.rest_state(np.asarray(trial.q0))
            R, _ = self.plant.link_poses(x)
            J, _ = self.plant.fixed_base_jacobian(x)
            normal = R[u][:, 2]
            axes = J[3:].T
            off = [self.plant.joint_names[j] for j, a in enumerate(axes)
                   if np.linalg.norm(a) > 0 and np.linalg.norm(np.cross(a, normal)) > 1e-9]
            if off:
                raise ConfigError(f"{where} [identify] key 'parameters': 'planar' needs every joint axis along the "
                                  f"unknown body's z axis; in trial {trial.name!r} {', '.join(off)} are not")

    def _trials(self, spec, where) -> list[Trial]:
        defaults = spec.trial_defaults
        trials = []
        for k, item in enumerate(spec.trials):
            here = f"{where} [[trials]] #{k + 1} ({item.name!r})"
            if sum(getattr(item, key) is not None for key in ("joint", "joints", "series")) != 1:
                raise ConfigError(f"{here}: give exactly one of 'joint', 'joints' or 'series'")
            series = self._series(item.series, here) if item.series is not None else {}
            joints = [item.joint] if item.joint is not None else list(item.joints or [])
            amplitudes = list(item.amplitudes or [defaults.amplitude] * len(joints))
            if len(amplitudes) != len(joints):
                raise ConfigError(f"{here} key 'amplitudes': {len(amplitudes)} values for {len(joints)} joints")
            for joint in joints:
                if joint not in self.plant.joint_names:
                    raise ConfigError(f"{here}: no joint named {joint!r} in {self.plant.name} "
                                      f"(joints: {', '.join(self.plant.joint_names)})")
            q0 = item.q0_deg if item.q0_deg is not None else defaults.q0_deg
            duration = item.duration if item.duration is not None else defaults.duration
            if not duration > 0:
                raise ConfigError(f"{here} key 'duration': a trial needs a positive duration, got {duration}")
            base = getattr(item, "base", None) or getattr(defaults, "base", None) or "free_floating"
            try:
                check_mode(self.plant, base, f"{here} key 'base'")
            except ModelError as exc:
                raise ConfigError(str(exc)) from None
            driven = [w for w in [*joints, *series] if w in self.plant.actuators.wheels]
            if driven and base != "free_floating":
                raise ConfigError(f"{here}: drives the reaction wheel {driven[0]!r}, which holds the base in {base!r}")
            trials.append(Trial(item.name, tuple(angles_rad(q0, self.plant, f"{here} key 'q0_deg'")),
                                dict(zip(joints, amplitudes)), duration, series, base))
        names = [t.name for t in trials]
        if len(set(names)) != len(names):
            raise ConfigError(f"{where} [[trials]]: trial names must be unique, got {names}")
        if any(not name.strip() for name in names):
            raise ConfigError(f"{where} [[trials]] #{names.index(next(n for n in names if not n.strip())) + 1} key "
                              "'name': empty; a trial needs a name (its label in tables and its log file's name)")
        if getattr(getattr(spec, "output", None), "records", None):
            files = {}
            for name in names:  # one log file per trial, also where the file system ignores case
                other = files.setdefault(log_file_name(name).lower(), name)
                if other != name:
                    raise ConfigError(f"{where} [[trials]]: trials {other!r} and {name!r} would share the log file "
                                      f"logs/{log_file_name(name)} ([output] records = true): rename one")
        if not trials:
            raise ConfigError(f"{where}: no [[trials]]: the identification needs at least one motion")
        return trials

    def _series(self, table: dict, here: str) -> dict:
        out = {}
        for joint, rates in table.items():
            if joint not in self.plant.joint_names:
                raise ConfigError(f"{here} key 'series': no joint named {joint!r} in {self.plant.name} "
                                  f"(joints: {', '.join(self.plant.joint_names)})")
            ok = isinstance(rates, (list, tuple)) and rates and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                           and math.isfinite(v) for v in rates)
            if not ok:
                raise ConfigError(f"{here} key 'series.{joint}': expected a non-empty list of finite numbers "
                                  f"(rad/s), got {rates!r}")
            out[joint] = tuple(float(v) for v in rates)
        if not out:
            raise ConfigError(f"{here} key 'series': names no joint")
        return out

    # --- sensing ------------------------------------------------------------------------

    def draw(self, seed: int | None, sigma: dict | None = None) -> IdentificationData:
        """The dataset of one noise draw of every trial (``seed`` None: noise-free; ``sigma`` replaces the
        config's noise). Inertial suite: trial ``k``'s exact record with the noise of
        ``np.random.default_rng([seed, k])``. Camera suite: the tracker's fitted curves at the samples (their
        noise model is empty: the fitted errors are not white). Every estimator of a draw reads this same
        dataset: the current draw is kept, so that it is drawn once (read it, do not modify it)."""
        if seed is None and self.camera is None:  # exact records; ``sigma`` only describes the noise
            return self.data if sigma is None else self.data.with_noise(NoiseModel(sigma, self.sensors["quantum"]))
        sigma = self.sensors["sigma"] if sigma is None else sigma
        key = (seed, tuple(sorted(sigma.items())))
        if self._draw != key:
            self._draw, self._drawn = key, self._make_draw(seed, sigma)
        return self._drawn

    def _make_draw(self, seed: int | None, sigma: dict) -> IdentificationData:
        if self.camera is not None:
            records = []
            for k, (traj, _) in enumerate(self.records):
                rng = None if seed is None else np.random.default_rng([seed, k])
                raw = self.camera.observe(traj, rng)
                records.append(self.camera.record(raw, self._camera_samples[k], self._camera_operators[k]))
            return self.data.with_records(records, NoiseModel())
        return self.data.drawn(seed, NoiseModel(sigma, self.sensors["quantum"]))

    def estimate(self, trials: list[int], method: str, seed: int | None, sigma: dict | None = None,
                 against_noise: bool = False):
        """The paper's least squares on ``trials`` (indices) of the draw ``seed``; ``against_noise``: its rank and
        determined parameters against the noise (:mod:`framework.identification.estimate`; the reported draws)."""
        return self.least_squares(self.draw(seed, sigma).subset(trials), trials, method, against_noise)

    def least_squares(self, data: IdentificationData, trials: list[int], method: str, against_noise: bool = False):
        """The paper's least squares on ``data``: a draw's subset of ``trials`` (indices)."""
        return least_squares(self.regressors, data, method, self.sampler.subset(trials), self.parameters, self.rows,
                             self.rank_rtol, against_noise=against_noise)

    def least_squares_by_method(self, data: IdentificationData, trials: list[int], methods) -> dict:
        """``{method: Estimate}``: :meth:`least_squares` of each of ``methods``, the records sampled once."""
        return least_squares_by_method(self.regressors, data, methods, self.sampler.subset(trials), self.parameters,
                                       self.rows, self.rank_rtol)

    @property
    def noisy(self) -> bool:
        return self.camera is not None or any(v > 0 for v in self.sensors["sigma"].values()) or \
            any(v > 0 for v in self.sensors["quantum"].values())
