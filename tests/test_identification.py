"""Identification: the MC and EM regressors, trials, sensors, estimation and identifiability."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import OBJECT, PLANAR_URDF

import framework as fw
from framework.errors import IdentificationError
from framework.identification import (PARAMETERS, PLANAR_PARAMETERS, PLANAR_ROWS, TABLE3_NOISE, Camera, Regressors,
                                      Trial, add_noise, exact_record, fit_operator, fit_record, interior_samples,
                                      phi_of, run_trial, solve)

STRAIGHT = (0.0,) * 6
T = np.pi / 2
PHI_TRUE = phi_of(OBJECT["mass"], OBJECT["com"], OBJECT["inertia"])

# a payload with a full inertia tensor and a mass centre off every axis, for the skewed robot's hand body
SKEW_PAYLOAD = dict(link="a4_link", mass=7.5, com=[0.12, -0.06, 0.09],
                    inertia=np.array([[0.42, 0.05, -0.03], [0.05, 0.35, 0.04], [-0.03, 0.04, 0.28]]))


@pytest.fixture(scope="module")
def paper_records(paper_loaded):
    """The six Table 2 trials, simulated once, as exact records at 1 kHz."""
    trials = [Trial(f"joint {j}", STRAIGHT, {f"joint{j}": 1.0}, T) for j in range(1, 7)]
    return [exact_record(run_trial(paper_loaded, tr, 1000.0)) for tr in trials]


def five_samples(record):
    index = np.searchsorted(record.t, interior_samples(record.t[0], record.t[-1], 5))
    return record.at(index).measurements()


def stacked(reg, records, method):
    return reg.stack(np.vstack([five_samples(r) for r in records]), method)


def close(phi, truth, rtol):
    """Each group (1/m; a; I) to ``rtol`` of its largest true entry."""
    groups = (slice(0, 1), slice(1, 4), slice(4, 10))
    return all(np.abs(phi[g] - truth[g]).max() <= rtol * np.abs(truth[g]).max() for g in groups)


@pytest.mark.parametrize("method", ["MC", "EM"])
def test_noise_free_recovers_all_ten_parameters_paper(paper, paper_records, method):
    reg = Regressors(paper, "link6")
    e = solve(*stacked(reg, paper_records, method), method)
    assert e.rank == 10 and all(e.determined.values()) and not e.problems
    assert close(e.phi, PHI_TRUE, 1e-8)
    assert e.mass == pytest.approx(105.0, rel=1e-8)


@pytest.fixture(scope="module")
def skewed_case(skewed):
    """The skewed tree robot with a full-inertia, off-axis payload, one-joint trials from a bent pose."""
    true = skewed.with_payload(**SKEW_PAYLOAD)
    q0 = tuple(np.radians([20, -35, 50, 10, 30, -20]))
    trials = [Trial(j, q0, {j: 0.8}, 1.2) for j in true.joint_names]
    trials.append(Trial("a1+a3", q0, {"a1": -0.6, "a3": 0.9}, 1.0))
    records = [exact_record(run_trial(true, tr, 500.0)) for tr in trials]
    return true, records


@pytest.mark.parametrize("method", ["MC", "EM"])
def test_noise_free_recovers_full_inertia_payload(skewed, skewed_case, method):
    true, records = skewed_case
    reg = Regressors(skewed, "a4_link")  # the file's own a4_link parameters are not the payload's
    e = solve(*stacked(reg, records, method), method)
    truth = phi_of(SKEW_PAYLOAD["mass"], SKEW_PAYLOAD["com"], SKEW_PAYLOAD["inertia"])
    assert e.rank == 10 and not e.problems
    assert close(e.phi, truth, 1e-8)


def test_regressors_reproduce_momentum_and_newton_euler_balances(skewed):
    """Evaluated on the true parameters, the regressors' residuals are exactly the system's momentum
    (MC) and the external wrench (EM), for states of any momentum and accelerations that need an
    external wrench: an identity checked against the simulator's own momentum and inverse dynamics."""
    true = skewed.with_payload(**SKEW_PAYLOAD)
    reg = Regressors(skewed, "a4_link")
    phi = phi_of(SKEW_PAYLOAD["mass"], SKEW_PAYLOAD["com"], SKEW_PAYLOAD["inertia"])
    u = skewed.description.body_index("a4_link")
    rng = np.random.default_rng(4)
    for seed in range(3):
        from conftest import random_state

        x = random_state(true, seed)
        nu_dot = rng.normal(size=6 + true.n)
        parts = true.split(x)
        R_B = Rotation.from_quat(parts["quat_B"]).as_matrix()
        acc_B, alpha_B = nu_dot[:3], nu_dot[3:6]
        measurement = np.concatenate([parts["q"], parts["qd"], nu_dot[6:], R_B.T @ parts["v_B"],
                                      R_B.T @ parts["w_B"], R_B.T @ acc_B, R_B.T @ alpha_B])
        A_mc, y_mc, A_em, y_em = reg.sample(measurement)
        R_all, p_all = true.link_poses(x)
        R_U, p_U = R_all[u], p_all[u]
        a_U = np.asarray(SKEW_PAYLOAD["com"])
        # MC: residual = [P / m; L about p_U - a x P], in Σ_U
        P, L = true.momentum(x)
        P_U, L_U = R_U.T @ P, R_U.T @ (L - np.cross(p_U, P))
        r = A_mc @ phi - y_mc
        assert np.linalg.norm(P) > 1.0
        assert np.allclose(r[:3], P_U / SKEW_PAYLOAD["mass"], atol=1e-11 * np.linalg.norm(P))
        assert np.allclose(r[3:], L_U - np.cross(a_U, P_U), atol=1e-11 * np.linalg.norm(L))
        # EM: residual = [F / m; N about p_U - a x F], F and N the external wrench the motion needs
        Q = true.inverse_dynamics(x, nu_dot)
        F, N_B = Q[:3], Q[3:6]  # force, and torque about the base origin
        N_pU = N_B + np.cross(parts["r_B"] - p_U, F)
        F_U, N_U = R_U.T @ F, R_U.T @ N_pU
        r = A_em @ phi - y_em
        assert np.linalg.norm(F) > 1.0
        assert np.allclose(r[:3], F_U / SKEW_PAYLOAD["mass"], atol=1e-10 * np.linalg.norm(F))
        assert np.allclose(r[3:], N_U - np.cross(a_U, F_U), atol=1e-10 * np.linalg.norm(N_pU))


def test_unknown_body_parameters_in_the_model_are_never_read(paper, paper_loaded, paper_records):
    meas = five_samples(paper_records[1])
    a = Regressors(paper, "link6").stack(meas, "MC")
    b = Regressors(paper_loaded, "link6").stack(meas, "MC")
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.fixture(scope="module")
def previous_records(previous_loaded):
    """The six Table 2 trials of the reading used before issue 15, as exact records at 1 kHz."""
    trials = [Trial(f"joint {j}", STRAIGHT, {f"joint{j}": 1.0}, T) for j in range(1, 7)]
    return [exact_record(run_trial(previous_loaded, tr, 1000.0)) for tr in trials]


def test_ranks_follow_the_physics_table2(previous, previous_records):
    """The reading used before issue 15 (R-P-P-P-Y-R, Σ_U aligned with the base), from the straight pose:
    * joint 1 rolls the whole arm about its own axis, through every mass centre: no point moves, only
      omega_x is excited, so the data fix a2, a3 (linear rows) and I11, I12, I13 (angular rows): rank 5;
    * joints 2-4 pitch the arm in the x-z plane: omega_z stays zero, so I33 alone is never excited: rank 9;
    * joint 5 (yaw) excites omega_z: rank 10, and joint 6 adds nothing new to the rank."""
    reg = Regressors(previous, "link6")
    expected_undetermined = [{"1/m", "a1", "I22", "I23", "I33"}, {"I33"}, {"I33"}, {"I33"}, set(), set()]
    for method in ("MC", "EM"):
        for k, undetermined in enumerate(expected_undetermined, start=1):
            e = solve(*stacked(reg, previous_records[:k], method), method)
            assert e.rank == 10 - len(undetermined), (method, k)
            assert {n for n, d in e.determined.items() if not d} == undetermined, (method, k)
    # the minimum-norm solution leaves an undetermined parameter at zero and gets the others right
    e = solve(*stacked(reg, previous_records[:4], "MC"), "MC")
    assert e.phi[PARAMETERS.index("I33")] == pytest.approx(0.0, abs=1e-9)
    assert e.mass == pytest.approx(105.0, rel=1e-7)
    assert e.undetermined == ["+1 I33"]


def test_short_sequence_reaches_full_rank_at_its_third_motion(paper, paper_loaded, paper_records):
    """Joint 2 then joint 5 (from straight) leave I11 undetermined: in both motions the roll rate of
    link 6 about its own axis stays zero; joint 2 with joint 5 turned 90 deg pitches link 6 about its
    x axis and completes the rank."""
    reg = Regressors(paper, "link6")
    third = exact_record(run_trial(paper_loaded, Trial("j5 at 90, j2", (0, 0, 0, 0, np.pi / 2, 0), {"joint2": 1.0}, T),
                                   1000.0))
    sequence = [paper_records[1], paper_records[4], third]
    ranks = [solve(*stacked(reg, sequence[:k], "MC"), "MC").rank for k in (1, 2, 3)]
    assert ranks == [7, 9, 10]
    e = solve(*stacked(reg, sequence[:2], "MC"), "MC")
    assert {n for n, d in e.determined.items() if not d} == {"I11"}
    assert close(solve(*stacked(reg, sequence, "EM"), "EM").phi, PHI_TRUE, 1e-8)


def test_rank_deficient_request_is_reported_not_presented_as_estimate(paper, paper_records):
    reg = Regressors(paper, "link6")
    e = solve(*stacked(reg, paper_records[:1], "MC"), "MC")
    assert not e.full_rank and any("rank 5 < 10" in p for p in e.problems)
    with pytest.raises(IdentificationError, match=r"determine only 5 of 10 parameters; undetermined: 1/m, a1, I22"):
        e.require_full_rank()


def test_noise_is_reproducible_and_fitting_helps(paper_records):
    record = paper_records[1]
    a = add_noise(record, TABLE3_NOISE, np.random.default_rng(7))
    b = add_noise(record, TABLE3_NOISE, np.random.default_rng(7))
    c = add_noise(record, TABLE3_NOISE, np.random.default_rng(8))
    assert all(np.array_equal(a.signals[k], b.signals[k]) for k in a.signals)
    assert not np.array_equal(a.signals["v_B"], c.signals["v_B"])
    # the noise has the standard deviations asked for
    for name, sigma in TABLE3_NOISE.items():
        assert np.std(a.signals[name] - record.signals[name]) == pytest.approx(sigma, rel=0.05)
    samples = interior_samples(record.t[0], record.t[-1], 5)
    fitted = fit_record(a, 7, samples)
    exact = record.at(np.searchsorted(record.t, samples))
    raw = a.at(np.searchsorted(record.t, samples))
    for name in TABLE3_NOISE:
        fit_err = np.sqrt(np.mean((fitted.signals[name] - exact.signals[name]) ** 2))
        raw_err = np.sqrt(np.mean((raw.signals[name] - exact.signals[name]) ** 2))
        assert fit_err < 0.3 * raw_err, name


def test_quantization():
    record = fw.identification.Record(np.linspace(0, 1, 11), {"q": np.linspace(0, 1, 11)[:, None] * 0.123})
    out = add_noise(record, {}, np.random.default_rng(0), {"q": 0.01})
    assert np.allclose(out.signals["q"] / 0.01, np.round(out.signals["q"] / 0.01))
    assert np.abs(out.signals["q"] - record.signals["q"]).max() <= 0.005 + 1e-15


def test_fit_operator_derivatives_are_exact_for_polynomials():
    t = np.linspace(0.3, 2.1, 200)
    y = 1 - 2 * t + 0.5 * t**3 - 0.1 * t**5
    ts = np.array([0.5, 1.0, 1.7])
    assert np.allclose(fit_operator(t, 5, ts, 0) @ y, 1 - 2 * ts + 0.5 * ts**3 - 0.1 * ts**5)
    assert np.allclose(fit_operator(t, 5, ts, 1) @ y, -2 + 1.5 * ts**2 - 0.5 * ts**4)
    assert np.allclose(fit_operator(t, 5, ts, 2) @ y, 3 * ts - 2 * ts**3)


def test_planar_camera_pipeline_without_noise():
    """The camera suite (pose -> fitted derivatives -> base-frame rates) recovers the planar four."""
    robot = fw.load_robot(PLANAR_URDF)
    trials = [Trial("j1", (0.0, 0.0), {"joint1": 1.0}, 2.0), Trial("j1 bent", (0.0, 1.0), {"joint1": 1.0}, 2.0),
              Trial("j2", (0.3, -1.2), {"joint2": 1.0}, 2.0)]
    camera = Camera(rate_hz=200.0, marker_sigma=0.0, encoder_step=0.0)
    rows = []
    for trial in trials:
        traj = run_trial(robot, trial, camera.rate_hz)
        ts = interior_samples(traj.t[0], traj.t[-1], 5)
        ops = [fit_operator(traj.t, 14, ts, d) for d in (0, 1, 2)]
        rows.append(camera.record(camera.observe(traj, None), ts, ops).measurements())
    reg = Regressors(robot, "link2")
    body = robot.inertial("link2")
    truth = phi_of(body.mass, body.com, body.inertia)
    for method in ("MC", "EM"):
        e = solve(*reg.stack(np.vstack(rows), method), method, PLANAR_PARAMETERS, PLANAR_ROWS)
        assert e.rank == 4 and not e.problems
        for name in PLANAR_PARAMETERS:
            k = PARAMETERS.index(name)
            assert abs(e.phi[k] - truth[k]) <= 1e-4 * max(abs(truth[k]), 0.2), (method, name)


def test_ill_posed_requests(paper, paper_loaded):
    with pytest.raises(IdentificationError, match="no joint named 'joint9'"):
        run_trial(paper_loaded, Trial("bad", STRAIGHT, {"joint9": 1.0}, T), 1000.0)
    with pytest.raises(IdentificationError, match="duration must be positive"):
        run_trial(paper_loaded, Trial("zero", STRAIGHT, {"joint2": 1.0}, 0.0), 1000.0)
    with pytest.raises(IdentificationError, match="the base is known"):
        Regressors(paper, "base")
    with pytest.raises(IdentificationError, match="no samples"):
        solve(np.zeros((0, 10)), np.zeros(0), "MC")
    reg = Regressors(paper, "link6")
    with pytest.raises(IdentificationError, match="NaN"):
        reg.stack(np.full((1, 30), np.nan), "MC")
