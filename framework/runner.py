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
import json
import os
import platform
import shutil
import signal
import subprocess
import tempfile
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from importlib.metadata import PackageNotFoundError, version
from multiprocessing import get_context
from pathlib import Path

from . import report
from .config import check, read_toml
from .errors import ConfigError, FrameworkError, terminate
from .output import Output
from .process import configure as configure_process
from .progress import Progress, say
from .report import sweep as sweep_report
from .report.paper import PAPER_STUDIES, write_report
from .studies import KINDS, kind_module, load_config, schema_of
from .sweep import SCHEMA as SWEEP_SCHEMA
from .sweep import check_points, point_label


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


def _summary(stem: str, kind: str, title: str, body: dict, config: dict, start: float) -> dict:
    """A run's ``summary.json``: the study's ``body`` between what every run records."""
    return portable({"study": stem, "kind": kind, "title": title, **body, "config": config,
                     "provenance": provenance(), "run_time_s": time.perf_counter() - start})


# --- one study -----------------------------------------------------------------------------


def _run_kind(module, config: dict, out: Output, workers: int = 1, scheduler: str | None = None):
    """Run the study kind ``module`` on ``config`` into the open ``out``: the study computes its typed
    result, the report layer writes its figures and tables; returns the summary body and what did not end ok
    (:meth:`StudyResult.runs_not_ok`). A kind declaring ``PARALLEL`` gets the executor (``workers`` local
    processes or Dask) for its own tasks."""
    if getattr(module, "PARALLEL", False) and (workers > 1 or scheduler):
        result = module.run(config, executor=lambda task, calls: execute(task, calls, workers, scheduler))
    else:
        result = module.run(config)
    report.write(config["study"], result, out)
    return result.summary(), result.runs_not_ok()


def run_config(config: dict, out_dir: str | Path, quiet: bool = False, config_text: str | None = None,
               figures: bool = True, workers: int = 1, scheduler: str | None = None) -> dict:
    """Run a checked config, writing ``out_dir`` atomically; returns the summary.

    ``config_text`` is the TOML written as ``config.toml`` (default: the config file's own text);
    ``figures`` off: no figure is written (a sweep's points, unless asked).
    """
    module = kind_module(config["study"])
    source = Path(config["_source"])
    if config["study"] not in report.WRITERS:  # (a registry test keeps them complete: this is a last guard)
        raise ConfigError(f"{source} key 'study': study kind {config['study']!r} has no report writer")
    start = time.perf_counter()
    if not quiet:
        say(f"[{source.stem}] {config['study']}: {config['title'] or module.DESCRIPTION}")
    with Output(out_dir, figures) as out:
        body, not_ok = _run_kind(module, config, out, workers, scheduler)
        ran = {k: v for k, v in config.items() if not k.startswith("_")}
        summary = _summary(source.stem, config["study"], config["title"], body, ran, start)
        out.json(summary)
        out.text(config_text if config_text is not None else source.read_text(), "config.toml")
    if not quiet:
        say(f"[{source.stem}] wrote {out_dir} in {summary['run_time_s']:.1f} s")
    if not_ok:
        raise RunsNotOk(f"{source}: {len(not_ok)} run(s) did not end ok (results written to {out_dir}, marked): "
                        + "; ".join(not_ok[:3]), summary)
    return summary


def run_study(path: str | Path, out_dir: str | Path | None = None, quiet: bool = False, workers: int = 1,
              scheduler: str | None = None, figures: bool = True) -> dict:
    """Load, check and run the study at ``path``; results go to ``results/<stem>/`` by default.

    A config with a ``[sweep]`` runs every point (on ``workers`` local processes,
    or on the Dask scheduler at ``scheduler``) and tabulates them; if a point
    fails, everything is still written and a :class:`SweepFailure` is raised at the end.
    ``figures`` off: no figure is written (neither the sweep's nor its points').
    """
    path = Path(path)
    out_dir = Path(out_dir) if out_dir is not None else default_results_dir() / path.stem
    data = read_toml(path)
    if "sweep" not in data:
        return run_config(load_config(path), out_dir, quiet, figures=figures, workers=workers, scheduler=scheduler)
    return _run_sweep(path, data, out_dir, workers, scheduler, quiet, figures)


# --- sweeps --------------------------------------------------------------------------------


def _run_sweep(path: Path, data: dict, out_dir: Path, workers: int, scheduler: str | None, quiet: bool,
               figures: bool = True) -> dict:
    """Check every point of the sweep config ``data``, run them all, write the points and their table."""
    raw = copy.deepcopy(data)  # what the config says, before the sweep is taken out
    start = time.perf_counter()
    sweep = check(data.pop("sweep"), SWEEP_SCHEMA, f"{path} [sweep]", path.parent)
    pairs = check_points(data, schema_of(path, data), path, sweep)
    module = kind_module(data["study"])
    with Output(out_dir, figures) as out:
        if not quiet:
            say(f"[{path.stem}] sweep of {len(pairs)} points over {', '.join(a['key'] for a in sweep['axes'])} "
                f"({'Dask at ' + scheduler if scheduler else f'{workers} local worker(s)'})")
        progress = Progress(len(pairs), f"[{path.stem}] sweep points", quiet=quiet)
        # removed even if the points are killed (a point's folder half removed by its own worker: removed here)
        with tempfile.TemporaryDirectory(prefix="ffsr-sweep-", ignore_cleanup_errors=True) as scratch:
            where = None if scheduler else scratch  # Dask workers may run on other machines
            calls = [(config, where, figures and sweep["point_figures"]) for _, config in pairs]
            results = execute(run_point, calls, workers, scheduler, progress)
        body = sweep_report.write(path, sweep, [values for values, _ in pairs], results,
                                  getattr(module, "metrics", None), out)
        summary = _summary(path.stem, data["study"], data.get("title", ""), body, raw, start)
        out.json(summary)
        out.text(path.read_text(), "config.toml")
    if not quiet:
        say(f"[{path.stem}] wrote {out_dir} in {summary['run_time_s']:.1f} s")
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


def execute(task, calls: list[tuple], workers: int = 1, scheduler: str | None = None,
            progress: Progress | None = None) -> list:
    """``task(*args)`` for every ``args`` of ``calls``; the results in the order of ``calls``.

    On the Dask distributed scheduler at ``scheduler``; else on up to ``workers``
    local processes (spawned: nothing of this process is shared); else here, one
    after another. ``task`` must be a module-level function (it is pickled). A
    worker that dies gives ``{"ok": False, "error": "worker failed: ..."}`` for its call.
    """
    results: list = [None] * len(calls)

    def collect(futures: dict, completed) -> None:
        for future in completed(futures):
            k = futures[future]
            try:
                results[k] = future.result()
            except Exception as exc:  # the worker process died (killed, crashed)
                results[k] = {"ok": False, "error": f"worker failed: {type(exc).__name__}: {exc}"}
            if progress is not None:
                progress.step()

    if scheduler:
        client, completed = _dask(scheduler)
        with client:
            collect({client.submit(task, *args, pure=False): k for k, args in enumerate(calls)}, completed)
    elif workers > 1 and len(calls) > 1:
        _local(task, calls, min(workers, len(calls)), collect)
    else:
        for k, args in enumerate(calls):
            results[k] = task(*args)
            if progress is not None:
                progress.step()
    return results


def _ignore_interrupts() -> None:
    """In a worker: Ctrl-C is the parent's to handle (it stops the workers), not each worker's; the
    parent's SIGTERM unwinds the worker as in the parent (its temporary folders removed)."""
    configure_process()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, terminate)


def _local(task, calls: list[tuple], workers: int, collect) -> None:
    """The calls on ``workers`` spawned processes; interrupted (Ctrl-C, SIGTERM), the workers are stopped
    at once rather than awaited, and the interruption goes on up so that every temporary folder is removed."""
    pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_ignore_interrupts)
    try:
        collect({pool.submit(task, *args): k for k, args in enumerate(calls)}, as_completed)
    except BaseException:
        processes = list(getattr(pool, "_processes", {}).values())
        for process in processes:  # running tasks cannot be cancelled
            process.terminate()
        for process in processes:  # gone before the sweep removes the folder they write into
            process.join(timeout=10)
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _dask(scheduler: str):
    """A client of the Dask scheduler at ``scheduler`` and Dask's ``as_completed``."""
    try:
        from dask.distributed import Client, as_completed as dask_completed  # optional: the 'dask' extra
    except ImportError:
        raise ConfigError("--scheduler needs Dask distributed: pip install 'dask[distributed]' (or the 'dask' extra)") from None
    try:
        return Client(scheduler, timeout="10s"), dask_completed
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None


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
    with ProcessPoolExecutor(min(workers, len(paths)), mp_context=get_context("spawn"),
                             initializer=configure_process) as pool:
        running: dict = {}
        while len(outcome) < len(paths):
            ready = sorted((s for s in by_stem if s not in outcome and s not in running.values()
                            and needs[s] <= set(outcome)), key=lambda s: (-priority[s], s))
            for stem in ready[: workers - len(running)]:
                running[pool.submit(_run_one, str(by_stem[stem]), str(results / stem), 1)] = stem
            done = next(as_completed(running))
            stem = running.pop(done)
            try:
                outcome[stem] = done.result()
            except Exception as exc:  # the worker process died (killed, crashed)
                outcome[stem] = {"ok": False, "error": f"worker failed: {type(exc).__name__}: {exc}"}
    return outcome


def paper(studies: Path, results: Path, workers: int, everything: bool = False) -> Path:
    """Run the paper's studies (or every study) and write ``results/README.md``."""
    start = time.perf_counter()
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
    say(f"ffsr {'all' if everything else 'paper'}: {len(outcome)} studies run in {elapsed:.1f} s; report: {written}")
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
