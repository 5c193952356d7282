"""The loop engine (controllers.loop): one zero-order hold, plug-in sensors and estimators, statuses, and
the failures of its parts as one line each."""

import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

import framework as fw
from controllers.closed_loop import runs as side_by_side
from controllers.closed_loop import simulate_closed_loop
from controllers.gains import pole_placement
from controllers.loop import Watch, simulate_runs, tracking_errors
from controllers.paths import StraightLinePath
from controllers.rac import ResolvedAccelerationController
from controllers.task import Task
from framework.errors import ConfigError
from framework.runner import run_config as fw_run
from framework.sensing import BLOCK, Inertial
from framework.setups import control
from framework.studies import load_config
from framework.studies.tracking import setup

from conftest import ROOT
from helpers import edit, edits, ffsr_here, study_text

START_DEG = [0, 75, -60, 60, 90, 90]
GAINS = pole_placement(4.0, 1.0)


@pytest.fixture(scope="module")
def task(paper, paper_loaded):
    x0 = paper_loaded.rest_state(np.radians(START_DEG))
    p0, R0 = paper_loaded.hand_pose(x0)
    path = StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.radians([0.0, 0.0, 20.0]), 4.0)
    return paper_loaded, x0, path, paper


class Scripted:
    """A controller that behaves, then does what ``how`` says at ``t >= 0.2 s``."""

    continuous = False

    def __init__(self, rac, how):
        self.rac, self.model, self.path, self.how = rac, rac.model, rac.path, how

    def __call__(self, t, x):
        if t < 0.2:
            return self.rac(t, x)
        if self.how == "mutate":
            x[0] = 1.0
        if self.how == "recursion":
            return self(t, x)
        if self.how == "exit":
            sys.exit(3)
        if self.how == "dict":
            return {"tau": np.zeros(6)}
        if self.how == "string diagnostic":
            return np.zeros(6), {"mode": "fast"}
        if self.how == "list diagnostic":
            return np.zeros(6), {"gains": [1.0, 2.0]}
        raise RuntimeError("boom")


@pytest.mark.parametrize("how, pattern", [
    ("mutate", r"Scripted at t = 0\.2 s: ValueError: assignment destination is read-only"),
    ("recursion", r"Scripted at t = 0\.2 s: RecursionError"),
    ("exit", r"Scripted at t = 0\.2 s: SystemExit: 3"),
    ("raise", r"Scripted at t = 0\.2 s: RuntimeError: boom"),
    ("dict", r"Scripted at t = 0\.2 s returned dict"),
    ("string diagnostic", r"diagnostic 'mode' is 'fast', not a number"),
    ("list diagnostic", r"diagnostic 'gains' has shape \(2,\)"),
])
def test_a_failing_controller_ends_its_run_with_a_message_naming_it(task, how, pattern):
    """Every way a controller can fail ends its own run "failed" at that call, in one line naming the controller
    and the time; the run keeps its samples up to there and the run beside it goes on."""
    plant, x0, path, nominal = task
    rac = ResolvedAccelerationController(nominal, path, GAINS)
    bad, good = side_by_side(plant, [Scripted(rac, how), Scripted(rac, None)], x0, 0.5, 100.0, dt=0.01)[:1] + \
        [simulate_closed_loop(plant, ResolvedAccelerationController(nominal, path, GAINS), x0, 0.5, 100.0, dt=0.01)]
    assert bad.status == "failed" and re.search(pattern, bad.message) and "\n" not in bad.message
    assert bad.t[-1] == pytest.approx(0.2) and good.ok and good.t[-1] == 0.5


def test_a_run_that_fails_at_its_reset_is_failed_and_the_others_run(task):
    plant, x0, path, nominal = task

    class Unready(ResolvedAccelerationController):
        def reset(self, t0, x0):
            raise KeyError("calibration")

    runs = side_by_side(plant, [Unready(nominal, path, GAINS), ResolvedAccelerationController(nominal, path, GAINS)],
                        x0, 0.3, 100.0, loop="compiled", dt=0.01)
    assert runs[0].status == "failed" and "Unready.reset at t = 0 s: KeyError: 'calibration'" in runs[0].message
    assert runs[1].ok and runs[1].t[-1] == 0.3


def test_a_state_whose_hand_overflows_has_infinite_errors_not_a_crash(task):
    """A finite state far out (a quaternion of 1e200: its rotation matrix overflows) gives infinite tracking errors
    in its row, the finite errors of the other rows unchanged (the SVD of a non-finite rotation used to raise)."""
    plant, x0, path, _ = task
    far = x0.copy()
    far[plant.layout.quat_B] = [1e200, 0.0, 0.0, 1e200]
    t = np.array([0.0, 0.5])
    errors, angle = tracking_errors(plant, path, t, np.vstack([x0, far]))
    alone, alone_angle = tracking_errors(plant, path, t[:1], x0[None, :])
    assert np.all(np.isinf(errors[1])) and np.isinf(angle[1])
    assert np.array_equal(errors[0], alone[0]) and angle[0] == alone_angle[0] and np.all(np.isfinite(errors[0]))


def test_a_diverging_loop_is_stopped_and_says_so(task):
    """A 200 rad/s bandwidth at 20 Hz is unstable: the run stops when the hand leaves the path by more than the
    watch's distance (or the state overflows), with the status "diverged", long before its end."""
    plant, x0, path, nominal = task
    stiff = ResolvedAccelerationController(plant, path, pole_placement(200.0, 1.0))
    for loop in ("reference", "compiled"):
        run = simulate_closed_loop(plant, stiff, x0, 6.0, 20.0, loop=loop, watch=Watch(1.0), dt=0.01)
        assert run.status == "diverged" and run.t[-1] < 3.0, (loop, run.t[-1])
        assert re.search(r"from its path at t = [0-9.]+ s \(diverged above 1 m\)|non-finite|collapsed", run.message)


def test_an_orientation_task_is_watched_on_its_orientation_not_its_position(task):
    """Under one watch (1 mm, 1 rad): the orientation task tracked with the true model drifts centimetres in its
    free position and is ok; with the nominal model it turns its hand beyond 1 rad and is stopped there, on its
    orientation, while the pose task with the nominal model is stopped on its position."""
    plant, x0, path, nominal = task
    hold = StraightLinePath(path.p0, path.R0, np.zeros(3), np.radians([0.0, 0.0, 20.0]), 4.0)
    watch = Watch(1e-3, 1.0)

    def run(model, dofs):
        rac = ResolvedAccelerationController(model, hold, GAINS, task=Task(dofs))
        return simulate_closed_loop(plant, rac, x0, 6.0, 20.0, loop="compiled", watch=watch, dt=0.01)

    tracked = run(plant, "orientation")
    assert tracked.status == "ok" and tracked.t[-1] == 6.0
    assert tracked.position_error.max() > 1e-2 and tracked.orientation_error.max() < 1e-3
    turned = run(nominal, "orientation")
    assert turned.status == "diverged" and turned.t[-1] < 6.0
    assert re.search(r"turned [0-9.]+ rad from its path at t = [0-9.]+ s \(diverged above 1 rad\)", turned.message)
    assert turned.orientation_error.max() == pytest.approx(1.0, abs=0.1)
    pose = run(nominal, "pose")
    assert pose.status == "diverged" and "m from its path" in pose.message
    assert watch.bounds(object()) == (1e-3, 1.0)  # a controller without a task tracks the pose
    assert Watch(1e-3, 1.0).bounds(ResolvedAccelerationController(plant, path, GAINS, task=Task("position"))) \
        == (1e-3, None)


def test_the_pose_task_is_judged_on_its_position_by_default(tmp_path):
    """The study's watch checks the orientation of an orientation task (1 rad) but not of the pose unless
    [task] diverged_above_rad says so: Fig. 5's nominal-model run at 20 Hz turns its hand 1.7 rad within 0.35 m
    of its path and stays ok, as in results/."""
    text = edit(study_text("fig5"), "rate_hz = 0.0", "rate_hz = 20.0")  # without the identified model:
    text = text[:text.index("[identified]")] + text[text.index("[initial]"):text.index('[[controllers]]\nname = "id')]
    for rad, status in ((None, "ok"), (1.5, "diverged")):
        config = tmp_path / "c.toml"
        config.write_text(text + ("" if rad is None else f"\n[task]\ndiverged_above_rad = {rad}\n"))
        s = setup(load_config(config))
        watch = control.watch(s)
        assert watch.diverged_above_rad == rad
        nominal = next(c for c in s.choices if c.name == "nominal")
        run = simulate_closed_loop(s.plant, s.controller(nominal), s.x0, 6.0, 20.0, loop="compiled", watch=watch,
                                   dt=0.01)
        assert run.status == status and run.orientation_error.max() > 1.5 and run.position_error.max() < 0.35
    hold = edits(text, ("displacement = [-2.0, 1.0, 0.0]", "displacement = [0.0, 0.0, 0.0]"))
    config.write_text(hold + '\n[task]\ndofs = "orientation"\n')
    s = setup(load_config(config))
    assert control.watch(s).diverged_above_rad == 1.0


def test_a_stiff_continuous_loop_ends_as_diverged_when_the_step_size_collapses(task):
    plant, x0, path, nominal = task
    stiff = ResolvedAccelerationController(plant, path, pole_placement(1e6, 1.0))
    run = simulate_closed_loop(plant, stiff, x0, 2.0, watch=Watch(max_evaluations_per_s=2000.0), dt=0.01)
    assert run.status == "diverged" and "step size collapsed" in run.message


def test_the_inertial_sensors_noise_is_the_records(paper_loaded):
    """In the loop each run draws its noise in blocks of BLOCK instants: the numbers a record of BLOCK
    instants gets from the same seed (one noise model for identification and feedback), with the configured
    variance."""
    sigma = {"q": 0.1, "v_B": 0.031, "w_B": 0.1}
    sensor = Inertial(paper_loaded, {"sigma": sigma})
    x = np.tile(paper_loaded.rest_state(), (BLOCK, 1))
    record = sensor.measure(0.0, x, np.zeros_like(x), np.random.default_rng([7, 1]))
    looped = Inertial(paper_loaded, {"sigma": sigma})
    rngs = [np.random.default_rng([7, 1]), np.random.default_rng([7, 2])]
    steps = [looped.measure(0.0, x[:2], np.zeros_like(x[:2]), rngs) for _ in range(BLOCK)]
    for name in ("q", "v_B", "w_B", "qd"):
        along = np.array([s[name][0] for s in steps])
        assert np.array_equal(along, record[name])
    noise = record["q"] - paper_loaded.view(x).q
    assert np.var(noise) == pytest.approx(0.1**2, rel=0.1) and np.all(record["qd"] == 0)


def test_own_sensor_and_estimator_from_a_config(tmp_path):
    """The worked example studies/examples/my_feedback.toml: a sensor and a state estimator of one's own,
    named as "module:Class", run through ffsr: the encoders' noise shows in the true model's error (rates by
    differences), still far below the nominal model's."""
    for name in ("my_feedback.toml", "my_feedback.py"):
        shutil.copy(ROOT / "studies" / "examples" / name, tmp_path / name)
    text = (tmp_path / "my_feedback.toml").read_text().replace('urdf = "../robots/', f'urdf = "{ROOT}/studies/robots/')
    (tmp_path / "my_feedback.toml").write_text(text.replace("t_end = 6.0", "t_end = 2.0"))
    done = ffsr_here("run", str(tmp_path / "my_feedback.toml"), "--out", str(tmp_path / "out"))  # in this process
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    true, nominal = summary["controllers"]["true"], summary["controllers"]["nominal"]
    assert true["status"] == nominal["status"] == "ok"
    assert 1e-4 < true["max_position_error_m"] < 0.1 * nominal["max_position_error_m"]


BAD = {
    "a delay longer than the run": ('[feedback]\ndelay_s = 7.0\nrate_hz = 100.0\n', r"delay_s = 7 s is not shorter "
                                    r"than the run \(t_end = 6 s\)"),
    "feedback that carries no information": (
        '[feedback]\nsuite = "camera"\nestimator = "kalman"\nrate_hz = 100.0\n[feedback.camera]\nmarker_sigma = 0.0\n'
        'encoder_step = 0.0\n[feedback.kalman]\njoint = 0.0\nlinear = 0.0\nangular = 0.0\n',
        r"kalman: the joint, linear, angular channel\(s\) have no process noise"),
    "an unknown sensor": ('[feedback]\nrate_hz = 100.0\nsensors = [{ type = "sonar" }]\n',
                          r"sensors #1: unknown sensor type 'sonar' \(built-in: state, inertial, tracker, encoders"),
    "an unknown estimator": ('[feedback]\nrate_hz = 100.0\nestimator = "ukf2"\n',
                             r"estimator: unknown state estimator type 'ukf2'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_loop_that_could_not_mean_anything_is_refused_before_running(tmp_path, case):
    section, pattern = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(edit(study_text("controllers"), "[initial]", section + "\n[initial]"))
    with pytest.raises(ConfigError, match=pattern) as info:
        setup(load_config(path))
    assert "\n" not in str(info.value)


def test_no_module_slices_the_state_by_hand():
    """The state's layout is framework.layout's: no other module writes index arithmetic on it."""
    pattern = re.compile(r"\[[^\]]*\b(7|10|13) \+ (n|self\.n)\b|\[:?, ?3:7\]|\[3:7\]|\[\.\.\., ?\d+ ?: ?\d+ ?\+")
    offenders = []
    for folder in ("framework", "controllers"):
        for path in (ROOT / folder).rglob("*.py"):
            if path.name == "layout.py":
                continue
            for k, line in enumerate(path.read_text().splitlines(), 1):
                if pattern.search(line):
                    offenders.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


def test_importing_the_library_changes_nothing_in_the_process():
    """Thread settings and the plotting backend belong to the command line and the worker initialiser."""
    code = ("import os, sys; before = dict(os.environ); import framework, framework.report, controllers; "
            "import matplotlib; changed = sorted(k for k in os.environ if os.environ.get(k) != before.get(k)); "
            "print(changed, matplotlib.rcParams['backend'] == matplotlib.rcParamsDefault['backend'])")
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("MPLBACKEND",)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    assert out.stdout.strip() == "[] True", out.stdout + out.stderr


def test_held_torque_is_piecewise_constant(paper_loaded):
    """The loop's zero-order hold (the one hold): a controller at 10 Hz is called at the control instants only
    and its torque is held in between; the same law continuously gives a different, close motion."""
    moving = paper_loaded.zero_momentum_state(np.radians(START_DEG), [0.3, -0.2, 0.4, 0.1, -0.5, 0.6])
    calls = []

    class Damper:
        path = StraightLinePath(*paper_loaded.hand_pose(moving))  # a set point
        model = paper_loaded

        def __init__(self, continuous):
            self.continuous = continuous

        def __call__(self, t, x):
            calls.append(t)
            return -20.0 * paper_loaded.split(x)["qd"]

    held = simulate_runs(paper_loaded, [Damper(False)], moving, 0.5, 10.0, dt=0.01)[0]
    traj = held.trajectory
    assert np.allclose(calls, np.arange(5) * 0.1)
    assert len(traj.t) == 51 and np.isclose(traj.t[-1], 0.5)
    for k in range(5):
        block = traj.tau[(traj.t >= 0.1 * k - 1e-12) & (traj.t < 0.1 * (k + 1) - 1e-12)]
        assert len(block) == 10 and np.all(block == block[0])
    smooth = fw.simulate(paper_loaded, moving, 0.5, torque=Damper(True), dt=0.01)
    assert 0 < np.abs(smooth.q[-1] - traj.q[-1]).max() < 0.05


def test_a_path_beyond_any_reach_is_refused_before_running(tmp_path):
    path = tmp_path / "far.toml"
    path.write_text(edit(study_text("controllers"), "displacement = [-2.0, 1.0, 0.0]", "displacement = [-1000.0, 0, 0]"))
    with pytest.raises(ConfigError, match=r"\[path\] key 'displacement': the path ends 996 m from the system's "
                                          r"mass centre, beyond any reach of the arm \(15\.6 m"):
        setup(load_config(path))


def test_the_controllers_study_writes_each_controllers_run_over_time(tmp_path):
    """One CSV per controller: time, e1..e6, the base attitude, the torques and the controller's diagnostics, the
    first call's compile kept out of the compute times (first_call_s apart)."""
    text = edits(study_text("controllers"), ("t_end = 6.0", "t_end = 0.5"))
    path = tmp_path / "controllers.toml"
    path.write_text(text)
    summary = fw_run(load_config(path), tmp_path / "out", quiet=True, figures=False)
    for name, c in summary["controllers"].items():
        stem = re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")
        rows = np.loadtxt(tmp_path / "out" / f"series_{stem}.csv", delimiter=",", skiprows=1, ndmin=2)
        header = (tmp_path / "out" / f"series_{stem}.csv").read_text().splitlines()[0].split(",")
        assert header[:10] == ["t_s", "e1_m", "e2_m", "e3_m", "e4_rad", "e5_rad", "e6_rad", "base_rx_rad",
                               "base_ry_rad", "base_rz_rad"] and f"tau{6}_Nm" in header, name
        assert rows[-1, 0] == pytest.approx(0.5) and np.all(np.isfinite(rows[:, :16])), name
        assert c["first_call_s"] >= 0 and c["status"] == "ok" and set(c["cpu_time_per_step_s"]) == {"median", "max"}


def test_a_continuous_run_is_judged_by_the_watch_at_its_samples(task):
    """Continuous control (no rate to stop at) with the nominal model: its hand leaves the path by 0.34 m; under a
    5 cm watch the run ends as diverged at the first output sample beyond it, in both loops, its samples kept to
    the end; under the default (unwatched) and a 1 m watch it is ok."""
    plant, x0, path, nominal = task
    rac = ResolvedAccelerationController(nominal, path, GAINS)
    for loop in ("reference", "compiled"):
        run = simulate_closed_loop(plant, rac, x0, 6.0, loop=loop, watch=Watch(0.05), dt=0.01)
        assert run.status == "diverged" and run.t[-1] == 6.0, loop
        m = re.search(r"the hand is ([0-9.]+) m from its path at t = ([0-9.]+) s \(diverged above 0.05 m\)", run.message)
        assert m and float(m.group(1)) > 0.05, run.message
        first = int(np.argmax(run.position_error > 0.05))
        assert float(m.group(2)) == pytest.approx(run.t[first]) and run.position_error[first - 1] <= 0.05
        assert simulate_closed_loop(plant, rac, x0, 6.0, loop=loop, watch=Watch(1.0), dt=0.01).ok
    assert simulate_closed_loop(plant, rac, x0, 6.0, dt=0.01).ok
