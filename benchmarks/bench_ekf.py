"""Speed of the state estimators in the loop: CPU per run and per control step, the EKF against the kinematic filter.

    python benchmarks/bench_ekf.py [--repeat 3] [--runs 60]

A block of runs stepping side by side as before_after_realistic's (``--runs``: 10 draws of the true and nominal
models and four identified-like ones, the Fig. 5 task at 100 Hz for 6 s, 1 N m of actuator noise), under: the
ideal feedback (the loop's own cost: the floor), Table 3 noise with the kinematic Kalman filter (today's),
Table 3 noise with the EKF, the spacecraft suite with the EKF, and the online RAC with its momentum fit (its
estimator rows only). Prints the median CPU seconds per run and microseconds per run and control step, and each
estimator's cost above the floor measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controllers.closed_loop import runs  # noqa: E402
from controllers.feedback import suite  # noqa: E402
from controllers.gains import pole_placement  # noqa: E402
from controllers.online import OnlineRAC  # noqa: E402
from controllers.paths import StraightLinePath  # noqa: E402
from controllers.rac import ResolvedAccelerationController  # noqa: E402
from framework.identification.sensors import TABLE3_NOISE  # noqa: E402
from framework.model import load_robot  # noqa: E402

STEPS, GAINS = 600, pole_placement(4.0, 1.0)
EKF = {"model_sigma": 10.0, "substeps": 1}  # before_after_realistic's


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--runs", type=int, default=60)
    args = parser.parse_args()
    robot = load_robot(ROOT / "studies" / "robots" / "paper6dof.urdf")
    plant = robot.with_payload("link6", 105.0, [0.72, 0, 0], np.diag([10.22, 13.22, 13.67]))
    paper = robot.with_payload("link6", 103.4, [0.72, 0, 0], np.diag([11.02, 11.29, 14.31]))
    x0 = plant.rest_state(np.radians([0, 75, -60, 60, 90, 90]))
    p0, R0 = plant.hand_pose(x0)
    path = StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)
    models = [plant, robot, paper, paper, paper, paper]
    draws = list(range(max(1, args.runs // len(models))))

    def block(online: bool = False):
        if online:
            return [OnlineRAC(robot, path, GAINS, "link6") for _ in draws], draws
        return [ResolvedAccelerationController(m, path, GAINS) for m in models for _ in draws], draws * len(models)

    cases = [("ideal feedback (the floor)", suite("ideal", torque_sigma=1.0), False),
             ("Table 3, kinematic Kalman", suite("inertial", dict(TABLE3_NOISE), estimator="kalman",
                                                 torque_sigma=1.0), False),
             ("Table 3, ekf", suite("inertial", dict(TABLE3_NOISE), estimator="ekf", torque_sigma=1.0, ekf=EKF), False),
             ("spacecraft, ekf", suite("spacecraft", estimator="ekf", torque_sigma=1.0, ekf=EKF), False),
             ("spacecraft, ekf, online RAC (momentum fit)", suite("spacecraft", estimator="ekf", torque_sigma=1.0,
                                                                     ekf=EKF), True)]
    print(f"CPU per run (median of {args.repeat}), blocks of side-by-side runs, {STEPS} steps each")
    floor = None
    for label, fb, online in cases:
        controllers, seeds = block(online)
        runs(plant, controllers[:2], x0, 0.05, 100.0, fb, "compiled", seeds[:2], dt=0.01)  # loads, compiles
        times = []
        for _ in range(args.repeat):
            controllers, seeds = block(online)
            t = time.process_time()
            runs(plant, controllers, x0, 6.0, 100.0, fb, "compiled", seeds, dt=0.01)
            times.append((time.process_time() - t) / len(controllers))
        per_run = statistics.median(times)
        floor = per_run if floor is None else floor
        print(f"  {label:<48} {per_run * 1e3:8.1f} ms per run  {per_run / STEPS * 1e6:7.1f} us per step  "
              f"(+{(per_run - floor) / STEPS * 1e6:6.1f} us over the floor; {len(controllers)} runs)")


if __name__ == "__main__":
    main()
