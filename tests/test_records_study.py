"""The records study as a user runs it: logs in, estimates, standard errors, identifiability, noise and a URDF
out; no truth needed (errors only with one); its summary is what a control study's [identified] source reads."""

from types import SimpleNamespace
import shutil

import numpy as np
import pytest

from conftest import ROOT
from helpers import edit, edits

import framework as fw
from framework.errors import ConfigError, LogError
from framework.runner import run_study
from framework.setups.control import identified_estimate

EXAMPLE = ROOT / "studies" / "examples"


def example(tmp_path, *changes):
    """The example config and its logs in a temporary folder, with ``changes`` to the config's text."""
    shutil.copytree(EXAMPLE / "logs", tmp_path / "logs")
    text = edit((EXAMPLE / "records.toml").read_text(), '"../robots/', f'"{ROOT}/studies/robots/')
    text = edits(text, ('use = ["paper", "wls", "ml"]', 'use = ["paper", "wls"]'), *changes)
    path = tmp_path / "records.toml"
    path.write_text(text)
    return path





def test_records_study_without_truth_gives_estimates_errors_and_a_urdf(tmp_path):
    config = example(tmp_path, ("[truth]  ", "# [truth]"), ("mass = 105.0", "# mass"), ("com = [0.72", "# com"),
                     ("inertia = [10.22", "# inertia"))
    out = tmp_path / "out"
    summary = run_study(config, out, quiet=True)
    for name in ("estimates", "identifiability", "noise", "trials"):
        assert (out / f"{name}.md").stat().st_size > 0
    assert summary["truth"] is None
    assert [t["derived"] for t in summary["trials"]] == [["qdd"]] * 6
    assert summary["noise"]["q"]["source"] == "estimated (differences)"
    assert summary["noise"]["q"]["sigma"] == pytest.approx(1e-3, rel=0.1)  # make_logs.py's sigma
    for m in ("MC", "EM"):
        block = summary["methods"][m]
        wls = block["estimators"]["wls"]
        assert wls["rank"] == 10 and wls["error_percent"] is None and wls["physical"]
        assert set(wls["std_error"]) == set(wls["theta"]) and all(v > 0 for v in wls["std_error"].values())
        urdf = fw.load_robot(out / block["urdf"])
        body = urdf.inertial("link6")
        assert body.mass == pytest.approx(block["estimate"]["mass"], rel=1e-9)
        assert abs(body.mass - 105.0) < 5 * wls["std_error"]["m"] + 1.0
        cfg = {"source": str(out / "summary.json"), "method": m, "mass": None, "com": None, "inertia": None}
        got = identified_estimate(SimpleNamespace(**cfg), "fig5.toml", tmp_path, "link6")
        assert got["mass"] == block["estimate"]["mass"] and np.allclose(got["inertia"], block["estimate"]["inertia"])
    assert "error %" not in (out / "estimates.md").read_text()


def test_every_estimator_runs_on_records_and_with_a_truth_the_errors_are_reported(tmp_path):
    every = 'use = ["paper", "wls", "iv", "tls", "ml", "ml_physical"]'
    summary = run_study(example(tmp_path, ('use = ["paper", "wls"]', every)), tmp_path / "out", quiet=True)
    for m in ("MC", "EM"):
        block = summary["methods"][m]
        assert list(block["estimators"]) == ["paper", "wls", "iv", "tls", "ml", "ml_physical"]
        assert block["estimator"] == "ml_physical" and not block["projected"]
        for name in ("ml", "ml_physical"):
            e = block["estimators"][name]
            assert e["status"] == "converged" and 0.8 < e["residual_rms"] < 1.2  # whitened: the noise model fits
            assert abs(e["theta"]["m"] - 105.0) < 4 * e["std_error"]["m"]
            assert set(e["bound_joint_noise"]["percent"]) == set(e["theta"])
        errors = block["estimators"]["wls"]["error_percent"]
        assert abs(errors["m"]) < 2 and abs(errors["a1"]) < 4
    assert "error %" in (tmp_path / "out" / "estimates.md").read_text()
    assert (tmp_path / "out" / "bound.md").exists()


def test_given_sigmas_are_used_and_reported(tmp_path):
    config = example(tmp_path, ('estimate = "differences"', 'estimate = "none"'),
                     ("# [noise.sigma]", "[noise.sigma]"), ("# q = 1e-3", "q = 2e-3\nqd = 1e-2\nv_B = 1e-3\n"
                                                             "w_B = 1e-3\na_B = 1e-2\nalpha_B = 1e-2"))
    summary = run_study(config, tmp_path / "out", quiet=True)
    assert summary["noise"]["q"] == {"sigma": 2e-3, "source": "given"}
    assert summary["noise"]["qdd"]["source"] == "derived"


def test_records_study_refusals(tmp_path):
    with pytest.raises(ConfigError, match=r"\[data\] key 'records': no file matches 'nothing/\*.csv'"):
        run_study(example(tmp_path, ('"logs/trial_*.csv"', '"nothing/*.csv"')), tmp_path / "o1", quiet=True)
    shutil.rmtree(tmp_path / "logs")
    with pytest.raises(ConfigError, match=r"\[noise\] key 'sigma.a_B': missing"):
        run_study(example(tmp_path, ('estimate = "differences"', 'estimate = "none"')), tmp_path / "o2", quiet=True)
    shutil.rmtree(tmp_path / "logs")
    config = example(tmp_path)
    log = tmp_path / "logs" / "trial_3.csv"
    log.write_text(log.read_text().replace("q_joint4", "q_wrist"))
    with pytest.raises(LogError, match=r"trial_3.csv: row 1, column 'q_wrist': unknown joint 'wrist'"):
        run_study(config, tmp_path / "o3", quiet=True)
