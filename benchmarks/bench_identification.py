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
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("FFSR_QUIET", "1")

import numpy as np  # noqa: E402

from framework.identification import likelihood as lk  # noqa: E402
from framework.studies import load_config  # noqa: E402
from framework.studies import estimators as es  # noqa: E402
from framework.studies.identification import Experiment, experiment_spec  # noqa: E402
from timing import row, wall  # noqa: E402


MS = ("ms", 1e3)  # unit and scale of the printed rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()

    config = load_config(ROOT / "studies" / "estimators.toml")
    exp = Experiment(experiment_spec(config), label="bench")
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
    row("through the nodes", wall(lambda: lk.fisher_information(est.model, est.grids, theta, w), args.repeat), *MS)
    row("baseline: the model at every instant, summed", wall(fisher_direct, args.repeat), *MS)

    data = exp.draw(1).subset(trials)
    measured = lk.measured_signals(data)

    def cost_direct():
        return sum(np.sum(((y - est.model(j, theta)[0]) * w) ** 2) for y, j in zip(measured, joints))

    print("likelihood cost at one θ")
    row("through the nodes (projection of the data included)",
        wall(lambda: lk.cost(est.model, est.grids, data, lk.DATA["EM"], theta), args.repeat), *MS)
    row("baseline: the model at every instant, summed", wall(cost_direct, args.repeat), *MS)

    print("one noise draw, EM data (the draw's records made once and shared)")
    seeds = iter(range(10**6))
    for name in ("paper", "tls", "ml", "ml_physical"):
        est.names = [name] if name == "paper" else ["paper", name]
        stats = wall(lambda: est.run("EM", next(seeds)), args.repeat)
        row(name + ("" if name == "paper" else " (+ the paper's LS: the ML start)"), stats, *MS)


if __name__ == "__main__":
    main()
