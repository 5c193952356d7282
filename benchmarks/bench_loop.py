"""Speed of the closed loop: one right-hand side (RAC + plant) and the 6 s Fig. 5 run, beside their floor.

    python benchmarks/bench_loop.py [--repeat 7]

Prints the median (and spread) of: one right-hand-side call of the reference loop (the Python RAC around its
compiled terms, then the plant's forward dynamics) and of the compiled loop (the law and the plant fused into
one CasADi function, controllers.loop.fused_function); the wall time of the Fig. 5 run (nominal model, continuous
control, 6 s) with each; and the floor measured in the same run: the run's right-hand-side count times the
cost of the compiled terms it needs (control_terms and forward_dynamics, one call each), and the compiled loop's
run per run of 40 integrated side by side (one solver for all). Then the sampled
loop at 100 Hz, ideal and with Table 3 sensor noise through the Kalman filter, one run alone and per run of
40 stepping side by side (the loop engine, controllers/loop.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controllers.closed_loop import runs, simulate_closed_loop  # noqa: E402
from controllers.feedback import suite  # noqa: E402
from controllers.loop import fused_function  # noqa: E402
from framework.compiled import Evaluator  # noqa: E402
from framework.identification.sensors import TABLE3_NOISE  # noqa: E402
from framework.studies import load_config, tracking  # noqa: E402
from timing import per_call, row, wall  # noqa: E402

SOLVER = dict(method="DOP853", rtol=1e-10, atol=1e-12, dt=0.01)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    config = load_config(ROOT / "studies" / "controllers.toml")
    s = tracking.setup(config)
    spec = next(c for c in s.choices if c.model == "nominal" and c.type == "rac")
    controller = s.controller(spec)
    x = s.x0.copy()
    forward, terms = s.plant.evaluator("forward_dynamics"), controller.model.evaluator("control_terms")
    law = controller.compiled_law()
    rhs = Evaluator(fused_function(s.plant, law), {2 + i: v for i, v in enumerate([s.plant.params, *law.inputs])}).call
    print(f"Closed loop of the Fig. 5 task ({s.plant.name}, nominal model), medians of {args.repeat} repeats:")
    reference_rhs = per_call(lambda: forward(x, controller(1.0, x)[0]), calls=5000, repeat=args.repeat)
    fast_rhs = per_call(lambda: rhs(1.0, x), calls=20000, repeat=args.repeat)
    terms_cost = per_call(lambda: (terms(x), forward(x, np.zeros(6))), calls=20000, repeat=args.repeat)
    row("right-hand side, reference (Python RAC + plant)", reference_rhs, "µs")
    row("right-hand side, compiled (law + plant, one call)", fast_rhs, "µs")
    row("the compiled terms alone (control_terms + forward)", terms_cost, "µs")
    for loop in ("reference", "compiled"):
        run = simulate_closed_loop(s.plant, s.controller(spec), s.x0, 6.0, loop=loop, **SOLVER)
        nfev = run.trajectory.solver["nfev"]
        stats = wall(lambda: simulate_closed_loop(s.plant, s.controller(spec), s.x0, 6.0, loop=loop, **SOLVER),
                     repeat=args.repeat)
        row(f"Fig. 5 run (6 s, continuous), {loop} loop", stats, "ms", 1e3)
        print(f"  {'   its floor: ' + str(nfev) + ' RHS x the compiled terms':<52} "
              f"{nfev * terms_cost[0] * 1e-3:10.3f} ms")
    stats = wall(lambda: runs(s.plant, [s.controller(spec) for _ in range(40)], s.x0, 6.0, None, None, "compiled",
                              None, **SOLVER), repeat=max(3, args.repeat // 2))
    row("  the compiled loop, per run of 40 side by side", tuple(v / 40 for v in stats), "ms", 1e3)
    for name, fb in (("ideal", suite()), ("Table 3 noise, Kalman", suite("inertial", dict(TABLE3_NOISE),
                                                                         estimator="kalman"))):
        stats = wall(lambda: simulate_closed_loop(s.plant, s.controller(spec), s.x0, 6.0, 100.0, feedback=fb,
                                                  loop="compiled", draw=1, **SOLVER), repeat=args.repeat)
        row(f"Fig. 5 run at 100 Hz, compiled, feedback {name}", stats, "ms", 1e3)
        stats = wall(lambda: runs(s.plant, [s.controller(spec) for _ in range(40)], s.x0, 6.0, 100.0, fb, "compiled",
                                  list(range(40)), **SOLVER), repeat=max(3, args.repeat // 2))
        row("  the same, per run of 40 side by side", tuple(v / 40 for v in stats), "ms", 1e3)


if __name__ == "__main__":
    main()
