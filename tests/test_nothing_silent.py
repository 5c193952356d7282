"""Nothing silent (issue 21 items 5, 6, 9, 10; issue 25 item 7): "determined" is judged against the noise, a
records summary says what a control study needs to refuse it, a maximum likelihood that stops early is a
status, one relative error everywhere, and values that mean nothing are refused."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import framework as fw
from conftest import ROOT
from helpers import edits, study_text
from framework.errors import ConfigError, InputError, SimulationInputError
from framework.identification import estimate as est
from framework.identification import logs
from framework.inertia import PHI_NAMES
from framework.runner import run_config, run_study
from framework.setups import control
from framework.studies import load_config, records

EXAMPLE = ROOT / "studies" / "examples"


def records_config(tmp_path, logs_pattern, *changes, name="r.toml") -> Path:
    text = (EXAMPLE / "records.toml").read_text().replace('"../robots/', f'"{ROOT}/studies/robots/')
    text = edits(text, ('records = ["logs/trial_*.csv"]', f'records = ["{logs_pattern}"]'), *changes)
    (tmp_path / name).write_text(text)
    return tmp_path / name


# --- 9 (issue 25 item 7): noise does not make a regressor full rank -------------------------------------


def test_solve_judges_rank_against_the_noise_of_the_regressor():
    rng = np.random.default_rng(1)
    A0 = np.zeros((60, 10))
    A0[:, :4] = rng.normal(size=(60, 4))  # the data excite four parameters
    noise = lambda: 0.05 * rng.normal(size=A0.shape)  # noqa: E731
    A = A0 + noise()
    y = A0 @ np.arange(1.0, 11.0)
    plain = est.solve(A, y, "MC")
    judged = est.solve(A, y, "MC", perturbations=[noise() for _ in range(est.NOISE_DRAWS)])
    assert plain.rank == 10 and all(plain.determined.values())  # noise alone: "full rank" (the bug)
    assert judged.rank == 4 and [n for n, d in judged.determined.items() if d] == list(PHI_NAMES[:4])
    assert judged.noise_threshold > 1 and judged.signal_to_noise[-1] > 100 * judged.noise_threshold
    assert judged.std_error == {} and np.array_equal(judged.phi, plain.phi)  # the same solution
    strong = est.solve(A0 * 30 + noise(), y, "MC", perturbations=[noise() for _ in range(20)])
    assert strong.rank == 4  # still four: what is not excited is not determined however strong the rest


def test_one_noisy_single_joint_log_no_longer_reads_as_rank_10(tmp_path):
    one = records.Identification(load_config(records_config(tmp_path, "logs/trial_1.csv".replace(
        "logs/", f"{EXAMPLE}/logs/"), ('use = ["paper", "wls", "ml"]', 'use = ["paper", "wls"]'))))
    every = records.Identification(load_config(records_config(tmp_path, f"{EXAMPLE}/logs/trial_*.csv",
                                                              ('use = ["paper", "wls", "ml"]', 'use = ["paper", "wls"]'),
                                                              name="all.toml")))
    for method in ("MC", "EM"):
        alone, together = one.regression(method), every.regression(method)
        for name in ("paper", "wls"):
            assert alone[name]["rank"] <= 6 and not all(alone[name]["determined"].values()), (method, name)
            assert together[name]["rank"] == 10 and all(together[name]["determined"].values()), (method, name)


def test_table3_keeps_its_numbers_and_its_sequence_ranks_are_statistical(tmp_path):
    """Table 3's seeded draw stays full rank (its smallest signal-to-noise is far above the threshold); one noisy
    trial after another, the ranks are what the noise allows (they were 10 from the first trial)."""
    from framework.studies import identification as ident

    exp = ident.Experiment(ident.experiment_spec(load_config(ROOT / "studies" / "table3.toml")))
    seed = exp.sensors["seed"]
    for m in ("MC", "EM"):
        judged, plain = exp.estimate(list(range(6)), m, seed, against_noise=True), exp.estimate(list(range(6)), m, seed)
        assert judged.rank == plain.rank == 10 and np.array_equal(judged.phi, plain.phi)
        assert judged.signal_to_noise[0] > 5 * judged.noise_threshold
        first = exp.estimate([0], m, seed, against_noise=True)
        assert first.rank <= 5 and exp.estimate([0], m, seed).rank == 10


# --- 5 and 6: what a control study needs to refuse an estimate ---------------------------------------------


def test_a_records_summary_says_what_its_data_determine_and_a_control_study_reads_it(tmp_path):
    summary = run_study(records_config(tmp_path, f"{EXAMPLE}/logs/trial_1.csv",
                                       ('use = ["paper", "wls", "ml"]', 'use = ["paper"]')), tmp_path / "one",
                        quiet=True, figures=False)
    cfg = {"source": str(tmp_path / "one" / "summary.json"), "method": "EM", "mass": None, "com": None,
           "inertia": None}
    block = summary["methods"]["EM"]
    assert set(block["determined"]) == set(PHI_NAMES) and not all(block["determined"].values())
    estimate = control.identified_estimate(SimpleNamespace(**cfg), "fig5.toml", tmp_path, "link6")
    assert estimate["undetermined"] == [n for n, d in block["determined"].items() if not d]
    robot = fw.load_robot(ROOT / "studies" / "robots" / "paper6dof.urdf")
    with pytest.raises(ConfigError, match=r"the data leave .* undetermined"):
        control.complete_estimate(estimate, robot, "link6", "refuse", "fig5.toml")
    # a summary that does not say it (an earlier version's) is refused, not read as "all determined"
    old = json.loads((tmp_path / "one" / "summary.json").read_text())
    del old["methods"]["EM"]["determined"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(ConfigError, match="does not say which parameters its data determine"):
        control.identified_estimate(SimpleNamespace(**{**cfg, "source": str(tmp_path / "old.json")}), "fig5.toml", tmp_path, "link6")


def test_a_maximum_likelihood_that_stops_at_its_iterations_is_a_status_not_a_result(tmp_path):
    config = records_config(tmp_path, f"{EXAMPLE}/logs/trial_*.csv",
                            ('use = ["paper", "wls", "ml"]', 'use = ["paper", "ml"]\nmax_iterations = 1'))
    summary = run_study(config, tmp_path / "out", quiet=True, figures=False)
    for m in ("MC", "EM"):
        block = summary["methods"][m]
        assert block["status"] == "max_iterations" and block["converged"] is False and block["urdf"] is None
        cfg = {"source": str(tmp_path / "out" / "summary.json"), "method": m, "mass": None, "com": None,
               "inertia": None}
        with pytest.raises(ConfigError, match=r"did not converge \(status 'max_iterations'\)"):
            control.identified_estimate(SimpleNamespace(**cfg), "fig5.toml", tmp_path, "link6")
    assert not list((tmp_path / "out").glob("*.urdf"))
    assert "max_iterations" in (tmp_path / "out" / "estimates.md").read_text()


# --- issue 25 item 7: one relative error, a noise-aware "at rest" ------------------------------------------


def test_one_relative_error_never_divides_a_small_parameter_by_itself():
    from framework.inertia import relative_error

    truth = np.array([10.0, 0.5, 0.0, 0.0, 1.0, 0.01, 0.0, 1.2, 0.0, 1.5])  # I12 = 0.01, a2 = 0
    theta = truth + np.array([1.0, 0.05, 0.05, 0, 0.1, 0.0327, 0.015, 0, 0, 0])
    err = relative_error(theta, truth)
    assert err[0] == pytest.approx(10.0) and err[1] == pytest.approx(10.0)  # % of the true mass, of |a| = 0.5
    assert err[5] == pytest.approx(100 * 0.0327 / 1.5)  # I12: of the largest moment, not 327 % of itself
    assert err[6] == pytest.approx(1.0) and err[2] == pytest.approx(10.0)  # zero truths: their group's scale
    assert err[4] == pytest.approx(10.0)  # I11 = 1.0 is a tenth or more of 1.5: of itself


def test_a_noisy_log_that_starts_at_rest_is_not_flagged_one_whose_base_moves_is():
    joints = [f"joint{k}" for k in range(1, 7)]
    log = logs.read_log(EXAMPLE / "logs" / "trial_1.csv", joints)  # make_logs.py: from rest, with noise
    assert log.flags == ()
    rec = log.record
    v = rec.signals["v_B"]
    sigma = 1e-3
    assert np.abs(v[0]).max() > 0.01 * np.abs(v).max()  # the noise alone is above 1 % of the peak
    moved = logs.Record(rec.t, {**rec.signals, "v_B": v + np.where(np.arange(len(v))[:, None] == 0, 50 * sigma, 0)})
    assert logs._flags(moved, log.measured) == ("base_moving_at_rest",)


# --- 10. values read wrong or accepted without meaning -----------------------------------------------------


def test_simulate_refuses_a_zero_output_interval_and_meaningless_tolerances(paper):
    x0 = paper.rest_state()
    for kwargs, message in (({"dt": 0.0}, "dt must be positive"), ({"rtol": -1.0}, "rtol"), ({"atol": -1.0}, "atol"),
                            ({"rtol": float("nan")}, "rtol"), ({"method": "Euler"}, "method")):
        with pytest.raises(SimulationInputError, match=message):
            fw.simulate(paper, x0, 0.1, **kwargs)


def test_forward_dynamics_that_overflow_are_an_error_not_nan(paper):
    x = paper.rest_state()
    with pytest.raises(InputError, match=r"forward_dynamics: the result is not finite"):
        paper.forward_dynamics(x, np.full(paper.n, 1e308))


def test_compare_refuses_summaries_of_different_kinds(tmp_path):
    from framework.compare import compare
    from framework.output import Output

    for name, kind in (("a", "identification"), ("b", "fig5")):
        with Output(tmp_path / name) as out:
            out.json({"kind": kind, "methods": {}, "controllers": {}})
    with pytest.raises(ConfigError, match=r"different study kinds: .*a.*identification.*b.*fig5"):
        compare([str(tmp_path / "a"), str(tmp_path / "b")])


def test_reconstruction_refuses_axes_that_are_not_axes_and_empty_amplitudes(tmp_path):
    from framework.studies import reconstruction

    text = (ROOT / "studies" / "reconstruction.toml").read_text().replace('"reference/', f'"{ROOT}/studies/reference/')
    for old, new, message in (('only_axes = []', 'only_axes = ["abc"]', r"only_axes.*'abc'.*6 letters"),
                              ('amplitudes = [0.5, 1.0, 1.5, 2.0]', 'amplitudes = []', r"\[trials\] key 'amplitudes'")):
        (tmp_path / "r.toml").write_text(edits(text, (old, new)))
        with pytest.raises(ConfigError, match=message):
            reconstruction.run(load_config(tmp_path / "r.toml"))


def test_a_fit_degree_that_overfits_the_records_is_refused_before_running(tmp_path):
    (tmp_path / "t.toml").write_text(edits(study_text("table3"), ("degree = 5 ", "degree = 1000 ")))
    with pytest.raises(Exception, match=r"degree-1000 fit of \d+ samples is ill-conditioned"):
        run_config(load_config(tmp_path / "t.toml"), tmp_path / "out", quiet=True, figures=False)
    assert not (tmp_path / "out").exists()


def test_ffsr_all_into_another_folder_reads_what_its_needs_wrote_there(tmp_path):
    """A study that reads results/table3/summary.json (its [identified] source) reads <folder>/table3/summary.json
    while `ffsr all --results <folder>` runs (the studies it needs wrote that one in this run; the project's copy may
    be stale), and the project's copy again after."""
    from framework.runner import _reading_results, default_results_dir
    project = default_results_dir() / "table3" / "summary.json"
    summary = json.loads(project.read_text())
    summary["methods"]["MC"]["estimate"]["mass"] = 77.0  # this run's estimate, unlike the project's
    (tmp_path / "table3").mkdir()
    (tmp_path / "table3" / "summary.json").write_text(json.dumps(summary))
    spec = SimpleNamespace(source="../results/table3/summary.json", mass=None, com=None, inertia=None, method="MC")
    studies = default_results_dir().parent / "studies"
    before = control.identified_estimate(spec, "t.toml", studies, "link6")
    with _reading_results(tmp_path):
        during = control.identified_estimate(spec, "t.toml", studies, "link6")
    after = control.identified_estimate(spec, "t.toml", studies, "link6")
    assert during["mass"] == 77.0 and during["source"] == str(tmp_path / "table3" / "summary.json")
    assert before["mass"] == after["mass"] != 77.0 and after["source"] == str(project.resolve())
