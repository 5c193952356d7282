"""The momentum fit (controllers/momentum_fit.py): a body's ten parameters from states whose base linear velocity
is unknown. Exact states give the body exactly, on generated robots (skewed axes, full inertias, trees) as on the
paper's; states with white errors of the stated variances give a cost per degree of freedom near 1 and an estimate
within its standard deviations; states that jumped at a few instants are left out."""

import numpy as np
import pytest

import framework as fw
from controllers.momentum_fit import MomentumFit
from framework.inertia import BodyInertia
from framework.layout import StateLayout
from framework.zoo import specimen

from conftest import OBJECT

T_END, DT = 3.0, 0.01


def motion(plant, x0, seed: int):
    """States of ``plant`` moving freely from rest under smooth joint torques (each a sum of two sines)."""
    rng = np.random.default_rng(seed)
    a, w = rng.uniform(-20.0, 20.0, (2, plant.n)), rng.uniform(0.5, 2.0, (2, plant.n))
    torque = lambda t, x: a[0] * np.sin(w[0] * t) + a[1] * np.sin(w[1] * t + 1.0)  # noqa: E731
    return fw.simulate(plant, x0, T_END, torque, dt=DT).x


def fitted(model, link: str, X: np.ndarray, variances: np.ndarray) -> MomentumFit:
    """The fit of ``link``'s body from states ``X`` (K, nx), one instant at a time, refitted every 0.2 s."""
    fit = MomentumFit(model, link, 1)
    for k, x in enumerate(X):
        fit.add(x[None, :], variances[k][None, :])
        if (k + 1) % 20 == 0:
            fit.fit()
    fit.fit()
    return fit


def rates(plant) -> tuple[slice, slice]:
    view = StateLayout(plant.n)
    return view.w_B, view.qd


@pytest.mark.parametrize("seed,joints,tree", [(3, 4, False), (5, 5, True)])
def test_exact_states_give_the_body_exactly_on_generated_robots(seed, joints, tree, monkeypatch):
    monkeypatch.setenv("FFSR_JIT", "0")  # its robots are its own: CasADi's interpreter (tests/test_dynamics_oracle.py)
    zoo = specimen(seed, joints, tree)
    robot, plant = zoo.robot(), zoo.plant()
    link = zoo.payload["link"]
    X = motion(plant, zoo.start(plant), seed)
    fit = fitted(robot, link, X, np.full((len(X), 3 + plant.n), 1e-12))
    truth = BodyInertia.of(plant.inertial(link)).to_theta()
    assert np.abs(fit.theta[0] - truth).max() < 1e-6 * max(1.0, np.abs(truth).max())
    assert not np.allclose(truth, BodyInertia.of(robot.inertial(link)).to_theta(), rtol=0.1)  # it moved from the prior


def test_stated_errors_give_a_consistent_fit(paper, paper_loaded):
    """White errors on w_B and qd of the variances stated: the cost per degree of freedom near 1 (it would be 4 with
    the errors understated by half), the mass and mass centre within four standard deviations."""
    X = motion(paper_loaded, paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90])), 1)
    sigma = 2e-4  # rad/s: the spacecraft suite's gyro and joint rates
    w, qd = rates(paper_loaded)
    noisy = X.copy()
    rng = np.random.default_rng(7)
    noisy[1:, w] += sigma * rng.standard_normal((len(X) - 1, 3))  # (the start known exactly)
    noisy[1:, qd] += sigma * rng.standard_normal((len(X) - 1, paper_loaded.n))
    variances = np.full((len(X), 3 + paper_loaded.n), sigma**2)
    variances[0] = 1e-18
    fit = fitted(paper, "link6", noisy, variances)
    assert 0.8 < fit.ratio[0] < 1.25
    spread = np.sqrt(np.diag(fit.covariance[0]))
    truth = np.r_[OBJECT["mass"], OBJECT["com"]]
    assert np.all(np.abs(fit.theta[0][:4] - truth) < 4 * spread[:4] + 1e-9)
    assert spread[0] < 0.05 * OBJECT["mass"]  # determined: the motion says much


def test_fits_side_by_side_are_fits_alone(paper, paper_loaded):
    """Two runs' noisy states fitted in one stacked fit give each run's own fit; a run whose estimate does not count
    at some instants (``valid``) is fitted without them, and the run beside it is not touched."""
    X = motion(paper_loaded, paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90])), 1)[:201]
    w, qd = rates(paper_loaded)
    sigma, rng = 2e-4, np.random.default_rng(3)
    draws = []
    for _ in range(2):
        noisy = X.copy()
        noisy[1:, w] += sigma * rng.standard_normal((len(X) - 1, 3))
        noisy[1:, qd] += sigma * rng.standard_normal((len(X) - 1, paper.n))
        draws.append(noisy)
    variances = np.full((len(X), 3 + paper.n), sigma**2)
    variances[0] = 1e-18
    alone = [fitted(paper, "link6", d, variances) for d in draws]
    both = MomentumFit(paper, "link6", 2)
    lost = np.zeros(len(X), dtype=bool)
    lost[150:160] = True  # the second run's estimate lost for ten instants: NaN, infinite variances
    for k in range(len(X)):
        states, spread = np.stack([draws[0][k], draws[1][k]]), np.stack([variances[k]] * 2)
        if lost[k]:
            states[1], spread[1] = np.nan, np.inf
        both.add(np.nan_to_num(states), spread, np.array([True, not lost[k]]))
        if (k + 1) % 20 == 0:
            both.fit()
    both.fit()
    assert np.allclose(both.theta[0], alone[0].theta[0], rtol=1e-6, atol=1e-9)
    assert np.all(np.isfinite(both.theta[1])) and np.all(np.isfinite(np.diag(both.covariance[1])))
    assert np.abs(both.theta[1] - alone[1].theta[0]).max() < 0.05 * np.abs(alone[1].theta[0]).max()


def test_instants_whose_states_jumped_are_left_out(paper, paper_loaded):
    X = motion(paper_loaded, paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90])), 1)
    w, qd = rates(paper_loaded)
    variances = np.full((len(X), 3 + paper_loaded.n), 1e-10)
    clean = fitted(paper, "link6", X, variances)
    jumped = X.copy()
    jumped[[100, 101, 200], qd.start] += 0.05  # a late reading fused: the estimate jumps by 5000 sigma
    fit = fitted(paper, "link6", jumped, variances)
    assert abs(fit.theta[0][0] - clean.theta[0][0]) < 1e-4 * OBJECT["mass"]
    assert fit.ratio[0] < 2 * max(clean.ratio[0], 1e-6) + 1e-6  # the jumps are not in its cost


def test_a_robot_at_rest_determines_nothing(paper, paper_loaded):
    """No motion, no momentum: every spread infinite (not the zero a pseudo-inverse would give), the prior kept."""
    x0 = paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90]))
    fit = fitted(paper, "link6", np.repeat(x0[None, :], 100, axis=0), np.full((100, 3 + paper.n), 1e-8))
    assert np.all(np.isinf(np.diag(fit.covariance[0])))
    assert np.allclose(fit.theta[0], BodyInertia.of(paper.inertial("link6")).to_theta())


def test_a_base_with_thrusters_is_refused_in_one_line():
    from framework.errors import ControlError
    from test_actuated import wheeled

    with pytest.raises(ControlError, match="thrusters does not conserve its momentum"):
        MomentumFit(wheeled(thrusters=True), "link3", 1)
