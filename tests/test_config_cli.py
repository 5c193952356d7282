"""Config and command line (issue 21 items 10, 15, 16 and issue 25 item 8): values accepted without meaning are
refused, every config error is found before a worker starts, ``-q`` is quiet, every line of a study carries its
``[name]``, progress counts the draws once."""

import io
import re

import pytest

from conftest import ROOT
from helpers import ONE_TRIAL, edit, edits, ffsr_here, study_text
from framework import runner
from framework.config import Key, check, spec_class, spec_of
from framework.errors import ConfigError
from framework.progress import Progress
from framework.studies import before_after, estimators, load_config


def one_line(result, *fragments, code=2):
    assert result.returncode == code, result.stderr
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    for fragment in fragments:
        assert fragment in last, last
    return last


JD = str(ROOT / "studies" / "joint_drive.toml")


@pytest.mark.parametrize("option, value", [("--workers", "0"), ("--workers", "-2"), ("--workers", "two"),
                                           ("--scheduler", "not a url"), ("--scheduler", "http://localhost:8787"),
                                           ("--scheduler", "tcp://host")])
def test_an_option_without_meaning_is_refused_at_once(tmp_path, option, value):
    """--workers must be a positive number, --scheduler the address of a Dask scheduler (issue 21 items 10, 15)."""
    done = ffsr_here("run", JD, "--out", str(tmp_path / "o"), option, value)
    assert done.returncode == 2 and option in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "o").exists()


def test_needs_that_name_no_study_are_refused_by_ffsr_run(tmp_path):
    (tmp_path / "one.toml").write_text('needs = ["missing"]\n' + ONE_TRIAL)
    one_line(ffsr_here("run", str(tmp_path / "one.toml"), "--out", str(tmp_path / "o")), "key 'needs'",
             "missing.toml")
    (tmp_path / "missing.toml").write_text(ONE_TRIAL)  # now it names a study beside it
    assert ffsr_here("run", str(tmp_path / "one.toml"), "--out", str(tmp_path / "o"), "-q").returncode == 0


def test_an_integer_beyond_the_floats_is_refused_in_one_line(tmp_path):
    (tmp_path / "jd.toml").write_text(edit(study_text("joint_drive"), "t_end = 10.0", "t_end = 1" + "0" * 400))
    one_line(ffsr_here("run", str(tmp_path / "jd.toml"), "--out", str(tmp_path / "o")), "key 't_end'",
             "beyond the range")


def test_a_schemas_spec_class_is_made_once():
    """A study's spec class is made once per schema (making a dataclass costs about a millisecond, and a study run
    parses hundreds of tables: a cache that never hit cost 0.5-1 s of CPU per run); two specs of one table are equal."""
    schema = {"a": Key("float", 1.0), "sub": {"b": Key("int", 2)}}
    assert spec_class(schema, "Once") is spec_class(schema, "Once")
    assert spec_of(schema, {"a": 2.0, "sub": {"b": 3}}, "Once") == spec_of(schema, {"a": 2.0, "sub": {"b": 3}}, "Once")
    assert spec_of(schema, {"a": 2.0, "sub": {"b": 3}}, "Once").sub.b == 3


def test_a_toml_datetime_in_a_free_table_is_refused_on_load(tmp_path):
    schema = {"options": Key("table", {}), "values": Key("list", None)}
    with pytest.raises(ConfigError, match=r"key 'options': a TOML date or time \(2024-01-02T03:04:05\)"):
        check({"options": {"when": __import__("datetime").datetime(2024, 1, 2, 3, 4, 5)}}, schema, "c.toml", ROOT)
    with pytest.raises(ConfigError, match="key 'values': a TOML date"):
        check({"values": [__import__("datetime").date(2024, 1, 2)]}, schema, "c.toml", ROOT)


def test_sweeping_the_study_kind_is_refused(tmp_path):
    (tmp_path / "s.toml").write_text(study_text("joint_drive") + '\n[[sweep.axes]]\nkey = "study"\n'
                                     'values = ["joint_drive", "controllers"]\n')
    one_line(ffsr_here("run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o")), "[sweep] axis 'study'")


# --- -q and the [study] prefix --------------------------------------------------------------------------


TINY_FIG5 = (("t_end = 6.0", "t_end = 0.2"), ('source = "../results/table3/summary.json"', ""),
             ('method = "MC"', 'mass = 105.0\ncom = [0.72, 0.0, 0.0]\ninertia = [10.22, 13.22, 13.67]'))


def test_quiet_prints_nothing_and_a_run_prefixes_every_line(tmp_path, capsys):
    (tmp_path / "f5.toml").write_text(edits(study_text("fig5"), *TINY_FIG5))
    runner.run_study(tmp_path / "f5.toml", tmp_path / "l", figures=False)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) > 4 and all(line.startswith("[f5] ") for line in lines), lines  # the controllers' lines too
    # the command line's -q: an identification's progress lines are off too
    (tmp_path / "one.toml").write_text(ONE_TRIAL)
    loud = ffsr_here("run", str(tmp_path / "one.toml"), "--out", str(tmp_path / "o1"))
    assert "simulating trials" in loud.stderr
    done = ffsr_here("run", str(tmp_path / "one.toml"), "--out", str(tmp_path / "o2"), "-q")
    assert done.returncode == 0 and done.stderr == "" and done.stdout == ""


def test_prefix_and_quiet_apply_to_progress_lines():
    from framework.progress import prefixed, quieted

    stream = io.StringIO()
    with prefixed("study"):
        Progress(2, "draws", stream=stream).step(2)
        with quieted():
            Progress(2, "draws", stream=stream).step(2)
    assert stream.getvalue() == "[study] draws: 2/2 (100 %), 0.0 s\n" or re.fullmatch(
        r"\[study\] draws: 2/2 \(100 %\), \d+\.\d s\n", stream.getvalue())


def test_progress_of_weighted_calls_counts_each_draw_once():
    stream = io.StringIO()
    progress = Progress(20, "[ba] draws", stream=stream)
    runner.execute(divmod, [(7, 2), (9, 4)], progress=progress, weights=[10, 10])
    counts = re.findall(r"(\d+)/20", stream.getvalue())
    assert counts[-1] == "20" and counts.count("20") == 1


# --- before_after: its identification config, checked before any task ------------------------------------


def no_executor(task, calls, progress=None, weights=None):
    raise AssertionError("a task was started")


def test_before_after_takes_an_identification_config_as_its_docs_say(tmp_path):
    config = {**load_config(ROOT / "studies" / "before_after.toml")}
    config["identification"] = {**config["identification"], "config": str(ROOT / "studies" / "table3.toml")}
    config["setups"] = [s for s in config["setups"] if s["trials"] == "paper"]
    base = before_after.identification_config(config, "ba.toml")
    assert base["sensors"]["sigma"]["v_B"] == 0.031 and base["preprocess"]["degree"] == 5
    assert len(base["trials"]) == 6 and base["_designed"] is None
    # and the estimators schema takes an identification config's [sensors] seed
    assert estimators.config_of(ROOT / "studies" / "table3.toml", "w")["sensors"]["seed"] == 1


def test_before_after_finds_a_bad_identification_config_before_any_task(tmp_path):
    config = load_config(ROOT / "studies" / "before_after.toml")
    bad = tmp_path / "ident.toml"
    bad.write_text(edit(study_text("table3"), "[preprocess]", "[preprocess]\nwrong_key = 1"))
    config["identification"] = {**config["identification"], "config": str(bad)}
    with pytest.raises(ConfigError, match=r"ident\.toml \[preprocess\]: unknown key 'wrong_key'"):
        before_after.run(config, executor=no_executor)
    quantised = tmp_path / "q.toml"
    quantised.write_text(study_text("table3") + "\n[sensors.quantum]\nq = 0.01\n")
    config["identification"] = {**config["identification"], "config": str(quantised)}
    with pytest.raises(ConfigError, match=r"\[sensors.quantum\]: the likelihood estimators assume Gaussian"):
        before_after.run(config, executor=no_executor)


def test_before_after_counts_its_draws_once_over_its_tasks():
    config = load_config(ROOT / "studies" / "before_after.toml")
    config["setups"] = [s for s in config["setups"] if s["trials"] == "paper"]
    config["draws"] = {**config["draws"], "count": 20, "chunks": 2}
    seen = {}

    def executor(task, calls, progress=None, weights=None):
        seen.update(total=progress.total, weights=weights, calls=len(calls))
        raise KeyboardInterrupt  # stop here: what matters is what the tasks were given

    with pytest.raises(KeyboardInterrupt):
        before_after.run(config, executor=executor)
    assert seen == {"total": 20, "weights": [10, 10], "calls": 2}


# --- 16. messages that name the file and the key or row ---------------------------------------------------


def test_a_robot_file_value_that_would_overflow_names_the_file_and_element(tmp_path):
    urdf = (ROOT / "studies" / "robots" / "paper6dof.urdf").read_text()
    (tmp_path / "big.urdf").write_text(re.sub(r'mass value="[0-9.]+"', 'mass value="1e300"', urdf, count=1))
    (tmp_path / "jd.toml").write_text(study_text("joint_drive").replace(f"{ROOT}/studies/robots/paper6dof.urdf",
                                                                        str(tmp_path / "big.urdf")))
    one_line(ffsr_here("run", str(tmp_path / "jd.toml"), "--out", str(tmp_path / "o")), "jd.toml", "big.urdf",
             "<mass> attribute 'value'", "1e300")


@pytest.mark.parametrize("study, old, new, fragments", [
    ("joint_drive", "mass = 105.0", "mass = -1", ("[robot.payload]", "mass must be positive")),
    ("estimators", "noise_levels = [", "noise_levels = [-1.0, ", ("[estimators] key 'noise_levels'",)),
])
def test_a_bad_value_names_its_config_and_key(tmp_path, study, old, new, fragments):
    (tmp_path / "s.toml").write_text(edit(study_text(study), old, new, count=1))
    one_line(ffsr_here("run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o")), "s.toml", *fragments)


def test_a_log_too_short_for_the_likelihood_names_the_log_and_the_key(tmp_path):
    logs = ROOT / "studies" / "examples" / "logs"
    (tmp_path / "logs").mkdir()
    for k in range(1, 7):
        lines = (logs / f"trial_{k}.csv").read_text().splitlines()
        (tmp_path / "logs" / f"trial_{k}.csv").write_text("\n".join(lines[:80] if k == 1 else lines) + "\n")
    text = (ROOT / "studies" / "examples" / "records.toml").read_text().replace('"../robots/', f'"{ROOT}/studies/robots/')
    (tmp_path / "r.toml").write_text(text)
    one_line(ffsr_here("run", str(tmp_path / "r.toml"), "--out", str(tmp_path / "o")), "trial_1.csv: 79 samples",
             "[estimators] key 'nodes'")


# --- 12 and 15: schedulers that answer garbage, sweeps whose workers are gone ---------------------------------


def test_an_address_that_answers_garbage_is_refused_in_one_line(tmp_path):
    import socket
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)

    def answer():
        for _ in range(4):
            try:
                conn, _ = server.accept()
            except OSError:
                return
            conn.sendall(b"\xff" * 64 + b"HTTP/1.1 200 OK\r\n\r\n")
            conn.close()

    threading.Thread(target=answer, daemon=True).start()
    (tmp_path / "s.toml").write_text(study_text("table2") + '\n[[sweep.axes]]\nkey = "sensors.seed"\nvalues = [1, 2]\n')
    try:
        done = ffsr_here("run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "--scheduler",
                         f"tcp://127.0.0.1:{server.getsockname()[1]}")
    finally:
        server.close()
    one_line(done, "did not answer as a Dask scheduler")
    assert not (tmp_path / "o").exists()


def test_a_sweep_on_a_cluster_without_workers_fails_its_points_instead_of_waiting(tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    monkeypatch.setattr(runner, "NO_WORKERS_S", 1.0)
    (tmp_path / "s.toml").write_text(study_text("table2") + '\n[[sweep.axes]]\nkey = "sensors.seed"\nvalues = [1, 2]\n')
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        with pytest.raises(runner.SweepFailure, match="2 of 2 sweep points failed.*no worker for 1 s"):
            runner.run_study(tmp_path / "s.toml", tmp_path / "o", quiet=True, scheduler=cluster.scheduler_address,
                             figures=False)
    assert (tmp_path / "o" / "summary.json").exists()  # written, the failures marked


# a Ctrl-C (or SIGTERM) on a sweep of busy workers with points queued stops them at once, with its line and exit
# code: tests/test_sweep.py::test_a_stopped_sweep_cleans_up_after_itself
