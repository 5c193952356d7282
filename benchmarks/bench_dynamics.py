"""Speed of the model functions and of a simulation, against Pinocchio in the same run.

    python benchmarks/bench_dynamics.py [--repeat 7]

Prints the median (and spread) of several repeats for: our forward dynamics,
J* and H* through the public Robot methods (compiled C, and CasADi's
interpreter for reference), Pinocchio's aba and crba called from Python on
the same URDF (if installed), and the wall time of a 10 s simulation with
each as the right-hand side. Also the time to build and compile a model.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import framework as fw  # noqa: E402
from framework.compiled import Evaluator  # noqa: E402
from framework.model import build_functions  # noqa: E402
from timing import per_call, row, wall  # noqa: E402

URDF = ROOT / "studies" / "robots" / "paper6dof.urdf"
OBJECT = dict(link="link6", mass=105.0, com=[0.72, 0.0, 0.0], inertia=np.diag([10.22, 13.22, 13.67]))


def pinocchio_setup(robot, x):
    import pinocchio as pin
    from scipy.spatial.transform import Rotation

    model = pin.buildModelFromUrdf(str(URDF), pin.JointModelFreeFlyer())
    model.gravity.setZero()
    model.inertias[model.getJointId("joint6")] = pin.Inertia(OBJECT["mass"], np.array(OBJECT["com"]), OBJECT["inertia"])
    data = model.createData()
    parts = robot.split(x)
    R = Rotation.from_quat(parts["quat_B"]).as_matrix()
    q = np.concatenate([parts["r_B"], parts["quat_B"], *[[np.cos(a), np.sin(a)] for a in parts["q"]]])
    v = np.concatenate([R.T @ parts["v_B"], R.T @ parts["w_B"], parts["qd"]])
    return pin, model, data, q, v


def pinocchio_rhs(pin, model, data, nq):
    """State [q (nq), v (nv)] in Pinocchio's layout; the q rate from v by hand (free flyer + cos/sin joints)."""
    zero6 = np.zeros(6)

    def rhs(t, y, tau):
        q, v = y[:nq], y[nq:]
        a = pin.aba(model, data, q, v, np.concatenate([zero6, tau]))
        quat = q[3:7]
        x_, y_, z_, w_ = quat
        R = np.array([[1 - 2 * (y_ * y_ + z_ * z_), 2 * (x_ * y_ - z_ * w_), 2 * (x_ * z_ + y_ * w_)],
                      [2 * (x_ * y_ + z_ * w_), 1 - 2 * (x_ * x_ + z_ * z_), 2 * (y_ * z_ - x_ * w_)],
                      [2 * (x_ * z_ - y_ * w_), 2 * (y_ * z_ + x_ * w_), 1 - 2 * (x_ * x_ + y_ * y_)]])
        w = v[3:6]  # body-frame angular velocity: dq/dt = q (x) (w, 0) / 2
        dquat = 0.5 * np.array([w_ * w[0] + y_ * w[2] - z_ * w[1], w_ * w[1] + z_ * w[0] - x_ * w[2],
                                w_ * w[2] + x_ * w[1] - y_ * w[0], -(x_ * w[0] + y_ * w[1] + z_ * w[2])])
        cs = q[7:].reshape(-1, 2)
        dcs = np.column_stack([-cs[:, 1], cs[:, 0]]) * v[6:, None]
        return np.concatenate([R @ v[:3], dquat, dcs.ravel(), a])

    return rhs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    from scipy.integrate import solve_ivp

    print("ffsr dynamics benchmark: paper6dof with its object (6 joints), medians of", args.repeat, "repeats")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["FFSR_CACHE"] = cache
        import framework.model as model_module

        model_module._FUNCTION_CACHE.clear()
        t = time.perf_counter()
        robot = fw.load_robot(URDF).with_payload(**OBJECT)
        robot.forward_dynamics(robot.state(), np.zeros(6))
        cold = time.perf_counter() - t
        model_module._FUNCTION_CACHE.clear()
        t = time.perf_counter()
        robot = fw.load_robot(URDF).with_payload(**OBJECT)
        robot.forward_dynamics(robot.state(), np.zeros(6))
        warm = time.perf_counter() - t
    print(f"\nfirst forward_dynamics call: {cold:.2f} s cold (CasADi expressions + compiling it to C), {warm:.2f} s from the cache")

    rng = np.random.default_rng(0)
    x = robot.zero_momentum_state(rng.uniform(-1, 1, 6), rng.normal(size=6))
    tau = rng.normal(size=6)

    print("\nper call [µs], through the public Robot methods:")
    row("forward_dynamics(x, tau)   compiled C", per_call(lambda: robot.forward_dynamics(x, tau), repeat=args.repeat), "µs")
    row("generalized_jacobian(x)    compiled C", per_call(lambda: robot.generalized_jacobian(x), repeat=args.repeat), "µs")
    row("generalized_inertia(x)     compiled C (H*, c*)", per_call(lambda: robot.generalized_inertia(x), repeat=args.repeat), "µs")
    row("control_terms(x)           compiled C (all RAC terms)", per_call(lambda: robot.control_terms(x), repeat=args.repeat), "µs")
    interpreted = {f.name(): Evaluator(f, {f.n_in() - 1: robot.params}) for f in build_functions(robot.description, robot.hand)}
    row("forward dynamics           CasADi interpreter", per_call(lambda: interpreted["forward_dynamics"](x, tau), 2000, args.repeat), "µs")
    row("generalized Jacobian       CasADi interpreter", per_call(lambda: interpreted["generalized_jacobian"](x), 2000, args.repeat), "µs")

    try:
        pin, model, data, q, v = pinocchio_setup(robot, x)
    except ImportError:
        pin = None
        print("  (Pinocchio not installed: pip install pin)")
    if pin is not None:
        tt = np.concatenate([np.zeros(6), tau])
        row("pinocchio.aba (Python call)", per_call(lambda: pin.aba(model, data, q, v, tt), repeat=args.repeat), "µs")
        row("pinocchio.crba (Python call)", per_call(lambda: pin.crba(model, data, q), repeat=args.repeat), "µs")
        a_ours = robot.forward_dynamics(x, tau)[19:]
        a_pin = pin.aba(model, data, q, v, tt)[6:]
        print(f"  (same joint accelerations: max difference {np.abs(a_ours - a_pin).max():.1e})")

    print("\n10 s simulation, zero torque from a moving zero-momentum state [s wall]:")
    for method, rtol in (("DOP853", 1e-8), ("DOP853", 1e-10), ("RK45", 1e-8)):
        atol = rtol * 1e-2
        row(f"ffsr.simulate        {method} rtol {rtol:g}",
            wall(lambda: fw.simulate(robot, x, 10.0, method=method, rtol=rtol, atol=atol, dt=None), args.repeat), "s")
        zero = np.zeros(6)
        row(f"solve_ivp(robot.forward_dynamics) {method} rtol {rtol:g}",
            wall(lambda: solve_ivp(lambda t, y: robot.forward_dynamics(y, zero), (0, 10), x, method=method,
                                   rtol=rtol, atol=atol), args.repeat), "s")
        if pin is not None:
            rhs = pinocchio_rhs(pin, model, data, model.nq)
            y0 = np.concatenate([q, v])
            row(f"solve_ivp(Pinocchio aba rhs)      {method} rtol {rtol:g}",
                wall(lambda: solve_ivp(lambda t, y: rhs(t, y, zero), (0, 10), y0, method=method, rtol=rtol,
                                       atol=atol), args.repeat), "s")


if __name__ == "__main__":
    main()
