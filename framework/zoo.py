"""A seeded zoo of free-floating robots: the awkward robots a researcher may bring, as URDF.

:func:`specimen` draws one robot from a seed: a base of 200 to 5000 kg (log-uniform) carrying one arm, or two (a
tree: the hand on one of them, a second arm of one or two joints on the other side), 3 to 9 revolute joints in
all. An arm is designed as a plausible manipulator (:data:`ARMS`: a yaw, pitches and rolls, long upper arm and
forearm, short wrist links), every nominal axis tilted by 10 to 25 deg, every joint offset a few cm off the link's
line; then every link gets a frame of its own, turned by 20 to 70 deg from the nominal one, and the file is
written in those frames: no joint frame is aligned with its parent link's (each turned by at least
:data:`MIN_FRAME_TURN_RAD`), no joint axis with an axis of its frame (at least :data:`MIN_AXIS_ANGLE_DEG` off
each). Every body has a full inertia tensor with principal axes turned 10 to 40 deg and a mass centre 2 to 8 cm
off its link's axis; the last link of the hand's arm grasps an object of 5 to 30 % of the arm's mass (a box
beyond the link's end, off its axis, principal axes turned 20 to 60 deg): the plant's payload, link and object
together (the robot file holds the link alone: the nominal model). Joints carry ``<limit lower upper velocity
effort>`` (one in four, and any whose range would span a turn, continuous).

For its task (the 6-D hand pose when the hand's arm has 6 or more joints, else the 3-D hand position) the
generator also picks a start pose and a straight-line hand path that stay away from singularities: the path is
followed by resolved rates (minimum norm, zero momentum) on the robot carrying its object, and a candidate is
kept only if the smallest singular value of the task's rows of the generalized Jacobian ``J*`` is at least 1.5
:data:`SIGMA_MIN` at the start and stays above :data:`SIGMA_MIN` along it. The joint limits of the file are then
set around the joint motion along that path, :data:`LIMIT_MARGIN` beyond it on each side, so that identification
trials from the start pose fit; the efforts are 20 times what turning everything beyond a joint at 1 rad/s^2
takes.

The same seed gives the same robot, file and path (NumPy's ``default_rng``); :func:`zoo` gives a list.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from controllers.paths import StraightLinePath
from controllers.computed_torque import position_rate
from controllers.task import hand_error

from .errors import ModelError
from .model import Robot
from .urdf import Inertial, parse_urdf

SIGMA_MIN = 0.2  # the task Jacobian's smallest singular value along the path (m, or m and rad, per rad)
LIMIT_MARGIN = 1.2  # rad beyond the path's joint range, on each side, before a joint becomes a limited one
TASK_GAIN = 10.0  # 1/s: the resolved rates' pull back onto the path (closed-loop inverse kinematics)
ATTEMPTS = 20  # start poses and paths tried per robot
REDRAWS = 5  # robots drawn per seed before giving up


@dataclass(frozen=True)
class Specimen:
    """One robot of the zoo and its task.

    ``urdf`` the robot file's text (the hand's last link without its object); ``payload`` the grasped
    object's body as :meth:`Robot.with_payload` takes it (``link``, ``mass``, ``com``, ``inertia``: the link
    and the object together); ``task`` ``"pose"`` or ``"position"``; ``q0`` the start pose (rad, at rest);
    ``displacement`` (m) and ``rotation`` (rad, a rotation vector in Σ_I; zero for a position task) of the
    hand path over ``duration`` s; ``sigma_min`` the smallest singular value of the task Jacobian found along
    it; ``arm`` the joints of the hand's arm, ``other`` those of the second arm (a tree) or none.
    """

    name: str
    seed: int
    urdf: str
    payload: dict
    task: str
    q0: tuple
    displacement: tuple
    rotation: tuple
    duration: float
    sigma_min: float
    arm: tuple
    other: tuple
    base_mass: float
    payload_fraction: float  # the grasped object's mass over the hand's arm's (links only)

    @property
    def joints(self) -> int:
        return len(self.arm) + len(self.other)

    @property
    def tree(self) -> bool:
        return bool(self.other)

    def robot(self) -> Robot:
        """The nominal robot (the file as it is: the hand's link without its object)."""
        return Robot(parse_urdf(self.urdf, f"zoo:{self.name}"))

    def plant(self) -> Robot:
        """The robot carrying its object: the true robot."""
        return self.robot().with_payload(**self.payload)

    def start(self, plant: Robot) -> np.ndarray:
        """The start state: at rest at ``q0``, the system's mass centre at Σ_I's origin."""
        return plant.rest_state(np.asarray(self.q0))

    def path(self, plant: Robot) -> StraightLinePath:
        """The hand path from the plant's hand pose at the start state."""
        p0, R0 = plant.hand_pose(self.start(plant))
        return StraightLinePath(p0, R0, np.asarray(self.displacement), np.asarray(self.rotation), self.duration)

    def write(self, folder) -> Path:
        """Write the robot file into ``folder`` as ``<name>.urdf``; its path."""
        path = Path(folder) / f"{self.name}.urdf"
        path.write_text(self.urdf)
        return path


# --- drawing the robot -----------------------------------------------------------------------------------
#
# An arm is designed in nominal frames (every link along its frame's x axis, all frames aligned at zero joint
# angles, joint axes from ARM_AXES each tilted 10-25 deg); then every link gets its own frame, turned from
# the nominal one by a random rotation, and the file describes joints, axes and inertias in those turned
# frames. The robot is a plausible manipulator with slightly skewed axes; its file has no aligned frame.

# The hand's arm by joint count: each joint's nominal axis (x roll, y pitch, z yaw) and its link, upper case a
# long one (an upper arm or forearm, 0.8-1.6 m), lower case a short one (0.15-0.35 m)
ARMS = {3: "zYY", 4: "zYYy", 5: "zYYxy", 6: "zYYxyx", 7: "zyXyXyx", 8: "zyXyXyxy", 9: "zyXyXyxyx"}
OTHER_ARM = "zY"  # the second arm of a tree (its first one or two joints)
MIN_AXIS_ANGLE_DEG = 15.0  # every joint axis at least this far from each axis of its own frame
MIN_FRAME_TURN_RAD = 0.15  # every joint frame turned at least this far from its parent link's frame


def _unit(v) -> np.ndarray:
    return np.asarray(v, float) / np.linalg.norm(v)


def _turn(rng, low_deg: float, high_deg: float) -> Rotation:
    """A rotation by ``low_deg`` to ``high_deg`` about a random axis."""
    return Rotation.from_rotvec(np.radians(rng.uniform(low_deg, high_deg)) * _unit(rng.normal(size=3)))


def _rotated_inertia(rng, moments, turn_deg=(10.0, 40.0)) -> np.ndarray:
    """A full inertia tensor: principal ``moments`` about axes turned by ``turn_deg`` about a random axis (the
    largest moment first lowered to 95 % of the other two's sum, or to the middle one: the triangle inequality
    with room)."""
    moments = np.array(moments, float)
    order = np.argsort(moments)
    a, b, c = moments[order]
    moments[order[2]] = max(b, min(c, 0.95 * (a + b)))
    R = _turn(rng, *turn_deg).as_matrix()
    return R @ np.diag(moments) @ R.T


def _link_inertial(rng, length: float, mass: float) -> Inertial:
    """A link along x (nominal frame): a rod of radius 4-9 cm, moments perturbed by up to 25 %, principal axes
    turned by 10-40 deg, mass centre 30-70 % along and 2-8 cm off the axis."""
    r = rng.uniform(0.04, 0.09)
    along, across = mass * r * r / 2, mass * (3 * r * r + length * length) / 12
    moments = np.array([along, across, across]) * rng.uniform(0.75, 1.25, 3)
    com = np.array([length * rng.uniform(0.3, 0.7), *(rng.uniform(0.02, 0.08, 2) * rng.choice([-1, 1], 2))])
    return Inertial(mass, com, _rotated_inertia(rng, moments))


def _object_inertial(rng, length: float, mass: float) -> Inertial:
    """The grasped object (nominal frame of its link): a box of 0.2-0.6 m sides beyond the link's end, its mass
    centre 3-12 cm off the link's axis, principal axes turned by 20-60 deg."""
    sides = rng.uniform(0.2, 0.6, 3)
    moments = mass / 12 * np.array([sides[1] ** 2 + sides[2] ** 2, sides[0] ** 2 + sides[2] ** 2,
                                    sides[0] ** 2 + sides[1] ** 2])
    com = np.array([length + rng.uniform(0.1, 0.3), *(rng.uniform(0.03, 0.12, 2) * rng.choice([-1, 1], 2))])
    return Inertial(mass, com, _rotated_inertia(rng, moments, (20.0, 60.0)))


@dataclass
class _Link:
    """A body of the drawing: its joint (name, parent link, axis and origin in the nominal frames), the
    rotation of its frame from the nominal one, its length along the nominal x and its inertial (nominal)."""

    name: str
    joint: str
    parent: str
    axis: np.ndarray
    origin: np.ndarray  # joint origin in the parent's nominal frame
    turn: np.ndarray  # link frame = nominal frame @ turn
    length: float
    inertial: Inertial
    attach: np.ndarray = field(default_factory=lambda: np.eye(3))  # nominal frame in the parent's nominal one
    effort: float = 0.0
    velocity: float = 10.0  # rad/s (set from the path by _limits)
    limits: tuple | None = None  # (lower, upper); None: a continuous joint


@dataclass
class _Draft:
    """A robot being drawn: its base, links (parents first) and hand frame."""

    name: str
    base: Inertial
    links: dict = field(default_factory=dict)  # name -> _Link
    hand: tuple = ()  # (link, xyz in its nominal frame, turn)

    def turn_of(self, link: str) -> np.ndarray:
        return np.eye(3) if link == "base" else self.links[link].turn

    def urdf(self) -> str:
        """The robot file: every joint, axis and inertia in the turned link frames."""
        out = [f'<?xml version="1.0"?>\n<!-- ffsr robot zoo: {self.name} (framework/zoo.py) -->\n'
               f'<robot name="{self.name}">\n  <link name="base">\n{_inertial_xml(self.base, "    ")}  </link>\n']
        for link in self.links.values():
            parent = self.turn_of(link.parent)
            R = parent.T @ link.attach @ link.turn
            limit = f'effort="{float(link.effort)!r}" velocity="{float(link.velocity)!r}"'
            if link.limits is not None:
                limit = f'lower="{float(link.limits[0])!r}" upper="{float(link.limits[1])!r}" {limit}'
            inertial = link.inertial.transformed(link.turn.T, np.zeros(3))
            out.append(f'  <joint name="{link.joint}" type="{"continuous" if link.limits is None else "revolute"}">\n'
                       f'    <parent link="{link.parent}"/><child link="{link.name}"/>\n'
                       f'    <origin xyz="{_text(parent.T @ link.origin)}" rpy="{_text(_rpy_of(R))}"/>'
                       f'<axis xyz="{_text(link.turn.T @ link.axis)}"/>\n    <limit {limit}/>\n  </joint>\n'
                       f'  <link name="{link.name}">\n{_inertial_xml(inertial, "    ")}  </link>\n')
        link, xyz, turn = self.hand
        R = self.links[link].turn.T @ turn
        out.append(f'  <joint name="tool" type="fixed">\n    <parent link="{link}"/><child link="hand"/>\n'
                   f'    <origin xyz="{_text(self.links[link].turn.T @ xyz)}" rpy="{_text(_rpy_of(R))}"/>\n'
                   "  </joint>\n  <link name=\"hand\"/>\n</robot>\n")
        return "".join(out)


def _rpy_of(R: np.ndarray) -> np.ndarray:
    """URDF's roll, pitch, yaw of a rotation (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    return Rotation.from_matrix(R).as_euler("xyz")


def _text(v) -> str:
    return " ".join(repr(float(a)) for a in v)


def _inertial_xml(inertial: Inertial, indent: str) -> str:
    I, c = inertial.inertia, inertial.com
    ixx, ixy, ixz, iyy, iyz, izz = (repr(float(v)) for v in (I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2]))
    return (f'{indent}<inertial><origin xyz="{_text(c)}"/><mass value="{float(inertial.mass)!r}"/>\n'
            f'{indent}  <inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/>'
            '</inertial>\n')


def _frame_turn(rng, parent_turn: np.ndarray, nominal_axis: np.ndarray) -> np.ndarray:
    """A link frame's rotation from its nominal frame: 20-70 deg about a random axis, redrawn until the joint
    frame is turned from its parent link's frame and the joint axis is skewed in it (module constants)."""
    while True:
        turn = _turn(rng, 20.0, 70.0).as_matrix()
        relative = Rotation.from_matrix(parent_turn.T @ turn).magnitude()
        axis = turn.T @ nominal_axis
        off = np.degrees(np.arccos(np.clip(np.abs(axis), 0.0, 1.0))).min()
        if relative >= MIN_FRAME_TURN_RAD and off >= MIN_AXIS_ANGLE_DEG:
            return turn


def _arm(rng, draft: _Draft, prefix: str, letters: str, attach: np.ndarray, origin: np.ndarray) -> list:
    """Append an arm of :data:`ARMS` ``letters`` to the base: joint axes near the nominal ones (tilted 10-25 deg),
    links along their nominal x, the first joint at ``origin`` of the base, its nominal frame ``attach``; its
    joint names."""
    names, parent = [], "base"
    for k, (letter, length) in enumerate(zip(letters, _lengths(rng, letters))):
        name, child = f"{prefix}{k + 1}", f"{prefix}{k + 1}_link"
        e = np.eye(3)["xyz".index(letter.lower())]
        axis = Rotation.from_rotvec(np.radians(rng.uniform(10, 25)) * _unit(np.cross(e, rng.normal(size=3)))).apply(e)
        if parent == "base":
            xyz = origin
        else:
            xyz = np.array([draft.links[parent].length, *(rng.uniform(0.01, 0.06, 2) * rng.choice([-1, 1], 2))])
        turn = _frame_turn(rng, draft.turn_of(parent) if parent != "base" else attach.T, axis)
        mass = float(rng.uniform(8.0, 30.0) * length + 1.0)
        draft.links[child] = _Link(child, name, parent, axis, xyz, turn, float(length),
                                   _link_inertial(rng, float(length), mass), attach if parent == "base" else np.eye(3))
        names.append(name)
        parent = child
    return names


def _lengths(rng, letters: str) -> np.ndarray:
    """Link lengths (m) of an arm of :data:`ARMS`: 0.8-1.6 for a long link, 0.15-0.35 for a short one."""
    return np.array([rng.uniform(0.8, 1.6) if c.isupper() else rng.uniform(0.15, 0.35) for c in letters])


def _draft(rng, joints: int, tree: bool, name: str) -> tuple[_Draft, list, list]:
    """A robot of ``joints`` joints (a tree: two arms): its draft and the joint names of the hand's arm and
    of the other arm."""
    other_count = min(int(rng.integers(1, 3)), joints - 3) if tree else 0
    arm_count = joints - other_count
    base_mass = float(np.exp(rng.uniform(np.log(200.0), np.log(5000.0))))
    size = 0.5 * (base_mass / 1000.0) ** (1 / 3) + 0.3  # m: the base's half-size grows with its mass
    base_moments = base_mass * (2 * size) ** 2 / 6 * rng.uniform(0.7, 1.3, 3)
    draft = _Draft(name, Inertial(base_mass, rng.uniform(-0.1, 0.1, 3) * size, _rotated_inertia(rng, base_moments)))
    arm = _arm(rng, draft, "a", ARMS[arm_count], np.eye(3), np.array([size, *rng.uniform(-0.3, 0.3, 2) * size]))
    other = []
    if other_count:
        other = _arm(rng, draft, "b", OTHER_ARM[:other_count], Rotation.from_euler("z", np.pi).as_matrix(),
                     np.array([-size, *rng.uniform(-0.3, 0.3, 2) * size]))
    last = f"a{arm_count}_link"
    draft.hand = (last, np.array([draft.links[last].length, *rng.uniform(-0.05, 0.05, 2)]),
                  _frame_turn(rng, draft.links[last].turn, np.eye(3)[0]))
    return draft, arm, other


def _efforts(draft: _Draft, names: list, payload_mass: float) -> None:
    """Each joint's effort: 20 times what turning everything beyond it (the object included) at 1 rad/s^2
    about it takes, as a rod of the arm's length beyond the joint; at least 10 N m."""
    links = [link for link in draft.links.values() if link.joint in names]
    for k, link in enumerate(links):
        beyond = links[k:]
        mass = sum(b.inertial.mass for b in beyond) + payload_mass
        lever = sum(b.length for b in beyond)
        link.effort = float(np.ceil(20.0 * mass * lever**2 / 3 + 10.0))


# --- the task: a start pose and a path away from singularities -------------------------------------------

TASK_ROWS = {"pose": slice(0, 6), "position": slice(0, 3), "orientation": slice(3, 6)}


def task_of(arm_joints: int) -> str:
    """The zoo's task for a hand on an arm of ``arm_joints`` joints: the pose from 6 joints, else the position."""
    return "pose" if arm_joints >= 6 else "position"


def _follow(plant: Robot, x0: np.ndarray, path: StraightLinePath, task: str, t_end: float, samples: int):
    """The resolved-rate motion along ``path`` (minimum-norm rates of the task's rows of ``J*``, zero momentum,
    :data:`TASK_GAIN` on the task error) from the rest state ``x0``: joint angles, joint rates and the smallest
    singular value of the task Jacobian at ``samples`` instants; None if it comes within :data:`SIGMA_MIN` of
    a singularity (it stops there) or fails."""
    n, rows, layout = plant.n, TASK_ROWS[task], plant.layout

    def rates(t, pos):
        c = plant.control_terms(np.concatenate([pos, np.zeros(6 + n)]))
        U, s, Vt = np.linalg.svd(c["J_star"][rows], full_matrices=False)
        target = path(t)
        b = target.twist[rows] - TASK_GAIN * hand_error(c["p"], c["R"], target)[rows]
        qd = Vt.T @ ((U.T @ b) / s)
        return plant.zero_momentum_state(pos[layout.q], qd, r_B=pos[layout.r_B], quat_B=pos[layout.quat_B]), s[-1]

    def near_singular(t, pos):
        return rates(t, pos)[1] - SIGMA_MIN
    near_singular.terminal = True

    with np.errstate(all="ignore"):
        sol = solve_ivp(lambda t, pos: position_rate(rates(t, pos)[0], n), (0.0, t_end), x0[layout.position],
                        t_eval=np.linspace(0.0, t_end, samples), rtol=1e-6, atol=1e-8, events=near_singular)
    if sol.status != 0 or not np.all(np.isfinite(sol.y)):
        return None
    states = [rates(t, pos) for t, pos in zip(sol.t, sol.y.T)]
    return sol.y[layout.q].T, np.array([layout.view(x).qd for x, _ in states]), np.array([s for _, s in states])


def _start(rng, plant: Robot, task: str, tries: int = 100) -> np.ndarray:
    """The best of ``tries`` bent start poses (each joint 0.4 to 1.3 rad either way: far from a straight arm) by
    the smallest singular value of the task's rows of ``J*``."""
    poses = rng.uniform(0.4, 1.3, (tries, plant.n)) * rng.choice([-1.0, 1.0], (tries, plant.n))
    sigma = [task_sigma(plant, plant.state(q), task) for q in poses]  # (J* does not depend on the base position)
    return poses[int(np.argmax(sigma))]


def task_sigma(plant: Robot, x: np.ndarray, task: str) -> float:
    """The smallest singular value of the task's rows of ``J*`` at state ``x``."""
    return float(np.linalg.svd(plant.control_terms(x)["J_star"][TASK_ROWS[task]], compute_uv=False)[-1])


def _path(rng, task: str, reach: float) -> tuple[np.ndarray, np.ndarray, float]:
    """A hand path drawn at random: displacement (15-30 % of the arm's reach), rotation (10-25 deg; none for a
    position task) and duration (3-4 s)."""
    displacement = _unit(rng.normal(size=3)) * rng.uniform(0.15, 0.3) * reach
    rotation = (np.radians(rng.uniform(10, 25)) * _unit(rng.normal(size=3)) if task != "position"
                else np.zeros(3))
    return displacement, rotation, float(rng.uniform(3.0, 4.0))


def specimen(seed: int, joints: int | None = None, tree: bool | None = None) -> Specimen:
    """The zoo's robot of ``seed`` (module docstring): ``joints`` (3 to 9) and ``tree`` (two arms) drawn from the
    seed unless given. When no start pose and path of :data:`ATTEMPTS` keep away from singularities, the robot
    is drawn again from the same generator (up to :data:`REDRAWS` times; then a
    :class:`~framework.errors.ModelError`)."""
    rng = np.random.default_rng(seed)
    joints = int(rng.integers(3, 10)) if joints is None else int(joints)
    tree = bool(rng.random() < 0.3) if tree is None else bool(tree)
    if not 3 <= joints <= 9 or (tree and joints < 4):
        raise ModelError(f"zoo: {joints} joints{' in a tree' if tree else ''}; the zoo draws 3 to 9 (a tree at "
                         "least 4: the hand's arm needs 3)")
    for _ in range(REDRAWS):
        found = _attempt(rng, seed, joints, tree)
        if found is not None:
            return found
    raise ModelError(f"zoo: seed {seed} ({joints} joints): in {REDRAWS} robots no start pose and path of {ATTEMPTS} "
                     f"tried keeps the task Jacobian's smallest singular value above {SIGMA_MIN}")


def _attempt(rng, seed: int, joints: int, tree: bool) -> Specimen | None:
    """A robot drawn from ``rng`` with its start pose and path, or None if none of :data:`ATTEMPTS` fits."""
    name = f"zoo{seed}"
    draft, arm, other = _draft(rng, joints, tree, name)
    link = draft.links[f"a{len(arm)}_link"]
    arm_mass = sum(draft.links[f"a{k + 1}_link"].inertial.mass for k in range(len(arm)))
    obj = _object_inertial(rng, link.length, float(rng.uniform(0.05, 0.30)) * arm_mass)
    body = link.inertial.combined(obj).transformed(link.turn.T, np.zeros(3))  # in the link's own frame
    payload = {"link": link.name, "mass": body.mass, "com": body.com, "inertia": body.inertia}
    _efforts(draft, arm, obj.mass)
    _efforts(draft, other, 0.0)
    robot = Robot(parse_urdf(draft.urdf(), f"zoo:{name}"))
    plant = robot.with_payload(**payload)
    task = task_of(len(arm))
    reach = sum(draft.links[f"a{k + 1}_link"].length for k in range(len(arm)))
    for _ in range(ATTEMPTS):
        q0 = _start(rng, plant, task)
        displacement, rotation, duration = _path(rng, task, reach)
        x0 = plant.rest_state(q0)
        if task_sigma(plant, x0, task) < 1.5 * SIGMA_MIN:
            continue
        p0, R0 = plant.hand_pose(x0)
        motion = _follow(plant, x0, StraightLinePath(p0, R0, displacement, rotation, duration), task,
                         duration + 1.0, 41)
        if motion is None or motion[2].min() < SIGMA_MIN:
            continue
        q, qd, sigma = motion
        _limits(rng, draft, robot.joint_names, q, qd)
        return Specimen(name, seed, draft.urdf(), payload, task, tuple(q0), tuple(displacement), tuple(rotation),
                        duration, float(sigma.min()), tuple(arm), tuple(other), draft.base.mass, obj.mass / arm_mass)
    return None


def _limits(rng, draft: _Draft, names: list, q: np.ndarray, qd: np.ndarray) -> None:
    """Joint limits around the joint motion along the path: :data:`LIMIT_MARGIN` beyond its range on each side
    (a joint whose range would then span a turn, and one in four drawn so, stays continuous); velocity limits
    three times the path's peak rate, at least 2 rad/s."""
    for link in draft.links.values():
        k = names.index(link.joint)
        low, high = q[:, k].min() - LIMIT_MARGIN, q[:, k].max() + LIMIT_MARGIN
        link.limits = None if high - low >= 2 * np.pi or rng.random() < 0.25 else (low, high)
        link.velocity = float(max(2.0, 3.0 * np.abs(qd[:, k]).max()))


def zoo(count: int, first_seed: int = 0, **fixed) -> list[Specimen]:
    """``count`` robots of seeds ``first_seed, first_seed + 1, ...`` (``joints``, ``tree`` as :func:`specimen`)."""
    return [specimen(seed, **fixed) for seed in range(first_seed, first_seed + count)]
