"""Reactionless RAC on the redundant seven-joint robot: the base stays still while the hand tracks as with RAC;
the base terms it derives match the dynamics; refusals of bad options and of a non-redundant arm."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import framework as fw
from controllers.closed_loop import simulate_closed_loop
from controllers.gains import pole_placement
from controllers.paths import StraightLinePath
from controllers.rac import ControlSettings, DampedLeastSquares, ResolvedAccelerationController
from controllers.reactionless import ReactionlessRAC
from controllers.registry import build, checked_options, controller_class
from framework.errors import ConfigError, ControlError

from conftest import ROOT, random_state

URDF = ROOT / "studies" / "robots" / "redundant7dof.urdf"
# the arm's plane turned by joint 1 to hold the horizontal path (the base then reacts about one axis, which one
# redundant joint can cancel); sigma_min(J*) >= 0.44 along the path under either controller
START_DEG = [-90, 60, -60, 30, 30, 0, 0]
TIGHT = dict(rtol=1e-10, atol=1e-12)
SETTINGS = ControlSettings(pole_placement(4.0, 1.0), DampedLeastSquares(0.1, 0.05))


@pytest.fixture(scope="module")
def robot():
    return fw.load_robot(URDF)


@pytest.fixture(scope="module")
def plant(robot):
    return robot.with_payload("link7", 105.0, [0.72, 0.0, 0.0], np.diag([10.22, 13.22, 13.67]))


@pytest.fixture(scope="module")
def start(plant):
    """A Fig. 5-like motion: at rest, the hand 2 m toward the base and 1 m left in 4 s."""
    x0 = plant.rest_state(np.radians(START_DEG))
    p0, R0 = plant.hand_pose(x0)
    return x0, StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)


def reactionless(model, path, **options):
    """The built-in ``reactionless`` as a study builds it: registry class, checked options, shared settings."""
    cls = controller_class("reactionless", "test")
    return build(cls, model, path, checked_options(cls, options, "test"), "test", SETTINGS)


@pytest.fixture(scope="module")
def runs(plant, start):
    x0, path = start
    return {"rac": simulate_closed_loop(plant, ResolvedAccelerationController(plant, path, SETTINGS.gains), x0, 6.0,
                                        **TIGHT),
            "reactionless": simulate_closed_loop(plant, reactionless(plant, path), x0, 6.0, **TIGHT)}


def test_the_base_stays_still_while_the_hand_tracks(runs, start):
    x0, path = start
    rac, still = runs["rac"], runs["reactionless"]
    assert np.degrees(rac.effort["max_base_rotation_rad"]) > 5  # 10.5 deg measured: there is a reaction to cancel
    assert still.effort["max_base_rotation_rad"] <= rac.effort["max_base_rotation_rad"] / 5  # 1/15 measured
    assert np.degrees(still.base_rotation[-1]) < 0.05  # the attitude term brings it back
    m = still.metrics
    assert m["max_position_error_m"] < 1e-8 and m["max_orientation_error_rad"] < 1e-8  # RAC's accuracy
    assert np.allclose(still.trajectory.hand[0][-1], path.p0 + path.displacement, atol=1e-8)
    assert m["min_singular_value"] > 0.4 and m["damped_fraction"] == 0
    assert m["momentum_drift"]["angular_rel"] < 1e-8
    assert still.diagnostics["base_angle"].max() == pytest.approx(still.base_rotation.max(), rel=1e-3)


def test_at_a_control_rate_the_hand_error_is_within_twice_racs(plant, start):
    """Held at 100 Hz the errors are the sampling's, not round-off: a comparison that means something."""
    x0, path = start
    errors = {}
    for name, controller in (("rac", ResolvedAccelerationController(plant, path, SETTINGS.gains)),
                             ("reactionless", reactionless(plant, path))):
        run = simulate_closed_loop(plant, controller, x0, 6.0, 100.0, **TIGHT)
        errors[name] = run.metrics["max_position_error_m"]
    assert errors["rac"] > 1e-5  # 3.6e-4 m measured
    assert errors["reactionless"] <= 2 * errors["rac"]  # 5.3e-4 m measured


def test_without_the_attitude_term_the_base_keeps_a_turn(plant, start, runs):
    x0, path = start
    rate_only = simulate_closed_loop(plant, reactionless(plant, path, attitude_gain=0.0), x0, 6.0, **TIGHT)
    assert rate_only.base_rotation[-1] > 10 * runs["reactionless"].base_rotation[-1]
    assert rate_only.effort["max_base_rotation_rad"] < runs["rac"].effort["max_base_rotation_rad"] / 2


def test_the_base_terms_are_the_free_floating_dynamics(plant, start):
    """``w_B_dot = A_w qdd + b_w`` against the base acceleration of the prescribed-motion dynamics, at any state."""
    controller = reactionless(plant, start[1])
    rng = np.random.default_rng(5)
    for seed in (1, 2, 3):
        x = random_state(plant, seed)
        qdd = rng.normal(size=plant.n)
        A_w, b_w = controller.base_terms(x)
        w_dot = plant.split(plant.prescribed_dynamics(x, qdd)[0])["w_B"]
        assert np.allclose(A_w @ qdd + b_w, w_dot, rtol=1e-9, atol=1e-9)
        assert np.abs(b_w).max() > 1e-3  # a velocity term that could be wrong


def test_the_null_term_leaves_the_hand_alone_and_opposes_the_base(plant, start):
    x0, path = start
    controller = reactionless(plant, path)
    controller.reset(0.0, x0)
    x = plant.zero_momentum_state(np.radians(START_DEG), np.radians([0, 5, -10, 20, -5, 0, 0]),
                                  quat_B=Rotation.from_rotvec([0, 0, 0.1]).as_quat())
    J = plant.generalized_jacobian(x)
    qdd0 = np.zeros(plant.n)
    null, base_rate, base_angle, authority = controller.null_term(x, J, qdd0)
    assert np.abs(J @ null).max() < 1e-10 and np.abs(null).max() > 1e-3
    A_w, b_w = controller.base_terms(x)
    before = b_w + 4.0 * plant.split(x)["w_B"] + 4.0 * np.array([0, 0, 0.1])
    after = A_w @ null + before
    assert np.linalg.norm(after) < np.linalg.norm(before)  # the objective falls
    assert base_angle == pytest.approx(0.1) and authority > 0


def test_it_needs_a_reset_and_a_redundant_arm(paper, plant, start):
    x0, path = start
    with pytest.raises(ControlError, match="reset"):
        reactionless(plant, path)(0.0, x0)
    with pytest.raises(ConfigError, match="more than 6 joints"):
        reactionless(paper, path)


@pytest.mark.parametrize("options, message", [
    ({"rate_gain": -1.0}, "key 'rate_gain'"),
    ({"attitude_gain": -0.5}, "key 'attitude_gain'"),
    ({"null_damping": "some"}, "key 'null_damping'"),
    ({"jacobian": "fixed_base"}, "unknown key 'jacobian'"),
    ({"gain": 1.0}, "unknown key 'gain'"),
])
def test_bad_options_are_refused_naming_the_key(plant, start, options, message):
    with pytest.raises(ConfigError, match=message):
        reactionless(plant, start[1], **options)


def test_the_options_have_their_defaults(plant, start):
    controller = reactionless(plant, start[1])
    assert (controller.rate_gain, controller.attitude_gain, controller.null_damping) == (4.0, 4.0, 0.01)
    assert isinstance(controller, ReactionlessRAC) and controller.jacobian == "generalized" and controller.continuous
