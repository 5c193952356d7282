"""Identification and results from Python: read logs, identify, inject, read a saved study.

The three calls a notebook needs, on the same code the studies run::

    import framework as fw

    robot = fw.load_robot("studies/robots/paper6dof.urdf")
    records = fw.read_logs(["studies/examples/logs/*.csv"], robot)
    estimate = fw.identify(robot, "link6", records, method="MC", estimator="ml")
    body = estimate.body if estimate.is_physical() else estimate.project().body
    identified = robot.with_payload("link6", body)

    result = fw.load_result("results/fig5")
    result.summary["controllers"]["identified"]["max_position_error_m"]
    result.table("errors")          # a pandas DataFrame (pandas: pip install 'ffsr[notebook]')

A record is a :class:`~framework.identification.Record` (times and signals, the layout of
:data:`~framework.identification.MEASUREMENTS`); those read from logs are :class:`LogRecord`, which also say
which signals the file gave and which were derived. An estimate is an
:class:`~framework.identification.Estimate`.
"""

from __future__ import annotations

import csv
import glob
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, IdentificationError, InputError
from .identification import IdentificationData, Record, Regressors, Sampler, Sampling, least_squares
from .identification import likelihood as lk
from .identification import nuisance as nu
from .identification import regression
from .identification.estimate import PARAMETERS, Estimate
from .identification.logs import DEGREE, Log, derived_levels, noise_levels, read_log
from .identification.regressors import MEASUREMENTS
from .inertia import PARAMETER_NAMES, BodyInertia, phi_names, phi_of_theta, theta_of_phi
from .model import Robot, load_robot

ESTIMATORS = ("ls", "wls", "iv", "tls", "ml", "ml_physical")
_REGRESSION = {"wls": regression.weighted_all_samples, "iv": regression.instrumental_variables,
               "tls": regression.total_least_squares}


@dataclass
class LogRecord(Record):
    """A :class:`~framework.identification.Record` read from a log: also its ``path``, the signals the file gave
    (``measured``) and those derived by the degree-``degree`` fit (``derived``), and its ``flags``
    (e.g. ``"base_moving_at_rest"``)."""

    path: str = ""
    measured: tuple = ()
    derived: tuple = ()
    flags: tuple = ()
    degree: int = DEGREE

    @property
    def name(self) -> str:
        """The file's stem: the trial's name."""
        return Path(self.path).stem


def _robot(robot) -> Robot:
    return robot if isinstance(robot, Robot) else load_robot(robot)


def read_logs(patterns, robot, degree: int = DEGREE) -> list[LogRecord]:
    """Read the CSV logs (one per trial) matching ``patterns``.

    Parameters
    ----------
    patterns : str or list of str
        File names or glob patterns (relative to the working folder), in order; a file matched twice is read
        once.
    robot : Robot or path
        The robot the logs are of (its joint names name the joint columns).
    degree : int
        Degree of the polynomial fit that absent rates and accelerations are derived from.

    Returns
    -------
    list of LogRecord
        One record per file, with every signal of the log format (measured or derived).

    Raises
    ------
    ConfigError
        A pattern that matches no file.
    LogError
        A file that is not a valid log (one line naming the file, the row and the column).
    """
    robot = _robot(robot)
    paths: list[Path] = []
    for pattern in [patterns] if isinstance(patterns, (str, Path)) else list(patterns):
        found = sorted(glob.glob(str(pattern)))
        if not found:
            raise ConfigError(f"read_logs: no file matches {str(pattern)!r}")
        paths += [Path(p) for p in found if Path(p) not in paths]
    return [_log_record(read_log(p, robot.joint_names, degree)) for p in paths]


def _log_record(log: Log) -> LogRecord:
    return LogRecord(log.record.t, log.record.signals, log.path, log.measured, log.derived, log.flags, log.degree)


def _logs(records) -> list[Log]:
    """The records as the noise estimators' logs: a plain record's signals all count as measured."""
    out = []
    for k, r in enumerate(records):
        if isinstance(r, LogRecord):
            out.append(Log(r.path, r, r.measured, r.derived, r.flags, r.degree))
        else:
            out.append(Log(f"record {k}", r, tuple(s for s in MEASUREMENTS if s in r.signals), (), (), DEGREE))
    return out


def noise_of(records, noise: dict | None = None, how: str = "differences") -> dict[str, float]:
    """The noise standard deviation of every signal of ``records``: those of ``noise`` as given, the other
    measured signals' estimated from the data (``how``: ``"differences"``, the 4th differences of consecutive
    samples, or ``"fit"``), the derived ones' propagated through their fit."""
    logs = _logs(records)
    given = dict(noise or {})
    unknown = sorted(set(given) - set(MEASUREMENTS))
    if unknown:
        raise InputError(f"identify: noise: unknown signals {unknown} (signals: {', '.join(MEASUREMENTS)})")
    sigma = {**noise_levels(logs, how), **given}
    for name, value in derived_levels(logs, sigma).items():
        sigma.setdefault(name, value)
    return sigma


def identify(robot, link: str, records, method: str = "MC", estimator: str = "ls", noise: dict | None = None, *,
             degree: int = 7, samples_per_trial: int = 5, instants: int = 200, nodes: int = 40,
             rank_rtol: float = 1e-9) -> Estimate:
    """Identify the body carrying ``link`` from ``records`` (one per trial, each starting at rest with zero
    momentum), on the robot file's other bodies.

    Parameters
    ----------
    robot : Robot or path
        The robot: its other bodies are known; ``link``'s parameters there only start maximum likelihood.
    link : str
        The unknown body's link.
    records : list of Record
        The trials' records (:func:`read_logs`, or simulated), every signal of the log format present.
    method : {"MC", "EM"}
        Momentum conservation (base velocities) or the equations of motion (also the base accelerations).
    estimator : {"ls", "wls", "iv", "tls", "ml", "ml_physical"}
        ``ls``: the paper's least squares on ``samples_per_trial`` samples of each record's degree-``degree``
        polynomial fit; ``wls``, ``iv``, ``tls``: weighted least squares, instrumental variables, total least
        squares on the fits at ``instants`` instants per trial; ``ml``: maximum likelihood with the joint motion
        as a nuisance (``nodes`` Chebyshev nodes per trial), ``ml_physical`` the same over physical bodies.
    noise : dict, optional
        Noise standard deviations per signal (SI units); those not given are estimated from the records
        (:func:`noise_of`). ``ls`` does not use them.
    degree, samples_per_trial, instants, nodes, rank_rtol
        The fit's degree, the paper's samples per trial, wls/iv/tls's instants, ML's nodes, the rank threshold.

    Returns
    -------
    Estimate
        ``body`` (a BodyInertia), ``is_physical()``, ``project()``, ``std`` (standard errors: from the residual
        for least squares, the Cramér-Rao bound at the estimate for ML), ``determined`` (per parameter of
        ``phi``, named ``1/m, a1..a3, I11..I33``), ``rank``, ``condition``, ``undetermined`` directions.

    Raises
    ------
    InputError, IdentificationError
        An unknown method or estimator; data that cannot be used (a signal missing, a zero sigma ML needs).
    """
    if method not in lk.DATA:
        raise InputError(f"identify: method must be 'MC' or 'EM', got {method!r}")
    if estimator not in ESTIMATORS:
        raise InputError(f"identify: unknown estimator {estimator!r} (known: {', '.join(ESTIMATORS)})")
    robot = _robot(robot)
    records = [records] if isinstance(records, Record) else list(records)
    if not records:
        raise IdentificationError("identify: no records")
    regressors = Regressors(robot, link)
    names = [getattr(r, "name", "") or f"trial {k + 1}" for k, r in enumerate(records)]
    sigma = {} if estimator == "ls" else noise_of(records, noise)
    data = IdentificationData.from_records(link, records, sigma, names=_unique(names))
    if estimator == "ls":
        sampler = Sampler([r.t for r in records], Sampling(True, degree, samples_per_trial))
        return least_squares(regressors, data, method, sampler, rank_rtol=rank_rtol)
    if estimator in _REGRESSION:
        setup = regression.prepare(regressors, data, degree, instants)
        return _REGRESSION[estimator](setup, data, method, rank_rtol=rank_rtol)
    start = least_squares(regressors, data, method, Sampler([r.t for r in records], Sampling(True, degree)))
    return _likelihood(robot, link, records, data, method, estimator, start, nodes, rank_rtol)


def _unique(names: list[str]) -> list[str]:
    return [n if names.count(n) == 1 else f"{n} ({k + 1})" for k, n in enumerate(names)]


def _likelihood(robot, link, records, data, method, estimator, start: Estimate, nodes, rank_rtol) -> Estimate:
    """Maximum likelihood with the joint motion as a nuisance (the records study's), as an :class:`Estimate`."""
    channels = lk.DATA[method]
    measured = [set(log.measured) for log in _logs(records)]
    joints = tuple(c for c in nu.JOINT_CHANNELS if all(c in m for m in measured))
    model = nu.JointSignalModel(robot, link)
    trials = nu.trials_of(data, robot.n, channels, joints, nodes)
    theta0 = theta_of_phi(start.phi)
    if not (np.all(np.isfinite(theta0)) and theta0[0] > 0):
        body = robot.inertial(link)
        theta0 = BodyInertia(body.mass, body.com, body.inertia).to_theta()
    fit_of = nu.maximum_likelihood if estimator == "ml" else nu.physical_maximum_likelihood
    fit = fit_of(model, trials, data, channels, joints, theta0)
    b = nu.bound(model, trials, fit.joints, fit.theta, data.noise.sigma, channels, joints, rank_rtol)
    phi = phi_of_theta(fit.theta)
    std = {}
    if b.rank == len(PARAMETERS):
        std = {p: float(v / fit.theta[0] ** 2 if k == 0 else v) for k, (p, v) in enumerate(zip(PARAMETERS, b.std))}
    determined = dict(zip(phi_names(PARAMETER_NAMES), (b.determined[n] for n in PARAMETER_NAMES)))
    values = sum(len(r.t) for r in records) * (3 * len(channels) + robot.n * len(joints))
    d = lk.scales(fit.theta)  # the information with the parameters in their scales, as the records study reports it
    singular = np.sqrt(np.abs(np.linalg.eigvalsh(b.fisher * np.outer(d, d))))[::-1]
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    estimate = Estimate(f"{method} {estimator}", phi, tuple(PARAMETERS), b.rank, condition, singular,
                        determined, b.undetermined, float(np.sqrt(max(fit.cost, 0.0) / values)), std,
                        sum(len(r.t) for r in records))
    estimate.problems = [] if estimate.body.is_physical() else ["not a physical body"]
    return estimate


# --- saved results -------------------------------------------------------------------------------------------

@dataclass
class SavedResult:
    """A study's result folder as written by ``ffsr run``: ``summary`` (its ``summary.json``), ``config`` (the
    config it ran, ``config.toml``), ``kind`` and ``title``; ``tables`` and ``figures`` name its files.

    This is what a folder holds, not the study's in-memory result (:class:`~framework.studies.result.StudyResult`:
    its arrays for the figures are not saved)."""

    folder: Path
    summary: dict
    config: dict = field(default_factory=dict)

    @property
    def kind(self) -> str:
        """The study kind (``summary['kind']``)."""
        return self.summary.get("kind", "")

    @property
    def title(self) -> str:
        """The study's title."""
        return self.summary.get("title", "")

    @property
    def tables(self) -> list[str]:
        """The names of its tables (CSV files, without the extension; sub-folders as ``points/000/x``)."""
        return sorted(str(p.relative_to(self.folder).with_suffix("")) for p in self.folder.rglob("*.csv"))

    @property
    def figures(self) -> list[Path]:
        """Its figures (PNG files)."""
        return sorted(self.folder.rglob("*.png"))

    def _csv(self, name: str) -> Path:
        path = self.folder / f"{name}.csv"
        if not path.is_file():
            raise InputError(f"{self.folder}: no table {name!r} (tables: {', '.join(self.tables) or 'none'})")
        return path

    def rows(self, name: str) -> list[dict]:
        """Table ``name`` as a list of rows (dicts of column -> value: numbers as floats, empty cells None)."""
        with self._csv(name).open(newline="") as handle:
            return [{k: _cell(v) for k, v in row.items()} for row in csv.DictReader(handle)]

    def table(self, name: str):
        """Table ``name`` as a ``pandas.DataFrame`` (pandas is optional: ``pip install 'ffsr[notebook]'``;
        :meth:`rows` needs nothing)."""
        try:
            import pandas
        except ImportError:
            raise InputError("SavedResult.table needs pandas (pip install 'ffsr[notebook]'); rows(name) gives the "
                             "same table as a list of dicts without it") from None
        return pandas.read_csv(self._csv(name))


def _cell(text: str):
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        return text


def load_result(folder) -> SavedResult:
    """Read a study's result folder (``results/<study>`` or ``ffsr run --out``).

    Parameters
    ----------
    folder : path
        A folder holding ``summary.json`` (and ``config.toml``, tables, figures).

    Returns
    -------
    SavedResult
        ``summary`` (a dict; non-finite numbers as floats), ``config``, ``kind``, ``title``, ``table(name)``,
        ``rows(name)``, ``tables``, ``figures``.

    Raises
    ------
    ConfigError
        A folder without a readable ``summary.json``.
    """
    folder = Path(folder)
    path = folder / "summary.json"
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{folder}: not a result folder (no summary.json)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read it ({exc})") from None
    if not isinstance(summary, dict):
        raise ConfigError(f"{path}: not a study summary (a JSON object is expected)")
    config = {}
    if (folder / "config.toml").is_file():
        config = tomllib.loads((folder / "config.toml").read_text(encoding="utf-8"))
    return SavedResult(folder, summary, config)
