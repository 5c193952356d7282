"""Every run bounded before it starts (issue 21 items 11 and 12): arrays that scale with a config value are
refused over the memory budget, a study's time estimate over the time budget (FFSR_TIME_BUDGET_S), in one line
and at once."""

import re
import time

import pytest

from conftest import ROOT
from helpers import edits, ffsr_here, study_text
import framework.budget as budget
from framework.errors import ConfigError


def refused_at_once(tmp_path, text: str, *fragments, env=None, monkeypatch=None, name="s.toml"):
    (tmp_path / name).write_text(text)
    start = time.perf_counter()
    done = ffsr_here("run", str(tmp_path / name), "--out", str(tmp_path / "out"), "-q")
    elapsed = time.perf_counter() - start
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"ffsr: error: {tmp_path / name}") and len(done.stderr.strip().splitlines()) == 1, last
    for fragment in fragments:
        assert re.search(fragment, last), last
    assert not (tmp_path / "out").exists()
    return elapsed


def sub(text: str, pattern: str, new: str) -> str:
    out, count = re.subn(pattern, new, text, count=1, flags=re.M)
    assert count == 1, pattern
    return out


CASES = {
    "before_after draws": ("before_after", r"^count = \d+", "count = 1000000000", r"\[draws\] key 'count'"),
    "reconstruction draws": ("reconstruction", r"^draws = 400", "draws = 1000000000", r"\[monte_carlo\] key 'draws'"),
    "estimators level draws": ("estimators", r"^level_draws = \d+", "level_draws = 1000000000", r"level_draws"),
    "estimators nodes": ("estimators", r"^nodes = \d+", "nodes = 100000", r"\[estimators\] key 'nodes'"),
    "excitation harmonics": ("excitation", r"^harmonics = \d+", "harmonics = 1000000", r"\[design\] key 'harmonics'"),
    "excitation duration": ("excitation", r"^duration = 15\.0", "duration = 1e7", r"\[design\] key 'duration'"),
    "fig4 poses": ("fig4", r"^every = [0-9.]+", "every = 1e-3", r"\[drawing\] key 'every'"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_config_asking_for_too_much_is_refused_before_it_runs(tmp_path, case):
    study, pattern, new, key = CASES[case]
    if study == "reconstruction":
        text = (ROOT / "studies" / "reconstruction.toml").read_text().replace('"reference/', f'"{ROOT}/studies/reference/')
    else:
        text = study_text(study)
    if study == "fig4":
        text = sub(text, r"^t_end = [0-9.]+", "t_end = 100.0")
    if study == "before_after":
        text = re.sub(r'(?m)^config = "estimators.toml"', f'config = "{ROOT}/studies/estimators.toml"', text)
        text = re.sub(r'(?m)^designed = .*$', f'designed = "{ROOT}/results/excitation/designed_trials.toml"', text)
    elapsed = refused_at_once(tmp_path, sub(text, pattern, new), key, r"(memory|CPU time, over the budget|more than a figure)")
    assert elapsed < 20  # at once: nothing of the work is done (the excitation's reference trials, a few s)


def test_a_huge_sweep_grid_is_refused_before_its_points_are_made(tmp_path):
    axis = "[" + ", ".join(str(k) for k in range(1000)) + "]"
    text = study_text("table2") + f'\n[[sweep.axes]]\nkey = "sensors.seed"\nvalues = {axis}\n' \
        f'[[sweep.axes]]\nkey = "monte_carlo.first_seed"\nvalues = {axis}\n'
    assert refused_at_once(tmp_path, text, r"1e\+06 sweep points", "CPU time, over the budget") < 10


def test_the_time_budget_is_set_by_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("FFSR_TIME_BUDGET_S", "0.1")
    refused_at_once(tmp_path, study_text("table3"), r"\[monte_carlo\] key 'draws': 400 noise draws x 2 methods would "
                    r"take at least .* of CPU time, over the budget of 0.1 s \(set FFSR_TIME_BUDGET_S")
    monkeypatch.setenv("FFSR_TIME_BUDGET_S", "soon")
    with pytest.raises(ConfigError, match="FFSR_TIME_BUDGET_S='soon': expected a positive number of seconds"):
        budget.time_budget()
    monkeypatch.delenv("FFSR_TIME_BUDGET_S")
    budget.check_time(60.0, "a minute", "here")  # the default budget (hours) takes what ffsr all runs


def test_a_noise_scale_beyond_the_floats_is_refused_in_one_line(tmp_path):
    refused_at_once(tmp_path, edits(study_text("table3"), ("seed = 1\n", "seed = 1\nnoise_scale = 1e300\n")),
                    r"\[sensors\] key 'noise_scale': 1e\+300 times sigma")
