"""Identification from an independent simulator's logs: maximum likelihood with the joint motion as a
nuisance against the Cramér-Rao bound with joint noise, the standard errors' coverage, and what estimating
the noise from the data costs against knowing it.

    python benchmarks/bench_logs.py [--draws 200] [--sweep-draws 40]

The logs: Pinocchio's free-flyer dynamics (tests/independent.py) for the skewed robot (tests/data/skewed.urdf)
with a full-inertia payload whose mass centre is off every axis (the body of joint a4), six single-joint
trials (0.8 rad in 1.2 s from a bent pose, 400 Hz), every signal measured with white noise. Each draw is
written as CSV logs, read back (framework.identification.logs) and identified.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

import framework as fw  # noqa: E402
from framework.identification import IdentificationData, Trial, add_noise  # noqa: E402
from framework.identification import likelihood as lk  # noqa: E402
from framework.identification import nuisance as nu  # noqa: E402
from framework.identification.logs import noise_levels, read_log, write_log  # noqa: E402
from framework.inertia import PARAMETER_NAMES as THETA  # noqa: E402
from framework.inertia import theta_of  # noqa: E402
from independent import PinocchioLogs  # noqa: E402

URDF = ROOT / "tests" / "data" / "skewed.urdf"
PAYLOAD = dict(mass=7.5, com=[0.12, -0.06, 0.09],
               inertia=np.array([[0.42, 0.05, -0.03], [0.05, 0.35, 0.04], [-0.03, 0.04, 0.28]]))
TRUTH = theta_of(PAYLOAD["mass"], PAYLOAD["com"], PAYLOAD["inertia"])
SIGMA = {"q": 1e-3, "qd": 1e-2, "qdd": 1e-1, "v_B": 1e-3, "w_B": 1e-3, "a_B": 1e-2, "alpha_B": 1e-2}
Q0 = tuple(np.radians([20, -35, 50, 10, 30, -20]))
RATE, DURATION, NODES = 400.0, 1.2, 24


class Bench:
    def __init__(self):
        self.robot = fw.load_robot(URDF)
        self.trials = [Trial(j, Q0, {j: 0.8}, DURATION) for j in self.robot.joint_names]
        sim = PinocchioLogs(pin, URDF, "a4", PAYLOAD)
        t = np.arange(int(DURATION * RATE) + 1) / RATE
        self.exact = [sim.record(self.robot.joint_names, tr.motion(self.robot), t) for tr in self.trials]
        self.model = nu.JointSignalModel(self.robot, "a4_link")
        self.folder = Path(tempfile.mkdtemp(prefix="bench_logs_"))

    def logs(self, seed: int, sigma: dict):
        """One draw written as CSV logs and read back."""
        paths = [write_log(self.folder / f"trial_{k + 1}.csv", add_noise(rec, sigma, np.random.default_rng([seed, k])),
                           self.robot.joint_names) for k, rec in enumerate(self.exact)]
        return [read_log(p, self.robot.joint_names) for p in paths]

    def bound(self, method: str, sigma: dict) -> lk.Bound:
        data = IdentificationData.from_records("a4_link", self.exact, sigma)
        grids = nu.trials_of(data, self.robot.n, lk.DATA[method], nu.JOINT_CHANNELS, NODES)
        joints = [np.array([tr.motion(self.robot)(s)[0] for s in g.grid.nodes]) for tr, g in zip(self.trials, grids)]
        return nu.bound(self.model, grids, joints, TRUTH, sigma, lk.DATA[method], nu.JOINT_CHANNELS)

    def known_motion_bound(self, method: str, sigma: dict) -> lk.Bound:
        data = IdentificationData.from_records("a4_link", self.exact, sigma,
                                               motions=[t.motion(self.robot) for t in self.trials])
        return lk.cramer_rao(lk.SignalModel(self.robot, "a4_link"), lk.grids_of(data, NODES), TRUTH, sigma,
                             lk.DATA[method])

    def fit(self, logs, sigma: dict, method: str) -> nu.NuisanceFit:
        data = IdentificationData.from_records("a4_link", [log.record for log in logs], sigma)
        channels = lk.DATA[method]
        trials = nu.trials_of(data, self.robot.n, channels, nu.JOINT_CHANNELS, NODES)
        return nu.maximum_likelihood(self.model, trials, data, channels, nu.JOINT_CHANNELS, TRUTH)


def efficiency(bench: Bench, draws: int) -> None:
    """RMS / bound with joint noise and the 1.96-standard-error coverage over ``draws`` seeded draws."""
    for method in ("MC", "EM"):
        bound, known = bench.bound(method, SIGMA), bench.known_motion_bound(method, SIGMA)
        errors, inside, unconverged = [], [], 0
        for seed in range(draws):
            fit = bench.fit(bench.logs(seed, SIGMA), SIGMA, method)
            unconverged += fit.status != "converged"
            errors.append(fit.theta - TRUTH)
            inside.append(np.abs(fit.theta - TRUTH) <= 1.96 * np.sqrt(np.diag(fit.covariance)))
        rms = np.sqrt(np.mean(np.square(errors), axis=0))
        cover = np.mean(inside, axis=0)
        print(f"\n{method} data, {draws} draws ({unconverged} not converged); RMS / bound is known to about "
              f"{100 / np.sqrt(2 * draws):.0f} %, coverage to {100 * np.sqrt(0.95 * 0.05 / draws):.1f} % (1 sd)")
        print(f"{'':>5} {'bound %':>9} {'known %':>9} {'RMS %':>9} {'RMS/bound':>10} {'cover 1.96 SE':>14}")
        scale = lk.scales(TRUTH)
        for k, p in enumerate(THETA):
            print(f"{p:>5} {100 * bound.std[k] / scale[k]:9.3g} {100 * known.std[k] / scale[k]:9.3g} "
                  f"{100 * rms[k] / scale[k]:9.3g} {rms[k] / bound.std[k]:10.3f} {100 * cover[k]:13.1f}%")
        print(f"worst RMS/bound {np.max(rms / bound.std):.3f}, mean coverage {100 * np.mean(cover):.1f} %")


def sweep(bench: Bench, draws: int, levels=(1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0)) -> None:
    """RMS / bound (worst and mean over the parameters) at each noise level, with the sigmas known, estimated
    from 4th differences and from the residuals of a degree-7 fit (MC data)."""
    print(f"\nnoise sweep, MC data, {draws} draws per level: RMS / bound with joint noise (worst, mean) and the "
          "estimated sigma of q and v_B / true")
    print(f"{'level':>6} {'known':>14} {'differences':>26} {'fit residuals':>26}")
    for level in levels:
        sigma = {k: v * level for k, v in SIGMA.items()}
        bound = bench.bound("MC", sigma)
        errors = {"known": [], "differences": [], "fit": []}
        ratios = {"differences": [], "fit": []}
        for seed in range(draws):
            logs = bench.logs(seed, sigma)
            for how in errors:
                used = sigma if how == "known" else noise_levels(logs, how, 7)
                if how != "known":
                    ratios[how].append([used["q"] / sigma["q"], used["v_B"] / sigma["v_B"]])
                errors[how].append(bench.fit(logs, used, "MC").theta - TRUTH)
        cells = []
        for how, e in errors.items():
            r = np.sqrt(np.mean(np.square(e), axis=0)) / bound.std
            extra = "" if how == "known" else " ({:.2g}, {:.2g})".format(*np.mean(ratios[how], axis=0))
            cells.append(f"{r.max():6.2f} {r.mean():5.2f}{extra}")
        print(f"{level:6g} {cells[0]:>14} {cells[1]:>26} {cells[2]:>26}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=200)
    parser.add_argument("--sweep-draws", type=int, default=40)
    args = parser.parse_args()
    bench = Bench()
    efficiency(bench, args.draws)
    if args.sweep_draws:
        sweep(bench, args.sweep_draws)


if __name__ == "__main__":
    main()
