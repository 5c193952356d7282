"""Identification data: what the estimators read, whatever produced it.

A dataset is the unknown body's link, its trials (each a name and a :class:`~.sensors.Record` of the
measured signals, optionally the commanded joint motion), the sensors' noise model (per-signal standard
deviations and quantization steps) and, when known, the true body. Simulated trials are one way to build
one (the studies' ``Experiment``); recorded logs are another: :meth:`IdentificationData.from_records`
needs nothing but the records and the noise sigmas.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from ..errors import IdentificationError
from ..inertia import BodyInertia
from .regressors import MEASUREMENTS
from .sensors import Record, add_noise

NOISY = MEASUREMENTS + ("F_B", "N_B")  # the signals with noise of their own (the impulse's is the wrench's, integrated)


def _levels(values: dict | None, what: str) -> dict[str, float]:
    out = {}
    for name, value in (values or {}).items():
        if name not in NOISY:
            raise IdentificationError(f"noise {what}: unknown signal {name!r} (signals: {', '.join(NOISY)})")
        value = float(value)
        if not (np.isfinite(value) and value >= 0):
            raise IdentificationError(f"noise {what} of {name!r} must be finite and non-negative, got {value}")
        out[name] = value
    return out


@dataclass(frozen=True)
class NoiseModel:
    """Independent white Gaussian noise per signal (standard deviation ``sigma[name]``, SI units) and
    quantization (step ``quantum[name]``); signals not named have none. Names: those of
    :data:`~.regressors.MEASUREMENTS` and the thrusters' commanded wrench ``F_B``, ``N_B``."""

    sigma: dict = field(default_factory=dict)
    quantum: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "sigma", _levels(self.sigma, "sigma"))
        object.__setattr__(self, "quantum", _levels(self.quantum, "quantum"))

    @property
    def noisy(self) -> bool:
        return any(v > 0 for v in self.sigma.values()) or any(v > 0 for v in self.quantum.values())

    def variance(self, name: str) -> float:
        """The variance of one signal's error: ``sigma^2`` plus a quantization step ``q`` as ``q^2 / 12``."""
        return self.sigma.get(name, 0.0) ** 2 + self.quantum.get(name, 0.0) ** 2 / 12.0


@dataclass(frozen=True)
class TrialData:
    """One trial: its ``name``, its ``record`` and, if known, the commanded joint ``motion``
    (``motion(t) -> (q, q̇, q̈)``; the likelihood's model is driven by it)."""

    name: str
    record: Record
    motion: Callable | None = None


@dataclass(frozen=True)
class IdentificationData:
    """The trials of one identification of the body carrying ``link``, their noise model and, if known,
    the ``truth``."""

    link: str
    trials: tuple
    noise: NoiseModel
    truth: BodyInertia | None = None

    def __post_init__(self):
        object.__setattr__(self, "trials", tuple(self.trials))
        names = [t.name for t in self.trials]
        if not names:
            raise IdentificationError("identification data need at least one trial")
        if len(set(names)) != len(names):
            raise IdentificationError(f"trial names must be unique, got {names}")
        for trial in self.trials:
            _check_record(trial)

    @classmethod
    def from_records(cls, link: str, records, sigma: dict, names=None, quantum: dict | None = None,
                     motions=None, truth: BodyInertia | None = None) -> "IdentificationData":
        """A dataset from plain records (one per trial) and the noise sigmas of their signals; ``names``
        default to ``trial 1``, ``trial 2``, ...; ``motions`` (one per trial, or None) are the commanded
        joint motions."""
        records = list(records)
        names = [f"trial {k + 1}" for k in range(len(records))] if names is None else list(names)
        motions = [None] * len(records) if motions is None else list(motions)
        if not len(names) == len(motions) == len(records):
            raise IdentificationError(f"{len(records)} records, {len(names)} names and {len(motions)} motions")
        trials = [TrialData(n, r, m) for n, r, m in zip(names, records, motions)]
        return cls(link, trials, NoiseModel(sigma, quantum or {}), truth)

    @property
    def names(self) -> list[str]:
        return [t.name for t in self.trials]

    @property
    def records(self) -> list[Record]:
        return [t.record for t in self.trials]

    def subset(self, indices) -> "IdentificationData":
        """The trials at ``indices``, in that order."""
        return replace(self, trials=tuple(self.trials[k] for k in indices))

    def with_noise(self, noise: NoiseModel) -> "IdentificationData":
        """The same records, described by another noise model."""
        return replace(self, noise=noise)

    def with_records(self, records, noise: NoiseModel | None = None) -> "IdentificationData":
        """Other records of the same trials (same names and motions), e.g. a noise draw."""
        records = list(records)
        if len(records) != len(self.trials):
            raise IdentificationError(f"{len(records)} records for {len(self.trials)} trials")
        trials = tuple(replace(t, record=r) for t, r in zip(self.trials, records))
        return replace(self, trials=trials, noise=self.noise if noise is None else noise)

    def drawn(self, seed: int, noise: NoiseModel | None = None) -> "IdentificationData":
        """A simulated noise draw of exact data: trial ``k``'s record gets the noise of ``noise`` (default:
        the dataset's own model) from ``np.random.default_rng([seed, k])``; the result carries that model."""
        noise = self.noise if noise is None else noise
        records = [add_noise(t.record, noise.sigma, np.random.default_rng([seed, k]), noise.quantum)
                   for k, t in enumerate(self.trials)]
        return self.with_records(records, noise)


def _check_record(trial: TrialData) -> None:
    t = np.asarray(trial.record.t)
    if t.ndim != 1 or len(t) < 1 or np.any(np.diff(t) <= 0):
        raise IdentificationError(f"trial {trial.name!r}: the record's times must be increasing")
    short = [name for name, v in trial.record.signals.items() if len(v) != len(t)]
    if short:
        raise IdentificationError(f"trial {trial.name!r}: the signals {short} do not have one row per instant "
                                  f"({len(t)})")


def check_link(regressors, data: IdentificationData) -> None:
    """Refuse data of another unknown body than the one ``regressors`` (or a signal model) are built for."""
    if regressors.link != data.link:
        raise IdentificationError(f"the data identify {data.link!r}, the regressors are built for "
                                  f"{regressors.link!r}")
