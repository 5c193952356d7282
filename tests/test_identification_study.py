"""The identification study as a user runs it: outputs, summary keys, refusals."""

import json
import re

import pytest

from conftest import ROOT
from helpers import edit, edits, ffsr_here, study_text

from framework.errors import ConfigError
from framework.runner import run_study

TABLE2 = study_text("table2")
TABLE3 = study_text("table3")


def write(tmp_path, text, name="study.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_table2_outputs_and_summary(tmp_path):
    out = tmp_path / "t2"
    summary = run_study(write(tmp_path, TABLE2), out, quiet=True)
    for name in ("sequence.csv", "sequence.md", "comparison.csv", "comparison.md", "rank.png", "rank.pdf",
                 "summary.json", "config.toml"):
        assert (out / name).stat().st_size > 0, name
    on_disk = json.loads((out / "summary.json").read_text())
    for method in ("MC", "EM"):
        block = on_disk["methods"][method]
        assert set(block) >= {"estimate", "truth", "error_percent", "rank", "condition", "determined"}
        assert block["rank"] == 10 and all(block["determined"].values())
        assert abs(block["estimate"]["mass"] - 105.0) < 1e-6
        assert set(block["error_percent"]) == {"m", "a1", "I11", "I22", "I33"}
    ranks = [s["rank"] for s in summary["sequences"][0]["steps"] if s["method"] == "MC"]
    assert ranks == [5, 9, 9, 9, 10, 10]
    assert [s["rank"] for s in summary["sequences"][1]["steps"] if s["method"] == "EM"] == [7, 9, 10]
    assert [s["is_estimate"] for s in summary["sequences"][0]["steps"] if s["method"] == "MC"] == [False] * 4 + [True] * 2
    table = (out / "comparison.md").read_text()
    assert "rank-deficient: min-norm" in table and "2.4e+06" in table  # the paper's numbers beside ours


def test_table3_monte_carlo_is_reproducible(tmp_path):
    text = edits(TABLE3, ("draws = 200", "draws = 6"), ("error_budget = true", "error_budget = false"))
    a = run_study(write(tmp_path, text), tmp_path / "a", quiet=True)
    b = run_study(write(tmp_path, text), tmp_path / "b", quiet=True, figures=False)  # a's figures are looked at
    assert a["monte_carlo"]["methods"] == b["monte_carlo"]["methods"]
    assert a["methods"]["MC"]["estimate"] == b["methods"]["MC"]["estimate"]
    c = run_study(write(tmp_path, edit(text, "seed = 1\n", "seed = 2\n")), tmp_path / "c", quiet=True, figures=False)
    assert c["methods"]["MC"]["estimate"] != a["methods"]["MC"]["estimate"]
    for name in ("monte_carlo.png", "monte_carlo.md", "fit_example.png", "comparison.md"):
        assert (tmp_path / "a" / name).exists()
    stats = a["monte_carlo"]["methods"]["MC"]["parameters"]["m"]
    assert stats["std"] > 0 and stats["rms_error"] >= stats["std"] * 0.5


def test_one_trial_is_rank_deficient_and_says_so(tmp_path, capsys):
    text = TABLE2.split("[[trials]]")[0] + '[[trials]]\nname = "joint 1"\njoint = "joint1"\n\n[preprocess]\nfit = false\n'
    summary = run_study(write(tmp_path, text), tmp_path / "one", quiet=False, figures=False)
    err = capsys.readouterr().err
    assert re.search(r"MC: rank 5 < 10: not every parameter is determined.*undetermined: 1/m, a1, I22, I23, I33", err)
    block = summary["methods"]["MC"]
    assert block["rank"] == 5 and not block["physically_consistent"]
    assert block["determined"]["I11"] and not block["determined"]["I33"]


@pytest.mark.parametrize("change, pattern", [
    (('joint = "joint3"', 'joint = "joint9"'), r"\(\'joint 3\'\): no joint named 'joint9'"),
    (('name = "joint 4"\njoint = "joint4"', 'name = "joint 4"\njoint = "joint4"\nduration = 0.0'),
     r"\(\'joint 4\'\) key 'duration': a trial needs a positive duration"),
    (('"joint 5", "joint 6"]', '"joint 5", "joint 7"]'), r"no trials named \['joint 7'\]"),
    (('methods = ["MC", "EM"]', 'methods = ["MC", "LS"]'), r"\[identify\] key 'methods'"),
])
def test_ill_posed_configs_are_refused(tmp_path, change, pattern):
    with pytest.raises(ConfigError, match=pattern):
        run_study(write(tmp_path, edit(TABLE2, *change)), tmp_path / "out", quiet=True)
    assert not (tmp_path / "out").exists()


def test_cli_exit_code_for_a_bad_trial(tmp_path):
    path = write(tmp_path, edit(TABLE2, 'joint = "joint3"', 'joint = "joint9"'))
    result = ffsr_here("run", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and "Traceback" not in result.stderr and "joint9" in result.stderr


def test_readme_tour_example_recovers_the_object_exactly(tmp_path):
    """The config the quick start's tour shows (docs/quickstart.md), run as written (no noise: exact samples, no
    fit)."""
    readme = (ROOT / "docs" / "quickstart.md").read_text()
    text = readme.split("# studies/my_object.toml\n", 1)[1].split("```", 1)[0]
    text = edit(text, '"robots/', f'"{ROOT}/studies/robots/')
    summary = run_study(write(tmp_path, text, "my_object.toml"), tmp_path / "out", quiet=True, figures=False)
    for method in ("MC", "EM"):
        block = summary["methods"][method]
        assert block["rank"] == 10 and block["physically_consistent"]
        assert max(abs(e) for e in block["error_percent"].values()) < 1e-5, block["error_percent"]


def test_fit_only_error_is_reported_with_noise(tmp_path):
    """The fit alone costs something, reported; a degree-7 fit costs under 5 %, the configured degree 5 more."""
    text = edit(TABLE3, "draws = 200", "draws = 0")
    low = run_study(write(tmp_path, text), tmp_path / "out5", quiet=True, figures=False)
    low = low["methods"]["MC"]["fit_only_error_percent"]
    summary = run_study(write(tmp_path, edit(text, "degree = 5 ", "degree = 7 ")), tmp_path / "out7", quiet=True,
                        figures=False)
    floor = summary["methods"]["MC"]["fit_only_error_percent"]
    assert set(floor) == {"m", "a1", "I11", "I22", "I33"} and 0 < max(abs(v) for v in floor.values()) < 5
    assert max(abs(v) for v in low.values()) > max(abs(v) for v in floor.values())
    assert summary["signal_peaks"]["v_B"] > 0.05 and summary["noise_sigma"]["v_B"] == 0.031


@pytest.mark.parametrize("change, pattern", [
    (('methods = ["MC", "EM"]', 'methods = ["MC", "EM"]\nparameters = "planar"'),
     r"'planar' needs every joint axis along the unknown body's z axis; in trial 'joint 1' joint1, joint5 are not"),
    (('trials = ["joint 2", "joint 5", "joint 5 at 90 deg, joint 2"]', "trials = []"),
     r"'short sequence': key 'trials' is empty"),
    (('table = "table2"', 'table = "caption"'), r"'caption' is not a table of"),
])
def test_more_ill_posed_configs(tmp_path, change, pattern):
    with pytest.raises(ConfigError, match=pattern):
        run_study(write(tmp_path, edit(TABLE2, *change)), tmp_path / "out", quiet=True)
