"""Study ``reconstruction``: which reading of the paper's robot and trials fits what the paper prints.

The paper's Fig. 3 (the robot) is lost; its Table 1, frame convention, Table 2, the short sequence, the
three-axes remark, Table 3 and its noise remark remain. This study enumerates readings
(:mod:`framework.identification.readings`: every joint axis in the straight pose, the frames the
convention then implies, where roll links put their mass centres, the unknown body's frame and the
direction of its a(1)) and trial settings (amplitude, duration, noise on the driven joint or on every
joint, fit degree), and scores each against explicit checks, each a number in [0, 1]:

* ``table2_determined``: rows of Table 2 where the set of printed parameters (m, a1, I11, I22, I33) our
  noise-free data determine is the set the paper prints correctly (fraction of the six rows);
* ``table2_solve``: rows where a normal-equation solve of the paper's kind, ``(AᵀA)⁻¹ Aᵀ y`` on the raw
  MC regressor, prints each of the five in the paper's class (right, huge, other; fraction of rows);
* ``table2_row1_printed``: that solve prints row 1's "m = ∞" and zeros (to the printed digit);
* ``both_methods_after_5``: MC and EM both determine everything first after joint 5 (the paper's text);
* ``three_axes``: joints 1-5 turn the object about three orthogonal axes and move it in both directions
  across the arm;
* ``convention``: the frame convention's statements the reading keeps (fraction of three);
* ``slender``: links whose smallest printed moment lies along the direction they extend in (fraction);
* ``fig5_regular``: the Fig. 5 task (a hand path in position and orientation, tracked "without error"
  with the true parameters) needs a generalized Jacobian that the controller need not damp: some bent
  start pose with σ_min(J*) at least the configured threshold;
* ``short_sequence``: joint 2; joint 5; joint 5 at 90 deg, then joint 2 determine all ten first after
  the third motion;
* ``noise_ratios``: fraction of Table 3's seven sigmas within the configured band of their signal's peak;
* ``mc_better_than_em``: fraction of the five printed parameters with the smaller Monte Carlo RMS error
  for MC (the paper: MC is better), each decided by the paired difference of the squared errors over the same
  draws and its standard error: within two standard errors it is a tie, counted 0.5;
* ``paper_draw_typical``: fraction of the paper's ten Table 3 errors (MC and EM) whose percentile in our
  Monte Carlo distribution of |error| lies within the configured central band (within two binomial standard
  errors of an edge: a tie, counted 0.5).

A candidate's ``score_range`` is its score if every tie went against it and if every one went for it; the
candidates whose range reaches the best one's are tied with it (their difference is within the Monte Carlo's
sampling error), and among them the fewest changes from the current reading is adopted.

The geometry checks (the first eight) need only the regressors on noise-free samples and run for every
reading in one batch; the trial settings' noise ratios for the best geometries; the Monte Carlo only for
the top few and for the current reading. Noise draws use the distribution of the fitted samples directly
(the fit is linear: a sample's noise is Gaussian with covariance σ² W Wᵀ for the fit operator W), which
is exact and cheap. ``mc_vs_em`` sweeps amplitude, duration and the noise's joints for the adopted and
the current reading, with an error budget per noise source.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..budget import check_memory
from ..config import REQUIRED, Key, read_toml
from ..errors import ConfigError
from ..identification.readings import (
    ARM,
    AXES,
    LinkTable,
    Reading,
    ReadingModel,
    enumerate_readings,
    geometry,
    hand_offset,
    paper_frame_map,
    parameters,
    truth_paper,
    unknown_theta as _unknown,
)
from ..identification.sensors import fit_operator, interior_samples
from ..progress import Progress
from .result import StudyResult, series

DESCRIPTION = "which reading of the paper's robot (joint axes, frames) and trials fits the paper's printed facts"

PRINTED = ("m", "a1", "I11", "I22", "I33")  # the columns of Tables 2 and 3
PRINTED_COLUMNS = (0, 1, 4, 7, 9)  # their coordinates in φ = (1/m, a, I#)
SOURCES = ("q", "qd", "qdd", "v_B", "w_B", "a_B", "alpha_B")  # measurement layout (3 per base signal)

def _reading_keys(what: str, required: bool) -> dict:
    default = (lambda d: REQUIRED) if required else (lambda d: None)
    return {
        "axes": Key("str", default(""), doc=f"{what}: joint axes in the straight pose (one of x, y, z per joint)"),
        "roll_first": Key("str", default("y"), doc="first axis of a roll joint's frame", choices=("y", "z")),
        "roll_com": Key("str", default("arm"), doc="roll links' mass centres on the arm line or sideways",
                        choices=("arm", "sideways")),
        "u_frame": Key("str", default("paper"), doc="the unknown body's frame: the convention's or aligned with the "
                       "base", choices=("paper", "aligned")),
        "object_com": Key("str", default("first"), doc="a(1) along the unknown body's first axis or along the arm",
                          choices=("first", "arm")),
        "amplitude": Key("float", default(1.0), unit="rad", doc=f"{what}: trial amplitude", minimum=1e-6),
        "duration": Key("float", default(1.0), unit="s", doc=f"{what}: trial duration", minimum=1e-6),
        "noise": Key("str", default("all"), doc="joint noise on the driven joint or on every joint",
                     choices=("driven", "all")),
        "degree": Key("int", default(7), doc=f"{what}: fit degree", minimum=1),
    }


SCHEMA = {
    "reference": Key("path", doc="the paper's numbers: Tables 1-3 (studies/reference/paper.toml)"),
    "current": _reading_keys("the default robot file's and trial configs' reading", True),
    "previous": _reading_keys("a reading used before (optional; scored and reported beside)", False),
    "readings": {
        "only_axes": Key("strs", [], doc="enumerate only the readings with these joint axes (empty: every one)"),
    },
    "trials": {
        "amplitudes": Key("floats", [0.5, 1.0, 1.5, 2.0], unit="rad", doc="trial amplitudes enumerated",
                          minimum=1e-6),
        "durations": Key("floats", [math.pi / 4, math.pi / 2, math.pi], unit="s", doc="trial durations enumerated",
                         minimum=1e-6),
        "samples_per_trial": Key("int", 5, doc="samples per trial (the paper: five)", minimum=1),
        "rate_hz": Key("float", 1000.0, unit="Hz", doc="record rate of the noisy trials", minimum=1.0),
        "short_turn_deg": Key("float", 90.0, unit="deg", doc="joint 5's turn before the short sequence's third motion"),
    },
    "checks": {
        "rank_rtol": Key("float", 1e-9, doc="singular values below this times the largest are undetermined",
                         minimum=0.0),
        "noise_band_percent": Key("floats", [5.0, 20.0], unit="%", length=2,
                                  doc="a sigma 'about 10 %' of its signal's peak lies in this band"),
        "control_sigma_min": Key("float", 0.1, doc="the Fig. 5 task needs σ_min(J*) at least this at some start "
                                 "pose (the fig5 controller's damping threshold)", minimum=1e-9),
        "typical_band_percent": Key("floats", [5.0, 95.0], unit="%", length=2,
                                    doc="a paper error is typical when its percentile is in this band"),
    },
    "monte_carlo": {
        "control_pool": Key("int", 40, doc="best geometries (by the geometry checks) given the Fig. 5 check",
                            minimum=1),
        "readings": Key("int", 4, doc="best geometries (geometry and Fig. 5 checks) taken to the Monte Carlo",
                        minimum=1),
        "draws": Key("int", 100, doc="noise draws per candidate", minimum=2),
        "first_seed": Key("int", 1, doc="seed of the first draw", minimum=0),
        "noise": Key("strs", ["driven", "all"], doc="joint noise scopes enumerated"),
        "degrees": Key("floats", [5, 7], doc="fit degrees enumerated", minimum=1),
        "shown": Key("int", 12, doc="candidates kept in summary.json (best first; the current one always)",
                     minimum=1),
    },
    "mc_vs_em": {
        "amplitudes": Key("floats", [0.5, 1.0, 2.0, 3.0], unit="rad", doc="amplitudes swept", minimum=1e-6),
        "durations": Key("floats", [math.pi / 4, math.pi / 2, math.pi], unit="s", doc="durations swept",
                         minimum=1e-6),
        "draws": Key("int", 60, doc="noise draws per point", minimum=2),
        "degree": Key("int", None, doc="fit degree of the sweep (default: the current reading's)", minimum=1),
    },
}


# --- the printed table and the trials ------------------------------------------------------------


def link_table(reference: dict, where: str) -> LinkTable:
    """Table 1 of the reference as a :class:`LinkTable`."""
    try:
        links, obj = reference["table1"]["links"], reference["table1"]["object"]
        return LinkTable(tuple(float(k["mass"]) for k in links), tuple(float(k["a"]) for k in links),
                         tuple(float(k["b"]) for k in links),
                         tuple((float(k["I11"]), float(k["I22"]), float(k["I33"])) for k in links),
                         (float(obj["mass"]), float(obj["a"]), (float(obj["I11"]), float(obj["I22"]), float(obj["I33"]))))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{where} key 'reference': its [table1] lacks links or object ({exc})") from None


@dataclass(frozen=True)
class TrialSpec:
    """One joint (0-based) driven from rest at ``q0`` along the cosine ramp of the paper's trials."""

    joint: int
    q0: tuple
    amplitude: float
    duration: float


def joint_rows(n: int, trial: TrialSpec, t: np.ndarray) -> np.ndarray:
    """``[q, q̇, q̈]`` rows ``(len(t), 3n)`` of a trial at the instants ``t``."""
    w, half = math.pi / trial.duration, 0.5 * trial.amplitude
    rows = np.zeros((len(t), 3 * n))
    rows[:, :n] = trial.q0
    j = trial.joint
    rows[:, j] += half * (1 - np.cos(w * t))
    rows[:, n + j] = half * w * np.sin(w * t)
    rows[:, 2 * n + j] = half * w * w * np.cos(w * t)
    return rows


def table2_trials(n: int, amplitude: float, duration: float, turn_deg: float) -> list[TrialSpec]:
    """Joints 1..n from the straight pose, then the short sequence's third motion (joint 5 turned, joint 2)."""
    zero = tuple([0.0] * n)
    turned = list(zero)
    turned[4] = math.radians(turn_deg)
    return [TrialSpec(j, zero, amplitude, duration) for j in range(n)] + [TrialSpec(1, tuple(turned), amplitude,
                                                                                    duration)]


SHORT = (1, 4, 6)  # the short sequence: joint 2, joint 5, joint 5 turned then joint 2 (indices of table2_trials)


# --- noise-free checks: Table 2, both methods, the short sequence, three axes ------------------------


def determined(A: np.ndarray, rtol: float) -> tuple[np.ndarray, np.ndarray]:
    """Ranks of a stack of regressors ``A (B, rows, 10)`` (unit-norm columns) and which columns each
    determines ``(B, 10)``: no component along an undetermined direction (a zero column is undetermined)."""
    norms = np.linalg.norm(A, axis=1, keepdims=True)
    zero = norms <= 1e-12 * np.maximum(norms.max(axis=2, keepdims=True), 1e-300)
    _, s, Vt = np.linalg.svd(np.where(zero, 0.0, A / np.where(zero, 1.0, norms)), full_matrices=False)
    keep = s > rtol * s[:, :1]
    null = np.sqrt(np.einsum("bkj,bk->bj", Vt**2, (~keep).astype(float)))
    return keep.sum(axis=1), null < 1e-6


def printed_class(value: float, truth: float) -> str:
    """How a printed value stands to the truth (in φ's coordinates: 1/m for the mass): ``right`` within
    0.1 %, ``huge`` above ten times it, else ``other``."""
    if not math.isfinite(value):
        return "huge"
    if abs(value - truth) <= 1e-3 * abs(truth):
        return "right"
    return "huge" if abs(value) > 10 * abs(truth) else "other"


def paper_classes(reference: dict, truth: np.ndarray) -> list[list[str]]:
    """The class of each printed parameter in each row of the paper's Table 2."""
    out = []
    for row in reference["table2"]["rows"]:
        phi = [0.0 if math.isinf(row["m"]) else 1.0 / row["m"], row["a1"], row["I11"], row["I22"], row["I33"]]
        out.append([printed_class(v, truth[c]) for v, c in zip(phi, PRINTED_COLUMNS)])
    return out


SOLVES = ("float64", "float32", "perturbed")  # emulations of the paper's solver
PERTURBATION = 1e-7  # relative error of the 'perturbed' emulation's regressor (an integrator's, roughly)


def normal_solve(A: np.ndarray, y: np.ndarray, variant: str = "float64") -> np.ndarray | None:
    """The paper's kind of solve: ``(AᵀA)⁻¹ Aᵀ y`` by an LU factorisation of the normal matrix, raw units,
    in double or single precision, or in double with the regressor perturbed by a relative
    :data:`PERTURBATION` (seeded: the same for every reading); None when it fails (an exactly singular
    pivot or a non-finite result)."""
    return normal_solves(A[None], y[None], variant)[0]


def normal_solves(A: np.ndarray, y: np.ndarray, variant: str = "float64") -> list[np.ndarray | None]:
    """:func:`normal_solve` of each of a stack of regressors ``A (B, rows, 10)`` and ``y (B, rows)``, in a few
    batched calls: each the one :func:`normal_solve` gives it alone (the perturbation the same for each, the
    normal matrices formed and factorised one by one as LAPACK does; an exactly singular pivot found first by
    the same LU factorisation, ``slogdet``'s sign 0, so that the others are solved in one call)."""
    if variant == "perturbed":
        rng = np.random.default_rng(0)
        A = A * (1 + PERTURBATION * rng.standard_normal(A.shape[1:]))
        y = y * (1 + PERTURBATION * rng.standard_normal(y.shape[1:]))
    dtype = np.float32 if variant == "float32" else np.float64
    A, y = A.astype(dtype), y.astype(dtype)
    phi = np.full((len(A), A.shape[2]), np.nan)
    with np.errstate(all="ignore"):
        At = A.transpose(0, 2, 1)
        M, r = At @ A, At @ y[:, :, None]
        regular = np.linalg.slogdet(M)[0] != 0
        try:
            phi[regular] = np.linalg.solve(M[regular], r[regular])[:, :, 0]
        except np.linalg.LinAlgError:  # a pivot the arithmetic made invalid (inf - inf): each alone
            for b in np.flatnonzero(regular):
                try:
                    phi[b] = np.linalg.solve(M[b], r[b, :, 0])
                except np.linalg.LinAlgError:
                    pass
    return [p if np.all(np.isfinite(p)) else None for p in phi]


def _prints_row1(phi: np.ndarray | None, truth: np.ndarray) -> bool:
    """Row 1 as printed: m = ∞ (1/m below 1e-12 of its truth) and a1, I11, I22, I33 printed 0.0."""
    if phi is None:
        return False
    return abs(phi[0]) <= 1e-12 * abs(truth[0]) and all(abs(phi[c]) < 0.05 for c in PRINTED_COLUMNS[1:])


def _first_full(ranks: list[int]) -> int | None:
    return next((k + 1 for k, r in enumerate(ranks) if r == 10), None)


def table2_checks(A_mc, y_mc, A_em, truth, classes, samples: int, rtol: float) -> list[tuple[dict, dict]]:
    """Checks and details of Table 2 and the short sequence for a batch of readings from their stacked
    noise-free regressors ``(B, rows, 10)`` (paper frame; trials in the order of :func:`table2_trials`)."""
    per, B, rows = 6 * samples, len(A_mc), len(classes)
    steps = [determined(A_mc[:, : k * per], rtol) for k in range(1, rows + 1)]
    ranks_em = np.array([determined(A_em[:, : k * per], rtol)[0] for k in range(1, rows + 1)]).T
    blocks = [A_mc[:, t * per : (t + 1) * per] for t in SHORT]
    short = np.array([determined(np.concatenate(blocks[:k], axis=1), rtol)[0] for k in range(1, len(SHORT) + 1)]).T
    solved = {v: _solve_rows(A_mc, y_mc, per, truth, classes, v) for v in SOLVES}
    out = []
    for b in range(B):
        det_rows = 0
        undetermined = []
        for k in range(rows):
            ours = [bool(steps[k][1][b, c]) for c in PRINTED_COLUMNS]
            det_rows += ours == [c == "right" for c in classes[k]]
            undetermined.append([p for p, o in zip(PRINTED, ours) if not o])
        solves = {v: solved[v][b] for v in SOLVES}
        best = max(SOLVES, key=lambda v: solves[v][0])
        ranks_mc = [int(steps[k][0][b]) for k in range(rows)]
        checks = {"table2_determined": det_rows / rows, "table2_solve": solves[best][0] / rows,
                  "table2_row1_printed": float(any(solves[v][1] for v in SOLVES)),
                  "both_methods_after_5": float(_first_full(ranks_mc) == 5 and _first_full(list(ranks_em[b])) == 5),
                  "short_sequence": float(_first_full(list(short[b])) == len(SHORT))}
        out.append((checks, {"ranks_MC": ranks_mc, "ranks_EM": ranks_em[b].tolist(), "short_ranks_MC": short[b].tolist(),
                             "undetermined_printed": undetermined, "best_solve": best,
                             "solve_rows_matched": {v: solves[v][0] for v in SOLVES},
                             "solve_classes": solves[best][2]}))
    return out


def _solve_rows(A, y, per: int, truth, classes, variant: str) -> list[tuple[int, bool, list]]:
    """For each of a stack of regressors ``A (B, rows, 10)``: the rows of Table 2 whose emulated solve prints the
    paper's classes, whether row 1 prints "m = ∞, zeros", and the classes printed."""
    phis = [normal_solves(A[:, : (k + 1) * per], y[:, : (k + 1) * per], variant) for k in range(len(classes))]
    out = []
    for b in range(len(A)):
        matched, printed, row1 = 0, [], False
        for k in range(len(classes)):
            phi = phis[k][b]
            solved = ["failed"] * 5 if phi is None else [printed_class(phi[c], truth[c]) for c in PRINTED_COLUMNS]
            matched += solved == classes[k]
            row1 = row1 or (k == 0 and _prints_row1(phi, truth))
            printed.append(solved)
        out.append((matched, row1, printed))
    return out


def three_axes(reading: Reading, table: LinkTable, joints: int = 5) -> tuple[float, bool]:
    """Whether the first ``joints`` joints turn the unknown body about three orthogonal axes and move its
    frame origin in both directions across the arm (straight pose); and whether one joint fewer already does."""
    g = geometry(reading, table).reshape(-1, 6)
    origins = np.cumsum(g[:, 3:], axis=0)
    p_u = origins[-1]

    def spans(k):
        axes = g[:k, :3]
        moves = np.cross(axes, p_u - origins[:k])
        transverse = moves - np.outer(moves @ ARM, ARM)  # the moves across the arm
        return np.linalg.matrix_rank(axes, 1e-9) == 3 and np.linalg.matrix_rank(transverse, 1e-9) == 2

    return float(spans(joints)), bool(spans(joints - 1))


def _batch_regressors(model: ReadingModel, table, batch, J):
    G = np.array([geometry(r, table) for r in batch])
    P = np.array([parameters(r, table) for r in batch])
    Jall = np.tile(J, (len(batch), 1))
    Gall, Pall = np.repeat(G, len(J), axis=0), np.repeat(P, len(J), axis=0)
    y = model.signals(Jall, Gall, Pall)
    return model.regressors(np.hstack([Jall, y]), Gall, Pall)


def screen(model: ReadingModel, table: LinkTable, readings: list[Reading], trials: list[TrialSpec], samples: int,
           rtol: float, classes, truth, progress: Progress) -> list[dict]:
    """The geometry checks of every reading (noise-free regressors at the trials' samples)."""
    n = table.joints
    t = interior_samples(0.0, trials[0].duration, samples)
    J = np.vstack([joint_rows(n, tr, t) for tr in trials])
    rows = 6 * len(J)
    out, axes_checks = [], {}
    for start in range(0, len(readings), 128):
        batch = readings[start : start + 128]
        reg = _batch_regressors(model, table, batch, J)
        T = np.array([paper_frame_map(r) for r in batch])
        A_mc, A_em = (reg[m][0].reshape(len(batch), rows, 10) @ T for m in ("MC", "EM"))
        y_mc = reg["MC"][1].reshape(len(batch), rows)
        for r, (checks, details) in zip(batch, table2_checks(A_mc, y_mc, A_em, truth, classes, samples, rtol)):
            key = (r.axes, r.roll_first, r.roll_com)  # what the geometry depends on
            if key not in axes_checks:
                axes_checks[key] = three_axes(r, table)
            checks["three_axes"], details["three_axes_by_joint_4"] = axes_checks[key]
            checks["convention"], checks["slender"] = convention(r, table), slender(r, table)
            out.append({"reading": r, "checks": checks, "details": details})
        progress.step(len(batch))
    return out


def _close(a, b) -> bool:
    """``np.allclose(a, b)`` of two vectors of the same length (its tolerances, its infinities and NaN), without
    NumPy's overhead on a 3-vector."""
    return all(x == y or (math.isfinite(y) and abs(x - y) <= 1e-8 + 1e-5 * abs(y))
               for x, y in zip(np.asarray(a, dtype=float).tolist(), np.asarray(b, dtype=float).tolist(), strict=True))


def convention(reading: Reading, table: LinkTable) -> float:
    """Fraction of the frame convention's three statements the reading keeps: the unknown body's frame is
    the convention's; its a(1) lies along that frame's first axis; every link's a_i lies along its own
    frame's first axis (zeros in a_i(2), a_i(3))."""
    first_u = reading.frame(table.joints)[:, 0]
    _, com, _ = _unknown(reading, table)
    links = all(_close(reading.along(j), reading.frame(j)[:, 0]) for j in range(1, table.joints + 1))
    return (float(reading.u_frame == "paper") + float(_close(com / np.linalg.norm(com), first_u)) +
            float(links)) / 3


def slender(reading: Reading, table: LinkTable) -> float:
    """Fraction of the links (1..n) whose smallest printed moment is about the direction they extend in
    (the direction of a_i), as a link's inertia says of its shape."""
    ok = 0
    for j in range(1, table.joints + 1):
        smallest = reading.frame(j)[:, int(np.argmin(table.moments[j]))]
        ok += abs(abs(smallest @ reading.along(j)) - 1) < 1e-12
    return float(ok / table.joints)


def start_poses(n: int, angles_deg=(-75, -45, -15, 15, 45, 75)) -> np.ndarray:
    """Bent start poses (deg) for the Fig. 5 task: joint 1 at 0 or 90, joints 2-4 from ``angles_deg``,
    joint 5 at 0, 45 or 90, the rest at 0."""
    rows = []
    for q1, q2, q3, q4, q5 in itertools.product((0, 90), angles_deg, angles_deg, angles_deg, (0, 45, 90)):
        rows.append([q1, q2, q3, q4, q5] + [0] * (n - 5))
    return np.array(rows, dtype=float)


def control_check(model: ReadingModel, table: LinkTable, reading: Reading, poses_deg: np.ndarray,
                  threshold: float) -> tuple[float, dict]:
    """The Fig. 5 task: with the true parameters the controller tracks "without error" only where it need
    not damp, so some start pose must give σ_min(J*) at least ``threshold`` (pass 1, else 0); the best
    pose and its σ_min."""
    sigma = model.smallest_singular_values(np.radians(poses_deg), geometry(reading, table), parameters(reading, table),
                                           hand_offset(reading, table))
    k = int(np.argmax(sigma))
    return float(sigma[k] >= threshold), {"start_deg": poses_deg[k].tolist(), "sigma_min": float(sigma[k])}


# --- trial settings: noise against the signals' peaks ---------------------------------------------


def noise_ratios(model: ReadingModel, table: LinkTable, reading: Reading, amplitude: float, duration: float,
                 sigma: dict, instants: int = 41) -> dict:
    """Each Table 3 sigma in percent of its signal's peak over the six straight-pose trials (the joint
    signals' peaks are the ramp's: A, A π / 2T, A π² / 2T²)."""
    n = table.joints
    t = np.linspace(0.0, duration, instants)
    J = np.vstack([joint_rows(n, TrialSpec(j, tuple([0.0] * n), amplitude, duration), t) for j in range(n)])
    y = np.abs(model.signals(J, geometry(reading, table), parameters(reading, table)))
    w = math.pi / duration
    peaks = {"q": amplitude, "qd": amplitude * w / 2, "qdd": amplitude * w * w / 2}
    for k, name in enumerate(("v_B", "w_B", "a_B", "alpha_B")):
        peaks[name] = float(y[:, 3 * k : 3 * k + 3].max())
    return {name: 100 * sigma[name] / peaks[name] for name in SOURCES}


def ratio_check(ratios: dict, band) -> float:
    return sum(band[0] <= r <= band[1] for r in ratios.values()) / len(ratios)


def best_setting(model, table, reading, amplitudes, durations, sigma, band, target: float) -> tuple[float, float, dict]:
    """The trial amplitude and duration that put the most sigmas in the band (ties: nearest ``target`` %
    in log)."""
    best = None
    for A in amplitudes:
        for T in durations:
            ratios = noise_ratios(model, table, reading, A, T, sigma)
            key = (ratio_check(ratios, band), -sum(abs(math.log(r / target)) for r in ratios.values()))
            if best is None or key > best[0]:
                best = (key, A, T, ratios)
    return best[1], best[2], best[3]


# --- Monte Carlo of the paper's procedure (six trials, polynomial fits, five samples each) -------------


@dataclass(frozen=True)
class Setting:
    """A reading's trials and noise: amplitude (rad), duration (s), the joints whose sensors are noisy
    (``driven`` or ``all``), the fit degree."""

    amplitude: float
    duration: float
    noise: str
    degree: int


def _column_sigmas(n: int, sigma: dict, noise: str, driven: int) -> np.ndarray:
    """The noise standard deviation of each measurement column of a trial driving joint ``driven``."""
    out = []
    for name in SOURCES:
        width = n if name in ("q", "qd", "qdd") else 3
        col = np.full(width, float(sigma.get(name, 0.0)))
        if width == n and noise == "driven":
            col[np.arange(n) != driven] = 0.0
        out.append(col)
    return np.concatenate(out)


class Sampled:
    """The six straight-pose trials of a reading and setting, recorded at ``rate_hz``, fitted and sampled:
    the noise-free fitted samples, and the factor of each trial's fitted-sample noise covariance."""

    def __init__(self, model: ReadingModel, table: LinkTable, reading: Reading, setting: Setting, rate_hz: float,
                 samples: int):
        self.model, self.n, self.reading, self.setting = model, table.joints, reading, setting
        self.g, self.p, self.L, self.fitted, self.T = _noise_free(model, table, reading, setting.amplitude,
                                                                  setting.duration, setting.degree, rate_hz, samples)

    def estimates(self, sigma: dict, draws: int, first_seed: int) -> dict:
        """φ (paper frame) per method and draw, ``(draws, 10)``, by least squares on the 30 fitted samples."""
        trials, samples, cols = self.fitted.shape
        sig = np.array([_column_sigmas(self.n, sigma, self.setting.noise, j) for j in range(trials)])
        rows = self.fitted + (self.L @ standard_normals(first_seed, draws, self.fitted.shape)) * sig[:, None, :]
        reg = self.model.regressors(rows.reshape(-1, cols), self.g, self.p)
        out = {}
        for method, (A, y) in reg.items():
            A = A.reshape(draws, -1, 10) @ self.T
            out[method] = least_squares(A, y.reshape(draws, -1))
        return out


@functools.lru_cache(maxsize=32)
def _noise_free(model: ReadingModel, table: LinkTable, reading: Reading, amplitude: float, duration: float,
                degree: int, rate_hz: float, samples: int) -> tuple:
    """What :class:`Sampled` holds: the geometry and parameters, the fitted-sample noise factor ``L``, the
    noise-free fitted samples ``(trials, samples, columns)`` and the paper-frame map; the same for either noise
    scope of a setting, made once (read only)."""
    n = table.joints
    g, p = geometry(reading, table), parameters(reading, table)
    t = np.arange(int(math.floor(duration * rate_hz + 1e-9)) + 1) / rate_hz
    W = fit_operator(t, degree, interior_samples(0.0, duration, samples))
    L = np.linalg.cholesky(W @ W.T)  # a fitted sample's noise: L z sigma, z standard normal
    fitted = []
    for j in range(n):
        J = joint_rows(n, TrialSpec(j, tuple([0.0] * n), amplitude, duration), t)
        fitted.append(W @ np.hstack([J, model.signals(J, g, p)]))
    out = g, p, L, np.array(fitted), paper_frame_map(reading)
    for a in out:
        a.flags.writeable = False
    return out


@functools.lru_cache(maxsize=4)
def standard_normals(first_seed: int, draws: int, shape: tuple) -> np.ndarray:
    """Draw ``d``'s standard normals of ``shape`` from ``np.random.default_rng([first_seed + d])``, stacked
    ``(draws, *shape)``: the same for every reading and setting, drawn once (read only)."""
    z = np.empty((draws, *shape))
    for d in range(draws):
        z[d] = np.random.default_rng([first_seed + d]).standard_normal(shape)
    z.flags.writeable = False
    return z


def least_squares(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares of a stack ``A (B, rows, 10)``, ``y (B, rows)`` with unit-norm columns (as the
    project's solve; full rank assumed, a rank-deficient draw gets its minimum-norm solution)."""
    norms = np.linalg.norm(A, axis=1, keepdims=True)
    norms = np.where(norms > 0, norms, 1.0)
    phi = np.linalg.pinv(A / norms, rcond=1e-12) @ y[..., None]
    return phi[..., 0] / norms[:, 0, :]


def printed_errors(phi: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Errors in percent of the five printed parameters ``(draws, 5)`` (the mass from 1/m)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        values = np.column_stack([1.0 / phi[:, 0], *(phi[:, c] for c in PRINTED_COLUMNS[1:])])
    true = np.array([1.0 / truth[0], *(truth[c] for c in PRINTED_COLUMNS[1:])])
    return 100 * (values - true) / np.abs(true)


def error_statistics(errors: np.ndarray) -> dict:
    """Per printed parameter: RMS, median |error|, 90th percentile |error| (percent)."""
    a = np.abs(errors)
    return {p: {"rms_percent": float(np.sqrt(np.mean(errors[:, k] ** 2))),
                "median_abs_percent": float(np.median(a[:, k])), "p90_abs_percent": float(np.percentile(a[:, k], 90))}
            for k, p in enumerate(PRINTED)}


def paper_errors(reference: dict, truth: np.ndarray) -> dict:
    """The paper's Table 3 draw: its errors in percent of the five printed parameters, per method."""
    t3 = reference["table3"]
    true = [1.0 / truth[0], *(truth[c] for c in PRINTED_COLUMNS[1:])]
    return {m: [100 * (t3[m][p] - v) / abs(v) for p, v in zip(PRINTED, true)] for m in ("MC", "EM")}


SIGNIFICANCE = 2.0  # standard errors: a Monte Carlo difference within this many is a tie (counted 0.5)


def _decided(value: float, error: float) -> float:
    """1 where ``value`` is positive by more than :data:`SIGNIFICANCE` standard errors ``error``, 0 where negative
    by as much, 0.5 (a tie: within the sampling error) otherwise."""
    if value > SIGNIFICANCE * error:
        return 1.0
    if value < -SIGNIFICANCE * error:
        return 0.0
    return 0.5


def compare_methods(errors: dict) -> dict:
    """Per printed parameter, MC against EM on the same draws: the mean of ``e_EM² - e_MC²`` (positive: MC's RMS
    error is the smaller), its standard error over the draws (paired: both estimates come from one draw's
    samples), and the verdict (1 MC better, 0 EM better, 0.5 a tie within :data:`SIGNIFICANCE` standard
    errors)."""
    d = errors["EM"] ** 2 - errors["MC"] ** 2
    mean, se = d.mean(axis=0), d.std(axis=0, ddof=1) / np.sqrt(len(d))
    return {p: {"mean_difference": float(mean[k]), "standard_error": float(se[k]),
                "mc_better": _decided(mean[k], se[k])} for k, p in enumerate(PRINTED)}


def typical_draw(errors: np.ndarray, paper: list, band) -> tuple[list, list]:
    """Per printed parameter, the percentile of the paper's |error| in our |error| distribution, its binomial
    standard error, and whether it lies in the central ``band`` (1 inside by more than :data:`SIGNIFICANCE`
    standard errors, 0 outside by as much, 0.5 within the sampling error of an edge)."""
    n = len(errors)
    values, verdicts = [], []
    for k in range(len(PRINTED)):
        p = float(np.mean(np.abs(errors[:, k]) < abs(paper[k])))
        se = 100 * np.sqrt(max(p, 1 / n) * max(1 - p, 1 / n) / n)
        inside = min(100 * p - band[0], band[1] - 100 * p)  # positive inside the band
        values.append((100 * p, float(se)))
        verdicts.append(_decided(inside, se))
    return values, verdicts


def monte_carlo_checks(sampled: Sampled, sigma: dict, draws: int, seed: int, truth, paper: dict,
                       band) -> tuple[dict, dict]:
    """The Monte Carlo checks of one candidate and its statistics: RMS, median and 90th percentile
    |error| per method, the MC-against-EM comparison per printed parameter (:func:`compare_methods`), and the
    percentile of the paper's draw in our |error| distribution with its standard error (:func:`typical_draw`).
    A difference within its sampling error is a tie, counted 0.5; ``ties`` counts them (each could move the
    check by half its weight either way: the score's ``score_range``)."""
    est = sampled.estimates(sigma, draws, seed)
    errors = {m: printed_errors(est[m], truth) for m in est}
    stats = {m: error_statistics(errors[m]) for m in errors}
    versus = compare_methods(errors)
    typical = {m: typical_draw(errors[m], paper[m], band) for m in errors}
    verdicts = [v for m in typical for v in typical[m][1]]
    checks = {"mc_better_than_em": float(np.mean([v["mc_better"] for v in versus.values()])),
              "paper_draw_typical": float(np.mean(verdicts))}
    ties = {"mc_better_than_em": [sum(v["mc_better"] == 0.5 for v in versus.values()), len(versus)],
            "paper_draw_typical": [sum(v == 0.5 for v in verdicts), len(verdicts)]}
    return checks, {"statistics": stats, "mc_against_em": versus, "ties": ties,
                    "paper_draw_percentile": {m: dict(zip(PRINTED, [v for v, _ in typical[m][0]])) for m in typical},
                    "paper_draw_percentile_error": {m: dict(zip(PRINTED, [e for _, e in typical[m][0]]))
                                                    for m in typical}}


def score_range(candidate: dict) -> list[float]:
    """The score if every tie went against it, and if every tie went for it (each tie is half a check's weight)."""
    spread = sum(0.5 * tied / count for tied, count in candidate.get("ties", {}).values())
    return [candidate["score"] - spread, candidate["score"] + spread]


def error_budget(sampled: Sampled, sigma: dict, draws: int, seed: int, truth) -> dict:
    """RMS error (percent) of each printed parameter per method with one noise source at a time (same
    seeds), and with none (what the fit alone costs)."""
    out = {}
    for source in ("none", *SOURCES):
        only = {k: (v if k == source else 0.0) for k, v in sigma.items()}
        est = sampled.estimates(only, draws if source != "none" else 1, seed)
        out[source] = {m: {p: s["rms_percent"] for p, s in error_statistics(printed_errors(est[m], truth)).items()}
                       for m in est}
    return out


# --- the study ------------------------------------------------------------------------------------


READING_KEYS = ("axes", "roll_first", "roll_com", "u_frame", "object_com")


def _reading(config: dict, block: str, n: int, where: str) -> tuple[Reading, Setting] | None:
    cur = config[block]
    if cur["axes"] is None:
        return None
    if len(cur["axes"]) != n or set(cur["axes"]) - set(AXES):
        raise ConfigError(f"{where} [{block}] key 'axes': expected {n} letters among x, y, z, got {cur['axes']!r}")
    return Reading(**{k: cur[k] for k in READING_KEYS}), Setting(cur["amplitude"], cur["duration"], cur["noise"],
                                                                 cur["degree"])


def _score(checks: dict) -> float:
    return float(sum(v for v in checks.values()))


def _describe(reading: Reading, setting: Setting | None = None) -> dict:
    out = {"name": reading.name, "axes": reading.axes, "reading": asdict(reading)}
    if setting is not None:
        out["trials"] = asdict(setting)
    return out


GEOMETRY_CHECKS = ("table2_determined", "table2_solve", "table2_row1_printed", "both_methods_after_5",
                   "short_sequence", "three_axes", "convention", "slender")
TRIAL_CHECKS = ("fig5_regular", "noise_ratios", "mc_better_than_em", "paper_draw_typical")


def conflicts(screened: list[dict]) -> list[dict]:
    """Pairs of geometry checks that some reading meets fully each but none meets together."""
    full = {c: {i for i, s in enumerate(screened) if s["checks"][c] >= 1.0} for c in GEOMETRY_CHECKS}
    out = []
    for i, a in enumerate(GEOMETRY_CHECKS):
        for b in GEOMETRY_CHECKS[i + 1 :]:
            if full[a] and full[b] and not full[a] & full[b]:
                out.append({"checks": [a, b], "readings_meeting": [len(full[a]), len(full[b])]})
    return out


def null_space_rows(screened: list[dict], rows=(1, 2, 3)) -> dict:
    """Among the readings whose MC rank first reaches 10 after joint 5: how often each set of printed
    parameters is undetermined after joints 2-4, and how many leave m or a1 undetermined in all three."""
    counts, mass = {}, []
    for s in screened:
        ranks = s["details"]["ranks_MC"]
        if _first_full(ranks) != 5:
            continue
        sets = [s["details"]["undetermined_printed"][k] for k in rows]
        key = " / ".join(", ".join(u) or "none" for u in sets)
        counts[key] = counts.get(key, 0) + 1
        if all("m" in u or "a1" in u for u in sets):
            mass.append({"name": s["reading"].name, **{k: s["checks"][k] for k in ("short_sequence", "three_axes")}})
    return {"readings": sum(counts.values()), "undetermined_after_joints_2_3_4": counts,
            "m_or_a1_undetermined_in_rows_2_4": mass}


def distinct(readings: list[Reading], table: LinkTable, keep: list[Reading]) -> list[Reading]:
    """The readings that differ physically (geometry, parameters or the unknown body's frame), the first
    of each kind kept (those of ``keep`` always: each stands for its kind)."""
    seen, out = set(), []
    for r in [*keep, *readings]:
        key = np.concatenate([geometry(r, table), parameters(r, table), paper_frame_map(r).ravel()]).round(12)
        key = key.tobytes()
        if key not in seen:
            seen.add(key)
            out.append(r)
    return out


def _changes(candidate: dict, reading: Reading, setting: Setting) -> int:
    """How many choices of a candidate differ from today's (ties go to the fewest changes)."""
    now = {**asdict(reading), **asdict(setting)}
    return sum(candidate["reading"].get(k, candidate["trials"].get(k)) != v for k, v in now.items()
               if k in candidate["reading"] or k in candidate["trials"])


def _top(model, table, screened: list[dict], named: dict, config: dict) -> list[dict]:
    """The best geometries for the Monte Carlo: the ``control_pool`` best by the geometry checks (ties keep
    the enumeration's order) get the Fig. 5 check, the ``readings`` best of them by both go on, and the
    named readings always."""
    mc, checks = config["monte_carlo"], config["checks"]
    ranked = sorted(screened, key=lambda s: -_score(s["checks"]))
    pool = ranked[: mc["control_pool"]]
    pool += [s for r, _ in named.values() for s in screened if s["reading"] == r and s not in pool]
    poses = start_poses(table.joints)
    out = []
    for s in pool:
        value, pose = control_check(model, table, s["reading"], poses, checks["control_sigma_min"])
        out.append({**s, "checks": {**s["checks"], "fig5_regular": value}, "details": {**s["details"], "fig5": pose}})
    out.sort(key=lambda s: -_score(s["checks"]))
    top = out[: mc["readings"]]
    return top + [s for r, _ in named.values() for s in out if s["reading"] == r and s not in top]


def _candidates(model, table, config, top, named: dict, sigma, reference, truth) -> list[dict]:
    """Every top geometry with its best trial setting (and a named reading also with its own), each noise
    scope and fit degree: the trial checks added to its geometry checks."""
    cfg, checks_cfg, mc = config["trials"], config["checks"], config["monte_carlo"]
    paper = paper_errors(reference, truth)
    target = float(reference["table3"]["noise_to_peak_percent"])
    progress = Progress(len(top), f"[{Path(config['_source']).stem}] Monte Carlo of the best readings")
    out = []
    for s in top:
        r = s["reading"]
        A, T, _ = best_setting(model, table, r, cfg["amplitudes"], cfg["durations"], sigma,
                               checks_cfg["noise_band_percent"], target)
        own = [(st.amplitude, st.duration, st.noise, st.degree) for rd, st in named.values() if rd == r]
        settings = [(A, T, noise, int(d)) for noise in mc["noise"] for d in mc["degrees"]] + own
        for amplitude, duration, noise, degree in dict.fromkeys(settings):
            setting = Setting(amplitude, duration, noise, degree)
            ratios = noise_ratios(model, table, r, amplitude, duration, sigma)
            sampled = Sampled(model, table, r, setting, cfg["rate_hz"], cfg["samples_per_trial"])
            checks, stats = monte_carlo_checks(sampled, sigma, mc["draws"], mc["first_seed"], truth, paper,
                                               checks_cfg["typical_band_percent"])
            all_checks = {**s["checks"], "noise_ratios": ratio_check(ratios, checks_cfg["noise_band_percent"]), **checks}
            candidate = {**_describe(r, setting), "checks": all_checks, "score": _score(all_checks),
                         "noise_to_peak_percent": ratios, "details": s["details"], **stats}
            out.append({**candidate, "score_range": score_range(candidate)})
        progress.step()
    return out


def mc_vs_em(model, table, config, readings: dict, sigma, truth, degree: int) -> dict:
    """RMS error per printed parameter of MC and EM over amplitude x duration x noise scope, per reading;
    which settings (if any) give MC the smaller error on most printed parameters."""
    sweep, cfg = config["mc_vs_em"], config["trials"]
    points = [(A, T, noise) for A in sweep["amplitudes"] for T in sweep["durations"] for noise in config["monte_carlo"]["noise"]]
    progress = Progress(len(points) * len(readings), f"[{Path(config['_source']).stem}] MC against EM")
    out = {}
    for label, reading in readings.items():
        rows = []
        for A, T, noise in points:
            setting = Setting(A, T, noise, degree)
            sampled = Sampled(model, table, reading, setting, cfg["rate_hz"], cfg["samples_per_trial"])
            est = sampled.estimates(sigma, sweep["draws"], config["monte_carlo"]["first_seed"])
            errors = {m: printed_errors(est[m], truth) for m in est}
            stats = {m: error_statistics(errors[m]) for m in est}
            fit = sampled.estimates({k: 0.0 for k in sigma}, 1, 0)  # no noise: what the fit alone costs
            versus = compare_methods(errors)
            better = [p for p in PRINTED if versus[p]["mc_better"] == 1.0]
            rows.append({"amplitude": A, "duration": T, "noise": noise, "mc_better_on": better,
                         "tied_on": [p for p in PRINTED if versus[p]["mc_better"] == 0.5],
                         "rms_percent": {m: {p: v["rms_percent"] for p, v in stats[m].items()} for m in stats},
                         "fit_only_percent": {m: dict(zip(PRINTED, np.abs(printed_errors(fit[m], truth))[0].tolist()))
                                              for m in fit},
                         "noise_to_peak_percent": noise_ratios(model, table, reading, A, T, sigma)})
            progress.step()
        wins = [r for r in rows if len(r["mc_better_on"]) > len(PRINTED) / 2]
        out[label] = {"reading": reading.name, "degree": degree, "points": rows, "mc_better_settings": len(wins),
                      "most_mc_wins": max(len(r["mc_better_on"]) for r in rows)}
    return out


@dataclass
class ReconstructionResult(StudyResult):
    """Readings of the paper's robot and trials scored against what the paper prints.

    ``candidates``: the Monte Carlo'd readings, best first, each with ``axes``, ``reading`` (every choice),
    ``trials`` (amplitude, duration, noise scope, fit degree), ``checks`` (name: a number in [0, 1], 1 =
    the paper's fact holds, fractions for per-row or per-signal facts), ``score`` (their sum),
    ``noise_to_peak_percent``, ``statistics`` (RMS, median and 90th percentile |error| per method and
    printed parameter), ``paper_draw_percentile`` and the noise-free ``details`` (ranks, undetermined
    printed parameters per Table 2 row, the emulated solve's classes). ``current``: the reading of the
    default robot file and trial configs, scored the same way; ``previous``: the reading used before
    (config ``[previous]``), or null; ``adopted``: the best candidate, with ``is_current``,
    ``better_than_current``, ``current_score`` (and the same for ``previous``).
    Each candidate also has ``score_range`` (ties either way), ``ties`` (per stochastic check: ties, comparisons),
    ``mc_against_em`` (per printed parameter: the mean paired difference of squared errors, its standard error,
    the verdict) and ``paper_draw_percentile_error``; ``adopted.runner_up``: the best other reading, the
    ``margin`` and whether it is ``within_sampling_error``.
    ``readings_enumerated``, ``meeting_fully`` (check: readings meeting it) and ``best_value`` (check: the
    best value any enumerated reading or candidate reaches); ``unmet``: checks no reading meets fully;
    ``conflicts``: pairs of geometry checks each met by some reading but never together;
    ``table2_null_space``: the undetermined printed parameters after joints 2-4 among readings first full
    after joint 5; ``paper_classes``: the paper's Table 2 per row and parameter (right, huge, other);
    ``mc_vs_em``: the sweep (per reading: adopted, current, previous); ``error_budget``: per noise source for
    the adopted, current and previous candidates.
    """

    readings_enumerated: int
    meeting_fully: dict
    best_value: dict
    unmet: list
    conflicts: list
    table2_null_space: dict
    paper_classes: list
    candidates: list
    current: dict
    previous: dict | None
    adopted: dict
    mc_vs_em: dict
    error_budget: dict
    checks: list
    title: str = series("")


def _best_values(screened: list[dict], candidates: list[dict]) -> tuple[dict, dict]:
    full = {c: sum(s["checks"][c] >= 1.0 for s in screened) for c in GEOMETRY_CHECKS}
    best = {c: max(s["checks"][c] for s in screened) for c in GEOMETRY_CHECKS}
    for c in TRIAL_CHECKS:
        full[c] = sum(k["checks"][c] >= 1.0 for k in candidates)
        best[c] = max(k["checks"][c] for k in candidates)
    return full, best


def _find(candidates: list[dict], reading: Reading, setting: Setting) -> dict:
    return next(c for c in candidates if c["reading"] == asdict(reading) and c["trials"] == asdict(setting))


def adoption_order(candidates: list[dict], changes) -> list[dict]:
    """The candidates best first: by score, except that those whose score range (:func:`score_range`) reaches the
    best one's are tied with it (their difference is within the Monte Carlo's sampling error), and among the tied
    the fewest ``changes`` (from the current reading and trials) goes first, then the higher score."""
    ranked = sorted(candidates, key=lambda c: (-round(c["score"], 9), changes(c)))
    if not ranked:
        return ranked
    low = ranked[0]["score_range"][0]
    tied = [c for c in ranked if c["score_range"][1] >= low - 1e-9]
    tied.sort(key=lambda c: (changes(c), -round(c["score"], 9)))
    return tied + [c for c in ranked if c not in tied]


def _closeness(candidates: list[dict]) -> dict:
    """How close the adoption is: the best reading other than the adopted one (its best candidate), the margin
    between their scores, and whether their score ranges (ties either way) overlap: then the Monte Carlo's
    sampling error could reverse the order."""
    best = candidates[0]
    other = max((c for c in candidates[1:] if c["reading"] != best["reading"]), key=lambda c: c["score"], default=None)
    if other is None:
        return {}
    return {"name": other["name"], "trials": other["trials"], "score": other["score"],
            "score_range": other["score_range"], "margin": best["score"] - other["score"],
            "within_sampling_error": bool(min(best["score_range"][0], best["score"]) <= other["score_range"][1]
                                          and other["score_range"][0] <= best["score_range"][1])}


def _adopted(candidates: list[dict], named: dict) -> dict:
    best = candidates[0]
    same = {k: v for k, v in best["trials"].items() if k != "degree"}
    out = {**best, "other_degrees": {str(c["trials"]["degree"]): c["checks"] for c in candidates
                                     if c["reading"] == best["reading"] and c is not best
                                     and {k: v for k, v in c["trials"].items() if k != "degree"} == same}}
    out["runner_up"] = _closeness(candidates)
    for label, (reading, setting) in named.items():
        other = _find(candidates, reading, setting)
        out[f"is_{label}"] = other is best
        out[f"better_than_{label}"] = best["score"] > other["score"]
        out[f"{label}_score"] = other["score"]
    return out


def run(config: dict) -> ReconstructionResult:
    where = config["_source"]
    reference = read_toml(config["reference"])
    table = link_table(reference, where)
    sigma = {k: float(v) for k, v in reference["table3"]["noise"].items()}
    named = {label: r for label in ("current", "previous") if (r := _reading(config, label, table.joints, where))}
    model = ReadingModel(table.joints)
    only = set(config["readings"]["only_axes"])
    bad = [a for a in sorted(only) if len(a) != table.joints or set(a) - set(AXES)]
    if bad:
        raise ConfigError(f"{where} [readings] key 'only_axes': {bad} are not joint axes ({table.joints} letters among "
                          f"{', '.join(AXES)} each, e.g. {'x' * table.joints!r})")
    cols = 3 * table.joints + 12
    per_draw = 8.0 * table.joints * config["trials"]["samples_per_trial"] * (cols + 2 * 66)  # rows and regressors
    for block in ("monte_carlo", "mc_vs_em"):
        draws = config[block]["draws"]
        check_memory(draws * per_draw, f"{draws:g} noise draws of {table.joints} trials", f"{where} [{block}] key "
                     "'draws'")
    samples = config["trials"]["rate_hz"] * max([*config["trials"]["durations"], *config["mc_vs_em"]["durations"],
                                                 config["current"]["duration"]]) + 2
    check_memory(8.0 * samples * (cols + 3 * config["trials"]["samples_per_trial"]), f"{samples:.3g} record instants "
                 "per trial (the fits)", f"{where} [trials] key 'rate_hz'")
    for block, keys in (("trials", ("amplitudes", "durations")), ("mc_vs_em", ("amplitudes", "durations")),
                        ("monte_carlo", ("noise", "degrees"))):
        for key in keys:
            if not config[block][key]:
                raise ConfigError(f"{where} [{block}] key '{key}': empty; give at least one value")
    readings = distinct([r for r in enumerate_readings(table.joints) if not only or r.axes in only], table,
                        [r for r, _ in named.values()])
    truth = truth_paper(table)
    classes = paper_classes(reference, truth)
    setting = named["current"][1]
    trials = table2_trials(table.joints, setting.amplitude, setting.duration, config["trials"]["short_turn_deg"])
    progress = Progress(len(readings), f"[{Path(where).stem}] noise-free checks of every reading")
    screened = screen(model, table, readings, trials, config["trials"]["samples_per_trial"],
                      config["checks"]["rank_rtol"], classes, truth, progress)
    candidates = _candidates(model, table, config, _top(model, table, screened, named, config), named, sigma,
                             reference, truth)
    candidates = adoption_order(candidates, lambda c: _changes(c, *named["current"]))
    adopted = _adopted(candidates, named)
    full, best = _best_values(screened, candidates)
    compared = {"adopted": (Reading(**adopted["reading"]), Setting(**adopted["trials"]))}
    compared.update({k: v for k, v in named.items() if v[0] != compared["adopted"][0]})  # the same reading once
    sweep = mc_vs_em(model, table, config, {k: r for k, (r, _) in compared.items()}, sigma, truth,
                     config["mc_vs_em"]["degree"] or setting.degree)
    budget = {label: error_budget(Sampled(model, table, r, st, config["trials"]["rate_hz"],
                                          config["trials"]["samples_per_trial"]),
                                  sigma, config["mc_vs_em"]["draws"], config["monte_carlo"]["first_seed"], truth)
              for label, (r, st) in compared.items()}
    named_candidates = {label: _find(candidates, r, st) for label, (r, st) in named.items()}
    shown = candidates[: config["monte_carlo"]["shown"]]
    shown += [c for c in named_candidates.values() if c not in shown]
    return ReconstructionResult(
        readings_enumerated=len(readings), meeting_fully=full, best_value=best,
        unmet=[c for c in (*GEOMETRY_CHECKS, *TRIAL_CHECKS) if best[c] < 1.0], conflicts=conflicts(screened),
        table2_null_space=null_space_rows(screened), paper_classes=classes, candidates=shown,
        current=named_candidates["current"], previous=named_candidates.get("previous"), adopted=adopted,
        mc_vs_em=sweep, error_budget=budget, checks=[*GEOMETRY_CHECKS, *TRIAL_CHECKS], title=config.get("title", ""))


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Headline numbers: the adopted and current scores, and the adopted candidate's checks."""
    out = {("score", "adopted"): summary["adopted"]["score"], ("score", "current"): summary["current"]["score"]}
    if summary["previous"] is not None:
        out[("score", "previous")] = summary["previous"]["score"]
    for name, value in summary["adopted"]["checks"].items():
        out[(name, "adopted")] = value
    return out
