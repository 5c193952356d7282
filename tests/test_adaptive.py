"""Adaptive RAC: the MC estimator recovers the payload from exact data, the controller tracks the Fig. 5 task from
the nominal model, it never updates its model before the data determine the parameters, every injected model is
physical, and bad options are refused naming the key."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.adaptive import AdaptiveRAC, MomentumLeastSquares, consistent, mc_measurement, relative_std
from controllers.closed_loop import simulate_closed_loop
from controllers.gains import pole_placement
from controllers.paths import StraightLinePath
from controllers.rac import ControlSettings, DampedLeastSquares, ResolvedAccelerationController
from controllers.registry import build, checked_options, controller_class
from framework.errors import ConfigError
from framework.identification.regressors import Regressors
from framework.inertia import PARAMETER_NAMES, BodyInertia, is_physical, phi_of, theta_of, theta_of_phi
from framework.studies import load_config
from framework.studies.tracking import setup

from conftest import OBJECT, ROOT

TRUTH = theta_of(OBJECT["mass"], OBJECT["com"], OBJECT["inertia"])  # the plant's link 6 with the object
PHI = phi_of(OBJECT["mass"], OBJECT["com"], OBJECT["inertia"])
OTHER = dict(mass=60.0, com=[0.5, 0.1, -0.05], inertia=np.diag([5.0, 7.0, 8.0]))
SETTINGS = ControlSettings(pole_placement(4.0, 1.0), DampedLeastSquares(0.1, 0.05))  # studies/fig5.toml
TIGHT = dict(rtol=1e-10, atol=1e-12, dt=0.01)
RATE = 200.0


def states(plant, count, seed):
    """Generic zero-momentum states of ``plant``: any joint angles and rates, any base attitude."""
    rng = np.random.default_rng(seed)
    return [plant.zero_momentum_state(rng.uniform(-np.pi, np.pi, plant.n), rng.normal(size=plant.n),
                                      quat_B=Rotation.random(random_state=seed + k).as_quat()) for k in range(count)]


def relative_errors(theta, truth):
    """Per parameter: the error relative to the parameter (to 1 for the zero ones, in their SI units)."""
    return np.abs(theta - truth) / np.maximum(np.abs(truth), 1.0)


def adaptive(model, path, **options):
    """The built-in ``adaptive`` as a study builds it: registry class, checked options, shared settings."""
    cls = controller_class("adaptive", "test")
    return build(cls, model, path, checked_options(cls, {"link": "link6", **options}, "test"), "test", SETTINGS)


@pytest.fixture(scope="module")
def regressors(paper):
    return Regressors(paper, "link6")


@pytest.fixture(scope="module")
def task(paper_loaded):
    """The Fig. 5 task: start (0, 75, -60, 60, 90, 90) deg at rest, the hand 2 m toward the base and 1 m left in 4 s."""
    x0 = paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90]))
    p0, R0 = paper_loaded.hand_pose(x0)
    return x0, StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)


@pytest.fixture(scope="module")
def run(paper, paper_loaded, task):
    """The adaptive controller from the nominal model on the whole Fig. 5 run (6 s) at 200 Hz."""
    x0, path = task
    return simulate_closed_loop(paper_loaded, adaptive(paper, path), x0, 6.0, RATE, **TIGHT)


# --- the measurement and the estimator ----------------------------------------------------------------------

def test_the_measurement_is_the_mc_sample_in_the_base_frame(paper_loaded, regressors):
    """With the base velocities turned into the base frame the truth satisfies the MC equations of any state;
    left in Σ_I it does not; the accelerations, left zero, do not enter the MC equations."""
    x = states(paper_loaded, 1, 7)[0]
    m = mc_measurement(x, paper_loaded.n)
    A, y = regressors.sample(m)[:2]
    assert np.abs(A @ PHI - y).max() < 1e-10
    inertial = m.copy()
    inertial[18:24] = x[13:19]  # v_B, w_B as the state holds them (Σ_I)
    A_I, y_I = regressors.sample(inertial)[:2]
    assert np.abs(A_I @ PHI - y_I).max() > 1.0
    accelerated = m.copy()
    accelerated[12:18], accelerated[24:30] = 1.0, -2.0  # q_ddot, a_B, alpha_B
    A_a, y_a = regressors.sample(accelerated)[:2]
    assert np.array_equal(A_a, A) and np.array_equal(y_a, y)


@pytest.mark.parametrize("forgetting", [1.0, 0.9])
def test_the_estimator_recovers_the_payload_from_exact_data(paper_loaded, regressors, forgetting):
    estimator = MomentumLeastSquares(forgetting)
    sample = states(paper_loaded, 20, 1)
    estimator.add(*regressors.sample(mc_measurement(sample[0], 6))[:2])
    first = estimator.solve()
    assert first.rank == 6 and np.all(np.isnan(first.phi)) and first.condition > 1e12  # 6 equations, 10 unknowns
    for x in sample[1:]:
        estimator.add(*regressors.sample(mc_measurement(x, 6))[:2])
    solution = estimator.solve()
    assert solution.rank == 10 and solution.condition < 100  # 2.4 measured
    assert relative_errors(theta_of_phi(solution.phi), TRUTH).max() < 1e-9  # 1.2e-13 measured
    assert estimator.equations == pytest.approx(6 * sum(forgetting**k for k in range(20)))
    assert relative_std(solution) < 1e-9  # exact data: no residual, no uncertainty


def test_noisy_states_pass_rank_and_condition_at_once_but_not_the_standard_error_gate(paper, paper_loaded,
                                                                                      regressors):
    """Table 3's 0.1 rad on the joint angles and rates: three steps give rank 10 and a garbage estimate; its
    standard errors say so, and the controller does not inject it."""
    rng = np.random.default_rng(3)
    estimator = MomentumLeastSquares()
    noisy = []
    for x in states(paper_loaded, 3, 1):
        m = mc_measurement(x, 6)
        m[:12] += 0.1 * rng.normal(size=12)  # q and q_dot
        noisy.append(m)
        estimator.add(*regressors.sample(m)[:2])
    solution = estimator.solve()
    assert solution.rank == 10 and solution.condition < 1e6  # the rank and condition gates would pass
    assert relative_errors(theta_of_phi(solution.phi), TRUTH).max() > 1.0  # the estimate is far off
    assert relative_std(solution) > 0.1  # its standard errors are above the default gate (they miss the bias)
    controller = AdaptiveRAC(paper, lambda t: None, pole_placement(4.0, 1.0), "link6")
    assert not controller.determined(solution)
    assert AdaptiveRAC(paper, lambda t: None, pole_placement(4.0, 1.0), "link6",
                       max_relative_std=math.inf).determined(solution)


def test_forgetting_follows_a_changed_payload(paper, paper_loaded, regressors):
    """Exact data of one payload, then of another: with forgetting the estimate is the second; without, a mix."""
    first, second = paper_loaded, paper.with_payload("link6", **OTHER)
    errors = {}
    for forgetting in (1.0, 0.8):
        estimator = MomentumLeastSquares(forgetting)
        for x in states(first, 50, 1) + states(second, 100, 100):
            estimator.add(*regressors.sample(mc_measurement(x, 6))[:2])
        errors[forgetting] = relative_errors(theta_of_phi(estimator.solve().phi), theta_of(**OTHER)).max()
    assert errors[0.8] < 1e-6  # 1e-8 measured
    assert errors[1.0] > 0.1  # 0.67 measured


# --- the controller on the Fig. 5 task ----------------------------------------------------------------------

def test_it_tracks_the_fig5_task_from_the_nominal_model(run, paper, paper_loaded, task):
    x0, path = task
    m = run.metrics
    assert m["max_position_error_m"] <= 1e-3  # 1.83e-4 m measured (RAC with the true model at 200 Hz: the same)
    assert m["final_position_error_m"] <= 1e-5  # 5.6e-7 m measured
    nominal = simulate_closed_loop(paper_loaded, ResolvedAccelerationController(paper, path, SETTINGS.gains), x0, 6.0,
                                   RATE, **TIGHT)
    assert nominal.metrics["max_position_error_m"] > 0.1  # the object matters: 0.34 m without it
    assert run.controller.projections == 0 and run.controller.updates >= 30  # every 0.1 s from 0.02 s: 60


def test_the_loops_own_states_identify_the_payload(run):
    """Rank 10 within 0.1 s; the mass and mass centre exact, the inertia less so: on this path (the hand's
    attitude held) link 6 turns only by the tracking error, and about its x axis by round-off alone."""
    d, t = run.steps.diagnostics, run.steps.t
    assert t[np.argmax(d["rank"] == 10)] <= 0.1  # 0.02 s measured
    estimate = np.array([d[name][-1] for name in PARAMETER_NAMES])
    errors = relative_errors(estimate, TRUTH)
    assert errors[:4].max() < 1e-9  # m, a: 5e-13 measured
    assert np.delete(errors[4:], 0).max() < 1e-6  # I12 .. I33: 3e-9 measured
    assert errors[4] < 1e-3  # I11: 1.1e-4 measured
    assert d["m"][0] == pytest.approx(BodyInertia.of(run.controller.prior.inertial("link6")).mass)  # the prior
    assert run.controller.model.inertial("link6").mass == pytest.approx(105.0, rel=1e-9)


def test_no_update_before_the_data_determine_the_parameters(run):
    d, t = run.steps.diagnostics, run.steps.t
    undetermined = (d["rank"] < 10) | (d["condition"] > run.controller.max_condition)
    assert undetermined[0] and undetermined.any()  # at rest the equations are zero: rank 0
    assert not np.any(d["updated"][undetermined])
    first = np.argmax(d["updated"] == 1)
    assert first == np.argmax(~undetermined)  # the first determined step updates
    prior = BodyInertia.of(run.controller.prior.inertial("link6")).to_theta()
    logged = np.array([d[name] for name in PARAMETER_NAMES]).T
    assert np.array_equal(logged[:first], np.tile(prior, (first, 1)))  # the given model until then
    assert np.diff(t[d["updated"] == 1]).min() >= 0.1 - 1e-9  # at most at the update rate (10 Hz)


def test_without_determined_data_it_is_rac_on_its_given_model(paper, paper_loaded, task):
    """A condition bound the data never meet: no update, the same torques as RAC with the nominal model."""
    x0, path = task
    gated = simulate_closed_loop(paper_loaded, adaptive(paper, path, max_condition=10.0), x0, 0.5, RATE, **TIGHT)
    rac = simulate_closed_loop(paper_loaded, ResolvedAccelerationController(paper, path, SETTINGS.gains), x0, 0.5,
                               RATE, **TIGHT)
    d = gated.steps.diagnostics
    assert d["rank"].max() == 10 and d["condition"].min() > 10 and not d["updated"].any()
    assert gated.controller.updates == 0 and gated.controller.model is paper
    # its RAC command is the compiled law (the Python law's to round-off) away from singularities
    scale = np.abs(rac.steps.tau).max()
    np.testing.assert_allclose(gated.steps.tau, rac.steps.tau, rtol=0, atol=1e-9 * scale)


def test_every_injected_model_is_physical(run, paper, paper_loaded, task):
    logged = np.array([run.steps.diagnostics[name] for name in PARAMETER_NAMES]).T
    assert all(consistent(theta) for theta in logged)
    # an estimate that is no body (principal moments 1, 1, 13 break the triangle inequality) is projected
    controller = adaptive(paper, task[1])
    bad = phi_of(105.0, [0.72, 0.0, 0.0], np.diag([1.0, 1.0, 13.0]))
    regressors = Regressors(paper, "link6")
    for x in states(paper_loaded, 20, 1):
        A = regressors.sample(mc_measurement(x, 6))[0]
        controller.estimator.add(A, A @ bad)
    assert not is_physical(theta_of_phi(bad))
    tau, d = controller(0.0, task[0])  # at rest: the state adds no information
    assert d["updated"] == 1 and d["physical_projection"] == 1 and controller.projections == 1
    body = BodyInertia.of(controller.model.inertial("link6"))
    assert consistent(body.to_theta()) and np.allclose(body.to_theta(), [d[name] for name in PARAMETER_NAMES])
    assert body.mass == pytest.approx(105.0, rel=0.05)  # the data's best physical body: near the target
    controller.reset(0.0, task[0])
    assert controller.model is paper and controller.estimator.equations == 0 and controller.projections == 0


# --- options --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("options, key", [
    ({"link": None}, "link"),
    ({"link": "link9"}, "link"),
    ({"link": "base"}, "link"),
    ({"forgetting": 0.0}, "forgetting"),
    ({"forgetting": 1.5}, "forgetting"),
    ({"update_rate_hz": -1.0}, "update_rate_hz"),
    ({"rank_rtol": 1.0}, "rank_rtol"),
    ({"max_condition": 0.5}, "max_condition"),
    ({"jacobian": "analytic"}, "jacobian"),
    ({"forgeting": 0.9}, "forgeting"),
])
def test_bad_options_are_refused_naming_the_key(paper, task, options, key):
    given = {"link": "link6", **options}
    if given["link"] is None:
        del given["link"]
    cls = controller_class("adaptive", "test")
    with pytest.raises(ConfigError, match=f"key '{key}'"):
        build(cls, paper, task[1], checked_options(cls, given, "test"), "test", SETTINGS)


def test_the_controllers_study_builds_it_and_requires_a_rate():
    config = load_config(ROOT / "studies" / "controllers.toml")
    choice = next(c for c in setup(config).choices if c.type == "adaptive")
    assert choice.rate_hz == 200.0 and choice.options["link"] == "link6"
    for entry in config["controllers"]:
        if entry["type"] == "adaptive":
            entry["rate_hz"] = None  # and [control] rate_hz is 0: continuous
    with pytest.raises(ConfigError, match="needs a control rate"):
        setup(config)
