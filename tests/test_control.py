"""Resolved acceleration control: tracking with each model, the designed feedback, singularities, the studies."""

import json

import control
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.closed_loop import loop_gain, simulate_closed_loop
from controllers.gains import from_matrices, lqr, pole_placement
from controllers.paths import StraightLinePath, smooth_step
from controllers.rac import DampedLeastSquares, ResolvedAccelerationController, rotation_vector
from framework.errors import ConfigError
from framework.runner import run_config, run_study
from framework.studies import load_config
from framework.setups.control import physical_inertia
from framework.urdf import Inertial, check_inertial, write_inertial

from conftest import PAPER_URDF, ROOT
from helpers import PAPER_CARRYING, edit, study_text

START_DEG = [0, 75, -60, 60, 90, 90]  # studies/fig5.toml: sigma_min(J*) about 0.6 along the path
PAPER_MC = dict(mass=103.4, com=[0.72, 0.0, 0.0], inertia=np.diag([11.02, 11.29, 14.31]))  # paper Table 3, MC
TIGHT = dict(rtol=1e-10, atol=1e-12)
GAINS = pole_placement(4.0, 1.0)


@pytest.fixture(scope="module")
def start(paper_loaded):
    """The study's start: at rest (zero momentum) in the bent pose, and the paper's path from there."""
    x0 = paper_loaded.rest_state(np.radians(START_DEG))
    p0, R0 = paper_loaded.hand_pose(x0)
    return x0, StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)


def track(plant, model, path, x0, t_end=6.0, jacobian="generalized", **options):
    controller = ResolvedAccelerationController(model, path, GAINS, jacobian)
    return simulate_closed_loop(plant, controller, x0, t_end, **{**TIGHT, **options})


# --- the path ----------------------------------------------------------------------------


def test_path_twist_and_acceleration_are_the_derivatives_of_its_pose():
    path = StraightLinePath(np.array([1.0, 2.0, 3.0]), Rotation.from_euler("xyz", [0.3, -0.2, 1.0]).as_matrix(),
                            np.array([-2.0, 1.0, 0.5]), np.radians([10.0, -20.0, 30.0]), 4.0)
    h = 1e-5
    for t in (0.3, 1.7, 3.2):
        a, b, c = path(t - h), path(t), path(t + h)
        assert np.allclose((c.p - a.p) / (2 * h), b.twist[:3], atol=1e-8)
        omega = rotation_vector(c.R @ a.R.T) / (2 * h)  # Σ_I angular velocity
        assert np.allclose(omega, b.twist[3:], atol=1e-8)
        assert np.allclose((c.twist - a.twist) / (2 * h), b.accel, atol=1e-7)
    assert smooth_step(0.0, 4.0) == (0.0, 0.0, 0.0) and smooth_step(4.0, 4.0) == (1.0, 0.0, 0.0)
    s, sd, sdd = smooth_step(2.0, 4.0)
    assert s == pytest.approx(0.5) and sd == pytest.approx(0.5) and abs(sdd) < 1e-15


def test_rotation_vector_is_the_inverse_of_the_exponential():
    rng = np.random.default_rng(3)
    for angle in (0.0, 1e-9, 0.4, 1.5, 2.5, np.pi - 1e-6):
        axis = rng.normal(size=3)
        phi = angle * axis / np.linalg.norm(axis)
        assert np.allclose(rotation_vector(Rotation.from_rotvec(phi).as_matrix()), phi, atol=1e-9)


# --- tracking with each model ------------------------------------------------------------


@pytest.mark.parametrize("rotation_deg", [[0, 0, 0], [15, -10, 25]], ids=["paper path", "turning hand"])
def test_true_model_tracks_the_path_to_numerical_accuracy(paper_loaded, start, rotation_deg):
    x0, paper_path = start
    path = StraightLinePath(paper_path.p0, paper_path.R0, paper_path.displacement, np.radians(rotation_deg), 4.0)
    run = track(paper_loaded, paper_loaded, path, x0)
    m = run.metrics
    assert m["max_position_error_m"] < 1e-6 and m["max_orientation_error_rad"] < 1e-6
    # the hand really went there, and the base turned a lot under it (J* must follow its attitude)
    assert np.allclose(run.trajectory.hand[0][-1], path.p0 + path.displacement, atol=1e-6)
    assert np.degrees(Rotation.from_quat(run.trajectory.quat_B[-1]).magnitude()) > 40
    assert m["min_singular_value"] > 0.5 and m["damped_fraction"] == 0
    drift = m["momentum_drift"]
    assert drift["linear_rel"] < 1e-8 and drift["angular_rel"] < 1e-8


def test_identified_model_tracks_much_better_than_the_nominal_one(paper, paper_loaded, start):
    x0, path = start
    identified = paper.with_payload("link6", **PAPER_MC)
    nominal_run = track(paper_loaded, paper, path, x0)
    identified_run = track(paper_loaded, identified, path, x0)
    nominal, ident = nominal_run.metrics, identified_run.metrics
    # before identification the error is of the size of the motion and has not settled after 6 s
    assert nominal["max_position_error_m"] > 0.3 and nominal["final_position_error_m"] > 0.1
    assert nominal["max_orientation_error_rad"] > 0.3
    # the paper's MC estimate (mass -1.5 %, inertias up to 15 % off) brings it down by more than 100 times
    factor = 100
    assert ident["max_position_error_m"] < nominal["max_position_error_m"] / factor
    assert ident["rms_position_error_m"] < nominal["rms_position_error_m"] / factor
    assert ident["max_orientation_error_rad"] < nominal["max_orientation_error_rad"] / factor
    assert ident["final_position_error_m"] < 1e-5
    # linearised at the start: the nominal loop has a nearly zero mode, the identified one is close to the design
    slowest = lambda run: GAINS.poles(loop_gain(paper_loaded, run.controller, x0)).real.max()  # noqa: E731
    assert -0.05 < slowest(nominal_run) < 0 and slowest(identified_run) < -3.0


def test_fixed_base_jacobian_errs_where_the_generalized_one_does_not(paper_loaded, start):
    """Same true model, same torque law: only the Jacobian differs; ignoring the base's reaction costs centimetres."""
    x0, path = start
    m = track(paper_loaded, paper_loaded, path, x0, jacobian="fixed_base").metrics
    assert m["max_position_error_m"] > 0.05 and m["max_orientation_error_rad"] > 0.01
    assert m["min_singular_value"] > 0.5  # not a singularity: the fixed-base J is regular along the path


def test_zero_order_hold_holds_the_torque_and_tracks_closely(paper_loaded, start):
    x0, path = start
    run = track(paper_loaded, paper_loaded, path, x0, t_end=2.0, control_rate_hz=100.0, dt=0.0025)
    tau = run.trajectory.tau[:800].reshape(200, 4, 6)  # four output samples in each 10 ms period
    assert np.all(tau == tau[:, :1]) and np.ptp(tau[:, 0], axis=0).max() > 1.0  # held, and changing between periods
    m = run.metrics
    assert 1e-8 < m["max_position_error_m"] < 1e-3  # the hold costs accuracy, not stability


# --- the designed feedback ---------------------------------------------------------------


@pytest.mark.parametrize("bandwidth, damping", [(4.0, 1.0), (3.0, 0.5), (2.0, 2.0)])
def test_pole_placement_gives_the_second_order_gains(bandwidth, damping):
    g = pole_placement(bandwidth, damping)
    assert np.allclose(g.Kp, bandwidth**2 * np.eye(6)) and np.allclose(g.Kd, 2 * damping * bandwidth * np.eye(6))
    expected = np.roots([1, 2 * damping * bandwidth, bandwidth**2])
    assert np.allclose(np.sort_complex(np.unique(np.round(g.poles(), 6))), np.sort_complex(np.round(expected, 6)))


@pytest.mark.parametrize("bandwidth, damping", [(4.0, 1.0), (3.0, 0.5), (2.0, 2.0), (7.3, 0.707), (0.1, 1.0)])
def test_pole_placement_is_python_controls_ackermann_to_the_bit_without_importing_it(bandwidth, damping):
    """The closed form gives acker's gains and poles() python-control's poles, bit for bit (what every study's
    numbers rest on); designing them in a fresh process does not import python-control (a second of CPU)."""
    import subprocess
    import sys

    import control

    from controllers.gains import error_plant

    g = pole_placement(bandwidth, damping)
    root = np.sqrt(complex(damping**2 - 1))
    A, B = error_plant(1)
    k = np.atleast_2d(control.acker(A, B, bandwidth * np.array([-damping + root, -damping - root]))).ravel()
    assert np.array_equal(g.Kp, k[0] * np.eye(6)) and np.array_equal(g.Kd, k[1] * np.eye(6))
    M = np.eye(6) + 0.1 * np.arange(36.0).reshape(6, 6) / 36.0  # (an inexact model's loop gain)
    for m in (None, M):
        p = np.asarray(control.poles(g.error_dynamics(m)))
        assert np.array_equal(g.poles(m), p[np.lexsort((p.imag, -p.real))])
    code = ("import sys; from controllers.gains import pole_placement; pole_placement(4.0, 1.0).poles(); "
            "assert 'control' not in sys.modules and 'scipy.signal' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_lqr_and_given_matrices_are_stable_and_unstable_gains_are_refused():
    g = lqr([400.0] * 6 + [1.0] * 6, [1.0])
    assert np.allclose(g.Kp, 20 * np.eye(6)) and np.allclose(g.Kd, np.sqrt(1 + 2 * 20) * np.eye(6))  # scalar Riccati
    assert np.all(g.poles().real < 0)
    assert np.allclose(from_matrices([16.0], [8.0] * 6).K, GAINS.K)
    with pytest.raises(ValueError, match="not stable"):
        from_matrices([16.0], [-1.0])


@pytest.mark.parametrize("bandwidth, damping", [(4.0, 1.0), (3.0, 0.5)])
def test_pd_feedback_alone_converges_at_the_designed_rate(paper_loaded, start, bandwidth, damping):
    """Desired pose fixed, start perturbed: the hand error follows the designed linear closed loop."""
    x0, path = start
    hold = StraightLinePath(path.p0, path.R0)  # the set point: the start pose of the path
    perturbed = paper_loaded.rest_state(np.radians(START_DEG) + np.radians([1.5, -2.0, 1.0, 2.0, -1.5, 1.0]))
    gains = pole_placement(bandwidth, damping)
    controller = ResolvedAccelerationController(paper_loaded, hold, gains)
    run = simulate_closed_loop(paper_loaded, controller, perturbed, 3.0, dt=0.02, **TIGHT)
    p, R = run.trajectory.hand
    error = np.hstack([p - hold.p0, [rotation_vector(Rk @ hold.R0.T) for Rk in R]])
    e0 = error[0]
    assert np.linalg.norm(e0[:3]) > 0.1 and np.linalg.norm(e0[3:]) > 0.02  # a real perturbation
    linear = control.initial_response(gains.error_dynamics(), run.t, np.concatenate([e0, np.zeros(6)])).outputs.T
    # exactly the linear loop: position is a double integrator; the rotation vector too, as from rest with equal
    # gains on every axis the hand turns about the fixed axis of its initial error
    assert np.abs(error - linear[:, :6]).max() < 1e-7
    if damping == 1.0:  # critical damping from rest: e(t) = e0 (1 + wn t) exp(-wn t)
        decay = (1 + bandwidth * run.t) * np.exp(-bandwidth * run.t)
        assert np.abs(error - np.outer(decay, e0)).max() < 1e-7


# --- the controller owns its model ---------------------------------------------------------


def test_controller_never_reads_the_plant(paper, paper_loaded, start):
    _, path = start
    x = paper_loaded.zero_momentum_state(np.radians(START_DEG), np.array([0.2, -0.1, 0.3, 0.1, -0.2, 0.4]))
    controller = ResolvedAccelerationController(paper, path, GAINS)  # the nominal model
    before = controller.evaluate(1.3, x)
    # other plants, simulated with this very controller, share the compiled functions with its model
    for mass in (50.0, 200.0):
        plant = paper.with_payload("link6", mass, [0.5, 0.1, 0.0], np.diag([5.0, 8.0, 9.0]))
        simulate_closed_loop(plant, controller, plant.rest_state(np.radians(START_DEG)), 0.3, dt=0.1)
        plant.forward_dynamics(x, before.tau)
    after = controller.evaluate(1.3, x)
    assert np.array_equal(before.tau, after.tau) and np.array_equal(before.error, after.error)
    # while its own model does matter
    other = ResolvedAccelerationController(paper_loaded, path, GAINS).evaluate(1.3, x)
    assert np.linalg.norm(other.tau - before.tau) > 1.0
    assert np.array_equal(other.error, before.error)  # the measured error is kinematics: no inertial parameter


# --- singularities and limits ------------------------------------------------------------------


def test_damped_least_squares_is_the_regularised_inverse():
    rng = np.random.default_rng(7)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    J = U @ np.diag([2.0, 1.5, 1.0, 0.7, 0.3, 0.01]) @ V.T
    r = rng.normal(size=6)
    dls = DampedLeastSquares(threshold=0.1, max_damping=0.05)
    qdd, sigma, lam = dls.solve(J, r)
    assert sigma == pytest.approx(0.01) and lam == pytest.approx(0.05 * np.sqrt(1 - 0.1**2))
    assert np.allclose(qdd, J.T @ np.linalg.solve(J @ J.T + lam**2 * np.eye(6), r))
    J_regular = J + 0.5 * U[:, [5]] @ V[:, [5]].T  # the 0.01 becomes 0.51: sigma_min 0.3, above the threshold
    qdd, _, lam = dls.solve(J_regular, r)
    assert lam == 0.0 and np.allclose(J_regular @ qdd, r)


def test_singular_start_is_damped_and_reported_or_refused(paper_loaded):
    """The straight pose is an exact singularity of J*: damping gives a finite command; without it, an error."""
    x = paper_loaded.rest_state(np.zeros(6))
    p0, R0 = paper_loaded.hand_pose(x)
    path = StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)
    damped = ResolvedAccelerationController(paper_loaded, path, GAINS, inverse=DampedLeastSquares(0.1, 0.05))
    command = damped.evaluate(0.5, x)
    assert np.all(np.isfinite(command.tau)) and command.sigma_min < 1e-12 and command.damping == pytest.approx(0.05)
    undamped = ResolvedAccelerationController(paper_loaded, path, GAINS, inverse=DampedLeastSquares(0.0, 0.0))
    run = simulate_closed_loop(paper_loaded, undamped, x, 1.0)  # the run fails, with the controller's reason
    assert run.status == "failed" and re.search("ResolvedAccelerationController.*singular.*threshold", run.message)


def test_path_to_the_edge_of_the_workspace_triggers_damping_not_nan(paper_loaded, start):
    x0, path = start
    outward = StraightLinePath(path.p0, path.R0, np.array([1.5, 0.0, 0.0]), np.zeros(3), 4.0)  # the arm stretches out
    controller = ResolvedAccelerationController(paper_loaded, outward, GAINS, inverse=DampedLeastSquares(0.1, 0.05))
    run = simulate_closed_loop(paper_loaded, controller, x0, 5.0, rtol=1e-8, atol=1e-10, dt=0.02)
    m = run.metrics
    assert np.all(np.isfinite(run.trajectory.x)) and np.all(np.isfinite(run.trajectory.tau))
    assert m["min_singular_value"] < 1e-2 and m["damped_fraction"] > 0.2 and 0 < m["max_damping"] <= 0.05
    assert np.all((run.damping > 0) == (run.sigma_min < 0.1))


def test_torque_limits_clip_and_report(paper_loaded, start):
    x0, path = start
    limit = 5.0
    controller = ResolvedAccelerationController(paper_loaded, path, GAINS, torque_limit=limit)
    free = ResolvedAccelerationController(paper_loaded, path, GAINS).evaluate(1.0, x0)
    command = controller.evaluate(1.0, x0)
    assert np.abs(free.tau).max() > limit and command.saturated
    assert np.allclose(command.tau, np.clip(free.tau, -limit, limit))


# --- the studies -------------------------------------------------------------------------------


def study_config(tmp_path, kind, identified: str, extra: str = "") -> str:
    text = f"""study = "{kind}"
{PAPER_CARRYING}[identified]
{identified}
[initial]
q_deg = {START_DEG}
[path]
displacement = [-2.0, 1.0, 0.0]
duration = 1.0
[gains]
bandwidth = 4.0
damping = 1.0
[simulation]
t_end = 1.2
dt = 0.05
rtol = 1e-8
atol = 1e-10
{extra}
"""
    path = tmp_path / f"{kind}.toml"
    path.write_text(text)
    return str(path)


DIRECT = "mass = 103.4\ncom = [0.72, 0.0, 0.0]\ninertia = [11.02, 11.29, 14.31]"


def test_fig5_study_writes_errors_per_controller(tmp_path):
    summary = run_config(load_config(study_config(tmp_path, "fig5", DIRECT)), tmp_path / "out", quiet=True)
    files = {p.name for p in (tmp_path / "out").iterdir()}
    assert {"fig5.png", "fig5.pdf", "fig5_comparison.png", "errors.csv", "errors.md", "summary.json",
            "errors_nominal.csv"} <= files
    controllers = json.loads((tmp_path / "out" / "summary.json").read_text())["controllers"]
    assert set(controllers) == {"true", "nominal", "identified", "fixed_base"}
    for c in controllers.values():
        for key in ("max_position_error_m", "rms_position_error_m", "max_orientation_error_rad",
                    "rms_orientation_error_rad", "min_singular_value"):
            assert np.isfinite(c[key])
        assert set(c["payload"]) == {"mass", "com", "inertia"}
    assert controllers["identified"]["payload"]["mass"] == 103.4 and controllers["nominal"]["payload"]["mass"] == 5.0
    assert controllers["true"]["max_position_error_m"] < 1e-6 < controllers["identified"]["max_position_error_m"]
    assert summary["identified"]["source"] == "config"


def test_fig4_study_reads_the_identified_estimate_from_a_summary(tmp_path):
    source = tmp_path / "table3" / "summary.json"
    source.parent.mkdir()
    estimate = {"mass": 103.4, "com": [0.72, 0, 0], "inertia": np.diag([11.02, 11.29, 14.31]).tolist()}
    determined = dict.fromkeys(("1/m", "a1", "a2", "a3", "I11", "I12", "I13", "I22", "I23", "I33"), True)
    source.write_text(json.dumps({"methods": {"MC": {"estimate": estimate, "determined": determined}}}))
    extra = "[drawing]\nfps = 5\n[singularity]\nthreshold = 0.7\n"  # above sigma_min (0.6): damping is used
    config = study_config(tmp_path, "fig4", f'source = "{source}"\nmethod = "MC"', extra)
    summary = run_config(load_config(config), tmp_path / "out", quiet=True)
    assert [n for n, c in summary["controllers"].items() if c["damped_fraction"] > 0] == ["nominal", "identified"]
    assert 0 < summary["controllers"]["identified"]["damped_fraction"] <= 1
    assert (tmp_path / "out" / "fig4.gif").stat().st_size > 0 and (tmp_path / "out" / "fig4.png").exists()
    assert summary["animation"]["frames"] == 7
    assert summary["controllers"]["identified"]["payload"]["mass"] == 103.4
    assert summary["identified"]["source"] == str(source) and summary["identified"]["method"] == "MC"


@pytest.mark.parametrize("identified, message", [
    ('source = "missing/table3/summary.json"', r"not found; run .*ffsr run studies/table3\.toml"),
    (f'source = "x.json"\n{DIRECT}', "either 'source' or the estimate"),
    ("mass = 103.4", "key 'com': missing"),
    ("", "give 'source'"),
    ("mass = 103.4\ncom = [0.72, 0, 0]\ninertia = [1.0, 1.0, 5.0]", "triangle inequality.*physical = 'project'"),
])
def test_bad_identified_estimate_is_refused_with_a_clear_message(tmp_path, identified, message):
    config = load_config(study_config(tmp_path, "fig5", identified))
    with pytest.raises(ConfigError, match=message):
        run_config(config, tmp_path / "out", quiet=True)
    assert not (tmp_path / "out").exists()


def test_non_physical_inertia_projects_to_a_physical_neighbour():
    physical = np.diag([10.22, 13.22, 13.67])
    assert np.array_equal(physical_inertia(100.0, [0.72, 0.0, 0.0], physical), physical)
    noisy = np.array([[14.65, 12.28, -6.53], [12.28, -8.02, -12.18], [-6.53, -12.18, 20.29]])  # a real noisy draw
    projected = physical_inertia(100.0, np.zeros(3), noisy)
    check_inertial(Inertial(100.0, np.zeros(3), projected), "projected")  # raises if not physical
    # the nearest in |dI|_F: the second moment S = tr(I)/2 1 - I keeps its eigenvectors; its eigenvalues
    # (-18.4, 2.8, 29.1) move to (0, 0, 29.1 - (18.4 - 2.8)/2), the closed form of min (sum d)^2 + |d|^2
    second = lambda inertia: 0.5 * np.trace(inertia) * np.eye(3) - inertia  # noqa: E731
    tau, V = np.linalg.eigh(second(noisy))
    D = V.T @ (second(projected) - second(noisy)) @ V
    assert np.abs(D - np.diag(np.diag(D))).max() < 1e-9 * np.abs(tau).max()
    moved = tau + np.diag(D)
    assert np.all(moved[:2] >= 0) and np.all(moved[:2] <= 1e-5 * moved.sum())
    assert np.diag(D)[2] == pytest.approx((tau[0] + tau[1]) / 2, rel=1e-5)


def test_the_real_pipeline_table3_estimate_into_fig5(tmp_path):
    """The identified controller built from an identification run (not a hand-typed estimate) tracks far
    better than the nominal one: the paper's Fig. 5 claim, end to end."""
    t3 = edit(study_text("table3"), "draws = 200", "draws = 0")
    (tmp_path / "table3.toml").write_text(t3)
    run_study(tmp_path / "table3.toml", tmp_path / "results" / "table3", quiet=True, figures=False)  # numbers only
    f5 = edit(study_text("fig5"), 'source = "../results/table3/summary.json"',
              f'source = "{tmp_path}/results/table3/summary.json"', count=1)
    f5 = f5.split("[[controllers]]")[0] + ('[[controllers]]\nname = "nominal"\nmodel = "nominal"\n'
                                           '[[controllers]]\nname = "identified"\nmodel = "identified"\n')
    (tmp_path / "fig5.toml").write_text(f5)
    summary = run_study(tmp_path / "fig5.toml", tmp_path / "results" / "fig5", quiet=True, figures=False)
    c = summary["controllers"]
    assert c["nominal"]["max_position_error_m"] > 20 * c["identified"]["max_position_error_m"]


def test_the_identified_model_can_come_from_a_robot_file(tmp_path):
    estimate = Inertial(103.4, np.array([0.72, 0.01, 0.0]), np.diag([11.02, 11.29, 14.31]))
    urdf = write_inertial(PAPER_URDF, "link6", estimate, tmp_path / "identified.urdf", note="test")
    config = study_config(tmp_path, "fig5", f'source = "{urdf}"')
    summary = run_config(load_config(config), tmp_path / "out", quiet=True, figures=False)  # its summary only
    assert summary["identified"]["source"] == str(urdf)
    assert summary["controllers"]["identified"]["payload"]["mass"] == pytest.approx(103.4, rel=1e-12)
    assert summary["controllers"]["identified"]["payload"]["com"][1] == pytest.approx(0.01, rel=1e-12)
