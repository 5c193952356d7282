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


def config_reference() -> str:
    def table(schema: dict) -> list[str]:
        lines = ["| key | type | default | unit | meaning |", "|---|---|---|---|---|"]
        for key, kind, default, unit, doc in reference(schema):
            lines.append(f"| `{key}` | {kind} | `{default}` | {unit} | {doc} |")
        return lines

    out = ["### Every study", "", *table(COMMON), "",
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
