"""The config reference of the docs (docs/config.md), generated from the schemas; ``ffsr schema`` and ``ffsr new``.

    python -m framework.docs          print the reference
    python -m framework.docs --write  replace it in docs/config.md (between its markers)

A test checks that the docs' copy is current, so the reference cannot
drift from what the configs accept.
"""

from __future__ import annotations

import sys
from pathlib import Path

from . import sweep
from .config import REQUIRED, dump_toml, reference
from .studies import COMMON, KINDS, kind_module

START, END = "<!-- config-reference:start -->", "<!-- config-reference:end -->"
REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "config.md"  # the page that holds the reference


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

    out = ["## Definitions", "", *DEFINITIONS, "", "## Every study", "", *table(COMMON), "",
           "## `[sweep]` (any study)", "", *table(sweep.SCHEMA), ""]
    for kind in KINDS:
        module = kind_module(kind)
        out += [f"## `study = \"{kind}\"`: {module.DESCRIPTION}", "", *table(module.SCHEMA), ""]
    return "\n".join(out)


def schema_text(kind: str) -> str:
    """Every key of a study kind (the common ones first) with its type, default, unit and meaning, as aligned
    text (``ffsr schema KIND``)."""
    module = kind_module(kind)
    lines = [f"study = \"{kind}\": {module.DESCRIPTION}", ""]
    for key, kind_text, default, unit, doc in reference({**COMMON, **module.SCHEMA}):
        lines.append(f"{key}  ({kind_text}{f'; {unit}' if unit else ''}; default {default})")
        lines.append(f"    {doc}")
    return "\n".join(lines) + "\n"


def template(kind: str) -> str:
    """A commented template config of a study kind (``ffsr new KIND``): every key with its meaning, type and
    unit above it; keys with a default set to it, required ones left commented out (to fill in: a config
    without them is refused, naming the key); a list of tables gets one commented entry."""
    module = kind_module(kind)
    lines = [f"# A {kind} study: {module.DESCRIPTION}.", "# Every key is documented above it; a required one is",
             "# commented out with '= ...': fill it in. `ffsr schema " + kind + "` lists the keys.", "",
             f'study = "{kind}"', 'title = ""', ""]

    def emit(schema: dict, prefix: str, table: str) -> None:
        scalars = [(n, k) for n, k in schema.items() if not isinstance(k, dict)]
        tables = [(n, k) for n, k in schema.items() if isinstance(k, dict)]
        if scalars and table:
            lines.append(f"[{table}]")
        for name, key in scalars:
            if prefix == "" and name in COMMON:
                continue
            lines.append(f"# {key.doc or name} ({key.kind}{f', {key.unit}' if key.unit else ''}"
                         f"{', one of ' + ', '.join(map(str, key.choices)) if key.choices else ''})")
            if key.kind == "tables":
                lines.append(f"# [[{prefix}{name}]]: a list of tables, each with:")
                for item, sub in key.item.items():
                    if isinstance(sub, dict):  # a table inside each (e.g. a feedback setup's [feedbacks.sigma])
                        lines.append(f"#   [{prefix}{name}.{item}]: a table of {', '.join(sub)}")
                        continue
                    value = "..." if sub.default is REQUIRED else "(optional)" if sub.default is None else \
                        _toml_value(sub.default)
                    lines.append(f"#   {item} = {value}    # {sub.doc}")
            elif key.default is REQUIRED:
                lines.append(f"# {name} = ...")
            elif key.default is None:
                lines.append(f"# {name} =    (optional)")
            else:
                lines.append(f"{name} = {_toml_value(key.default)}")
        if scalars:
            lines.append("")
        for name, sub in tables:
            emit(sub, f"{prefix}{name}.", f"{prefix}{name}")

    emit(module.SCHEMA, "", "")
    return "\n".join(lines).rstrip() + "\n"


def _toml_value(value) -> str:
    if isinstance(value, dict):  # an inline table (dump_toml writes a [table])
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    return dump_toml({"v": value}).split("=", 1)[1].strip()


def replace_in(readme: Path) -> bool:
    """Write the current reference into ``readme`` (a Markdown file with the markers); True if it changed."""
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
        readme = REFERENCE
        print(f"{readme}: {'updated' if replace_in(readme) else 'already current'}")
    else:
        print(config_reference())


if __name__ == "__main__":
    main()
