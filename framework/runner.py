"""Running configs: ``ffsr run`` (a study or a sweep), ``ffsr paper`` and ``ffsr all``.

A study runs into a temporary folder beside its target, which replaces the
target only when the run has finished (:class:`~framework.output.Output`).
Its ``summary.json`` is the study's own results plus what every run records:
the config it ran (defaults filled in), the provenance (package versions, git
revision) and the run time, with absolute paths inside the project made
relative (summaries are committed).

One executor, :func:`execute`, runs independent tasks on local processes or on
a Dask cluster: the points of a sweep. The studies of ``ffsr paper`` / ``ffsr all``
run on one pool of local processes as a graph (:func:`run_many`): each as soon as
the studies it needs are done, the longest remaining chain first.
"""

from __future__ import annotations

import copy
import gc
import glob
import json
import os
import platform
import re
import resource
import shutil
import signal
import subprocess
import tempfile
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from multiprocessing import get_context
from pathlib import Path

from . import report
from .config import RESULTS_FROM, RESULTS_TO, dump_toml, check, read_toml
from .errors import ConfigError, FrameworkError, Terminated, terminate
from .output import MARKER, Output
from .process import configure as configure_process
from .progress import Progress, prefixed, quieted, say
from .report import sweep as sweep_report
from .report.paper import PAPER_STUDIES, write_report
from .studies import KINDS, costs, kind_module, load_config, schema_of
from .sweep import SCHEMA as SWEEP_SCHEMA
from .sweep import check_points, count_points, point_label


class RunsNotOk(FrameworkError):
    """A study wrote everything, but some of its closed-loop runs diverged or failed (exit code 1)."""

    def __init__(self, message: str, summary: dict):
        super().__init__(message)
        self.summary = summary


class SweepFailure(FrameworkError):
    """Some points of a sweep failed; their results are written and marked, the summary is attached."""

    def __init__(self, message: str, summary: dict):
        super().__init__(message)
        self.summary = summary


# --- where things are, and what every summary records -----------------------------------


def project_root() -> Path:
    return Path(__file__).resolve().parents[1]


def default_studies_dir() -> Path:
    here = Path.cwd() / "studies"
    return here if here.is_dir() else project_root() / "studies"


def default_results_dir() -> Path:
    return default_studies_dir().parent / "results"


def default_out(path: str | Path, name: str | None = None) -> Path:
    """Where ``ffsr run`` writes a config's results without ``--out``: a config in a folder named ``studies``
    (or below one) writes ``results/<name>/`` beside that folder; a result's own ``config.toml`` (its folder
    holds the marker) writes that result again; any other config ``results/<name>/`` beside itself. Never the
    installed tree for a config outside it. ``name``: the config's ``name`` (default: the file's stem)."""
    path = Path(path).resolve()
    name = name or path.stem
    if (path.parent / MARKER).is_file():
        return path.parent
    for folder in path.parents:
        if folder.name == "studies":
            return folder.parent / "results" / name
    return path.parent / "results" / name


def study_name(path: str | Path, data: dict) -> str:
    """A config's name: its ``name`` key, else the file's stem."""
    name = data.get("name")
    return name if isinstance(name, str) and name else Path(path).stem


def portable(value, root: Path | None = None):
    """``value`` with absolute paths inside the project made relative to its root (summaries are committed)."""
    prefix = str(root or project_root()) + "/"
    if isinstance(value, dict):
        return {k: portable(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [portable(v, root) for v in value]
    if isinstance(value, str) and value.startswith(prefix):
        return value[len(prefix):]
    return value


def provenance() -> dict:
    """Package versions and git revision, recorded in every summary."""
    versions = {}
    for name in ("ffsr", "numpy", "scipy", "casadi", "matplotlib", "control"):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    versions["python"] = platform.python_version()
    try:
        root = project_root()
        revision = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                  timeout=5).stdout.strip() or None
        # results/ is what a run writes: its changes are the run's own, not the code's
        dirty = bool(subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no",
                                     "--", ".", ":(exclude)results"],
                                    capture_output=True, text=True, timeout=5).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        revision, dirty = None, None
    return {"versions": versions, "git_revision": revision, "git_dirty": dirty}


def cpu_seconds() -> float:
    """The CPU time (user and system) of this process and of the processes it started and has waited for (its
    workers once stopped, the C compiler's runs): a study's CPU time is its difference over the run."""
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                  resource.getrusage(resource.RUSAGE_CHILDREN)))


def _summary(stem: str, kind: str, title: str, body: dict, config: dict, start: tuple[float, float]) -> dict:
    """A run's ``summary.json``: the study's ``body`` between what every run records (``start``: the wall clock
    and :func:`cpu_seconds` at its start)."""
    return portable({"study": stem, "kind": kind, "title": title, **body, "config": config,
                     "provenance": provenance(), "run_time_s": time.perf_counter() - start[0],
                     "cpu_time_s": cpu_seconds() - start[1]})


SAVED = "# ffsr: the config of this result"  # the first line of a result's config.toml
WRITTEN = "# --- as written:"  # the line before the config's own text (commented) in a result's config.toml


def _is_path(value: str, folder: Path) -> bool:
    """Whether a config string names a file or folder (or a glob pattern of files) relative to ``folder``."""
    if not value or "\n" in value or len(value) > 4096 or os.path.isabs(value) or ":" in value:
        return False
    if "/" not in value and "." not in value:
        return False
    here = os.path.join(folder, value)
    return os.path.exists(here) or bool(glob.glob(here))


def _relocated(value, folder: Path, dest: Path):
    """``value`` (a config's data) with every relative path from ``folder`` rewritten relative to ``dest`` (made
    absolute when the two are not in one project)."""
    if isinstance(value, dict):
        return {k: _relocated(v, folder, dest) for k, v in value.items()}
    if isinstance(value, list):
        return [_relocated(v, folder, dest) for v in value]
    if isinstance(value, str) and _is_path(value, folder):
        full = os.path.normpath(os.path.join(folder.resolve(), value))
        root = str(project_root())
        inside = (full + "/").startswith(root + "/") and (str(dest) + "/").startswith(root + "/")
        return os.path.relpath(full, dest) if inside else full
    return value


def saved_config(path: Path, data: dict, dest: Path, note: str = "") -> str:
    """The ``config.toml`` of a result in ``dest``: the config's ``data`` (as read, before defaults) with its
    ``name``, without ``needs`` (done), its relative paths rewritten for ``dest``, so that ``ffsr run
    <dest>/config.toml`` runs it as it stands; then the config file's own text, commented out."""
    text, shown = read_toml_text(path), portable(str(Path(path).resolve()))
    if text.startswith(SAVED) and WRITTEN in text:  # a result's config run again: keep the original's text
        written = text[text.index(WRITTEN):]
    else:
        written = f"{WRITTEN} {shown}\n" + "".join(f"# {line}\n" if line else "#\n" for line in text.splitlines())
    body = {"name": study_name(path, data), **{k: v for k, v in data.items() if k not in ("name", "needs")}}
    head = (f"{SAVED} ({note or shown}): its paths are relative to this folder, so that\n"
            "# `ffsr run config.toml` runs it again as it stands; the config's own text follows, commented out.\n")
    return head + dump_toml(_relocated(body, Path(path).parent, Path(dest).resolve())) + "\n" + written


def read_toml_text(path: Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return ""


# --- one study -----------------------------------------------------------------------------


def _run_kind(module, config: dict, out: Output, workers: int = 1, scheduler: str | None = None):
    """Run the study kind ``module`` on ``config`` into the open ``out``: the study computes its typed
    result, the report layer writes its figures and tables; returns the summary body and what did not end ok
    (:meth:`StudyResult.runs_not_ok`). A kind declaring ``PARALLEL`` gets the executor (``workers`` local
    processes or Dask) for its own tasks."""
    if getattr(module, "PARALLEL", False) and (workers > 1 or scheduler):
        def executor(task, calls, progress=None, weights=None):
            return execute(quiet_task, [(task, *args) for args in calls], workers, scheduler, progress, weights)

        result = module.run(config, executor=executor)
    else:
        result = module.run(config)
    report.write(config["study"], result, out)
    return result.summary(), result.runs_not_ok()


def run_config(config: dict, out_dir: str | Path, quiet: bool = False, config_text: str | None = None,
               figures: bool = True, workers: int = 1, scheduler: str | None = None) -> dict:
    """Run a checked config, writing ``out_dir`` atomically; returns the summary.

    ``config_text`` is the TOML written as ``config.toml`` (default: :func:`saved_config`, which runs from there);
    ``figures`` off: no figure is written (a sweep's points, unless asked).
    """
    module = kind_module(config["study"])
    source = Path(config["_source"])
    name = study_name(source, config)
    if config["study"] not in report.WRITERS:  # (a registry test keeps them complete: this is a last guard)
        raise ConfigError(f"{source} key 'study': study kind {config['study']!r} has no report writer")
    costs.check(config)  # the time budget, before anything runs
    start = time.perf_counter(), cpu_seconds()
    with quieted(quiet), prefixed(name):
        say(f"[{name}] {config['study']}: {config['title'] or module.DESCRIPTION}")
        with Output(out_dir, figures) as out:
            if config_text is None:
                config_text = saved_config(source, read_toml(source), out.target)
            try:
                body, not_ok = _run_kind(module, config, out, workers, scheduler)
            except FrameworkError as exc:
                raise _naming(exc, source) from None
            ran = {k: v for k, v in config.items() if not k.startswith("_")}
            summary = _summary(name, config["study"], config["title"], body, ran, start)
            out.json(summary)
            out.text(config_text, "config.toml")
        say(f"[{name}] wrote {out_dir} in {summary['run_time_s']:.1f} s ({summary['cpu_time_s']:.1f} s of CPU)")
    if not_ok:
        raise RunsNotOk(f"{source}: {len(not_ok)} run(s) did not end ok (results written to {out_dir}, marked): "
                        + "; ".join(not_ok[:3]), summary)
    return summary


def run_study(path: str | Path, out_dir: str | Path | None = None, quiet: bool = False, workers: int = 1,
              scheduler: str | None = None, figures: bool = True) -> dict:
    """Load, check and run the study at ``path``; results go to :func:`default_out` by default.

    A config with a ``[sweep]`` runs every point (on ``workers`` local processes,
    or on the Dask scheduler at ``scheduler``) and tabulates them; if a point
    fails, everything is still written and a :class:`SweepFailure` is raised at the end.
    ``figures`` off: no figure is written (neither the sweep's nor its points').
    """
    path = Path(path)
    data = read_toml(path)
    out_dir = Path(out_dir) if out_dir is not None else default_out(path, study_name(path, data))
    _check_needs(path, data)
    if "sweep" not in data:
        return run_config(load_config(path), out_dir, quiet, figures=figures, workers=workers, scheduler=scheduler)
    return _run_sweep(path, data, out_dir, workers, scheduler, quiet, figures)


def _naming(exc: FrameworkError, source: Path) -> FrameworkError:
    """``exc`` (its class, exit code and fields kept) with a message that names the config it came from."""
    if str(source) in str(exc) or not exc.args:
        return exc
    named = copy.copy(exc)
    named.args = (f"{source}: {exc}", *exc.args[1:])
    return named


def _check_needs(path: Path, data: dict) -> None:
    """``ffsr run``: every study a config ``needs`` is a config beside it (``ffsr all`` runs them first)."""
    needs = data.get("needs", [])
    if not (isinstance(needs, list) and all(isinstance(n, str) for n in needs)):
        return  # the schema's check names the wrong type
    missing = [n for n in needs if not (path.parent / f"{n}.toml").is_file()]
    if missing:
        raise ConfigError(f"{path} key 'needs': no study config {', '.join(f'{n}.toml' for n in missing)} in "
                          f"{path.parent} (needs names the studies whose results this one reads)")


# --- sweeps --------------------------------------------------------------------------------


def _run_sweep(path: Path, data: dict, out_dir: Path, workers: int, scheduler: str | None, quiet: bool,
               figures: bool = True) -> dict:
    """Check every point of the sweep config ``data``, run them all, write the points and their table."""
    raw = copy.deepcopy(data)  # what the config says, before the sweep is taken out
    start = time.perf_counter(), cpu_seconds()
    name = study_name(path, data)
    sweep = check(data.pop("sweep"), SWEEP_SCHEMA, f"{path} [sweep]", path.parent)
    base = {**check(copy.deepcopy(data), schema_of(path, data), str(path), path.parent), "_source": str(path)}
    costs.check(base, count_points(sweep, str(path)))  # before the points are made: a grid may be huge
    pairs = check_points(data, schema_of(path, data), path, sweep)
    module = kind_module(data["study"])
    with quieted(quiet), prefixed(name), Output(out_dir, figures) as out:
        for k, (values, config) in enumerate(pairs):
            config["_text"] = saved_config(path, config.pop("_raw"), out.target / "points" / f"{k + 1:03d}",
                                           f"sweep point {k + 1} of {path}: {point_label(values)}")
        text = saved_config(path, raw, out.target)
        say(f"[{name}] sweep of {len(pairs)} points over {', '.join(a['key'] for a in sweep['axes'])} "
            f"({'Dask at ' + scheduler if scheduler else f'{workers} local worker(s)'})")
        progress = Progress(len(pairs), f"[{name}] sweep points")
        # removed even if the points are killed (a point's folder half removed by its own worker: removed here)
        with tempfile.TemporaryDirectory(prefix="ffsr-sweep-", ignore_cleanup_errors=True) as scratch:
            where = None if scheduler else scratch  # Dask workers may run on other machines
            calls = [(config, where, figures and sweep["point_figures"]) for _, config in pairs]
            results = execute(run_point, calls, workers, scheduler, progress)
        body = sweep_report.write(path, sweep, [values for values, _ in pairs], results,
                                  getattr(module, "metrics", None), out)
        summary = _summary(name, data["study"], data.get("title", ""), body, raw, start)
        out.json(summary)
        out.text(text, "config.toml")
        say(f"[{name}] wrote {out_dir} in {summary['run_time_s']:.1f} s ({summary['cpu_time_s']:.1f} s of CPU)")
    if body["failed_points"]:
        bad = [p for p in body["points"] if not p["ok"]]
        lines = "; ".join(f"point {p['index']} ({point_label(p['values'])}): {p['error']}" for p in bad[:3])
        raise SweepFailure(f"{path}: {len(bad)} of {len(body['points'])} sweep points failed (results written to "
                           f"{out_dir}, failures marked): {lines}", summary)
    return summary


def run_point(config: dict, scratch: str | None = None, figures: bool = False) -> dict:
    """Run one point in a private folder (inside ``scratch``, which the sweep removes however it ends;
    default the system's temporary folder), with its figures if asked; return its summary and files, or the
    error (never raises)."""
    previous = os.environ.get("FFSR_QUIET")
    os.environ["FFSR_QUIET"] = "1"  # a point's own progress lines would interleave with the sweep's
    folder = Path(tempfile.mkdtemp(prefix="ffsr-point-", dir=scratch))
    try:
        summary = run_config(config, folder / "out", quiet=True, config_text=config.get("_text"), figures=figures)
        files = {p.name: p.read_bytes() for p in (folder / "out").iterdir() if p.is_file()}
        return {"ok": True, "summary": summary, "files": files}
    except FrameworkError as exc:
        return {"ok": False, "error": str(exc)}
    except Exception as exc:  # a bug or a crash inside the study: keep the traceback for the report
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        if previous is None:
            os.environ.pop("FFSR_QUIET", None)
        else:
            os.environ["FFSR_QUIET"] = previous


# --- the executor --------------------------------------------------------------------------


def quiet_task(task, *args):
    """``task(*args)`` with its progress and status lines off (a task of a study's own executor)."""
    with quieted():
        return task(*args)


def execute(task, calls: list[tuple], workers: int = 1, scheduler: str | None = None,
            progress: Progress | None = None, weights: list[int] | None = None) -> list:
    """``task(*args)`` for every ``args`` of ``calls``; the results in the order of ``calls``.

    On the Dask distributed scheduler at ``scheduler``; else on up to ``workers``
    local processes (spawned: nothing of this process is shared); else here, one
    after another. ``task`` must be a module-level function (it is pickled). A
    worker that dies gives ``{"ok": False, "error": "worker failed: ..."}`` for its call. ``progress`` steps
    by ``weights[k]`` (default 1) when call ``k`` is done.
    """
    results: list = [None] * len(calls)

    def collect(futures: dict, completed) -> None:
        for future in completed(futures):
            k = futures[future]
            if future.cancelled():  # (Dask's: no worker was left to run it)
                results[k] = {"ok": False, "error": f"worker failed: cancelled, the Dask cluster had no worker for "
                                                   f"{NO_WORKERS_S:g} s"}
            else:
                try:
                    results[k] = future.result()
                except Exception as exc:  # the worker process died (killed, crashed)
                    results[k] = {"ok": False, "error": f"worker failed: {type(exc).__name__}: {exc}"}
            if progress is not None:
                progress.step(weights[k] if weights else 1)

    if scheduler:
        client = _dask(scheduler)
        with client:
            futures = {client.submit(task, *args, pure=False): k for k, args in enumerate(calls)}
            collect(futures, lambda fs: _dask_completed(client, fs))
    elif workers > 1 and len(calls) > 1:
        _local(task, calls, min(workers, len(calls)), collect)
    else:
        for k, args in enumerate(calls):
            results[k] = task(*args)
            if progress is not None:
                progress.step(weights[k] if weights else 1)
    return results


def _ignore_interrupts() -> None:
    """A worker's start: the process settings (:mod:`framework.process`); Ctrl-C is the parent's to handle (it
    stops the workers), not each worker's; the parent's SIGTERM unwinds the worker as in the parent (its
    temporary folders removed)."""
    configure_process()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, terminate)


def in_worker(task, *args):
    """``task(*args)`` in a pool's worker: a SIGTERM (:class:`~framework.errors.Terminated`) unwinds the task and
    then ends the process (the pool's loop would otherwise catch it and run its next queued call)."""
    try:
        return task(*args)
    except Terminated:
        os._exit(143)


STOP_GRACE_S = 3.0  # how long stopped workers get to unwind (remove their folders) before they are killed


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop a pool's workers at once: SIGTERM (they unwind), then SIGKILL whatever is left after
    :data:`STOP_GRACE_S`; queued calls are cancelled."""
    processes = list(getattr(pool, "_processes", {}).values())
    for process in processes:  # running tasks cannot be cancelled
        process.terminate()
    deadline = time.monotonic() + STOP_GRACE_S
    for process in processes:  # gone before the sweep removes the folder they write into
        process.join(timeout=max(0.0, deadline - time.monotonic()))
    for process in processes:
        if process.is_alive():
            process.kill()
            process.join(timeout=5)
    pool.shutdown(wait=False, cancel_futures=True)


def _local(task, calls: list[tuple], workers: int, collect) -> None:
    """The calls on ``workers`` spawned processes; interrupted (Ctrl-C, SIGTERM), the workers are stopped
    at once rather than awaited (:func:`_stop`), and the interruption goes on up so that every temporary
    folder is removed."""
    pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_ignore_interrupts)
    try:
        collect({pool.submit(in_worker, task, *args): k for k, args in enumerate(calls)}, as_completed)
    except BaseException:
        _stop(pool)
        raise
    pool.shutdown()


SCHEDULER = re.compile(r"(?:tcp|tls|ws|wss|ucx)://[A-Za-z0-9._\-\[\]:]+:\d{1,5}/?|inproc://\S+|"
                       r"[A-Za-z0-9._\-\[\]:]+:\d{1,5}")
NO_WORKERS_S = 60.0  # a Dask cluster with no workers this long while points wait: they fail (not wait forever)


def check_scheduler(address: str) -> str:
    """A Dask scheduler address: ``tcp://host:port`` (or another Dask protocol, or ``host:port``)."""
    if not (isinstance(address, str) and SCHEDULER.fullmatch(address.strip())):
        raise ConfigError(f"--scheduler {address!r}: not the address of a Dask scheduler (expected tcp://host:port, "
                          "or host:port; http:// is the dashboard's)")
    return address.strip()


def _dask(scheduler: str):
    """A client of the Dask scheduler at ``scheduler``."""
    scheduler = check_scheduler(scheduler)
    try:
        from dask.distributed import Client  # optional: the 'dask' extra
    except ImportError:
        raise ConfigError("--scheduler needs Dask distributed: pip install 'dask[distributed]' (or the 'dask' extra)") from None
    try:
        return Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        failure = f"cannot reach the Dask scheduler at {scheduler}: {exc}"
    except Exception as exc:  # something answered, but not a Dask scheduler (a web server, garbage)
        failure = f"the address {scheduler} did not answer as a Dask scheduler ({type(exc).__name__}: {exc})"
    # the half-made Client is closed now by its __del__, not whenever the garbage collector meets it: inside a later
    # Dask start (a LocalCluster's) its close waited for that start's event loop, and the process hung
    gc.collect()
    raise ConfigError(failure)


def _dask_completed(client, futures):
    """Dask's futures as they complete; when the cluster has had no worker for :data:`NO_WORKERS_S` while
    some wait (the workers were killed), the waiting ones are cancelled and given as failed (their result
    raises), instead of waiting forever."""
    from dask.distributed import wait  # optional: the 'dask' extra

    pending, idle_since = set(futures), None
    while pending:
        try:
            done, pending = wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
        except TimeoutError:  # (Dask's wait raises when nothing completed in time)
            done = set()
        yield from done
        if not pending or done:
            idle_since = None
            continue
        if client.scheduler_info().get("workers"):
            idle_since = None
        elif idle_since is None:
            idle_since = time.monotonic()
        elif time.monotonic() - idle_since > NO_WORKERS_S:
            client.cancel(list(pending))
            yield from pending
            return


# --- many studies: ffsr paper, ffsr all ---------------------------------------------------


def study_needs(paths: list[Path]) -> dict[str, set[str]]:
    """Per study, the studies it needs (its ``needs`` key), each of them among ``paths``."""
    stems, needs = {p.stem for p in paths}, {}
    for p in paths:
        wanted = read_toml(p).get("needs", [])
        missing = [n for n in wanted if n not in stems]
        if missing:
            raise ConfigError(f"{p} key 'needs': {missing} are not among the studies being run ({sorted(stems)})")
        needs[p.stem] = set(wanted)
    return needs


def study_levels(paths: list[Path], needs: dict[str, set[str]] | None = None) -> list[list[Path]]:
    """Group studies into levels: each level needs only studies of earlier levels (``needs``: of
    :func:`study_needs`, read here if not given)."""
    by_stem = {p.stem: p for p in paths}
    needs = study_needs(paths) if needs is None else needs
    levels, done = [], set()
    while len(done) < len(paths):
        level = [by_stem[s] for s in by_stem if s not in done and needs[s] <= done]
        if not level:
            raise ConfigError(f"studies {sorted(set(by_stem) - done)} need each other (a cycle in 'needs')")
        levels.append(level)
        done |= {p.stem for p in level}
    return levels


def _run_one(path: str, out_dir: str, workers: int) -> dict:
    """One study of ``ffsr paper`` / ``ffsr all``: its summary, or its error."""
    try:
        return {"ok": True, "summary": run_study(path, out_dir, quiet=False, workers=workers)}
    except RunsNotOk as exc:  # written, with runs that did not end ok: reported, and a failure of the command
        return {"ok": False, "error": str(exc), "summary": exc.summary}
    except FrameworkError as exc:
        return {"ok": False, "error": str(exc)}


def _previous_seconds(folder: Path) -> float | None:
    """How long the study writing ``folder`` took last time (its summary's run time), or None."""
    try:
        return float(json.loads((folder / "summary.json").read_text())["run_time_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def critical_paths(needs: dict[str, set[str]], seconds: dict[str, float]) -> dict[str, float]:
    """Per study (``needs``: of :func:`study_needs`), its expected seconds plus the longest chain of studies
    that need it, transitively: the priority of a list scheduler (the longest remaining chain first)."""
    out: dict[str, float] = {}

    def chain(stem: str) -> float:
        if stem not in out:
            after = [chain(s) for s, wanted in needs.items() if stem in wanted]
            out[stem] = seconds.get(stem, 0.0) + max(after, default=0.0)
        return out[stem]

    for stem in needs:
        chain(stem)
    return out


def run_many(paths: list[Path], results: Path, workers: int) -> dict[str, dict]:
    """Run every study into ``results/<stem>/``, each once the studies it needs have finished.

    Returns ``{stem: {"ok": True, "summary": ...} or {"ok": False, "error": ...}}``. On one worker the
    studies run here, level by level (a study gets the worker for its sweep's points). On several, ``workers``
    spawned processes take the studies as they become ready, the longest remaining chain first (by the run
    times of the summaries already in ``results``, or else in the project's ``results/``; unknown ones as
    instant),
    so that the long studies start at once and the short ones fill the gaps; each study then runs its sweep's
    points itself.
    """
    with _reading_results(results):
        return _run_many(paths, results, workers)


@contextmanager
def _reading_results(results: Path):
    """While studies run into ``results``: what a config names inside the project's ``results/`` is read from
    ``results`` (:func:`framework.config.in_results`; the spawned workers inherit the environment)."""
    if Path(results).resolve() == default_results_dir().resolve():
        yield
        return
    saved = {k: os.environ.get(k) for k in (RESULTS_FROM, RESULTS_TO)}
    os.environ[RESULTS_FROM], os.environ[RESULTS_TO] = str(default_results_dir()), str(results)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_many(paths: list[Path], results: Path, workers: int) -> dict[str, dict]:
    needs = study_needs(paths)
    levels = study_levels(paths, needs)  # refuses cycles
    if workers <= 1 or len(paths) == 1:
        outcome = {}
        for level in levels:
            for p in level:
                outcome[p.stem] = _run_one(str(p), str(results / p.stem), workers)
        return outcome
    by_stem = {p.stem: p for p in paths}
    seconds = {}
    for stem in by_stem:  # this results folder's last run, else the project's (a fresh clone's committed results)
        known = [t for t in (_previous_seconds(results / stem), _previous_seconds(default_results_dir() / stem))
                 if t is not None]
        seconds[stem] = known[0] if known else 0.0
    priority = critical_paths(needs, seconds)
    outcome: dict[str, dict] = {}
    pool = ProcessPoolExecutor(min(workers, len(paths)), mp_context=get_context("spawn"),
                               initializer=_ignore_interrupts)
    try:
        running: dict = {}
        while len(outcome) < len(paths):
            ready = sorted((s for s in by_stem if s not in outcome and s not in running.values()
                            and needs[s] <= set(outcome)), key=lambda s: (-priority[s], s))
            for stem in ready[: workers - len(running)]:
                running[pool.submit(in_worker, _run_one, str(by_stem[stem]), str(results / stem), 1)] = stem
            done = next(as_completed(running))
            stem = running.pop(done)
            try:
                outcome[stem] = done.result()
            except Exception as exc:  # the worker process died (killed, crashed)
                outcome[stem] = {"ok": False, "error": f"worker failed: {type(exc).__name__}: {exc}"}
    except BaseException:  # Ctrl-C, SIGTERM: the studies running are stopped, not awaited
        _stop(pool)
        raise
    pool.shutdown()
    return outcome


def paper(studies: Path, results: Path, workers: int, everything: bool = False) -> Path:
    """Run the paper's studies (or every study) and write ``results/README.md``."""
    start, cpu = time.perf_counter(), cpu_seconds()
    prov = {**provenance(), "command": f"ffsr {'all' if everything else 'paper'}"}  # before the studies write
    if everything:
        paths = sorted(studies.glob("*.toml"))
    else:
        paths = [studies / f"{s}.toml" for s in PAPER_STUDIES]
        missing = [str(p) for p in paths if not p.exists()]
        if missing:
            raise ConfigError(f"the paper's study configs are missing: {missing}")
    outcome = run_many(paths, results, workers)
    failed = {s: r["error"] for s, r in outcome.items() if not r["ok"]}
    elapsed = time.perf_counter() - start
    summaries = {s: r["summary"] for s, r in outcome.items() if "summary" in r}
    for path in sorted(studies.glob("*.toml")):  # studies not run now: their last results, if any
        earlier = results / path.stem / "summary.json"
        if path.stem not in summaries and path.stem not in failed and earlier.is_file():
            summaries[path.stem] = json.loads(earlier.read_text())
    reference = read_toml(studies / "reference" / "paper.toml")
    written = write_report(results, summaries, elapsed, failed, reference, prov)
    say(f"ffsr {'all' if everything else 'paper'}: {len(outcome)} studies run in {elapsed:.1f} s "
        f"({cpu_seconds() - cpu:.0f} s of CPU); report: {written}")
    if failed:
        raise FrameworkError("studies failed: " + "; ".join(f"{s}: {e}" for s, e in failed.items()))
    return written


def list_studies(folder: str | Path | None = None) -> list[tuple[str, str, str]]:
    """``(file, kind, title)`` of every study config in ``folder`` (default ``studies/``)."""
    folder = Path(folder) if folder else default_studies_dir()
    if not folder.is_dir():
        raise ConfigError(f"{folder}: not a folder of study configs")
    rows = []
    for path in sorted(folder.glob("*.toml")):
        try:
            data = read_toml(path)
        except ConfigError as exc:
            rows.append((path.name, "?", f"(unreadable: {exc})"))
            continue
        kind = data.get("study", "?")
        known = isinstance(kind, str) and kind in KINDS
        title = data.get("title") if isinstance(data.get("title"), str) and data.get("title") else (
            kind_module(kind).DESCRIPTION if known else f"(unknown study kind {kind!r})")
        rows.append((path.name, str(kind), title))
    return rows
