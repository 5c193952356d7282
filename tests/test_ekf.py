"""The EKF on the controller's own model: its transition is the RK4 step's derivative, it recovers the true state
from noise-free readings while the plant's torques are not the commanded ones, its estimate keeps the model's
conservation laws, the true model's filter is consistent (NEES in its 95 % band on at least 90 % of the steps) and a
wrong model's is not, and one run going wrong does not end the runs beside it."""

import numpy as np
import pytest

from controllers.closed_loop import runs, simulate_closed_loop
from controllers.discrete import dynamics_jacobian, plant_step_function
from controllers.ekf import ErrorState, ExtendedKalman, in_band
from controllers.feedback import suite
from controllers.gains import pole_placement
from controllers.loop import Estimation, Sensing, noise_model
from controllers.paths import StraightLinePath
from controllers.rac import ResolvedAccelerationController
from framework.compiled import Evaluator
from framework.identification.sensors import TABLE3_NOISE

GAINS = pole_placement(4.0, 1.0)
EXACT = {"encoders": {"step": 0.0}}  # the spacecraft suite without its one error that no sigma scales


@pytest.fixture(scope="module")
def task(paper_loaded):
    x0 = paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90]))
    p0, R0 = paper_loaded.hand_pose(x0)
    return x0, StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)


def rac(model, path):
    return ResolvedAccelerationController(model, path, GAINS)


def test_the_transition_is_the_derivative_of_the_rk4_step(paper_loaded, task):
    """``Phi = I + A h + (A h)^2 / 2`` in error coordinates against central differences of the compiled RK4 step:
    equal to the step's third-order terms (h = 10 ms)."""
    x0, path = task
    run = simulate_closed_loop(paper_loaded, rac(paper_loaded, path), x0, 2.0, 100.0, loop="compiled", dt=0.01)
    x, tau, h = run.trajectory.x[150], run.trajectory.tau[150], 0.01
    err = ErrorState(paper_loaded.layout)
    step = Evaluator(plant_step_function(paper_loaded), {3: paper_loaded.params})
    _, J, B = Evaluator(dynamics_jacobian(paper_loaded), {2: paper_loaded.params})(x, tau)
    Ah, _ = err.transition(J[None], B[None], x[None], h)
    Phi = np.eye(err.d) + Ah[0] + 0.5 * Ah[0] @ Ah[0]
    F = np.zeros_like(Phi)
    for i in range(err.d):
        d = 1e-6 * np.eye(err.d)[i][None]
        F[:, i] = err.difference(step(err.retract(x[None], d)[0], tau, h)[None],
                                 step(err.retract(x[None], -d)[0], tau, h)[None])[0] / 2e-6
    assert np.abs(Phi - F).max() < 1e-4  # 2.5e-5 measured; a sign or a frame wrong would be O(h) = 1e-2
    assert np.abs(Phi - np.eye(err.d)).max() > 1e-3  # (the test is not I against I)


def test_it_recovers_the_true_state_from_noise_free_readings(paper_loaded, task):
    """The plant's torques carry 1 N m of noise the filter is not told; the spacecraft suite's readings without
    noise: the estimate stays on the truth (while the model's prediction alone leaves it), and keeps the model's
    momentum and mass centre."""
    x0, path = task
    fb = suite("spacecraft", estimator="ekf", torque_sigma=1.0, spacecraft=EXACT, scale=0.0, ekf={"model_sigma": 0.0})
    noisy = suite("ideal", torque_sigma=1.0)
    run = simulate_closed_loop(paper_loaded, rac(paper_loaded, path), x0, 3.0, 100.0, feedback=noisy,
                               loop="compiled", draw=3, dt=0.01)
    X, applied, commanded = run.trajectory.x, run.trajectory.tau, run.steps.tau
    assert np.abs(applied[:300] - commanded).max() > 1.0  # the plant was not given what the filter is told
    sensing = Sensing(paper_loaded, fb, [0], 0.01)
    estimation = Estimation(fb, [paper_loaded], 0.01, noise_model(paper_loaded, fb))
    estimation.reset(0.0, X[:1])
    forward = paper_loaded.evaluator("forward_dynamics")
    err, gaps = ErrorState(paper_loaded.layout), []
    for k in range(300):
        rate = forward(X[k], applied[k - 1] if k else np.zeros(6))
        seen = estimation.update(0.01 * k, sensing.measure(0.01 * k, X[k:k + 1], rate[None, :], [0]),
                                 commanded[k - 1:k] if k else np.zeros((1, 6)))
        gaps.append(np.abs(err.difference(X[k:k + 1], seen))[0])
    gaps = np.array(gaps)
    assert gaps.max() < 2e-5  # 5e-6 measured (m, rad, m/s, rad/s); the model alone drifts by 1e-3 (below)
    f = estimation.each[0].filter
    c = f.conserved(f.belief.x, f.params)[0]
    assert np.abs(c - f.c0).max() < 1e-9  # the conservation laws of the model hold for the estimate


@pytest.fixture(scope="module")
def consistency(paper, paper_loaded, task):
    """Three draws each of the true and the nominal model's RAC and filter, spacecraft suite and Table 3 noise,
    1 N m of actuator noise."""
    x0, path = task
    out = {}
    for name, fb in (("spacecraft", suite("spacecraft", estimator="ekf", torque_sigma=1.0,
                                          ekf={"model_sigma": 10.0, "substeps": 1})),
                     ("table3", suite("inertial", dict(TABLE3_NOISE), estimator="ekf", torque_sigma=1.0,
                                      ekf={"model_sigma": 10.0, "substeps": 1}))):
        done = runs(paper_loaded, [rac(m, path) for m in (paper_loaded, paper) for _ in range(3)], x0, 6.0, 100.0, fb,
                    "compiled", [0, 1, 2] * 2, dt=0.01)
        out[name] = {"true": done[:3], "nominal": done[3:]}
    return out


def band(runs_):
    values = np.concatenate([r.estimator["nees"] for r in runs_])
    dof = np.concatenate([r.estimator["nees_dof"] for r in runs_])
    counted = np.isfinite(values) & (dof > 0)
    return in_band(values[counted], dof[counted]).mean()


@pytest.mark.parametrize("feedback", ["spacecraft", "table3"])
def test_the_true_model_filter_is_consistent_and_a_wrong_one_is_not(consistency, feedback):
    done = consistency[feedback]
    assert all(r.ok for r in done["true"] + done["nominal"])
    assert band(done["true"]) >= 0.9  # 0.94 (spacecraft) and 0.92 (Table 3) measured
    assert band(done["nominal"]) < band(done["true"]) - 0.2  # its model is wrong by 100 kg: 0.61 and 0.0 measured


def test_the_true_model_filter_tracks_better_than_the_nominal(consistency):
    for feedback, done in consistency.items():
        true = max(r.metrics["max_position_error_m"] for r in done["true"])
        nominal = min(r.metrics["max_position_error_m"] for r in done["nominal"])
        assert true < 0.01 * nominal, feedback


def test_a_run_whose_estimate_goes_non_finite_ends_alone(paper_loaded, task):
    """An estimator row that goes NaN ends its run (failed), the runs beside it go on."""
    x0, path = task
    fb = suite("spacecraft", estimator="ekf", torque_sigma=1.0)
    original = ExtendedKalman.update

    def poisoned(self, t, m, tau):
        out = original(self, t, m, tau)
        if t > 0.5:
            out[1] = np.nan
        return out

    ExtendedKalman.update = poisoned
    try:
        done = runs(paper_loaded, [rac(paper_loaded, path) for _ in range(3)], x0, 1.0, 100.0, fb, "compiled",
                    [0, 1, 2], dt=0.01)
    finally:
        ExtendedKalman.update = original
    assert [r.status for r in done] == ["ok", "failed", "ok"]
    assert "non-finite state" in done[1].message


def test_the_runs_sharing_a_covariance_go_on_without_a_run_that_ended(paper_loaded, task):
    """Three runs of one model share one covariance, computed at the first's estimate; the first ends at 0.3 s (its
    estimate poisoned): the other two end ok, and as they do when it goes on (it no longer stands for them: the loop
    tells the filter, rule 7 of the StateEstimator contract)."""
    x0, path = task
    fb = suite("spacecraft", estimator="ekf", torque_sigma=1.0, ekf={"substeps": 1})
    original = ExtendedKalman.update

    def poisoned(self, t, m, tau):
        out = original(self, t, m, tau)
        if t > 0.3:
            out[0] = np.nan
        return out

    def three():
        return runs(paper_loaded, [rac(paper_loaded, path) for _ in range(3)], x0, 2.0, 100.0, fb, "compiled",
                    [0, 1, 2], dt=0.01)

    going = three()
    ExtendedKalman.update = poisoned
    try:
        done = three()
    finally:
        ExtendedKalman.update = original
    assert [r.status for r in done] == ["failed", "ok", "ok"]
    for k in (1, 2):
        peak, alone = done[k].position_error.max(), going[k].position_error.max()
        assert abs(peak - alone) < 0.01 * alone  # 3e-5 and 8e-4 measured; still led by the ended run: 100 times



def test_the_nees_of_the_runs_asked_is_the_nees_measured_for_all(paper, paper_loaded, task):
    """``consistency`` picks the runs whose NEES the loop records (the study: the true model's): theirs is the NEES the
    loop records when it measures every run, the others record none."""
    x0, path = task
    fb = suite("spacecraft", estimator="ekf", torque_sigma=1.0, ekf={"substeps": 1})
    controllers = lambda: [rac(m, path) for m in (paper_loaded, paper, paper_loaded)]  # noqa: E731
    every = runs(paper_loaded, controllers(), x0, 0.5, 100.0, fb, "compiled", [0, 1, 2], dt=0.01)
    asked = runs(paper_loaded, controllers(), x0, 0.5, 100.0, fb, "compiled", [0, 1, 2], dt=0.01,
                 consistency=[False, True, True])
    assert asked[0].estimator == {} and all(len(r.estimator["nees"]) == 50 for r in every)
    for k in (1, 2):
        assert np.array_equal(asked[k].estimator["nees"], every[k].estimator["nees"], equal_nan=True)
        assert np.array_equal(asked[k].estimator["nees_dof"], every[k].estimator["nees_dof"])
        assert np.isfinite(asked[k].estimator["nees"][1:]).all()
