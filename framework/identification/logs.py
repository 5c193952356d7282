"""Recorded logs: one CSV file per trial, read into a :class:`~.sensors.Record` and written from one.

The format (documented in docs/logs.md): a header row, then one row per
sample, SI units, every value a number:

* ``t`` (s), strictly increasing;
* per joint, named as in the URDF: ``q_<joint>`` (rad), ``qd_<joint>`` (rad/s), ``qdd_<joint>`` (rad/s²);
* the base, in the base link frame: ``v_B_x..z`` (velocity of the base link frame origin, m/s), ``w_B_x..z``
  (angular velocity, rad/s), ``a_B_x..z`` (inertial acceleration of that origin, no gravity, m/s²),
  ``alpha_B_x..z`` (angular acceleration, rad/s²).

``t``, every ``q_<joint>``, ``v_B_*`` and ``w_B_*`` are required. Rates and accelerations may be absent; they
are then *derived* from the least-squares Legendre polynomial of degree ``degree`` fitted to the whole trial
(:func:`~.sensors.fit_values`) of the signal they derive from, evaluated at every record instant:
``qd`` is the fit's first derivative of ``q``; ``qdd`` the first derivative of the fit of ``qd`` when ``qd``
is measured, else the second derivative of the fit of ``q``; ``alpha_B`` the derivative of the fit of ``w_B``;
``a_B = d/dt fit(v_B) + w_B x v_B`` (the base-frame derivative of a base-frame vector plus the frame's
rotation). Base pose columns (``r_B_*``, ``quat_B_*``: a camera-style log) are not supported: they are refused.

Every trial is assumed to start at rest with zero total momentum (the regressors and the likelihood rest on
it). A log whose base moves at ``t = 0`` (beyond 1 % of its peak and beyond four of its noise's standard
deviations) while its joints do not visibly violates it: it is read, and flagged ``"base_moving_at_rest"``.

A file that cannot be used raises :class:`~framework.errors.LogError`, one line naming the file, the row
(the header is row 1) and the column.
"""

from __future__ import annotations

import csv
import io
import math
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import LogError
from ..registry import Registry
from .regressors import MEASUREMENTS
from .sensors import Record, fit_noise_gain, fit_values

BASE_SIGNALS = ("v_B", "w_B", "a_B", "alpha_B")
JOINT_SIGNALS = ("q", "qd", "qdd")
REQUIRED = ("q", "v_B", "w_B")  # the signals a log must give; the others may be derived
POSE_PREFIXES = ("r_B_", "quat_B_")
AXES = ("x", "y", "z")
DEGREE = 15  # default degree of the fit rates and accelerations are derived from
REST_TOLERANCE = 1e-2  # "at rest": below this fraction of the signal's peak over the trial,
REST_NOISE = 4.0  # or within this many of its noise's standard deviations


def columns(joint_names) -> dict[str, tuple[str, int]]:
    """Every column of the format for these joints: name -> (signal, component), in the written order."""
    out = {"t": ("t", 0)}
    for signal in JOINT_SIGNALS:
        out.update({f"{signal}_{j}": (signal, k) for k, j in enumerate(joint_names)})
    for signal in BASE_SIGNALS:
        out.update({f"{signal}_{a}": (signal, k) for k, a in enumerate(AXES)})
    return out


@dataclass(frozen=True)
class Log:
    """One read log: its ``record`` (every signal of :data:`~.regressors.MEASUREMENTS`), the signals the file
    gave (``measured``) and those derived by the fit (``derived``), and ``flags`` (e.g.
    ``"base_moving_at_rest"``)."""

    path: str
    record: Record
    measured: tuple
    derived: tuple
    flags: tuple
    degree: int


def _fail(path, row, column, what: str):
    raise LogError(f"{path}: row {row}, column {column!r}: {what}")


SEPARATORS = {";": "';'", "\t": "tab", "|": "'|'"}


def _header(path, header: list[str], joint_names) -> dict[str, int]:
    """Column name -> index in the file, checked: no duplicates, unknown joints, pose or unknown columns."""
    known = columns(joint_names)
    if len(header) == 1:
        used = next((name for sep, name in SEPARATORS.items() if sep in header[0]), None)
        if used is not None:
            _fail(path, 1, header[0][:24], f"the columns are separated by {used}; the log format separates them by "
                  "commas")
    index = {}
    for k, name in enumerate(header):
        name = name.strip()
        if name in index:
            _fail(path, 1, name, "duplicated column")
        if name not in known:
            if name.startswith(POSE_PREFIXES):
                _fail(path, 1, name, "base pose columns are not supported; give v_B_* and w_B_* (base frame)")
            prefix = next((p for p in ("qdd_", "qd_", "q_") if name.startswith(p)), None)
            if prefix is not None:
                _fail(path, 1, name, f"unknown joint {name[len(prefix):]!r} (joints: {', '.join(joint_names)})")
            _fail(path, 1, name, "unknown column (see the log format: docs/logs.md)")
        index[name] = k
    for name, (signal, _) in known.items():
        if name not in index and (name == "t" or signal in REQUIRED):
            _fail(path, 1, name, "missing column")
    for signal in ("qd", "qdd", "a_B", "alpha_B"):
        given = [n for n, (s, _) in known.items() if s == signal and n in index]
        if given and len(given) != len([n for n, (s, _) in known.items() if s == signal]):
            absent = next(n for n, (s, _) in known.items() if s == signal and n not in index)
            _fail(path, 1, absent, f"missing column (some {signal} columns are given: give all or none)")
    return index


def _rows(path, reader, width: int, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The data rows as floats and the file's row number of each (blank rows skipped, not renumbered),
    refusing ragged rows, non-numbers and NaN or inf."""
    values, numbers_of_rows = [], []
    try:
        for cells in reader:
            row = reader.line_num
            if not cells or all(not c.strip() for c in cells):
                continue
            if len(cells) != width:
                _fail(path, row, names[len(cells)] if len(cells) < width else f"#{width + 1} (no header)",
                      f"{len(cells)} values for {width} columns")
            try:
                numbers = [float(c) for c in cells]
            except ValueError:
                numbers = None
            joined = "".join(cells)  # one check of the row's text: a cell has "_" or non-ASCII iff the row has
            if numbers is None or "_" in joined or not joined.isascii():
                k = next(k for k, c in enumerate(cells) if not _is_float(c))
                _fail(path, row, names[k], f"not a number: {cells[k]!r}")
            if not all(map(math.isfinite, numbers)):
                k = next(k for k, v in enumerate(numbers) if not math.isfinite(v))
                _fail(path, row, names[k], f"not finite: {cells[k].strip()!r}")
            values.append(numbers)
            numbers_of_rows.append(row)
    except csv.Error as exc:  # a field over the csv module's limit, a stray quote
        _fail(path, reader.line_num, "", f"not a CSV row: {exc}")
    return np.array(values, dtype=float).reshape(-1, width), np.array(numbers_of_rows, dtype=int)


def _is_float(text: str) -> bool:
    """A plain decimal number (Python's float() also takes ``1_0`` and digits of other scripts: not here)."""
    if "_" in text or not text.isascii():
        return False
    try:
        float(text)
    except ValueError:
        return False
    return True


def _times(path, t: np.ndarray, rows: np.ndarray, degree: int) -> None:
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        _fail(path, rows[k + 1], "t", "duplicated time" if steps[k] == 0 else "time goes backwards")
    if len(t) <= degree:
        _fail(path, rows[-1], "t", f"{len(t)} samples are too few for the degree-{degree} fit (more than "
              f"{degree} needed)")


#: what each derived signal is: (its source, the derivative taken); qdd's when qd is measured, else from q
DERIVATIONS = {"qd": ("q", 1), "qdd": ("qd", 1), "alpha_B": ("w_B", 1), "a_B": ("v_B", 1)}
SIGNAL_WORDS = {"qd": "joint rates", "qdd": "joint accelerations", "alpha_B": "base angular accelerations",
                "a_B": "base accelerations"}


def _derivations(present) -> dict[str, tuple[str, int]]:
    """The absent signals and what each is derived from: ``{signal: (source, derivative)}``."""
    out = {name: how for name, how in DERIVATIONS.items() if name not in present}
    if "qd" not in present and "qdd" in out:
        out["qdd"] = ("q", 2)  # qd itself derived: the second derivative of q's fit
    return out


def _regular_file(path: Path) -> None:
    """Refuse what is not a regular file (a FIFO would block the read forever, a folder cannot be read)."""
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        _fail(path, 0, "", f"cannot read: {exc.strerror or exc}")
    if not stat.S_ISREG(mode):
        _fail(path, 0, "", "not a regular file (a folder, FIFO or device): a log is a CSV file")


def _text(path: Path) -> str:
    """The file's UTF-8 text (a byte order mark dropped); a foreign encoding refused naming where."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        _fail(path, 0, "", f"cannot read: {exc.strerror or exc}")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        row = data.count(b"\n", 0, exc.start) + 1
        _fail(path, row, "", f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); save the log "
              "as UTF-8")


def read_log(path, joint_names, degree: int = DEGREE) -> Log:
    """Read one log of a robot with ``joint_names``; absent rates and accelerations derived by the degree-
    ``degree`` fit (see the module's docstring). Refusals: :class:`~framework.errors.LogError`."""
    path = Path(path)
    _regular_file(path)
    reader = csv.reader(io.StringIO(_text(path), newline=""))
    try:
        header = next(reader, None)
    except csv.Error as exc:
        _fail(path, 1, "", f"not a CSV header: {exc}")
    if header is None:
        _fail(path, 1, "t", "empty file: no header")
    index = _header(path, header, joint_names)
    data, rows = _rows(path, reader, len(header), [h.strip() for h in header])
    if len(data) == 0:
        _fail(path, 2, "t", "no samples")
    t = data[:, index["t"]]
    _times(path, t, rows, degree)
    signals, measured = {}, []
    for signal in MEASUREMENTS:
        names = [n for n, (s, _) in columns(joint_names).items() if s == signal]
        if names[0] in index:
            signals[signal] = data[:, [index[n] for n in names]]
            measured.append(signal)
    for name, (source, order) in _derivations(signals).items():
        if degree <= order:
            _fail(path, 1, name, f"the {SIGNAL_WORDS[name]} are derived from the {'second ' if order == 2 else ''}"
                  f"derivative of the fit of {source}, which at degree {degree} does not vary: the degree must be "
                  f"at least {order + 1}")
    derived = _derive(t, signals, degree)
    record = Record(t, {s: signals[s] for s in MEASUREMENTS})
    return Log(str(path), record, tuple(measured), derived, _flags(record, measured), degree)


def log_of(path, t, signals: dict, degree: int = DEGREE) -> Log:
    """A :class:`Log` from signals read by another reader (a ROS 2 bag, :mod:`~.bags`): ``t`` (N,) and some of
    :data:`~.regressors.MEASUREMENTS` (``q``, ``v_B``, ``w_B`` required), checked and completed as :func:`read_log`
    completes a CSV file's (times increasing and enough for the fit, absent rates and accelerations derived)."""
    t = np.asarray(t, dtype=float)
    _times(path, t, np.arange(len(t)) + 1, degree)  # (a message's row: its index from 1)
    signals = {name: np.asarray(v, dtype=float).reshape(len(t), -1) for name, v in signals.items()}
    for name in REQUIRED:
        if name not in signals:
            _fail(path, 0, name, "missing signal")
    measured = tuple(s for s in MEASUREMENTS if s in signals)
    derived = _derive(t, signals, degree)
    record = Record(t, {s: signals[s] for s in MEASUREMENTS})
    return Log(str(path), record, measured, derived, _flags(record, measured), degree)


def _derive(t: np.ndarray, signals: dict, degree: int) -> tuple:
    """Fill the absent rates and accelerations in ``signals`` from the fit; the names of those derived."""
    derived = []
    for name, (source, order) in _derivations(signals).items():
        signals[name] = fit_values(t, degree, signals[source], t, order)
        if name == "a_B":
            signals[name] = signals[name] + np.cross(signals["w_B"], signals["v_B"])
        derived.append(name)
    return tuple(derived)


def _flags(record: Record, measured) -> tuple:
    """``"base_moving_at_rest"`` when the base moves at the first instant and the joints do not: a signal moves
    when its first sample exceeds both :data:`REST_TOLERANCE` of its peak over the trial and :data:`REST_NOISE`
    times its noise (estimated from the log's 4th differences: a noisy log that starts at rest is at rest)."""

    def still(name):
        v = record.signals[name]
        peak = float(np.abs(v).max())
        noise = 0.0
        if name in measured and len(v) > 4:
            ss, count = _difference_variance(v)
            noise = np.sqrt(ss / count)
        return peak == 0 or float(np.abs(v[0]).max()) <= max(REST_TOLERANCE * peak, REST_NOISE * noise)

    joints_still = still("qd")
    base_moving = any(np.abs(record.signals[s][0]).max() > 0 and not still(s) for s in ("v_B", "w_B"))
    return ("base_moving_at_rest",) if joints_still and base_moving else ()


@runtime_checkable
class LogReader(Protocol):
    """What a reader of a log format is (``[data] format`` of the records study, :data:`LOG_FORMATS`).

    1. A function ``read(path, joint_names, data) -> Log``: one trial's log at ``path`` (a file or folder)
       of a robot whose joints are ``joint_names`` (in the model's order); ``data`` the records study's checked
       ``[data]`` table (``degree``: the fit that derives absent rates and accelerations; ``topics``, ...).
    2. The :class:`Log`'s record holds every signal of :data:`~framework.identification.regressors.MEASUREMENTS`
       in SI units, the base ones in the base link frame, and says which were measured and which derived.
    3. A bad log is a :class:`~framework.errors.LogError` in one line naming the file, the row and the column.
    """

    def __call__(self, path, joint_names, data: dict) -> Log:
        ...


def read_trial(path, joint_names, data: dict) -> Log:
    """One CSV log as a :class:`LogReader` (:func:`read_log` with ``data["degree"]``)."""
    return read_log(path, joint_names, data.get("degree", DEGREE))


LOG_FORMATS = Registry("log format", {"csv": read_trial, "rosbag2": "framework.identification.bags:read_trial"},
                       LogReader)
def log_file_name(trial: str) -> str:
    """The file name of a trial's log: ``<trial>.csv``, characters other than letters, digits, ``-`` and ``.``
    replaced by ``_`` (a leading ``.`` too: no hidden file)."""
    stem = "".join(c if c.isalnum() or c in "-." else "_" for c in trial)
    return ("_" + stem[1:] if stem.startswith(".") else stem) + ".csv"


def read_logs(paths, joint_names, degree: int = DEGREE) -> list[Log]:
    """Every log of ``paths`` (in that order)."""
    return [read_log(p, joint_names, degree) for p in paths]


def log_text(record: Record, joint_names, signals=MEASUREMENTS, digits: int = 17) -> str:
    """The CSV text of ``record`` (its ``signals``, every one by default) with ``digits`` significant digits
    (17, the default, reads back as the same floats)."""
    names = [n for n, (s, _) in columns(joint_names).items() if s == "t" or s in signals]
    blocks = [record.t[:, None]] + [np.asarray(record.signals[s], dtype=float).reshape(len(record.t), -1)
                                    for s in MEASUREMENTS if s in signals]
    data = np.hstack(blocks)
    if data.shape[1] != len(names):
        raise LogError(f"<record>: row 1, column 't': {data.shape[1]} values per row for {len(names)} columns "
                       f"(joints: {', '.join(joint_names)})")
    row = ",".join([f"%.{digits}g"] * len(names))  # printf's %g: the same text as format(v, ".{digits}g")
    lines = [",".join(names)] + [row % tuple(values) for values in data.tolist()]
    return "\n".join(lines) + "\n"


def write_log(path, record: Record, joint_names, signals=MEASUREMENTS, digits: int = 17) -> Path:
    """Write ``record`` as a log (:func:`log_text`) to ``path``."""
    path = Path(path)
    path.write_text(log_text(record, joint_names, signals, digits))
    return path


# --- noise levels from the data ---------------------------------------------------------------------------

NOISE_ESTIMATORS = ("differences", "fit")


def _difference_variance(values: np.ndarray, order: int = 4) -> tuple[float, int]:
    """Sum of squares and count of the ``order``-th differences, scaled to the noise variance: white noise
    of variance s² has ``E[(Δ^k e)²] = C(2k, k) s²``, a smooth signal sampled fast contributes ~nothing."""
    d = np.diff(values, n=order, axis=0)
    scale = float(np.prod(np.arange(order + 1, 2 * order + 1)) / np.prod(np.arange(1, order + 1)))
    return float(np.sum(d * d)) / scale, d.size


def _fit_variance(t: np.ndarray, values: np.ndarray, degree: int) -> tuple[float, int]:
    """Sum of squares of the degree-``degree`` fit's residuals and their degrees of freedom."""
    r = values - fit_values(t, degree, values, t)
    return float(np.sum(r * r)), r.size - (degree + 1) * values.shape[1]


def noise_levels(logs, how: str = "differences", degree: int = 7) -> dict[str, float]:
    """Each measured signal's noise standard deviation estimated from the logs, pooled over trials and
    components: ``"differences"`` from the 4th differences of consecutive samples (the residual of the local
    cubic: the signal's own variation at a fast rate is negligible), ``"fit"`` from the residuals of each
    trial's degree-``degree`` polynomial fit (includes what the polynomial misses of the signal)."""
    if how not in NOISE_ESTIMATORS:
        raise LogError(f"<noise>: row 0, column '': unknown noise estimator {how!r} ({', '.join(NOISE_ESTIMATORS)})")
    sums: dict[str, list] = {}
    for log in logs:
        for name in log.measured:
            values = log.record.signals[name]
            ss, dof = _difference_variance(values) if how == "differences" else \
                _fit_variance(log.record.t, values, degree)
            sums.setdefault(name, []).append((ss, dof))
    return {name: float(np.sqrt(sum(s for s, _ in v) / max(sum(d for _, d in v), 1))) for name, v in sums.items()}


def derived_levels(logs, sigma: dict) -> dict[str, float]:
    """The noise of the derived signals, propagated from their sources' sigmas through the derivation's fit
    (the RMS over instants of each fitted value's standard deviation; ``a_B``'s ``w x v`` term is neglected)."""
    out: dict[str, list] = {}
    for log in logs:
        t = log.record.t
        for name, (source, order) in _derivations(log.measured).items():
            gain = fit_noise_gain(t, log.degree, t, order)
            out.setdefault(name, []).append(sigma.get(source, 0.0) ** 2 * gain**2)
    return {name: float(np.sqrt(np.mean(v))) for name, v in out.items()}
