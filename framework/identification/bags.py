"""ROS 2 bags: one bag per trial, read into the same :class:`~.logs.Log` as a CSV log, and written from a record.

A bag is a folder (``metadata.yaml`` with SQLite3 or MCAP storage) or a bare ``.mcap`` file, read by the
`rosbags <https://gitlab.com/ternaris/rosbags>`_ package (pure Python: no ROS installation). The topics are named
per trial kind (``[data.topics]`` of the records study, :data:`TOPICS` by default):

* ``joint_states`` (``sensor_msgs/msg/JointState``): ``name``, ``position`` (rad), ``velocity`` (rad/s, optional),
  with the URDF joint names (any order, other joints ignored);
* ``base_twist`` (``geometry_msgs/msg/TwistStamped``): the base link frame origin's linear velocity and the base's
  angular velocity, both in the base link frame (the log format's ``v_B``, ``w_B``);
* ``base_imu`` (``sensor_msgs/msg/Imu``, optional): ``linear_acceleration``, the inertial acceleration of the base
  link frame origin without gravity, in the base link frame (``a_B``); its ``angular_velocity`` is not used.

Time is each message's header stamp (seconds); the base streams are interpolated linearly onto the joint states'
times, which must lie within theirs. What the bag does not give (rates, accelerations) is derived as for a CSV
log (:mod:`~.logs`). A bag that cannot be used raises :class:`~framework.errors.LogError` in one line naming the
file, the topic (as the "column") and the message (as the "row", counted from 1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from ..errors import LogError
from .logs import DEGREE, Log, log_of
from .sensors import Record

TOPICS = {"joint_states": "/joint_states", "base_twist": "/base/twist", "base_imu": ""}  # "": not in the bag
TYPES = {"joint_states": "sensor_msgs/msg/JointState", "base_twist": "geometry_msgs/msg/TwistStamped",
         "base_imu": "sensor_msgs/msg/Imu"}
_STORE = get_typestore(Stores.ROS2_HUMBLE)


def _fail(path, topic: str, message: int, what: str):
    raise LogError(f"{path}: row {message}, column {topic!r}: {what}")


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _messages(path: Path, topics: dict) -> dict[str, list]:
    """Every message of the mapped topics, deserialised, in the bag's order; refuses a wrong message type."""
    wanted = {topic: kind for kind, topic in topics.items() if topic}
    out = {kind: [] for kind in wanted.values()}
    try:
        with AnyReader([path], default_typestore=_STORE) as reader:
            connections = [c for c in reader.connections if c.topic in wanted]
            for c in connections:
                kind = wanted[c.topic]
                if c.msgtype != TYPES[kind]:
                    _fail(path, c.topic, 0, f"{kind} must be {TYPES[kind]}, the bag has {c.msgtype}")
            for connection, _, raw in reader.messages(connections=connections):
                out[wanted[connection.topic]].append(reader.deserialize(raw, connection.msgtype))
    except LogError:
        raise
    except Exception as exc:  # rosbags' own errors: not a bag, unreadable storage, unknown types
        raise LogError(f"{path}: row 0, column '': not a readable ROS 2 bag ({type(exc).__name__}: {exc})") from None
    return out


def _joints(path, messages: list, topic: str, joint_names) -> tuple[np.ndarray, dict]:
    """The joint states' stamps and their ``q`` (and ``qd`` when every message gives velocities), in URDF order."""
    t, q, qd = [], [], []
    for k, msg in enumerate(messages, start=1):
        names = list(msg.name)
        missing = [j for j in joint_names if j not in names]
        if missing:
            _fail(path, topic, k, f"no position of joint {missing[0]!r} (names: {', '.join(names)})")
        index = [names.index(j) for j in joint_names]
        if len(msg.position) != len(names):
            _fail(path, topic, k, f"{len(msg.position)} positions for {len(names)} names")
        t.append(_stamp(msg))
        q.append(np.asarray(msg.position, float)[index])
        qd.append(np.asarray(msg.velocity, float)[index] if len(msg.velocity) == len(names) else None)
    signals = {"q": np.array(q)}
    if all(v is not None for v in qd):
        signals["qd"] = np.array(qd)
    return np.array(t), signals


def _vectors(msg, *fields) -> list[float]:
    out = []
    for name in fields:
        v = msg
        for part in name.split("."):
            v = getattr(v, part)
        out += [v.x, v.y, v.z]
    return out


def _aligned(path, topic: str, t_stream: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``values`` (at ``t_stream``) interpolated linearly onto ``t``, which must lie within ``t_stream``."""
    if len(t_stream) < 2 or np.any(np.diff(t_stream) <= 0):
        _fail(path, topic, int(np.argmax(np.diff(t_stream) <= 0)) + 2 if len(t_stream) > 1 else len(t_stream),
              "fewer than two messages, or stamps that do not increase")
    if t[0] < t_stream[0] - 1e-12 or t[-1] > t_stream[-1] + 1e-12:
        _fail(path, topic, 1, f"its stamps ({t_stream[0]:.9g} to {t_stream[-1]:.9g} s) do not cover the joint "
              f"states' ({t[0]:.9g} to {t[-1]:.9g} s)")
    return np.column_stack([np.interp(t, t_stream, values[:, k]) for k in range(values.shape[1])])


def read_trial(path, joint_names, data: dict) -> Log:
    """One bag as a :class:`~framework.identification.logs.LogReader` (``data``: ``topics``, ``degree``)."""
    return read_bag(path, joint_names, data.get("topics"), data.get("degree", DEGREE))


def read_bag(path, joint_names, topics: dict | None = None, degree: int = DEGREE) -> Log:
    """Read one trial's bag (a folder or an ``.mcap`` file) of a robot with ``joint_names``; ``topics`` maps
    ``joint_states``, ``base_twist`` and optionally ``base_imu`` to the bag's topic names (default
    :data:`TOPICS`). Absent rates and accelerations are derived as for a CSV log."""
    path, topics = Path(path), {**TOPICS, **(topics or {})}
    messages = _messages(path, topics)
    for kind in ("joint_states", "base_twist"):
        if not messages.get(kind):
            _fail(path, topics[kind], 0, f"no {TYPES[kind]} messages on this topic")
    t, signals = _joints(path, messages["joint_states"], topics["joint_states"], joint_names)
    twist = messages["base_twist"]
    base = _aligned(path, topics["base_twist"], np.array([_stamp(m) for m in twist]),
                    np.array([_vectors(m, "twist.linear", "twist.angular") for m in twist]), t)
    signals["v_B"], signals["w_B"] = base[:, :3], base[:, 3:]
    if topics.get("base_imu"):
        imu = messages.get("base_imu") or _fail(path, topics["base_imu"], 0, "no sensor_msgs/msg/Imu messages")
        signals["a_B"] = _aligned(path, topics["base_imu"], np.array([_stamp(m) for m in imu]),
                                  np.array([_vectors(m, "linear_acceleration") for m in imu]), t)
    return log_of(path, t, signals, degree)


def write_bag(path, record: Record, joint_names, topics: dict | None = None, storage: str = "sqlite3") -> Path:
    """Write ``record`` as one trial's bag at ``path`` (a new folder; ``storage`` "sqlite3" or "mcap"): joint
    states with positions and velocities, the base twist and, when ``topics`` names ``base_imu``, the base
    accelerometer; stamps are the record's times."""
    path, topics = Path(path), {**TOPICS, **(topics or {})}
    plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
    if storage not in plugins:
        raise LogError(f"{path}: row 0, column '': storage must be sqlite3 or mcap, got {storage!r}")
    types = {kind: _STORE.types[TYPES[kind]] for kind in TYPES}
    Header, Time, Vector3 = (_STORE.types[n] for n in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time",
                                                       "geometry_msgs/msg/Vector3"))
    Twist, Quaternion = _STORE.types["geometry_msgs/msg/Twist"], _STORE.types["geometry_msgs/msg/Quaternion"]
    s = record.signals
    vector = lambda v: Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))  # noqa: E731
    zeros9 = np.zeros(9)
    with Writer(path, version=9, storage_plugin=plugins[storage]) as writer:
        channels = {kind: writer.add_connection(topics[kind], TYPES[kind], typestore=_STORE)
                    for kind in TYPES if topics.get(kind)}
        for k, t in enumerate(record.t):
            ns = int(round(t * 1e9))
            header = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base")
            messages = {
                "joint_states": types["joint_states"](header=header, name=list(joint_names),
                                                      position=np.ascontiguousarray(s["q"][k], float),
                                                      velocity=np.ascontiguousarray(s["qd"][k], float), effort=np.zeros(0)),
                "base_twist": types["base_twist"](header=header, twist=Twist(linear=vector(s["v_B"][k]),
                                                                             angular=vector(s["w_B"][k]))),
                "base_imu": types["base_imu"](header=header, orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                                              orientation_covariance=np.r_[-1.0, zeros9[1:]],
                                              angular_velocity=vector(s["w_B"][k]), angular_velocity_covariance=zeros9,
                                              linear_acceleration=vector(s["a_B"][k]),
                                              linear_acceleration_covariance=zeros9),
            }
            for kind, connection in channels.items():
                writer.write(connection, ns, _STORE.serialize_cdr(messages[kind], TYPES[kind]))
    return path
