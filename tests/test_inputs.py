"""Wrong arguments to Robot's public methods and to simulate are refused, naming the argument."""

import numpy as np
import pytest

import framework as fw
from conftest import PAPER_URDF, PLANAR_URDF, SKEWED_URDF, random_state
from framework.errors import FrameworkError, InputError, SimulationError, SimulationInputError


@pytest.fixture(scope="module")
def x(paper_loaded):
    return random_state(paper_loaded, 3)


def refused(match, call, *args, kind=InputError, **kwargs):
    with pytest.raises(kind, match=match) as info:
        call(*args, **kwargs)
    assert isinstance(info.value, FrameworkError) and isinstance(info.value, ValueError)
    assert info.value.exit_code == 2
    return str(info.value)


def test_a_scalar_state_or_torque_is_not_spread(paper_loaded, x):
    r = paper_loaded
    refused(r"paper6dof\.forward_dynamics: x needs 25 values .*got a single number", r.forward_dynamics, 1.0, np.zeros(6))
    refused(r"paper6dof\.forward_dynamics: tau needs 6 values \(one per joint\), got a single number",
            r.forward_dynamics, x, 1.0)
    refused(r"forward_dynamics: tau needs 6 values .*got shape \(5,\)", r.forward_dynamics, x, np.zeros(5))
    refused(r"prescribed_dynamics: qdd needs 6 values", r.prescribed_dynamics, x, 0.5)
    refused(r"inverse_dynamics: nu_dot needs 12 values \(one per coordinate\), got shape \(6,\)",
            r.inverse_dynamics, x, np.zeros(6))
    refused(r"forward_dynamics: tau must be 6 numbers, got str", r.forward_dynamics, x, "strong")
    # what NumPy's copy into the buffers would broadcast or reshape is refused too
    refused(r"forward_dynamics: tau needs 6 values .*got shape \(1,\)", r.forward_dynamics, x, np.zeros(1))
    refused(r"forward_dynamics: x needs 25 values .*got shape \(1, 25\)", r.forward_dynamics, x[None, :], np.zeros(6))
    refused(r"forward_dynamics: x needs 25 values .*got shape \(25, 1\)", r.forward_dynamics, x[:, None].tolist(),
            np.zeros(6))
    refused(r"prescribed_dynamics: qdd needs 6 values .*got shape \(6, 6\)", r.prescribed_dynamics, x, np.eye(6))
    refused(r"inverse_dynamics: nu_dot must be 12 numbers, got list", r.inverse_dynamics, x, ["a"] * 12)


def test_non_finite_state_and_zero_quaternion_are_named(paper_loaded, x):
    r = paper_loaded
    bad = x.copy()
    bad[9] = np.nan  # q[2]
    refused(r"forward_dynamics: x is not finite \(q\[2\] = nan\)", r.forward_dynamics, bad, np.zeros(6))
    refused(r"generalized_jacobian: x is not finite \(q\[2\] = nan\)", r.generalized_jacobian, bad)
    zero = x.copy()
    zero[3:7] = 0.0
    for method in (r.forward_dynamics, r.prescribed_dynamics):
        refused(r"zero base quaternion quat_B = \[0\.0, 0\.0, 0\.0, 0\.0\]", method, zero, np.zeros(6))
    refused(r"hand_pose: x holds a zero base quaternion", r.hand_pose, zero)
    refused(r"forward_dynamics: tau is not finite \(tau\[1\] = inf\)", r.forward_dynamics, x,
            np.array([0, np.inf, 0, 0, 0, 0.0]))
    refused(r"inverse_dynamics: nu_dot is not finite", r.inverse_dynamics, x, np.full(12, np.nan))


@pytest.mark.parametrize("method", ["link_poses", "hand_pose", "hand_velocity", "system_com", "system_inertia",
                                    "momentum", "kinetic_energy", "inertia_blocks", "mass_matrix",
                                    "generalized_inertia", "generalized_jacobian", "generalized_jacobian_drift",
                                    "fixed_base_jacobian", "control_terms"])
def test_every_state_method_checks_its_state(paper_loaded, x, method):
    call = getattr(paper_loaded, method)
    refused(r"x needs 25 values .*got shape \(24,\)", call, x[:-1])
    nan = x.copy()
    nan[0] = np.nan
    refused(r"x is not finite \(r_B\[0\] = nan\)", call, nan)
    call(x)  # a good state still works


def test_state_names_the_part(paper_loaded):
    r = paper_loaded
    refused(r"paper6dof\.state: r_B needs 3 values, got shape \(2,\)", r.state, r_B=(1, 2))
    refused(r"state: q needs 6 values, got shape \(5,\)", r.state, q=np.zeros(5))
    refused(r"state: quat_B = \[0\.0, 0\.0, 0\.0, 0\.0\] is zero", r.state, quat_B=(0, 0, 0, 0))
    refused(r"state: w_B is not finite", r.state, w_B=(0, np.nan, 0))
    assert r.state(r_B=(1, 2, 3)).shape == (25,)
    refused(r"split: x needs 25 values along its last axis, got shape \(3, 24\)", r.split, np.zeros((3, 24)))
    refused(r"payload for link 'link6': com needs 3 values, got shape \(2,\)", r.with_payload, "link6", 1.0,
            [0, 0], np.eye(3))


@pytest.mark.parametrize("urdf", [PAPER_URDF, SKEWED_URDF, PLANAR_URDF])
def test_one_non_finite_entry_anywhere_is_refused_by_the_dynamics(urdf):
    """The dynamics methods look at the inputs only when one output entry is not finite: that entry
    must depend on every input, on a chain and on a tree."""
    robot = fw.load_robot(urdf)
    x, tau, nu_dot = random_state(robot, 1), np.ones(robot.n), np.ones(robot.n + 6)
    for bad in (np.nan, np.inf, -np.inf):
        for k in range(robot.nx):
            y = x.copy()
            y[k] = bad
            for call, other in ((robot.forward_dynamics, tau), (robot.prescribed_dynamics, tau),
                                (robot.inverse_dynamics, nu_dot)):
                with pytest.raises(InputError, match=r"x is not finite"):
                    call(y, other)
        for k in range(robot.n):
            t = tau.copy()
            t[k] = bad
            with pytest.raises(InputError, match=r"tau is not finite"):
                robot.forward_dynamics(x, t)
            with pytest.raises(InputError, match=r"qdd is not finite"):
                robot.prescribed_dynamics(x, t)
        n = np.ones(robot.n + 6)
        n[robot.n + 5] = bad
        with pytest.raises(InputError, match=r"nu_dot is not finite"):
            robot.inverse_dynamics(x, n)


def test_checks_do_not_change_the_numbers(paper_loaded, x):
    """The checked methods return exactly what the compiled functions give."""
    tau = np.linspace(-3, 3, 6)
    assert np.array_equal(paper_loaded.forward_dynamics(x, tau), paper_loaded.evaluator("forward_dynamics")(x, tau))
    assert np.array_equal(paper_loaded.forward_dynamics(list(x), tuple(tau)), paper_loaded.forward_dynamics(x, tau))
    with pytest.raises(InputError, match="no function 'flying'"):
        paper_loaded.evaluator("flying")


def test_simulate_refuses_bad_arguments_before_integrating(paper_loaded, x):
    r, x0 = paper_loaded, paper_loaded.rest_state()

    def sim(*args, **kwargs):
        return fw.simulate(r, *args, **kwargs)

    refused(r"torque callable returned shape \(\) at t = 0 s; the torque needs 6 values", sim, x0, 0.1,
            torque=lambda t, x: 1.0, kind=SimulationInputError)
    zero = x0.copy()
    zero[3:7] = 0
    refused("zero base quaternion", sim, zero, 0.1, kind=SimulationInputError)
    refused(r"t_end must be positive, got nan", sim, x0, float("nan"), kind=SimulationInputError)
    refused(r"dt must be positive, got -0.1", sim, x0, 1.0, dt=-0.1, kind=SimulationInputError)
    refused(r"t_eval must increase within \[0, t_end = 1\] s", sim, x0, 1.0, t_eval=[0.0, 2.0],
            kind=SimulationInputError)
    refused(r"t_eval must increase", sim, x0, 1.0, t_eval=[0.5, 0.2], kind=SimulationInputError)
    refused(r"t_end must be a number of seconds, got str", sim, x0, "long", kind=SimulationInputError)
    refused(r"motion\(0\)\[2\] must be 6 finite values", sim, x0, 1.0, motion=lambda t: (np.zeros(6), np.zeros(6), 0.0),
            kind=SimulationInputError)
    rhs = lambda t, y: np.zeros_like(y)  # noqa: E731
    refused(r"a given right-hand side integrates torque-driven motion only", sim, x0, 1.0, rhs=rhs,
            motion=lambda t: (np.zeros(6), np.zeros(6), np.zeros(6)), kind=SimulationInputError)
    assert issubclass(SimulationInputError, SimulationError)


def test_trajectory_parts_read_the_states(paper_loaded):
    traj = fw.simulate(paper_loaded, paper_loaded.rest_state(), 0.1, torque=np.ones(6), dt=0.05)
    parts = paper_loaded.split(traj.x)
    for name in ("r_B", "quat_B", "q", "v_B", "w_B", "qd"):
        assert np.array_equal(getattr(traj, name), parts[name])
    assert traj.q.shape == (3, 6) and traj.quat_B.shape == (3, 4)


def test_a_torque_callables_samples_give_the_output_torques(paper_loaded):
    """A torque callable's optional ``samples(t, X)`` (the loop's controllers use it) gives the torques simulate
    reports at the output times (those of the callable itself here, so the same trajectory); a wrong shape is
    refused in one line."""
    r, x0 = paper_loaded, paper_loaded.rest_state()
    pulse = fw.SinePulse(6, 1, 80.0, 1.0)

    def torque(t, x):
        return pulse(t)

    plain = fw.simulate(r, x0, 1.0, torque=torque, dt=0.1)
    torque.samples = lambda t, X: np.array([pulse(tk) for tk in t])
    sampled = fw.simulate(r, x0, 1.0, torque=torque, dt=0.1)
    assert np.array_equal(plain.tau, sampled.tau) and np.array_equal(plain.x, sampled.x)
    assert np.array_equal(plain.xdot, sampled.xdot)  # the rates at the samples by the mapped forward dynamics
    torque.samples = lambda t, X: np.zeros((len(t), 5))
    with pytest.raises(SimulationInputError, match=r"samples\(\) returned shape \(11, 5\) for 11 output times"):
        fw.simulate(r, x0, 1.0, torque=torque, dt=0.1)
