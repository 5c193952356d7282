"""Sweeps: the same table whatever runs the points, failures reported, interrupted runs harmless."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT
from helpers import PAPER_WITH_OBJECT, edit, interruptible, require
from test_cli import ffsr

from framework.config import read_toml
from framework.errors import ConfigError
from framework.output import Output
from framework.runner import SweepFailure, run_study
from framework.sweep import set_dotted

SMALL = f"""study = "identification"
title = "a small noise sweep"

[sweep]
metrics = ["m: RMS error % (3 draws) / MC", "m: RMS error % (3 draws) / EM"]  # the table's and the figure's
[[sweep.axes]]
key = "sensors.noise_scale"
values = [0.1, 1.0]
[[sweep.axes]]
key = "sensors.seed"
values = [1, 2]

{PAPER_WITH_OBJECT}
[[trials]]
name = "joint 2"
joint = "joint2"
[[trials]]
name = "joint 5"
joint = "joint5"
[[trials]]
name = "joint 5 at 90, joint 2"
joint = "joint2"
q0_deg = [0, 0, 0, 0, 90, 0]

[sensors]
rate_hz = 200.0
[sensors.sigma]
v_B = 0.031
w_B = 0.1
a_B = 0.031

[monte_carlo]
draws = 3
"""


@pytest.fixture
def small(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def test_same_table_with_one_or_two_workers_and_on_dask(small, tmp_path):
    one = run_study(small, tmp_path / "one", quiet=True, workers=1)
    two = run_study(small, tmp_path / "two", quiet=True, workers=2, figures=False)  # the table is compared, not the plot
    table = (tmp_path / "one" / "sweep.csv").read_text()
    assert table == (tmp_path / "two" / "sweep.csv").read_text()
    assert not list((tmp_path / "two").rglob("*.png")) and (tmp_path / "two" / "sweep.md").exists()
    assert len(one["points"]) == 4 and all(p["ok"] for p in one["points"])
    assert [p["values"] for p in one["points"]] == [p["values"] for p in two["points"]]
    # the table and figure show the two metrics asked for (one panel: six panels cost a second of drawing); the
    # summary keeps all twelve of every point, the same on two workers
    assert len(one["points"][0]["metrics"]) == 12 and [p["metrics"] for p in one["points"]] == [
        p["metrics"] for p in two["points"]]
    # the noise level matters and the seed too: the points are really different runs
    metrics = [p["metrics"]["m: RMS error % (3 draws) / MC"] for p in one["points"]]
    assert metrics[0] < metrics[2]
    single = [json.loads((tmp_path / "one" / f"points/00{k}" / "summary.json").read_text())["methods"]["MC"]["estimate"]
              for k in (1, 2)]
    assert single[0] != single[1]
    # every point keeps its own outputs and the config it ran
    point = read_toml(tmp_path / "one" / "points" / "003" / "config.toml")
    assert point["sensors"]["noise_scale"] == 1.0 and point["sensors"]["seed"] == 1 and "sweep" not in point
    for name in ("sweep.png", "sweep.pdf", "sweep.md", "summary.json"):
        assert (tmp_path / "one" / name).exists()
    assert list((tmp_path / "one" / "points" / "003").glob("*.md"))  # a point's tables, not its figures (default)
    assert not list((tmp_path / "one" / "points").rglob("*.png")) and not list((tmp_path / "one" / "points").rglob("*.pdf"))

    # one worker process: Dask's futures come back through the same collect() as the local pool's, whose
    # two workers above finish out of order; here what matters is that the points run on Dask
    distributed = require("dask.distributed", "sweeps on a Dask cluster")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = run_study(small, tmp_path / "dask", quiet=True, scheduler=cluster.scheduler_address, figures=False)
    assert (tmp_path / "dask" / "sweep.csv").read_text() == table
    assert [p["metrics"] for p in dask["points"]] == [p["metrics"] for p in one["points"]]


def test_a_failing_point_is_reported_and_the_others_complete(small, tmp_path):
    text = edit(SMALL, 'key = "sensors.seed"\nvalues = [1, 2]', 'key = "identify.link"\nvalues = ["link6", "base"]')
    path = tmp_path / "fails.toml"
    text = edit(text, "[sweep]\n", "[sweep]\npoint_figures = true\n")  # the points' figures too
    path.write_text(edit(text, "values = [0.1, 1.0]", "values = [1.0]"))  # two points: one fails
    with pytest.raises(SweepFailure, match=r"1 of 2 sweep points failed .*identify\.link = base.*the base is known"):
        run_study(path, tmp_path / "out", quiet=True, workers=1)  # a point's failure comes back as from a pool's worker
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [p["ok"] for p in summary["points"]] == [True, False]
    assert "the base is known" in summary["points"][1]["error"]
    table = (tmp_path / "out" / "sweep.md").read_text()
    assert table.count("FAILED") == 1 and "m: RMS error % (3 draws) / EM" in table and "a1: " not in table
    assert (tmp_path / "out" / "sweep.png").exists() and (tmp_path / "out" / "sweep.pdf").exists()
    assert (tmp_path / "out" / "points" / "001" / "summary.json").exists()
    pngs, pdfs = (sorted(p.stem for p in (tmp_path / "out" / "points" / "001").glob(f"*.{e}")) for e in ("png", "pdf"))
    assert pngs and pngs == pdfs
    # through the command line (the real program; the failing point alone, it fails before simulating):
    # results written, exit code 1, no traceback
    path.write_text(edit(path.read_text(), 'values = ["link6", "base"]', 'values = ["base"]'))
    result = ffsr("run", str(path), "--out", str(tmp_path / "cli"), "--workers", "1")
    assert result.returncode == 1 and "Traceback" not in result.stderr and "1 of 1 sweep points failed" in result.stderr
    assert (tmp_path / "cli" / "sweep.csv").exists()


def test_bad_sweep_values_are_refused_before_anything_runs(small, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(edit(SMALL, "values = [0.1, 1.0]", 'values = [0.1, "loud"]'))
    with pytest.raises(ConfigError, match=r"sweep point 3: sensors\.noise_scale = loud.*expected a number"):
        run_study(path, tmp_path / "out", quiet=True)
    path.write_text(edit(SMALL, 'key = "sensors.noise_scale"', 'key = "sensors.volume"'))
    with pytest.raises(ConfigError, match=r"unknown key 'volume'"):
        run_study(path, tmp_path / "out", quiet=True)
    assert not (tmp_path / "out").exists()


def test_set_dotted_indexes_lists_of_tables():
    data = {"trials": [{"name": "a"}, {"name": "b"}], "x": {"y": 1}}
    set_dotted(data, "trials.1.name", "c", "here")
    set_dotted(data, "x.z", 2, "here")
    assert data == {"trials": [{"name": "a"}, {"name": "c"}], "x": {"y": 1, "z": 2}}
    with pytest.raises(ConfigError, match="not an index"):
        set_dotted(data, "trials.5.name", "c", "here")


def test_interrupted_run_leaves_previous_results_intact(small, tmp_path):
    # a sweep of one point (the interruption does not depend on the grid)
    small.write_text(edit(SMALL, 'key = "sensors.seed"\nvalues = [1, 2]', 'key = "sensors.seed"\nvalues = [1]'))
    out = tmp_path / "results" / "small"
    run_study(small, out, quiet=True, workers=1, figures=False)  # the previous result
    previous = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    slow = edit(small.read_text(), "draws = 3", "draws = 400")
    small.write_text(slow)
    proc = subprocess.Popen([sys.executable, "-m", "framework", "run", str(small), "--out", str(out), "--workers", "1"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.time() + 120
    partial = []
    while time.time() < deadline and not partial:  # wait until it is writing its temporary folder
        time.sleep(0.2)
        partial = list(out.parent.glob(".small.*.partial"))
    time.sleep(0.3)  # (into its point: its 400 draws take a second)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert partial, "the run never started writing"
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == previous
    # the next run removes the abandoned temporary folder and replaces the results
    small.write_text(edit(SMALL, 'key = "sensors.seed"\nvalues = [1, 2]', 'key = "sensors.seed"\nvalues = [1]'))
    run_study(small, out, quiet=True, workers=1, figures=False)
    assert not list(out.parent.glob(".small.*.partial"))
    assert "points" in json.loads((out / "summary.json").read_text())


def test_a_result_set_aside_by_a_killed_swap_is_restored(tmp_path):
    """A run killed between the two renames of the swap leaves the old result aside and no target:
    the next run puts it back before anything else (and a run that then fails leaves it in place)."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    aside = tmp_path / f".res.{dead.pid}.old"
    with Output(tmp_path / "earlier") as out:  # a result this program wrote (its marker lists its files)
        out.json({"previous": True})
    (tmp_path / "earlier").rename(aside)
    with pytest.raises(RuntimeError):
        with Output(tmp_path / "res"):
            raise RuntimeError("the study failed")
    assert json.loads((tmp_path / "res" / "summary.json").read_text()) == {"previous": True}
    assert not aside.exists()


@pytest.mark.parametrize("how, code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_stopped_sweep_cleans_up_after_itself(small, tmp_path, how, code):
    """SIGTERM (to the program) or Ctrl-C (SIGINT to its process group) mid-sweep on two workers, two more
    points queued: the workers stop at once (a stop that awaited the points took 41 s for four workers), no
    temporary folder is left (neither beside the target nor in the system's temporary folder), the exit code
    and its line say why, and no worker prints a stray traceback."""
    small.write_text(edit(small.read_text(), "draws = 3", "draws = 4000"))  # 8 s a point: stopped, not awaited
    out, scratch = tmp_path / "results" / "small", tmp_path / "tmp"
    out.parent.mkdir()
    scratch.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "framework", "run", str(small), "--out", str(out), "--workers",
                             "2"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            env={**os.environ, "TMPDIR": str(scratch)}, text=True, preexec_fn=interruptible)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(scratch.glob("ffsr-sweep-*/ffsr-point-*"))) < 2:
        time.sleep(0.2)  # wait until both workers run a point (a worker still starting has no handler yet)
    assert len(list(scratch.glob("ffsr-sweep-*/ffsr-point-*"))) == 2, "the points never started"
    start = time.perf_counter()
    if how == "SIGTERM":
        proc.send_signal(signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert time.perf_counter() - start < 6
    assert ("interrupted" if how == "SIGINT" else "terminated") in err.strip().splitlines()[-1], err
    assert not list(out.parent.iterdir()) and not list(scratch.iterdir())
    assert "Traceback" not in err and "Exception ignored" not in err, err

