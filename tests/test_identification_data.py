"""Identification data independent of the simulation: a dataset from plain records and noise sigmas
feeds every estimator (the paper's least squares, WLS / IV / GTLS, maximum likelihood)."""

import numpy as np
import pytest

from conftest import OBJECT

from framework.errors import IdentificationError
from framework.identification import (TABLE3_NOISE, IdentificationData, NoiseModel, Record, Regressors, Sampler,
                                      Sampling, Trial, add_noise, exact_record, least_squares, phi_of, run_trial)
from framework.identification import likelihood as lk
from framework.identification import regression as rg
from framework.inertia import BodyInertia

STRAIGHT = (0.0,) * 6
T = np.pi / 2
# the short sequence of Table 2 (rank 10 after its third motion), recorded at 200 Hz
SHORT = [Trial("joint 2", STRAIGHT, {"joint2": 1.0}, T), Trial("joint 5", STRAIGHT, {"joint5": 1.0}, T),
         Trial("joint 2 at 90", (0, 0, 0, 0, np.pi / 2, 0), {"joint2": 1.0}, T)]
PHI = phi_of(OBJECT["mass"], OBJECT["com"], OBJECT["inertia"])


@pytest.fixture(scope="module")
def logs(paper_loaded):
    """What a user's logs hold: per trial, the time and the signals (plain arrays), and the commanded motion."""
    records = [exact_record(run_trial(paper_loaded, trial, 200.0)) for trial in SHORT]
    plain = [Record(np.array(r.t), {k: np.array(v) for k, v in r.signals.items()}) for r in records]
    return plain, [trial.motion(paper_loaded) for trial in SHORT]


def test_every_estimator_reads_a_dataset_built_from_plain_records(paper, logs):
    records, motions = logs
    data = IdentificationData.from_records("link6", records, TABLE3_NOISE, names=[t.name for t in SHORT],
                                           motions=motions, truth=BodyInertia(**{k: OBJECT[k] for k in
                                                                                 ("mass", "com", "inertia")}))
    assert data.names == [t.name for t in SHORT] and data.noise.noisy and data.truth.mass == 105.0
    reg = Regressors(paper, "link6")
    scale = np.abs(PHI).max()
    for method in ("MC", "EM"):
        e = least_squares(reg, data, method, Sampler([r.t for r in records], Sampling(fit=False)))
        assert e.rank == 10 and np.abs(e.phi - PHI).max() < 1e-8 * scale
        setup = rg.prepare(reg, data, 15, 40)
        for estimator in (rg.weighted_all_samples, rg.instrumental_variables, rg.total_least_squares):
            assert np.abs(estimator(setup, data, method).phi - PHI).max() < 1e-5 * scale, estimator.__name__
    model = lk.SignalModel(paper, "link6")
    nominal = paper.inertial("link6")
    fit = lk.maximum_likelihood(model, lk.grids_of(data), data, lk.DATA["EM"],
                                lk.theta_of(nominal.mass, nominal.com, nominal.inertia))
    theta = data.truth.to_theta()
    assert fit.converged and fit.status == "converged" and np.abs(fit.theta - theta).max() < 1e-7 * np.abs(theta).max()


def test_a_draw_is_reproducible_and_carries_its_noise_model(logs):
    records, _ = logs
    data = IdentificationData.from_records("link6", records, TABLE3_NOISE)
    noise = NoiseModel({k: 2 * v for k, v in TABLE3_NOISE.items()})
    a, b = data.drawn(3, noise), data.drawn(3, noise)
    assert a.noise == noise and a.names == data.names
    for k, (x, y) in enumerate(zip(a.records, b.records)):
        expected = add_noise(records[k], noise.sigma, np.random.default_rng([3, k]))
        assert all(np.array_equal(x.signals[s], y.signals[s]) and np.array_equal(x.signals[s], expected.signals[s])
                   for s in x.signals)
    sub = a.subset([2, 0])
    assert sub.names == ["trial 3", "trial 1"] and sub.records[0] is a.records[2]


def test_bad_data_are_refused(paper, logs):
    records, _ = logs
    with pytest.raises(IdentificationError, match="unknown signal 'v_X'"):
        NoiseModel({"v_X": 0.1})
    with pytest.raises(IdentificationError, match="non-negative"):
        NoiseModel({"v_B": -0.1})
    with pytest.raises(IdentificationError, match="unique"):
        IdentificationData.from_records("link6", records[:2], TABLE3_NOISE, names=["a", "a"])
    short = Record(records[0].t, {**records[0].signals, "v_B": records[0].signals["v_B"][:-1]})
    with pytest.raises(IdentificationError, match="one row per instant"):
        IdentificationData.from_records("link6", [short], TABLE3_NOISE)
    data = IdentificationData.from_records("link5", records, TABLE3_NOISE)
    with pytest.raises(IdentificationError, match="the data identify 'link5'"):
        least_squares(Regressors(paper, "link6"), data, "MC", Sampler([r.t for r in records], Sampling(fit=False)))
    with pytest.raises(IdentificationError, match="commanded joint motion"):
        lk.grids_of(IdentificationData.from_records("link6", records, TABLE3_NOISE))
