"""The feedback layer (sensors, estimator, delay), the compiled RAC loop, and the before_after study."""


import numpy as np
import pytest

from controllers.closed_loop import simulate_closed_loop
from controllers.feedback import suite as feedback_suite
from controllers import loop
from controllers.loop import Estimation, Sensing, simulate_runs, variances
from controllers.gains import pole_placement
from controllers.paths import StraightLinePath
from controllers.rac import DampedLeastSquares, ResolvedAccelerationController
from framework.errors import ConfigError
from framework.report.paper.before_after import section as report_section
from framework.identification.sensors import TABLE3_NOISE
from framework.runner import run_config
from framework.studies import load_config

from helpers import edit, edits, ffsr_here, study_text, write_estimators

START_DEG = [0, 75, -60, 60, 90, 90]
PAPER_MC = dict(mass=103.4, com=[0.72, 0.0, 0.0], inertia=np.diag([11.02, 11.29, 14.31]))
SOLVER = dict(rtol=1e-10, atol=1e-12, dt=0.01)
GAINS = pole_placement(4.0, 1.0)
CAMERA = dict(rate_hz=100.0, marker_sigma=0.0, baseline=0.3, encoder_step=0.0)
T_END = 3.0  # s of a run or a study's runs (the studies' 6) where no longer is needed: the path's acceleration, its
#              peak error and most of its stop (the path is 4 s long)


@pytest.fixture(scope="module")
def task(paper, paper_loaded):
    """The Fig. 5 task: plant, start, path, and the nominal and paper-estimate models."""
    x0 = paper_loaded.rest_state(np.radians(START_DEG))
    p0, R0 = paper_loaded.hand_pose(x0)
    path = StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.radians([0.0, 0.0, 20.0]), 4.0)
    return paper_loaded, x0, path, {"nominal": paper, "paper": paper.with_payload("link6", **PAPER_MC)}


def rac(model, path, **kw):
    return ResolvedAccelerationController(model, path, GAINS, **kw)


@pytest.fixture(scope="module")
def ideal_run(task):
    """The true model's compiled loop at 100 Hz over 6 s, noise-free (the estimators' tests read its states)."""
    plant, x0, path, models = task
    return simulate_closed_loop(plant, rac(plant, path), x0, 6.0, 100.0, loop="compiled", **SOLVER)


@pytest.mark.parametrize("model", ["nominal", "paper"])
def test_compiled_continuous_loop_is_the_reference_loop(task, model):
    plant, x0, path, models = task
    ref = simulate_closed_loop(plant, rac(models[model], path), x0, 6.0, **SOLVER)
    fast = simulate_closed_loop(plant, rac(models[model], path), x0, 6.0, loop="compiled", **SOLVER)
    assert fast.trajectory.solver["nfev"] != ref.trajectory.solver["nfev"]  # it is another right-hand side
    scale = np.abs(ref.trajectory.x).max()
    assert np.abs(fast.trajectory.x - ref.trajectory.x).max() < 1e-8 * scale
    assert np.abs(fast.error - ref.error).max() < 1e-8
    assert np.allclose(fast.trajectory.tau, ref.trajectory.tau, rtol=1e-6, atol=1e-6 * np.abs(ref.trajectory.tau).max())
    assert np.allclose(fast.sigma_min, ref.sigma_min, rtol=1e-8)


@pytest.mark.parametrize("delay", [0.0, 0.004, 0.013])
def test_compiled_sampled_loop_is_the_reference_loop(task, delay):
    plant, x0, path, models = task
    fb = feedback_suite(delay_s=delay)
    ref = simulate_closed_loop(plant, rac(models["nominal"], path), x0, T_END, 100.0, feedback=fb, **SOLVER)
    fast = simulate_closed_loop(plant, rac(models["nominal"], path), x0, T_END, 100.0, feedback=fb, loop="compiled",
                                **SOLVER)
    assert np.abs(fast.trajectory.x - ref.trajectory.x).max() < 1e-9 * np.abs(ref.trajectory.x).max()
    assert np.abs(fast.error - ref.error).max() < 1e-9
    assert np.array_equal(fast.steps.t, ref.steps.t) and len(fast.steps.t) == round(100 * T_END)


def test_a_delay_holds_the_last_command_until_the_new_one_arrives(task):
    plant, x0, path, models = task
    runs = {d: simulate_closed_loop(plant, rac(models["paper"], path), x0, T_END, 100.0,
                                    feedback=feedback_suite(delay_s=d), loop="compiled", **SOLVER) for d in (0.0, 0.01)}
    # the torque applied over a period is the command of that instant, or with a delay of one period the one before
    now, late, steps = runs[0.0], runs[0.01], round(100 * T_END)
    assert len(now.steps.tau) == steps and np.array_equal(now.trajectory.tau[:steps], now.steps.tau)
    assert np.array_equal(late.trajectory.tau[1:steps], late.steps.tau[:-1]) and np.all(late.trajectory.tau[0] == 0)
    assert runs[0.01].metrics["max_position_error_m"] > runs[0.0].metrics["max_position_error_m"]


def test_the_compiled_loop_falls_back_where_damping_engages(task):
    plant, x0, path, models = task
    far = StraightLinePath(path.p0, path.R0, np.array([-2.0, 1.0, 0.0]) * 3.0, np.zeros(3), 4.0)  # beyond reach
    inverse = DampedLeastSquares(0.1, 0.05)
    # 2.6 s: the damping engages from 2.4 s on (6 % of the run; 19 % by 3 s, where each loop cost twice as much)
    ref = simulate_closed_loop(plant, rac(plant, far, inverse=inverse), x0, 2.6, **SOLVER)
    fast = simulate_closed_loop(plant, rac(plant, far, inverse=inverse), x0, 2.6, loop="compiled", **SOLVER)
    assert ref.metrics["damped_fraction"] > 0.03
    assert np.array_equal(fast.trajectory.x, ref.trajectory.x)


def test_continuous_runs_side_by_side_are_each_their_run_alone_and_the_damped_one_falls_back(task):
    plant, x0, path, models = task
    estimates = [paper_estimate(models["nominal"], 96.0 + 2.0 * k) for k in range(8)]
    damped = DampedLeastSquares(0.7, 0.05)  # above sigma_min (0.66 at the start): its Python law damps; the fused
    # law cannot
    controllers = lambda: [rac(m, path) for m in estimates] + [rac(plant, path, inverse=damped)]
    together = simulate_runs(plant, controllers(), x0, 2.0, compiled=True, **SOLVER)
    alone = [simulate_runs(plant, [c], x0, 2.0, compiled=True, **SOLVER)[0] for c in controllers()]
    assert [r.trajectory.solver.get("runs") for r in together] == [9] * 8 + [None]  # the damped one: its own call
    assert together[-1].metrics["damped_fraction"] > 0.3
    assert np.array_equal(together[-1].trajectory.x, alone[-1].trajectory.x)
    for a, b in zip(together[:-1], alone[:-1]):
        assert np.abs(a.trajectory.x - b.trajectory.x).max() < 1e-8 * np.abs(b.trajectory.x).max()
        assert np.abs(a.error - b.error).max() < 1e-9 and np.allclose(a.sigma_min, b.sigma_min, rtol=1e-8)
    # and they are the runs of their own models, not of each other's (the estimates' peaks differ by far more)
    peaks = [r.metrics["max_position_error_m"] for r in together[:-1]]
    assert min(np.diff(sorted(peaks))) > 1e3 * max(abs(a.metrics["max_position_error_m"] - b.metrics[
        "max_position_error_m"]) for a, b in zip(together[:-1], alone[:-1]))


def test_runs_side_by_side_whose_integration_fails_are_split_until_the_failing_one_is_alone(task, monkeypatch):
    plant, x0, path, models = task
    far = StraightLinePath(path.p0, path.R0, np.array([-6.0, 3.0, 0.0]), np.zeros(3), 1.0)  # beyond reach in 1 s:
    # the undamped fused law's step size collapses at the singularity, so the runs beside it fail too
    monkeypatch.setattr(loop, "SIDE_BY_SIDE_FROM", 2)
    controllers = lambda: [rac(models["paper"], path), rac(models["nominal"], path),
                           rac(plant, far, inverse=DampedLeastSquares(0.1, 0.05))]
    together = simulate_runs(plant, controllers(), x0, 0.8, compiled=True, **SOLVER)
    alone = [simulate_runs(plant, [c], x0, 0.8, compiled=True, **SOLVER)[0] for c in controllers()]
    assert together[-1].metrics["damped_fraction"] > 0.03  # its own (Python) call, as alone
    for a, b in zip(together, alone):  # the others' fused runs alone: the same bits
        assert a.trajectory.solver == b.trajectory.solver and np.array_equal(a.trajectory.x, b.trajectory.x)


def paper_estimate(nominal, mass: float):
    """The paper's Table 3 estimate with another mass."""
    return nominal.with_payload("link6", **{**PAPER_MC, "mass": mass})


@pytest.mark.parametrize("suite, estimator", [("inertial", "none"), ("inertial", "kalman"), ("camera", "none"),
                                              ("camera", "kalman")])
def test_an_estimator_on_noise_free_data_returns_the_state(task, ideal_run, suite, estimator):
    plant, x0, path, models = task
    X, U = ideal_run.trajectory.x, ideal_run.trajectory.tau
    forward = plant.evaluator("forward_dynamics")
    fb = feedback_suite(suite, camera=CAMERA, estimator=estimator)
    sensing, estimation = Sensing(plant, fb, [0], 0.01), Estimation(fb, [plant], 0.01, variances(plant, fb))
    estimation.reset(0.0, X[:1])
    n = plant.n
    gap = []
    for k in range(len(X) - 1):  # the accelerations of the torque held over the step that ends at t_k
        xdot = forward(X[k], U[k - 1] if k else np.zeros(n))
        seen = estimation.update(0.01 * k, sensing.measure(0.01 * k, X[k : k + 1], xdot[None, :], [0]), U[k : k + 1])
        gap.append(np.abs(seen[0] - X[k]))
    gap = np.array(gap)
    pose, rates = np.r_[0:7 + n], np.r_[7 + n:13 + 2 * n]
    if suite == "inertial":  # the base pose is integrated from the velocities: 1e-6 of the path's 2 m after 6 s
        assert gap[:, pose].max() < 5e-6 and gap[:, rates].max() < 1e-6
    else:  # the pose is measured; rates by differences or by the filter: first-order in the period
        assert gap[:, pose].max() < 1e-9 and gap[:, rates].max() < 0.05 * np.abs(X[:, rates]).max()


def test_feedback_noise_is_reproducible_from_its_seed_and_draw(task, ideal_run):
    plant, x0, path, models = task
    fb = feedback_suite("inertial", {k: 0.01 * v for k, v in TABLE3_NOISE.items()}, estimator="kalman", seed=3)

    def peak(draw):
        return simulate_closed_loop(plant, rac(plant, path), x0, T_END, 100.0, feedback=fb, loop="compiled", draw=draw,
                                    **SOLVER).metrics["max_position_error_m"]

    assert peak(5) == peak(5) != peak(6)
    assert peak(5) > 3 * ideal_run.metrics["max_position_error_m"]  # noise-free, over 6 s: at least its peak to T_END


def test_the_kalman_filter_reduces_the_noise_it_sees(task):
    plant, x0, path, models = task
    errors = {}
    for estimator in ("none", "kalman"):
        fb = feedback_suite("inertial", {"q": 0.01, "qd": 0.01, "qdd": 0.01}, estimator=estimator)
        run = simulate_closed_loop(plant, rac(plant, path), x0, 6.0, 100.0, feedback=fb, loop="compiled", draw=1,
                                   **SOLVER)
        errors[estimator] = run.trajectory.tau.std(axis=0).max()
    assert errors["kalman"] < 0.5 * errors["none"]  # the raw rates' noise goes through Kd into the torque


def fig5_config(tmp_path, name: str, extra: str = "", t_end: float = T_END) -> dict:
    """studies/fig5.toml with the paper's own estimate as the identified model (no other study's results
    needed), ``t_end`` s long, and ``extra`` appended."""
    text = edits(study_text("fig5"),
                 ('source = "../results/table3/summary.json"', "mass = 103.4\ncom = [0.72, 0.0, 0.0]"),
                 ('method = "MC"', "inertia = [11.02, 11.29, 14.31]"), ("t_end = 6.0", f"t_end = {t_end}"))
    path = tmp_path / f"{name}.toml"
    path.write_text(text + extra)
    return load_config(path)


def test_fig5_default_feedback_is_the_ideal_loop_and_the_compiled_loop_agrees(tmp_path):
    """No [feedback] is the paper's ideal loop, byte for byte; the compiled loop gives the same errors."""
    plain = run_config(fig5_config(tmp_path, "plain", t_end=2.0), tmp_path / "plain", quiet=True, figures=False)
    ideal = run_config(fig5_config(tmp_path, "ideal", '\n[feedback]\nsuite = "ideal"\n', 2.0), tmp_path / "ideal",
                       quiet=True, figures=False)
    for name in ("errors.md", "models.md", "poles.md", "errors_nominal.csv", "errors_identified.csv"):
        assert (tmp_path / "plain" / name).read_bytes() == (tmp_path / "ideal" / name).read_bytes(), name
    fast_config = fig5_config(tmp_path, "fast", t_end=2.0)
    fast_config["simulation"]["loop"] = "compiled"
    fast = run_config(fast_config, tmp_path / "fast", quiet=True, figures=False)
    assert fast["controllers"].keys() == plain["controllers"].keys()
    for name, metrics in plain["controllers"].items():
        peak = metrics["max_position_error_m"]
        assert fast["controllers"][name]["max_position_error_m"] == pytest.approx(peak, rel=1e-6, abs=1e-9), name
    assert all(ideal["controllers"][n]["max_position_error_m"] == m["max_position_error_m"]
               for n, m in plain["controllers"].items())


BAD_FEEDBACK = {
    "estimator without sensors": ('[feedback]\nestimator = "kalman"\n', r"\[feedback\] key 'estimator'"),
    "unknown suite": ('[feedback]\nsuite = "radar"\n', r"suite"),
    "negative delay": ('[feedback]\ndelay_s = -0.1\n', r"delay_s"),
    "noise without a rate": ('[feedback]\nsuite = "inertial"\n', r"needs a control rate"),
    "camera without a tracker rate": ('[feedback]\nsuite = "camera"\nrate_hz = 50.0\n[feedback.camera]\nrate_hz = 0.0\n',
                                      r"rate_hz"),
    "unknown key": ('[feedback]\nsmoothing = 3\n', r"unknown key 'smoothing'"),
}


@pytest.mark.parametrize("case", list(BAD_FEEDBACK))
def test_bad_feedback_config_is_one_clear_line(tmp_path, case):
    section, pattern = BAD_FEEDBACK[case]
    text = edit(study_text("controllers"), "[initial]", section + "\n[initial]")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=pattern) as info:
        load_config(path) if case in ("unknown suite", "negative delay", "unknown key") else \
            __import__("framework.studies.tracking", fromlist=["setup"]).setup(load_config(path))
    assert "\n" not in str(info.value)


# --- the before_after study ---------------------------------------------------------------


SETUP_BLOCKS = {
    "ML (MC)": '[[setups]]               # maximum likelihood on the same records\nname = "ML (MC)"\n'
               'trials = "paper"\ndata = "MC"\nestimator = "ml"\n',
    "ML (EM)": '[[setups]]               # the same with the accelerometers (EM data)\nname = "ML (EM)"\n'
               'trials = "paper"\ndata = "EM"\nestimator = "ml"\n',
    "designed ML (EM)": '[[setups]]\nname = "designed ML (EM)"\ntrials = "designed"\ndata = "EM"\nestimator = "ml"\n',
}


def before_after_config(tmp_path, draws: int, feedback: str = "", sigma_scale: float = 0.0,
                        drop=("ML (EM)", "designed ML (EM)"), t_end: float = T_END) -> dict:
    """A small before_after config: the paper's trials with Table 3 noise times ``sigma_scale`` (none: raw exact
    samples), the RAC setups of studies/before_after.toml but those in ``drop``; ``feedback``: a [feedback] section;
    the runs ``t_end`` s long (the study's 6)."""
    write_estimators(tmp_path, sigma_scale)
    text = edits(study_text("before_after"), ("count = 100", f"count = {draws}"),
                 ('designed = "../results/excitation/designed_trials.toml"', ""), ("t_end = 6.0", f"t_end = {t_end}"))
    for name in drop:
        text = edit(text, SETUP_BLOCKS[name], "")
    start, end = text.index("[[setups]]               # the paper's estimate and the ML (EM) one injected"), \
        text.index("[[setups]]               # online identification")
    text = text[:start] + text[end:]  # the other controllers' setups: below, where a test asks for one
    if feedback:
        text = edit(text, '[feedback]               # the paper\'s loop: the controller sees the plant\'s exact '
                    'state, continuously\nsuite = "ideal"', feedback)
    path = tmp_path / "before_after.toml"
    path.write_text(text)
    return load_config(path)


def test_zero_noise_collapses_the_distribution_to_the_fig5_numbers(tmp_path, task):
    plant, x0, path, models = task
    config = before_after_config(tmp_path, 2, drop=("ML (MC)", "ML (EM)", "designed ML (EM)"))
    summary = run_config(config, tmp_path / "out", quiet=True)
    setups = summary["setups"]
    fig5_summary = run_config(fig5_config(tmp_path, "fig5"), tmp_path / "fig5", quiet=True, figures=False)
    fig5 = fig5_summary["controllers"]
    assert setups["nominal"]["max_position_error_m"]["median"] == pytest.approx(
        fig5["nominal"]["max_position_error_m"], rel=1e-6)  # the study's tolerance is 1e-8
    for name, v in setups.items():
        p = v["max_position_error_m"]
        assert p["p05"] == p["median"] == p["p95"], name  # every draw the same
        assert v["non_physical_fraction"] == 0 and v["diverged_fraction"] == 0
    for name in ("true", "paper LS (MC)"):  # exact data: the true model, to the integrator's tolerance
        assert setups[name]["max_position_error_m"]["median"] < 1e-7, name
    assert setups["paper LS (MC)"]["ratio_to_nominal"]["median"] > 1e6
    assert setups["adaptive"]["max_position_error_m"]["median"] < 1e-3
    assert setups["adaptive"]["learned_fraction"] == 1 and setups["adaptive"]["learned_at_s"]["median"] < 0.5, \
        setups["adaptive"]["learned_at_s"]  # exact states: it learns at once
    assert "learned_fraction" not in setups["paper LS (MC)"] and "learned_fraction" not in setups["nominal"]
    files = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"before_after.png", "before_after.pdf", "before_after.csv", "before_after.md"} <= files
    text = report_section({"before_after": summary, "fig5": fig5_summary})
    assert "The medians order as nominal > the paper's least squares." in text
    assert "Fig. 5's draw is outside that range" in text  # the paper's estimate's error against exact data's 0
    assert "not below the paper's least squares" in text  # adaptive at 100 Hz is not below an exact model
    assert "its model first changed in 2 of its 2 draws" in text


def test_each_draw_is_reproducible_from_its_seed(tmp_path):
    feedback = ('[feedback]\nsuite = "inertial"\nestimator = "kalman"\nrate_hz = 100.0\n'
                '[feedback.sigma]\nq = 0.001\nqd = 0.001\nw_B = 0.001\nv_B = 0.0003')
    two = before_after_config(tmp_path, 2, feedback, sigma_scale=0.3)
    from framework.studies import before_after

    first = before_after.run(two)
    assert set(first.setups["paper LS (MC)"]) >= {"max_position_error_m", "ratio_to_nominal", "non_physical_fraction"}
    assert set(first.setups["paper LS (MC)"]["max_position_error_m"]) == {"median", "p05", "p95", "median_ci95"}
    assert set(first.setups["paper LS (MC)"]["ratio_to_nominal"]) == {"median", "p05"}
    second = before_after.run({**two, "draws": {**two["draws"], "first_seed": two["draws"]["first_seed"] + 1,
                                               "count": 1}})
    for name in first.samples:  # to round-off: the draws' maximum likelihoods are iterated side by side in batches
        for key, values in first.samples[name].items():
            assert values[1] == pytest.approx(second.samples[name][key][0], rel=1e-9), (name, key)
    assert first.samples["paper LS (MC)"]["max_position_error_m"][0] != \
        first.samples["paper LS (MC)"]["max_position_error_m"][1]


def test_a_bad_feedback_value_exits_2_in_one_line(tmp_path):
    """Through the command line's main in this process (ffsr_here; the real program's refusal of a config is
    test_robustness's test_out_below_a_file_is_refused)."""
    path = tmp_path / "bad.toml"
    path.write_text(edit(study_text("fig5"), "[initial]", '[feedback]\nsuite = "inertial"\nestimator = "kalman"\n'
                         "rate_hz = 100.0\ndelay_s = -1.0\n\n[initial]"))
    result = ffsr_here("run", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if "delay_s" in line]
    assert len(lines) == 1 and str(path) in lines[0]


def test_a_setup_drives_any_controller_against_its_own_references(tmp_path):
    """A setup's estimate goes into the controller it names (here computed torque at 100 Hz, as the study's own
    computed-torque setups run, on its first two draws only), compared with the nominal and true models under that
    controller; the RAC setups keep the RAC references."""
    block = ('[[setups]]\nname = "paper LS (MC) · computed_torque"\ntrials = "paper"\ndata = "MC"\n'
             'estimator = "paper"\ncontroller = "computed_torque"\nrate_hz = 100.0\ndraws = 2\n')
    before_after_config(tmp_path, 3, drop=("ML (MC)", "ML (EM)", "designed ML (EM)"))
    path = tmp_path / "before_after.toml"
    path.write_text(path.read_text().replace("[[setups]]", block + "\n[[setups]]", 1))
    from framework.studies import before_after

    setups = before_after.run(load_config(path)).setups
    ct, rac = setups["paper LS (MC) · computed_torque"], setups["paper LS (MC)"]
    assert ct["controller"] == "computed_torque" and rac["controller"] == "rac" and ct["draws"] == 2 < rac["draws"]
    assert setups["nominal · computed_torque"]["controller"] == "computed_torque"
    assert setups["nominal · computed_torque"]["model"] == "nominal" and setups["true"]["model"] == "true"
    nominal = setups["nominal · computed_torque"]["max_position_error_m"]["median"]
    assert ct["ratio_to_nominal"]["median"] == pytest.approx(nominal / ct["max_position_error_m"]["median"], rel=1e-9)
    assert ct["max_position_error_m"]["median"] < 1e-3 * nominal  # exact data: its estimate is the truth
    true = setups["true · computed_torque"]  # at 100 Hz the law's sampling error (7e-5 m) is the floor: the same run
    assert true["model"] == "true" and ct["max_position_error_m"]["median"] == pytest.approx(
        true["max_position_error_m"]["median"], rel=1e-6)
