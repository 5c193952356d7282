"""Study base_modes on a reduced config: a shorter task, two of the three modes, the controllers' Python calls.
Its outputs, summary keys and section of results/README.md, and
what the numbers must say: the true model holds the hand and what the mode holds, identification cuts the nominal
model's error, the impulse is zero without thrust."""

import json

import pytest

from framework.report.paper import base_modes as section
from framework.runner import run_config
from framework.studies import load_config
from helpers import edit, edits, study_text


def reduced(tmp_path, modes='["free_floating", "pose_hold"]'):
    text = edits(study_text("base_modes"), ("displacement = [-2.0, 1.0, 0.0]\nduration = 4.0",
                                             "displacement = [-1.0, 0.5, 0.0]\nduration = 2.0"),
                 ("t_end = 6.0", "t_end = 2.0"))
    text = edit(text, "\n[robot] ", f"\nmodes = {modes}\n\n[robot] ", count=1)
    path = tmp_path / "base_modes.toml"
    path.write_text(text)
    return load_config(path)


def test_base_modes_writes_its_outputs_and_its_numbers_say_what_they_should(tmp_path):
    summary = run_config(reduced(tmp_path), tmp_path / "out", quiet=True)
    files = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"base_modes.png", "base_modes.pdf", "base_modes.csv", "base_modes.md", "summary.json"} <= files
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["modes"].keys() == {"free_floating", "pose_hold"}
    keys = {"max_position_error_m", "max_base_rotation_rad", "max_wheel_speed_rad_s", "thruster_impulse_Ns", "status"}
    for mode, models in summary["modes"].items():
        assert set(models) == {"nominal", "paper_ls", "ml", "true", "fixed_base"}, mode
        for model, v in models.items():
            assert keys <= set(v) and v["status"] == "ok", (mode, model, v.get("message"))
            assert v["max_wheel_speed_rad_s"] <= v["wheel_speed_limit_rad_s"]
        assert models["true"]["max_position_error_m"] < 1e-6
        assert models["nominal"]["max_position_error_m"] > 100 * max(models["ml"]["max_position_error_m"],
                                                                     models["paper_ls"]["max_position_error_m"])
    free, pose = summary["modes"]["free_floating"], summary["modes"]["pose_hold"]
    assert free["true"]["thruster_impulse_Ns"] == 0.0 and free["true"]["max_base_rotation_rad"] > 0.1
    assert pose["true"]["max_base_rotation_rad"] < 1e-6 and pose["true"]["max_base_position_m"] < 1e-6
    assert pose["true"]["thruster_impulse_Ns"] > 10.0
    assert pose["true"]["fuel_kg"] == pytest.approx(pose["true"]["thruster_impulse_Ns"] / (220.0 * 9.80665))
    assert set(summary["identification"]["pose_hold"]["bound_percent"]) == {"MC", "EM"}
    text = section.section({"base_modes": summary})
    best = max(("free_floating", "pose_hold"), key=lambda m: max(summary["modes"][m][x]["ratio_to_nominal"]
                                                                  for x in ("paper_ls", "ml")))
    assert f"Identification matters most with the base in **{best.replace('_', ' ')}**" in text
    assert "Every run stayed within the wheels' and thrusters' limits." in text
