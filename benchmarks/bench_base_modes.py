"""Which modes of the base lose information: the identification of studies/base_modes.toml (the paper's six
trials, Table 3 noise, the wheels' tachometers at the joints' noise, the commanded thrust at 1 % of its limit)
repeated over many noise draws in each mode, beside the Cramér-Rao bound.

    python benchmarks/bench_base_modes.py [--draws 100] [--wheel-noise 1 10 83]

Prints, per mode and data (MC, EM): the bound's and the Monte Carlo's RMS error (paper LS, ML) in percent of
each parameter's scale, worst and median over the ten parameters; then the bound of each mode from the base's
own sensors alone (gyros, accelerometers: what the actuators' absorption takes away) and with the wheels'
tachometers ``--wheel-noise`` times noisier (83: their momentum noise equal to the base gyros', 0.1 rad/s on
1500 kg m^2 against the wheels' 18 kg m^2).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402

from framework.identification import likelihood as lk  # noqa: E402
from framework.studies import base_modes, estimators, load_config  # noqa: E402
from framework.studies.base_modes import MODES  # noqa: E402

BASE_ONLY = {"free_floating": ("v_B", "w_B", "a_B", "alpha_B"), "attitude_hold": ("v_B", "a_B"), "pose_hold": ()}


def rms_percent(thetas: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return 100 * np.sqrt(np.mean((thetas - truth) ** 2, axis=0)) / lk.scales(truth)


def line(label: str, values: np.ndarray) -> str:
    return f"{label:>34}: worst {np.nanmax(values):9.3g} %  median {np.nanmedian(values):9.3g} %"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=100)
    parser.add_argument("--wheel-noise", type=float, nargs="*", default=[1.0, 10.0, 83.0])
    args = parser.parse_args()
    config = load_config(ROOT / "studies" / "base_modes.toml")
    seeds = list(range(1000, 1000 + args.draws))
    for mode in MODES:
        start = time.perf_counter()
        exp = base_modes._experiment(config, mode)
        est = estimators.Estimators(exp, list(range(len(exp.trials))), ["paper", "ml"], 40)
        truth = lk.theta_of_phi(exp.truth)
        sigma = exp.sensors["sigma"]
        print(f"\n{mode} ({args.draws} draws, model check {est.agreement:.1g})")
        draws = est.run_many(["MC", "EM"], seeds)
        for data in ("MC", "EM"):
            bound = est.bound(data, sigma)
            print(line(f"{data} bound", bound.percent))
            for name in ("paper", "ml"):
                print(line(f"{data} {name} RMS", rms_percent(draws[data][name], truth)))
        if BASE_ONLY[mode]:
            base = lk.cramer_rao(est.model, est.grids, truth, sigma, BASE_ONLY[mode])
            undetermined = [n for n, d in base.determined.items() if not d]
            print(line(f"base sensors alone ({', '.join(BASE_ONLY[mode])})", base.percent) + f"  rank {base.rank}"
                  + (f", undetermined: {', '.join(undetermined)}" if undetermined else ""))
        else:
            print(f"{'base sensors alone':>34}: none (the base is still): rank 0")
        for factor in args.wheel_noise:
            noisy = {**sigma, "qd": sigma["qd"] * factor, "qdd": sigma["qdd"] * factor}
            print(line(f"EM bound, joint tachometers x{factor:g}", est.bound("EM", noisy).percent))
        print(f"{'':>34}  ({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
