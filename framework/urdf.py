"""Reading a free-floating robot from URDF.

The root link of the file is the free-floating base. Revolute and continuous
joints are the robot's degrees of freedom; a fixed joint merges its child link
into the parent body (inertia summed) and keeps the child's frame as a named
*frame* of that body, which is how a massless ``hand`` link marks the
end-effector. The result is a :class:`Description`: bodies in topological
order (parents first), each with its joint and inertial parameters in its own
frame, and every URDF link as a frame of some body. Nothing here is symbolic.

Each joint's ``<limit lower upper velocity effort>`` is read into :class:`JointLimit` (a continuous joint has
no position limits; an absent attribute, or an absent ``<limit>``, is no limit: infinite); visual and collision
elements are ignored.
:func:`write_inertial` writes an identified body back into a copy of the file.
"""

from __future__ import annotations

import os
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .config import read_text
from .errors import ModelError
from .inertia import sharp
from .spatial import rpy_matrix, skew_np

SUPPORTED_JOINTS = ("revolute", "continuous", "fixed")


@dataclass(frozen=True)
class Inertial:
    """Inertial parameters of one body, in the body's frame.

    ``com`` is the mass centre from the frame origin; ``inertia`` the 3x3
    rotational inertia about the mass centre.
    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    def combined(self, other: "Inertial") -> "Inertial":
        """The two bodies rigidly joined (both given in the same frame)."""
        m = self.mass + other.mass
        if m == 0.0:
            return self
        c = (self.mass * self.com + other.mass * other.com) / m
        inertia = np.zeros((3, 3))
        for part in (self, other):
            d = skew_np(part.com - c)
            inertia += part.inertia - part.mass * d @ d  # parallel axis
        return Inertial(m, c, inertia)

    def transformed(self, R: np.ndarray, t: np.ndarray) -> "Inertial":
        """The same body described in a frame where this frame sits at (t, R)."""
        return Inertial(self.mass, t + R @ self.com, R @ self.inertia @ R.T)

    def vector(self) -> np.ndarray:
        """``(m, com(3), I#)``: the layout of the model's parameters (see :func:`framework.inertia.sharp`)."""
        return np.array([self.mass, *self.com, *sharp(self.inertia)])


@dataclass(frozen=True)
class JointLimit:
    """A joint's limits from its ``<limit>``: position ``lower`` and ``upper`` (rad), ``velocity`` (rad/s) and
    ``effort`` (N m); infinite where the file sets none (a continuous joint's position, an absent attribute)."""

    lower: float = -np.inf
    upper: float = np.inf
    velocity: float = np.inf
    effort: float = np.inf


@dataclass(frozen=True)
class Body:
    """A rigid body of the model: a URDF link plus the links fixed to it.

    ``origin_xyz`` and ``origin_R`` place the body frame in its parent body's
    frame at zero joint angle; the joint turns the body about ``axis`` (a unit
    vector in the body frame). The base has ``parent == -1`` and no joint.
    """

    name: str
    parent: int
    joint: str | None
    axis: np.ndarray | None
    origin_xyz: np.ndarray
    origin_R: np.ndarray
    inertial: Inertial
    limit: JointLimit = JointLimit()


@dataclass(frozen=True)
class Frame:
    """A named frame fixed to body ``body`` at ``(xyz, R)`` in that body's frame."""

    body: int
    xyz: np.ndarray
    R: np.ndarray


@dataclass(frozen=True)
class Description:
    """A free-floating robot as read from a URDF file."""

    name: str
    source: str
    bodies: tuple[Body, ...]
    frames: dict[str, Frame] = field(default_factory=dict)

    @property
    def joint_names(self) -> list[str]:
        return [b.joint for b in self.bodies[1:]]

    def body_index(self, name: str) -> int:
        """Index of the body that carries link ``name`` (a merged link maps to its body)."""
        if name not in self.frames:
            raise ModelError(f"{self.source}: no link named '{name}' (links: {', '.join(self.frames)})")
        return self.frames[name].body

    def with_inertial(self, body: int, inertial: Inertial) -> "Description":
        bodies = list(self.bodies)
        bodies[body] = replace(bodies[body], inertial=inertial)
        return replace(self, bodies=tuple(bodies))


# --- parsing --------------------------------------------------------------------------


MAGNITUDE = 1e100  # no value of a robot file may exceed this (SI units): products of a few stay finite


def _floats(text: str | None, n: int, where: str, default: tuple[float, ...]) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = [float(s) for s in text.split()]
    except ValueError:
        raise ModelError(f"{where}: expected {n} numbers, got '{text}'") from None
    if len(values) != n or not np.all(np.isfinite(values)):
        raise ModelError(f"{where}: expected {n} finite numbers, got '{text}'")
    if not np.all(np.abs(values) <= MAGNITUDE):
        raise ModelError(f"{where}: {text!r} is beyond {MAGNITUDE:g} in magnitude (SI units): the dynamics multiply "
                         "such values and would overflow")
    return np.array(values)


def _number(element: ET.Element | None, attribute: str, where: str, default: float | None = None) -> float:
    if element is None or element.get(attribute) is None:
        if default is None:
            raise ModelError(f"{where}: missing attribute '{attribute}'")
        return default
    return float(_floats(element.get(attribute), 1, f"{where} attribute '{attribute}'", ())[0])


def _origin(element: ET.Element, where: str) -> tuple[np.ndarray, np.ndarray]:
    origin = element.find("origin")
    if origin is None:
        return np.zeros(3), np.eye(3)
    xyz = _floats(origin.get("xyz"), 3, f"{where} <origin xyz>", (0.0, 0.0, 0.0))
    rpy = _floats(origin.get("rpy"), 3, f"{where} <origin rpy>", (0.0, 0.0, 0.0))
    return xyz, rpy_matrix(rpy)


def check_inertial(inertial: Inertial, where: str, tol: float = 1e-9) -> None:
    """Refuse non-physical inertial parameters: negative mass, inertia not positive definite,
    principal moments breaking the triangle inequality, or inertia on a massless body."""
    m, I = inertial.mass, inertial.inertia
    if not np.isfinite(m) or m < 0:
        raise ModelError(f"{where}: mass must be a finite non-negative number, got {m}")
    if not (np.all(np.isfinite(inertial.com)) and np.all(np.isfinite(I))):
        raise ModelError(f"{where}: mass centre and inertia must be finite, got com {inertial.com.tolist()}")
    if not np.allclose(I, I.T, atol=1e-12, rtol=0):
        raise ModelError(f"{where}: inertia is not symmetric")
    if m == 0:
        if np.any(I != 0):
            raise ModelError(f"{where}: a massless link must have zero inertia")
        return
    moments = np.linalg.eigvalsh(I)
    scale = max(moments.max(), 1e-300)
    if moments.min() <= tol * scale:
        raise ModelError(
            f"{where}: inertia is not positive definite (principal moments {np.array2string(moments, precision=4)})"
        )
    a, b, c = moments
    if a + b < c * (1 - tol):
        raise ModelError(
            f"{where}: principal moments {a:.6g}, {b:.6g}, {c:.6g} break the triangle inequality "
            f"({a:.6g} + {b:.6g} < {c:.6g}): no rigid body has this inertia"
        )


def _inertial(link: ET.Element, where: str) -> Inertial:
    element = link.find("inertial")
    if element is None:
        return Inertial(0.0, np.zeros(3), np.zeros((3, 3)))
    xyz, R = _origin(element, f"{where} <inertial>")
    mass = _number(element.find("mass"), "value", f"{where} <inertial><mass>")
    inertia = element.find("inertia")
    if inertia is None:
        raise ModelError(f"{where} <inertial>: missing <inertia>")
    get = {k: _number(inertia, k, f"{where} <inertia>", 0.0) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    I = np.array(
        [
            [get["ixx"], get["ixy"], get["ixz"]],
            [get["ixy"], get["iyy"], get["iyz"]],
            [get["ixz"], get["iyz"], get["izz"]],
        ]
    )
    result = Inertial(mass, xyz, R @ I @ R.T)
    check_inertial(result, f"{where} <inertial>")
    return result


def parse_urdf(text: str, source: str = "<string>") -> Description:
    """Build a :class:`Description` from URDF text; ``source`` names it in messages."""
    root = _xml_root(text, source)
    links = _links(root, source)
    joints = _joints(root, links, source)
    roots = [name for name in links if name not in joints]
    if len(roots) != 1:
        raise ModelError(f"{source}: expected one root link (the free-floating base), found {len(roots)}: {roots}")
    bodies, frames = _walk(roots[0], links, joints, source)
    if len(frames) != len(links):
        raise ModelError(f"{source}: links {sorted(set(links) - set(frames))} are not connected to the base (a cycle?)")
    description = Description(root.get("name") or Path(source).stem, source, tuple(bodies), frames)
    _check_masses(description)
    return description


def _xml_root(text: str, source: str, keep_comments: bool = False) -> ET.Element:
    """The ``<robot>`` element of URDF text."""
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)) if keep_comments else None
    try:
        root = ET.fromstring(text, parser=parser)
    except ET.ParseError as exc:
        line, col = exc.position
        raise ModelError(f"{source}: not well-formed XML at line {line}, column {col}") from None
    except ValueError as exc:  # e.g. an encoding declaration the parser cannot honour
        raise ModelError(f"{source}: cannot parse the XML ({exc})") from None
    if root.tag != "robot":
        raise ModelError(f"{source}: root element is <{root.tag}>, expected <robot>")
    return root


def _links(root: ET.Element, source: str) -> dict[str, ET.Element]:
    """The ``<link>`` elements by name (each name once)."""
    links: dict[str, ET.Element] = {}
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise ModelError(f"{source}: a <link> has no name")
        if name in links:
            raise ModelError(f"{source}: <link name=\"{name}\"> is defined twice")
        links[name] = link
    if not links:
        raise ModelError(f"{source}: no <link> elements")
    return links


def _joints(root: ET.Element, links: dict[str, ET.Element], source: str) -> dict[str, dict]:
    """Every ``<joint>``, keyed by its child link: name, kind, parent link, origin and unit axis."""
    joints: dict[str, dict] = {}
    names: set[str] = set()
    for joint in root.findall("joint"):
        name = joint.get("name")
        where = f"{source}: <joint name=\"{name}\">"
        if not name:
            raise ModelError(f"{source}: a <joint> has no name")
        if name in names:
            raise ModelError(f"{where} is defined twice (joint names must be unique)")
        names.add(name)
        kind = joint.get("type")
        if kind not in SUPPORTED_JOINTS:
            raise ModelError(f"{where}: unsupported joint type '{kind}' (supported: {', '.join(SUPPORTED_JOINTS)})")
        parent, child = (_joint_end(joint, end, links, where) for end in ("parent", "child"))
        if child in joints:
            raise ModelError(f"{where}: link '{child}' already has a parent joint (a tree is required)")
        xyz, R = _origin(joint, where)
        axis = None if kind == "fixed" else _axis(joint, where)
        joints[child] = dict(name=name, kind=kind, parent=parent, xyz=xyz, R=R, axis=axis,
                             limit=_limit(joint, kind, where))
    return joints


def _limit(joint: ET.Element, kind: str, where: str) -> JointLimit:
    """The joint's ``<limit>``: a continuous joint's position is unlimited whatever the file says; an absent
    attribute is no limit. Refused: ``lower`` not below ``upper``, a velocity or effort that is not positive."""
    element = joint.find("limit")
    if element is None or kind == "fixed":
        return JointLimit()
    get = {k: _number(element, k, f"{where} <limit>", np.inf if k != "lower" else -np.inf)
           for k in ("lower", "upper", "velocity", "effort")}
    if kind == "continuous":
        get["lower"], get["upper"] = -np.inf, np.inf
    if not get["lower"] < get["upper"]:
        raise ModelError(f"{where} <limit>: lower {get['lower']:g} must be below upper {get['upper']:g}")
    for k in ("velocity", "effort"):
        if not get[k] > 0:
            raise ModelError(f"{where} <limit>: {k} must be positive, got {get[k]:g}")
    return JointLimit(**get)


def _joint_end(joint: ET.Element, end: str, links: dict, where: str) -> str:
    """The link named by the joint's ``<parent>`` or ``<child>`` (which must be defined)."""
    element = joint.find(end)
    link = None if element is None else element.get("link")
    if link is None:
        raise ModelError(f"{where}: missing <{end} link=...>")
    if link not in links:
        raise ModelError(f"{where}: {end} link '{link}' is not defined")
    return link


def _axis(joint: ET.Element, where: str) -> np.ndarray:
    """The joint's unit axis (URDF default: x)."""
    element = joint.find("axis")
    axis = _floats(element.get("xyz") if element is not None else None, 3, f"{where} <axis xyz>", (1.0, 0.0, 0.0))
    norm = np.linalg.norm(axis)
    if norm < 1e-12:
        raise ModelError(f"{where} <axis xyz>: the axis is the zero vector")
    return axis / norm


def _walk(base: str, links: dict[str, ET.Element], joints: dict[str, dict], source: str):
    """Bodies in depth-first order from ``base`` (fixed joints merged) and every link as a frame.

    Iterative (an explicit stack), so a long chain needs no recursion; children are visited in
    the file's order.
    """
    children: dict[str, list[str]] = {name: [] for name in links}
    for child, joint in joints.items():
        children[joint["parent"]].append(child)
    bodies: list[Body] = []
    inertials: list[Inertial] = []
    frames: dict[str, Frame] = {}
    stack = [(base, -1, np.zeros(3), np.eye(3), None)]  # (link, body or parent body, xyz, R, movable joint)
    while stack:
        link, body, xyz, R, joint = stack.pop()
        if joint is not None or body < 0:  # the link starts a body: the base, or the child of a moving joint
            bodies.append(Body(link, body, None if joint is None else joint["name"],
                               None if joint is None else joint["axis"], xyz, R, None,
                               JointLimit() if joint is None else joint["limit"]))
            inertials.append(Inertial(0.0, np.zeros(3), np.zeros((3, 3))))
            body, xyz, R = len(bodies) - 1, np.zeros(3), np.eye(3)
        frames[link] = Frame(body, xyz, R)
        own = _inertial(links[link], f"{source}: <link name=\"{link}\">").transformed(R, xyz)
        inertials[body] = inertials[body].combined(own)
        for child in reversed(children[link]):
            j = joints[child]
            cxyz, cR = xyz + R @ j["xyz"], R @ j["R"]
            stack.append((child, body, cxyz, cR, None if j["kind"] == "fixed" else j))
    return [replace(b, inertial=i) for b, i in zip(bodies, inertials)], frames


def _check_masses(description: Description) -> None:
    """The base needs mass, and every joint must move something with inertia."""
    base = description.bodies[0]
    if base.inertial.mass <= 0:
        raise ModelError(f"{description.source}: the base link '{base.name}' has no mass; a free-floating base needs one")
    has_mass = [b.inertial.mass > 0 for b in description.bodies]
    for i in range(len(description.bodies) - 1, 0, -1):
        if has_mass[i]:
            has_mass[description.bodies[i].parent] = True
    for body, massive in zip(description.bodies[1:], has_mass[1:]):
        if not massive:
            raise ModelError(
                f"{description.source}: <joint name=\"{body.joint}\"> moves only massless links: its dynamics are singular"
            )


def load_description(path: str | Path) -> Description:
    """Read and check a URDF file."""
    path = Path(path)
    return parse_urdf(read_text(path, "robot file", ModelError), str(path))


# --- writing --------------------------------------------------------------------------

_PROLOG = re.compile(r"(?:\s+|<\?.*?\?>|<!--.*?-->|<!DOCTYPE[^>\[]*>)*", re.S)  # before <robot>


def _number_text(v: float) -> str:
    return repr(float(v))  # the shortest text that reads back as the same float


def write_inertial(source: str | Path, link: str, inertial: Inertial, out: str | Path, note: str = "") -> Path:
    """Write a copy of the URDF ``source`` to ``out`` in which the body carrying ``link`` has ``inertial``.

    ``inertial``: mass, mass centre from the ``link`` frame origin and inertia about the mass
    centre, in the ``link`` frame (as :meth:`Robot.with_payload`); it is the whole body's, the
    link and everything fixed to it. It goes into ``link``'s ``<inertial>``, with a comment
    saying it was identified (and ``note``); the ``<inertial>`` of every other link of that body
    is replaced by a comment, so nothing is counted twice. ``link`` may itself be fixed to its
    body's link: the reader places its inertial by the fixed joints, as ``with_payload`` does.
    Everything else in the file stays as it was. Refused: an unknown link, a link of the base
    body (known, not identified), a non-physical ``inertial``, and ``out`` the same file as
    ``source``. The file is written to a temporary name and renamed.
    """
    source, out = Path(source), Path(out)
    where = f"{source}: identified inertial for link '{link}'"
    if out.resolve() == source.resolve() or (out.exists() and source.exists() and os.path.samefile(out, source)):
        raise ModelError(f"{where}: the output {out} is the source file itself; write to another file")
    text = read_text(source, "robot file", ModelError)
    description = parse_urdf(text, str(source))
    body = description.body_index(link)
    if body == 0:
        raise ModelError(f"{where}: '{link}' is part of the base body '{description.bodies[0].name}', "
                         "whose parameters are known, not identified")
    inertial = Inertial(float(inertial.mass), np.asarray(inertial.com, dtype=float).reshape(3),
                        np.asarray(inertial.inertia, dtype=float).reshape(3, 3))
    if not inertial.mass > 0:
        raise ModelError(f"{where}: mass must be positive, got {inertial.mass}")
    check_inertial(inertial, where)

    root = _xml_root(text, str(source), keep_comments=True)
    merged = {name for name, frame in description.frames.items() if frame.body == body}
    for element in root.findall("link"):
        name = element.get("name")
        if name == link:
            _set_inertial(element, inertial, link, note)
        elif name in merged:
            _remove_inertial(element, link)
    xml = ET.tostring(root, encoding="unicode")
    xml = re.sub(r"(<!--.*?-->)| />", lambda m: m.group(1) or "/>", xml, flags=re.S)  # ET writes "<a />"
    result = _PROLOG.match(text).group(0) + xml + "\n"  # the prolog (declaration, comments) as it was
    parse_urdf(result, str(out))  # never write a file the reader refuses
    _write_atomically(out, result, source.stat().st_mode & 0o777)
    return out


def _remove_inertial(element: ET.Element, link: str) -> None:
    """Replace the link's ``<inertial>`` (counted in the identified body ``link``) by a comment in place."""
    old = element.find("inertial")
    if old is None:
        return
    index, tail = list(element).index(old), old.tail
    element.remove(old)
    comment = ET.Comment(f" inertial removed: included in the identified inertial of link '{link}' ")
    comment.tail = tail
    element.insert(index, comment)


def _set_inertial(element: ET.Element, inertial: Inertial, link: str, note: str) -> None:
    """Put ``inertial`` into the link ``element`` (where its old one was, else first), after a comment."""
    old = element.find("inertial")
    if old is not None:
        index, tail = list(element).index(old), old.tail
        element.remove(old)
    else:
        index, tail = 0, element.text
    before = element.text if index == 0 else element[index - 1].tail
    new = ET.Element("inertial")
    ET.SubElement(new, "origin", xyz=" ".join(map(_number_text, inertial.com)), rpy="0 0 0")
    mass = ET.SubElement(new, "mass", value=_number_text(inertial.mass))
    if before and not before.strip():
        mass.tail = before + "  "  # the inertia on a line of its own, as in the files
    I = inertial.inertia
    ET.SubElement(new, "inertia", ixx=_number_text(I[0, 0]), ixy=_number_text(I[0, 1]), ixz=_number_text(I[0, 2]),
                  iyy=_number_text(I[1, 1]), iyz=_number_text(I[1, 2]), izz=_number_text(I[2, 2]))
    said = " ".join(f"identified inertial of the whole body (link '{link}' and the links fixed to it) {note}".split())
    comment = ET.Comment(" " + re.sub("-(?=-)", "- ", said) + " ")  # "--" may not appear in a comment
    comment.tail, new.tail = before, tail
    element.insert(index, new)
    element.insert(index, comment)


def _write_atomically(out: Path, text: str, mode: int) -> None:
    """Write ``text`` to a temporary file beside ``out`` and rename it into place."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, mode)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
