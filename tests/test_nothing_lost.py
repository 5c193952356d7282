"""Nothing lost (issue 21, items 1-4, 15 and 17): the output swap re-checks what it replaces, only a result
whose marker lists its files is replaced, a config's default output follows the config, record names never
collide, and a saved config.toml is valid TOML that runs as it stands."""

import json
import os
import tomllib
from pathlib import Path

import pytest

from conftest import ROOT
from helpers import edit, ffsr_here, study_text
from framework import runner
from framework.config import dump_toml
from framework.errors import ConfigError, FrameworkError
from framework.output import MARKER, Output


def result(target: Path, **files) -> Path:
    with Output(target) as out:
        for name, text in files.items():
            out.text(text, name)
    return target


# --- 1. the swap re-checks what it replaces --------------------------------------------------------


def test_a_file_added_to_the_target_during_a_run_is_kept_and_so_is_the_new_result(tmp_path):
    target = result(tmp_path / "res", a="old")
    with pytest.raises(FrameworkError, match="changed while this run was going") as refused:
        with Output(target) as out:
            out.text("new", "a")
            (target / "thesis.tex").write_text("mine")  # a user adds a file meanwhile
    assert (target / "thesis.tex").read_text() == "mine" and (target / "a").read_text() == "old"
    kept = Path(str(refused.value).split("the new result is in ")[1].split()[0].rstrip(";,."))
    assert (kept / "a").read_text() == "new" and kept.parent == tmp_path
    assert not list(tmp_path.glob(".res.*.partial"))


def test_a_result_made_inside_the_target_during_a_run_is_not_deleted(tmp_path):
    outer = result(tmp_path / "nest", a="old")
    with pytest.raises(FrameworkError, match="changed while this run was going"):
        with Output(outer) as out:
            out.text("new", "a")
            result(outer / "inner", b="inner result")  # a run to o/nest/inner finishes meanwhile
    assert (outer / "inner" / "b").read_text() == "inner result"


def test_a_file_changed_in_the_target_during_a_run_is_kept(tmp_path):
    target = result(tmp_path / "res", a="old")
    with pytest.raises(FrameworkError, match="changed while this run was going"):
        with Output(target) as out:
            out.text("new", "a")
            (target / "a").write_text("edited by hand, longer")
    assert (target / "a").read_text() == "edited by hand, longer"


def test_an_untouched_target_is_still_replaced(tmp_path):
    target = result(tmp_path / "res", a="old")
    result(target, a="new")
    assert (target / "a").read_text() == "new" and not list(tmp_path.glob("res.*"))


# --- 2. only a marker that lists its files ------------------------------------------------------------


@pytest.mark.parametrize("marker", ["", "{}", "ffsr results\n", '{"files": "a"}', "[]"])
def test_a_folder_whose_marker_lists_nothing_is_not_replaced(tmp_path, marker):
    folder = tmp_path / "d"
    folder.mkdir()
    (folder / MARKER).write_text(marker)
    (folder / "thesis.tex").write_text("mine")
    with pytest.raises(ConfigError, match="refusing to replace it"):
        with Output(folder):
            pass
    assert (folder / "thesis.tex").read_text() == "mine"


# --- 3. a copied config's default output follows the config -----------------------------------------


def test_a_config_outside_a_studies_folder_writes_beside_itself(tmp_path, monkeypatch):
    config = tmp_path / "copy" / "table2.toml"
    config.parent.mkdir()
    config.write_text(study_text("table2"))
    monkeypatch.chdir(tmp_path)
    assert runner.default_out(config) == config.parent / "results" / "table2"
    assert runner.default_out(ROOT / "studies" / "fig5.toml") == ROOT / "results" / "fig5"
    assert runner.default_out(ROOT / "studies" / "examples" / "records.toml") == ROOT / "results" / "records"
    committed = (ROOT / "results" / "table2" / "summary.json").read_bytes()
    runner.run_study(config, quiet=True, figures=False)
    assert (config.parent / "results" / "table2" / "summary.json").is_file()
    assert (ROOT / "results" / "table2" / "summary.json").read_bytes() == committed


# --- 4. record names never collide -------------------------------------------------------------------


def test_trial_names_that_would_share_a_log_file_are_refused(tmp_path):
    from framework.studies import identification, load_config

    text = edit(study_text("table2"), 'name = "joint 2"', 'name = "joint_1"', count=1)
    text += "\n[output]\nrecords = true\n"
    (tmp_path / "t.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"'joint 1' and 'joint_1'.*logs/joint_1\.csv"):
        identification.Experiment(identification.experiment_spec(load_config(tmp_path / "t.toml")))
    (tmp_path / "e.toml").write_text(edit(study_text("table2"), 'name = "joint 2"', 'name = ""', count=1))
    with pytest.raises(ConfigError, match="empty"):
        identification.Experiment(identification.experiment_spec(load_config(tmp_path / "e.toml")))


# --- 15. the output place and the previous result, checked before computing ---------------------------


def test_out_root_is_refused_in_one_line(tmp_path):
    done = ffsr_here("run", str(ROOT / "studies" / "joint_drive.toml"), "--out", "/")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith("ffsr: error: /: ")


def test_a_read_only_previous_result_is_refused_before_computing(tmp_path, monkeypatch):
    target = result(tmp_path / "res", a="old")
    access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode: Path(path) != target and access(path, mode))  # (root)
    with pytest.raises(ConfigError, match="not writable"):
        Output(target).__enter__()
    assert not list(tmp_path.glob(".res.*"))


def test_a_previous_result_that_cannot_be_moved_keeps_the_new_one_visible(tmp_path, monkeypatch):
    target = result(tmp_path / "res", a="old")
    real = os.replace

    def refuse(src, dst):
        if Path(src) == target:
            raise PermissionError(13, "Permission denied")
        return real(src, dst)

    with pytest.raises(FrameworkError, match="the new result is in") as refused:
        with Output(target) as out:
            out.text("new", "a")
            monkeypatch.setattr(os, "replace", refuse)
    monkeypatch.undo()
    assert (target / "a").read_text() == "old" and not list(tmp_path.glob(".res.*.partial"))
    assert "res.new" in str(refused.value) and (tmp_path / "res.new" / "a").read_text() == "new"


# --- 17. a saved config.toml is valid TOML and runs as it stands -------------------------------------


def test_dump_toml_escapes_newlines_controls_and_keys_that_are_not_bare():
    data = {"title": 'two\nlines\t"quoted" \\ \x01', "options": {"a key": 1, "dotted.key": "x", "ok_key-1": True},
            "list": [{"na me": 1.5}]}
    assert tomllib.loads(dump_toml(data)) == data


def test_a_saved_config_runs_from_its_result_folder(tmp_path):
    out = tmp_path / "t2"
    runner.run_study(ROOT / "studies" / "table2.toml", out, quiet=True, figures=False)  # relative robot, reference
    saved = out / "config.toml"
    assert "# the unknown body U: link 6 together with the object" in saved.read_text()  # its own text, commented
    again = tmp_path / "again"
    runner.run_study(saved, again, quiet=True, figures=False)
    first, second = (json.loads((d / "summary.json").read_text()) for d in (out, again))
    for summary in (first, second):  # (a run's CPU time: its process's and its children's, at most every core's)
        assert 0 < summary["cpu_time_s"] <= (os.cpu_count() or 1) * summary["run_time_s"] + 0.5, summary
        del summary["provenance"], summary["run_time_s"], summary["cpu_time_s"], summary["config"]["name"]
    assert first == second and first["study"] == "table2"
    assert runner.default_out(saved, "table2") == out  # without --out it writes that result again
