"""Reading robots: structure, fixed-joint merging, payload swap, and every refusal's message."""

import numpy as np
import pytest

from conftest import PAPER_URDF, PLANAR_URDF, random_state

import framework as fw
from framework.errors import ModelError
from framework.urdf import parse_urdf


def test_paper6dof_structure(paper):
    assert paper.joint_names == [f"joint{i}" for i in range(1, 7)]
    assert paper.total_mass == pytest.approx(2125.0)
    x = paper.state()
    p, R = paper.hand_pose(x)
    # straight pose: base mass centre to joint 1 1.50 m, then sum of a_i + b_i
    # the hand frame is link 6's, the paper's frame: first axis along the arm, third on joint 6's axis (+y)
    assert np.allclose(p, [1.5 + 0.26 + 2.5 + 2.5 + 0.5 + 0.26 + 0.26, 0, 0])
    assert np.allclose(R, [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    assert paper.inertial("link6").mass == 5.0


def test_planar_robot_stays_in_its_plane():
    robot = fw.load_robot(PLANAR_URDF)
    assert robot.n == 2
    x0 = robot.rest_state([0.3, 0.8])
    traj = fw.simulate(robot, x0, 2.0, torque=lambda t, x: np.array([0.2 * np.sin(3 * t), -0.1]), rtol=1e-10)
    assert np.abs(traj.r_B[:, 2]).max() < 1e-12
    assert np.abs(traj.w_B[:, :2]).max() < 1e-12
    assert np.abs(traj.w_B[:, 2]).max() > 1e-3


LINK = """<link name="{name}"><inertial><origin xyz="{com}"/><mass value="{m}"/>
  <inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial></link>"""


def two_body(extra_link="", extra_joint="", joint_type="revolute", hand=True, arm_inertia=(0.1, 0.2, 0.25),
             base_mass=10.0):
    ixx, iyy, izz = arm_inertia
    return f"""<robot name="t">
  {LINK.format(name="base", com="0 0 0", m=base_mass, ixx=1, iyy=1, izz=1)}
  {LINK.format(name="arm", com="0.5 0 0", m=2, ixx=ixx, iyy=iyy, izz=izz)}
  <joint name="j1" type="{joint_type}"><parent link="base"/><child link="arm"/>
    <origin xyz="1 0 0"/><axis xyz="0 0 1"/></joint>
  {extra_link}{extra_joint}
  {'<link name="hand"/><joint name="h" type="fixed"><parent link="arm"/><child link="hand"/><origin xyz="1 0 0"/></joint>' if hand else ''}
</robot>"""


def test_fixed_joint_merges_inertia():
    """An arm split in two links by a fixed joint has the dynamics of the same arm as one body."""
    split = two_body(
        extra_link=LINK.format(name="tip", com="0 0.1 0", m=1.0, ixx=0.01, iyy=0.02, izz=0.02),
        extra_joint='<joint name="f" type="fixed"><parent link="arm"/><child link="tip"/><origin xyz="0.8 0 0" rpy="0 0 0.5"/></joint>',
    )
    robot = fw.Robot(parse_urdf(split, "split.urdf"))
    assert robot.n == 1 and robot.total_mass == pytest.approx(13.0)
    arm = robot.inertial("arm")
    # by hand: tip's mass centre in the arm frame (0.8, 0, 0) + Rz(0.5) (0, 0.1, 0)
    c_tip = np.array([0.8 - 0.1 * np.sin(0.5), 0.1 * np.cos(0.5), 0.0])
    assert np.allclose(arm.com, (2 * np.array([0.5, 0, 0]) + 1 * c_tip) / 3)
    # the merged body gives the same dynamics as one link with those parameters
    one = fw.Robot(parse_urdf(two_body(), "one.urdf")).with_payload("arm", arm.mass, arm.com, arm.inertia)
    x = random_state(robot, 0)
    assert np.allclose(robot.forward_dynamics(x, [0.3]), one.forward_dynamics(x, [0.3]), rtol=1e-12)
    assert robot.inertial("tip") is arm or robot.inertial("tip") == arm  # a merged link maps to its body


def test_with_payload_changes_only_that_body(paper):
    heavy = paper.with_payload("link6", 105.0, [0.72, 0, 0], np.diag([10.22, 13.22, 13.67]))
    assert heavy.total_mass == pytest.approx(2225.0) and paper.total_mass == pytest.approx(2125.0)
    assert heavy.inertial("link5") == paper.inertial("link5")
    x = paper.state(q=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert not np.allclose(heavy.generalized_jacobian(x), paper.generalized_jacobian(x))
    with pytest.raises(ModelError, match="payload for link 'link6': mass must be positive"):
        paper.with_payload("link6", 0.0, [0, 0, 0], np.eye(3))
    with pytest.raises(ModelError, match="triangle inequality"):
        paper.with_payload("link6", 1.0, [0, 0, 0], np.diag([1.0, 1.0, 3.0]))
    with pytest.raises(ModelError, match="no link named 'link9'"):
        paper.with_payload("link9", 1.0, [0, 0, 0], np.eye(3))
    with pytest.raises(ModelError, match="mass centre and inertia must be finite"):
        paper.with_payload("link6", 1.0, [np.nan, 0, 0], np.eye(3))
    with pytest.raises(ModelError, match="mass centre and inertia must be finite"):
        paper.with_payload("link6", 1.0, [0, 0, 0], np.diag([1.0, 1.0, np.inf]))


REFUSALS = {
    "malformed XML": ("<robot name='x'><link name='base'>", r"bad\.urdf: not well-formed XML at line 1"),
    "unsupported joint": (two_body(joint_type="prismatic"), r"<joint name=\"j1\">: unsupported joint type 'prismatic'"),
    "not positive definite": (two_body(arm_inertia=(0.1, -0.2, 0.25)), r"<link name=\"arm\"> <inertial>: inertia is not positive definite"),
    "triangle inequality": (two_body(arm_inertia=(0.1, 0.1, 0.5)), r"<link name=\"arm\"> <inertial>:.*triangle inequality"),
    "negative mass": (two_body().replace('<mass value="2"', '<mass value="-2"'), r"<link name=\"arm\"> <inertial>: mass must be"),
    "undefined parent": (two_body().replace('<parent link="base"/>', '<parent link="nowhere"/>'), r"<joint name=\"j1\">: parent link 'nowhere' is not defined"),
    "two roots": (two_body(extra_link='<link name="stray"/>'), r"expected one root link .* found 2"),
    "massless base": (two_body(base_mass=0.0).replace('ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"', 'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"', 1),
                      r"the base link 'base' has no mass"),
    "zero axis": (two_body().replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>'), r"<joint name=\"j1\"> <axis xyz>: the axis is the zero vector"),
    "bad number": (two_body().replace('<origin xyz="1 0 0"/>', '<origin xyz="1 zero 0"/>', 1), r"<joint name=\"j1\"> <origin xyz>: expected 3 numbers"),
    "massless moving link": (two_body(extra_link='<link name="ghost"/>', extra_joint='<joint name="g" type="revolute"><parent link="arm"/><child link="ghost"/><axis xyz="1 0 0"/></joint>'),
                             r"<joint name=\"g\"> moves only massless links"),
    "second parent": (two_body(extra_joint='<joint name="j2" type="revolute"><parent link="base"/><child link="arm"/></joint>'),
                      r"<joint name=\"j2\">: link 'arm' already has a parent joint"),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_refusals_name_file_element_and_problem(case):
    text, pattern = REFUSALS[case]
    with pytest.raises(ModelError, match=pattern):
        parse_urdf(text, "bad.urdf")


def test_missing_hand_frame_and_file(tmp_path):
    path = tmp_path / "nohand.urdf"
    path.write_text(two_body(hand=False))
    with pytest.raises(ModelError, match=r"nohand\.urdf: no hand frame 'hand' \(links: base, arm\)"):
        fw.load_robot(path)
    assert fw.load_robot(path, hand="arm").n == 1
    with pytest.raises(ModelError, match=r"missing\.urdf: cannot read the robot file"):
        fw.load_robot(tmp_path / "missing.urdf")


def test_robot_is_picklable(paper_loaded):
    import pickle

    clone = pickle.loads(pickle.dumps(paper_loaded))
    x = random_state(paper_loaded, 1)
    assert np.array_equal(clone.forward_dynamics(x, np.ones(6)), paper_loaded.forward_dynamics(x, np.ones(6)))


def test_paper_file_is_the_one_shipped():
    assert PAPER_URDF.exists() and "paper6dof" in PAPER_URDF.read_text()
