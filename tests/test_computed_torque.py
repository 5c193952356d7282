"""Computed torque on a resolved-rate reference: tracking with the true model, the reference is the model's own,
a wrong model shows as a wrong reference, refusals of bad options."""

import numpy as np
import pytest

from controllers.closed_loop import simulate_closed_loop
from controllers.computed_torque import ComputedTorque
from controllers.gains import pole_placement
from controllers.paths import StraightLinePath
from controllers.rac import ControlSettings, DampedLeastSquares, ResolvedAccelerationController
from controllers.registry import build, checked_options, controller_class
from framework.errors import ConfigError, ControlError

START_DEG = [0, 75, -60, 60, 90, 90]  # studies/fig5.toml
TIGHT = dict(rtol=1e-10, atol=1e-12)
SETTINGS = ControlSettings(pole_placement(4.0, 1.0), DampedLeastSquares(0.1, 0.05))


@pytest.fixture(scope="module")
def start(paper_loaded):
    """Fig. 5: at rest in the bent pose, the hand 2 m toward the base and 1 m left in 4 s."""
    x0 = paper_loaded.rest_state(np.radians(START_DEG))
    p0, R0 = paper_loaded.hand_pose(x0)
    return x0, StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)


def computed_torque(model, path, settings=SETTINGS, **options):
    """The built-in ``computed_torque`` as a study builds it: registry class, checked options, shared settings."""
    cls = controller_class("computed_torque", "test")
    return build(cls, model, path, checked_options(cls, options, "test"), "test", settings)


@pytest.fixture(scope="module")
def runs(paper, paper_loaded, start):
    """Closed-loop runs on the plant with the object: computed torque with the true and the nominal model, RAC;
    over 5 s (Fig. 5's 6): the 4 s path and 1 s of holding its end."""
    x0, path = start
    out = {name: simulate_closed_loop(paper_loaded, computed_torque(model, path), x0, 5.0, **TIGHT)
           for name, model in (("true", paper_loaded), ("nominal", paper))}
    out["rac"] = simulate_closed_loop(paper_loaded, ResolvedAccelerationController(paper_loaded, path, SETTINGS.gains),
                                      x0, 5.0, **TIGHT)
    return out


def test_true_model_tracks_the_fig5_path_as_rac_does(runs, start):
    x0, path = start
    run = runs["true"]
    m = run.metrics
    assert isinstance(run.controller, ComputedTorque) and run.control_period is None  # continuous
    assert m["max_position_error_m"] < 1e-6 and m["max_orientation_error_rad"] < 1e-6
    assert np.allclose(run.trajectory.hand[0][-1], path.p0 + path.displacement, atol=1e-6)
    assert run.diagnostics["joint_error"].max() < 1e-6  # the plant follows the joint reference
    assert m["min_singular_value"] > 0.5 and m["damped_fraction"] == 0
    # the base turned a lot under the arm: a reference that ignored the base motion could not track
    assert np.degrees(run.effort["max_base_rotation_rad"]) > 40


def test_the_true_reference_is_the_joint_motion_that_tracks_the_path(runs, paper_loaded, start):
    """Under zero momentum a 6-joint arm has one joint motion that moves the hand along the path: the one the plant
    takes under RAC with the true model. The true reference must be it, base motion included."""
    x0, path = start
    controller = computed_torque(paper_loaded, path)
    controller.reset(0.0, x0)
    rac = runs["rac"].trajectory
    for k in (100, 250, 400, 500):
        ref = controller.reference(rac.t[k])
        assert np.allclose(ref.x[7:13], rac.q[k], atol=1e-9)  # 1e-12 measured
        assert np.allclose(ref.x[:7], rac.x[k, :7], atol=1e-9)  # the model's base pose along the reference
        assert np.allclose(ref.x[19:25], rac.qd[k], atol=1e-8)


def test_the_reference_is_the_controllers_own_model(paper, paper_loaded, start):
    x0, path = start
    true, nominal = computed_torque(paper_loaded, path), computed_torque(paper, path)
    for c in (true, nominal):
        c.reset(0.0, x0)
    for t in (2.0, 4.0, 6.0):
        a, b = true.reference(t), nominal.reference(t)
        assert np.linalg.norm(a.error) < 1e-8 and np.linalg.norm(b.error) < 1e-8  # each on the path in its model
        assert np.abs(a.x[7:13] - b.x[7:13]).max() > 0.05  # but by different joint motions
    # the nominal model (no object) predicts less base rotation than the true one
    assert not np.allclose(true.reference(4.0).x[3:7], nominal.reference(4.0).x[3:7], atol=1e-2)


def test_a_wrong_model_shows_as_a_wrong_reference(runs):
    run = runs["nominal"]
    m = run.metrics
    assert m["max_position_error_m"] > 0.3  # 0.8 m measured (0.84 by 6 s); RAC's nominal peak is 0.65 m
    assert m["final_position_error_m"] > 0.3  # no hand feedback: the error stays
    assert run.diagnostics["reference_error"].max() < 1e-8  # the model believes its reference is on the path
    assert runs["rac"].metrics["final_position_error_m"] < 1e-6


def test_the_command_is_clipped_and_needs_a_reset(paper_loaded, start):
    x0, path = start
    limit = ControlSettings(SETTINGS.gains, SETTINGS.inverse, np.full(6, 50.0))
    controller = computed_torque(paper_loaded, path, limit)
    with pytest.raises(ControlError, match="reset"):
        controller(0.0, x0)
    controller.reset(0.0, x0)
    tau, diagnostics = controller(2.0, x0)  # the reference has moved on, the arm has not
    assert np.abs(tau).max() == pytest.approx(50.0) and diagnostics["saturated"] == 1.0
    assert diagnostics["joint_error"] > 0.1


@pytest.mark.parametrize("options, message", [
    ({"bandwidth": -1.0}, "key 'bandwidth'"),
    ({"bandwidth": 0.0}, "key 'bandwidth'"),
    ({"damping": "high"}, "key 'damping'"),
    ({"damping": 0.0}, "key 'damping'"),
    ({"reference_gain": -2.0}, "key 'reference_gain'"),
    ({"gain": 3.0}, "unknown key 'gain'"),
    ({"jacobian": "generalized"}, "unknown key 'jacobian'"),
])
def test_bad_options_are_refused_naming_the_key(paper, start, options, message):
    with pytest.raises(ConfigError, match=message):
        computed_torque(paper, start[1], **options)


def test_the_options_have_their_defaults(paper, start):
    controller = computed_torque(paper, start[1])
    assert (controller.Kp, controller.Kd, controller.K) == (100.0, 20.0, 10.0)
