"""results/README.md: every paper item beside ours, one module per section.

Each section is written from the studies' summaries and the paper's numbers
(``studies/reference/paper.toml``); every comparison it states is computed
from them. A summary without a key a section reads is an error (the study is
out of date or failed), never a sentence in the report.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from ...errors import FrameworkError
from . import base_modes, before_after, beyond, controllers, fig4, fig5, reconstruction, table2, table3, table4

PAPER_STUDIES = ("table2", "table3", "table4", "fig5", "fig4")
SECTIONS = {"table2": table2.section, "table3": table3.section, "table4": table4.section, "fig5": fig5.section,
            "fig4": fig4.section}


class ReportError(FrameworkError):
    """A summary that lacks what the report reads: regenerate the study."""


def _section(name: str, write, *args) -> str:
    try:
        return write(*args)
    except (KeyError, TypeError, IndexError) as exc:
        raise ReportError(f"results/README.md, section {name}: its summaries lack what it reads "
                          f"({type(exc).__name__}: {exc}); rerun the studies (ffsr all)") from None


def _header(provenance: dict, elapsed: float) -> list[str]:
    revision = (provenance["git_revision"] or "unknown")[:12]
    dirty = " (with uncommitted changes)" if provenance["git_dirty"] else ""
    return ["# The paper, regenerated", "",
            f"Written by `{provenance.get('command', 'ffsr paper')}` on {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC from git revision "
            f"`{revision}`{dirty}, in {elapsed:.0f} s. Each study's folder holds its figures (PNG, PDF), tables "
            "(CSV, Markdown), `summary.json` and the config it ran. Errors are (estimate - true) / true.", ""]


def write_report(results: Path, summaries: dict[str, dict], elapsed: float, failed: dict[str, str],
                 reference: dict, provenance: dict) -> Path:
    """Write ``results/README.md``: every paper item side by side with ours.

    ``reference`` is the paper's numbers (``studies/reference/paper.toml``);
    ``provenance`` the tree the studies ran from (taken before they wrote).
    """
    lines = _header(provenance, elapsed)
    for stem in PAPER_STUDIES:
        if stem in failed:
            lines += [f"## {stem}: FAILED", "", f"    {failed[stem]}", ""]
        elif stem in summaries:
            lines.append(_section(stem, SECTIONS[stem], summaries[stem], summaries, reference))
    extra = _section("reconstruction", reconstruction.section, summaries)
    if extra:
        lines.append(extra)
    extra = _section("beyond the paper", beyond.section, summaries, failed, reference)
    if extra:
        lines.append(extra)
    extra = _section("controllers", controllers.section, summaries, reference)
    if extra:
        lines.append(extra)
    extra = _section("before and after", before_after.section, summaries)
    if extra:
        lines.append(extra)
    extra = _section("an actuated base", base_modes.section, summaries)
    if extra:
        lines.append(extra)
    others = [s for s in summaries if s not in PAPER_STUDIES]
    if others:
        lines += ["## Other studies", ""]
        lines += [f"- [`{stem}`]({stem}/): {summaries[stem].get('title', '')}" for stem in others]
        lines.append("")
    path = results / "README.md"
    tmp = path.with_suffix(".md.partial")
    tmp.write_text("\n".join(lines))
    tmp.replace(path)
    return path
