"""How the model scales with the joints: a new robot's first calls (compiling) and the cost of a call, against
Pinocchio's ``aba`` measured in the same run.

    python benchmarks/bench_scale.py [--joints 6 12 24 48] [--repeat 7] [--expanded]

Compiling: for each joint count, a fresh Python process with an empty compile cache (``FFSR_CACHE``) builds a
serial chain and makes its first ``forward_dynamics`` and ``generalized_jacobian`` calls: CasADi expressions, C
generation and the C compiler. Printed: the wall time of those two calls, and the CPU time (the process's own
and its compilers'), which a loaded machine inflates less. Two chains: ``varied`` (every joint its own axis,
origin and rotation, so every body its own kinematics function) and ``uniform`` (every joint the same, as the
test suite's chain). ``--expanded`` also compiles every count as one expression (below
``framework.model.STRUCTURED_FROM`` joints, what is used; above, what would be), for comparison.

Calls: for each joint count, the median over ``--repeat`` batches of microseconds per call of the public
``Robot.forward_dynamics`` (arguments checked), the unchecked ``Robot.evaluator("forward_dynamics")`` and
``pinocchio.aba`` from Python, on the varied chain at a random state, each batch of the three interleaved; the
ratio is the median of the batches' ratios. Also the paper's robot (6 joints) with its object.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import framework as fw  # noqa: E402
from framework import model as model_module  # noqa: E402
from framework.urdf import parse_urdf  # noqa: E402

PAPER = ROOT / "studies" / "robots" / "paper6dof.urdf"
OBJECT = dict(link="link6", mass=105.0, com=[0.72, 0.0, 0.0], inertia=np.diag([10.22, 13.22, 13.67]))


def chain_urdf(n: int, varied: bool, seed: int = 0) -> str:
    """A serial chain of ``n`` revolute joints on a 100 kg base, hand at the last link. ``varied``: axes cycle
    through x, y, z, each joint its own origin and rotation and each link its own off-axis inertia."""
    rng = np.random.default_rng(seed)

    def inertial(mass):
        if not varied:
            return f'<inertial><mass value="{mass}"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>'
        d = rng.uniform(0.05, 0.2, 3)
        return (f'<inertial><origin xyz="{rng.uniform(0, 0.3):.3f} {rng.uniform(-0.05, 0.05):.3f} 0"/>'
                f'<mass value="{mass}"/><inertia ixx="{d[1] + d[2]:.4f}" iyy="{d[0] + d[2]:.4f}" '
                f'izz="{d[0] + d[1]:.4f}" ixy="0.01" ixz="0" iyz="0"/></inertial>')

    parts = ['<robot name="chain">', f'<link name="base">{inertial(100)}</link>']
    for i in range(1, n + 1):
        if varied:
            xyz = " ".join(f"{v:.3f}" for v in (rng.uniform(0.2, 0.5), *rng.uniform(-0.1, 0.1, 2)))
            rpy = " ".join(f"{v:.3f}" for v in (*rng.uniform(-1, 1, 2), 0.0))
            axis = ("1 0 0", "0 1 0", "0 0 1")[i % 3]
        else:
            xyz, rpy, axis = "1 0 0", "0 0 0", "0 0 1"
        parent = "base" if i == 1 else f"l{i - 1}"
        parts.append(f'<link name="l{i}">{inertial(1)}</link><joint name="j{i}" type="revolute"><parent link="{parent}"/>'
                     f'<child link="l{i}"/><origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
                     '<limit effort="100" velocity="10" lower="-3" upper="3"/></joint>')
    parts.append(f'<link name="hand"/><joint name="jh" type="fixed"><parent link="l{n}"/><child link="hand"/></joint>')
    return "\n".join(parts + ["</robot>"])


def first_calls(n: int, varied: bool, expanded: bool) -> dict:
    """In this (fresh) process: build the chain, call forward_dynamics and generalized_jacobian once."""
    if expanded:
        model_module.STRUCTURED_FROM = 10**6
    cpu, children, start = time.process_time(), resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    robot = fw.Robot(parse_urdf(chain_urdf(n, varied), "chain.urdf"))
    x = robot.state()
    robot.forward_dynamics(x, np.zeros(n))
    robot.generalized_jacobian(x)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    compilers = after.ru_utime - children.ru_utime + after.ru_stime - children.ru_stime
    return {"wall": time.perf_counter() - start, "cpu": time.process_time() - cpu + compilers, "compilers": compilers}


def cold(n: int, varied: bool, expanded: bool) -> dict:
    """:func:`first_calls` in a fresh process with an empty compile cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, FFSR_CACHE=cache)
        args = [sys.executable, __file__, "--first-calls", str(n), "varied" if varied else "uniform",
                "expanded" if expanded else "default"]
        out = subprocess.run(args, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def pinocchio_of(urdf_text: str):
    import pinocchio as pin

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "robot.urdf"
        path.write_text(urdf_text)
        model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    model.gravity.setZero()
    return pin, model, model.createData()


def batches(calls: dict, repeat: int, count: int) -> dict:
    """Microseconds per call of each of ``calls`` over ``repeat`` batches of ``count``, interleaved."""
    times = {name: [] for name in calls}
    for f in calls.values():
        f()
    for _ in range(repeat):
        for name, f in calls.items():
            start = time.perf_counter()
            for _ in range(count):
                f()
            times[name].append((time.perf_counter() - start) / count * 1e6)
    return times


def call_row(label: str, robot, pin_call, x, tau, repeat: int) -> None:
    evaluator = robot.evaluator("forward_dynamics")
    times = batches({"public": lambda: robot.forward_dynamics(x, tau), "unchecked": lambda: evaluator(x, tau),
                     "aba": pin_call}, repeat, 5000)
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = {k: statistics.median([a / b for a, b in zip(times[k], times["aba"])]) for k in ("public", "unchecked")}
    print(f"  {label:<26} {med['aba']:8.2f} {med['public']:8.2f} ({ratio['public']:.2f}x) "
          f"{med['unchecked']:8.2f} ({ratio['unchecked']:.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--joints", type=int, nargs="+", default=[6, 12, 24, 48])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--expanded", action="store_true", help="also compile every count as one expression")
    parser.add_argument("--first-calls", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.first_calls:
        n, kind, mode = args.first_calls
        print(json.dumps(first_calls(int(n), kind == "varied", mode == "expanded")))
        return

    print(f"ffsr scale benchmark: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; "
          f"structured graphs from {model_module.STRUCTURED_FROM} joints")
    print("\nfirst forward_dynamics + generalized_jacobian of a new robot, cold compile cache [s]:")
    print(f"  {'joints':>6} {'chain':<8} {'form':<11} {'wall':>7} {'CPU':>7} {'of it compilers':>16}")
    for n in args.joints:
        for varied in (True, False):
            forms = [False, True] if args.expanded and n >= model_module.STRUCTURED_FROM else [False]
            for expanded in forms:
                r = cold(n, varied, expanded)
                form = "expression" if expanded or n < model_module.STRUCTURED_FROM else "structured"
                print(f"  {n:>6} {'varied' if varied else 'uniform':<8} {form:<11} {r['wall']:7.2f} {r['cpu']:7.2f} "
                      f"{r['compilers']:16.2f}", flush=True)

    try:
        import pinocchio  # noqa: F401
    except ImportError:
        print("\n(Pinocchio not installed: pip install pin; no call times)")
        return
    print(f"\nforward dynamics per call [µs], median of {args.repeat} batches (ratio: to aba, batch by batch):")
    print(f"  {'robot':<26} {'pin.aba':>8} {'public (checked)':>17} {'unchecked':>15}")
    rng = np.random.default_rng(0)
    robot = fw.load_robot(PAPER).with_payload(**OBJECT)
    pin, model, data = pinocchio_of(PAPER.read_text())
    model.inertias[model.getJointId("joint6")] = pin.Inertia(OBJECT["mass"], np.array(OBJECT["com"]), OBJECT["inertia"])
    q, v, t = pin.randomConfiguration(model), rng.normal(size=model.nv), rng.normal(size=model.nv)
    x, tau = robot.zero_momentum_state(rng.uniform(-1, 1, 6), rng.normal(size=6)), rng.normal(size=6)
    call_row("paper6dof (6, with object)", robot, lambda: pin.aba(model, data, q, v, t), x, tau, args.repeat)
    for n in args.joints:
        text = chain_urdf(n, varied=True)
        robot = fw.Robot(parse_urdf(text, "chain.urdf"))
        pin, model, data = pinocchio_of(text)
        q, v, t = pin.randomConfiguration(model), rng.normal(size=model.nv), rng.normal(size=model.nv)
        x = robot.state(q=rng.uniform(-1, 1, n), qd=rng.normal(size=n), v_B=rng.normal(size=3), w_B=rng.normal(size=3))
        call_row(f"varied chain, {n} joints", robot, lambda: pin.aba(model, data, q, v, t), x, rng.normal(size=n),
                 args.repeat)


if __name__ == "__main__":
    main()
