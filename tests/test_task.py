"""Task spaces ([task] dofs and redundancy) on the paper robot, joint limits from the robot file (the reader,
[control] torque_limit = "urdf", trials beyond a limit), and the NMPC's status and fallback."""

import numpy as np
import pytest

from controllers.closed_loop import simulate_closed_loop
from controllers.compiled_rac import functions, law_inputs, supports
from controllers.gains import pole_placement
from controllers.nmpc import STATUS, NonlinearMPC
from controllers.paths import StraightLinePath
from controllers.rac import ResolvedAccelerationController
from controllers.task import Task, null_space
from framework.compiled import Columns
from framework.errors import ConfigError, ModelError
from framework.identification import Trial
from framework.identification.trials import limit_violation
from framework.studies import load_config
from framework.studies.tracking import setup
from framework.urdf import parse_urdf

from conftest import PAPER_URDF, SKEWED_URDF
from helpers import edit

START = np.radians([0, 75, -60, 60, 90, 90])
GAINS = pole_placement(4.0, 1.0)
TIGHT = dict(rtol=1e-10, atol=1e-12, dt=0.01)


@pytest.fixture(scope="module")
def start(fig5_start):
    return fig5_start


def test_a_position_task_tracks_the_position_and_leaves_the_orientation_free(paper_loaded, start):
    """With the true model the hand's position is exact and its orientation, free, is not held (the pose task
    holds both: tests/test_control.py)."""
    x0, path = start
    exact = simulate_closed_loop(paper_loaded, ResolvedAccelerationController(paper_loaded, path, GAINS,
                                                                              task=Task("position")), x0, 2.0, **TIGHT)
    assert exact.position_error.max() < 1e-9
    assert exact.orientation_error.max() > 1e-3


def test_an_orientation_task_holds_the_attitude_only(paper_loaded, start):
    x0, path = start
    hold = StraightLinePath(path.p0, path.R0, np.zeros(3), np.radians([10.0, -5.0, 20.0]), 2.0)
    run = simulate_closed_loop(paper_loaded, ResolvedAccelerationController(paper_loaded, hold, GAINS,
                                                                            task=Task("orientation")), x0, 2.0, **TIGHT)
    assert run.orientation_error.max() < 1e-9 and run.position_error.max() > 1e-4


def test_the_task_law_uses_the_task_rows_only(paper_loaded, start):
    """The command's hand acceleration along the tracked rows is the reference's; along the free rows the
    minimum-norm solution adds nothing the task did not ask for (the joint acceleration lies in the row space
    of the task Jacobian)."""
    x0, path = start
    x = paper_loaded.zero_momentum_state(START + 0.1, np.full(6, 0.2))
    for dofs in ("position", "orientation"):
        task = Task(dofs)
        rac = ResolvedAccelerationController(paper_loaded, path, GAINS, task=task)
        tau = rac.evaluate(0.7, x).tau
        qdd = paper_loaded.forward_dynamics(x, tau)[13 + 6 :]
        c = paper_loaded.control_terms(x)
        r = task.rows
        target = path(0.7)
        e = rac.evaluate(0.7, x).error
        Kp, Kd = GAINS.Kp[np.ix_(r, r)], GAINS.Kd[np.ix_(r, r)]
        a_ref = target.accel[r] - Kd @ (c["twist"] - target.twist)[r] - Kp @ e[r]
        assert np.allclose(c["J_star"][r] @ qdd + c["J_star_dot_qd"][r], a_ref, atol=1e-9)
        assert np.abs(null_space(c["J_star"][r]).T @ qdd).max() < 1e-9


def test_the_compiled_law_honours_the_task(paper_loaded, start):
    """The compiled law with the task's mask in its path gives the Python law's torque; the loop keeps it for the
    pose (where it judges damping by the full Jacobian)."""
    x0, path = start
    rng = np.random.default_rng(2)
    X = np.array([paper_loaded.zero_momentum_state(START + 0.1 * rng.normal(size=6), rng.normal(size=6) * 0.3)
                  for _ in range(3)])
    for dofs in ("pose", "position", "orientation"):
        rac = ResolvedAccelerationController(paper_loaded, path, GAINS, task=Task(dofs))
        law = Columns(functions(paper_loaded, rac.jacobian)["rac_law"], len(X), compile=False)
        tau = law(np.array([0.9]), X, *[np.array([v] * len(X)) for v in law_inputs(rac, paper_loaded.n)])[0]
        for k, x in enumerate(X):
            assert np.allclose(tau[k], rac(0.9, x)[0], rtol=1e-9, atol=1e-9), dofs
        assert supports(rac) == (dofs == "pose")


def test_joint_centring_pulls_the_joints_without_moving_the_hand(paper_loaded, start):
    """On the 6-joint arm a position task leaves three joints: centring moves them towards their centres (the
    start angles: the file has no limits) while the hand's position stays exact."""
    x0, path = start
    plain, centring = (simulate_closed_loop(paper_loaded, ResolvedAccelerationController(
        paper_loaded, path, GAINS, task=Task("position", r, 2.0)), x0, 4.0, **TIGHT) for r in ("minimum_norm",
                                                                                               "joint_centring"))
    assert centring.position_error.max() < 1e-9
    drift = lambda run: np.abs(run.trajectory.q - START).max(axis=0)  # noqa: E731
    assert drift(centring).sum() < drift(plain).sum()


def test_fewer_joints_than_the_task_is_refused_at_load_in_one_line(tmp_path):
    """A 2-joint planar arm: the pose and the 3-D position need more joints; the message names the task and the
    joint count."""
    urdf = PAPER_URDF.parent / "planar2link.urdf"
    config = tmp_path / "c.toml"
    for dofs, size in (("pose", 6), ("position", 3)):
        config.write_text(f'study = "fig5"\n[robot]\nurdf = "{urdf}"\n[robot.payload]\nlink = '
                          f'"link2"\nmass = 1.0\ninertia = [0.1, 0.1, 0.1]\n[task]\ndofs = "{dofs}"\n'
                          '[initial]\nq_deg = [10, 20]\n'
                          '[path]\n'
                          'displacement = [0.1, 0.0, 0.0]\nduration = 1.0\n[gains]\nbandwidth = 4.0\ndamping = 1.0\n'
                          '[[controllers]]\nname = "rac"\nmodel = "true"\n')
        with pytest.raises(ConfigError, match=rf"\[task\] dofs = '{dofs}'.*needs at least {size} joints, .* has 2$"):
            setup(load_config(config))


def test_a_position_task_refuses_a_path_rotation(tmp_path):
    text = edit((PAPER_URDF.parents[1] / "fig5.toml").read_text(), '"robots/', f'"{PAPER_URDF.parent}/')
    text = edit(text, 'rotation_deg = [0.0, 0.0, 0.0]', 'rotation_deg = [0.0, 0.0, 5.0]')
    text = edit(text, '[control]', '[task]\ndofs = "position"\n[control]')
    (tmp_path / "c.toml").write_text(text.replace('source = "../results/table3/summary.json"', 'mass = 100.0\n'
                                                  'com = [0.7, 0, 0]\ninertia = [10, 13, 13]'))
    with pytest.raises(ConfigError, match=r"\[path\] key 'rotation_deg': the position task leaves the orientation"):
        setup(load_config(tmp_path / "c.toml"))


# --- joint limits -----------------------------------------------------------------------------------------


def test_the_reader_takes_the_limits_and_refuses_bad_ones():
    limits = parse_urdf(SKEWED_URDF.read_text(), "skewed").bodies  # a1, a3 limited; a2, a4 continuous
    by_joint = {b.joint: b.limit for b in limits[1:]}
    assert (by_joint["a1"].lower, by_joint["a1"].upper, by_joint["a1"].effort, by_joint["a1"].velocity) == (
        -3, 3, 100, 5)
    assert by_joint["a2"].upper == np.inf and by_joint["a2"].effort == np.inf
    text = SKEWED_URDF.read_text()
    for old, new, message in (('lower="-3" upper="3" effort="100"', 'lower="3" upper="-3" effort="100"',
                               "lower 3 must be below upper -3"),
                              ('effort="100" velocity="5"', 'effort="-1" velocity="5"', "effort must be positive"),
                              ('effort="100" velocity="5"', 'effort="100" velocity="fast"', "attribute 'velocity'")):
        assert old in text
        with pytest.raises(ModelError, match=message):
            parse_urdf(text.replace(old, new, 1), "x")


def test_continuous_joints_are_unlimited_whatever_the_file_says():
    text = edit(SKEWED_URDF.read_text(), '<joint name="a2" type="continuous">',
                '<joint name="a2" type="continuous"><limit lower="-1" upper="1" effort="7" velocity="2"/>')
    limit = {b.joint: b.limit for b in parse_urdf(text, "x").bodies[1:]}["a2"]
    assert (limit.lower, limit.upper, limit.effort, limit.velocity) == (-np.inf, np.inf, 7.0, 2.0)


def test_a_trial_beyond_a_limit_is_named_with_the_limit_and_its_peak(skewed):
    q0 = tuple(np.zeros(skewed.n))
    assert limit_violation(skewed, Trial("ok", q0, {"a1": 2.0}, 2.0)) is None
    assert limit_violation(skewed, Trial("far", q0, {"a1": 3.5}, 2.0)) == (
        "trial 'far': joint 'a1' reaches 3.5 rad, above its upper limit 3 rad")
    fast = limit_violation(skewed, Trial("fast", q0, {"a3": -2.5}, 0.5))
    assert fast == f"trial 'fast': joint 'a3' reaches {2.5 * np.pi / 1.0:.6g} rad/s, above its velocity limit 5 rad/s"
    assert limit_violation(skewed, Trial("free", q0, {"a2": 10.0}, 2.0)) is None  # continuous
    designed = Trial("designed", q0, {}, 4.0, series={"a3": [1.5, 0.8]})  # a sine series (what excitation designs)
    t = np.linspace(0.0, 4.0, 400001)  # its angle, sum_l c_l T / (l pi) (1 - cos(l pi t / T)), densely
    angle = sum(c * 4.0 / (l * np.pi) * (1 - np.cos(l * np.pi * t / 4.0)) for l, c in ((1, 1.5), (2, 0.8)))
    message = limit_violation(skewed, designed)
    assert message.startswith("trial 'designed': joint 'a3' reaches ")
    assert message.endswith("above its upper limit 3 rad")
    assert abs(float(message.split("reaches ")[1].split(" rad")[0]) - angle.max()) < 1e-5


def test_an_identification_study_refuses_the_trial_unless_told_to_ignore(tmp_path):
    text = f"""study = "identification"
[robot]
urdf = "{SKEWED_URDF}"
[robot.payload]
link = "a4_link"
mass = 7.5
com = [0.12, -0.06, 0.09]
inertia = [0.42, 0.05, -0.03, 0.35, 0.04, 0.28]
[identify]
link = "a4_link"
methods = ["MC"]
[sensors]
rate_hz = 100.0
[[trials]]
name = "big"
joint = "a1"
amplitudes = [3.5]
duration = 2.0
"""
    (tmp_path / "c.toml").write_text(text)
    from framework.runner import run_config

    with pytest.raises(ConfigError, match=r"\[\[trials\]\] trial 'big': joint 'a1' reaches 3.5 rad, above its upper "
                                          r"limit 3 rad .*\[limits\] check = \"ignore\""):
        run_config(load_config(tmp_path / "c.toml"), tmp_path / "out", quiet=True)
    (tmp_path / "c.toml").write_text(text + '[limits]\ncheck = "ignore"\n')
    summary = run_config(load_config(tmp_path / "c.toml"), tmp_path / "out", quiet=True)
    assert summary["methods"]["MC"]["rank"] >= 1  # it ran


def test_torque_limits_from_the_file(tmp_path):
    """``[control] torque_limit = "urdf"``: the efforts where every joint has one, else a one-line refusal."""
    text = edit((PAPER_URDF.parents[1] / "controllers.toml").read_text(), '"robots/', f'"{PAPER_URDF.parent}/')
    text = edit(text, "[initial]", '[control]\ntorque_limit = "urdf"\n\n[initial]')
    (tmp_path / "c.toml").write_text(text)
    with pytest.raises(ConfigError, match=r'torque_limit = "urdf": the robot file sets no <limit effort> for joints '
                                          'joint1, joint2'):
        setup(load_config(tmp_path / "c.toml"))
    (tmp_path / "c.toml").write_text(edit(text, '"urdf"', '"effort"'))
    with pytest.raises(ConfigError, match="expected a list of numbers or one of 'urdf', got 'effort'"):
        load_config(tmp_path / "c.toml")


# --- NMPC: status and fallback -----------------------------------------------------------------------------


@pytest.mark.parametrize("fallback", ["hold", "rac", "none"])
def test_a_step_whose_gaps_stay_open_is_replaced_by_the_fallback(paper_loaded, start, fallback):
    """One SQP iteration from a cold start leaves the shooting gaps open: hold sends the warm start's torque
    (zero, cold), rac the RAC command of the same model, none the open-gap iterate itself."""
    x0, path = start
    nmpc = NonlinearMPC(paper_loaded, path, max_iter=1, fallback=fallback, gains=GAINS, line_search=0)
    nmpc.reset(0.0, x0)
    x = paper_loaded.zero_momentum_state(START, np.full(6, 0.05))
    tau, d = nmpc(0.5, x)
    assert d["status"] == 2 and STATUS[2] == "gaps left open" and d["converged"] == 0
    if fallback == "hold":
        assert d["fallback"] == 1 and np.all(tau == 0)
    elif fallback == "rac":
        rac = ResolvedAccelerationController(paper_loaded, path, GAINS)
        assert d["fallback"] == 1 and np.allclose(tau, rac(0.5, x)[0])
    else:
        assert d["fallback"] == 0 and np.allclose(tau, nmpc.prediction.tau[0]) and np.abs(tau).max() > 0
    assert nmpc.statuses == ["Maximum_Iterations_Exceeded"]


def test_the_nmpc_task_weights_only_the_tracked_components(paper_loaded, start):
    x0, path = start
    nmpc = NonlinearMPC(paper_loaded, path, task=Task("position"))
    scale = nmpc.weights.residual_scale(nmpc.task)
    assert np.all(scale[[3, 4, 5, 9, 10, 11]] == 0) and np.all(scale[[0, 1, 2, 6, 7, 8]] > 0)
    run = simulate_closed_loop(paper_loaded, nmpc, x0, 0.5, 20.0, **TIGHT)
    assert run.position_error.max() < 1e-4 and np.all(run.steps.diagnostics["converged"] == 1)
