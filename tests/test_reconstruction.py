"""The reconstruction study: readings of Table 1 on one model, their checks, the adopted reading and its files."""

import json
import math

import numpy as np
import pytest
from scipy.linalg import block_diag

from conftest import OBJECT, ROOT
from helpers import edit

from framework.config import read_toml
from framework.errors import ConfigError
from framework.identification.estimate import solve
from framework.identification.readings import (
    Reading,
    ReadingModel,
    geometry,
    hand_offset,
    paper_frame_map,
    parameters,
    urdf_text,
)
from framework.identification.regressors import Regressors
from framework.model import load_robot
from framework.report.paper import reconstruction as section
from framework.runner import run_study
from framework.studies import reconstruction as rc

REFERENCE = read_toml(ROOT / "studies" / "reference" / "paper.toml")
TABLE = rc.link_table(REFERENCE, "paper.toml")
CONFIG = read_toml(ROOT / "studies" / "reconstruction.toml")
CURRENT = Reading(**{k: CONFIG["current"][k] for k in rc.READING_KEYS})
PREVIOUS = Reading(**{k: CONFIG["previous"][k] for k in rc.READING_KEYS})


@pytest.fixture(scope="module")
def model():
    return ReadingModel(TABLE.joints)


def _robot(path):
    return load_robot(path).with_payload(OBJECT["link"], OBJECT["mass"], OBJECT["com"], OBJECT["inertia"])


@pytest.mark.parametrize("reading, urdf", [(CURRENT, "paper6dof.urdf"), (PREVIOUS, "paper6dof_rpppyr.urdf")])
def test_one_model_of_every_reading_matches_the_robot_files(model, reading, urdf):
    """The geometry-parametrised model gives the project's regressors and Jacobian of each robot file; the
    unknown body's paper frame only rotates each sample's equations (the rows) and the parameters (T)."""
    robot = _robot(ROOT / "studies" / "robots" / urdf)
    rng = np.random.default_rng(3)
    J = rng.normal(size=(12, 3 * TABLE.joints))
    g, p = geometry(reading, TABLE), parameters(reading, TABLE)
    meas = np.hstack([J, model.signals(J, g, p)])
    ours = model.regressors(meas, g, p)
    rows = block_diag(*([reading.u_rotation().T] * (2 * len(J))))
    reg = Regressors(robot, "link6")
    for method in ("MC", "EM"):
        A, y = reg.stack(meas, method)
        scale = np.abs(A).max()
        assert np.abs(A - rows @ ours[method][0] @ paper_frame_map(reading)).max() < 1e-12 * scale
        assert np.abs(y - rows @ ours[method][1]).max() < 1e-12 * np.abs(y).max()
    q = np.radians(CONFIG_START)
    sigma = np.linalg.svd(robot.generalized_jacobian(robot.rest_state(q)), compute_uv=False).min()
    assert model.smallest_singular_values(q[None], g, p, hand_offset(reading, TABLE))[0] == pytest.approx(sigma, 1e-9)


CONFIG_START = read_toml(ROOT / "studies" / "fig5.toml")["initial"]["q_deg"]


def _without_comment(text: str) -> str:
    return text[text.index("<robot"):].split(">", 1)[1]


def test_the_default_files_are_the_configs_current_reading():
    """studies/robots/paper6dof.urdf is urdf_text of [current]; table2/3's trials are [current]'s."""
    written = urdf_text(CURRENT, TABLE, "paper6dof", "x")
    assert _without_comment((ROOT / "studies" / "robots" / "paper6dof.urdf").read_text()) == _without_comment(written)
    cur = CONFIG["current"]
    for name in ("table2", "table3", "estimators", "noise_sweep", "excitation"):
        t = read_toml(ROOT / "studies" / f"{name}.toml")
        assert t["trial_defaults"]["amplitude"] == cur["amplitude"], name
        assert t["trial_defaults"]["duration"] == pytest.approx(cur["duration"]), name
        if name != "table2":
            assert t["preprocess"]["degree"] == cur["degree"], name
    assert read_toml(ROOT / "studies" / "table3.toml")["robot"]["payload"]["com"] == [TABLE.unknown[1], 0.0, 0.0]


def _second_draw(first_shape, shape):
    """The perturbation of ``y`` in normal_solve: the draws after those of ``A`` from the same seed."""
    rng = np.random.default_rng(0)
    rng.standard_normal(first_shape)
    return rng.standard_normal(shape)


def test_determined_parameters_and_the_papers_kind_of_solve():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(30, 10))
    A[:, 9] = 0.0  # I33 never excited
    A[:, 3] = A[:, 2]  # a2 and a3 only in a sum
    rank, det = rc.determined(A[None], 1e-9)
    assert rank[0] == 8 and not det[0, 9] and not det[0, 2] and not det[0, 3] and det[0, 0]
    A[:, 9] = 1e-20 * A[:, 0]  # round-off is not data
    assert not rc.determined(A[None], 1e-9)[1][0, 9]
    assert not solve(A, A @ np.ones(10), "MC").determined["I33"]
    assert rc.normal_solve(np.eye(3)[:, [0, 0, 1]], np.ones(3)) is None  # an exactly singular pivot fails
    # a stack solved at once: each the solve alone, singular, overflowing (inf - inf in the LU) and NaN ones
    # among the regular
    stack = rng.normal(size=(12, 30, 10))
    stack[1, :, 9] = 0.0
    stack[2] *= 1e160
    stack[3, 4, 2] = np.nan
    stack[5, :, 3] = np.inf
    y = rng.normal(size=(12, 30))
    for variant in rc.SOLVES:
        alone = []
        for a, b in zip(stack, y):
            A, v = (a * (1 + rc.PERTURBATION * np.random.default_rng(0).standard_normal(a.shape)),
                    b * (1 + rc.PERTURBATION * _second_draw(a.shape, b.shape))) if variant == "perturbed" else (a, b)
            dtype = np.float32 if variant == "float32" else np.float64
            A, v = A.astype(dtype), v.astype(dtype)
            with np.errstate(all="ignore"):
                try:
                    phi = np.linalg.solve(A.T @ A, A.T @ v).astype(float)
                except np.linalg.LinAlgError:
                    phi = None
            alone.append(phi if phi is not None and np.all(np.isfinite(phi)) else None)
        together = rc.normal_solves(stack, y, variant)
        assert [p is None for p in together] == [p is None for p in alone] and sum(p is None for p in alone) >= 4
        assert all(p is None or np.array_equal(p, q) for p, q in zip(together, alone)), variant
    assert rc.printed_class(105.0 * (1 + 1e-4), 105.0) == "right"
    assert rc.printed_class(-2e4, 0.72) == "huge" and rc.printed_class(2.11, 13.67) == "other"
    classes = rc.paper_classes(REFERENCE, rc.truth_paper(TABLE))
    assert classes[0] == ["other"] * 5 and classes[1] == ["huge"] * 4 + ["other"] and classes[4] == ["right"] * 5


def test_checks_of_the_previous_and_a_rolling_reading(model):
    """The previous reading: ranks 5, 9, 9, 9, 10, 10 (I33 undetermined after joints 2-4), the short sequence
    full at its third motion, three axes by joint 5, the convention broken on all three counts. Four rolls
    first: every printed parameter undetermined until joint 5, but the short sequence full at its second."""
    rolls = Reading("xxxxyx", "y", "arm", "paper", "first")
    trials = rc.table2_trials(TABLE.joints, 1.0, math.pi / 2, 90.0)
    truth = rc.truth_paper(TABLE)
    out = rc.screen(model, TABLE, [PREVIOUS, rolls, CURRENT], trials, 5, 1e-9, rc.paper_classes(REFERENCE, truth),
                    truth, rc.Progress(3, "test", quiet=True))
    prev, roll, cur = out
    # the adopted reading: joints 2-4 turn U about its third axis (joint 6's, y): the moment about z (I22) is left
    assert cur["details"]["ranks_MC"] == [5, 9, 9, 9, 10, 10] and cur["details"]["undetermined_printed"][1:4] == [["I22"]] * 3
    assert prev["details"]["ranks_MC"] == [5, 9, 9, 9, 10, 10]
    assert prev["details"]["undetermined_printed"][1:4] == [["I33"]] * 3
    assert prev["checks"]["short_sequence"] == 1 and prev["checks"]["three_axes"] == 1
    assert prev["checks"]["convention"] == 0 and prev["checks"]["slender"] == 1
    assert roll["details"]["undetermined_printed"][:4] == [list(rc.PRINTED)] * 4
    assert roll["checks"]["table2_determined"] == 1 and roll["checks"]["short_sequence"] == 0


def _small(tmp_path, **changes):
    text = edit((ROOT / "studies" / "reconstruction.toml").read_text(), '"reference/', f'"{ROOT}/studies/reference/')
    text = edit(text, "only_axes = []", 'only_axes = ["xyyyzy", "xyyyzx", "xxxxyx", "xzzzyy"]')
    for old, new in [("draws = 400", "draws = 12"), ("draws = 40", "draws = 6"), ("readings = 4", "readings = 2"),
                     ("amplitudes = [0.5, 1.0, 2.0, 3.0]", "amplitudes = [1.0, 2.0]"), *changes.items()]:
        text = edit(text, old, new)
    path = tmp_path / "reconstruction.toml"
    path.write_text(text)
    return path


def test_study_summary_keys_and_section(tmp_path):
    out = tmp_path / "rec"
    run_study(_small(tmp_path), out, quiet=True)
    for name in ("candidates.md", "facts.csv", "mc_vs_em.md", "error_budget.csv", "scores.png", "mc_vs_em.pdf"):
        assert (out / name).stat().st_size > 0, name
    s = json.loads((out / "summary.json").read_text())
    assert s["readings_enumerated"] >= 4
    for c in s["candidates"]:
        assert set(c) >= {"axes", "checks", "score", "trials", "reading"}
        assert set(c["checks"]) == set(s["checks"]) and all(0 <= v <= 1 for v in c["checks"].values())
        assert c["score"] == pytest.approx(sum(c["checks"].values()))
        low, high = c["score_range"]
        assert low <= c["score"] <= high
    best = max(c["score_range"][0] for c in s["candidates"])  # the best score's low end
    tied = [c for c in s["candidates"] if c["score_range"][1] >= best - 1e-9]
    assert s["candidates"][: len(tied)] == tied  # the tied first (fewest changes among them), then by score
    rest = [c["score"] for c in s["candidates"][len(tied):]]
    assert rest == sorted(rest, reverse=True)
    adopted = s["adopted"]
    assert adopted["name"] == s["candidates"][0]["name"] and adopted["score_range"][1] >= best - 1e-9
    assert adopted["better_than_previous"] == (adopted["score"] > s["previous"]["score"])
    assert s["unmet"] == [k for k in s["checks"] if s["best_value"][k] < 1]
    text = section.section({"reconstruction": s})
    assert f"{adopted['score']:.2f} against {s['previous']['score']:.2f}" in text
    s["adopted"] = {**adopted, "better_than_previous": False, "is_current": False}
    assert "(no better)" in section.section({"reconstruction": s})  # the verdict follows the numbers


def test_a_reading_of_the_wrong_length_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"\[current\] key 'axes': expected 6 letters among x, y, z, got 'xyz'"):
        run_study(_small(tmp_path, **{'axes = "xyyyzy"': 'axes = "xyz"'}), tmp_path / "out", quiet=True)


def test_a_monte_carlo_difference_within_its_sampling_error_is_a_tie():
    """The issue-21 case: a1's RMS error 23.36 % (MC) against 23.20 % (EM) over 200 draws is no evidence either
    way; a difference of many standard errors is."""
    from framework.studies.reconstruction import compare_methods, typical_draw

    rng = np.random.default_rng(0)
    common = rng.standard_t(3, size=(400, 5)) * 20  # heavy-tailed errors, as ours are
    errors = {"MC": common + rng.normal(size=(400, 5)), "EM": common + rng.normal(size=(400, 5))}
    errors["EM"][:, 0] *= 3  # m: EM clearly worse
    verdicts = {p: v["mc_better"] for p, v in compare_methods(errors).items()}
    assert verdicts["m"] == 1.0 and all(v == 0.5 for p, v in verdicts.items() if p != "m")
    a = np.abs(common)
    paper = [0.0, 1e9, np.percentile(a[:, 2], 50), np.percentile(a[:, 3], 95), np.percentile(a[:, 4], 96)]
    values, decided = typical_draw(common, paper, [5.0, 95.0])
    assert decided == [0.0, 0.0, 1.0, 0.5, 0.5]  # outside, outside, inside, at an edge, within 1 % of one
    assert [round(v) for v, _ in values] == [0, 100, 50, 95, 96] and values[3][1] == pytest.approx(
        100 * np.sqrt(0.95 * 0.05 / 400), rel=0.05)


def test_readings_tied_with_the_best_are_ordered_by_the_fewest_changes():
    from framework.studies.reconstruction import adoption_order

    cands = [{"name": "new", "score": 8.67, "score_range": [8.37, 8.97], "changes": 1},
             {"name": "current", "score": 8.52, "score_range": [8.22, 8.82], "changes": 0},
             {"name": "worse", "score": 8.0, "score_range": [8.0, 8.1], "changes": 0}]
    assert [c["name"] for c in adoption_order(cands, lambda c: c["changes"])] == ["current", "new", "worse"]
    cands[1].update(score=8.32, score_range=[8.3, 8.35])  # below the best one's low end: decided
    assert [c["name"] for c in adoption_order(cands, lambda c: c["changes"])] == ["new", "current", "worse"]
