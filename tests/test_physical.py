"""Physically consistent estimation: pseudo-inertia, log-Cholesky maps, nearest physical body, least squares."""

import itertools

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import OBJECT

import framework.identification.physical as physical
from framework.errors import ModelError
from framework.identification import Regressors, Trial, exact_record, interior_samples, phi_of, run_trial
from framework.identification.physical import (is_physical, log_cholesky, nearest_physical, phi_of_theta,
                                               physical_least_squares, pseudo_inertia, theta_of, theta_of_log_cholesky,
                                               theta_of_pseudo)
from framework.inertia import from_sharp, sharp
from framework.urdf import Inertial, check_inertial

GROUPS = (slice(0, 1), slice(1, 4), slice(4, 10))  # mass (or 1/m); mass centre; inertia


def rotation(rng):
    return Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()


def body(rng):
    """A random physical body: mass 0.1..300 kg, mass centre up to ~1 m, size 2 cm..1 m, any orientation."""
    m = np.exp(rng.uniform(np.log(0.1), np.log(300)))
    size = np.exp(rng.uniform(np.log(0.02), np.log(1.0)))
    c = rng.normal(size=3) * np.exp(rng.uniform(np.log(0.01), np.log(1.0)))
    sigma = rng.uniform(0.02, 1.0, 3)  # principal second moments about the mass centre, per m size^2
    R = rotation(rng)
    S = m * size**2 * R @ np.diag(sigma) @ R.T
    return theta_of(m, c, np.trace(S) * np.eye(3) - S)


def nonphysical(rng, kind):
    """A body that is not physical: a negative principal moment, or positive moments breaking the triangle."""
    if kind == "negative":
        moments = rng.uniform(0.1, 1.0, 3) * [-1, 1, 1]
    else:
        a, b = rng.uniform(0.1, 1.0, 2)
        moments = [a, b, (a + b) * rng.uniform(1.05, 2.0)]
    t = body(rng)
    R = rotation(rng)
    scale = np.abs(t[4:10]).max()
    t[4:10] = sharp(scale * R @ np.diag(moments) @ R.T)
    return t


def accepted(theta):
    """Whether the robot model accepts the body."""
    try:
        check_inertial(Inertial(theta[0], theta[1:4], from_sharp(theta[4:10])), "body")
        return True
    except ModelError:
        return False


def close(a, b, rtol):
    """Each group to ``rtol`` of its largest entry in ``b``."""
    return all(np.abs(a[g] - b[g]).max() <= rtol * max(np.abs(b[g]).max(), 1e-300) for g in GROUPS)


# --- coordinates ---------------------------------------------------------------------------------------

def test_log_cholesky_maps_are_inverse_and_every_z_is_physical():
    rng = np.random.default_rng(1)
    for _ in range(200):
        theta = body(rng)
        assert close(theta_of_log_cholesky(log_cholesky(theta)), theta, 1e-10)
        z = rng.normal(size=10)
        back = theta_of_log_cholesky(z)
        assert is_physical(back) and accepted(back)
        assert np.allclose(log_cholesky(back), z, rtol=0, atol=1e-9)
        # with a margin: inverse too, and every principal second moment is at least ~margin of their sum
        inner = theta_of_log_cholesky(z, 1e-3)
        assert close(theta_of_log_cholesky(log_cholesky(inner, 1e-3), 1e-3), inner, 1e-10)
        assert is_physical(inner, tol=0.99e-3)
    with pytest.raises(ValueError, match="not a physical body"):
        log_cholesky(nonphysical(rng, "triangle"))


def test_log_cholesky_inverse_map_works_on_casadi_symbols():
    rng = np.random.default_rng(2)
    for kind in (ca.SX, ca.MX):
        z, margin = kind.sym("z", 10), kind.sym("margin")
        f = ca.Function("theta", [z, margin], [theta_of_log_cholesky(z, margin)])
        for _ in range(5):
            zv, mv = rng.normal(size=10), rng.uniform(0, 1e-2)
            assert np.allclose(f(zv, mv).full().ravel(), theta_of_log_cholesky(zv, mv), rtol=1e-14, atol=0)


def test_pseudo_inertia_is_positive_definite_exactly_when_check_inertial_accepts():
    rng = np.random.default_rng(3)
    counts = {True: 0, False: 0}
    for k in range(300):
        theta = body(rng) if k % 3 == 0 else nonphysical(rng, ("negative", "triangle")[k % 3 - 1])
        if k % 10 == 0:
            theta[0] = -theta[0]  # a negative mass
        J = pseudo_inertia(theta)
        pd = bool(np.linalg.eigvalsh(J).min() > 0)
        assert pd == accepted(theta) == is_physical(theta), theta
        counts[pd] += 1
        assert close(theta_of_pseudo(J), theta, 1e-10)
    assert counts[True] >= 80 and counts[False] >= 150


# --- nearest physical body ------------------------------------------------------------------------------

def random_metric(rng, rank=10):
    B = rng.normal(size=(rank, 10)) * np.exp(rng.uniform(-2, 2, 10))
    return B.T @ B


@pytest.mark.parametrize("space", ["theta", "phi"])
def test_a_physical_target_is_returned_unchanged(space):
    rng = np.random.default_rng(4)
    for _ in range(20):
        theta = body(rng)
        target = theta if space == "theta" else phi_of_theta(theta)
        fit = nearest_physical(target, random_metric(rng), space=space)
        assert close(fit.theta, theta, 1e-8) and not fit.active
        assert fit.objective <= 1e-16 * np.abs(target).max() ** 2 and fit.undetermined == []


def exact_frobenius_projection(target):
    """The nearest physical body to ``target`` in ``|dm|^2 + |dc|^2 + |dI|_F^2`` (theta space), in closed form:
    m and c stay (a positive mass is kept), and the inertia's second moment Sigma = tr(I)/2 1 - I moves to the
    PSD matrix with the same eigenvectors whose eigenvalues solve min (sum d)^2 + |d|^2 s.t. tau + d >= 0
    (|dI|_F^2 = tr(dSigma)^2 + |dSigma|_F^2 is unitarily invariant). The little QP is solved by trying every
    active set."""
    I = from_sharp(target[4:10])
    tau, V = np.linalg.eigh(0.5 * np.trace(I) * np.eye(3) - I)
    best = None
    for zero in itertools.product([False, True], repeat=3):
        zero = np.array(zero)
        d = np.where(zero, -tau, tau[zero].sum() / (1 + (~zero).sum()))
        if np.all(tau + d >= -1e-15):
            value = d.sum() ** 2 + d @ d
            if best is None or value < best[0]:
                best = (value, tau + d)
    S = V @ np.diag(np.maximum(best[1], 0)) @ V.T
    return theta_of(target[0], target[1:4], np.trace(S) * np.eye(3) - S)


FROBENIUS = np.diag([1.0, 1, 1, 1, 1, 2, 2, 1, 2, 1])  # |dI|_F^2 on I# = (I11, I12, I13, I22, I23, I33)


@pytest.mark.parametrize("margin, rtol", [(1e-6, 1e-5), (1e-8, 1e-7)])
def test_nearest_physical_is_the_exact_projection(margin, rtol):
    rng = np.random.default_rng(5)
    for k in range(12):
        target = nonphysical(rng, ("negative", "triangle")[k % 2])
        fit = nearest_physical(target, FROBENIUS, margin=margin)
        exact = exact_frobenius_projection(target)
        assert fit.active and is_physical(fit.theta) and accepted(fit.theta)
        scale = np.abs(target[4:10]).max()
        assert np.abs(fit.theta - exact).max() <= rtol * scale, (fit.theta - exact, fit.status)
        best = (exact - target) @ FROBENIUS @ (exact - target)
        assert best * (1 - 1e-12) <= fit.objective <= best * (1 + 10 * rtol)


@pytest.mark.parametrize("space", ["theta", "phi"])
def test_nearest_physical_satisfies_the_optimality_conditions(space):
    """The physical bodies are convex in theta and in phi, so v* is optimal iff grad f(v*) . (v - v*) >= 0 for
    every physical v (the variational inequality, i.e. KKT). Checked against physical points near v* (z
    perturbed) and far from it (random bodies), which must also have no smaller objective."""
    rng = np.random.default_rng(6)
    for k in range(6):
        theta_t = nonphysical(rng, ("negative", "triangle")[k % 2])
        target = theta_t if space == "theta" else phi_of_theta(theta_t)
        metric = np.eye(10) if k < 3 else random_metric(rng)
        metric[0, 1:] = metric[1:, 0] = 0.0  # else the infimum may be at m = 0 or 1/m = 0, which no body attains
        fit = nearest_physical(target, metric, space=space)
        assert fit.active and is_physical(fit.theta)
        v = fit.theta if space == "theta" else fit.phi
        grad = 2 * metric @ (v - target)
        z = log_cholesky(fit.theta)
        samples = [theta_of_log_cholesky(z + 0.05 * rng.normal(size=10)) for _ in range(100)]
        samples += [body(rng) for _ in range(100)]
        for theta in samples:
            x = theta if space == "theta" else phi_of_theta(theta)
            assert grad @ (x - v) >= -1e-4 * np.linalg.norm(grad) * np.linalg.norm(x - v)
            assert (x - target) @ metric @ (x - target) >= fit.objective * (1 - 1e-6)


# --- least squares ----------------------------------------------------------------------------------------

def regressor(rng, phi, rows=60, rank=10):
    """A random regressor of ``rank`` whose columns are scaled like a real one's: each parameter contributes
    comparably."""
    magnitude = np.array([abs(phi[0])] + [np.abs(phi[g]).max() for g in (slice(1, 4),) * 3 + (slice(4, 10),) * 6])
    return rng.normal(size=(rows, rank)) @ rng.normal(size=(rank, 10)) / magnitude


def test_least_squares_recovers_a_body_from_noise_free_data():
    rng = np.random.default_rng(7)
    for _ in range(10):
        phi = phi_of_theta(body(rng))
        A = regressor(rng, phi)
        fit = physical_least_squares(A, A @ phi)
        assert close(fit.phi, phi, 1e-8) and not fit.active and fit.undetermined == []
        assert np.abs(fit.residual).max() <= 1e-10 * np.abs(A @ phi).max()


def test_least_squares_with_i33_undetermined_says_the_prior_chose_it():
    rng = np.random.default_rng(8)
    for _ in range(5):
        phi = phi_of_theta(body(rng))
        A = regressor(rng, phi)
        A[:, 9] = 0.0  # no row involves I33
        fit = physical_least_squares(A, A @ phi)
        assert is_physical(fit.theta) and accepted(fit.theta)
        assert fit.undetermined == ["+1 I33"]
        assert "from_prior" in fit.flags  # the prior chose I33, not the data
        # the data fix the other nine; I33 only had to make the body physical
        assert close(fit.phi[:9], phi[:9], 1e-8)
        I11, I22 = fit.phi[4], fit.phi[7]
        assert fit.phi[9] >= abs(I11 - I22) * (1 - 1e-9)
        # a prior supplies I33 exactly when the data say nothing about it
        prior = phi.copy()
        prior[9] *= 1.1
        fit = physical_least_squares(A, A @ phi, prior=prior)
        assert not fit.active and close(fit.phi, prior, 1e-8) and fit.undetermined == ["+1 I33"]


def test_least_squares_on_the_paper_robot_table2_joints_1_to_4(previous, previous_loaded):
    """Table 2 of the reading used before issue 15: after joints 1-4 (from straight) only I33 is undetermined; the minimum-norm I33 = 0 is not a
    physical body, the physical estimate keeps the nine determined parameters and makes I33 physical."""
    reg = Regressors(previous, "link6")
    rows = []
    for j in range(1, 5):
        record = exact_record(run_trial(previous_loaded, Trial(f"joint {j}", (0.0,) * 6, {f"joint{j}": 1.0}, np.pi / 2),
                                        1000.0))
        rows.append(record.at(np.searchsorted(record.t, interior_samples(record.t[0], record.t[-1], 5))).measurements())
    A, y = reg.stack(np.vstack(rows), "MC")
    truth = phi_of(OBJECT["mass"], OBJECT["com"], OBJECT["inertia"])
    fit = physical_least_squares(A, y)
    assert fit.active and fit.undetermined == ["+1 I33"] and is_physical(fit.theta) and accepted(fit.theta)
    assert np.abs(fit.phi[:9] - truth[:9]).max() <= 1e-6 * np.abs(truth).max()
    assert fit.phi[9] == pytest.approx(13.22 - 10.22, rel=1e-4)  # the smallest physical I33: the triangle's edge


def test_never_nan_never_unphysical_on_random_rank_deficient_noisy_problems():
    rng = np.random.default_rng(9)
    active = 0
    for k in range(50):
        phi = phi_of_theta(body(rng))
        rank = int(rng.integers(3, 11))
        if k % 2:  # rank-deficient mixtures of the parameters
            A = regressor(rng, phi, rank=rank)
        else:  # parameters no row involves
            A = regressor(rng, phi)
            A[:, rng.permutation(10)[: 10 - rank]] = 0.0
        y = A @ phi
        y = y + rng.normal(size=y.shape) * np.abs(y).max() * rng.choice([0.0, 0.01, 0.3, 3.0])
        prior = phi_of_theta(body(rng)) if k % 5 == 0 else None
        fit = physical_least_squares(A, y, prior=prior)
        assert np.all(np.isfinite(fit.theta)) and np.all(np.isfinite(fit.phi)) and np.isfinite(fit.objective)
        assert is_physical(fit.theta) and accepted(fit.theta), (fit.flags, fit.status)
        assert len(fit.undetermined) == 10 - rank
        if prior is None and fit.active:  # then IPOPT started at the prior, and the estimate fits no worse
            start = phi_of_theta(fit.start)
            assert np.sum((A @ fit.phi - y) ** 2) <= np.sum((A @ start - y) ** 2) * (1 + 1e-9) + 1e-20
        active += fit.active
    assert active >= 15


@pytest.mark.parametrize("space, word", [("theta", "zero"), ("phi", "infinity")])
def test_a_mass_of_the_wrong_sign_is_held_at_a_bound_and_said(space, word):
    """m < 0 (theta) or 1/m < 0 (phi) with an identity metric: the infimum is at m = 0 or 1/m = 0, which no
    body attains; the estimate holds the mass at its bound, keeps everything else, and says so."""
    rng = np.random.default_rng(12)
    theta = body(rng)
    target = theta.copy() if space == "theta" else phi_of_theta(theta)
    target[0] = -target[0]
    fit = nearest_physical(target, np.eye(10), space=space)
    assert fit.active and is_physical(fit.theta) and accepted(fit.theta)
    assert fit.mass == pytest.approx(theta[0] * (1e-6 if word == "zero" else 1e6), rel=1e-6)
    assert np.allclose(fit.theta[1:], theta[1:], rtol=0, atol=1e-12 * np.abs(theta).max())
    assert "mass_at_bound" in fit.flags  # the mass went to zero or infinity, held at the box's bound


def test_the_barrier_method_agrees_with_ipopt():
    """The compiled barrier method (what solves first) and IPOPT (the fallback) find the same body, in both
    spaces: the barrier's objective is never worse, and the two differ only as IPOPT's objective is above the
    barrier's (the objective is a quadratic over a convex set: f(v) - f(v*) >= |v - v*|^2 in the metric for
    every physical v). A rank-deficient metric goes to IPOPT (its proximal steps)."""
    rng = np.random.default_rng(13)
    for k in range(12):
        space = ("theta", "phi")[k % 2]
        theta_t = nonphysical(rng, ("negative", "triangle")[k % 3 % 2])
        target = theta_t if space == "theta" else phi_of_theta(theta_t)
        metric = random_metric(rng, rank=10 if k < 8 else 8)
        pb = physical._problem(target, metric, space, None, 1e-6, 1e-12, 1e-9)
        starts = [pb.neighbour]
        barrier, ipopt = physical._search(pb, starts), physical._ipopt_search(pb, starts)
        assert (barrier[2] == physical.BARRIER) == (k < 8), barrier[2]

        def objective(v):
            return (v - pb.t) @ pb.M @ (v - pb.t)
        f_barrier, f_ipopt = objective(barrier[0]), objective(ipopt[0])
        assert f_barrier <= f_ipopt * (1 + 1e-7) + 1e-14
        if k < 8:  # a unique optimum
            d = barrier[0] - ipopt[0]
            assert d @ pb.M @ d <= max(f_ipopt - f_barrier, 0.0) + 1e-7 * f_ipopt


def test_a_failed_solve_falls_back_to_the_physical_start(monkeypatch):
    rng = np.random.default_rng(10)
    target = nonphysical(rng, "negative")
    real = physical._solver
    monkeypatch.setattr(physical, "_barrier", lambda *args: None)  # the barrier's checks fail: IPOPT solves

    def broken(*args):
        solver, f = real(*args)

        def nan_solver(**kwargs):
            return {"x": np.full(10, np.nan), "f": np.nan}
        nan_solver.stats = lambda: {"return_status": "Invalid_Number_Detected", "success": False}
        return nan_solver, f
    monkeypatch.setattr(physical, "_solver", broken)
    fit = nearest_physical(target, np.eye(10))
    assert np.array_equal(fit.theta, fit.start) and is_physical(fit.theta) and accepted(fit.theta)
    assert "solver_failed" in fit.flags and not fit.solved


def test_bad_input_is_refused():
    rng = np.random.default_rng(11)
    theta = body(rng)
    with pytest.raises(ValueError, match="positive semi-definite"):
        nearest_physical(theta, -np.eye(10))
    with pytest.raises(ValueError, match="prior must be a physical body"):
        nearest_physical(theta, np.eye(10), prior=nonphysical(rng, "triangle"))
    with pytest.raises(ValueError, match="finite"):
        nearest_physical(np.full(10, np.nan), np.eye(10))
    with pytest.raises(ValueError, match="N x 10"):
        physical_least_squares(np.ones((6, 9)), np.ones(6))
