"""Writing a study's results: figures, tables and a summary, atomically.

A study writes into a fresh temporary folder beside its target; only when it
finishes is the folder moved into place (``results/<study>/``), so a crash or
an interrupted run never leaves half a result where a good one was.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import shutil
import socket
import tempfile
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: runs are not locked
    fcntl = None

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.ticker import LogFormatterSciNotation
from matplotlib.transforms import Bbox
from PIL import Image

from .errors import ConfigError, FrameworkError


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
    """``value`` with NumPy scalars and arrays as Python numbers and lists (non-finite floats kept)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def dumps(data) -> str:
    """The JSON text of ``data`` as :meth:`Output.json` writes it.

    Non-finite numbers are JSON's ``Infinity``, ``-Infinity`` and ``NaN`` tokens, which Python's
    :mod:`json` writes and reads as floats: a summary read back equals the one written.
    """
    return json.dumps(_jsonable(data), indent=2, allow_nan=True) + "\n"


_LEGACY_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _numbers_back(value):
    """Summaries written before the tokens held non-finite numbers as the strings "inf", "-inf", "nan"."""
    if isinstance(value, dict):
        return {k: _numbers_back(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_numbers_back(v) for v in value]
    if isinstance(value, str) and value in _LEGACY_NON_FINITE:
        return _LEGACY_NON_FINITE[value]
    return value


def read_json(path: str | Path) -> dict:
    """A JSON object written by :meth:`Output.json` (``summary.json``), non-finite numbers as floats.

    A missing, unreadable, non-UTF-8 or malformed file, or one that does not hold a JSON object,
    is a :class:`~framework.errors.ConfigError` in one line naming it.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    try:
        value = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not a summary (JSON nested too deeply)") from None
    if not isinstance(value, dict):
        raise ConfigError(f"{path}: not a study summary (a JSON object is expected, got {type(value).__name__})")
    return _numbers_back(value)


MARKER = ".ffsr-results"  # in every result folder: what the run wrote; only such folders are replaced
PREVIOUS = ".ffsr-previous"  # inside a temporary folder during the swap: the result it replaces
_LOCK_SUFFIX = ".lock"


class Output:
    """The folder a study writes into. Use as a context manager; on success the
    temporary folder replaces ``target``, on failure it is removed and ``target``
    is untouched.

    Only an empty folder or a previous result is replaced: a folder holding the marker file
    ``.ffsr-results`` that lists its files, and nothing but those files (what that run wrote).
    Anything else (a user's folder, a result with files added to it, a marker that lists nothing:
    empty, ``{}`` or an earlier version's text, a file) is refused before anything runs, and the
    previous result must be writable (it is moved and deleted at the swap). At the swap the
    target is checked again: if anything in it changed while the run was going (a file added,
    edited or removed, another run's result made inside it), it is put back as it is and the new
    result is kept beside it (``<name>.new``, ``<name>.new2``, ...), named in the error raised. If
    the swap itself fails (a folder that cannot be moved), the new result is kept there too. So no
    user file and no finished result is ever lost.

    A run holds a lock on its target (``.<name>.lock`` beside it, an ``flock`` the kernel
    releases when the process dies): a second run on the same target is refused in one line
    naming the first. Its temporary folder ``.<name>.<pid>.<random>.partial`` holds the marker
    with its owner (pid, process start time, host, target); a later run removes such a folder
    only if it names the same target and its owner is gone. The previous result is moved into
    the temporary folder before the temporary folder takes its place, so a run killed between
    the two renames leaves it there and the next run puts it back.
    """

    def __init__(self, target: str | Path, figures: bool = True):
        self.target = Path(target).resolve()
        self.figures = figures  # False: figures are closed unwritten (a sweep's points)
        self.files: list[str] = []
        self._lock: _Lock | None = None

    def __enter__(self) -> "Output":
        if not self.target.name:
            raise ConfigError(f"{self.target}: cannot write a result folder there (the file system's root): choose "
                              "another --out")
        _writable_parent(self.target)
        self._lock = _Lock.acquire(self.target)
        try:
            self._recover()
            _check_replaceable(self.target)
            _check_removable(self.target)
            self._before = _snapshot(self.target)
            self.dir = self._temporary()
        except BaseException:
            self._lock.release()
            raise
        return self

    def _temporary(self) -> Path:
        try:
            folder = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.{os.getpid()}.", suffix=".partial",
                                           dir=self.target.parent))
            _write_marker(folder, {"owner": _me(self.target), "files": []})
        except OSError as exc:
            raise ConfigError(f"{self.target}: cannot write in {self.target.parent} ({exc.strerror or exc})") from None
        return folder

    def _recover(self) -> None:
        """Undo what killed runs on this target left: put back a result caught mid-swap, remove temporary folders."""
        name = re.escape(self.target.name)
        partial, old = re.compile(rf"\.{name}\.(\d+)\.[a-z0-9_]+\.partial"), re.compile(rf"\.{name}\.(\d+)\.old")
        for entry in list(self.target.parent.iterdir()):
            if (m := partial.fullmatch(entry.name)) and entry.is_dir() and not _in_use(entry, int(m.group(1)),
                                                                                       self.target):
                self._restore(entry / PREVIOUS)
                shutil.rmtree(entry, ignore_errors=True)
            elif (m := old.fullmatch(entry.name)) and entry.is_dir() and not _pid_alive(int(m.group(1))):
                self._restore(entry)  # set aside by an earlier version's swap (no owner file then)
                shutil.rmtree(entry, ignore_errors=True)
        if (self.target / PREVIOUS).exists() and (self.target / MARKER).exists():  # killed before the clean-up
            shutil.rmtree(self.target / PREVIOUS, ignore_errors=True)

    def _restore(self, previous: Path) -> None:
        if previous.is_dir() and not os.path.lexists(self.target):
            os.replace(previous, self.target)

    def __exit__(self, kind, value, tb) -> bool:
        try:
            if kind is not None:
                shutil.rmtree(self.dir, ignore_errors=True)
                return False
            files = _files_in(self.dir)
            _write_marker(self.dir, {"owner": _me(self.target), "files": files})  # still ours during the swap
            self._swap(files)
        finally:
            self._lock.release()
        return False

    def _swap(self, files: list[str]) -> None:
        """Move the previous result into the temporary folder, check that it is what was checked at the start
        (else put it back and keep the new result beside it), then move the temporary folder into place."""
        previous = self.dir / PREVIOUS
        try:
            if os.path.lexists(self.target):
                os.replace(self.target, previous)
            changed = _changes(self._before, _snapshot(previous))
            if changed:
                if not os.path.lexists(self.target):
                    os.replace(previous, self.target)
                kept = self._keep_aside(files)
                raise FrameworkError(f"{self.target}: changed while this run was going ({changed}); refusing to "
                                     f"replace it: the new result is in {kept}")
            os.replace(self.dir, self.target)
        except OSError as exc:
            if os.path.lexists(previous) and not os.path.lexists(self.target):
                os.replace(previous, self.target)
            kept = self._keep_aside(files)
            raise FrameworkError(f"{self.target}: cannot replace it ({exc.strerror or exc}); the new result is in "
                                 f"{kept}") from None
        shutil.rmtree(self.target / PREVIOUS, ignore_errors=True)
        _write_marker(self.target, {"files": files})  # a result names no host, pid or absolute path

    def _keep_aside(self, files: list[str]) -> Path:
        """The finished temporary folder moved to a visible sibling ``<name>.new`` (``.new2``, ...) of the target."""
        for k in range(1, 1000):
            aside = self.target.with_name(f"{self.target.name}.new{k if k > 1 else ''}")
            if not os.path.lexists(aside):
                try:
                    os.rename(self.dir, aside)
                except OSError:
                    break
                _write_marker(aside, {"files": files})
                return aside
        return self.dir  # nowhere to move it: it stays where it is, named in the message

    def path(self, name: str) -> Path:
        self.files.append(name)
        return self.dir / name

    def figure(self, fig, name: str) -> None:
        """Save a matplotlib figure as ``name.png`` and ``name.pdf`` (close it unwritten if ``figures`` is off).

        ``fig`` may be the function (no arguments) that draws it, called only if figures are written: drawing
        (its layout) is most of a report's time. A function that returns None draws no figure. Its axes' titles
        are then placed at the top of their axes (:data:`FIXED_TITLES`) unless the drawn figure shows what
        matplotlib moves titles clear of (:func:`titles_need_placing`): then it is drawn again as matplotlib
        places them."""
        make = fig if callable(fig) else None
        if make is not None:
            if not self.figures:
                return
            with plt.rc_context(FIXED_TITLES):
                fig = make()
            if fig is None:
                return
        if not self.figures:
            plt.close(fig)
            return
        png = self.path(f"{name}.png")
        box = save_png(fig, png)
        if make is not None and titles_need_placing(fig):
            plt.close(fig)
            fig = make()
            box = save_png(fig, png)
        fig.savefig(self.path(f"{name}.pdf"), bbox_inches=box, metadata={"CreationDate": None})  # reproducible
        plt.close(fig)

    def table(self, table: Table, name: str) -> None:
        """Save a table as ``name.csv`` and ``name.md``."""
        self.path(f"{name}.csv").write_text(table.csv())
        self.path(f"{name}.md").write_text(table.markdown())

    def json(self, data: dict, name: str = "summary.json") -> None:
        """Save ``data`` as JSON (non-finite numbers as JSON's tokens, see :func:`dumps`); read it with :func:`read_json`."""
        self.path(name).write_text(dumps(data))

    def text(self, text: str, name: str) -> None:
        self.path(name).write_text(text)


PNG_DPI = 130
# zlib's level for the PNGs: 3 takes 60-65 % of the default's (6) time, for files 4 % larger than 6's (written as RGB
# where opaque, they are 6 % smaller than the RGBA at 6 written before)
PNG_COMPRESS_LEVEL = 3

_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


class PlainLogFormatter(LogFormatterSciNotation):
    """A log axis's tick labels as plain text with Unicode superscripts (``10⁻³``, ``2×10⁻³``) instead of
    mathtext: the labels matplotlib would write, without its mathtext parser (a fifth of a study figure's time)."""

    def __call__(self, x, pos=None):
        label = super().__call__(x, pos)
        if not (label.startswith("$\\mathdefault{") and label.endswith("}$")):
            return label
        body = re.sub(r"\^\{(-?\d+)\}", lambda m: m.group(1).translate(_SUPERSCRIPT),
                      label[len("$\\mathdefault{"):-2].replace("\\times", "×"))
        if any(c in body for c in "\\{}^$"):
            return label  # a form this does not know: mathtext's own
        return body.replace("-", "\N{MINUS SIGN}")


# Titles at the top of their axes, not placed by measuring every tick label of the axes and its siblings at
# every drawing (a fifth of a study figure's time): what that placing avoids, titles_need_placing finds.
FIXED_TITLES = {"axes.titley": 1.0}


def titles_need_placing(fig) -> bool:
    """Whether a drawn figure has an axes whose title matplotlib's own placing could move: a titled axes with
    tick labels or its x label at the top, or a visible y offset text (``1e-5``, ``+3.2``) beside its title."""
    for ax in fig.axes:
        if not any(ax.get_title(loc) for loc in ("left", "center", "right")):
            continue
        offset = ax.yaxis.get_offset_text()
        top_labels = any(tick.label2.get_visible() and tick.label2.get_text() for tick in ax.xaxis.get_major_ticks())
        if (offset.get_visible() and offset.get_text()) or top_labels or ax.xaxis.get_label_position() == "top":
            return True
    return False


def plain_log_labels(fig) -> None:
    """Make every log-axis formatter of ``fig`` that writes mathtext a :class:`PlainLogFormatter` (the same
    object, its state kept: the subclass adds none)."""
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for formatter in (axis.get_major_formatter(), axis.get_minor_formatter()):
                if type(formatter) is LogFormatterSciNotation:
                    formatter.__class__ = PlainLogFormatter


def save_png(fig, path: Path, pad: float = 0.1):
    """Write ``fig`` as a PNG at :data:`PNG_DPI` cropped to its tight box (padded as ``savefig(bbox_inches=
    "tight")`` pads it) from one drawing of the figure, and return the box (inches) for the other formats.

    The figure is drawn once at the PNG's resolution (its layout engine, if any, runs there and is then kept as it
    is: another pass would move it a little again), the box is that of its ink, the rendered pixels not in the
    figure's face colour (where they reach the canvas's edge: the artists' extents in that drawing, as savefig
    measures them), and the pixels are cropped to it, the padding beyond the canvas in the face colour;
    ``savefig``'s tight box lays the figure out, measures it and draws it again. Content beyond the canvas (an
    artist placed outside the figure) is saved by ``savefig`` instead, which enlarges the canvas. Log axes get
    plain labels (:func:`plain_log_labels`). The PNG is RGB where every pixel is opaque (else RGBA), compressed at
    zlib's level :data:`PNG_COMPRESS_LEVEL`."""
    plain_log_labels(fig)
    fig.set_dpi(PNG_DPI)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    if fig.get_layout_engine() is not None:  # none at all, not "none"'s placeholder: with one, savefig draws the
        with plt.rc_context({"figure.autolayout": False, "figure.constrained_layout.use": False}):
            fig.set_layout_engine(None)  # figure once more, unrendered, before the PDF (a third of its time)
    pixels = np.asarray(canvas.buffer_rgba())
    rows, cols = pixels.shape[:2]
    face = np.round(np.asarray(to_rgba(fig.get_facecolor())) * 255).astype(np.uint8)
    tight = _ink_box(pixels, face)
    if tight is None:  # ink at the canvas's edge: what is drawn may go beyond it, measured by the artists' extents
        tight = fig.get_tightbbox(canvas.get_renderer())
    box = tight.padded(pad)
    width, height = fig.get_size_inches()
    if tight.x0 < 0 or tight.y0 < 0 or tight.x1 > width or tight.y1 > height:
        fig.savefig(path, dpi=PNG_DPI, bbox_inches=box, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
        return box
    left, top = int(round(box.x0 * PNG_DPI)), rows - int(round(box.y1 * PNG_DPI))
    right, bottom = left + int(box.width * PNG_DPI), top + int(box.height * PNG_DPI)  # (savefig's canvas size)
    channels = 3 if face[3] == 255 and pixels[..., 3].min() == 255 else 4  # opaque: RGB, the same pixels
    out = np.empty((bottom - top, right - left, channels), dtype=np.uint8)
    out[:] = face[:channels]
    inside = pixels[max(top, 0):min(bottom, rows), max(left, 0):min(right, cols), :channels]
    out[max(-top, 0):max(-top, 0) + inside.shape[0], max(-left, 0):max(-left, 0) + inside.shape[1]] = inside
    Image.fromarray(out).save(path, dpi=(PNG_DPI, PNG_DPI), compress_level=PNG_COMPRESS_LEVEL)
    return box


def _ink_box(pixels: np.ndarray, face: np.ndarray):
    """The box (inches, at :data:`PNG_DPI`) of the rendered pixels that are not the figure's face colour, or None
    where they reach the canvas's edge (or there are none)."""
    ink = pixels.view(np.uint32)[..., 0] != face.view(np.uint32)[0]
    ys, xs = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    rows, cols = ink.shape
    if not len(ys) or ys[0] == 0 or xs[0] == 0 or ys[-1] == rows - 1 or xs[-1] == cols - 1:
        return None
    return Bbox.from_extents(xs[0] / PNG_DPI, (rows - 1 - ys[-1]) / PNG_DPI, (xs[-1] + 1) / PNG_DPI,
                             (rows - ys[0]) / PNG_DPI)


# --- the target folder ------------------------------------------------------------------


def _writable_parent(target: Path) -> None:
    """Create the target's parent folder; refuse (one line) a parent that is a file or cannot be written."""
    parent = target.parent
    for folder in (parent, *parent.parents):  # the nearest existing ancestor must be a folder
        if os.path.lexists(folder):
            if not folder.is_dir():
                raise ConfigError(f"{target}: cannot write there: {folder} is a file, not a folder")
            break
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{target}: cannot create the folder {parent} ({exc.strerror or exc})") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{target}: the folder {parent} is not writable")


def _files_in(folder: Path) -> list[str]:
    """Every file (and symbolic link) under ``folder`` as a relative POSIX path, sorted; the marker excluded."""
    found = []
    for root, dirs, files in os.walk(folder):
        here = Path(root).relative_to(folder)
        links = [d for d in dirs if os.path.islink(os.path.join(root, d))]
        found += [(here / f).as_posix() for f in (*files, *links)]
        dirs[:] = [d for d in dirs if d not in links]
    return sorted(f for f in found if f != MARKER)


def _foreign(folder: Path) -> list[str]:
    """What in ``folder`` this program did not write (empty: it may be replaced)."""
    if not folder.is_dir():
        return [folder.name]
    files = _files_in(folder)
    marker = _read_marker(folder)
    if marker is None:  # no marker: not a folder this program wrote, whatever it holds
        return files + _empty_dirs(folder)
    if not isinstance(marker.get("files"), list):  # a marker that lists nothing (empty, {}, an old text)
        return files + _empty_dirs(folder) + [f"{MARKER} (it lists no files)"]
    listed = set(f for f in marker["files"] if isinstance(f, str))
    parents = {p.as_posix() for f in listed for p in Path(f).parents}
    return [f for f in files if f not in listed] + [d for d in _empty_dirs(folder) if d not in parents]


def _empty_dirs(folder: Path) -> list[str]:
    return sorted(Path(root).relative_to(folder).as_posix() for root, dirs, files in os.walk(folder)
                  if not dirs and not files and Path(root) != folder)


def _check_replaceable(target: Path) -> None:
    if not os.path.lexists(target):
        return
    foreign = _foreign(target)
    if not foreign:
        return
    if not target.is_dir():
        raise ConfigError(f"{target}: exists and is not a folder; refusing to replace it: choose another --out")
    shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
    if (target / MARKER).exists():
        raise ConfigError(f"{target}: holds files ffsr did not write ({shown}); refusing to replace it: move them "
                          "away or choose another --out")
    raise ConfigError(f"{target}: exists and is not a result folder of ffsr (no {MARKER}; it holds {shown}); "
                      "refusing to replace it: choose another --out")


def _check_removable(target: Path) -> None:
    """The previous result must be movable and its files removable: every folder in it writable."""
    if not target.is_dir() or target.is_symlink():
        return
    for root, dirs, _ in os.walk(target):
        if not os.access(root, os.W_OK | os.X_OK):
            raise ConfigError(f"{target}: the previous result cannot be replaced: {root} is not writable; make it "
                              "writable or choose another --out")


def _snapshot(target: Path) -> dict | None:
    """What a folder holds: per entry (relative path) its kind and, for a file, size, modification time and
    inode; None if there is nothing there."""
    if not os.path.lexists(target):
        return None
    if not target.is_dir() or target.is_symlink():
        st = os.lstat(target)
        return {".": ("file", st.st_size, st.st_mtime_ns, st.st_ino)}
    out = {}
    for root, dirs, files in os.walk(target):
        here = Path(root).relative_to(target)
        for d in dirs:
            out[(here / d).as_posix()] = ("link",) if os.path.islink(os.path.join(root, d)) else ("folder",)
        for f in files:
            st = os.lstat(os.path.join(root, f))
            out[(here / f).as_posix()] = ("file", st.st_size, st.st_mtime_ns, st.st_ino)
    return out


def _changes(before: dict | None, after: dict | None) -> str:
    """What differs between two snapshots, in words ("" when nothing)."""
    if before == after:
        return ""
    if before is None or after is None:
        return "created meanwhile" if before is None else "removed meanwhile"
    added = sorted(set(after) - set(before))
    removed = sorted(set(before) - set(after))
    edited = sorted(k for k in set(before) & set(after) if before[k] != after[k])
    parts = [f"{what}: {', '.join(names[:3])}{f' and {len(names) - 3} more' if len(names) > 3 else ''}"
             for what, names in (("added", added), ("edited", edited), ("removed", removed)) if names]
    return "; ".join(parts)


def replaceable(folder: Path) -> bool:
    """Empty, or a result folder that holds nothing but what its run wrote."""
    return Path(folder).is_dir() and not _foreign(Path(folder))


def _write_marker(folder: Path, content: dict) -> None:
    body = {"written_by": "ffsr", "note": "this folder is replaced by the next run unless it holds files not "
            "listed here", **content}
    (folder / MARKER).write_text(json.dumps(body, indent=1) + "\n")


def _read_marker(folder: Path) -> dict | None:
    """The marker's content; ``{}`` for an earlier version's plain-text marker; None without one."""
    try:
        text = (folder / MARKER).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    try:
        content = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return content if isinstance(content, dict) else {}


# --- who owns a temporary folder or a lock -------------------------------------------------


def _start_time(pid: int) -> int | None:
    """The process's start time (clock ticks after boot, /proc/<pid>/stat), None where not known."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as handle:
            fields = handle.read().rsplit(b")", 1)[1].split()
        return int(fields[19])
    except (OSError, IndexError, ValueError):
        return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return pid > 0  # exists (another user's); out of range: not a pid we ever wrote
    return True


def _me(target: Path) -> dict:
    return {"pid": os.getpid(), "start": _start_time(os.getpid()), "host": socket.gethostname(), "target": str(target)}


def _alive(owner: dict) -> bool:
    """Whether the owner process still runs (on another host: cannot tell, taken as alive)."""
    if owner.get("host") != socket.gethostname() or not isinstance(owner.get("pid"), int):
        return True
    if not _pid_alive(owner["pid"]):
        return False
    start = _start_time(owner["pid"])
    return owner.get("start") is None or start is None or start == owner["start"]  # else: the pid was reused


def _in_use(folder: Path, pid: int, target: Path) -> bool:
    """Whether a temporary folder of this target's name belongs to a live run (or to another target)."""
    owner = (_read_marker(folder) or {}).get("owner")
    if isinstance(owner, dict):
        return owner.get("target") != str(target) or _alive(owner)
    return _pid_alive(pid)  # no owner recorded (an earlier version, or just created): the pid of its name


def _describe(owner: dict) -> str:
    if not owner:
        return "owner unknown"
    return f"pid {owner.get('pid')} on {owner.get('host')}"


class _Lock:
    """An exclusive lock on a target for the whole run: ``.<name>.lock`` beside it, ``flock``-ed.

    The kernel releases the lock when its process dies, so a lock is never stale; the file
    holds its owner (for the message of a refused run) and is removed on release. Where
    ``flock`` is missing or not supported (some network file systems), runs are not locked.
    """

    def __init__(self, path: Path | None, fd: int | None):
        self.path, self.fd = path, fd

    @classmethod
    def acquire(cls, target: Path) -> "_Lock":
        path = target.with_name(f".{target.name}{_LOCK_SUFFIX}")
        for _ in range(20):
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise ConfigError(f"{target}: cannot write in {target.parent} ({exc.strerror or exc})") from None
            if fcntl is None:
                return cls(path, fd)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = _read_owner(fd)
                os.close(fd)
                raise ConfigError(f"{target}: another ffsr run ({_describe(owner)}) is writing this folder; wait for "
                                  "it to finish or choose another --out") from None
            except OSError:
                return cls(path, fd)  # no locks here: run unlocked
            if _same_file(path, fd):  # not unlinked by its last holder between our open and flock
                os.ftruncate(fd, 0)
                os.write(fd, json.dumps(_me(target)).encode())
                return cls(path, fd)
            os.close(fd)
        raise ConfigError(f"{target}: could not lock {path} (other runs keep replacing it)")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            if _same_file(self.path, self.fd):
                os.unlink(self.path)
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None


def _same_file(path: Path, fd: int) -> bool:
    try:
        return os.stat(path).st_ino == os.fstat(fd).st_ino
    except OSError:
        return False


def _read_owner(fd: int) -> dict:
    try:
        owner = json.loads(os.pread(fd, 4096, 0) or b"{}")
    except (OSError, ValueError):
        return {}
    return owner if isinstance(owner, dict) else {}
