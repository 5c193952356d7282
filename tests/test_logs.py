"""Recorded logs: the CSV format's reader (every refusal names file, row and column), its writer, rates and
accelerations derived when absent, and the round trip simulate -> write logs -> read -> identify."""

import tomllib

import numpy as np
import pytest

from conftest import ROOT
from helpers import edits, ffsr_here, study_text
from test_identification import SKEW_PAYLOAD

from framework.errors import LogError
from framework.identification import (IdentificationData, Regressors, Sampler, Sampling, Trial, exact_record,
                                      least_squares, phi_of, run_trial)
from framework.identification.bags import read_bag, write_bag
from framework.identification.logs import columns, log_text, read_log
from framework.identification.sensors import Record
from framework.runner import run_study
from framework.studies import load_config
from framework.studies import records as records_study

JOINTS = ("j1", "j2")


def synthetic(n=40):
    """A valid record of a two-joint robot (values need not be physical for the reader)."""
    t = np.linspace(0.0, 1.0, n)
    s = np.sin(np.pi * t)[:, None]
    signals = {"q": np.hstack([s, 2 * s]), "qd": np.hstack([s, s]), "qdd": np.hstack([s, -s]),
               "v_B": np.hstack([s, s, s]) * 1e-2, "w_B": np.hstack([s, s, s]) * 1e-3,
               "a_B": np.hstack([s, s, s]), "alpha_B": np.hstack([s, s, s])}
    return Record(t, signals)


def lines(n=40):
    return log_text(synthetic(n), JOINTS).splitlines()


def header_index(name):
    return lines()[0].split(",").index(name)


def set_cell(rows, row, column, value):
    """Rows of text with the cell at (spreadsheet row, column name) replaced."""
    rows = list(rows)
    cells = rows[row - 1].split(",")
    cells[header_index(column)] = value
    rows[row - 1] = ",".join(cells)
    return rows


def drop_column(rows, name):
    k = header_index(name)
    return [",".join(c for j, c in enumerate(r.split(",")) if j != k) for r in rows]


def read_text(tmp_path, rows, degree=5):
    path = tmp_path / "trial_1.csv"
    path.write_text("\n".join(rows) + "\n")
    return read_log(path, JOINTS, degree)


def test_write_then_read_gives_the_same_floats(tmp_path):
    record = synthetic()
    log = read_text(tmp_path, log_text(record, JOINTS).splitlines())
    assert log.derived == () and log.flags == ()
    for name, values in record.signals.items():
        assert np.array_equal(log.record.signals[name], values), name
    assert list(columns(JOINTS))[:4] == ["t", "q_j1", "q_j2", "qd_j1"]


REFUSALS = {
    "missing column": (lambda r: drop_column(r, "v_B_y"), 1, "v_B_y", "missing column"),
    "missing joint": (lambda r: drop_column(r, "q_j2"), 1, "q_j2", "missing column"),
    "part of a signal": (lambda r: drop_column(r, "qd_j2"), 1, "qd_j2", "give all or none"),
    "unknown joint": (lambda r: set_cell(r, 1, "q_j2", "q_elbow"), 1, "q_elbow", "unknown joint 'elbow'"),
    "unknown column": (lambda r: set_cell(r, 1, "qd_j2", "temperature"), 1, "temperature", "unknown column"),
    "pose column": (lambda r: set_cell(r, 1, "qd_j2", "quat_B_w"), 1, "quat_B_w", "not supported"),
    "duplicated time": (lambda r: set_cell(r, 7, "t", r[5].split(",")[0]), 7, "t", "duplicated time"),
    "time backwards": (lambda r: set_cell(r, 9, "t", "0.001"), 9, "t", "backwards"),
    "NaN": (lambda r: set_cell(r, 12, "w_B_z", "nan"), 12, "w_B_z", "not finite"),
    "not a number": (lambda r: set_cell(r, 4, "a_B_x", "1.2.3"), 4, "a_B_x", "not a number"),
    "empty cell": (lambda r: set_cell(r, 4, "q_j1", ""), 4, "q_j1", "not a number"),
    "short row": (lambda r: r[:10] + [",".join(r[10].split(",")[:-3])] + r[11:], 11, "alpha_B_x", "values for"),
    "too few samples": (lambda r: r[:5], 5, "t", "too few for the degree-5 fit"),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_bad_logs_are_refused_in_one_line_naming_file_row_and_column(tmp_path, case):
    change, row, column, what = REFUSALS[case]
    with pytest.raises(LogError) as info:
        read_text(tmp_path, change(lines()))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{tmp_path / 'trial_1.csv'}: row {row}, column {column!r}: "), message
    assert what in message


def test_a_base_moving_while_the_joints_rest_is_flagged(tmp_path):
    rows = set_cell(lines(), 2, "v_B_x", "0.5")
    assert read_text(tmp_path, rows).flags == ("base_moving_at_rest",)


@pytest.fixture(scope="module")
def skewed_trials(skewed):
    """Three trials of the skewed robot with a full-inertia, off-axis payload, exact records at 400 Hz."""
    true = skewed.with_payload(**SKEW_PAYLOAD)
    q0 = tuple(np.radians([20, -35, 50, 10, 30, -20]))
    trials = [Trial(j, q0, {j: 0.8}, 1.2) for j in true.joint_names]
    return [exact_record(run_trial(true, tr, 400.0)) for tr in trials]


def test_a_log_without_rates_or_accelerations_is_identified_from_its_fits(tmp_path, skewed, skewed_trials):
    reg = Regressors(skewed, "a4_link")
    truth = phi_of(SKEW_PAYLOAD["mass"], SKEW_PAYLOAD["com"], SKEW_PAYLOAD["inertia"])
    records = []
    for k, rec in enumerate(skewed_trials):
        path = tmp_path / f"trial_{k}.csv"
        path.write_text(log_text(rec, skewed.joint_names, signals=("q", "v_B", "w_B")))
        log = read_log(path, skewed.joint_names, degree=25)
        assert set(log.derived) == {"qd", "qdd", "a_B", "alpha_B"} and log.flags == ()
        inner = slice(len(rec.t) // 10, -len(rec.t) // 10)
        for name in log.derived:
            gap = np.abs(log.record.signals[name][inner] - rec.signals[name][inner]).max()
            assert gap <= 1e-6 * np.abs(rec.signals[name]).max(), name
        records.append(log.record)
    data = IdentificationData.from_records("a4_link", records, {})
    sampler = Sampler([r.t for r in records], Sampling(fit=False, samples_per_trial=20))
    for method in ("MC", "EM"):
        e = least_squares(reg, data, method, sampler)
        assert e.rank == 10
        scale = np.abs(truth)
        assert np.all(np.abs(e.phi - truth) <= 1e-5 * np.maximum(scale, 0.1 * scale.max())), method


TABLE3 = edits(study_text("table3"), ("rate_hz = 1000.0", "rate_hz = 200.0"), ("draws = 200", "draws = 0"),
               ("error_budget = true", "error_budget = false"), ("[compare]", "[output]\nrecords = true\n[compare]"))


def test_round_trip_simulate_write_read_identify_equals_identifying_the_simulation(tmp_path, paper):
    config = tmp_path / "table3.toml"
    config.write_text(TABLE3)
    out = tmp_path / "t3"
    summary = run_study(config, out, quiet=True, figures=False)  # its logs and summary
    paths = sorted((out / "logs").glob("*.csv"))
    assert [p.name for p in paths] == [f"joint_{j}.csv" for j in range(1, 7)]
    logs = [read_log(p, paper.joint_names) for p in paths]
    assert all(log.derived == () for log in logs)
    data = IdentificationData.from_records("link6", [log.record for log in logs], {})
    prep = tomllib.loads(TABLE3)["preprocess"]  # the study's own fit
    sampler = Sampler([log.record.t for log in logs], Sampling(True, prep["degree"], prep["samples_per_trial"]))
    for method in ("MC", "EM"):
        e = least_squares(Regressors(paper, "link6"), data, method, sampler)
        ours = summary["methods"][method]["estimate"]  # equal to round-off (BLAS paths may differ by layout)
        assert e.body.mass == pytest.approx(ours["mass"], rel=1e-12, abs=0)
        assert np.allclose(e.com, ours["com"], rtol=1e-12, atol=1e-14)
        assert np.allclose(e.inertia, ours["inertia"], rtol=1e-12, atol=1e-12)


def test_a_bag_round_trip_identifies_as_the_csv_does(tmp_path):
    """The example logs written as ROS 2 bags (SQLite3 and MCAP storage, the accelerometer as an Imu topic, by
    ``ffsr bag``) and read by the records study with format = "rosbag2": the same MC estimates as from the CSV files
    to round-off (the stamps in integer nanoseconds move the times by at most 1 ulp)."""
    logs = ROOT / "studies" / "examples" / "logs"
    (tmp_path / "bags").mkdir()
    for k, log in enumerate(sorted(logs.glob("trial_*.csv"))):
        extra = ["--mcap"] if k % 2 else []
        out = ffsr_here("bag", str(ROOT / "studies/robots/paper6dof.urdf"), str(log),
                        str(tmp_path / "bags" / log.stem), "--imu", *extra)
        assert out.returncode == 0, out.stderr
    mcap = next((tmp_path / "bags" / "trial_2").glob("*.mcap"))
    mcap.rename(tmp_path / "bags" / "trial_2.mcap")  # a bare .mcap file is a bag too
    (tmp_path / "bags" / "trial_2" / "metadata.yaml").unlink()
    (tmp_path / "bags" / "trial_2").rmdir()
    text = edits((ROOT / "studies/examples/records.toml").read_text(),
                 ('"../robots/', f'"{ROOT}/studies/robots/'), ('use = ["paper", "wls", "ml"]', 'use = ["paper", "ml"]'),
                 ('methods = ["MC", "EM"]', 'methods = ["MC"]'))
    (tmp_path / "logs").symlink_to(logs)
    (tmp_path / "csv.toml").write_text(text)
    (tmp_path / "bag.toml").write_text(edits(text, ('records = ["logs/trial_*.csv"]', 'records = ["bags/trial_*"]'),
                                             ("degree = 15 ", 'format = "rosbag2"\ndegree = 15 ')) +
                                       '\n[data.topics]\nbase_imu = "/base/imu"\n')
    csv = records_study.run(load_config(tmp_path / "csv.toml"))
    bag = records_study.run(load_config(tmp_path / "bag.toml"))
    assert [t["file"] for t in bag.trials] == [f"trial_{k}" + (".mcap" if k == 2 else "") for k in range(1, 7)]
    assert bag.trials[0]["measured"] == ["q", "qd", "v_B", "w_B", "a_B"]
    for name in ("paper", "ml"):
        a = np.array(list(csv.methods["MC"]["estimators"][name]["theta"].values()))
        b = np.array(list(bag.methods["MC"]["estimators"][name]["theta"].values()))
        assert np.allclose(a, b, rtol=1e-9, atol=1e-12), name


def test_a_bag_without_the_joint_states_is_refused_in_one_line(tmp_path, paper):
    log = read_log(ROOT / "studies/examples/logs/trial_1.csv", paper.joint_names)
    write_bag(tmp_path / "b", log.record, paper.joint_names, {"joint_states": "/other"})
    with pytest.raises(LogError, match=r"b: row 0, column '/joint_states': no sensor_msgs/msg/JointState messages"):
        read_bag(tmp_path / "b", paper.joint_names)
    with pytest.raises(LogError, match="row 1, column '/other': no position of joint 'jointX'"):
        read_bag(tmp_path / "b", ["jointX"], {"joint_states": "/other"})
    with pytest.raises(LogError, match="not a readable ROS 2 bag"):
        read_bag(tmp_path / "nothing", paper.joint_names)
