"""Online identification through the loop's state estimator (the online RAC and the EKF's learning filter): on the
spacecraft suite's noisy readings its estimate of the payload is far closer to the truth than the standard-error-
gated least squares of the adaptive RAC on the same loop's states (the errors-in-variables bias of tests/
test_adaptive.py), its consistency test tells whether to trust it, and a model the readings contradict does not stay
in the loop."""

import math

import numpy as np
import pytest

from controllers.adaptive import AdaptiveRAC
from controllers.closed_loop import runs
from controllers.ekf import TRUSTED, Identified
from controllers.feedback import suite
from controllers.gains import pole_placement
from controllers.online import OnlineRAC, physical_inertia
from controllers.paths import StraightLinePath
from framework.inertia import is_physical, theta_of_phi

from conftest import OBJECT

GAINS = pole_placement(4.0, 1.0)
FEEDBACK = dict(estimator="ekf", torque_sigma=1.0, ekf={"model_sigma": 10.0, "substeps": 1})


@pytest.fixture(scope="module")
def task(paper_loaded):
    x0 = paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90]))
    p0, R0 = paper_loaded.hand_pose(x0)
    return x0, StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)


class Listener(OnlineRAC):
    """The online RAC that keeps what it is offered and adopts nothing (its model stays nominal)."""

    def adopt(self, t, estimate):
        self.fed, self.offered = True, estimate
        return None


def test_the_learner_is_less_biased_than_gated_least_squares_and_says_how_far_to_trust_it(paper, paper_loaded,
                                                                                         task):
    x0, path = task
    learners = [Listener(paper, path, GAINS, "link6") for _ in range(2)]
    least = [AdaptiveRAC(paper, path, GAINS, "link6", max_relative_std=math.inf, update_rate_hz=1e-9)
             for _ in range(2)]  # its least squares on the loop's states, never injected
    done = runs(paper_loaded, learners + least, x0, 4.0, 100.0, suite("spacecraft", **FEEDBACK), "compiled",
                [0, 1, 0, 1], dt=0.01)  # over the 4 s path (6 s: the same margins, 1.9 times the CPU)
    assert all(r.ok for r in done)
    for learner, ls in zip(learners, least):
        mass = learner.offered.theta[0]
        ls_mass = theta_of_phi(ls.estimator.solve().phi)[0]
        assert abs(mass - OBJECT["mass"]) < 0.6 * OBJECT["mass"]  # 56 and 74 kg measured (105 kg): biased, not wild
        assert abs(ls_mass - OBJECT["mass"]) > 10 * OBJECT["mass"]  # 2.6e3 and 1.1e4 kg: the regressor's noise
        assert learner.offered.ratio > TRUSTED  # 6.1 and 1.6 measured (1.5 and 5.4 by 6 s): its model does not yet
        #                                         explain the readings


def test_an_injected_model_the_readings_contradict_goes(paper, task):
    """After an injection, the run's own filter doubting the injected model for REVERT_S brings the prior back,
    for good; an estimate that passes every test is injected made physical."""
    x0, path = task
    c = OnlineRAC(paper, path, GAINS, "link6")
    c.reset(0.0, x0)
    theta = np.r_[OBJECT["mass"], OBJECT["com"], 10.22, 0.0, 0.0, -1.0, 0.0, 13.67]  # I22 < 0: not physical
    tiny = np.diag(np.full(10, 1e-6))
    doubted, trusted = 10.0, 1.0
    taken = [c.adopt(t, Identified(theta, tiny, trusted, doubted)) for t in np.arange(0.0, 0.61, 0.01)]
    first = next(k for k, v in enumerate(taken) if v is not None)
    assert first == 50  # settled over SETTLE_S = 0.5 s
    assert c.model.inertial("link6").mass == OBJECT["mass"] and is_physical(taken[first])
    assert c.projections == 1 and np.allclose(physical_inertia(theta).mass, OBJECT["mass"])
    after = [c.adopt(0.6 + t, Identified(theta, tiny, trusted, doubted)) for t in np.arange(0.01, 0.2, 0.01)]
    back = next(v for v in after if v is not None)
    assert back[0] == paper.inertial("link6").mass and c.model is c.prior and c.reverted
    assert all(c.adopt(1.0 + t, Identified(theta, tiny, trusted, doubted)) is None for t in np.arange(0, 1, 0.1))


def test_it_refuses_what_is_not_determined_or_lighter_than_the_link(paper, task):
    x0, path = task
    c = OnlineRAC(paper, path, GAINS, "link6")
    c.reset(0.0, x0)
    theta = np.r_[OBJECT["mass"], OBJECT["com"], 10.22, 0.0, 0.0, 13.22, 0.0, 13.67]
    wide = np.diag(np.r_[(0.2 * OBJECT["mass"]) ** 2, np.full(9, 1e-6)])  # the mass to 20 %
    light = np.r_[1.0, theta[1:]]
    for t in np.arange(0.0, 1.0, 0.01):
        assert c.adopt(t, Identified(theta, wide, 1.0, 10.0)) is None
        assert c.adopt(t, Identified(light, np.diag(np.full(10, 1e-6)), 1.0, 10.0)) is None
        assert c.adopt(t, Identified(theta, np.diag(np.full(10, 1e-6)), 10.0, 10.0)) is None  # not consistent
    assert c.updates == 0 and c.model is c.prior
