"""Speed of the likelihood machinery on the paper's six trials (Table 3 noise, 1 kHz, 9426 samples).

    python benchmarks/bench_identification.py [--repeat 7]

Prints medians (and spread) over repeats, each beside its baseline measured in the same run:

* the Fisher information through the Chebyshev nodes, against the model evaluated at every
  record instant and summed directly;
* the likelihood's cost through the nodes, against the direct sum over every instant;
* one noise draw of each estimator (the paper's least squares, GTLS, maximum likelihood and its
  physically consistent form), for the EM data.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("FFSR_QUIET", "1")

import numpy as np  # noqa: E402

from framework.identification import likelihood as lk  # noqa: E402
from framework.studies import load_config  # noqa: E402
from framework.studies import estimators as es  # noqa: E402
from framework.studies.identification import Experiment  # noqa: E402


def timed(f, repeat):
    """Median and (min, max) seconds of ``repeat`` calls (after one warm-up)."""
    f()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times), max(times)


def show(label, stats, unit="ms", scale=1e3):
    med, lo, hi = (v * scale for v in stats)
    print(f"  {label:<58s} {med:9.2f} {unit}  ({lo:.2f} .. {hi:.2f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()

    config = load_config(ROOT / "studies" / "estimators.toml")
    config["_stem"] = "bench"
    exp = Experiment(config)
    trials = list(range(len(exp.trials)))
    est = es.Estimators(exp, trials, ["paper", "tls", "ml", "ml_physical"], 40)
    theta, sigma = est.truth, exp.sensors["sigma"]
    w = lk.weights(sigma, lk.DATA["EM"])
    joints = [np.hstack([exp.records[k][1].signals[s] for s in ("q", "qd", "qdd")]) for k in trials]
    samples = sum(len(j) for j in joints)
    print(f"paper6dof, the paper's six trials: {samples} record instants, {est.nodes} nodes per trial, "
          f"median of {args.repeat}")

    def fisher_direct():
        J = np.concatenate([est.model(j, theta)[1] for j in joints]) * w[None, :, None]
        return np.einsum("nak,nal->kl", J, J)

    print("Fisher information of the trials")
    show("through the nodes", timed(lambda: lk.fisher_information(est.model, est.grids, theta, w), args.repeat))
    show("baseline: the model at every instant, summed", timed(fisher_direct, args.repeat))

    measured = [np.hstack([exp.noisy_record(k, 1).signals[c] for c in lk.CHANNELS]) for k in trials]

    def cost_direct():
        return sum(np.sum(((y - est.model(j, theta)[0]) * w) ** 2) for y, j in zip(measured, joints))

    print("likelihood cost at one θ")
    show("through the nodes (projection of the data included)",
         timed(lambda: lk.cost(est.model, est.grids, measured, sigma, lk.DATA["EM"], theta), args.repeat))
    show("baseline: the model at every instant, summed", timed(cost_direct, args.repeat))

    print("one noise draw, EM data (the draw's records made once and shared)")
    seeds = iter(range(10**6))
    for name in ("paper", "tls", "ml", "ml_physical"):
        est.names = [name] if name == "paper" else ["paper", name]
        stats = timed(lambda: est.run("EM", next(seeds)), args.repeat)
        show(name + ("" if name == "paper" else " (+ the paper's LS, always run: the ML start)"), stats)


if __name__ == "__main__":
    main()
