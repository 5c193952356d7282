"""Our dynamics against Pinocchio's free-flyer algorithms (an independent implementation).

Pinocchio's free-flyer velocity is the base twist in the base frame,
``[R^T v_B; R^T w_B]``, and its base acceleration the derivative of that
body-frame twist, so ``dv_B/dt = R a_lin + w_B x v_B`` and ``dw_B/dt = R a_ang``.
Continuous joints are (cos, sin) pairs in Pinocchio's configuration.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import OBJECT, PAPER_URDF, SKEWED_URDF, random_state
from helpers import require

import framework as fw

pin = require("pinocchio", "the independent dynamics oracle: pip install pin")


@pytest.fixture(scope="module", autouse=True)
def interpreted():
    """The module's functions in CasADi's virtual machine (``FFSR_JIT=0``), for a module whose robots are its own
    (not the session's, which would keep the interpreted functions for the modules after it) and whose functions
    are called too few times to pay for compiling them cold (the compiled code is the same expressions: the
    paper's robots' elsewhere). Imported by the modules that use it (tests/test_zoo.py, test_actuated.py,
    test_generalized.py)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FFSR_JIT", "0")
        yield


class Oracle:
    """A Pinocchio model of the same URDF and conversions of our state to its (q, v)."""

    def __init__(self, path, robot, payload=None, free=True, joint="joint6"):
        self.model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer()) if free else \
            pin.buildModelFromUrdf(str(path))
        self.model.gravity.setZero()
        if payload is not None:
            j = self.model.getJointId(joint)  # the joint of the payload's body
            self.model.inertias[j] = pin.Inertia(payload["mass"], np.array(payload["com"]), payload["inertia"])
        self.data = self.model.createData()
        self.robot = robot
        offset = 2 if free else 1  # universe (and free flyer) come first
        self.order = [robot.joint_names.index(self.model.names[j]) for j in range(offset, self.model.njoints)]
        self.free = free

    def q(self, x):
        parts = self.robot.split(x)
        joints = []
        for k, j in enumerate(self.order):
            joint = self.model.joints[k + (2 if self.free else 1)]
            angle = parts["q"][j]
            joints.append([np.cos(angle), np.sin(angle)] if joint.nq == 2 else [angle])
        base = [parts["r_B"], parts["quat_B"] / np.linalg.norm(parts["quat_B"])] if self.free else []
        return np.concatenate([np.ravel(v) for v in base + joints])

    def v(self, x):
        parts = self.robot.split(x)
        qd = parts["qd"][self.order]
        if not self.free:
            return qd
        R = Rotation.from_quat(parts["quat_B"]).as_matrix()
        return np.concatenate([R.T @ parts["v_B"], R.T @ parts["w_B"], qd])

    def tau(self, tau):
        return np.concatenate([np.zeros(6), tau[self.order]]) if self.free else tau[self.order]

    def nu_dot(self, x, a):
        """Pinocchio's acceleration -> our [dv_B, dw_B, qdd]."""
        parts = self.robot.split(x)
        R = Rotation.from_quat(parts["quat_B"]).as_matrix()
        qdd = np.empty(self.robot.n)
        qdd[self.order] = a[6:]
        return np.concatenate([R @ a[:3] + np.cross(parts["w_B"], parts["v_B"]), R @ a[3:6], qdd])

    def a(self, x, nu_dot):
        """Our [dv_B, dw_B, qdd] -> Pinocchio's acceleration."""
        parts = self.robot.split(x)
        R = Rotation.from_quat(parts["quat_B"]).as_matrix()
        lin = R.T @ (nu_dot[:3] - np.cross(parts["w_B"], parts["v_B"]))
        return np.concatenate([lin, R.T @ nu_dot[3:6], nu_dot[6:][self.order]])


CASES = {
    "paper6dof+object": (PAPER_URDF, OBJECT),
    "skewed tree": (SKEWED_URDF, None),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    path, payload = CASES[request.param]
    robot = fw.load_robot(path)
    if payload is not None:
        robot = robot.with_payload(**payload)
    return robot, Oracle(path, robot, payload)


SEEDS = range(4)


def rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


@pytest.mark.parametrize("seed", SEEDS)
def test_forward_dynamics_matches_aba(case, seed):
    robot, o = case
    x = random_state(robot, seed)
    tau = np.random.default_rng(seed).normal(size=robot.n) * 20
    a = pin.aba(o.model, o.data, o.q(x), o.v(x), o.tau(tau))
    xdot = robot.forward_dynamics(x, tau)
    n = robot.n
    assert rel(xdot[7 + n :], o.nu_dot(x, a)) < 1e-11
    # position rates: base velocity, quaternion rate, joint rates
    assert np.allclose(xdot[:3], x[7 + n : 10 + n])
    assert np.allclose(xdot[7 : 7 + n], x[13 + n :])


@pytest.mark.parametrize("seed", SEEDS)
def test_mass_matrix_matches_crba(case, seed):
    robot, o = case
    x = random_state(robot, seed)
    M = pin.crba(o.model, o.data, o.q(x))
    M = np.triu(M) + np.triu(M, 1).T
    R = Rotation.from_quat(x[3:7]).as_matrix()
    n = robot.n
    # our nu maps to Pinocchio's v by T = diag(R^T, R^T, P) (P: joint order)
    T = np.zeros((6 + n, 6 + n))
    T[:3, :3] = R.T
    T[3:6, 3:6] = R.T
    T[6 + np.arange(n), 6 + np.array(o.order)] = 1.0
    assert rel(robot.mass_matrix(x), T.T @ M @ T) < 1e-12


@pytest.mark.parametrize("seed", SEEDS)
def test_inverse_dynamics_matches_rnea(case, seed):
    robot, o = case
    x = random_state(robot, seed)
    nu_dot = np.random.default_rng(seed + 10).normal(size=6 + robot.n)
    tau_pin = pin.rnea(o.model, o.data, o.q(x), o.v(x), o.a(x, nu_dot))
    Q = robot.inverse_dynamics(x, nu_dot)
    assert rel(Q[6:], tau_pin[6:][np.argsort(o.order)]) < 1e-11
    # Pinocchio's base wrench is in the base frame about its origin; ours in Σ_I about the base origin
    R = Rotation.from_quat(x[3:7]).as_matrix()
    assert rel(Q[:3], R @ tau_pin[:3]) < 1e-11
    assert rel(Q[3:6], R @ tau_pin[3:6]) < 1e-11


@pytest.mark.parametrize("seed", SEEDS)
def test_momentum_and_energy(case, seed):
    robot, o = case
    x = random_state(robot, seed)
    q, v = o.q(x), o.v(x)
    pin.computeCentroidalMomentum(o.model, o.data, q, v)
    com = pin.centerOfMass(o.model, o.data, q)
    P_ref = o.data.hg.linear
    L_ref = o.data.hg.angular + np.cross(com, P_ref)  # about Σ_I's origin
    P, L = robot.momentum(x)
    assert rel(P, P_ref) < 1e-12 and rel(L, L_ref) < 1e-12
    assert rel(robot.system_com(x), com) < 1e-12
    pin.ccrba(o.model, o.data, q, v)  # centroidal inertia: about the mass centre, Σ_I axes
    mass, c, inertia = robot.system_inertia(x)
    assert mass == pytest.approx(o.data.Ig.mass, rel=1e-12) and rel(c, com) < 1e-12
    assert rel(inertia, o.data.Ig.inertia) < 1e-12
    assert abs(robot.kinetic_energy(x) - pin.computeKineticEnergy(o.model, o.data, q, v)) < 1e-10 * robot.kinetic_energy(x)


@pytest.mark.parametrize("seed", SEEDS)
def test_hand_pose_and_fixed_base_jacobian(case, seed):
    robot, o = case
    x = random_state(robot, seed)
    q = o.q(x)
    frame = o.model.getFrameId(robot.hand)
    pin.framesForwardKinematics(o.model, o.data, q)
    placement = o.data.oMf[frame]
    p, R = robot.hand_pose(x)
    assert np.allclose(p, placement.translation, atol=1e-12) and np.allclose(R, placement.rotation, atol=1e-12)
    J_pin = pin.computeFrameJacobian(o.model, o.data, q, frame, pin.LOCAL_WORLD_ALIGNED)
    J, _ = robot.fixed_base_jacobian(x)
    assert np.allclose(J, J_pin[:, 6:][:, np.argsort(o.order)], atol=1e-12)
    # the hand twist from the full state, with the base moving
    twist = robot.hand_velocity(x)
    assert np.allclose(twist, J_pin @ o.v(x), atol=1e-11)
    # every named frame, merged links included
    for name in robot.description.frames:
        f = o.data.oMf[o.model.getFrameId(name)]
        p, R = robot.frame_pose(x, name)
        assert np.allclose(p, f.translation, atol=1e-12) and np.allclose(R, f.rotation, atol=1e-12), name


@pytest.mark.parametrize("seed", SEEDS)
def test_prescribed_dynamics_leave_no_wrench_on_the_base(case, seed):
    """Base acceleration for given joint accelerations: Pinocchio's M and nle give the same."""
    robot, o = case
    x = random_state(robot, seed)
    qdd = np.random.default_rng(seed + 20).normal(size=robot.n)
    q, v = o.q(x), o.v(x)
    M = pin.crba(o.model, o.data, q)
    M = np.triu(M) + np.triu(M, 1).T
    nle = pin.nonLinearEffects(o.model, o.data, q, v)
    qdd_pin = qdd[o.order]
    a_base = np.linalg.solve(M[:6, :6], -(M[:6, 6:] @ qdd_pin + nle[:6]))
    a = np.concatenate([a_base, qdd_pin])
    tau_pin = (M @ a + nle)[6:]
    xdot, tau = robot.prescribed_dynamics(x, qdd)
    n = robot.n
    assert rel(xdot[7 + n :], o.nu_dot(x, a)) < 1e-10
    assert rel(tau, tau_pin[np.argsort(o.order)]) < 1e-10


def test_huge_base_behaves_as_fixed_base_arm():
    """Limit: a base of huge mass and inertia barely moves; the arm's joint accelerations are
    those of a fixed-base arm (Pinocchio's fixed-base ABA) and J* tends to the fixed-base Jacobian."""
    from framework.urdf import Inertial

    robot = fw.load_robot(PAPER_URDF).with_payload(**OBJECT)
    scale = 1e9
    base = robot.description.bodies[0].inertial
    heavy = fw.Robot(robot.description.with_inertial(0, Inertial(base.mass * scale, base.com, base.inertia * scale)))
    fixed = Oracle(PAPER_URDF, heavy, OBJECT, free=False)
    rng = np.random.default_rng(3)
    for _ in range(3):
        q, qd, tau = rng.uniform(-2, 2, 6), rng.normal(size=6), rng.normal(size=6) * 50
        x = heavy.zero_momentum_state(q, qd, r_B=np.zeros(3))
        qdd = heavy.forward_dynamics(x, tau)[13 + 6 :]
        qdd_fixed = pin.aba(fixed.model, fixed.data, fixed.q(x), fixed.v(x), fixed.tau(tau))
        assert rel(qdd, qdd_fixed[np.argsort(fixed.order)]) < 1e-7
        J_star = heavy.generalized_jacobian(x)
        J_fixed, _ = heavy.fixed_base_jacobian(x)
        assert rel(J_star, J_fixed) < 1e-7
        # and for the real robot J* differs from the fixed-base Jacobian: the limit is not trivial
        assert rel(robot.generalized_jacobian(x), robot.fixed_base_jacobian(x)[0]) > 1e-2
