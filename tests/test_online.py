"""Online identification through the loop's state estimator (the online RAC and the EKF's momentum fit): on the
spacecraft suite's noisy readings its estimate of the payload is close to the truth where the standard-error-gated
least squares of the adaptive RAC on the same loop's states is wild (the errors-in-variables bias of tests/
test_adaptive.py); under Table 3's noise its spread says the data determine nothing; its gate decides what goes
into the loop, and a model the readings contradict does not stay."""

import math

import numpy as np
import pytest

from controllers.adaptive import AdaptiveRAC
from controllers.closed_loop import runs
from controllers.ekf import Identified
from controllers.feedback import suite
from controllers.gains import pole_placement
from controllers.online import GRACE_S, REVERT_S, OnlineRAC, physical_inertia
from controllers.paths import StraightLinePath
from framework.identification.sensors import TABLE3_NOISE
from framework.inertia import is_physical, theta_of_phi

from conftest import OBJECT

GAINS = pole_placement(4.0, 1.0)
FEEDBACK = dict(estimator="ekf", torque_sigma=1.0, ekf={"model_sigma": 10.0, "substeps": 1})


@pytest.fixture(scope="module")
def task(paper_loaded):
    x0 = paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90]))
    p0, R0 = paper_loaded.hand_pose(x0)
    return x0, StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)


class Recorder(OnlineRAC):
    """The online RAC that keeps what it is offered and decides as the online RAC does."""

    def adopt(self, t, estimate):
        self.offered = estimate
        return super().adopt(t, estimate)


class Listener(OnlineRAC):
    """The online RAC that keeps what it is offered and adopts nothing (its model stays nominal)."""

    def adopt(self, t, estimate):
        self.fed, self.offered = True, estimate
        return None


def test_the_learner_is_close_where_gated_least_squares_is_wild_and_says_how_far_to_trust_it(paper, paper_loaded,
                                                                                             task):
    x0, path = task
    learners = [Listener(paper, path, GAINS, "link6") for _ in range(2)]
    least = [AdaptiveRAC(paper, path, GAINS, "link6", max_relative_std=math.inf, update_rate_hz=1e-9)
             for _ in range(2)]  # its least squares on the loop's states, never injected
    done = runs(paper_loaded, learners + least, x0, 3.0, 100.0, suite("spacecraft", **FEEDBACK), "compiled",
                [0, 1, 0, 1], dt=0.01)  # over 3 s of the 4 s path
    noisy = Recorder(paper, path, GAINS, "link6")  # the gate deciding
    done += runs(paper_loaded, [noisy], x0, 3.0, 100.0, suite("inertial", sigma=TABLE3_NOISE, **FEEDBACK), "compiled",
                 [0], dt=0.01)
    assert all(r.ok for r in done)
    for learner, ls in zip(learners, least):
        theta, covariance = learner.offered.theta, learner.offered.covariance * max(learner.offered.ratio, 1.0)
        ls_mass = theta_of_phi(ls.estimator.solve().phi)[0]
        assert abs(theta[0] - OBJECT["mass"]) < 0.01 * OBJECT["mass"]  # 104.87 and 105.03 kg measured (105 kg)
        assert np.abs(theta[1:4] - OBJECT["com"]).max() < 0.01  # m; 2.6 and 1.7 mm measured
        assert np.sqrt(covariance[0, 0]) < 0.01 * OBJECT["mass"]  # it says so: 0.10 and 0.14 kg measured
        assert abs(ls_mass - OBJECT["mass"]) > 10 * OBJECT["mass"]  # 2.7e3 and 6.4e3 kg: the regressor's noise
    assert noisy.updates == 0 and noisy.model is noisy.prior  # Table 3's rates (0.1 rad/s) determine nothing in 3 s
    offered = noisy.offered
    spread = np.sqrt(np.diag(offered.covariance)[1:4] * max(offered.ratio, 1.0))
    assert spread.max() > noisy.max_relative_std * np.linalg.norm(paper.inertial("link6").com), spread  # it says so


def test_an_injected_model_the_readings_contradict_goes(paper, task):
    """An estimate that passes every test is injected made physical; once the run's own filter doubts the injected
    model more than the one it replaced, for REVERT_S after GRACE_S, the prior comes back for good."""
    x0, path = task
    theta = np.r_[OBJECT["mass"], OBJECT["com"], 10.22, 0.0, 0.0, -1.0, 0.0, 13.67]  # I22 < 0: not physical
    tiny = np.diag(np.full(10, 1e-6))
    at = lambda t: round(t, 2)  # noqa: E731
    for later, reverts in ((20.0, True), (5.0, False)):  # the doubt after: above the 10 at the injection, or below
        c = OnlineRAC(paper, path, GAINS, "link6")
        c.reset(0.0, x0)
        taken = [c.adopt(at(t), Identified(theta, tiny, 1.0, 10.0)) for t in np.arange(0.0, 0.505, 0.01)]
        first = next(k for k, v in enumerate(taken) if v is not None)
        assert first == 50  # settled over SETTLE_S = 0.5 s
        assert c.model.inertial("link6").mass == OBJECT["mass"] and is_physical(taken[first])
        assert c.projections == 1 and np.allclose(physical_inertia(theta).mass, OBJECT["mass"])
        after = {at(t): c.adopt(at(t), Identified(theta, tiny, 1.0, later)) for t in np.arange(0.51, 2.0, 0.01)}
        back = [t for t, v in after.items() if v is not None]
        if not reverts:
            assert back == [] and c.model is not c.prior
            continue
        assert back == [at(0.5 + GRACE_S + REVERT_S)]  # doubted from 0.8 s on, for 0.5 s
        assert after[back[0]][0] == paper.inertial("link6").mass and c.model is c.prior and c.reverted
        assert all(c.adopt(2.0 + t, Identified(theta, tiny, 1.0, 1.0)) is None for t in np.arange(0, 1, 0.1))


def test_it_refuses_what_is_not_determined_or_lighter_than_the_link(paper, task):
    """The mass below the link's own, a spread above max_relative_std, or one within it that the fit's ratio widens
    beyond it (residuals larger than the stated errors explain): never injected."""
    x0, path = task
    c = OnlineRAC(paper, path, GAINS, "link6")
    c.reset(0.0, x0)
    theta = np.r_[OBJECT["mass"], OBJECT["com"], 10.22, 0.0, 0.0, 13.22, 0.0, 13.67]
    wide = np.diag(np.r_[(0.2 * OBJECT["mass"]) ** 2, np.full(9, 1e-6)])  # the mass to 20 %
    within = np.diag(np.r_[(0.05 * OBJECT["mass"]) ** 2, np.full(9, 1e-6)])  # to 5 %: 20 % once the ratio's 16 counts
    light = np.r_[1.0, theta[1:]]
    for t in np.arange(0.0, 1.0, 0.01):
        assert c.adopt(t, Identified(theta, wide, 1.0, 10.0)) is None
        assert c.adopt(t, Identified(light, np.diag(np.full(10, 1e-6)), 1.0, 10.0)) is None
        assert c.adopt(t, Identified(theta, within, 16.0, 10.0)) is None
    assert c.updates == 0 and c.model is c.prior
    assert c.adopt(1.0, Identified(theta, within, 1.0, 10.0)) is not None  # the same spread, the ratio 1: it goes in
