"""Simulation: conservation laws over long runs, prescribed motions, held torques, failures."""

import numpy as np
import pytest

import framework as fw
from framework.errors import SimulationError

TIGHT = dict(rtol=1e-11, atol=1e-13)


@pytest.fixture(scope="module")
def moving_start(paper_loaded):
    q = np.array([0.1, 0.5, -0.4, 0.3, 0.2, 0.1])
    qd = np.array([0.3, -0.2, 0.4, 0.1, -0.5, 0.6])
    return paper_loaded.zero_momentum_state(q, qd)


def test_zero_torque_motion_conserves_momentum_and_energy(paper_loaded, moving_start):
    traj = fw.simulate(paper_loaded, moving_start, 10.0, **TIGHT)
    assert np.ptp(traj.q, axis=0).max() > 1.0  # the arm really moves
    drift = traj.momentum_drift()
    assert drift["linear_rel"] < 1e-9 and drift["angular_rel"] < 1e-9
    assert np.ptp(traj.energy) < 1e-9 * traj.energy[0]


def test_torque_driven_motion_conserves_momentum(paper_loaded, moving_start):
    pulse = fw.SinePulse(6, 1, 80.0, 3.0, 0.0, 6.0)
    traj = fw.simulate(paper_loaded, moving_start, 10.0, torque=pulse, **TIGHT)
    assert np.ptp(traj.energy) > 1.0  # the torque does work
    drift = traj.momentum_drift()
    assert drift["linear_rel"] < 1e-9 and drift["angular_rel"] < 1e-9


def test_nonzero_momentum_is_conserved_too(skewed):
    from conftest import random_state

    x0 = random_state(skewed, 2, speed=0.3)
    traj = fw.simulate(skewed, x0, 3.0, torque=np.ones(skewed.n), **TIGHT)
    P, L = traj.momentum
    assert np.linalg.norm(P[0]) > 1.0
    assert np.abs(P - P[0]).max() < 1e-9 * np.linalg.norm(P[0])
    assert np.abs(L - L[0]).max() < 1e-9 * np.linalg.norm(L[0])
    # the system mass centre moves on a straight line at P / m
    com = np.array([skewed.system_com(x) for x in traj.x])
    assert np.allclose(com, com[0] + np.outer(traj.t, P[0] / skewed.total_mass), atol=1e-9)


def test_prescribed_joint_motion_follows_profile(paper_loaded):
    motion = fw.JointMotion.one(np.zeros(6), 1, fw.CosineRamp(0.0, 1.0, np.pi / 2))
    traj = fw.simulate(paper_loaded, paper_loaded.rest_state(), np.pi / 2, motion=motion, **TIGHT)
    expected = np.array([motion(t)[0] for t in traj.t])
    assert np.abs(traj.q - expected).max() < 1e-8
    assert abs(traj.q[-1, 1] - 1.0) < 1e-8
    locked = [0, 2, 3, 4, 5]
    assert np.abs(traj.qd[:, locked]).max() < 1e-12
    drift = traj.momentum_drift()
    assert drift["linear_rel"] < 1e-9 and drift["angular_rel"] < 1e-9
    # the recorded torques reproduce the motion through the forward dynamics
    k = len(traj.t) // 3
    qdd = paper_loaded.forward_dynamics(traj.x[k], traj.tau[k])[13 + 6 :]
    assert np.allclose(qdd, motion(traj.t[k])[2], atol=1e-8)


def test_solver_failure_reports_time(paper_loaded, moving_start):
    def bad(t, x):
        return np.full(6, np.nan) if t > 0.3 else np.zeros(6)

    with pytest.raises(SimulationError, match=r"t = 0\.3"):
        fw.simulate(paper_loaded, moving_start, 1.0, torque=bad)


def test_bad_simulation_requests(paper_loaded, moving_start):
    with pytest.raises(SimulationError, match="needs 25 values"):
        fw.simulate(paper_loaded, moving_start[:-1], 1.0)
    with pytest.raises(SimulationError, match="t_end must be positive"):
        fw.simulate(paper_loaded, moving_start, 0.0)
    with pytest.raises(SimulationError, match="torque needs 6 values"):
        fw.simulate(paper_loaded, moving_start, 1.0, torque=np.ones(5))


def test_output_times_end_exactly_on_t_end():
    from framework.simulate import output_times

    assert output_times(1.2, 0.05)[-1] == 1.2 and len(output_times(1.2, 0.05)) == 25
    assert np.allclose(output_times(1.0, 0.3), [0, 0.3, 0.6, 0.9, 1.0])
