"""The generalized Jacobian J*, its drift J̇* q̇ and the generalized inertia H*, c*,
checked against finite differences along simulated zero-momentum motions."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import framework as fw
from conftest import OBJECT, PAPER_URDF, SKEWED_URDF
from test_dynamics_oracle import interpreted  # noqa: F401 (the module's own robots in CasADi's virtual machine)


@pytest.fixture(scope="module")
def paper_loaded():
    """The module's own paper robot with its object (the session's would keep the interpreted functions)."""
    return fw.load_robot(PAPER_URDF).with_payload(**OBJECT)


@pytest.fixture(scope="module")
def skewed():
    return fw.load_robot(SKEWED_URDF)


def zero_momentum_start(robot, seed):
    rng = np.random.default_rng(seed)
    return robot.zero_momentum_state(rng.uniform(-1.5, 1.5, robot.n), rng.normal(size=robot.n),
                                     quat_B=Rotation.random(random_state=seed).as_quat())


def central(f, traj, k, h):
    return (f(traj.x[k + 1]) - f(traj.x[k - 1])) / (2 * h)


@pytest.mark.parametrize("robot_name", ["paper_loaded", "skewed"])
@pytest.mark.parametrize("seed", [0, 1])
def test_generalized_jacobian_against_hand_motion(robot_name, seed, request):
    """J* q̇ equals the hand's [v; ω] obtained by differencing the hand pose of a free motion."""
    robot = request.getfixturevalue(robot_name)
    x0 = zero_momentum_start(robot, seed)
    h = 1e-4
    tau = np.random.default_rng(seed).normal(size=robot.n) * 5
    traj = fw.simulate(robot, x0, 2 * h, torque=tau, t_eval=[0, h, 2 * h], rtol=1e-13, atol=1e-15)
    (p0, R0), (p2, R2) = robot.hand_pose(traj.x[0]), robot.hand_pose(traj.x[2])
    v_fd = (p2 - p0) / (2 * h)
    w_fd = Rotation.from_matrix(R2 @ R0.T).as_rotvec() / (2 * h)
    J = robot.generalized_jacobian(traj.x[1])
    twist = J @ robot.split(traj.x[1])["qd"]
    scale = np.abs(twist).max()
    assert np.abs(twist - np.concatenate([v_fd, w_fd])).max() < 1e-6 * scale
    # the same from the kinematics with the simulated base velocity (momentum is zero)
    assert np.allclose(robot.hand_velocity(traj.x[1]), twist, atol=1e-10 * scale)


@pytest.mark.parametrize("robot_name", ["paper_loaded", "skewed"])
def test_generalized_jacobian_drift_against_differences(robot_name, request):
    """J̇* q̇ equals d/dt(J*) q̇ by central differences along the motion, and the hand
    acceleration is J* q̈ + J̇* q̇."""
    robot = request.getfixturevalue(robot_name)
    x0 = zero_momentum_start(robot, 3)
    h = 1e-4
    tau = np.random.default_rng(3).normal(size=robot.n) * 5
    traj = fw.simulate(robot, x0, 2 * h, torque=tau, t_eval=[0, h, 2 * h], rtol=1e-13, atol=1e-15)
    x1 = traj.x[1]
    qd = robot.split(x1)["qd"]
    dJ = central(robot.generalized_jacobian, traj, 1, h)
    drift = robot.generalized_jacobian_drift(x1)
    assert np.abs(drift - dJ @ qd).max() < 1e-5 * np.abs(drift).max()
    accel_fd = central(robot.hand_velocity, traj, 1, h)
    qdd = traj.qdd[1]
    accel = robot.generalized_jacobian(x1) @ qdd + drift
    assert np.abs(accel - accel_fd).max() < 1e-5 * np.abs(accel).max()


@pytest.mark.parametrize("robot_name", ["paper_loaded", "skewed"])
def test_generalized_inertia(robot_name, request):
    """H* = H_m - H_bm^T H_b^-1 H_bm, and H* q̈ + c* = τ for the forward dynamics' q̈."""
    from conftest import random_state

    robot = request.getfixturevalue(robot_name)
    x = random_state(robot, 5)
    H_b, H_bm, H_m, _ = robot.inertia_blocks(x)
    H_star, c_star = robot.generalized_inertia(x)
    assert np.allclose(H_star, H_m - H_bm.T @ np.linalg.solve(H_b, H_bm), rtol=1e-12, atol=1e-12 * np.abs(H_m).max())
    assert np.all(np.linalg.eigvalsh(H_star) > 0)
    tau = np.random.default_rng(5).normal(size=robot.n) * 10
    qdd = robot.forward_dynamics(x, tau)[13 + robot.n :]
    assert np.allclose(H_star @ qdd + c_star, tau, atol=1e-9 * np.abs(tau).max())


def test_inverse_forward_round_trip(paper_loaded):
    from conftest import random_state

    robot = paper_loaded
    x = random_state(robot, 7)
    tau = np.random.default_rng(7).normal(size=robot.n) * 30
    nu_dot = robot.forward_dynamics(x, tau)[7 + robot.n :]
    Q = robot.inverse_dynamics(x, nu_dot)
    assert np.abs(Q[:6]).max() < 1e-9 * np.abs(tau).max()  # no external wrench on the base
    assert np.allclose(Q[6:], tau, atol=1e-9 * np.abs(tau).max())
    # prescribed dynamics with those accelerations need exactly those torques
    xdot, tau_back = robot.prescribed_dynamics(x, nu_dot[6:])
    assert np.allclose(tau_back, tau, atol=1e-9 * np.abs(tau).max())
    assert np.allclose(xdot[7 + robot.n :], nu_dot, rtol=1e-9, atol=1e-12)


def test_results_do_not_depend_on_the_base_pose(paper_loaded):
    """Moving and turning the whole system leaves joint accelerations, H*, c*, energy unchanged
    and turns J*, the hand pose and the base accelerations with it."""
    from conftest import random_state

    robot = paper_loaded
    n = robot.n
    x = random_state(robot, 11)
    tau = np.random.default_rng(11).normal(size=n) * 10
    G = Rotation.random(random_state=12)
    t = np.array([3.0, -2.0, 5.0])
    parts = robot.split(x)
    y = robot.state(parts["q"], parts["qd"], r_B=G.apply(parts["r_B"]) + t,
                    quat_B=(G * Rotation.from_quat(parts["quat_B"])).as_quat(),
                    v_B=G.apply(parts["v_B"]), w_B=G.apply(parts["w_B"]))
    Rg = G.as_matrix()
    fx, fy = robot.forward_dynamics(x, tau), robot.forward_dynamics(y, tau)
    assert np.allclose(fx[13 + n :], fy[13 + n :], rtol=1e-10, atol=1e-12)
    assert np.allclose(Rg @ fx[7 + n : 10 + n], fy[7 + n : 10 + n], atol=1e-12)
    assert np.allclose(Rg @ fx[10 + n : 13 + n], fy[10 + n : 13 + n], atol=1e-12)
    for a, b in zip(robot.generalized_inertia(x), robot.generalized_inertia(y)):
        assert np.allclose(a, b, rtol=1e-10, atol=1e-10)
    assert np.isclose(robot.kinetic_energy(x), robot.kinetic_energy(y), rtol=1e-12)
    B = np.kron(np.eye(2), Rg)
    assert np.allclose(B @ robot.generalized_jacobian(x), robot.generalized_jacobian(y), atol=1e-12)
    assert np.allclose(B @ robot.generalized_jacobian_drift(x), robot.generalized_jacobian_drift(y), atol=1e-10)
    (px, Rx), (py, Ry) = robot.hand_pose(x), robot.hand_pose(y)
    assert np.allclose(Rg @ px + t, py) and np.allclose(Rg @ Rx, Ry)
