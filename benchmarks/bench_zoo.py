"""Every built-in controller on the robot zoo (the twenty of tests/test_zoo.py) and the paper robot, full paths,
compiled: the table of peak task errors, NMPC's converged fraction, fallback steps and CPU time per step.

    python benchmarks/bench_zoo.py [--robots 20] [--markdown out.md]

Per robot (the task from its hand's arm: the pose from 6 joints, else the position), each over its whole path
and one second of hold: RAC (continuous, the true model), computed torque (the true model), reactionless RAC (a
redundant arm), adaptive RAC from the nominal model at 200 Hz, NMPC with the true model at 20 Hz (up to 7
joints; the rac fallback) and RAC at 20 Hz with the same model, the baseline of NMPC's target (peak error at
most twice RAC's, at least 95 % of the steps converged, median CPU time per step at most 50 ms). The status of a
run is ``ok``, ``diverged`` (a non-finite state or a task error above 0.1 m) or ``failed`` (the controller
raised). The first NMPC step (its cold start) is kept out of the CPU times.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from controllers.adaptive import AdaptiveRAC  # noqa: E402
from controllers.closed_loop import simulate_closed_loop  # noqa: E402
from controllers.computed_torque import ComputedTorque  # noqa: E402
from controllers.gains import pole_placement  # noqa: E402
from controllers.nmpc import NonlinearMPC  # noqa: E402
from controllers.paths import StraightLinePath  # noqa: E402
from controllers.rac import ResolvedAccelerationController  # noqa: E402
from controllers.reactionless import ReactionlessRAC  # noqa: E402
from controllers.task import Task  # noqa: E402
from framework import load_robot, zoo  # noqa: E402
from framework.errors import FrameworkError  # noqa: E402

GAINS = pole_placement(4.0, 1.0)
SOLVER = dict(rtol=1e-10, atol=1e-12, dt=0.01)
DIVERGED_M = 0.1
ZOO = [(1, 3, False), (2, 3, False), (3, 3, False), (21, 3, False), (4, 4, True), (5, 4, False), (6, 4, False),
       (7, 4, False), (22, 4, False), (8, 5, True), (9, 5, False), (10, 5, False), (11, 5, False), (12, 6, True),
       (13, 6, False), (15, 7, True), (16, 7, False), (17, 7, False), (18, 8, True), (20, 9, False)]  # test_zoo's


class Robot:
    """What a row needs: name, plant, nominal model, payload link, start, path, task, t_end."""

    def __init__(self, name, robot, payload, q0, displacement, rotation, duration, task, tree=False):
        self.name, self.robot, self.link, self.tree = name, robot, payload["link"], tree
        self.plant = robot.with_payload(**payload)
        self.x0 = self.plant.rest_state(np.asarray(q0))
        p0, R0 = self.plant.hand_pose(self.x0)
        self.path = StraightLinePath(p0, R0, np.asarray(displacement), np.asarray(rotation), duration)
        self.task, self.t_end = Task(task), duration + 1.0


def paper() -> Robot:
    robot = load_robot(ROOT / "studies" / "robots" / "paper6dof.urdf")
    payload = dict(link="link6", mass=105.0, com=[0.72, 0.0, 0.0], inertia=np.diag([10.22, 13.22, 13.67]))
    return Robot("paper6dof", robot, payload, np.radians([0, 75, -60, 60, 90, 90]), [-2.0, 1.0, 0.0], [0, 0, 0],
                 4.0, "pose")


def of_zoo(seed, joints, tree) -> Robot:
    sp = zoo.specimen(seed, joints, tree)
    return Robot(sp.name, sp.robot(), sp.payload, sp.q0, sp.displacement, sp.rotation, sp.duration, sp.task, tree)


def task_error(r: Robot, run) -> float:
    return float(run.position_error.max() if r.task.dofs != "orientation" else run.orientation_error.max())


def attempt(r: Robot, controller, rate=None) -> dict:
    """A run's peak task error and status (and the run)."""
    try:
        run = simulate_closed_loop(r.plant, controller, r.x0, r.t_end, rate, **SOLVER)
    except (FrameworkError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        return {"peak": float("nan"), "status": "failed", "why": f"{type(exc).__name__}: {exc}", "run": None}
    peak = task_error(r, run)
    return {"peak": peak, "status": "ok" if np.isfinite(peak) and peak <= DIVERGED_M else "diverged", "run": run}


def row(r: Robot) -> dict:
    out = {"robot": r.name, "joints": r.plant.n, "task": r.task.dofs, "tree": r.tree,
           "base_kg": r.plant.description.bodies[0].inertial.mass}
    start = time.perf_counter()
    out["rac"] = attempt(r, ResolvedAccelerationController(r.plant, r.path, GAINS, task=r.task))
    out["computed_torque"] = attempt(r, ComputedTorque(r.plant, r.path, task=r.task))
    if r.task.redundant(r.plant):
        out["reactionless"] = attempt(r, ReactionlessRAC(r.plant, r.path, GAINS, task=r.task))
    out["adaptive"] = attempt(r, AdaptiveRAC(r.robot, r.path, GAINS, r.link, task=r.task), 200.0)
    out["rac_20hz"] = attempt(r, ResolvedAccelerationController(r.plant, r.path, GAINS, task=r.task), 20.0)
    if r.plant.n <= 7:
        nmpc = NonlinearMPC(r.plant, r.path, task=r.task, fallback="rac", gains=GAINS)
        out["nmpc"] = result = attempt(r, nmpc, 20.0)
        if result["run"] is not None:
            d = result["run"].steps.diagnostics
            cpu = d["cpu_time_s"][1:]
            result.update(converged=float(d["converged"].mean()), fallback=int(d["fallback"].sum()),
                          cpu_median_ms=1e3 * float(np.median(cpu)), cpu_max_ms=1e3 * float(cpu.max()))
    out["seconds"] = time.perf_counter() - start
    return out


def text(value: float) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.2e}"


def table(rows: list[dict]) -> str:
    head = ("| robot | joints | task | base kg | RAC | computed torque | reactionless | adaptive (nominal, 200 Hz) | "
            "RAC 20 Hz | NMPC 20 Hz | NMPC / RAC 20 Hz | NMPC converged | fallback steps | NMPC CPU median / max "
            "[ms] | status |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        runs = [r.get(k) for k in ("rac", "computed_torque", "reactionless", "adaptive", "rac_20hz", "nmpc")]
        status = ", ".join(sorted({x["status"] for x in runs if x is not None}))
        peaks = [text(x["peak"]) if x is not None else "-" for x in runs]
        n = r.get("nmpc")
        ratio = f"{n['peak'] / r['rac_20hz']['peak']:.3g}" if n and n["run"] is not None else "-"
        conv = f"{100 * n['converged']:.0f} %" if n and "converged" in n else "-"
        fb = str(n["fallback"]) if n and "fallback" in n else "-"
        cpu = f"{n['cpu_median_ms']:.1f} / {n['cpu_max_ms']:.1f}" if n and "cpu_median_ms" in n else "-"
        lines.append(f"| {r['robot']}{' (tree)' if r['tree'] else ''} | {r['joints']} | {r['task']} | "
                     f"{r['base_kg']:.0f} | " + " | ".join(peaks) + f" | {ratio} | {conv} | {fb} | {cpu} | {status} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=len(ZOO), help="how many of the zoo's twenty")
    parser.add_argument("--markdown", default=None, help="also write the table to this file")
    args = parser.parse_args()
    rows = []
    for robot in [paper()] + [of_zoo(*z) for z in ZOO[: args.robots]]:
        rows.append(row(robot))
        print(f"{robot.name}: {rows[-1]['seconds']:.1f} s", flush=True)
        for key, value in rows[-1].items():
            if isinstance(value, dict) and value.get("status") == "failed":
                print(f"  {key} failed: {value['why']}")
    out = table(rows)
    print("Peak task error [m] of each controller over the whole path (the task: pose or position)\n" + out)
    if args.markdown:
        Path(args.markdown).write_text(out + "\n")


if __name__ == "__main__":
    main()
