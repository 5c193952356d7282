"""How early can a loop identify its payload online? The information the realistic study's readings carry about the
grasped body, against the time the nominal model's error needs to pass a bound.

    python benchmarks/online_information.py [--config studies/before_after_realistic.toml] [--bound 0.001]

An online identifier can keep a run's peak error below ``bound`` only if it injects a good model before the nominal
model's own error passes ``bound``. Its data up to then are the readings of the task's first instants. For each
feedback setup of the study this prints, against the time ``t``:

* the nominal run's peak hand error over ``[0, t]`` (the study's loop, its first draw);
* the smallest standard deviation any unbiased estimator of the body's mass and mass centre can reach from the
  readings over ``[0, t]``: the Cramer-Rao bound of the problem linearised at the true trajectory and parameters.

The readings, each with the white noise its sensor declares (rule 3 of the Sensor contract), independent over
instants, at every control instant:

* the momentum equations (the MC equations of :class:`framework.identification.regressors.Regressors`): their
  errors those of the joint rates and the base's angular rates read;
* the base's linear velocity (a nuisance, 3 unknowns an instant, zero at the start), tied to the equations and to
  the readings that see it: the accelerometer (consecutive velocities, with a constant unknown bias of the declared
  size), base-velocity readings, and the relative navigation (the integrated velocity, at every instant: more than
  its 5 Hz);
* the joint angles and the base's attitude exact, the latencies none.

Each simplification gives the estimator more than it has, so the bound is optimistic: the true one is larger.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controllers.closed_loop import runs as loop_runs  # noqa: E402
from controllers.loop import noise_model  # noqa: E402
from controllers.momentum_fit import MomentumFit  # noqa: E402
from framework.identification.regressors import mc_measurement  # noqa: E402
from framework.inertia import BodyInertia, phi_of_theta, theta_of_phi  # noqa: E402
from framework.layout import StateLayout  # noqa: E402
from framework.runner import load_config  # noqa: E402
from framework.sensing import quat_matrix  # noqa: E402
from framework.setups import control  # noqa: E402
from framework.studies import before_after  # noqa: E402

TIMES = (0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 3.0, 6.0)


def information(plant, link: str, x: np.ndarray, phi: np.ndarray, noise: dict, h: float, K: int) -> np.ndarray:
    """The Fisher information (10 x 10) about ``phi`` of the readings at the first ``K`` instants of the states ``x``,
    every nuisance (the base's linear velocity at each instant, the accelerometer's bias) eliminated. The momentum
    equations are :class:`controllers.momentum_fit.MomentumFit`'s, linear in the velocities: their Jacobians in
    ``phi``, the base velocity and the measured rates are exact."""
    n, variances, x = plant.n, noise["variances"], x[:K]
    fit = MomentumFit(plant, link, K)  # (the instants as its runs: one evaluation)
    axes = lambda signal, m: np.broadcast_to(np.asarray(variances[signal], dtype=float), (m,))  # noqa: E731
    fit.add(x, np.broadcast_to(np.r_[axes("w_B", 3), axes("qd", n)], (K, 3 + n)))
    N = fit.N.array[:, 0]  # (K, 6, 6 + n, 11): the residual r = N(phi) (v_B, w_B, qd) in the base frame
    velocities = mc_measurement(x, n)[:, fit.columns]
    to_inertial = quat_matrix(StateLayout(n).view(x).quat_B)  # base frame -> Σ_I
    N_phi = N @ np.r_[phi, 1.0]  # (K, 6, 6 + n)
    J_phi = np.einsum("kc,kicj->kij", velocities, N[..., :10])
    J_v = N_phi[..., :3] @ to_inertial.transpose(0, 2, 1)  # in the velocity in Σ_I
    J_z = N_phi[..., 3:] * np.sqrt(fit.S[0])[:, None, :]  # the rates' errors
    W = np.linalg.pinv(J_z @ J_z.transpose(0, 2, 1), hermitian=True)  # the equations' errors, whitened
    size = 10 + 3 * K + 3  # phi, the velocities, the accelerometer's bias
    F = np.zeros((size, size))
    v = lambda k: slice(10 + 3 * k, 13 + 3 * k)  # noqa: E731
    bias = slice(size - 3, size)
    for k in range(K):
        J = np.zeros((6, size))
        J[:, :10], J[:, v(k)] = J_phi[k], J_v[k]
        F += J.T @ W[k] @ J
    if "a_B" in variances:  # v_k+1 - v_k = h R_k (a_k - b), the reading's noise per base-frame axis
        for k in range(K - 1):
            J = np.zeros((3, size))
            J[:, v(k + 1)], J[:, v(k)], J[:, bias] = np.eye(3), -np.eye(3), h * to_inertial[k]
            F += J.T @ (to_inertial[k] / axes("a_B", 3) @ to_inertial[k].T / h**2) @ J
    b0 = noise["biases"].get("a_B", (0.0, 0.0))[0]
    if b0 > 0:
        F[bias, bias] += np.eye(3) / b0**2
    if "v_B" in variances:
        for k in range(K):
            F[v(k), v(k)] += to_inertial[k] / axes("v_B", 3) @ to_inertial[k].T
    if "r_B" in variances:  # r_k - r_0 = h (v_0 + ... + v_k-1)
        for k in range(1, K):
            J = np.zeros((3, size))
            J[:, 10:10 + 3 * k] = h * np.tile(np.eye(3), k)
            F += J.T @ (J / axes("r_B", 3)[:, None])
    known = list(range(10, 13)) + (list(range(size - 3, size)) if b0 == 0 else [])  # at rest at the start; no bias
    nuisance = np.setdiff1d(np.arange(10, size), known)
    F_pn = F[:10][:, nuisance]
    return F[:10, :10] - F_pn @ np.linalg.solve(F[nuisance][:, nuisance], F_pn.T)


def inverse(F: np.ndarray) -> np.ndarray:
    """The inverse of an information matrix, its coordinates scaled to unit diagonal first (their units differ by
    orders of magnitude)."""
    d = 1.0 / np.sqrt(np.diag(F))
    return d[:, None] * np.linalg.inv(d[:, None] * F * d[None, :]) * d[None, :]


def theta_jacobian(phi: np.ndarray) -> np.ndarray:
    h = 1e-7 * np.maximum(np.abs(phi), 1e-3)
    return np.stack([(theta_of_phi(phi + h[i] * e) - theta_of_phi(phi - h[i] * e)) / (2 * h[i])
                     for i, e in enumerate(np.eye(10))], axis=1)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "studies" / "before_after_realistic.toml"))
    ap.add_argument("--bound", type=float, default=1e-3, help="the peak error to stay below (m)")
    args = ap.parse_args(argv)
    config = load_config(args.config)
    link = config["robot"]["payload"]["link"]
    seed = config["draws"]["first_seed"]
    for label, cfg in before_after.feedback_views(config):
        s = control.setup(before_after.base_spec(cfg))
        runner = before_after.Runner(cfg, s)
        sim = cfg["simulation"]
        nominal = next(c for c in s.choices if c.name == "nominal")
        rate = control.control_rate(s.spec, nominal.rate_hz)
        run = loop_runs(s.plant, [s.controller(nominal)], s.x0, sim["t_end"], rate, s.feedback, sim["loop"], [seed],
                        runner.watch, None, **runner.solver)[0]
        noise = noise_model(s.plant, s.feedback)
        if "qd" not in noise["variances"] or "w_B" not in noise["variances"]:
            print(f"{label}: its suite measures no joint rates or no base rates; skipped")
            continue
        truth = BodyInertia.of(s.plant.inertial(link)).to_theta()
        phi = phi_of_theta(truth)
        G = theta_jacobian(phi)
        passed = run.t[np.argmax(run.position_error > args.bound)] if run.position_error.max() > args.bound else None
        read = ", ".join(f"{k} +-{np.sqrt(np.max(noise['variances'][k])):.2g}" for k in ("qd", "w_B", "a_B", "v_B", "r_B")
                         if k in noise["variances"])
        print(f"\n{label}: {read} (SI units); the payload {truth[0]:g} kg at {np.round(truth[1:4], 3).tolist()} m; the "
              f"nominal model's error passes {args.bound:g} m at t = {passed if passed is None else round(float(passed), 3)} s")
        print("| t [s] | nominal's peak error so far [m] | mass: smallest sd [kg] | mass centre: smallest sd [m] |")
        print("|---|---|---|---|")
        for t in TIMES:
            k = int(np.sum(run.t <= t + 1e-9))
            F = information(s.plant, link, run.trajectory.x, phi, noise, float(run.t[1] - run.t[0]), k)
            sd = np.sqrt(np.maximum(np.diag(G @ inverse(F) @ G.T), 0.0))
            print(f"| {t:g} | {run.position_error[:k].max():.3g} | {sd[0]:.3g} | {sd[1:4].max():.3g} |")


if __name__ == "__main__":
    main()
