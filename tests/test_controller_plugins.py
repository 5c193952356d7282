"""The controller plug-in contract: a user's controller by "module:Class", refusals, steps seen once.
The command line runs in this process (``ffsr_here``): the same exit codes and messages as the program."""

import json
import shutil
import sys

import numpy as np
import pytest

from conftest import ROOT
from helpers import ffsr_here

from framework.runner import run_config
from framework.studies import load_config

EXAMPLE = ROOT / "studies" / "examples"


@pytest.fixture(autouse=True)
def fresh_user_module():
    """Each test imports its own copy of the example's module (Python keeps an imported module by name)."""
    sys.modules.pop("my_rac", None)
    yield
    sys.modules.pop("my_rac", None)


def copy_example(tmp_path, edit=None):
    """The worked example (config and module) in a temporary folder, the config edited by ``edit``."""
    for name in ("user_controller.toml", "my_rac.py"):
        shutil.copy(EXAMPLE / name, tmp_path / name)
    config = tmp_path / "user_controller.toml"
    text = config.read_text().replace('"../robots/', f'"{ROOT}/studies/robots/')
    if edit:
        old, new = edit
        assert old in text, f"the example config has no {old!r}"
        text = text.replace(old, new)
    config.write_text(text)
    return config


def test_a_user_rac_reproduces_the_builtin(tmp_path):
    config = copy_example(tmp_path)
    run_config(load_config(config), tmp_path / "out", quiet=True, figures=False)  # nothing here looks at figures
    builtin = np.loadtxt(tmp_path / "out" / "errors_rac.csv", delimiter=",", skiprows=1)[:, 1:7]
    mine = np.loadtxt(tmp_path / "out" / "errors_my_rac.csv", delimiter=",", skiprows=1)[:, 1:7]
    scale = np.abs(builtin).max(axis=0)
    assert scale[:3].max() > 0.1  # the nominal model errs: a comparison that could fail
    assert np.all(np.abs(mine - builtin) <= 1e-6 * scale)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    steps = summary["controllers"]["my_rac"]["compute_time_per_step_s"]
    assert 0 < steps["median"] <= steps["max"]


@pytest.mark.parametrize("edit, message", [
    (('type = "my_rac:MyRAC"', 'type = "pid"'), "unknown controller type 'pid'"),
    (('type = "my_rac:MyRAC"', 'type = "no_such_module:MyRAC"'), "cannot import module 'no_such_module'"),
    (('type = "my_rac:MyRAC"', 'type = "my_rac:Missing"'), "has no class 'Missing'"),
    (("damping = 1.0 }", "damping = 1.0, gain = 3 }"), "unknown key 'gain'"),
    (("bandwidth = 4.0, damping", 'bandwidth = "fast", damping'), "key 'bandwidth'"),
    (('type = "my_rac:MyRAC"', 'type = "my_rac:MyRAC"\njacobian = "fixed_base"'), "takes no Jacobian choice"),
])
def test_bad_controller_configs_are_refused_in_one_line(tmp_path, edit, message):
    result = ffsr_here("run", str(copy_example(tmp_path, edit)), "--out", str(tmp_path / "out"), "-q")
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_a_constructor_that_fails_is_reported(tmp_path):
    config = copy_example(tmp_path)
    (tmp_path / "my_rac.py").write_text((tmp_path / "my_rac.py").read_text().replace(
        "self.model, self.path = model, path", "raise RuntimeError('no licence')"))
    result = ffsr_here("run", str(config), "--out", str(tmp_path / "out"), "-q")
    assert result.returncode == 2 and "cannot be constructed: RuntimeError: no licence" in result.stderr


COUNTER = '''
import numpy as np

class Counter:
    """Holds zero torque; records each call, so a step seen twice (or recomputed) shows."""

    def __init__(self, model, path, options):
        self.model, self.path, self.n, self.calls = model, path, model.n, []

    def reset(self, t0, x0):
        self.calls = []

    def __call__(self, t, x):
        self.calls.append(t)
        return np.zeros(self.n), {"count": len(self.calls)}
'''


def test_a_stateful_controller_sees_each_control_step_once(tmp_path, paper, paper_loaded):
    from controllers.closed_loop import simulate_closed_loop
    from controllers.paths import StraightLinePath
    from controllers.registry import build, controller_class

    (tmp_path / "counter.py").write_text(COUNTER)
    cls = controller_class("counter:Counter", "test", tmp_path)
    x0 = paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90]))
    p0, R0 = paper_loaded.hand_pose(x0)
    controller = build(cls, paper, StraightLinePath(p0, R0), {}, "test")
    run = simulate_closed_loop(paper_loaded, controller, x0, 1.0, 20.0, dt=0.01, rtol=1e-8, atol=1e-10)
    assert np.allclose(controller.calls, np.arange(20) * 0.05, atol=1e-12)  # once per step, in order
    assert run.steps.diagnostics["count"].tolist() == list(range(1, 21))
    assert run.diagnostics["count"][-1] == 20 and run.diagnostics["count"][0] == 1  # held between steps
    with pytest.raises(Exception, match="not a pure function of the state"):
        simulate_closed_loop(paper_loaded, controller, x0, 1.0, None, dt=0.1)


def test_controllers_study_tabulates_every_controller(tmp_path):
    config = copy_example(tmp_path, ('study = "fig5"', 'study = "controllers"'))
    text = config.read_text()
    config.write_text(text.replace("options = { bandwidth = 4.0, damping = 1.0 }",
                                   "options = { bandwidth = 4.0, damping = 1.0 }\nrate_hz = 50.0"))
    result = ffsr_here("run", str(config), "--out", str(tmp_path / "out"), "-q")
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    mine, rac = summary["controllers"]["my_rac"], summary["controllers"]["rac"]
    for key in ("max_position_error_m", "final_position_error_m", "max_orientation_error_rad",
                "max_base_rotation_rad", "peak_torque_Nm", "control_effort_N2m2s"):
        assert mine[key] > 0 and rac[key] > 0
    assert mine["control_steps"] == 300  # 6 s at 50 Hz, each step logged once
    assert 0.5 < mine["max_base_rotation_rad"] < 1.5  # the base turns about 50 deg during the move
    # the same law sampled at 50 Hz tracks nearly as the continuous one (the nominal model dominates the error)
    assert abs(mine["max_position_error_m"] - rac["max_position_error_m"]) < 0.05 * rac["max_position_error_m"]
    assert {"controllers.csv", "controllers.md", "controllers.png", "controllers.pdf"} <= {
        p.name for p in (tmp_path / "out").iterdir()}
