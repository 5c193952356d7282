"""``ffsr paper`` / ``ffsr all``: run the studies in dependency order and write ``results/README.md``.

The report puts the paper's numbers beside ours for every table, embeds our
figures, and says in a paragraph per item what matches the paper and what
does not, and why. The paragraphs are written from the summaries, so they
stay true when a config changes.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from .config import read_toml
from .errors import ConfigError, FrameworkError
from .report.paper import PAPER_STUDIES, write_report
from .progress import say
from .studies import provenance




def study_levels(paths: list[Path]) -> list[list[Path]]:
    """Group studies into levels: each level needs only studies of earlier levels (``needs`` key)."""
    by_stem = {p.stem: p for p in paths}
    needs = {}
    for p in paths:
        wanted = read_toml(p).get("needs", [])
        missing = [n for n in wanted if n not in by_stem]
        if missing:
            raise ConfigError(f"{p} key 'needs': {missing} are not among the studies being run ({sorted(by_stem)})")
        needs[p.stem] = set(wanted)
    levels, done = [], set()
    while len(done) < len(paths):
        level = [by_stem[s] for s in by_stem if s not in done and needs[s] <= done]
        if not level:
            raise ConfigError(f"studies {sorted(set(by_stem) - done)} need each other (a cycle in 'needs')")
        levels.append(level)
        done |= {p.stem for p in level}
    return levels


def _run_one(path: str, out_dir: str, workers: int) -> dict:
    from .studies import run_study  # noqa: the runner module replaces this

    try:
        return {"ok": True, "summary": run_study(path, out_dir, quiet=False, workers=workers)}
    except FrameworkError as exc:
        return {"ok": False, "error": str(exc)}


def run_studies(paths: list[Path], results: Path, workers: int) -> dict[str, dict]:
    """Run every study (levels in order, each level's studies in parallel); results by stem."""
    outcome = {}
    for level in study_levels(paths):
        if workers > 1 and len(level) > 1:
            from concurrent.futures import ProcessPoolExecutor
            from multiprocessing import get_context

            with ProcessPoolExecutor(min(workers, len(level)), mp_context=get_context("spawn")) as pool:
                futures = {p.stem: pool.submit(_run_one, str(p), str(results / p.stem), 1) for p in level}
                for stem, future in futures.items():
                    outcome[stem] = future.result()
        else:
            for p in level:
                outcome[p.stem] = _run_one(str(p), str(results / p.stem), workers)
    return outcome


def paper(studies: Path, results: Path, workers: int, everything: bool = False) -> Path:
    """Run the paper's studies (or every study) and write ``results/README.md``."""
    start = time.perf_counter()
    prov = provenance()  # before the studies write into results/: a clean tree reports clean
    if everything:
        paths = sorted(studies.glob("*.toml"))
    else:
        paths = [studies / f"{s}.toml" for s in PAPER_STUDIES]
        missing = [str(p) for p in paths if not p.exists()]
        if missing:
            raise ConfigError(f"the paper's study configs are missing: {missing}")
    outcome = run_studies(paths, results, workers)
    failed = {s: r["error"] for s, r in outcome.items() if not r["ok"]}
    elapsed = time.perf_counter() - start
    summaries = {s: r["summary"] for s, r in outcome.items() if r["ok"]}
    for path in sorted(studies.glob("*.toml")):  # studies not run now: their last results, if any
        earlier = results / path.stem / "summary.json"
        if path.stem not in summaries and path.stem not in failed and earlier.is_file():
            summaries[path.stem] = json.loads(earlier.read_text())
    reference = read_toml(studies / "reference" / "paper.toml")
    report = write_report(results, summaries, elapsed, failed, reference, prov)
    say(f"ffsr {'all' if everything else 'paper'}: {len(outcome)} studies run in {elapsed:.1f} s; report: {report}")
    if failed:
        raise FrameworkError("studies failed: " + "; ".join(f"{s}: {e}" for s, e in failed.items()))
    return report
