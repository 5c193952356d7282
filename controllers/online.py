"""``online``: RAC that identifies its payload online from what the loop's state estimator identifies.

The errors-in-variables problem of the adaptive RAC (:mod:`controllers.adaptive`: least squares on the MC
equations of noisy loop states is biased, and its standard errors do not see the bias) is the state
estimator's to solve: this controller names the link it learns (``identifies``), the loop's estimator fits that
link's parameters to the momentum its state estimates show (the ``ekf``'s momentum fit,
:mod:`controllers.momentum_fit`: the base's linear velocity a nuisance, the other velocities' stated errors the
errors in the variables), and each step the loop hands the controller the estimator's estimate (``adopt``). The
controller injects it into its RAC's model only when it passes these tests:

* the mass is at least the link's own (a grasped object adds mass), and the estimate's mass and mass centre are
  determined: their standard deviations at most ``max_relative_std`` of their scale (the mass; the link's own
  mass centre distance, at least 0.1 m). The standard deviations are the estimator's, times the square root of
  its ``ratio`` where that exceeds 1 (the fit's cost per degree of freedom: residuals larger than the states'
  stated errors explain widen the estimate's spread as much);
* it has settled: the estimate offered :data:`SETTLE_S` before agrees with it to the same fraction;
* it is a physical body the model accepts.

It is injected once: the fit goes on (the estimator's), but the model in force stays, unless it goes for good.

A model injected that the run's own filter then doubts more than the model it replaced (its normalised innovations
squared per degree of freedom, averaged over the last instants, :meth:`controllers.ekf.Filter.track`, above both
those at the injection and ``max_innovation_ratio``) for :data:`REVERT_S`, counted from :data:`GRACE_S` after the
injection, is dropped for good: the prior model comes back. So no estimate stays in the loop that its readings
contradict. (Whether the model in force explains the readings is no test for an injection: a wrong model's filter
in doubt explains them at a ratio of 1.5-3, as a right one's does.)

The inertia goes in with the mass and mass centre whatever its spread (weakly observed: where the data say little,
the fit's estimate stays near where it started), made physical where its estimate is not (:func:`physical_inertia`,
counted). With an estimator that identifies nothing (the kinematic filters) it is the adaptive RAC, its own least
squares gated by their standard errors.
"""

from __future__ import annotations


import numpy as np

from framework.config import Key
from framework.errors import ModelError
from framework.inertia import BodyInertia, is_physical

from .adaptive import AdaptiveGroup, AdaptiveRAC, learn
from .ekf import TRUSTED
from .loop import STEP_FAILURES, PartFailure

SETTLE_S = 0.5  # an estimate is injected only if the one offered this long before agrees with it
REVERT_S = 0.5  # an injected model the readings doubt this long goes, for good (the prior model back) ...
GRACE_S = 0.3  # ... counted from this long after it went in (the filter's state moving onto it, its doubt's memory)

def physical_inertia(theta: np.ndarray) -> BodyInertia:
    """The body of ``theta`` with its inertia made physical where it is not: its second moments about the mass centre
    clipped at zero (the nearest physical inertia in their Frobenius norm; the mass and mass centre kept)."""
    if is_physical(theta):
        return BodyInertia.from_theta(theta)
    body = BodyInertia.from_theta(theta)
    second = 0.5 * np.trace(body.inertia) * np.eye(3) - body.inertia
    values, vectors = np.linalg.eigh(0.5 * (second + second.T))
    second = vectors @ np.diag(np.maximum(values, 1e-6 * max(values.max(), 1e-12))) @ vectors.T
    return BodyInertia(body.mass, body.com, np.trace(second) * np.eye(3) - second)


class OnlineRAC(AdaptiveRAC):
    """The adaptive RAC (:class:`controllers.adaptive.AdaptiveRAC`, its options) fed by the loop's estimator (module
    docstring): ``identifies`` the link, ``adopt(t, estimate)`` the estimator's estimate."""

    OPTIONS = {**AdaptiveRAC.OPTIONS,
               "max_innovation_ratio": Key("float", TRUSTED, minimum=1.0, doc="an injected model goes once the run's "
                                           "own filter's normalised innovations squared, per degree of freedom and "
                                           "averaged over its last instants, exceed this and those of the model it "
                                           "replaced, for REVERT_S (1: the model explains the readings)"),
               "max_relative_std": Key("float", 0.1, minimum=0.0, doc="no update while the mass's or the mass "
                                       "centre's standard deviation exceeds this fraction of its scale (the "
                                       "estimator's covariance; without an identifying estimator, the adaptive "
                                       "RAC's gate on every parameter's standard error)")}

    max_innovation_ratio = TRUSTED

    @classmethod
    def from_config(cls, model, path, options: dict, settings):
        """As the adaptive RAC's, with ``max_innovation_ratio``."""
        out = super().from_config(model, path, options, settings)
        out.max_innovation_ratio = float(options["max_innovation_ratio"])
        return out

    def reset(self, t0: float, x0) -> None:
        super().reset(t0, x0)
        self.fed = False  # whether the loop's estimator identifies the link (then no least squares of its own)
        self.history = []  # the estimates offered over the last SETTLE_S
        self.doubted, self.reverted = None, False  # since when the injected model is doubted; whether it went
        prior = self.prior.inertial(self.link)
        self.prior_mass = float(prior.mass)  # a grasped object adds mass: an estimate below the link's is refused
        self.prior_size = max(float(np.linalg.norm(prior.com)), 0.1)
        self.injected, self.injected_at = False, -np.inf  # at this step; when the model in force went in
        self.before = self.max_innovation_ratio  # the doubt the model in force must not pass (set at the injection)

    @property
    def identifies(self) -> str:
        """The link whose parameters the loop's estimator should estimate (rule 11 of the controller contract)."""
        return self.link

    def adopt(self, t: float, estimate):
        """The estimator's estimate of the link's body (``estimate.theta``: mass, mass centre, inertia about it in
        the link's frame; ``covariance``; ``ratio``, the consistency of the readings with it; ``in_force``, with the
        model held): injected if it passes the module docstring's tests, the prior model back if the one
        injected does not explain the readings. Returns the parameters the model now holds if they changed."""
        self.fed = True
        theta, covariance = np.asarray(estimate.theta, dtype=float), np.asarray(estimate.covariance, dtype=float)
        self.history = [(t, theta)] + [(s, v) for s, v in self.history if s > t - SETTLE_S - 1e-9]
        if self.updates and not self.reverted:  # the model injected must explain the readings, or it goes
            doubted = estimate.in_force > self.before and t >= self.injected_at + GRACE_S - 1e-9
            self.doubted = (self.doubted if self.doubted is not None else t) if doubted else None
            if self.doubted is not None and t - self.doubted >= REVERT_S - 1e-9:
                self.rac.model, self.body, self.reverted = self.prior, BodyInertia.of(self.prior.inertial(self.link)), True
                self.injected = True
                return self.body.to_theta()
            return None
        if self.reverted or not (np.all(np.isfinite(theta)) and theta[0] >= self.prior_mass):
            return None
        spread = np.sqrt(np.maximum(np.diag(covariance), 0.0) * max(float(estimate.ratio), 1.0))
        size = self.prior_size  # the mass centre's scale
        close = lambda a, b: (abs(a[0] - b[0]) <= self.max_relative_std * theta[0] and  # noqa: E731
                              np.abs(a[1:4] - b[1:4]).max() <= self.max_relative_std * size)
        determined = spread[0] <= self.max_relative_std * theta[0] and spread[1:4].max() <= self.max_relative_std * size
        then = self.history[-1]
        if not (determined and then[0] <= t - SETTLE_S + 1e-9 and close(then[1], theta)):
            return None
        body = physical_inertia(theta)
        try:
            model = self.prior.with_payload(self.link, body.mass, body.com, body.inertia)
        except ModelError:
            return None
        self.rac.model, self.projections = model, self.projections + int(not is_physical(theta))
        self.body, self.updates, self.injected, self.injected_at = body, self.updates + 1, True, t
        self.before = max(float(estimate.in_force), self.max_innovation_ratio)  # the doubt the new model must not pass
        return body.to_theta()

    @classmethod
    def group(cls, controllers: list) -> "OnlineGroup":
        return OnlineGroup(controllers)


class OnlineGroup(AdaptiveGroup):
    """Online RACs of runs side by side: those the estimator feeds keep their adopted models, the others learn by
    their own least squares (:func:`controllers.adaptive.learn`); the RAC commands as the adaptive group's."""

    def step(self, t: float, X: np.ndarray, rows: list[int]) -> list:
        own = [k for k in rows if not self.controllers[k].fed]
        learned = {}
        if own:
            try:
                learned = dict(zip(own, learn([self.controllers[k] for k in own], t, X[own])))
            except STEP_FAILURES as exc:
                return [PartFailure(f"controller OnlineRAC at t = {t:.6g} s: {type(exc).__name__}: {exc}")
                        for _ in rows]
        for k in rows:
            c = self.controllers[k]
            if k not in learned:
                learned[k] = {"updated": float(c.injected), **c.payload()}
                c.injected = False
        return self.commands(t, X, rows, [learned[k] for k in rows])
