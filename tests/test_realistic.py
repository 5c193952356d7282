"""before_after with several feedback setups (studies/before_after_realistic.toml reduced): the summary's keys per
feedback setup, one identification for all, and zero noise collapsing every distribution to the ideal loop's
numbers at the same control rate (Fig. 5's task)."""

import numpy as np
import pytest

from controllers.closed_loop import simulate_closed_loop
from controllers.rac import ResolvedAccelerationController
from framework.report.paper.before_after import section
from framework.runner import run_config
from framework.setups import control
from framework.studies import before_after, load_config
from framework.studies.tracking import setup

from helpers import ROOT, edits, study_text, write_estimators

DESIGNED = '[[setups]]\nname = "designed ML (EM)"\ntrials = "designed"\ndata = "EM"\nestimator = "ml"\n'
ONLINE = ('[[setups]]               # identified online by the loop\'s state estimator (the ekf\'s momentum fit; '
          'with the\nname = "online"          # kinematic filter, the adaptive RAC\'s own least squares), no trials\n'
          'kind = "online"\nrate_hz = 100.0\n'
          'draws = 5                # its own covariance and its fit cost 1.3 s of CPU a run: the first 5 draws\n')
ML = ('[[setups]]               # maximum likelihood with the accelerometers (EM data)\nname = "ML (EM)"\n'
      'trials = "paper"\ndata = "EM"\nestimator = "ml"\n')


def realistic_config(tmp_path, draws: int, scale: float) -> dict:
    """studies/before_after_realistic.toml with ``draws`` draws and the paper LS setup alone (the online one is
    tests/test_online.py's), the identification's and the feedbacks' noise times ``scale`` (0: exact records, raw
    samples)."""
    write_estimators(tmp_path, scale)
    text = edits(study_text("before_after_realistic"), ("count = 20 ", f"count = {draws} "),
                 ('designed = "../results/excitation/designed_trials.toml"', ""), (DESIGNED, ""), (ML, ""),
                 (ONLINE, ""))
    text = text.replace("torque_sigma = 1.0\n", f"torque_sigma = 1.0\nnoise_scale = {scale}\n")
    path = tmp_path / "before_after_realistic.toml"
    path.write_text(text)
    return load_config(path)


ZERO_NOISE_T_END = 3.0  # s of the runs (the study's 6): the path's acceleration, its peak and most of its stop


def test_zero_noise_collapses_every_distribution_to_the_ideal_loops_numbers(tmp_path):
    config = realistic_config(tmp_path, 2, 0.0)
    config["simulation"]["t_end"] = ZERO_NOISE_T_END
    summary = run_config(config, tmp_path / "out", quiet=True, figures=False)
    assert set(summary["feedback"]) == {"spacecraft_ekf", "table3_ekf", "table3_kalman"} and summary["setups"] == {}
    s = setup({**config, "feedback": {**config["feedbacks"][0], "suite": "ideal", "estimator": {"type": "none",
                                                                                                 "options": {}}},
               "controllers": [{"name": "nominal", "model": "nominal", "type": "rac", "jacobian": None,
                                "options": {}, "rate_hz": None}]})
    ideal = {name: simulate_closed_loop(s.plant, ResolvedAccelerationController(s.models[name], s.path, s.gains), s.x0,
                                        ZERO_NOISE_T_END, 100.0, loop="compiled",
                                        dt=0.01).metrics["max_position_error_m"]
             for name in ("nominal", "true")}  # the ideal loop at the study's rate (Fig. 5's task at 100 Hz)
    for label, part in summary["feedback"].items():
        for name, v in part["setups"].items():
            p = v["max_position_error_m"]
            assert set(p) == {"median", "p05", "p95", "median_ci95"} and set(v["ratio_to_nominal"]) == {"median", "p05"}
            assert p["p05"] == pytest.approx(p["p95"], rel=1e-9), (label, name)  # every draw the same
            assert v["diverged_fraction"] == 0 and "kind" in v, (label, name)
        true, paper = part["setups"]["true"], part["setups"]["paper LS (MC)"]
        assert paper["max_position_error_m"]["median"] == pytest.approx(true["max_position_error_m"]["median"],
                                                                        rel=1e-6)  # exact data: the true model
        for name in ("nominal", "true"):  # 0.4 % at most measured (the filters' floors at zero noise)
            assert part["setups"][name]["max_position_error_m"]["median"] == pytest.approx(ideal[name], rel=0.01)
    text = section({"before_after_realistic": summary})
    assert "No setup has a diverged run: met." in text


def test_diverged_allowed_lets_a_setups_runaway_fraction_pass_and_no_more():
    """A setup with 2 of 20 runs diverged fails the study by default, passes with its diverged_allowed = 0.1 (the
    fraction is still in the summary), fails again with 0.05; another setup's allowance does not count for it; the
    message names the setup and the allowance."""
    from framework.studies.before_after import BeforeAfterResult

    def result(allowed, other=0.0):
        setups = {"paper LS (MC)": {"diverged_fraction": 0.1, "draws": 20, "diverged_allowed": allowed},
                  "ML (EM)": {"diverged_fraction": 0.0, "draws": 20, "diverged_allowed": other}}
        return BeforeAfterResult(title="t", draws=20, first_seed=0, feedback={}, loop="compiled", setups=setups,
                                 run_time_s=0.0)

    assert result(0.0).runs_not_ok() == ["setup 'paper LS (MC)': 2 of 20 runs diverged or failed"]
    assert result(0.0, other=1.0).runs_not_ok() == result(0.0).runs_not_ok()
    assert result(0.1).runs_not_ok() == [] and result(0.1).summary()["setups"]["paper LS (MC)"]["diverged_fraction"] == 0.1
    assert result(0.05).runs_not_ok() == ["setup 'paper LS (MC)': 2 of 20 runs diverged or failed (more than the "
                                          "0.05 allowed)"]


# paper LS (MC)'s estimate of draw 1002 (mass, mass centre, inertia about it; not physical: the study projects it)
PAPER_LS_1002 = [110.81873713350079, 0.569119019345051, 0.14833578051932855, -0.029559492025869216, 10.81272753187728,
                 3.7401194211524658, 3.3385024560493193, 36.701948980579054, -4.550842214641312, 10.763718771344745]


@pytest.mark.parametrize("model_sigma, ok", [(10.0, False), (1.0, True)])
def test_the_flight_suites_filter_gives_a_poor_model_way_without_running_away(model_sigma, ok):
    """The study's paper LS run of draw 1002 under the flight suite and the EKF: with model_sigma 10 (the study's until
    the loop ran away on 2 of 20 draws) a doubted model gives way to white accelerations of up to 100 m/s^2, the base
    velocity is left to the 5 Hz navigation, the RAC commands 1e4 N m and the loop diverges; with 1 (the study's now)
    it tracks."""
    config = load_config(ROOT / "studies" / "before_after_realistic.toml")
    label, cfg = before_after.feedback_views(config)[0]
    assert label == "spacecraft_ekf" and cfg["feedback"]["ekf"]["model_sigma"] == 1.0
    cfg["feedback"]["ekf"]["model_sigma"] = model_sigma
    s = control.setup(before_after.base_spec(cfg))
    runner = before_after.Runner(cfg, s)
    model, projected = before_after.inject(s, np.array(PAPER_LS_1002), "link6", "project")
    controller, rate = runner.injected("paper LS (MC)", model)
    row = runner.many([(controller, 1002)], rate)[0]
    assert projected and row["diverged"] == (0.0 if ok else 1.0)
    if ok:
        assert row["max_position_error_m"] < 0.05  # 0.0091 measured (the study's median over 20 draws 0.025)


def test_the_draws_side_by_side_give_each_block_of_draws_its_own_numbers(tmp_path, monkeypatch):
    """The runs of every draw step side by side (SIDE_BY_SIDE draws at a time, whole blocks), the runs of one model
    sharing their EKF covariance within a block of BATCH draws: three draws in blocks of two give the same measures, bit
    for bit, stepped a block at a time or all together (the estimates given, a poor one's varied per draw)."""
    config = realistic_config(tmp_path, 3, 1.0)
    config["simulation"]["t_end"] = 1.0
    label, cfg = before_after.feedback_views(config)[0]  # the flight suite and the EKF
    s = control.setup(before_after.base_spec(cfg))
    loops = [(label, s, before_after.Runner(cfg, s))]

    class Given:
        link = "link6"

        def draws(self, seeds):
            return [{"paper LS (MC)": np.array(PAPER_LS_1002) * (1 + 0.01 * (seed - 1000))} for seed in seeds]

    monkeypatch.setattr(before_after, "BATCH", 2)
    rows = {}
    for side in (2, 4):
        monkeypatch.setattr(before_after, "SIDE_BY_SIDE", side)
        rows[side] = before_after._draws(config, loops, Given(), [1000, 1001, 1002], "test")
    assert rows[2] == rows[4]
    assert len(rows[2][0][label]["nominal"]) == 3 and rows[2][0][label]["nominal"] != rows[2][0][label]["true"]


def test_the_medians_interval_is_the_sign_tests_and_covers_the_median_as_stated():
    from scipy.stats import binom
    for n in (6, 20, 37, 100):  # k: the largest with P(B(n, 1/2) <= k - 1) <= 2.5 %
        k = max(k for k in range(1, n) if binom.cdf(k - 1, n, 0.5) <= 0.025)
        assert before_after.median_interval(np.arange(1.0, n + 1)) == [k, n + 1 - k], n
    assert before_after.median_interval([3.0, 1.0, 2.0, 5.0, 4.0]) == [-np.inf, np.inf]  # 5 draws bound nothing
    rng = np.random.default_rng(0)  # coverage over repeated draws of 20 from a skewed distribution: 95.9 % exactly
    covered = [lo <= np.log(2.0) <= hi for lo, hi in
               (before_after.median_interval(rng.exponential(size=20)) for _ in range(4000))]
    assert 0.948 < np.mean(covered) < 0.970


def test_setups_separate_where_their_medians_intervals_are_disjoint_though_their_spreads_overlap():
    def setup_(kind, median, low, high, p05, p95):
        return {"kind": kind, "diverged_fraction": 0.0, "ratio_to_nominal": {"median": 1.41 / median},
                "max_position_error_m": {"median": median, "median_ci95": [low, high], "p05": p05, "p95": p95}}

    setups = {"nominal": setup_("reference", 1.41, 1.35, 1.45, 1.28, 1.52),
              "true": setup_("reference", 0.0053, 0.0045, 0.0060, 0.0027, 0.0084),
              "ML (EM)": setup_("identified", 0.0115, 0.0090, 0.0140, 0.0062, 0.0245),
              "designed ML (EM)": setup_("identified", 0.0055, 0.0046, 0.0065, 0.0033, 0.0084)}
    summary = {"feedback": {"table3_ekf": {"setups": setups, "nees_in_band_fraction": 0.93}}}
    text = " ".join(section_verdicts(summary))
    assert "beyond the draws' sampling error (their 95 % confidence intervals disjoint): met;" in text
    assert "spreads overlap for ML (EM) and designed ML (EM)." in text
    setups["designed ML (EM)"]["max_position_error_m"]["median_ci95"] = [0.0046, 0.0095]
    assert "not met (ML (EM) and designed ML (EM) overlap)" in " ".join(section_verdicts(summary))


def section_verdicts(summary: dict) -> list[str]:
    from framework.report.paper.before_after import _realistic_verdicts
    return _realistic_verdicts(summary)
