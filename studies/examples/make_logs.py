"""Write the example logs of studies/examples/records.toml: the paper's robot carrying its object (Table 1),
six one-joint trials (1 rad in pi/2 s from the straight pose), sampled at 100 Hz with white sensor noise,
9 significant digits; the joint accelerations are left out (the reader derives them from the fit).

    python studies/examples/make_logs.py
"""

from pathlib import Path

import numpy as np

import framework as fw
from framework.identification import Trial, add_noise, exact_record, run_trial
from framework.identification.logs import write_log

HERE = Path(__file__).resolve().parent
SIGMA = {"q": 1e-3, "qd": 1e-2, "v_B": 1e-3, "w_B": 1e-3, "a_B": 1e-2, "alpha_B": 1e-2}
SIGNALS = ("q", "qd", "v_B", "w_B", "a_B", "alpha_B")


def main() -> None:
    robot = fw.load_robot(HERE.parent / "robots" / "paper6dof.urdf")
    true = robot.with_payload("link6", 105.0, [0.72, 0.0, 0.0], np.diag([10.22, 13.22, 13.67]))
    (HERE / "logs").mkdir(exist_ok=True)
    for j in range(1, 7):
        trial = Trial(f"joint {j}", (0.0,) * 6, {f"joint{j}": 1.0}, np.pi / 2)
        record = add_noise(exact_record(run_trial(true, trial, 100.0)), SIGMA, np.random.default_rng([7, j]))
        write_log(HERE / "logs" / f"trial_{j}.csv", record, robot.joint_names, SIGNALS, digits=9)


if __name__ == "__main__":
    main()
