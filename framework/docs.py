"""The config reference of the README, generated from the schemas.

    python -m framework.docs          print the reference
    python -m framework.docs --write  replace it in README.md (between its markers)

A test checks that the README's copy is current, so the reference cannot
drift from what the configs accept.
"""

from __future__ import annotations

import sys
from pathlib import Path

from . import sweep
from .config import reference
from .studies import COMMON, KINDS, kind_module

START, END = "<!-- config-reference:start -->", "<!-- config-reference:end -->"


DEFINITIONS = [
    "- **Relative error** (every `error_percent`, RMS error % and `% of scale` of the reports): `100 (estimate - "
    "truth) / scale`, a parameter's scale its true value, or, where that is below a tenth of its group's, the "
    "group's: the mass; for the mass centre the distance from the link frame origin to it; for the inertia the "
    "largest principal moment (`framework.inertia.relative_error`). A small or zero parameter is never divided by "
    "itself.",
    "- **Determined** (`rank`, `determined`, `undetermined` of an estimate): on exact data, against round-off "
    "(`rank_rtol`). On noisy data, against the noise: for least squares, the generalized eigenvalues of "
    "`(AᵀA, N)` (`N` the mean Gram matrix of the regressor's change under 20 draws of the noise model through "
    "the same preprocessing and regressor) must exceed the largest that noise alone reaches in those draws; "
    "for maximum likelihood, a direction's Cramér-Rao standard deviation at the estimate must be below the "
    "parameters' scales. A parameter is determined when less than 9 % of its unit vector lies outside the "
    "determined directions. One noisy single-joint trial reads as rank 3, not 10.",
    "- **Converged**: a maximum likelihood that stops at `max_iterations` has that `status`; its values are "
    "not an estimate (`converged = false`, no URDF, refused as an `[identified] source`).",
    "- **Budgets**: `FFSR_MEMORY_BUDGET_GB` (default 4) bounds each large array before it is allocated; "
    "`FFSR_TIME_BUDGET_S` (default 14400) bounds a study's or sweep's estimated CPU time (a lower bound from its "
    "config: samples, control steps, draws, IPOPT rows, drawn poses) before it starts.",
]


def config_reference() -> str:
    def table(schema: dict) -> list[str]:
        lines = ["| key | type | default | unit | meaning |", "|---|---|---|---|---|"]
        for key, kind, default, unit, doc in reference(schema):
            lines.append(f"| `{key}` | {kind} | `{default}` | {unit} | {doc} |")
        return lines

    out = ["### Definitions", "", *DEFINITIONS, "", "### Every study", "", *table(COMMON), "",
           "### `[sweep]` (any study)", "", *table(sweep.SCHEMA), ""]
    for kind in KINDS:
        module = kind_module(kind)
        out += [f"### `study = \"{kind}\"`: {module.DESCRIPTION}", "", *table(module.SCHEMA), ""]
    return "\n".join(out)


def replace_in(readme: Path) -> bool:
    """Write the current reference into ``readme``; True if it changed."""
    text = readme.read_text()
    if START not in text or END not in text:
        raise SystemExit(f"{readme}: markers {START} ... {END} not found")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{START}\n{config_reference()}\n{END}{tail}"
    readme.write_text(new)
    return new != text


def main() -> None:
    if "--write" in sys.argv:
        readme = Path(__file__).resolve().parents[1] / "README.md"
        print(f"{readme}: {'updated' if replace_in(readme) else 'already current'}")
    else:
        print(config_reference())


if __name__ == "__main__":
    main()
