"""Writing a study's results: figures, tables and a summary, atomically.

A study writes into a fresh temporary folder beside its target; only when it
finishes is the folder moved into place (``results/<study>/``), so a crash or
an interrupted run never leaves half a result where a good one was.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from pathlib import Path

from .errors import ConfigError

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


class Table:
    """Rows of values under named columns, written as CSV and Markdown."""

    def __init__(self, columns: list[str], rows: list[list] | None = None, title: str = "", tiny: float = 0.0):
        self.columns = list(columns)
        self.rows = [list(r) for r in rows or []]
        self.title = title
        self.tiny = tiny  # Markdown shows numbers smaller than this as ≈0 (round-off); CSV keeps them

    def add(self, *row) -> None:
        if len(row) != len(self.columns):
            raise ValueError(f"table '{self.title}': {len(row)} values for {len(self.columns)} columns")
        self.rows.append(list(row))

    def _cell(self, value, markdown: bool) -> str:
        if isinstance(value, (float, np.floating)):
            if not np.isfinite(value):
                return ("∞" if value > 0 else "-∞" if value < 0 else "NaN") if markdown else str(value)
            if markdown and abs(value) < self.tiny:
                return "≈0"
            return f"{value:.5g}" if markdown else repr(float(value))
        return "" if value is None else str(value)

    def csv(self) -> str:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(self.columns)
        writer.writerows([[self._cell(v, False) for v in row] for row in self.rows])
        return buffer.getvalue()

    def markdown(self) -> str:
        def escape(text: str) -> str:  # a "|" inside a cell would end it
            return text.replace("|", "\\|")

        lines = [f"**{self.title}**", ""] if self.title else []
        lines.append("| " + " | ".join(escape(c) for c in self.columns) + " |")
        lines.append("|" + "---|" * len(self.columns))
        lines += ["| " + " | ".join(escape(self._cell(v, True)) for v in row) + " |" for row in self.rows]
        return "\n".join(lines) + "\n"


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if np.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


MARKER = ".ffsr-results"  # written into every result folder: only such folders are ever replaced


class Output:
    """The folder a study writes into. Use as a context manager; on success the
    temporary folder replaces ``target``, on failure it is removed and ``target``
    is untouched.

    Only a previous result (a folder holding the marker file or a
    ``summary.json``) or an empty folder is replaced: pointing ``--out`` at any
    other folder is refused before anything runs, so no user file is ever lost.
    A run killed between the two renames of the swap leaves the old result
    aside; the next run restores it first.
    """

    def __init__(self, target: str | Path):
        self.target = Path(target).resolve()
        self.files: list[str] = []

    def __enter__(self) -> "Output":
        self.target.parent.mkdir(parents=True, exist_ok=True)
        self._recover()
        if self.target.exists() and not replaceable(self.target):
            raise ConfigError(f"{self.target}: exists and is not a result folder of ffsr (no {MARKER} or "
                              "summary.json); refusing to replace it: choose another --out")
        self.dir = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.{os.getpid()}.", suffix=".partial",
                                         dir=self.target.parent))
        (self.dir / MARKER).write_text("written by ffsr; this folder is replaced by the next run\n")
        return self

    def _siblings(self, kind: str):
        """``(folder, pid)`` of the temporary (``partial``) or set-aside (``old``) folders of this target
        whose process is gone."""
        for folder in self.target.parent.glob(f".{self.target.name}.*.{kind}"):
            try:
                pid = int(folder.name[len(self.target.name) + 2 :].split(".")[0])
                os.kill(pid, 0)
            except ProcessLookupError:
                yield folder
            except (ValueError, PermissionError):
                continue

    def _recover(self) -> None:
        """Undo what killed runs left: restore a result set aside mid-swap, remove temporary folders."""
        for old in self._siblings("old"):
            if not self.target.exists():
                os.replace(old, self.target)
            else:
                shutil.rmtree(old, ignore_errors=True)
        for partial in self._siblings("partial"):
            shutil.rmtree(partial, ignore_errors=True)

    def __exit__(self, kind, value, tb) -> bool:
        if kind is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
            return False
        old = None
        if self.target.exists():
            old = self.target.with_name(f".{self.target.name}.{os.getpid()}.old")
            os.replace(self.target, old)
        os.replace(self.dir, self.target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return False

    def path(self, name: str) -> Path:
        self.files.append(name)
        return self.dir / name

    def figure(self, fig, name: str) -> None:
        """Save a matplotlib figure as ``name.png`` and ``name.pdf``."""
        fig.savefig(self.path(f"{name}.png"), dpi=130, bbox_inches="tight")
        fig.savefig(self.path(f"{name}.pdf"), bbox_inches="tight", metadata={"CreationDate": None})  # reproducible
        plt.close(fig)

    def table(self, table: Table, name: str) -> None:
        """Save a table as ``name.csv`` and ``name.md``."""
        self.path(f"{name}.csv").write_text(table.csv())
        self.path(f"{name}.md").write_text(table.markdown())

    def json(self, data: dict, name: str = "summary.json") -> None:
        self.path(name).write_text(json.dumps(_jsonable(data), indent=2) + "\n")

    def text(self, text: str, name: str) -> None:
        self.path(name).write_text(text)


def replaceable(folder: Path) -> bool:
    """Empty, or a result folder of an earlier run."""
    return folder.is_dir() and ((folder / MARKER).exists() or (folder / "summary.json").exists()
                                or not any(folder.iterdir()))
