"""Logs written by an independent simulator (Pinocchio) for the skewed robot (axes along no frame axis) with a
full-inertia payload whose mass centre is off every axis: read as CSV files and identified by the records study
(least squares and maximum likelihood with the joint motion as a nuisance), noise-free to 1e-6 of each
parameter's scale; with noise, a few seeded draws against the bound with joint noise (the 200-draw check is
benchmarks/bench_logs.py)."""

import numpy as np
import pytest

from conftest import SKEWED_URDF
from helpers import require
from independent import PinocchioLogs
from test_identification import SKEW_PAYLOAD

from framework.identification import IdentificationData, Trial, add_noise, exact_record, run_trial
from framework.identification import likelihood as lk
from framework.identification import nuisance as nu
from framework.identification.logs import read_log, write_log
from framework.inertia import theta_of
from framework.runner import run_study

pin = require("pinocchio", "the independent simulator of the logs: pip install pin")

Q0 = tuple(np.radians([20, -35, 50, 10, 30, -20]))
RATE, DURATION = 400.0, 1.2
TRUTH = theta_of(SKEW_PAYLOAD["mass"], SKEW_PAYLOAD["com"], SKEW_PAYLOAD["inertia"])
SIGMA = {"q": 1e-3, "qd": 1e-2, "qdd": 1e-1, "v_B": 1e-3, "w_B": 1e-3, "a_B": 1e-2, "alpha_B": 1e-2}


def trials(robot):
    return [Trial(j, Q0, {j: 0.8}, DURATION) for j in robot.joint_names]


@pytest.fixture(scope="module")
def pinocchio_records(skewed):
    """Exact records of Pinocchio's dynamics, one per single-joint trial."""
    sim = PinocchioLogs(pin, SKEWED_URDF, "a4", SKEW_PAYLOAD)
    t = np.arange(int(DURATION * RATE) + 1) / RATE
    return [sim.record(skewed.joint_names, tr.motion(skewed), t) for tr in trials(skewed)]


def test_pinocchio_agrees_with_our_simulator(skewed, pinocchio_records):
    ours = exact_record(run_trial(skewed.with_payload(**SKEW_PAYLOAD), trials(skewed)[2], RATE))
    for name in ("v_B", "w_B", "a_B", "alpha_B"):
        theirs = pinocchio_records[2].signals[name]
        assert np.abs(ours.signals[name] - theirs).max() <= 1e-9 * np.abs(theirs).max(), name


RECORDS = f"""study = "records"
[robot]
urdf = "{SKEWED_URDF}"
[identify]
link = "a4_link"
[data]
records = ["logs/*.csv"]
[noise]
estimate = "none"
[noise.sigma]
{chr(10).join(f"{k} = {v}" for k, v in SIGMA.items())}
[preprocess]
fit = false
samples_per_trial = 40
[estimators]
use = ["paper", "ml"]
nodes = 24
[truth]
mass = {SKEW_PAYLOAD["mass"]}
com = {list(SKEW_PAYLOAD["com"])}
inertia = {SKEW_PAYLOAD["inertia"].ravel().tolist()}
"""


def test_noise_free_pinocchio_logs_give_every_parameter_to_1e6_of_its_scale(tmp_path, skewed, pinocchio_records):
    (tmp_path / "logs").mkdir()
    for k, rec in enumerate(pinocchio_records):
        write_log(tmp_path / "logs" / f"trial_{k + 1}.csv", rec, skewed.joint_names)
    (tmp_path / "records.toml").write_text(RECORDS)
    summary = run_study(tmp_path / "records.toml", tmp_path / "out", quiet=True, figures=False)
    for m in ("MC", "EM"):
        for name in ("paper", "ml"):
            e = summary["methods"][m]["estimators"][name]
            # the rank is against the noise the config states (these logs are exact): the paper's EM least squares
            # on 40 raw samples per trial, with qdd's sigma of 0.1, leaves some directions within that noise
            assert e["rank"] == 10 or (m, name) == ("EM", "paper"), (m, name)
            worst = max(abs(v) for v in e["error_percent"].values()) / 100
            assert worst < 1e-6, (m, name, worst)
        assert summary["methods"][m]["estimators"]["ml"]["status"] == "converged"


def test_a_few_noisy_pinocchio_draws_stay_near_the_bound_with_joint_noise(tmp_path, skewed, pinocchio_records):
    model = nu.JointSignalModel(skewed, "a4_link")
    channels = lk.DATA["MC"]
    exact = IdentificationData.from_records("a4_link", pinocchio_records, SIGMA)
    grids = nu.trials_of(exact, skewed.n, channels, nu.JOINT_CHANNELS, 24)
    joints = [np.array([tr.motion(skewed)(s)[0] for s in g.grid.nodes]) for tr, g in zip(trials(skewed), grids)]
    bound = nu.bound(model, grids, joints, TRUTH, SIGMA, channels, nu.JOINT_CHANNELS)
    known = lk.cramer_rao(lk.SignalModel(skewed, "a4_link"),
                          lk.grids_of(exact.__class__.from_records("a4_link", pinocchio_records, SIGMA,
                                                                   motions=[t.motion(skewed) for t in trials(skewed)])),
                          TRUTH, SIGMA, channels)
    assert np.all(bound.std >= known.std * (1 - 1e-9))  # estimating the joint motion never adds information
    errors, inside = [], []
    for seed in range(20):
        noisy = [add_noise(rec, SIGMA, np.random.default_rng([seed, k])) for k, rec in enumerate(pinocchio_records)]
        if seed == 0:  # the first draw through the CSV files: they read back as the same floats (17 digits), so
            # the other draws are fitted from the records themselves (the round trip cost a third of the test)
            paths = [write_log(tmp_path / f"d{seed}_{k}.csv", rec, skewed.joint_names) for k, rec in enumerate(noisy)]
            read = [read_log(p, skewed.joint_names).record for p in paths]
            for rec, back in zip(noisy, read):
                assert np.array_equal(back.t, rec.t) and set(back.signals) >= set(SIGMA)
                assert all(np.array_equal(back.signals[s], rec.signals[s]) for s in SIGMA)
            noisy = read
        data = IdentificationData.from_records("a4_link", noisy, SIGMA)
        fit = nu.maximum_likelihood(model, nu.trials_of(data, skewed.n, channels, nu.JOINT_CHANNELS, 24), data,
                                    channels, nu.JOINT_CHANNELS, TRUTH)
        assert fit.status == "converged"
        errors.append(fit.theta - TRUTH)
        inside.append(np.abs(fit.theta - TRUTH) <= 1.96 * np.sqrt(np.diag(fit.covariance)))
    ratio = np.sqrt(np.mean(np.square(errors), axis=0)) / bound.std
    assert ratio.max() < 1.6 and ratio.mean() < 1.25, ratio  # 20 draws: an RMS is known to about 16 %
    assert np.mean(inside) > 0.85
