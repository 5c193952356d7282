"""The built-in NMPC controller: tracking with the true model, torque limits, warm start, option refusals."""

import numpy as np
import pytest

from controllers.closed_loop import simulate_closed_loop
from controllers.gains import pole_placement
from controllers.nmpc import NonlinearMPC, model_functions
from controllers.rac import ControlSettings
from controllers.registry import build, checked_options, controller_class
from framework.errors import ConfigError, ControlError

Q0 = np.radians([0, 75, -60, 60, 90, 90])  # the Fig. 5 start pose
RATE = 20.0  # Hz: the control period is the NMPC's default step (0.05 s)
SOLVER = dict(rtol=1e-10, atol=1e-12, dt=0.01)


@pytest.fixture(scope="module")
def setup(fig5_start):
    return fig5_start


class Logged:
    """Passes the loop's calls to an NMPC and keeps, per step, the time, state, diagnostics and plan."""

    continuous = False

    def __init__(self, controller):
        self.controller, self.path, self.model = controller, controller.path, controller.model
        self.steps = []

    def reset(self, t0, x0):
        self.controller.reset(t0, x0)

    def __call__(self, t, x):
        tau, diagnostics = self.controller(t, x)
        self.steps.append((t, np.array(x), diagnostics, self.controller.prediction))
        return tau, diagnostics


@pytest.fixture(scope="module")
def true_run(paper_loaded, setup):
    """One second of the path at 20 Hz, the controller's model being the plant itself."""
    x0, path = setup
    logged = Logged(NonlinearMPC(paper_loaded, path))
    return logged, simulate_closed_loop(paper_loaded, logged, x0, 1.0, RATE, **SOLVER)


def test_the_true_model_tracks_the_path_to_its_discretisation(true_run, setup):
    logged, run = true_run
    _, path = setup
    assert np.linalg.norm(path(1.0).p - path(0.0).p) > 0.2  # the hand moves: an error would show
    assert run.position_error.max() < 2e-5  # m, at every 0.01 s sample (measured 6.7e-6)
    assert run.orientation_error.max() < 1e-5  # rad (measured 2.7e-7)
    d = run.steps.diagnostics
    assert len(d["converged"]) == 20 and np.all(d["converged"] == 1) and np.all(d["fallback"] == 0)
    assert np.all(d["status"] == 0) and np.all(d["cpu_time_s"] > 0)
    assert np.all(d["solve_time_s"] > 0) and np.all(np.isfinite(d["cost"]))


def test_the_prediction_is_the_model_and_the_plan_is_sent(true_run, paper_loaded):
    logged, run = true_run
    t, x, _, plan = logged.steps[5]
    assert np.allclose(plan.x[0], x) and np.isclose(plan.t[0], t)
    sent = run.steps.tau[5]
    assert np.allclose(sent, plan.tau[0])
    # the plant over one step with the held torque lands on the plan's next node (true model: RK4 error only)
    after = logged.steps[6][1]
    assert np.abs(after - plan.x[1]).max() < 1e-8  # measured 2.8e-9


def test_the_warm_start_lowers_the_iterations(true_run, paper_loaded, setup):
    logged, _ = true_run
    _, path = setup
    cold = NonlinearMPC(paper_loaded, path)
    for k in (8, 14, 19):  # the same problems (time and state of the run's steps), solved from a cold start
        t, x, warm, _ = logged.steps[k]
        cold.reset(t, x)
        started_cold = cold(t, x)[1]
        assert started_cold["converged"] == 1 and started_cold["iterations"] > warm["iterations"]
        assert np.isclose(started_cold["cost"], warm["cost"], rtol=1e-4)  # to the same optimum


def test_the_shifted_guess_closes_the_gaps_of_the_tail(true_run):
    logged, _ = true_run
    controller = logged.controller
    t, x, _, _ = logged.steps[-1]
    w, lam_w, lam_g = controller._guess(t + controller.h, controller.prediction.x[1])
    g, _ = controller.transcription.constraints(w, controller.parameters(t + controller.h, controller.prediction.x[1]))
    assert np.abs(np.asarray(g)).max() < 1e-9  # every gap, the extended tail's included
    X, U = controller.unpack(w)
    assert np.allclose(X[:-1], controller.prediction.x[2:]) and np.allclose(U[-1], U[-2])


def test_the_rk4_sensitivities_are_the_derivatives_of_the_step(paper_loaded):
    nx, n = paper_loaded.nx, paper_loaded.n
    fn = model_functions(paper_loaded, 0.05, 2)  # two RK4 steps per interval: the chain through both
    rng = np.random.default_rng(3)
    x = paper_loaded.zero_momentum_state(Q0 + 0.1 * rng.normal(size=n), rng.normal(size=n))
    tau = 100 * rng.normal(size=n)
    x_next, A, B = (np.array(v) for v in fn.step_jac(x, tau, paper_loaded.params))
    assert np.allclose(x_next.ravel(), fn.step_numeric(x, tau), rtol=0, atol=1e-12)
    exact, eps = np.hstack([A, B]), 1e-6
    for j, e in enumerate(np.eye(nx + n)):  # central differences of the compiled step, column by column
        plus, minus = fn.step_numeric(x + eps * e[:nx], tau + eps * e[nx:]), fn.step_numeric(x - eps * e[:nx],
                                                                                                tau - eps * e[nx:])
        assert np.abs((plus - minus) / (2 * eps) - exact[:, j]).max() < 1e-7 * max(1.0, np.abs(exact[:, j]).max()), j
    assert np.abs(B).max() > 1e-4 and np.abs(A - np.eye(nx)).max() > 1e-2  # not a trivial map


@pytest.mark.parametrize("solver", ["sqp_qrqp", "ipopt"])
def test_the_other_solvers_find_the_same_plan(true_run, paper_loaded, setup, solver):
    logged, _ = true_run
    _, path = setup
    t, x, reference, plan = logged.steps[12]
    other = NonlinearMPC(paper_loaded, path, solver=solver)
    tau, diagnostics = other(t, x)
    assert diagnostics["converged"] == 1 and np.isclose(diagnostics["cost"], reference["cost"], rtol=1e-6)
    assert np.abs(tau - plan.tau[0]).max() < 1e-6 * np.abs(plan.tau[0]).max()  # measured 9e-10 (IPOPT)
    assert np.abs(other.prediction.x - plan.x).max() < 1e-6  # measured 2e-8


def test_torque_limits_are_constraints_and_bind(true_run, paper_loaded, setup):
    _, free = true_run
    x0, path = setup
    limit = 0.6 * np.abs(free.steps.tau[:10]).max(axis=0) + 1.0  # below what the first half second needs
    logged = Logged(NonlinearMPC(paper_loaded, path, torque_limit=limit, max_iter=5))
    run = simulate_closed_loop(paper_loaded, logged, x0, 0.5, RATE, **SOLVER)
    assert np.all(np.abs(run.steps.tau) <= limit)  # what was sent
    assert np.all(np.abs(run.trajectory.tau) <= limit)  # what the plant got
    for _, _, _, plan in logged.steps:  # the optimiser's own plan respects them, not only the clipping
        assert np.all(np.abs(plan.tau) <= limit * (1 + 1e-6))
    saturated = run.steps.diagnostics["saturated"]
    assert saturated.sum() >= 3  # the limit is active
    assert np.any(np.isclose(np.abs(run.steps.tau), limit, rtol=1e-6))
    assert run.position_error.max() > 10 * free.position_error[:51].max()  # and it costs accuracy


def test_the_registry_builds_it_with_the_study_limits(paper, setup):
    _, path = setup
    cls = controller_class("nmpc", "test")
    assert cls is NonlinearMPC and not cls.continuous
    settings = ControlSettings(pole_placement(4.0, 1.0), torque_limit=np.array([500.0]))
    study = build(cls, paper, path, checked_options(cls, {"horizon": 4}, "test"), "test", settings)
    assert study.N == 4 and np.all(study.torque_limit == 500.0)
    assert np.all(study.tau_scale == 500.0)  # the largest limit is the torques' scale: |u| <= 1
    assert np.all(study.bound.reshape(4, -1)[:, :6] == 1.0)
    own = build(cls, paper, path, checked_options(cls, {"horizon": 4, "torque_limit": [80.0]}, "test"), "test",
                settings)
    assert np.all(own.torque_limit == 80.0)
    with pytest.raises(ControlError, match="not a pure function of the state"):
        simulate_closed_loop(paper, own, paper.rest_state(Q0), 0.1, None)


@pytest.mark.parametrize("options, key", [
    ({"horizon": 0}, "key 'horizon'"),
    ({"horizon": 2.5}, "key 'horizon'"),
    ({"step_s": -0.05}, "key 'step_s'"),
    ({"solver": "fatrop"}, "key 'solver'"),
    ({"torque_weight": 0.0}, "key 'torque_weight'"),
    ({"position_weight": "high"}, "key 'position_weight'"),
    ({"max_iter": 0}, "key 'max_iter'"),
    ({"horizont": 10}, "unknown key 'horizont'"),
])
def test_bad_options_are_refused_naming_the_key(options, key):
    with pytest.raises(ConfigError, match=key):
        checked_options(NonlinearMPC, options, "fig5.toml [[controllers]] 'nmpc'")


def test_a_torque_limit_of_the_wrong_length_is_refused(paper, setup):
    _, path = setup
    options = checked_options(NonlinearMPC, {"torque_limit": [1.0, 2.0]}, "test")
    with pytest.raises(ConfigError, match="'torque_limit': 1 or 6 numbers, got 2"):
        build(NonlinearMPC, paper, path, options, "test", ControlSettings(pole_placement(4.0, 1.0)))
