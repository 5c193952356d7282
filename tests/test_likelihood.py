"""The likelihood of the base signals: model, Fisher information, Cramér-Rao bound, maximum likelihood,
and the excitation design built on them."""

import numpy as np
import pytest

from conftest import OBJECT

from framework.errors import IdentificationError
from framework.identification import TABLE3_NOISE, IdentificationData, Record, Trial, exact_record, run_trial
from framework.identification import likelihood as lk
from framework.identification.excitation import Limits, design
from framework.motion import CosineRamp, SineSeries

STRAIGHT = (0.0,) * 6
T = np.pi / 2
THETA = lk.theta_of(OBJECT["mass"], OBJECT["com"], OBJECT["inertia"])
# the short sequence of Table 2: rank 10 after its third motion
SHORT = [Trial("joint 2", STRAIGHT, {"joint2": 1.0}, T), Trial("joint 5", STRAIGHT, {"joint5": 1.0}, T),
         Trial("joint 2 at 90", (0, 0, 0, 0, np.pi / 2, 0), {"joint2": 1.0}, T)]


@pytest.fixture(scope="module")
def model(paper):
    return lk.SignalModel(paper, "link6")


@pytest.fixture(scope="module")
def short_case(paper_loaded):
    """The short sequence at 200 Hz: records and grids."""
    records = [exact_record(run_trial(paper_loaded, tr, 200.0)) for tr in SHORT]
    grids = [lk.TrialGrid.of(tr.motion(paper_loaded), rec.t, 40) for tr, rec in zip(SHORT, records)]
    return records, grids


def signals(record):
    return np.hstack([record.signals[c] for c in lk.CHANNELS])


def dataset(records, measured=None, sigma=TABLE3_NOISE):
    """The records as identification data of link 6, their base signals replaced by ``measured`` (per trial,
    (N, 12) in the layout of lk.CHANNELS) if given."""
    if measured is not None:
        records = [Record(r.t, {**r.signals, **{c: y[:, 3 * k : 3 * k + 3] for k, c in enumerate(lk.CHANNELS)}})
                   for r, y in zip(records, measured)]
    return IdentificationData.from_records("link6", records, sigma)


def joints(record):
    return np.hstack([record.signals[s] for s in ("q", "qd", "qdd")])


def test_model_equals_the_simulated_base_signals(model, short_case):
    """The zero-momentum algebra reproduces the integrated free-floating motion at every sample."""
    records, grids = short_case
    for rec, grid in zip(records, grids):
        y, _ = model(joints(rec), THETA)
        exact = signals(rec)
        assert np.abs(y - exact).max() < 1e-9 * np.abs(exact).max()
        (yn, _), = lk.predict(model, [grid], THETA)
        assert np.abs(grid.E @ yn - exact).max() < 1e-9 * np.abs(exact).max()  # the interpolation too


def test_model_jacobian_matches_finite_differences(model, short_case):
    rows = np.vstack([joints(r)[::40] for r in short_case[0]])
    _, J = model(rows, THETA)
    for k in range(10):
        h = 1e-6 * max(abs(THETA[k]), 1.0)
        up, down = THETA.copy(), THETA.copy()
        up[k] += h
        down[k] -= h
        fd = (model(rows, up)[0] - model(rows, down)[0]) / (2 * h)
        # central differences: truncation ~1e-12 relative, round-off ~1e-16 |y| / h ~ 1e-10
        assert np.abs(fd - J[:, :, k]).max() < 1e-6 * np.abs(J[:, :, k]).max() + 1e-9


def test_fisher_information_sums_every_record_instant(model, short_case):
    records, grids = short_case
    w = lk.weights(TABLE3_NOISE, lk.DATA["EM"])
    direct = sum(np.einsum("nak,nal->kl", J * w[None, :, None], J * w[None, :, None])
                 for J in (model(joints(r), THETA)[1] for r in records))
    F = lk.fisher_information(model, grids, THETA, w)
    assert np.abs(F - direct).max() < 1e-9 * np.abs(direct).max()


def test_bound_ranks_follow_the_physics(model, paper_loaded):
    """One trial of joint 1 (about the vertical axis of the straight arm) determines five parameters, as in
    Table 2; the undetermined ones get no bound."""
    trial = Trial("joint 1", STRAIGHT, {"joint1": 1.0}, T)
    rec = exact_record(run_trial(paper_loaded, trial, 200.0))
    b = lk.cramer_rao(model, [lk.TrialGrid.of(trial.motion(paper_loaded), rec.t, 40)], THETA, TABLE3_NOISE,
                      lk.DATA["EM"])
    assert b.rank == 5
    assert np.isnan(b.std[~np.array(list(b.determined.values()))]).all()
    assert np.isfinite(b.std[np.array(list(b.determined.values()))]).all() and b.undetermined


def test_maximum_likelihood_is_exact_without_noise(model, paper, short_case):
    records, grids = short_case
    nominal = paper.inertial("link6")
    start = lk.theta_of(nominal.mass, nominal.com, nominal.inertia)
    fit = lk.maximum_likelihood(model, grids, dataset(records), lk.DATA["EM"], start)
    assert fit.converged
    assert np.abs(fit.theta - THETA).max() < 1e-7 * np.abs(THETA).max()


def test_bound_matches_the_spread_of_maximum_likelihood(model, short_case):
    """Over 300 noise draws the ML estimate's standard deviation per parameter equals the bound within
    the sampling error: the relative standard error of a standard deviation from N draws is 1/sqrt(2N)
    (4.1 % for N = 300); we allow 4 of them (16 %), and a mean within 4 standard errors of the truth.
    At a fifth of Table 3's noise the estimate is in its asymptotic (efficient) regime."""
    records, grids = short_case
    sigma = {k: 0.2 * v for k, v in TABLE3_NOISE.items()}
    w = lk.weights(sigma, lk.DATA["EM"])
    rng = np.random.default_rng(7)
    draws = []
    for _ in range(300):
        measured = [signals(r) + rng.normal(size=(len(r.t), 12)) / np.where(w > 0, w, 1.0) for r in records]
        draws.append(lk.maximum_likelihood(model, grids, dataset(records, measured, sigma), lk.DATA["EM"], THETA).theta)
    draws = np.array(draws)
    bound = lk.cramer_rao(model, grids, THETA, sigma, lk.DATA["EM"])
    ratio = draws.std(axis=0, ddof=1) / bound.std
    assert np.all(np.abs(ratio - 1) < 4 / np.sqrt(2 * 300)), ratio
    assert np.all(np.abs(draws.mean(axis=0) - THETA) < 4 * bound.std / np.sqrt(300))


def test_weights_refuse_a_channel_without_noise():
    with pytest.raises(IdentificationError, match="positive standard deviation"):
        lk.weights({"v_B": 0.0, "w_B": 0.1}, lk.DATA["MC"])


def test_sine_series_is_rest_to_rest_and_contains_the_ramp():
    ramp = CosineRamp(0.3, 1.0, T)
    series = SineSeries(0.3, (np.pi / (2 * T),), T)
    for t in np.linspace(-0.1, T + 0.2, 17):
        assert np.allclose(ramp(t), series(t), atol=1e-14)
    s = SineSeries(-0.2, (0.3, -0.5, 0.2), 2.0)
    assert s(0.0)[1] == pytest.approx(0.0, abs=1e-15) and s(2.0)[1] == pytest.approx(0.0, abs=1e-14)
    t, h = 0.7, 1e-6
    assert (s(t + h)[0] - s(t - h)[0]) / (2 * h) == pytest.approx(s(t)[1], rel=1e-8)
    assert (s(t + h)[1] - s(t - h)[1]) / (2 * h) == pytest.approx(s(t)[2], rel=1e-7)


def test_design_keeps_the_limits_and_gains_information(model):
    """A small design: the motion (checked at 1 kHz, off the optimiser's grid) stays within the limits,
    and its information determinant beats the random start's."""
    limits = Limits(angle=0.8, rate=0.6, acceleration=1.5)
    kwargs = dict(trials=1, duration=3.0, harmonics=3, limits=limits, rate_hz=200.0)
    d = design(model, THETA, TABLE3_NOISE, lk.DATA["EM"], max_iter=40, **kwargs)
    start = design(model, THETA, TABLE3_NOISE, lk.DATA["EM"], max_iter=1, **kwargs)
    trial = d.trials[0]
    motion = trial.motion(model.robot)
    t = np.arange(3001) / 1000.0
    q, qd, qdd = (np.array(v) for v in zip(*[motion(s) for s in t]))
    tol = 1e-3
    assert np.abs(q).max() <= limits.angle + tol
    assert np.abs(qd).max() <= limits.rate + tol
    assert np.abs(qdd).max() <= limits.acceleration + tol
    assert np.abs(qd[0]).max() < 1e-12 and np.abs(qd[-1]).max() < 1e-12  # from rest, to rest
    assert d.objective < start.objective - 0.1  # -log det F / 10: at least a factor e^1 in det F


def test_design_keeps_a_torque_limit(model, paper_loaded):
    """The torques the designed motion needs (simulated on the true robot, at 1 kHz) stay within a limit
    set below what the design without one needs. (30 iterations: the limit pushed 5 % out on either side is
    caught, as at 40; at 25 the upper side was not, at 60 % of 40's CPU.)"""
    kwargs = dict(trials=1, duration=3.0, harmonics=3, rate_hz=200.0, max_iter=30)
    free = design(model, THETA, TABLE3_NOISE, lk.DATA["EM"], **kwargs)
    peak = np.abs(run_trial(paper_loaded, free.trials[0], 1000.0).tau).max()
    limit = 0.6 * peak
    held = design(model, THETA, TABLE3_NOISE, lk.DATA["EM"], limits=Limits(torque=(limit,)), **kwargs)
    assert np.abs(run_trial(paper_loaded, held.trials[0], 1000.0).tau).max() <= 1.01 * limit


@pytest.mark.parametrize("noise", [0.0, 1.0])
def test_maximum_likelihood_on_rank_deficient_data_stays_put(model, paper, short_case, noise):
    """Joints 2 and 5 from the straight pose leave I11 undetermined (rank 9): maximum likelihood recovers
    the nine determined parameters (exactly without noise, within the bound with it) and says the rank is
    9; with noise the estimate leaves the plane (a3 != 0), where I11 is weakly visible, and its error
    bar says the data do not pin it."""
    records, grids = short_case[0][:2], short_case[1][:2]
    bound = lk.cramer_rao(model, grids, THETA, TABLE3_NOISE, lk.DATA["EM"])
    assert bound.rank == 9 and bound.determined == {p: p != "I11" for p in lk.THETA}
    nominal = paper.inertial("link6")
    start = lk.theta_of(nominal.mass, nominal.com, nominal.inertia)
    w = lk.weights(TABLE3_NOISE, lk.DATA["EM"])
    rng = np.random.default_rng(3)
    measured = [signals(r) + noise * rng.normal(size=(len(r.t), 12)) / np.where(w > 0, w, 1.0) for r in records]
    fit = lk.maximum_likelihood(model, grids, dataset(records, measured), lk.DATA["EM"], start)
    assert fit.converged
    if noise == 0:
        assert fit.rank == 9
    else:  # noise puts the estimate off the plane, where I11 is weakly visible: its own error bar says so
        assert fit.rank == 9 or np.sqrt(fit.covariance[4, 4]) > 10 * lk.scales(THETA)[4]
    known = np.array(list(bound.determined.values()))
    tol = 1e-6 * np.abs(THETA[known]).max() if noise == 0 else 5 * bound.std[known]
    assert np.all(np.abs(fit.theta[known] - THETA[known]) < tol)
    assert np.all(np.isfinite(fit.theta)) and 0 < fit.theta[0] < 2 * THETA[0]
