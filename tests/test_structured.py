"""Large robots: their functions are MX graphs of per-body SX functions, with the numbers of one expression."""

import re

import casadi as ca
import numpy as np

from conftest import SKEWED_URDF, random_state
from test_robustness import chain_urdf

import framework as fw
from framework import model
from framework.urdf import load_description, parse_urdf

DRIFTS = {"generalized_jacobian_drift", "fixed_base_jacobian", "control_terms"}  # outputs from differentiation


def test_every_structured_function_gives_the_expressions_numbers():
    """On a tree with fixed joints merged and skewed axes (every function, CasADi's virtual machine on random
    inputs): the per-body calls make the same operations as the one expression, so the same numbers bit for
    bit; the drifts come from differentiating the graph, whose derivative rules order some sums differently
    (measured 6e-16 relative)."""
    desc = load_description(SKEWED_URDF)
    expression = model.build_functions(desc, "hand", structured=False)
    structured = model.build_functions(desc, "hand", structured=True)
    rng = np.random.default_rng(0)
    for f, g in zip(expression, structured, strict=True):
        assert f.is_a("SXFunction") and g.is_a("MXFunction") and f.name() == g.name()
        assert [f.name_in(i) for i in range(f.n_in())] == [g.name_in(i) for i in range(g.n_in())]
        args = [rng.normal(size=f.size_in(i)) for i in range(f.n_in())]
        for a, b in zip(f.call(args), g.call(args), strict=True):
            a, b = np.array(a), np.array(b)
            if f.name() in DRIFTS:
                assert np.allclose(a, b, rtol=0, atol=1e-14 * np.abs(a).max()), f.name()
            else:
                assert np.array_equal(a, b), f.name()


def test_a_large_robot_compiles_structured_and_its_symbolic_functions_are_sx():
    """From STRUCTURED_FROM joints a robot's compiled functions are the structured ones: compiled, they give
    the one expression's numbers; ``symbolic`` hands out the expanded SX function (for callers that build
    their own expressions on SX symbols), the same numbers again; the checked call refuses as for any robot."""
    n = model.STRUCTURED_FROM + 4
    robot = fw.Robot(parse_urdf(chain_urdf(n), "chain.urdf"))
    assert robot._functions.symbolic["forward_dynamics"].is_a("MXFunction")
    expression = model._Model(robot.description, "hand", structured=False).function("forward_dynamics")
    x, tau = random_state(robot, 2), np.random.default_rng(2).normal(size=n)
    xdot = robot.forward_dynamics(x, tau)
    assert np.array_equal(xdot, np.array(expression(x, tau, robot.params)).ravel())
    sx = robot.symbolic("forward_dynamics")
    assert sx.is_a("SXFunction") and robot.symbolic("forward_dynamics") is sx
    assert np.array_equal(np.array(sx(x, tau, robot.params)).ravel(), xdot)
    y = x.copy()
    y[7 + n - 1] = np.nan  # the last joint angle
    try:
        robot.forward_dynamics(y, tau)
    except fw.errors.InputError as error:
        assert f"x is not finite (q[{n - 1}] = nan)" in str(error)
    else:
        raise AssertionError("a NaN joint angle was not refused")


def test_per_body_functions_are_shared_by_bodies_of_one_geometry_and_named_by_it():
    """A chain of identical joints makes one kinematics function for all of them; a function's name is the step's
    and a digest of its constants and shapes (not a count of what was made before, so the generated code, the
    compile cache's key, does not depend on which robots a process built first)."""
    f = model._Model(parse_urdf(chain_urdf(9), "chain.urdf"), "hand", structured=True).function("link_poses")
    called = [f.instruction_MX(k).which_function().name() for k in range(f.n_instructions())
              if f.instruction_id(k) == ca.OP_CALL]
    kinematics = [name for name in called if name.startswith("joint_kinematics_")]
    assert len(kinematics) == 9 and len(set(kinematics)) == 1
    assert all(re.fullmatch(r"[a-z_]+_[0-9a-f]{12}", name) for name in called)
