"""The identification estimators: one registry of their names and what they are (the labels every study and
report uses).

``paper``, ``wls``, ``iv`` and ``tls`` are least-squares estimators of the regressors
(:mod:`framework.identification.regression`: functions obeying :class:`Estimator`); ``ml`` and
``ml_physical`` maximum likelihood (:mod:`framework.identification.likelihood` with the joint motion as
commanded; :mod:`framework.identification.nuisance` with it as a nuisance, for recorded logs).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

from ..registry import Registry


@runtime_checkable
class Estimator(Protocol):
    """What a regression estimator of the identification is (:data:`framework.identification.regression.
    ESTIMATORS`).

    1. A function ``estimate(setup, data, method, shared=None, **options) -> Estimate``: ``setup`` the
       regressors prepared for the trials' record times (:func:`framework.identification.regression.prepare`),
       ``data`` an :class:`~framework.identification.data.IdentificationData` (records, noise model),
       ``method`` ``"MC"`` or ``"EM"``; ``options`` ``parameters``, ``rows``, ``rank_rtol``.
    2. It returns φ = (1/m, a, I#) with its rank, condition and which parameters the data determine (an
       :class:`~framework.identification.estimate.Estimate`), never a silent NaN.
    3. ``shared`` (optional): what several estimators of one draw share (the fitted stacks), computed once.
    """

    def __call__(self, setup, data, method: str, shared=None, **options):
        ...


class Described(NamedTuple):
    """A registered estimator: what it is, in a report's words, and its family."""

    label: str
    family: str  # "least squares" or "likelihood"


ESTIMATORS = Registry("identification estimator", {
    "paper": Described("least squares on the fitted samples (the paper's procedure)", "least squares"),
    "wls": Described("weighted least squares on every fitted sample", "least squares"),
    "iv": Described("instrumental variables (split-sample instruments)", "least squares"),
    "tls": Described("generalized total least squares (propagated noise covariance)", "least squares"),
    "ml": Described("maximum likelihood (output error)", "likelihood"),
    "ml_physical": Described("maximum likelihood, physically consistent", "likelihood"),
}, Estimator)
NUISANCE = ", joint motion as a nuisance"  # what a likelihood estimator of recorded logs adds to its label


def labels(nuisance: bool = False) -> dict[str, str]:
    """Every estimator's label (``nuisance``: those of recorded logs, whose joint motion is estimated too)."""
    return {name: d.label + (NUISANCE if nuisance and d.family == "likelihood" else "")
            for name, d in ESTIMATORS.all().items()}
