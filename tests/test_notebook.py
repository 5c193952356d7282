"""The notebook API (framework.read_logs, identify, load_result; Estimate.project; with_payload of a body) and the
example scripts under examples/, which the tests run."""

import importlib.util
from dataclasses import replace

import numpy as np
import pytest

import framework as fw
from conftest import OBJECT, ROOT
from framework.errors import IdentificationError, InputError, ModelError
from framework.identification import Sampler, Sampling
from framework.inertia import PARAMETER_NAMES, BodyInertia, theta_of_phi
from framework.runner import run_study
from framework.studies import load_config
from framework.studies import records as records_study
from helpers import edits, require, study_text

LOGS = ROOT / "studies" / "examples" / "logs"


@pytest.fixture(scope="module")
def logs(paper):
    return fw.read_logs([LOGS / "trial_*.csv"], paper)


def test_read_logs_gives_records_with_what_the_file_measured(logs, paper):
    assert [r.name for r in logs] == [f"trial_{k}" for k in range(1, 7)]
    assert all(isinstance(r, fw.Record) for r in logs)
    assert "qdd" in logs[0].derived and "qdd" not in logs[0].measured and logs[0].signals["qdd"].shape[1] == paper.n
    with pytest.raises(fw.ConfigError, match="no file matches"):
        fw.read_logs(["nowhere/*.csv"], paper)


def test_identify_gives_the_records_studys_estimates(logs, paper, tmp_path):
    """The same logs through the notebook call and through the records study: the same θ (the same code on the
    same data), for the paper's least squares and the nuisance ML."""
    (tmp_path / "logs").symlink_to(LOGS)
    (tmp_path / "r.toml").write_text(edits((ROOT / "studies/examples/records.toml").read_text(),
                                           ('"../robots/', f'"{ROOT}/studies/robots/'),
                                           ('use = ["paper", "wls", "ml"]', 'use = ["paper", "ml"]'),
                                           ('methods = ["MC", "EM"]', 'methods = ["MC"]')))
    study = records_study.run(load_config(tmp_path / "r.toml")).methods["MC"]["estimators"]
    for ours, theirs in (("ls", "paper"), ("ml", "ml")):
        e = fw.identify(paper, "link6", logs, "MC", ours)
        expected = np.array(list(study[theirs]["theta"].values()))
        assert np.allclose(theta_of_phi(e.phi), expected, rtol=1e-9, atol=1e-12), ours
        assert e.rank == 10 and all(e.determined.values())
    # the ML's standard errors are the records study's bound (θ coordinates, the mass's as m)
    std = np.array([e.std[n] for n in PARAMETER_NAMES])
    assert np.allclose(std, list(study["ml"]["std_error"].values()), rtol=1e-9)
    truth = np.array([OBJECT["mass"], *OBJECT["com"], 10.22, 0, 0, 13.22, 0, 13.67])
    assert abs(e.body.mass - truth[0]) < 3 * e.std["m"] and abs(e.body.com[0] - truth[1]) < 3 * e.std["a1"]


def test_estimate_says_whether_it_is_physical_and_projects(paper, logs):
    """An estimate that is not a body: is_physical() is False (a bool, not a truthy dict), project() gives the
    nearest physical body, which with_payload takes; the raw body is refused, naming the way out."""
    estimate = fw.identify(paper, "link6", logs, "MC", "ls")
    assert estimate.is_physical() is True and estimate.project() is estimate
    bad = replace(estimate, phi=np.r_[1 / 100.0, 0.7, 0, 0, 1.0, 0, 0, 1.0, 0, 5.0], problems=[])
    assert bad.is_physical() is False  # principal moments 1, 1, 5: the triangle inequality fails
    with pytest.raises(ModelError, match=r"estimate.project\(\)"):
        paper.with_payload("link6", bad.body)
    projected = bad.project()
    assert projected.projected and projected.is_physical() and projected.rank == bad.rank
    assert np.allclose(projected.body.com, bad.body.com, atol=1e-3 * 0.7)  # what was physical barely moves
    robot = paper.with_payload("link6", projected.body)
    assert np.isclose(robot.inertial("link6").mass, projected.body.mass)
    with pytest.raises(InputError, match="give a body"):
        paper.with_payload("link6", 100.0)


def test_sampler_refuses_one_flat_array_of_times():
    t = np.linspace(0, 1, 50)
    with pytest.raises(IdentificationError, match=r"pass \[t\] for a single trial"):
        Sampler(t, Sampling())
    with pytest.raises(IdentificationError, match="at least two instants"):
        Sampler([t, np.array([0.0])], Sampling())
    assert len(Sampler([t], Sampling(degree=3)).plans) == 1


def test_load_result_reads_summary_tables_and_config(tmp_path):
    pandas = require("pandas", "SavedResult.table's DataFrames")
    (tmp_path / "jd.toml").write_text(edits(study_text("joint_drive"), ("t_end = 10.0", "t_end = 1.0")))
    summary = run_study(tmp_path / "jd.toml", tmp_path / "out", quiet=True, figures=False)
    result = fw.load_result(tmp_path / "out")
    assert result.kind == "joint_drive" and result.summary["run_time_s"] == summary["run_time_s"]
    assert result.config["study"] == "joint_drive" and "final" in result.tables
    frame = result.table("final")
    assert isinstance(frame, pandas.DataFrame) and len(frame) == len(result.rows("final"))
    assert frame.columns.tolist() == list(result.rows("final")[0])
    with pytest.raises(InputError, match="no table 'nope'"):
        result.table("nope")
    with pytest.raises(fw.ConfigError, match="not a result folder"):
        fw.load_result(tmp_path)


def test_examples_run(tmp_path):
    """Every script under examples/ runs (its main, in this process) and says what it should."""
    path = ROOT / "examples" / "identify_from_logs.py"
    spec = importlib.util.spec_from_file_location("identify_from_logs", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(tmp_path)
    assert out["estimate"].is_physical() and isinstance(out["estimate"].body, BodyInertia)
    assert out["errors"]["identified"] < out["errors"]["nominal"] / 100
    assert sorted(p.name for p in (ROOT / "examples").glob("*.py")) == ["identify_from_logs.py"]
