"""Study runner: a TOML config names a study kind; the kind's module checks and runs it.

Each kind is a module of this package with ``SCHEMA`` (its config keys, see
:mod:`framework.config`), ``DESCRIPTION`` and ``run(config, out) -> summary``.
The runner adds what every study shares: the ``study``/``title`` keys, the
output folder (written atomically), the config it ran, and the provenance in
``summary.json`` (package versions, git revision, run time).
"""

from __future__ import annotations

import copy
import importlib
import json
import platform
import subprocess
import time
from pathlib import Path

from ..config import Key, check, read_toml
from ..errors import ConfigError
from ..output import Output
from ..progress import say

KINDS = {
    "joint_drive": "framework.studies.joint_drive",
    "fig5": "framework.studies.fig5",
    "fig4": "framework.studies.fig4",
    "identification": "framework.studies.identification",
    "estimators": "framework.studies.estimators",
    "excitation": "framework.studies.excitation",
    "controllers": "framework.studies.controllers",
}

COMMON = {
    "study": Key("str", doc="the study kind", choices=tuple(KINDS)),
    "title": Key("str", "", doc="one line shown by `ffsr list` and on the figures"),
    "needs": Key("strs", [], doc="studies whose results this one reads (run first by `ffsr paper` / `ffsr all`)"),
}


def kind_module(kind: str):
    return importlib.import_module(KINDS[kind])


def _schema(path: Path, data: dict) -> dict:
    kind = data.get("study")
    if kind is None:
        raise ConfigError(f"{path}: missing key 'study' (one of: {', '.join(KINDS)})")
    if kind not in KINDS:
        raise ConfigError(f"{path} key 'study': unknown study kind {kind!r} (one of: {', '.join(KINDS)})")
    return {**COMMON, **kind_module(kind).SCHEMA}


def load_config(path: str | Path) -> dict:
    """Read and check a study config; returns it with defaults filled and paths resolved."""
    path = Path(path)
    data = read_toml(path)
    schema = _schema(path, data)
    if "sweep" in data:
        raise ConfigError(f"{path}: declares a [sweep]; run it with run_study / `ffsr run`")
    config = check(data, schema, str(path), path.parent)
    config["_source"] = str(path)
    return config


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
    from importlib.metadata import PackageNotFoundError, version

    versions = {}
    for name in ("ffsr", "numpy", "scipy", "casadi", "matplotlib", "control"):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    versions["python"] = platform.python_version()
    try:
        root = Path(__file__).resolve().parents[2]
        revision = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                  timeout=5).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, timeout=5).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        revision, dirty = None, None
    return {"versions": versions, "git_revision": revision, "git_dirty": dirty}


def run_config(config: dict, out_dir: str | Path, quiet: bool = False, config_text: str | None = None) -> dict:
    """Run a checked config, writing ``out_dir`` atomically; returns the summary.

    ``config_text`` is the TOML written as ``config.toml`` (default: the config file's own text).
    """
    module = kind_module(config["study"])
    source = Path(config["_source"])
    start = time.perf_counter()
    if not quiet:
        say(f"[{source.stem}] {config['study']}: {config['title'] or module.DESCRIPTION}")
    with Output(out_dir) as out:
        if config["study"] in ("joint_drive", "fig5", "fig4", "controllers"):  # TRANSITION: converted kinds
            from ..report import write as write_report
            result = module.run(config)
            write_report(config["study"], result, out)
            summary = result.summary()
        else:
            summary = module.run(config, out)
        summary = {
            "study": source.stem,
            "kind": config["study"],
            "title": config["title"],
            **summary,
            "config": {k: v for k, v in config.items() if not k.startswith("_")},
            "provenance": provenance(),
            "run_time_s": time.perf_counter() - start,
        }
        summary = portable(summary)
        out.json(summary)
        out.text(config_text if config_text is not None else source.read_text(), "config.toml")
    if not quiet:
        say(f"[{source.stem}] wrote {out_dir} in {summary['run_time_s']:.1f} s")
    return summary


def run_study(path: str | Path, out_dir: str | Path | None = None, quiet: bool = False, workers: int = 1,
              scheduler: str | None = None) -> dict:
    """Load, check and run the study at ``path``; results go to ``results/<stem>/`` by default.

    A config with a ``[sweep]`` runs every point (on ``workers`` local processes,
    or on the Dask scheduler at ``scheduler``) and tabulates them; if a point
    fails, everything is still written and a :class:`~framework.sweep.SweepFailure`
    is raised at the end.
    """
    path = Path(path)
    out_dir = Path(out_dir) if out_dir is not None else default_results_dir() / path.stem
    data = read_toml(path)
    if "sweep" not in data:
        return run_config(load_config(path), out_dir, quiet)
    from ..sweep import SweepFailure, run_sweep

    schema = _schema(path, data)
    raw = copy.deepcopy(data)  # what the config says, before the sweep is taken out
    start = time.perf_counter()
    with Output(out_dir) as out:
        body = run_sweep(path, data, schema, kind_module(data["study"]), out, workers, scheduler, quiet)
        summary = portable({"study": path.stem, "kind": data["study"], "title": data.get("title", ""), **body,
                            "config": raw, "provenance": provenance(), "run_time_s": time.perf_counter() - start})
        out.json(summary)
        out.text(path.read_text(), "config.toml")
    if not quiet:
        say(f"[{path.stem}] wrote {out_dir} in {summary['run_time_s']:.1f} s")
    if body["failed_points"]:
        bad = [p for p in body["points"] if not p["ok"]]
        lines = "; ".join(f"point {p['index']} ({', '.join(f'{k} = {v}' for k, v in p['values'].items())}): "
                          f"{p['error']}" for p in bad[:3])
        raise SweepFailure(f"{path}: {len(bad)} of {len(body['points'])} sweep points failed (results written to "
                           f"{out_dir}, failures marked): {lines}", summary)
    return summary


def project_root() -> Path:
    return Path(__file__).resolve().parents[2]


def default_studies_dir() -> Path:
    here = Path.cwd() / "studies"
    return here if here.is_dir() else project_root() / "studies"


def default_results_dir() -> Path:
    return default_studies_dir().parent / "results"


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


def summary_of(path: str | Path) -> dict:
    return json.loads(Path(path).read_text())
