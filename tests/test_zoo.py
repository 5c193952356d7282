"""The robot zoo (framework/zoo.py): every part of the framework on robots it was not written for.

Twenty seeded robots, 3 to 9 joints, five of them trees (a second arm on the base), bases of 200 to 5000 kg,
skewed axes, turned frames, full inertias and payloads of up to 30 % of the arm. Each is written as URDF and
read back, and checked: the core against Pinocchio; noise-free MC and EM identification from Pinocchio's
records; every built-in controller with the true model; adaptive RAC from the nominal model; NMPC against RAC
at 20 Hz (six robots of 3 to 7 joints: :data:`NMPC_ZOO`).

The zoo's models run in CasADi's virtual machine (``FFSR_JIT=0`` while this module runs): their functions are
evaluated a few thousand times here, which costs less than compiling them (a cold cache would compile about
10 s of C per robot); the compiled code is the same expressions, tested on the paper's robots elsewhere. The
closed loops run over the first :data:`WINDOW` s of each path (:data:`SHORT` s for computed torque and NMPC):
the acceleration phase, where a wrong law shows at once; the full paths, compiled, are benchmarks/bench_zoo.py's
(the table of the report).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import ROOT, random_state
from helpers import require
from independent import PinocchioLogs
from test_dynamics_oracle import Oracle, interpreted, rel  # noqa: F401 (interpreted: the module docstring)

from controllers.adaptive import AdaptiveRAC
from controllers.closed_loop import simulate_closed_loop
from controllers.computed_torque import ComputedTorque
from controllers.gains import pole_placement
from controllers.loop import simulate_runs
from controllers.nmpc import NonlinearMPC
from controllers.rac import ResolvedAccelerationController
from controllers.reactionless import ReactionlessRAC
from controllers.task import Task
from framework import load_robot, zoo
from framework.identification import Regressors, Trial, interior_samples, phi_of, solve
from framework.identification.likelihood import scales
from framework.inertia import from_sharp, theta_of_phi
from framework.studies import load_config
from framework.studies.tracking import setup

pin = require("pinocchio", "the independent dynamics of the zoo: pip install pin")

# (seed, joints, tree): 3 to 9 joints, most of them small (a robot's cost here grows with its joints), five trees
ZOO = [(1, 3, False), (2, 3, False), (3, 3, False), (21, 3, False), (4, 4, True), (5, 4, False), (6, 4, False),
       (7, 4, False), (22, 4, False), (8, 5, True), (9, 5, False), (10, 5, False), (11, 5, False), (12, 6, True),
       (13, 6, False), (15, 7, True), (16, 7, False), (17, 7, False), (18, 8, True), (20, 9, False)]
IDS = [f"zoo{s}-{n}{'t' if t else ''}" for s, n, t in ZOO]
GAINS = pole_placement(4.0, 1.0)
WINDOW = 1.0  # s of each path the loops run: its acceleration phase (the peak acceleration is at T/4, 0.75-1 s)
SHORT = 0.6  # s: computed torque (its reference integrated, and differenced for a redundant task), NMPC, the rest
TIGHT = dict(rtol=1e-7, atol=1e-9, dt=0.01)
# NMPC's robots (it costs 0.5-1.7 s of CPU a robot here): one of each joint count, trees and chains, redundant
# position tasks (4 to 7 joints) and a 7-joint pose task (controllers/nmpc.py's docstring: the arm's self-motion)
NMPC_ZOO = ["zoo1-3", "zoo4-4t", "zoo9-5", "zoo12-6t", "zoo15-7t", "zoo16-7"]
EXACT = 1e-6  # m or rad: an exact law at these tolerances (measured 1e-11 to 2e-8; a nominal model errs by mm)


class Case:
    """A zoo robot as a test sees it: the specimen, its file, the nominal robot, the plant, start and path."""

    def __init__(self, folder, seed, joints, tree):
        self.specimen = zoo.specimen(seed, joints, tree)
        self.urdf = self.specimen.write(folder)
        self.robot = load_robot(self.urdf)
        self.plant = self.robot.with_payload(**self.specimen.payload)
        self.x0 = self.specimen.start(self.plant)
        self.path = self.specimen.path(self.plant)
        self.task = Task(self.specimen.task)
        self.joint = self.plant.description.bodies[self.plant.description.body_index(
            self.specimen.payload["link"])].joint

    def task_error(self, run) -> float:
        """The peak of the task's error: the hand position's (m) or, for an orientation task, the angle's (rad)."""
        return float(run.position_error.max() if self.task.dofs != "orientation" else run.orientation_error.max())


@pytest.fixture(scope="module", params=ZOO, ids=IDS)
def case(request, tmp_path_factory):
    made = Case(tmp_path_factory.mktemp("zoo"), *request.param)
    made.id = IDS[ZOO.index(request.param)]
    return made


def test_the_zoo_spans_what_it_claims():
    """Over the twenty: every joint count of 3 to 9, trees, light and heavy bases, pose and position tasks; NMPC's
    robots every joint count of 3 to 7, trees and chains."""
    counts = {n for _, n, _ in ZOO}
    assert counts == set(range(3, 10)) and sum(t for _, _, t in ZOO) >= 5 and len(ZOO) >= 20
    nmpc = [ZOO[IDS.index(name)] for name in NMPC_ZOO]  # (a 7-joint chain's task is the pose, a tree's the position)
    assert {n for _, n, _ in nmpc} == set(range(3, 8)) and {(n, t) for _, n, t in nmpc} >= {(7, False), (7, True)}
    assert {t for _, _, t in nmpc} == {True, False}


def test_the_file_is_awkward_in_every_way_it_should_be(case):
    sp, robot = case.specimen, case.robot
    assert 200 <= sp.base_mass <= 5000 and 0.05 <= sp.payload_fraction <= 0.30
    assert robot.n == sp.joints and (len(sp.other) > 0) == sp.tree
    root = ET.fromstring(sp.urdf)
    for joint in root.findall("joint"):
        if joint.get("type") == "fixed":
            continue
        rpy = np.array([float(v) for v in joint.find("origin").get("rpy").split()])
        assert Rotation.from_euler("xyz", rpy).magnitude() >= zoo.MIN_FRAME_TURN_RAD - 1e-9  # a turned frame
        axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
        off = np.degrees(np.arccos(np.abs(axis) / np.linalg.norm(axis))).min()
        assert off >= zoo.MIN_AXIS_ANGLE_DEG - 1e-6  # skewed in its own frame
    bodies = robot.description.bodies
    for k, body in enumerate(bodies):
        I, c = body.inertial.inertia, body.inertial.com
        off_diagonal = np.abs(I - np.diag(np.diag(I))).max()
        assert off_diagonal > 1e-3 * np.abs(I).max()  # principal axes turned
        ends = [b.origin_xyz for b in bodies if b.parent == k] or [robot.description.frames["hand"].xyz]
        if k > 0:  # the mass centre off the link's line, from its joint to the next (or to the hand)
            axis = ends[0] / np.linalg.norm(ends[0])
            assert np.linalg.norm(c - (c @ axis) * axis) > 0.01
    # the file's limits are what the reader gives, and the start pose and path keep them
    limits = robot.joint_limits
    for j, joint in enumerate(j for j in root.findall("joint") if j.get("type") != "fixed"):
        limit = joint.find("limit")
        assert limits.effort[j] == float(limit.get("effort")) and limits.velocity[j] == float(limit.get("velocity"))
        if joint.get("type") == "continuous":
            assert limits.lower[j] == -np.inf and limits.upper[j] == np.inf
        else:
            assert (limits.lower[j], limits.upper[j]) == (float(limit.get("lower")), float(limit.get("upper")))
    q0 = np.array(sp.q0)
    assert np.all(q0 > limits.lower + zoo.LIMIT_MARGIN - 1e-9) and np.all(q0 < limits.upper - zoo.LIMIT_MARGIN + 1e-9)
    assert zoo.task_sigma(case.plant, case.x0, sp.task) >= 1.5 * zoo.SIGMA_MIN


def test_the_same_seed_gives_the_same_robot():
    first, again = zoo.specimen(*ZOO[7]), zoo.specimen(*ZOO[7])
    assert again.urdf == first.urdf and again.q0 == first.q0 and again.payload["mass"] == first.payload["mass"]
    assert zoo.specimen(ZOO[7][0] + 100, *ZOO[7][1:]).urdf != first.urdf


@pytest.mark.parametrize("seed", [0, 1])
def test_the_core_matches_pinocchio(case, seed):
    """Forward and inverse dynamics, mass matrix, momentum, hand pose and Jacobian at generic states."""
    plant = case.plant
    o = Oracle(case.urdf, plant, case.specimen.payload, joint=case.joint)
    x = random_state(plant, seed)
    tau = np.random.default_rng(seed).normal(size=plant.n) * 20
    a = pin.aba(o.model, o.data, o.q(x), o.v(x), o.tau(tau))
    assert rel(plant.forward_dynamics(x, tau)[7 + plant.n :], o.nu_dot(x, a)) < 1e-10
    nu_dot = np.random.default_rng(seed + 10).normal(size=6 + plant.n)
    tau_pin = pin.rnea(o.model, o.data, o.q(x), o.v(x), o.a(x, nu_dot))
    assert rel(plant.inverse_dynamics(x, nu_dot)[6:], tau_pin[6:][np.argsort(o.order)]) < 1e-10
    pin.computeCentroidalMomentum(o.model, o.data, o.q(x), o.v(x))
    com = pin.centerOfMass(o.model, o.data, o.q(x))
    P, L = plant.momentum(x)
    assert rel(P, o.data.hg.linear) < 1e-11 and rel(L, o.data.hg.angular + np.cross(com, o.data.hg.linear)) < 1e-11
    frame = o.model.getFrameId(plant.hand)
    pin.framesForwardKinematics(o.model, o.data, o.q(x))
    p, R = plant.hand_pose(x)
    assert np.allclose(p, o.data.oMf[frame].translation, atol=1e-12)
    assert np.allclose(R, o.data.oMf[frame].rotation, atol=1e-12)
    J_pin = pin.computeFrameJacobian(o.model, o.data, o.q(x), frame, pin.LOCAL_WORLD_ALIGNED)
    assert np.allclose(plant.fixed_base_jacobian(x)[0], J_pin[:, 6:][:, np.argsort(o.order)], atol=1e-11)
    # J* under zero momentum: the hand twist of a zero-momentum state, by Pinocchio's Jacobian
    xz = plant.zero_momentum_state(x[7 : 7 + plant.n], x[13 + plant.n :], r_B=x[:3], quat_B=x[3:7])
    J_star = plant.generalized_jacobian(xz)
    assert np.allclose(J_star @ xz[13 + plant.n :], J_pin @ o.v(xz), atol=1e-10)


def _trials(case) -> list[Trial]:
    """One trial per joint of the hand's arm from the start pose (0.4 rad in 1.5 s), and one of all of them."""
    arm = case.specimen.arm
    trials = [Trial(j, case.specimen.q0, {j: 0.4}, 1.5) for j in arm]
    return trials + [Trial("all", case.specimen.q0, {j: 0.3 * (-1) ** k for k, j in enumerate(arm)}, 1.5)]


@pytest.fixture(scope="module")
def records(case):
    """Pinocchio's exact records of the trials (the base signals from its free-floating dynamics), 8 samples each."""
    sim = PinocchioLogs(pin, case.urdf, case.joint, case.specimen.payload)
    return [sim.record(case.robot.joint_names, trial.motion(case.robot), interior_samples(0.0, trial.duration, 8))
            for trial in _trials(case)]


@pytest.mark.parametrize("method", ["MC", "EM"])
def test_noise_free_identification_recovers_the_payload(case, records, method):
    """Every determined parameter to 1e-8 of its scale; the undetermined directions, if any, are truly
    undetermined: Pinocchio's records of the payload moved along one of them are the same records."""
    payload = case.specimen.payload
    A, y = Regressors(case.robot, payload["link"]).stack(np.vstack([r.measurements() for r in records]), method)
    estimate = solve(A, y, method)
    truth = phi_of(payload["mass"], payload["com"], payload["inertia"])
    if estimate.full_rank:
        theta_true = theta_of_phi(truth)
        error = (theta_of_phi(estimate.phi) - theta_true) / scales(theta_true)
        assert np.abs(error).max() < 1e-8, error
        return
    norms = np.linalg.norm(A, axis=0)  # the null space of the column-scaled stack, as solve() finds it
    _, s, Vt = np.linalg.svd(A / norms, full_matrices=False)
    null = Vt[s <= 1e-9 * s[0]] / norms
    assert len(null) == 10 - estimate.rank
    signals = ("v_B", "w_B") if method == "MC" else ("v_B", "w_B", "a_B", "alpha_B")
    for direction in null:
        moved = theta_of_phi(truth + 0.01 * direction * np.abs(truth).max() / np.abs(direction).max())
        other = PinocchioLogs(pin, case.urdf, case.joint, dict(mass=moved[0], com=moved[1:4],
                                                             inertia=from_sharp(moved[4:])))
        for trial, rec in zip(_trials(case), records):
            again = other.record(case.robot.joint_names, trial.motion(case.robot), rec.t)
            for name in signals:
                assert np.abs(again.signals[name] - rec.signals[name]).max() <= 1e-9 * np.abs(rec.signals[name]).max()
    determined = [k for k, name in enumerate(estimate.determined) if estimate.determined[name]]
    assert np.abs(estimate.phi - truth)[determined].max() <= 1e-8 * np.abs(truth).max()


def _run(case, controller, rate=None, window=WINDOW):
    return simulate_closed_loop(case.plant, controller, case.x0, window, rate, **TIGHT)


def test_rac_and_computed_torque_with_the_true_model_are_exact(case):
    """The task error of both laws with the true model stays at the integrator's level while the hand moves."""
    rac = _run(case, ResolvedAccelerationController(case.plant, case.path, GAINS, task=case.task))
    computed = ComputedTorque(case.plant, case.path, task=case.task)
    computed.TOLERANCES = {"rtol": 1e-8, "atol": 1e-10}  # its reference's integration (1e-11 by default)
    computed = _run(case, computed, window=SHORT)
    moved = np.linalg.norm(case.path(SHORT).p - case.path(0.0).p) if case.task.dofs != "orientation" else 1.0
    assert moved > 0.005  # the hand moves: an error would show
    assert case.task_error(rac) < EXACT, case.task_error(rac)
    assert case.task_error(computed) < EXACT, case.task_error(computed)


def test_continuous_compiled_runs_side_by_side_are_their_runs_alone_on_a_redundant_tree(tmp_path):
    """Eight models of a skewed 8-joint tree's payload (its pose task: the compiled law's), integrated side by side:
    each within the tolerance of its run alone, and not another model's run."""
    case = Case(tmp_path, 18, 8, True)
    link, payload = case.specimen.payload["link"], {k: v for k, v in case.specimen.payload.items() if k != "link"}
    models = [case.robot.with_payload(link, **{**payload, "mass": payload["mass"] * (0.9 + 0.025 * k)})
              for k in range(8)]
    controllers = lambda: [ResolvedAccelerationController(m, case.path, GAINS, task=case.task) for m in models]
    together = simulate_runs(case.plant, controllers(), case.x0, 0.5, compiled=True, **TIGHT)
    alone = [simulate_runs(case.plant, [c], case.x0, 0.5, compiled=True, **TIGHT)[0] for c in controllers()]
    assert [r.trajectory.solver.get("runs") for r in together] == [8] * 8
    gaps = [np.abs(a.trajectory.x - b.trajectory.x).max() / np.abs(b.trajectory.x).max()
            for a, b in zip(together, alone)]
    assert max(gaps) < 1e-7, gaps  # the tolerance asked for (rtol 1e-7)
    peaks = sorted(r.metrics["max_position_error_m"] for r in together)
    assert min(np.diff(peaks)) > 1e-6  # each model's own run: their peaks differ by far more than the gaps


def test_the_redundancy_choices_keep_the_task_exact(case):
    """A redundant arm (more joints than its task's dimension) with joint centring and with the reaction null
    space: the hand as exact as with the minimum norm, and the base turns less with the reaction null space."""
    if not case.task.redundant(case.plant):
        pytest.skip("as many joints as the task's dimension")
    centring = Task(case.task.dofs, "joint_centring")
    run = _run(case, ResolvedAccelerationController(case.plant, case.path, GAINS, task=centring), window=SHORT)
    assert case.task_error(run) < EXACT
    still = _run(case, ReactionlessRAC(case.plant, case.path, GAINS, task=case.task), window=SHORT)
    plain = _run(case, ResolvedAccelerationController(case.plant, case.path, GAINS, task=case.task), window=SHORT)
    assert case.task_error(still) < EXACT
    assert still.effort["max_base_rotation_rad"] < plain.effort["max_base_rotation_rad"]


def test_adaptive_from_the_nominal_model_tracks_to_a_millimetre(case):
    adaptive = AdaptiveRAC(case.robot, case.path, GAINS, case.specimen.payload["link"], task=case.task)
    run = _run(case, adaptive, rate=100.0, window=SHORT)
    assert case.task_error(run) <= 1e-3, case.task_error(run)
    assert run.steps.diagnostics["updated"].sum() >= 1  # it identified the payload


def test_nmpc_with_the_true_model_is_within_twice_rac(case):
    """At 20 Hz, the same (true) model, over the first 0.6 s (12 steps; the full paths: benchmarks/bench_zoo.py):
    the peak task error at most twice RAC's, every step converged, none sent by the fallback. On :data:`NMPC_ZOO`
    (every robot of up to 7 joints, NMPC's target: bench_zoo.py)."""
    if case.id not in NMPC_ZOO:
        pytest.skip("NMPC on the robots of NMPC_ZOO")
    nmpc = NonlinearMPC(case.plant, case.path, task=case.task, fallback="rac", gains=GAINS)
    nmpc = _run(case, nmpc, rate=20.0, window=SHORT)
    rac = _run(case, ResolvedAccelerationController(case.plant, case.path, GAINS, task=case.task), rate=20.0,
               window=SHORT)
    d = nmpc.steps.diagnostics
    assert case.task_error(nmpc) <= 2 * case.task_error(rac), (case.task_error(nmpc), case.task_error(rac))
    assert d["converged"].mean() >= 0.95 and d["fallback"].sum() == 0  # (95 % of 12 steps: all of them)


def test_the_example_position_task_is_a_zoo_robot_with_its_limits():
    """studies/examples/position_task.toml (studies/examples/make_zoo.py): the 5-joint zoo robot of seed 9, its
    file as the generator writes it, the position task and the file's efforts as torque limits."""
    assert (ROOT / "studies" / "robots" / "zoo9.urdf").read_text() == zoo.specimen(9, 5, False).urdf
    s = setup(load_config(ROOT / "studies" / "examples" / "position_task.toml"))
    assert s.task.dofs == "position" and s.plant.n == 5
    assert np.all(s.torque_limit == s.plant.joint_limits.effort) and np.all(np.isfinite(s.torque_limit))
    assert {choice.type for choice in s.choices} == {"rac", "computed_torque", "adaptive", "nmpc", "reactionless"}
