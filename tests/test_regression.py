"""Estimators on every sample of the fitted records: weighted least squares, split-sample IV, GTLS."""

import numpy as np
import pytest

from conftest import PLANAR_URDF, ROOT

import framework as fw
from framework.identification import (PARAMETERS, PLANAR_PARAMETERS, PLANAR_ROWS, TABLE3_NOISE, IdentificationData,
                                      NoiseModel, Regressors, Trial, exact_record, fit_operator,
                                      interior_samples, least_squares, phi_of, run_trial)
from framework.identification import regression as rg
from framework.studies import load_config
from framework.studies.identification import Experiment, experiment_spec, physical_vector

ESTIMATORS = {"wls": rg.weighted_all_samples, "iv": rg.instrumental_variables, "tls": rg.total_least_squares}


@pytest.fixture(scope="module")
def exp250():
    """Table 3 of the reading used before issue 15 (paper6dof_rpppyr: the six one-joint trials of 1 rad in
    pi/2 s, Table 3 noise, degree 7) recorded at 250 Hz: the fitted noise is twice the 1 kHz one, so the
    errors-in-variables bias is large and cheap to see."""
    config = load_config(ROOT / "studies" / "alternatives" / "table3_rpppyr.toml")
    config["sensors"]["rate_hz"] = 250.0
    return Experiment(experiment_spec(config), label="test_regression")


def close(phi, truth, rtol):
    """Each group (1/m; a; I) to ``rtol`` of its largest true entry (as test_identification)."""
    groups = (slice(0, 1), slice(1, 4), slice(4, 10))
    return all(np.abs(phi[g] - truth[g]).max() <= rtol * np.abs(truth[g]).max() for g in groups)


def test_fit_plan_is_the_fit_operator(exp250):
    """The factored fit (all, even, odd samples) is sensors.fit_operator, and the leverage is its
    row sum of squares (the fitted-curve variance over sigma^2)."""
    rec = exp250.records[1][1]
    t_eval = np.linspace(rec.t[0], rec.t[-1], 37)
    setup = rg.prepare(exp250.regressors, exp250.data.subset([1]), 7, [t_eval])
    plan = setup.plans[0]
    values = rec.measurements() + np.random.default_rng(0).normal(size=rec.measurements().shape)
    for part, sel in (("all", slice(None)), ("even", slice(0, None, 2)), ("odd", slice(1, None, 2))):
        W = fit_operator(rec.t[sel], 7, t_eval)
        assert np.allclose(plan.fit(values, part), W @ values[sel], rtol=0, atol=1e-10 * np.abs(values).max())
        assert np.allclose(plan.leverage[part], np.sum(W**2, axis=1), rtol=1e-9)
    # each half has half the samples: about twice the variance of the full fit
    assert 1.8 < np.median(plan.leverage["even"] / plan.leverage["all"]) < 2.2


def test_draws_are_the_experiments_draws(exp250):
    """A draw of the estimators is the paper procedure's draw: fitted at the five interior samples,
    it gives exactly the rows the paper's least squares solves (same seed, same trial index streams)."""
    trials = [2, 4]
    noisy = exp250.draw(11).subset(trials)
    five = [interior_samples(exp250.records[k][1].t[0], exp250.records[k][1].t[-1], 5) for k in trials]
    setup = rg.prepare(exp250.regressors, exp250.data.subset(trials), 7, five)
    for plan, rec, k in zip(setup.plans, noisy.records, trials):
        rows = exp250.sampler.subset([k]).rows([exp250.draw(11).records[k]])
        assert np.allclose(plan.fit(rec.measurements()), rows, rtol=1e-9, atol=1e-9)
    # and the paper's least squares on those rows is what the experiment reports
    paper = least_squares(exp250.regressors, noisy, "MC", exp250.sampler.subset(trials))
    assert np.array_equal(paper.phi, exp250.estimate(trials, "MC", 11).phi)
    # both methods from one sampling of the records (as the estimators study): the same estimates
    both = exp250.least_squares_by_method(noisy, trials, ("MC", "EM"))
    assert all(np.array_equal(both[m].phi, exp250.estimate(trials, m, 11).phi) for m in ("MC", "EM"))


@pytest.mark.parametrize("method", ["MC", "EM"])
def test_regressor_jacobian_matches_central_differences(exp250, method):
    """The Jacobian of [A, -y] the estimators use (compiled with the regressors' expressions, both methods in
    one function, on many rows at once), contracted with [phi; 1], against central differences of the
    residual A phi - y of Regressors.sample, at a generic measurement (every joint moving, base turning) and
    parameter vector."""
    reg = exp250.regressors
    rng = np.random.default_rng(3)
    meas = exp250.records[1][1].measurements()[200] + rng.normal(0.0, 0.3, 30)
    phi = exp250.truth * (1 + 0.2 * rng.normal(size=10)) + 0.05 * rng.normal(size=10)
    rows = np.vstack([meas, exp250.records[2][1].measurements()[::50]])
    A_all, y_all, G_all = reg.regressor_jacobians(rows, method)
    columns = reg.jacobian_columns(method)
    assert G_all.shape == (len(rows), 66, len(columns)) and G_all.flags.c_contiguous
    offset = {"MC": 0, "EM": 2}[method]

    def residual(m):
        A, y = reg.sample(m)[offset : offset + 2]
        return A @ phi - y

    A0, y0 = reg.sample(meas)[offset : offset + 2]
    assert np.array_equal(A_all[0], A0) and np.array_equal(y_all[0], y0)
    J = np.zeros((6, len(meas)))
    J[:, columns] = np.einsum("k,kjc->jc", np.append(phi, 1.0), G_all[0].reshape(11, 6, -1))
    fd = np.empty_like(J)
    for c in range(len(meas)):
        h = 1e-5 * max(1.0, abs(meas[c]))
        step = np.zeros_like(meas)
        step[c] = h
        fd[:, c] = (residual(meas + step) - residual(meas - step)) / (2 * h)
    # entry by entry, relative to the entry (or to a thousandth of its row's largest): measured <= 6e-9;
    # the measurements outside the method's columns have no effect
    scale = np.maximum(np.abs(J), 1e-3 * np.abs(J).max(axis=1, keepdims=True))
    assert np.all(np.abs(J).max(axis=1) > 0) and np.all(np.abs(fd - J) <= 1e-6 * scale)
    both = reg.regressor_jacobians_by_method(rows)
    assert all(np.array_equal(a, b) for a, b in zip(reg.regressor_jacobians(rows, method), both[method]))


@pytest.fixture(scope="module")
def exact_setup(exp250):
    """Exact records of the six trials, fitted at degree 15 (the fit then costs < 1e-8), 60 instants
    per trial; the weights still come from Table 3's noise."""
    data = exp250.data.with_noise(NoiseModel(TABLE3_NOISE))
    return rg.prepare(exp250.regressors, data, 15, 60), data


@pytest.mark.parametrize("name", list(ESTIMATORS))
@pytest.mark.parametrize("method", ["MC", "EM"])
def test_noise_free_recovers_the_true_parameters(exp250, exact_setup, name, method):
    """Exact data: every estimator (weights, instruments and noise moments all computed from
    Table 3's sigma) gives the true ten parameters; measured error <= 6e-9 of each group's scale."""
    setup, data = exact_setup
    e = ESTIMATORS[name](setup, data, method)
    assert np.array_equal(rg.estimate_phis(setup, data, method, [name])[name], e.phi)  # exact data: solve's phi
    assert e.rank == 10 and all(e.determined.values()) and not e.problems
    assert close(e.phi, exp250.truth, 1e-6)
    assert e.mass == pytest.approx(105.0, rel=1e-6)


@pytest.mark.parametrize("trials, rank", [([0], 5), ([0, 1], 9)])
def test_rank_deficient_trials_are_reported_like_solve(exp250, exact_setup, trials, rank):
    """Too few trials: the rank and the determined parameters are those the paper procedure reports
    (solve on its five samples), and the determined parameters are still exact."""
    setup, data = exact_setup
    sub = rg.prepare(exp250.regressors, data.subset(trials), 15, 60)
    assert [p.leverage["all"].tolist() for p in sub.plans] == [setup.plans[k].leverage["all"].tolist() for k in trials]
    for method in ("MC", "EM"):
        paper = exp250.estimate(trials, method, None)
        assert paper.rank == rank
        for name, estimator in ESTIMATORS.items():
            e = estimator(sub, data.subset(trials), method)
            assert e.rank == rank and not e.full_rank, (method, name)
            assert e.determined == paper.determined, (method, name)
            for k, p in enumerate(PARAMETERS):
                if e.determined[p]:
                    assert abs(e.phi[k] - exp250.truth[k]) <= 1e-6 * max(abs(exp250.truth[k]), 1.0), (method, name, p)


def test_planar_subset_of_parameters_and_rows():
    """The planar four from the in-plane rows (parameters / rows as solve's), noise-free, block
    whitening restricted to those rows: exact."""
    robot = fw.load_robot(PLANAR_URDF)
    trials = [Trial("j1", (0.0, 0.0), {"joint1": 1.0}, 2.0), Trial("j1 bent", (0.0, 1.0), {"joint1": 1.0}, 2.0),
              Trial("j2", (0.3, -1.2), {"joint2": 1.0}, 2.0)]
    records = [exact_record(run_trial(robot, trial, 100.0)) for trial in trials]
    reg = Regressors(robot, "link2")
    body = robot.inertial("link2")
    truth = phi_of(body.mass, body.com, body.inertia)
    data = IdentificationData.from_records("link2", records, TABLE3_NOISE)
    setup = rg.prepare(reg, data, 15, 40)
    for method in ("MC", "EM"):
        for name, estimator in ESTIMATORS.items():
            e = estimator(setup, data, method, parameters=PLANAR_PARAMETERS, rows=PLANAR_ROWS)
            assert e.rank == 4 and not e.problems and e.estimated == PLANAR_PARAMETERS, (method, name)
            for p in PLANAR_PARAMETERS:
                k = PARAMETERS.index(p)
                assert abs(e.phi[k] - truth[k]) <= 1e-6 * max(abs(truth[k]), 0.2), (method, name, p)
            assert np.isnan(e.phi[[PARAMETERS.index(p) for p in PARAMETERS if p not in PLANAR_PARAMETERS]]).all()
            phi = rg.estimate_phis(setup, data, method, [name], parameters=PLANAR_PARAMETERS, rows=PLANAR_ROWS)[name]
            assert np.array_equal(phi, e.phi, equal_nan=True), (method, name)


def test_an_overall_sigma_scale_changes_nothing(exp250):
    """The weights are relative and TLS estimates the noise level: the same draw with every sigma
    of the setup tripled gives the same estimates."""
    noisy = exp250.draw(5).with_noise(NoiseModel(TABLE3_NOISE))
    tripled = noisy.with_noise(NoiseModel({k: 3 * v for k, v in TABLE3_NOISE.items()}))
    setup = rg.prepare(exp250.regressors, noisy, 7, 40)
    for name, estimator in ESTIMATORS.items():
        a, b = estimator(setup, noisy, "EM"), estimator(setup, tripled, "EM")
        assert np.allclose(a.phi, b.phi, rtol=1e-8, atol=0), name
        assert not np.allclose(a.phi, exp250.truth, rtol=1e-3)  # a real noisy estimate


def test_less_biased_than_the_paper_procedure(exp250):
    """Under Table 3 noise, over 30 draws (seeds 0-29) at 250 Hz (60 instants per trial), the mean
    error % (bias) of m and a1.

    Measured (MC m, MC a1, EM m, EM a1), mean +- standard error over the draws:

    * paper procedure (5 samples/trial, OLS): +65 +- 6, -125 +- 8, +23 +- 3, -49 +- 6
    * WLS on every sample (block whitening): +19 +- 1, -27 +- 2, +5.3 +- 0.5, -9.1 +- 0.8
    * split-sample IV: +0.6 +- 1.2, -0.2 +- 2.3, +0.1 +- 0.6, +0.0 +- 0.9
    * GTLS: +0.3 +- 1.1, +0.3 +- 2.0, +0.3 +- 0.5, -0.1 +- 0.8

    Asserted with wide margins: WLS at most 0.6 of the paper's bias, IV and GTLS at most 0.15 of
    it and below 5 % (the Monte Carlo's resolution is about 1-2 %).
    """
    trials = list(range(6))
    truth = physical_vector(exp250.truth)[[0, 1]]
    setup = rg.prepare(exp250.regressors, exp250.data, 7, 60)
    draws = [(exp250.draw(seed), {}) for seed in range(30)]  # each draw's data and what both methods share of it
    for method in ("MC", "EM"):
        errors = {name: [] for name in ["paper", *ESTIMATORS]}
        for seed, (data, cache) in enumerate(draws):
            errors["paper"].append(physical_vector(exp250.estimate(trials, method, seed).phi)[[0, 1]])
            together = rg.estimate_phis(setup, data, method, tuple(ESTIMATORS), cache)  # as the estimators study
            if seed == 0:  # each as it would be alone, and as estimate_all reports it
                reported = rg.estimate_all(setup, data, method)
                for name, estimator in ESTIMATORS.items():
                    alone = estimator(setup, data, method).phi
                    assert np.array_equal(together[name], alone) and np.array_equal(reported[name].phi, alone), \
                        (method, name)
            for name in ESTIMATORS:
                errors[name].append(physical_vector(together[name])[[0, 1]])
        bias = {name: 100 * (np.mean(v, axis=0) - truth) / truth for name, v in errors.items()}
        paper = np.abs(bias["paper"])
        assert np.all(paper > 15), (method, bias)  # the bias the estimators must remove is there
        assert np.all(np.abs(bias["wls"]) < 0.6 * paper), (method, bias)
        for name in ("iv", "tls"):
            assert np.all(np.abs(bias[name]) < 0.15 * paper), (method, name, bias)
            assert np.all(np.abs(bias[name]) < 5.0), (method, name, bias)
