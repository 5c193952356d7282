"""Runs stepping side by side (the before_after study's loop) are the runs one by one, and the vectorised
samples of a prescribed motion are its calls at each time."""

import numpy as np
import pytest

from controllers.adaptive import AdaptiveRAC
from controllers.closed_loop import runs as side_by_side
from controllers.closed_loop import simulate_closed_loop
from controllers.feedback import suite
from controllers.gains import pole_placement
from controllers.paths import StraightLinePath
from controllers.rac import ResolvedAccelerationController
from framework.errors import ControlError
from framework.identification.sensors import TABLE3_NOISE
from framework.motion import CosineRamp, JointMotion, SineSeries

START_DEG = [0, 75, -60, 60, 90, 90]
GAINS = pole_placement(4.0, 1.0)
SOLVER = dict(dt=0.01)
T_END = 1.5


@pytest.fixture(scope="module")
def task(paper, paper_loaded):
    x0 = paper_loaded.rest_state(np.radians(START_DEG))
    p0, R0 = paper_loaded.hand_pose(x0)
    path = StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.radians([0.0, 0.0, 20.0]), 4.0)
    heavy = paper.with_payload("link6", 103.4, [0.72, 0.0, 0.0], np.diag([11.02, 11.29, 14.31]))
    return paper_loaded, x0, path, paper, heavy


def controllers(task):
    """Two built-in RACs on different models and an adaptive RAC (a Python controller), fresh."""
    plant, x0, path, nominal, heavy = task
    return [ResolvedAccelerationController(nominal, path, GAINS), ResolvedAccelerationController(heavy, path, GAINS),
            AdaptiveRAC(nominal, path, GAINS, "link6", max_relative_std=1.0)]


@pytest.mark.parametrize("feedback", [suite(delay_s=0.004),
                                      suite("inertial", sigma=dict(TABLE3_NOISE), estimator="kalman", seed=3),
                                      suite("inertial", sigma=dict(TABLE3_NOISE), estimator="none", seed=3)],
                         ids=["ideal-delayed", "inertial-kalman", "inertial-raw"])
def test_runs_side_by_side_are_the_runs_one_by_one(task, feedback):
    plant, x0, path = task[:3]
    draws = [5, 5, 6]
    together = side_by_side(plant, controllers(task), x0, T_END, 100.0, feedback, "compiled", draws, **SOLVER)
    for k, (controller, draw) in enumerate(zip(controllers(task), draws)):
        alone = simulate_closed_loop(plant, controller, x0, T_END, 100.0, feedback, "compiled", draw, **SOLVER)
        run = together[k]
        scale = np.abs(alone.trajectory.x).max()
        assert np.abs(run.trajectory.x - alone.trajectory.x).max() < 1e-10 * scale
        assert np.abs(run.error - alone.error).max() < 1e-10
        np.testing.assert_allclose(run.steps.tau, alone.steps.tau, rtol=0, atol=1e-8 * np.abs(alone.steps.tau).max())
        assert np.allclose(run.trajectory.xdot, alone.trajectory.xdot, rtol=0,
                           atol=1e-9 * np.abs(alone.trajectory.xdot).max())
    if not feedback.exact_state:  # each run sees its own draw's noise: the two RACs on one draw, not the third
        assert not np.array_equal(together[0].trajectory.x, together[1].trajectory.x)


@pytest.mark.parametrize("feedback", [suite(), suite("inertial", sigma=dict(TABLE3_NOISE), estimator="kalman")],
                         ids=["ideal", "inertial-kalman"])
def test_adaptive_controllers_step_together_as_alone(task, feedback):
    """Adaptive RACs stepped in one call per control step (AdaptiveRAC.group): each run, its updates and
    its diagnostics are its run alone; with ideal feedback the estimate is injected along the way."""
    plant, x0, path, nominal, heavy = task
    make = lambda: [AdaptiveRAC(m, path, GAINS, "link6", update_rate_hz=rate)  # noqa: E731
                    for m, rate in ((nominal, 10.0), (heavy, 10.0), (nominal, 0.0))]
    draws = [1, 2, 1]
    together = side_by_side(plant, make(), x0, T_END, 100.0, feedback, "compiled", draws, **SOLVER)
    for run, controller, draw in zip(together, make(), draws):
        alone = simulate_closed_loop(plant, controller, x0, T_END, 100.0, feedback, "compiled", draw, **SOLVER)
        assert np.abs(run.trajectory.x - alone.trajectory.x).max() < 1e-10 * np.abs(alone.trajectory.x).max()
        for key in ("updated", "rank", "m"):
            np.testing.assert_allclose(run.steps.diagnostics[key], alone.steps.diagnostics[key], rtol=1e-9)
        assert run.controller.updates == alone.controller.updates
    if feedback.exact_state:
        assert together[0].controller.updates > 0


class Kick:
    """A Python controller: RAC until ``t_fail``, then a torque that overflows the state (or an error)."""

    continuous = False

    def __init__(self, rac, t_fail, how):
        self.rac, self.path, self.t_fail, self.how = rac, rac.path, t_fail, how

    def __call__(self, t, x):
        if t < self.t_fail:
            return self.rac(t, x)
        if self.how == "raise":
            raise ControlError("kicked")
        return np.full(6, 1e300), {}


def test_a_run_that_fails_leaves_the_others_alone(task):
    """In a batch of Python controllers, a run whose state overflows ends "diverged" and one whose controller
    raises ends "failed", each with its message and its samples up to its end; the other run is the run alone."""
    plant, x0, path, nominal, heavy = task
    fb = suite("inertial", sigma=dict(TABLE3_NOISE), estimator="kalman", seed=3)
    make = lambda how: Kick(ResolvedAccelerationController(heavy, path, GAINS), 0.5 if how else 9.0, how)  # noqa: E731
    runs = side_by_side(plant, [make("overflow"), make(None), make("raise")], x0, T_END, 100.0, fb, "compiled",
                        [1, 2, 3], **SOLVER)
    alone = simulate_closed_loop(plant, make(None), x0, T_END, 100.0, fb, "compiled", 2, **SOLVER)
    assert runs[0].status == "diverged" and "non-finite" in runs[0].message
    assert runs[2].status == "failed" and "Kick" in runs[2].message and "kicked" in runs[2].message
    assert runs[1].ok and np.abs(runs[1].trajectory.x - alone.trajectory.x).max() < 1e-10 * np.abs(alone.trajectory.x).max()
    assert 0.5 <= runs[0].t[-1] < 0.6 and runs[2].t[-1] == pytest.approx(0.5) and runs[1].t[-1] == T_END
    assert simulate_closed_loop(plant, make("overflow"), x0, T_END, 100.0, fb, "compiled", 1, **SOLVER).status == \
        "diverged"  # alone, the same


def test_motion_samples_are_its_calls():
    motion = JointMotion((0.1, 0.2, 0.3, 0.4, 0.5, 0.6),
                         {0: SineSeries(0.1, (1.0, -0.5, 0.2), 2.0), 2: SineSeries(0.3, (0.3, 0.1, 0.05), 2.0),
                          3: SineSeries(0.4, (0.2,), 1.0), 4: CosineRamp(0.5, 1.0, 1.5)})
    t = np.linspace(-0.5, 3.0, 701)
    together = motion.samples(t)
    for k in range(3):
        one_by_one = np.array([motion(tk)[k] for tk in t])
        np.testing.assert_allclose(together[k], one_by_one, rtol=0, atol=1e-14)
    assert np.all(together[1][t > 2.0] == 0) and np.all(together[0][t < 0] == motion.q0)
