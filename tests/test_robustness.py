"""Refusals instead of damage or tracebacks: result folders, concurrent runs, unreadable files,
summaries with non-finite numbers, long chains, the memory budget, readable units.

The command line's refusals are checked through its main in this process (``ffsr_here``: the same exit
code and lines); one starts the real program (``ffsr``)."""

import ast
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import framework as fw
from conftest import PAPER_URDF, ROOT
from helpers import ONE_TRIAL, ffsr_here, study_text
from framework import runner
from framework.config import Key, check, read_toml
from framework.errors import ConfigError, ModelError, SimulationError
from framework.output import MARKER, Output, read_json
from framework.runner import run_config
from framework.studies import load_config
from framework.urdf import load_description, parse_urdf


def ffsr(*args, cwd=ROOT, **kwargs):
    """The real program, as a user starts it."""
    return subprocess.run([sys.executable, "-m", "framework", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600, **kwargs)


def one_line_error(result, *fragments):
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()  # progress lines, then the error in one line
    errors = [line for line in lines if "error" in line.lower()]
    assert errors == [lines[-1]] and lines[-1].startswith("ffsr: error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[-1], lines[-1]


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# --- 1. user files are never replaced ---------------------------------------------------------


def user_folder(tmp_path) -> Path:
    d = tmp_path / "d"
    d.mkdir()
    (d / "summary.json").write_text("{}")
    (d / "thesis.tex").write_text("x")
    (d / "data").mkdir()
    return d


def results_to_compare(tmp_path) -> list[str]:
    """Two result folders with identification summaries, written here (no test reads the committed results/)."""
    for name, error in (("r1", 1.0), ("r2", 2.0)):
        with Output(tmp_path / name) as out:
            out.json(identification_summary(error))
    return [str(tmp_path / "r1"), str(tmp_path / "r2")]


def test_run_and_compare_refuse_a_folder_that_only_looks_like_a_result(tmp_path):
    d = user_folder(tmp_path)
    one_line_error(ffsr_here("run", str(ROOT / "studies" / "joint_drive.toml"), "--out", str(d)), str(d), "thesis.tex",
                   "refusing")
    one_line_error(ffsr_here("compare", *results_to_compare(tmp_path), "--out", str(d)), str(d), "refusing")
    assert (d / "thesis.tex").read_text() == "x" and (d / "data").is_dir() and (d / "summary.json").exists()


def test_a_result_with_files_added_is_refused_one_untouched_is_replaced(tmp_path):
    target = tmp_path / "res"
    with Output(target) as out:
        out.text("a", "a.txt")
        (out.dir / "sub").mkdir()
        out.text("b", "sub/b.txt")
    marker = json.loads((target / MARKER).read_text())
    assert marker["files"] == ["a.txt", "sub/b.txt"] and "owner" not in marker  # no host or pid in a result
    with Output(target) as out:  # nothing but what it wrote: replaced
        out.text("c", "c.txt")
    assert sorted(p.name for p in target.iterdir()) == [MARKER, "c.txt"]
    (target / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match=r"holds files ffsr did not write \(notes\.txt\)"):
        with Output(target):
            pass
    (target / "notes.txt").unlink()
    (target / "mine").mkdir()
    with pytest.raises(ConfigError, match=r"did not write \(mine\)"):
        with Output(target):
            pass
    assert (target / "c.txt").exists()


def test_an_empty_folder_may_be_used(tmp_path):
    (tmp_path / "empty").mkdir()
    with Output(tmp_path / "empty") as out:
        out.text("a", "a.txt")
    assert (tmp_path / "empty" / "a.txt").read_text() == "a"


# --- 2. temporary folders and locks are owned ---------------------------------------------------


def test_a_run_on_a_similar_name_keeps_its_temporary_folder(tmp_path):
    """A run into res.99999999 is alive: a run into res must not take 99999999 for its pid."""
    other = Output(tmp_path / "res.99999999").__enter__()
    other.text("x", "x.txt")
    with Output(tmp_path / "res") as out:
        out.text("y", "y.txt")
    assert other.dir.is_dir()
    other.__exit__(None, None, None)
    assert (tmp_path / "res.99999999" / "x.txt").read_text() == "x"
    assert (tmp_path / "res" / "y.txt").read_text() == "y"


def partial_folder(parent: Path, target: str, owner: dict | None, pid: int) -> Path:
    folder = parent / f".{target}.{pid}.abc123.partial"
    folder.mkdir()
    if owner is not None:
        (folder / MARKER).write_text(json.dumps({"owner": owner, "files": []}))
    return folder


def test_stale_temporary_folders_are_removed_live_ones_kept(tmp_path):
    from framework.output import _me, _start_time

    target = tmp_path / "res"
    me = _me(target)
    gone = dead_pid()
    live = partial_folder(tmp_path, "res", me, os.getpid())
    dead = partial_folder(tmp_path, "res", {**me, "pid": gone}, gone)
    reused = tmp_path / f".res.{os.getpid()}.zzz999.partial"  # our pid, but another process's start time
    reused.mkdir()
    (reused / MARKER).write_text(json.dumps({"owner": {**me, "start": (_start_time(os.getpid()) or 0) - 1}}))
    elsewhere = partial_folder(tmp_path, "res", {**me, "pid": gone, "host": "another-host"}, gone + 1)
    with Output(target) as out:
        out.text("a", "a.txt")
    assert live.is_dir() and elsewhere.is_dir()
    assert not dead.exists() and not reused.exists()


def test_a_result_caught_mid_swap_is_put_back(tmp_path):
    """Killed between the swap's two renames: the old result sits inside the dead run's temporary folder."""
    from framework.output import PREVIOUS, _me

    gone = dead_pid()
    folder = partial_folder(tmp_path, "res", {**_me(tmp_path / "res"), "pid": gone}, gone)
    with Output(tmp_path / "earlier") as out:  # a result this program wrote (its marker lists its files)
        out.json({"previous": True})
    (tmp_path / "earlier").rename(folder / PREVIOUS)
    with pytest.raises(RuntimeError):
        with Output(tmp_path / "res"):
            raise RuntimeError("the study failed")
    assert json.loads((tmp_path / "res" / "summary.json").read_text()) == {"previous": True}
    assert not folder.exists()


def test_a_second_run_on_the_same_target_is_refused_naming_the_first(tmp_path):
    first = Output(tmp_path / "res").__enter__()
    with pytest.raises(ConfigError, match=rf"another ffsr run \(pid {os.getpid()} on .*\) is writing this folder"):
        Output(tmp_path / "res").__enter__()
    first.__exit__(None, None, None)
    with Output(tmp_path / "res"):  # released: the next run may go
        pass
    assert not list(tmp_path.glob(".res.lock")) and not list(tmp_path.glob(".res.*.partial"))


HOLD = """
import sys
from framework.output import Output
with Output(sys.argv[1]) as out:
    out.text("held", "held.txt")
    print("ready", flush=True)
    sys.stdin.read()
"""


def holder(out: Path) -> subprocess.Popen:
    """A process writing ``out`` until its stdin closes."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    return proc


def test_a_command_on_an_out_another_run_is_writing_is_refused_in_one_line(tmp_path):
    out = tmp_path / "jd"
    first = holder(out)
    one_line_error(ffsr_here("run", str(ROOT / "studies" / "joint_drive.toml"), "--out", str(out)), str(out),
                   f"another ffsr run (pid {first.pid} on")
    first.stdin.close()
    assert first.wait(timeout=60) == 0
    assert (out / "held.txt").read_text() == "held"


def test_a_killed_run_leaves_no_lock_and_its_temporary_folder_is_cleaned(tmp_path):
    out = tmp_path / "res"
    first = holder(out)
    first.kill()
    first.wait()
    assert list(tmp_path.glob(".res.*.partial"))
    with Output(out) as o:
        o.text("b", "b.txt")
    assert not list(tmp_path.glob(".res.*.partial")) and not list(tmp_path.glob(".res.lock"))
    assert (out / "b.txt").exists()


# --- 3. clean refusals of unusable places and files ----------------------------------------------


def test_out_below_a_file_is_refused(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ConfigError, match=r"afile is a file, not a folder"):
        Output(tmp_path / "afile" / "sub").__enter__()
    one_line_error(ffsr("run", "studies/joint_drive.toml", "--out", str(tmp_path / "afile" / "sub")), "afile")


def test_unwritable_parent_is_refused_before_computing(tmp_path, monkeypatch):
    if os.geteuid() == 0:  # root writes anywhere permissions say no; /proc refuses new files even to root
        if not Path("/proc/self").exists():
            pytest.skip("needs /proc or a non-root user")
        parent = Path("/proc")
    else:
        parent = tmp_path / "ro"
        parent.mkdir()
        parent.chmod(0o555)
    try:
        with pytest.raises(ConfigError, match=rf"{parent}"):
            Output(parent / "res").__enter__()
        def computing(*args, **kwargs):
            raise AssertionError("the study ran before its output folder was checked")

        monkeypatch.setattr(runner, "_run_kind", computing)  # the call that runs a study kind
        one_line_error(ffsr_here("run", str(ROOT / "studies" / "joint_drive.toml"), "--out", str(parent / "res")),
                       str(parent))
    finally:
        if parent != Path("/proc"):
            parent.chmod(0o755)


def test_non_utf8_config_and_robot_files_are_refused_in_one_line(tmp_path):
    config = tmp_path / "latin.toml"
    config.write_bytes('title = "Größe"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin\.toml: the config is not UTF-8 text \(byte 0xf6"):
        read_toml(config)
    one_line_error(ffsr_here("run", str(config)), "latin.toml", "not UTF-8")
    robot = tmp_path / "latin.urdf"
    robot.write_bytes(PAPER_URDF.read_text().replace("<robot", "<!-- Größe -->\n<robot", 1).encode("latin-1"))
    with pytest.raises(ModelError, match=r"latin\.urdf: the robot file is not UTF-8 text"):
        load_description(robot)
    study = tmp_path / "jd.toml"
    study.write_text((ROOT / "studies" / "joint_drive.toml").read_text().replace('"robots/paper6dof.urdf"', f'"{robot}"'))
    one_line_error(ffsr_here("run", str(study), "--out", str(tmp_path / "out")), "latin.urdf", "not UTF-8")


def chain_urdf(n: int) -> str:
    inertia = 'ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"'
    parts = ['<robot name="chain">',
             f'<link name="base"><inertial><mass value="100"/><inertia {inertia}/></inertial></link>']
    for i in range(1, n + 1):
        parts.append(f'<link name="l{i}"><inertial><mass value="1"/><inertia {inertia}/></inertial></link>'
                     f'<joint name="j{i}" type="revolute"><parent link="{"base" if i == 1 else f"l{i - 1}"}"/>'
                     f'<child link="l{i}"/><origin xyz="1 0 0"/><axis xyz="0 0 1"/></joint>')
    parts.append(f'<link name="hand"/><joint name="jh" type="fixed"><parent link="l{n}"/><child link="hand"/></joint>')
    return "\n".join(parts + ["</robot>"])


def test_a_1200_link_chain_is_read_and_refused_by_the_model_with_its_limit():
    description = parse_urdf(chain_urdf(1200), "chain.urdf")
    assert len(description.bodies) == 1201 and description.frames["hand"].body == 1200
    assert description.bodies[1200].parent == 1199
    with pytest.raises(ModelError, match=r"chain\.urdf: 1200 joints; the model supports at most 100"):
        fw.Robot(description)


def test_int_keys_can_declare_a_minimum():
    schema = {"seed": Key("int", 1, minimum=0)}
    assert check({"seed": 0}, schema, "s.toml [sensors]", Path("."))["seed"] == 0
    with pytest.raises(ConfigError, match=r"s\.toml \[sensors\] key 'seed': must be at least 0, got -1"):
        check({"seed": -1}, schema, "s.toml [sensors]", Path("."))
    with pytest.raises(TypeError, match="minimum applies only"):
        Key("strs", [], minimum=0)


# --- 4. summaries: non-finite numbers and unreadable files ------------------------------------------


def identification_summary(error):
    return {"kind": "identification", "study": "t", "methods": {"MC": {"rank": 4, "error_percent": {"m": error, "a1": 1.5}}}}


def test_compare_reads_the_non_finite_numbers_the_program_writes(tmp_path):
    for name, value in (("nan", np.float64("nan")), ("inf", float("inf"))):
        with Output(tmp_path / name) as out:
            out.json(identification_summary(value))
    text = (tmp_path / "inf" / "summary.json").read_text()
    assert '"m": Infinity' in text
    back = read_json(tmp_path / "nan" / "summary.json")
    assert math.isnan(back["methods"]["MC"]["error_percent"]["m"])
    from framework.compare import compare

    table = compare([str(tmp_path / "nan"), str(tmp_path / "inf")], str(tmp_path / "cmp"))
    assert "| m: \\|error\\| % / MC | NaN | ∞ |" in table
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 0


def test_summaries_written_before_the_tokens_still_read(tmp_path):
    """Before issue 11 non-finite numbers were written as the strings "inf" / "nan" (e.g. Table 2's conditions)."""
    (tmp_path / "summary.json").write_text('{"sequences": [{"steps": [{"condition": "inf"}, {"condition": 2.5}, '
                                           '{"condition": "-inf"}, {"rank": "nan"}]}]}')
    steps = read_json(tmp_path / "summary.json")["sequences"][0]["steps"]
    assert steps[0]["condition"] == math.inf and steps[1]["condition"] == 2.5 and steps[2]["condition"] == -math.inf
    assert math.isnan(steps[3]["rank"])


def test_compare_refuses_unreadable_summaries_in_one_line(tmp_path):
    (tmp_path / "latin").mkdir()
    (tmp_path / "latin" / "summary.json").write_bytes('{"title": "Größe"}'.encode("latin-1"))
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "summary.json").write_text('{"kind": "joint_drive",')
    good = results_to_compare(tmp_path)[0]
    one_line_error(ffsr_here("compare", good, str(tmp_path / "latin")), "latin/summary.json", "not UTF-8")
    one_line_error(ffsr_here("compare", good, str(tmp_path / "broken")), "broken/summary.json", "not valid JSON")


# --- 5 and 6. silently wrong inputs, memory budget -------------------------------------------------


def test_duplicate_joint_or_link_names_are_refused():
    text = chain_urdf(3).replace('joint name="j3"', 'joint name="j2"')
    with pytest.raises(ModelError, match=r'chain\.urdf: <joint name="j2"> is defined twice'):
        parse_urdf(text, "chain.urdf")
    with pytest.raises(ModelError, match=r'<link name="l2"> is defined twice'):
        parse_urdf(chain_urdf(3).replace('link name="l3"', 'link name="l2"', 1), "chain.urdf")


def test_output_interval_longer_than_the_run_is_refused(paper_loaded):
    x0 = paper_loaded.rest_state()
    with pytest.raises(SimulationError, match=r"dt = 2 s is longer than t_end = 1 s"):
        fw.simulate(paper_loaded, x0, 1.0, dt=2.0)
    assert len(fw.simulate(paper_loaded, x0, 1.0, dt=1.0).t) == 2  # dt = t_end is fine


def test_a_simulation_over_the_memory_budget_is_refused_with_its_estimate(paper_loaded, monkeypatch):
    x0 = paper_loaded.rest_state()
    with pytest.raises(ConfigError, match=r"simulate \(paper6dof\): 1e\+11 output samples .* about [\d.]+ TiB .* "
                                          r"budget of 4 GiB \(set FFSR_MEMORY_BUDGET_GB"):
        fw.simulate(paper_loaded, x0, 1e9)
    monkeypatch.setenv("FFSR_MEMORY_BUDGET_GB", "0.0001")  # 105 KiB: 1002 samples of 848 bytes do not fit
    with pytest.raises(ConfigError, match="budget of 105 KiB"):
        fw.simulate(paper_loaded, x0, 10.0)
    monkeypatch.setenv("FFSR_MEMORY_BUDGET_GB", "lots")
    with pytest.raises(ConfigError, match="FFSR_MEMORY_BUDGET_GB='lots': expected a positive number of GiB"):
        fw.simulate(paper_loaded, x0, 1.0)


def test_check_memory_api(monkeypatch):
    from framework.budget import DEFAULT_GIB, check_memory, memory_budget

    monkeypatch.delenv("FFSR_MEMORY_BUDGET_GB", raising=False)
    assert memory_budget() == DEFAULT_GIB * 2**30 == 4 * 2**30
    check_memory(2**30, "one GiB", "here")
    with pytest.raises(ConfigError, match=r"s\.toml \[monte_carlo\] key 'draws': 1e\+06 draws x 10 parameters would "
                                          r"need about 5 GiB"):
        check_memory(5 * 2**30, "1e+06 draws x 10 parameters", "s.toml [monte_carlo] key 'draws'")
    monkeypatch.setenv("FFSR_MEMORY_BUDGET_GB", "8")
    check_memory(5 * 2**30, "x", "here")


# --- 7. readable units ------------------------------------------------------------------------------

OURS = sorted(str(p.relative_to(ROOT)) for folder in ("framework", "controllers") for p in (ROOT / folder).rglob("*.py"))


@pytest.mark.parametrize("name", OURS)
def test_no_function_longer_than_60_lines(name):
    tree = ast.parse((ROOT / name).read_text())
    long = [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60]
    assert not long, long


def test_compare_imports_at_module_level():
    tree = ast.parse((ROOT / "framework" / "compare.py").read_text())
    deferred = [node.lineno for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)
                for node in ast.walk(f) if isinstance(node, (ast.Import, ast.ImportFrom))]
    assert not deferred, deferred


def test_trajectory_parts_are_plain_properties():
    import inspect

    from framework.simulate import Trajectory

    assert "__getattr__" not in vars(Trajectory)
    for name in ("r_B", "quat_B", "q", "v_B", "w_B", "qd"):
        assert isinstance(inspect.getattr_static(Trajectory, name), property), name


@pytest.mark.parametrize("name", OURS)
def test_comments_cite_only_files_of_the_repository(name):
    import re

    text = (ROOT / name).read_text()
    cited = set(re.findall(r"\b((?:[\w-]+/)*[A-Z][\w-]*\.md)\b", text))
    missing = [c for c in cited if not (ROOT / c).exists()]
    assert not missing, missing


def test_a_folder_without_the_marker_is_never_replaced_even_with_only_a_summary(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "summary.json").write_text("{}")  # a user's own file of that name
    with pytest.raises(ConfigError, match="not a result folder of ffsr"):
        with Output(tmp_path / "d"):
            pass
    assert (tmp_path / "d" / "summary.json").read_text() == "{}"


IDENTIFY = ONE_TRIAL


@pytest.mark.parametrize("extra, message", [
    ("[sensors]\nrate_hz = 1e7\n", r"\[sensors\] key 'rate_hz': 1e\+07 record samples .* GiB of memory, over the budget"),
    ("[monte_carlo]\ndraws = 100000000000\n", r"\[monte_carlo\] key 'draws': 1e\+11 noise draws .* over the budget"),
    ("[sensors]\nseed = -3\n", r"\[sensors\] key 'seed': must be at least 0"),
    ("[monte_carlo]\nfirst_seed = -1\n", r"\[monte_carlo\] key 'first_seed': must be at least 0"),
])
def test_identification_refuses_before_simulating(tmp_path, extra, message):
    config = tmp_path / "id.toml"
    config.write_text(IDENTIFY + extra)
    result = ffsr_here("run", str(config), "--out", str(tmp_path / "out"), "-q")
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert re.search(message, result.stderr), result.stderr
    assert not (tmp_path / "out").exists()


def test_a_rank_deficient_estimate_is_marked_and_refused_downstream_unless_completed(tmp_path):
    ident = tmp_path / "one.toml"
    ident.write_text(IDENTIFY + "[sensors.sigma]\nv_B = 0.031\n")
    run_config(load_config(ident), tmp_path / "one", quiet=True, figures=False)  # its tables and summary
    table = (tmp_path / "one" / "comparison.csv").read_text()
    # against the v_B noise: MC leaves a1, a2, I11, I12, I22 undetermined, EM I11, I12, I22 (as without noise)
    assert "ours determined" in table and table.count("NO (minimum-norm value)") == 8
    fig5 = study_text("fig5").replace('source = "../results/table3/summary.json"', f'source = "{tmp_path}/one/summary.json"')
    fig5 = fig5.replace('method = "MC"', 'method = "EM"').replace("t_end = 6.0", "t_end = 0.5")
    assert f"{tmp_path}/one/summary.json" in fig5 and "t_end = 0.5" in fig5
    (tmp_path / "fig5.toml").write_text(fig5)
    refused = ffsr_here("run", str(tmp_path / "fig5.toml"), "--out", str(tmp_path / "f5"), "-q")
    assert refused.returncode == 2 and "leave I11, I12, I22 undetermined" in refused.stderr, refused.stderr
    (tmp_path / "fig5.toml").write_text(fig5.replace('physical = "project"', 'physical = "project"\nundetermined = "nominal"'))
    summary = run_config(load_config(tmp_path / "fig5.toml"), tmp_path / "f5", quiet=True, figures=False)
    assert summary["identified"]["filled_from_nominal"] == ["I11", "I12", "I22"]
    nominal_link = fw.load_robot(PAPER_URDF).inertial("link6")
    assert summary["identified"]["inertia"][1][1] == pytest.approx(nominal_link.inertia[1, 1])  # I22 from the file
