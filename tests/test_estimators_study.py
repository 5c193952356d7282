"""The estimators and excitation studies as a user runs them, and the estimators' guarantees:
exact without noise, physically consistent always (rank-deficient data included), and the
excitation's estimate usable by a controller config and as a URDF."""

import json

import numpy as np
import pytest

from conftest import ROOT
from helpers import edit, edits, ffsr_here, study_text

import framework as fw
from framework.config import read_toml
from framework.errors import ConfigError
from framework.identification import likelihood as lk
from framework.identification.physical import is_physical
from framework.runner import run_config, run_study
from framework.studies import estimators as es
from framework.studies import load_config
from framework.studies.identification import Experiment, experiment_spec


# our reconstruction of the paper's six trials, at 1 rad in pi/2 s and 200 Hz (cheap: a degree-15 fit is exact
# to 1e-8 there), 4 draws
SMALL = edits(study_text("estimators"), ("rate_hz = 1000.0", "rate_hz = 200.0"), ("draws = 200", "draws = 4"),
              ("amplitude = 2.0", "amplitude = 1.0"), ("duration = 3.141592653589793", "duration = 1.5707963267948966"),
              ("level_draws = 40", "level_draws = 2"),
              ("noise_levels = [0.125, 0.25, 0.5, 1.0, 2.0]", "noise_levels = [0.5, 1.0]"))


def write(tmp_path, text, name="study.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def before_trials(name: str) -> str:
    """A study config up to its first [[trials]]: robot, unknown link, trial defaults."""
    return study_text(name).split("[[trials]]")[0]


@pytest.fixture(scope="module")
def small_experiment(tmp_path_factory):
    """Noisy sensors (the likelihood's weights; noise-free draws use seed None) and a degree-15 fit,
    whose own error on these smooth records is below 1e-8."""
    path = write(tmp_path_factory.mktemp("est"), edit(SMALL, "degree = 5 ", "degree = 15 "))
    config = load_config(path)
    return Experiment(experiment_spec(config), label="small")


@pytest.mark.parametrize("method", ["MC", "EM"])
def test_every_estimator_is_exact_without_noise(small_experiment, method):
    exp = small_experiment
    est = es.Estimators(exp, list(range(len(exp.trials))), list(es.ESTIMATORS), 40)
    truth = est.truth
    for name, theta in est.run(method, None).items():
        assert np.abs(theta - truth).max() < 1e-6 * np.abs(truth).max(), name


def test_physical_ml_is_physical_and_says_what_data_leave_open(small_experiment):
    """One trial (joint 1 about the straight arm's axis) determines five parameters: the physically
    consistent estimate is still a body, and its rank says the data do not determine it. (One draw, two
    Gauss-Newton steps: each step's projection with five undetermined directions is IPOPT's proximal sequence,
    0.1-1.3 s a step, and this draw does not converge in the default 40: 31 s of CPU, every iterate physical
    by construction of the projection, which tests/test_physical.py checks on random rank-deficient problems;
    an unprojected step fails this test at two steps as at the five it took before.)"""
    exp = small_experiment
    est = es.Estimators(exp, [0], ["ml_physical"], 40)
    assert est.bound("EM").rank == 5
    for seed in range(1):
        data = exp.draw(seed).subset([0])
        paper = lk.theta_of_phi(exp.estimate([0], "EM", seed).phi)
        start = est.start(paper, data, lk.DATA["EM"])
        fit = lk.physical_maximum_likelihood(est.model, est.grids, data, lk.DATA["EM"], start, max_iterations=2)
        assert np.all(np.isfinite(fit.theta)) and is_physical(fit.theta)
        assert fit.rank < 10 and fit.projection.undetermined and fit.projection.active  # IPOPT's proximal path
        assert not np.allclose(fit.theta, start)  # it moved: the steps were taken, not refused


def test_estimators_study_outputs(tmp_path):
    out = tmp_path / "est"
    summary = run_study(write(tmp_path, SMALL), out, quiet=True)
    for name in ("bound.md", "bound.csv", "monte_carlo.md", "monte_carlo.csv", "efficiency.png", "efficiency.pdf",
                 "error_vs_noise.png", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    on_disk = json.loads((out / "summary.json").read_text())
    for method in ("MC", "EM"):
        assert set(on_disk["monte_carlo"][method]) == set(es.ESTIMATORS)
        assert on_disk["bound"][method]["rank"] == 10
        assert on_disk["best"][method]["estimator"] in es.ESTIMATORS
    # the accelerometers add information: the EM data's bound is tighter on every parameter
    assert all(summary["bound"]["EM"]["percent"][p] < summary["bound"]["MC"]["percent"][p] for p in lk.THETA)
    assert summary["noise_levels"]["0.5"]["EM"]["bound_percent"]["m"] == pytest.approx(
        0.5 * summary["bound"]["EM"]["percent"]["m"], rel=1e-9)  # the bound is linear in the noise


@pytest.mark.parametrize("change, pattern", [
    (('use = ["paper", "wls", "iv", "tls", "ml", "ml_physical"]', 'use = ["ml", "magic"]'), "unknown estimators"),
    (("draws = 4", "draws = 1"), "at least 2"),
])
def test_estimators_study_refusals(tmp_path, change, pattern):
    with pytest.raises(ConfigError, match=pattern):
        run_study(write(tmp_path, edit(SMALL, *change)), tmp_path / "out", quiet=True)


EXCITATION = edits(study_text("excitation"), ("rate_hz = 1000.0", "rate_hz = 200.0"), ("draws = 100", "draws = 3"),
                   ("trials = 4\n", "trials = 1\n"), ("duration = 15.0\n", "duration = 4.0\n"),
                   ("harmonics = 12", "harmonics = 3"), ("max_iter = 120", "max_iter = 25"),
                   ("nodes_designed = 320", "nodes_designed = 40"))


def quick(path, out) -> dict:
    """Run a study config without writing its figures (nothing here looks at them)."""
    return run_config(load_config(path), out, quiet=True, figures=False)


def test_excitation_study_feeds_a_controller_and_a_urdf(tmp_path):
    """A small design end to end: the bound falls below the paper trials', the designed trials load
    as config trials, the estimate is written as a URDF that loads, and a fig5 config reads it."""
    out = tmp_path / "results" / "excitation"
    summary = run_config(load_config(write(tmp_path, EXCITATION, "excitation.toml")), out, quiet=True)
    for name in ("designed_trials", "bound"):  # its figures (the one test that draws them)
        assert (out / f"{name}.png").stat().st_size > 0 and (out / f"{name}.pdf").stat().st_size > 0, name
    worst = summary["worst_bound_percent"]["EM"]
    assert worst["designed"] < worst["reference"]
    peaks = summary["design"]["peaks"]  # of the returned motion at 1 kHz, off the optimiser's check grid
    lim = read_toml(ROOT / "studies" / "excitation.toml")["design"]["limits"]
    assert peaks["angle"] <= lim["angle"] and peaks["rate"] <= lim["rate"] and peaks["acceleration"] <= lim["acceleration"]
    assert all(summary["design"]["limits_kept"].values())  # the simulated motion too
    # the designed trials as [[trials]] of an identification config
    ident = before_trials("table2") + (out / "designed_trials.toml").read_text()
    sub = quick(write(tmp_path, ident, "designed.toml"), tmp_path / "designed")
    assert sub["methods"]["EM"]["rank"] == 10
    # the estimate written back into the robot file
    urdf = out / summary["methods"]["EM"]["urdf"]
    loaded = fw.load_robot(urdf).inertial("link6")
    est = summary["methods"]["EM"]["estimate"]
    assert loaded.mass == pytest.approx(est["mass"], rel=1e-12)
    assert np.allclose(loaded.inertia, est["inertia"], rtol=1e-12)
    # and read by a controller study
    fig5 = edits(study_text("fig5_excited"), ('"../results/excitation/summary.json"', f'"{out}/summary.json"'),
                 ("t_end = 6.0", "t_end = 0.5"))
    run = quick(write(tmp_path, fig5, "fig5.toml"), tmp_path / "fig5")
    assert run["identified"]["mass"] == pytest.approx(est["mass"])


def test_series_trials_are_checked(tmp_path):
    bad = before_trials("table2") + '[[trials]]\nname = "x"\nseries = { joint9 = [0.1] }\n'
    result = ffsr_here("run", str(write(tmp_path, bad)), "--out", str(tmp_path / "o"))
    assert result.returncode == 2 and "no joint named 'joint9'" in result.stderr
    bad = edit(bad, "joint9 = [0.1]", 'joint1 = ["x"]')
    result = ffsr_here("run", str(write(tmp_path, bad)), "--out", str(tmp_path / "o"))
    assert result.returncode == 2 and "series.joint1" in result.stderr and "Traceback" not in result.stderr
