"""The actuated base: reaction wheels and thrusters (framework.actuators, framework.holds), identification with the
base held, and coordinated control (controllers.coordinated).

Independent checks: Pinocchio's free-flyer dynamics with the wheels as joints and the thrusters' wrench as an
external force on the root joint; conservation of momentum and the impulse balance along simulations; noise-free
identification, which must return the true body; the coordinated law with the base free against the
resolved-acceleration controller of the paper's robot with the wheels fused into its base (another law, another
model). The module's robots (its own) run in CasADi's virtual machine (test_dynamics_oracle.interpreted): cold,
that halves its CPU time (compiling them cost more than all their calls).
"""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import simpson

import framework as fw
from conftest import PAPER_URDF, ROOT, random_state
from framework.actuators import Actuators, Thrusters
from framework.errors import ConfigError, ModelError
from framework.identification import likelihood as lk
from framework.studies import estimators as es
from framework.studies import identification as ident
from framework.studies import load_config
from helpers import edit, edits
from test_dynamics_oracle import Oracle, interpreted, pin  # noqa: F401 (interpreted: its robots are its own)

WHEELED = ROOT / "tests" / "data" / "wheeled.urdf"
PAPER_WHEELS = ROOT / "studies" / "robots" / "paper6dof_wheels.urdf"
WHEELS = ["wheel_a", "wheel_b", "wheel_c"]
# link 3 of the test robot as a payload unlike the file's own (the nominal model is then not the truth)
PAYLOAD = dict(link="link3", mass=9.0, com=[0.2, -0.03, 0.02], inertia=np.array([[0.14, 0.02, -0.01],
                                                                                 [0.02, 0.45, 0.03],
                                                                                 [-0.01, 0.03, 0.5]]))


def wheeled(thrusters: bool = True, speed=1000.0, torque=1000.0):
    act = Actuators.make(WHEELS, speed, torque, Thrusters.ideal(500.0, 200.0) if thrusters else None)
    return fw.load_robot(WHEELED, actuators=act)


def rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


@pytest.fixture(scope="module")
def robot():
    return wheeled()


@pytest.mark.parametrize("seed", range(3))
def test_wheels_and_thrusters_match_pinocchio(robot, seed):
    """The forward dynamics with wheel torques and the base wrench: Pinocchio's ABA with the wheels as joints and
    the wrench as an external force on the free flyer (its local frame: the base frame, about the base origin)."""
    o = Oracle(WHEELED, robot)
    x = random_state(robot, seed)
    u = np.random.default_rng(seed).normal(size=robot.n_inputs) * 20
    fext = pin.StdVec_Force()
    for _ in range(o.model.njoints):
        fext.append(pin.Force.Zero())
    fext[1] = pin.Force(u[robot.n : robot.n + 3], u[robot.n + 3 :])
    a = pin.aba(o.model, o.data, o.q(x), o.v(x), o.tau(u[: robot.n]), fext)
    xdot = robot.forward_dynamics(x, u)
    assert rel(xdot[robot.layout.velocity], o.nu_dot(x, a)) < 1e-11
    # the inverse dynamics give the same wrench back, in Σ_I about the base origin
    R = robot.link_poses(x)[0][0]
    Q = robot.inverse_dynamics(x, xdot[robot.layout.velocity])
    assert rel(Q, np.r_[R @ u[robot.n : robot.n + 3], R @ u[robot.n + 3 :], u[: robot.n]]) < 1e-10


def test_momentum_is_conserved_with_the_wheels_spinning(robot):
    """Joint and wheel torques are internal: the total momentum (base, arm and wheels) does not change."""
    x0 = random_state(robot, 7, speed=0.5)
    u = np.r_[np.random.default_rng(3).normal(size=robot.n) * 5, np.zeros(6)]
    traj = fw.simulate(robot, x0, 1.0, torque=u, rtol=1e-12, atol=1e-13, dt=0.05)
    assert np.abs(traj.qd[:, list(robot.wheels)]).max() > 1.0  # the wheels do spin
    drift = traj.momentum_drift()
    assert drift["linear_rel"] < 1e-10 and drift["angular_rel"] < 1e-10


def test_the_momentum_changes_by_the_thrusters_impulse(robot):
    """With a constant base-frame wrench, P(t) - P(0) = ∫ R F dt and L_O(t) - L_O(0) = ∫ (R N + r_B x R F) dt."""
    x0 = random_state(robot, 11, speed=0.3)
    u = np.r_[np.random.default_rng(5).normal(size=robot.n) * 3, [40.0, -25.0, 10.0, 6.0, -4.0, 8.0]]
    traj = fw.simulate(robot, x0, 1.0, torque=u, rtol=1e-12, atol=1e-13, dt=0.001)
    R = np.array([robot.link_poses(x)[0][0] for x in traj.x])
    F, N = R @ u[robot.n : robot.n + 3], R @ u[robot.n + 3 :]
    moment = N + np.cross(traj.r_B, F)
    P, L = traj.momentum
    assert rel(P[-1] - P[0], simpson(F, x=traj.t, axis=0)) < 1e-9
    assert rel(L[-1] - L[0], simpson(moment, x=traj.t, axis=0)) < 1e-9
    assert np.linalg.norm(P[-1] - P[0]) > 10.0  # the impulse is not small


def _trial(robot, base):
    trial = fw.identification.Trial("t", (0.0, 0.4, 0.0, 0.0, 0.0, 0.0), {"joint1": 1.0, "joint2": 0.8}, 1.5,
                                    base=base)
    return fw.identification.run_trial(robot, trial, 500.0)


def test_held_trials_hold_the_base(robot):
    """attitude_hold: the base never turns and the momentum stays zero; pose_hold: the base is still, the wheels
    give the torque and the thrusters the force, and the record's impulse is the integral of that force."""
    traj = _trial(robot, "attitude_hold")
    assert np.abs(traj.w_B).max() < 1e-12 and np.abs(traj.v_B).max() > 1e-3
    drift = traj.momentum_drift()  # from zero: relative to the motion's momentum scale
    assert drift["linear_rel"] < 1e-9 and drift["angular_rel"] < 1e-9
    traj = _trial(robot, "pose_hold")
    assert np.abs(traj.x[:, robot.layout.velocity][:, :6]).max() < 1e-12
    record = fw.identification.exact_record(traj)
    assert np.abs(record.signals["N_B"]).max() < 1e-9 and np.abs(record.signals["F_B"]).max() > 1.0
    impulse = np.array([simpson(record.signals["F_B"][: k + 1], x=record.t[: k + 1], axis=0) for k in (300, 750)])
    assert rel(record.signals["P_B"][[300, 750]], impulse) < 1e-6


def robot_toml(urdf: Path, wheels: list[str], speed, torque: float, force: float, moment: float) -> str:
    """A config's ``[robot]`` with wheels and ideal thrusters, and their limits (up to ``[robot.payload]``)."""
    return f"""[robot]
urdf = "{urdf}"
wheels = {json.dumps(wheels)}
[robot.wheel_limits]
max_speed_rad_s = [{speed}]
max_torque_Nm = [{torque}]
[robot.thrusters]
type = "ideal"
max_force_N = [{force}]
max_torque_Nm = [{moment}]
"""


def payload_toml(payload: dict) -> str:
    """A config's ``[robot.payload]`` (the body :meth:`Robot.with_payload` takes) and ``[identify]`` of its link."""
    return f"""[robot.payload]
link = "{payload['link']}"
mass = {float(payload['mass'])}
com = {[float(c) for c in payload['com']]}
inertia = {np.asarray(payload['inertia'])[np.triu_indices(3)].tolist()}
[identify]
link = "{payload['link']}"
"""


def _config(tmp_path: Path, base: str, extra: str = "") -> dict:
    text = f"""study = "identification"
{robot_toml(WHEELED, WHEELS, 1000.0, 1000.0, 500.0, 200.0)}{payload_toml(PAYLOAD)}[trial_defaults]
amplitude = 1.5
duration = 1.5
base = "{base}"
[[trials]]
name = "a"
joints = ["joint1", "joint3"]
[[trials]]
name = "b"
joints = ["joint2", "joint3"]
q0_deg = [0, 0, 90]
[[trials]]
name = "c"
joints = ["joint1", "joint2"]
q0_deg = [0, 40, 0]
[sensors]
rate_hz = 200.0
{extra}"""
    path = tmp_path / f"{base}.toml"
    path.write_text(text)
    return load_config(path)


@pytest.mark.parametrize("base", ["free_floating", "attitude_hold", "pose_hold"])
def test_noise_free_identification_in_every_mode(tmp_path, base):
    """MC and EM, the paper's least squares and the maximum likelihood: the true body to 1e-8 of its scale."""
    _identifies_exactly(_config(tmp_path, base), base)


def _identifies_exactly(config: dict, base: str):
    """The config's trials identify the true body, noise-free, to 1e-8 of its scale: MC and EM, the paper's least
    squares and the maximum likelihood (which does not start at the truth: the robot file's body is 0.1 of scale
    away at least); the experiment."""
    exp = ident.Experiment(ident.experiment_spec(config))
    est = es.Estimators(exp, list(range(len(exp.trials))), ["paper", "ml"], 16)
    sigma = {"v_B": .01, "w_B": .01, "a_B": .01, "alpha_B": .01, "q": .01, "qd": .01, "qdd": .01, "F_B": 1.0,
             "N_B": 1.0}  # the likelihood's weights; the records stay exact
    truth, scale = lk.theta_of_phi(exp.truth), lk.scales(lk.theta_of_phi(exp.truth))
    body = exp.regressors.robot.inertial(exp.regressors.link)
    nominal = lk.theta_of(body.mass, body.com, body.inertia)  # where the likelihood may start: not the truth
    assert (np.abs(nominal - truth) / scale).max() > 0.1
    out = est.run_many(["MC", "EM"], [None], sigma)
    for method in ("MC", "EM"):
        for name, thetas in out[method].items():
            assert (np.abs(thetas[0] - truth) / scale).max() < 1e-8, (base, method, name)
    return exp


ZOO_WHEELS = {"wheel_x": (1, 0, 0), "wheel_y": (0, 1, 0), "wheel_z": (0, 0, 1)}


def _zoo_with_wheels(folder: Path):
    """A robot of the zoo (4 joints, turned frames, skewed axes, full inertias) with three momentum wheels added
    to its base (axisymmetric disks, 20 kg m^2 about their axis), its joint angle limits lifted (the test's trials
    move from the zoo's start pose), and the object it grasps."""
    from framework.zoo import specimen
    zoo = specimen(4, joints=4, tree=False)
    text = re.sub(r'type="revolute"', 'type="continuous"', zoo.urdf)
    text = re.sub(r' lower="[^"]*" upper="[^"]*"', "", text)
    wheels = ""
    for name, axis in ZOO_WHEELS.items():
        moments = [20.0 if a else 10.0 for a in axis]
        wheels += (f'  <joint name="{name}" type="continuous"><parent link="base"/><child link="{name}_link"/>'
                   f'<origin xyz="0.1 0.2 -0.1"/><axis xyz="{" ".join(map(str, axis))}"/>'
                   f'<limit effort="1000" velocity="1000"/></joint>\n'
                   f'  <link name="{name}_link"><inertial><mass value="20.0"/><inertia ixx="{moments[0]}" ixy="0" '
                   f'ixz="0" iyy="{moments[1]}" iyz="0" izz="{moments[2]}"/></inertial></link>\n')
    path = folder / "zoo_wheels.urdf"
    path.write_text(text.replace("</robot>", wheels + "</robot>"))
    return zoo, path


@pytest.mark.parametrize("base", ["free_floating", "attitude_hold", "pose_hold"])
def test_noise_free_identification_in_every_mode_on_a_zoo_robot(tmp_path, base):
    """The same on a zoo robot with wheels added to its base: MC and EM, least squares and maximum likelihood,
    the true body to 1e-8 of its scale in each mode."""
    zoo, urdf = _zoo_with_wheels(tmp_path)
    j1, j2, j3, j4 = zoo.arm
    q0 = [float(q) for q in np.degrees(zoo.q0)]
    text = f"""study = "identification"
{robot_toml(urdf, list(ZOO_WHEELS), 1000.0, 1000.0, 2000.0, 500.0)}{payload_toml(zoo.payload)}[trial_defaults]
amplitude = 0.6
duration = 2.0
base = "{base}"
q0_deg = {q0}
[[trials]]
name = "a"
joints = ["{j1}", "{j3}"]
[[trials]]
name = "b"
joints = ["{j2}", "{j4}"]
[[trials]]
name = "c"
joints = ["{j1}", "{j2}", "{j4}"]
[[trials]]
name = "d"
joints = ["{j3}", "{j4}"]
q0_deg = {[q + 30.0 for q in q0]}
[sensors]
rate_hz = 200.0
"""
    path = tmp_path / f"{base}.toml"
    path.write_text(text)
    exp = _identifies_exactly(load_config(path), base)
    assert exp.plant.wheels and (base == "free_floating") == (np.ptp(exp.records[0][0].w_B) > 1e-6)


def test_refusals_in_one_line(tmp_path):
    """A wheel that is not a joint of the base; thrusters without limits; a held base without its actuators."""
    with pytest.raises(ModelError, match=r"\[robot\] wheels: 'joint2' is not a joint of the base \(joints whose "
                                         r"parent is the base: joint1, wheel_a, wheel_b, wheel_c\)"):
        fw.load_robot(WHEELED, actuators=Actuators.make(["joint2"], 10.0, 10.0))
    with pytest.raises(ModelError, match="reaction wheels need limits"):
        Actuators.make(WHEELS)
    source = Path(_config(tmp_path, "free_floating")["_source"]).read_text()
    bad, messages = tmp_path / "bad.toml", []
    bad.write_text(edit(source, "max_force_N = [500.0]\n", ""))
    with pytest.raises(ConfigError, match=r"bad.toml \[robot.thrusters\]: thrusters need limits: max_force_N and "
                                          r"max_torque_Nm") as info:
        ident.Experiment(ident.experiment_spec(load_config(bad)))
    messages.append(str(info.value))
    bad.write_text(edits(source, ('wheels = ["wheel_a", "wheel_b", "wheel_c"]\n', ""),
                         ('base = "free_floating"', 'base = "attitude_hold"'),
                         ("[robot.wheel_limits]\nmax_speed_rad_s = [1000.0]\nmax_torque_Nm = [1000.0]\n", "")))
    with pytest.raises(ConfigError, match=r"base = 'attitude_hold' needs reaction wheels \(\[robot\] wheels\); "
                                          r"wheeled has none") as info:
        ident.Experiment(ident.experiment_spec(load_config(bad)))
    messages.append(str(info.value))
    assert all("\n" not in m for m in messages)


def test_a_thruster_layout_delivers_the_wanted_wrench_within_its_limits():
    """Twelve thrusters in pairs on a 2 m cube: a feasible wrench is delivered with no force wasted in opposed
    pairs, one beyond reach is cut (and said so), on/off thrusters deliver duty steps of 1 / pwm_steps."""
    layout = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            for side in (1.0, -1.0):  # two thrusters per direction, on opposite faces: forces and couples
                position, direction = np.zeros(3), np.zeros(3)
                position[(axis + 1) % 3], direction[axis] = side, sign
                layout.append({"position": position.tolist(), "direction": direction.tolist(), "max_force_N": 50.0})
    thrusters = Thrusters.of_layout(layout)
    wanted = np.array([30.0, -20.0, 10.0, 5.0, -8.0, 12.0])
    wrench, forces, cut = thrusters.realise(wanted)
    assert not cut and rel(wrench, wanted) < 1e-5 and np.all((forces >= 0) & (forces <= 50.0))
    assert thrusters.thrust(wanted) == pytest.approx(forces.sum()) and forces.sum() < 1.5 * np.abs(wanted[:3]).sum()
    wrench, forces, cut = thrusters.realise(np.array([400.0, 0, 0, 0, 0, 0]))
    assert cut and wrench[0] == pytest.approx(100.0) and forces.max() == pytest.approx(50.0)
    on_off = Thrusters.of_layout(layout, mode="on_off", pwm_steps=4)
    _, forces, _ = on_off.realise(wanted)
    assert np.allclose(forces / 50.0 * 4, np.round(forces / 50.0 * 4))
    with pytest.raises(ModelError, match=r"layout\[0\]: a thruster needs its limit max_force_N"):
        Thrusters.of_layout([{"position": [0, 0, 0], "direction": [1, 0, 0]}])


CONTROL = f"""study = "controllers"
{robot_toml(PAPER_WHEELS, ["wheel_x", "wheel_y", "wheel_z"], "SPEED", 8000.0, 1500.0, 500.0)}[robot.payload]
link = "link6"
mass = 105.0
com = [0.72, 0.0, 0.0]
inertia = [10.22, 13.22, 13.67]
[initial]
q_deg = [0, 75, -60, 60, 90, 90]
[path]
displacement = [-1.0, 0.5, 0.0]
duration = 2.0
[gains]
design = "poles"
bandwidth = 4.0
damping = 1.0
[gains.base]
bandwidth = 6.0
[simulation]
t_end = 2.0
rtol = 1e-10
atol = 1e-12
dt = 0.02
"""


def _runs(tmp_path, controllers: str, speed: float = 500.0) -> dict:
    from framework.setups import control
    from framework.studies import tracking
    path = tmp_path / "control.toml"
    path.write_text(CONTROL.replace("SPEED", str(speed)) + controllers)
    config = load_config(path)
    setup = tracking.setup(config)
    return setup, control.run_controllers(setup)


def _controller(name: str, model: str, options: str) -> str:
    return f'[[controllers]]\nname = "{name}"\nmodel = "{model}"\ntype = "coordinated"\noptions = {options}\n'


def test_coordinated_control_holds_the_base_with_the_true_model(tmp_path):
    """attitude: hand within 1e-6 m and base rotation within 1e-6 rad; pose: the base position too; and with the
    base free the law is the paper's RAC on the robot whose wheels are fused into its base (an independent law and
    model: the hand paths agree to the integrator's tolerance)."""
    s, runs = _runs(tmp_path, _controller("attitude", "true", '{ base = "attitude" }') +
                    _controller("pose", "true", '{ base = "pose" }') + _controller("free", "true", '{ base = "free" }'))
    for name in ("attitude", "pose"):
        run = runs[name]
        assert run.ok and run.position_error.max() < 1e-6 and run.base_rotation.max() < 1e-6, name
        assert np.abs(run.trajectory.qd[:, list(s.plant.wheels)]).max() > 1.0  # the wheels do the holding
    r_B = runs["pose"].trajectory.r_B
    assert np.linalg.norm(r_B - r_B[0], axis=1).max() < 1e-6
    assert np.linalg.norm(runs["attitude"].trajectory.r_B - r_B[0], axis=1).max() > 1e-2  # it floats
    free = runs["free"]
    assert free.base_rotation.max() > 0.1 and np.abs(free.trajectory.qd[:, list(s.plant.wheels)]).max() < 1e-9
    from controllers.rac import ResolvedAccelerationController
    paper = fw.load_robot(PAPER_URDF).with_payload("link6", 105.0, [0.72, 0, 0], np.diag([10.22, 13.22, 13.67]))
    x0 = paper.rest_state(s.x0[paper.layout.q])
    assert np.allclose(paper.hand_pose(x0)[0], s.path.p0, atol=1e-12)
    rac = ResolvedAccelerationController(paper, s.path, s.gains)
    ref = fw.simulate(paper, x0, 2.0, torque=lambda t, x: rac(t, x)[0], rtol=1e-10, atol=1e-12, dt=0.02)
    assert np.abs(ref.hand[0] - free.trajectory.hand[0]).max() < 1e-8


def test_limits_are_enforced_and_saturation_reported(tmp_path):
    """Wheels limited to 15 rad/s (the attitude hold needs about 25): the command never drives a wheel beyond its
    limit, the run says the wheels saturated, and the base turns once they do."""
    s, runs = _runs(tmp_path, _controller("attitude", "true", '{ base = "attitude" }'), speed=15.0)
    run = runs["attitude"]
    speed = np.abs(run.trajectory.qd[:, list(s.plant.wheels)])
    assert speed.max() <= 15.0 * (1 + 1e-6) and speed.max() > 14.9
    assert run.metrics["saturated_fraction"] == 0.0 and run.steps.diagnostics["wheel_saturated"].max() == 1.0
    assert run.base_rotation.max() > 1e-3
