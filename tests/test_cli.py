"""The command line as a user runs it: list, run, and clear refusals of bad configs.

A few tests start the real program (``ffsr``: ``python -m framework``): its list, a run, a refusal (exit 2).
The others call its main in this process (``ffsr_here``), the same exit codes and messages without the
start-up of an interpreter.
"""

import json
import subprocess
import sys
import tomllib

import pytest

from conftest import ROOT
from helpers import edit, ffsr_here, study_text

from framework.config import reference
from framework.errors import ConfigError
from framework.studies import COMMON, KINDS, load_config


def ffsr(*args, cwd=ROOT):
    """The real program, as a user starts it."""
    return subprocess.run([sys.executable, "-m", "framework", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)


def test_list_shows_every_study(monkeypatch):
    monkeypatch.chdir(ROOT)  # the default folder: ./studies
    result = ffsr_here("list")
    assert result.returncode == 0
    names = [line.split()[0] for line in result.stdout.splitlines()]
    assert names == sorted(p.name for p in (ROOT / "studies").glob("*.toml"))
    assert "joint_drive.toml" in names


def test_run_joint_drive_writes_everything(tmp_path):
    out = tmp_path / "jd"
    result = ffsr("run", "studies/joint_drive.toml", "--out", str(out))
    assert result.returncode == 0, result.stderr
    for name in ("joint_drive.png", "joint_drive.pdf", "final.csv", "final.md", "summary.json", "config.toml"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["momentum_drift"]["linear_rel"] < 1e-8
    assert summary["provenance"]["versions"]["casadi"]
    assert summary["config"]["torque"]["joint"] == "joint2"


GOOD = study_text("joint_drive")

BAD = {
    "unknown key": (edit(GOOD, "[torque]\n", "[torque]\nstrength = 3\n"), r"\[torque\]: unknown key 'strength'"),
    "wrong type": (edit(GOOD, "amplitude = 120.0", 'amplitude = "big"'),
                   r"\[torque\] key 'amplitude': expected a number \(N m\), got str 'big'"),
    "missing file": (edit(GOOD, "paper6dof.urdf", "nosuch.urdf"), r"\[robot\] key 'urdf': file not found: .*nosuch\.urdf"),
    "missing key": (edit(GOOD, 'joint = "joint2"\n', ""), r"\[torque\] key 'joint': missing"),
    "bad joint name": (edit(GOOD, 'joint = "joint2"', 'joint = "elbow"'), r"no joint named 'elbow'"),
    "bad study kind": (edit(GOOD, 'study = "joint_drive"', 'study = "dance"'), r"unknown study kind 'dance'"),
    "not toml": ("study = joint_drive\n", r"not valid TOML"),
    "wrong length": (edit(GOOD, "com = [0.72, 0.0, 0.0]", "com = [0.72, 0.0]"), r"\[robot\.payload\] key 'com': expected 3 numbers"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_config_is_refused_clearly(case, tmp_path):
    text, pattern = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    result = ffsr_here("run", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert str(path) in result.stderr
    import re

    assert re.search(pattern, result.stderr), result.stderr
    assert not (tmp_path / "out").exists()


def test_malformed_robot_file_through_a_config(tmp_path):
    urdf = tmp_path / "broken.urdf"
    urdf.write_text("<robot name='b'><link name='base'>")
    path = tmp_path / "s.toml"
    path.write_text(edit(GOOD, f"{ROOT}/studies/robots/paper6dof.urdf", str(urdf)))
    result = ffsr_here("run", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "broken.urdf: not well-formed XML" in result.stderr


@pytest.mark.parametrize("command", [[], ["list"], ["run"], ["paper"], ["all"], ["compare"]])
def test_help_of_every_command(command):
    result = ffsr_here(*command, "--help")
    assert result.returncode == 0 and "usage: ffsr" in result.stdout


def test_list_refuses_a_missing_folder_and_survives_odd_configs(tmp_path):
    result = ffsr_here("list", str(tmp_path / "nowhere"))
    assert result.returncode == 2 and "not a folder of study configs" in result.stderr
    (tmp_path / "odd.toml").write_text("study = 3\n")
    (tmp_path / "broken.toml").write_text("study = \n")
    result = ffsr_here("list", str(tmp_path))
    assert result.returncode == 0 and "unknown study kind 3" in result.stdout and "unreadable" in result.stdout


def test_out_never_replaces_a_folder_that_is_not_a_result(tmp_path):
    victim = tmp_path / "mine"
    victim.mkdir()
    (victim / "important.txt").write_text("keep me")
    result = ffsr_here("run", str(ROOT / "studies" / "joint_drive.toml"), "--out", str(victim))
    assert result.returncode == 2 and "refusing to replace it" in result.stderr
    assert (victim / "important.txt").read_text() == "keep me"


def test_non_finite_numbers_are_refused(tmp_path):
    path = tmp_path / "nan.toml"
    path.write_text(edit(GOOD, "amplitude = 120.0", "amplitude = nan"))
    result = ffsr_here("run", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and "expected a finite number (N m), got nan" in result.stderr


def test_provenance_counts_changes_to_the_code_as_dirty_but_not_those_to_results(tmp_path, monkeypatch):
    """A run writes results/: a clean checkout must report a clean tree even after (or while) it writes."""
    import subprocess

    from framework import runner

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    (tmp_path / "results").mkdir()
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "results" / "table.md").write_text("| a |\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    monkeypatch.setattr(runner, "project_root", lambda: tmp_path)
    assert runner.provenance()["git_dirty"] is False
    (tmp_path / "results" / "table.md").write_text("| b |\n")
    assert runner.provenance()["git_dirty"] is False
    (tmp_path / "code.py").write_text("x = 2\n")
    assert runner.provenance()["git_dirty"] is True


def test_schema_lists_every_key_with_type_default_and_unit():
    result = ffsr_here("schema", "fig5")
    assert result.returncode == 0
    for key, kind, default, unit, _ in reference({**COMMON, **KINDS["fig5"].SCHEMA}):
        line = next(line for line in result.stdout.splitlines() if line.startswith(f"{key}  ("))
        assert kind in line and f"default {default}" in line and unit in line
    assert ffsr_here("schema", "dance").returncode == 2


def test_new_writes_a_template_every_kind_loads_but_for_its_required_keys(tmp_path):
    """Each kind's template is valid TOML whose every key is the schema's; loading it refuses only a required key
    left to fill in; a file that exists is not overwritten."""
    for kind in KINDS:
        path = tmp_path / f"{kind}.toml"
        result = ffsr_here("new", kind, str(path))
        assert result.returncode == 0 and "fill in" in result.stdout, kind
        assert tomllib.loads(path.read_text())["study"] == kind
        try:
            load_config(path)
        except ConfigError as exc:
            assert "missing" in str(exc), (kind, str(exc))
    again = ffsr_here("new", "fig5", str(tmp_path / "fig5.toml"))
    assert again.returncode == 2 and "already exists" in again.stderr
