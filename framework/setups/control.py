"""The control studies' setup: plant, models, path, gains, feedback and controllers from a control spec, and
their closed-loop runs.

A control spec is the checked config of a control study (``fig5``, ``fig4``, ``controllers``,
``before_after``) as a frozen dataclass (:func:`framework.config.spec_of`; its keys:
:data:`framework.studies.tracking.SCHEMA`). The plant is the robot file with its grasped object
(``[robot.payload]``, the true parameters). Each controller owns one model of it:

* ``nominal``: the robot file as it is (link 6 alone, "before identification");
* ``identified``: the payload link replaced by an identification estimate, read from an identification study's
  ``summary.json`` (``[identified] source`` and ``method``: ``summary["methods"][method]["estimate"]`` with
  ``mass``, ``com`` and ``inertia``) or given in the config (``mass``, ``com``, ``inertia``); a missing source
  file is an error, never a silent fallback;
* ``true``: the plant's own parameters.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers import feedback as fb
from controllers.closed_loop import ClosedLoopRun, Watch, simulate_closed_loop
from controllers.gains import Gains, from_matrices, lqr, pole_placement
from controllers.loop import offers
from controllers.paths import StraightLinePath
from controllers.rac import ControlSettings, DampedLeastSquares
from controllers.registry import build, checked_options, controller_class
from controllers.task import Task, task_from_config

from ..config import in_results
from ..errors import ConfigError, ModelError
from ..identification.physical import BODY_METRIC, nearest_physical
from ..inertia import PHI_NAMES, BodyInertia, from_sharp, phi_of, sharp, theta_of, theta_of_phi
from ..model import Robot, load_robot
from ..progress import say
from .robots import angles_rad, inertia_matrix, robot_of

DIVERGED_AT_LEAST_M = 1.0  # the default [task] diverged_above_m: the path's displacement, at least this
# the default [task] diverged_above_rad of an orientation task; a pose task is judged on its position alone by
# default: the paper's nominal-model RAC turns the hand 1.72 rad from its path within 0.34 m of it (Fig. 5)
DIVERGED_ABOVE_RAD = 1.0
_GAIN_KEYS = {"poles": ("bandwidth", "damping"), "lqr": ("Q", "R"), "matrices": ("Kp", "Kd")}


@dataclass(frozen=True)
class Choice:
    """A ``[[controllers]]`` entry, checked: its spec's ``name``, ``model``, ``type``, ``jacobian`` (rac's
    option), ``rate_hz``, and its class, checked ``options`` and where it is in the config (for messages)."""

    name: str
    model: str
    type: str
    jacobian: str | None
    rate_hz: float | None
    cls: type
    options: dict
    where: str


@dataclass
class Setup:
    """Everything a control study runs: the spec, plant, models, start state, path and controller settings."""

    spec: object
    plant: Robot
    models: dict[str, Robot]
    link: str
    x0: np.ndarray
    path: StraightLinePath
    gains: Gains
    inverse: DampedLeastSquares
    torque_limit: np.ndarray | None
    identified: dict | None
    choices: tuple[Choice, ...]
    feedback: fb.Feedback = fb.Feedback()
    task: Task = Task()
    base_gains: Gains | None = None  # [gains.base], for a controller that holds the base

    def controller(self, choice: Choice, model: Robot | None = None):
        """The controller of a ``[[controllers]]`` entry, on its model, or on ``model`` (an injected estimate)."""
        settings = ControlSettings(self.gains, self.inverse, self.torque_limit, self.task, self.base_gains)
        return build(choice.cls, self.models[choice.model] if model is None else model, self.path,
                     dict(choice.options), choice.where, settings)


def choice_of(entry, where: str, folder: Path) -> Choice:
    """A ``[[controllers]]`` entry's spec with its class and checked options; ``jacobian`` is rac's option."""
    here = f"{where} [[controllers]] {entry.name!r}"
    cls = controller_class(entry.type, here, folder)
    options = dict(entry.options)
    if entry.jacobian is not None:
        if "jacobian" not in getattr(cls, "OPTIONS", {}):
            raise ConfigError(f"{here} key 'jacobian': controller type {entry.type!r} takes no Jacobian choice")
        if options.setdefault("jacobian", entry.jacobian) != entry.jacobian:
            raise ConfigError(f"{here}: 'jacobian' and 'options.jacobian' disagree")
    checked = checked_options(cls, options, here, folder)
    return Choice(entry.name, entry.model, entry.type, checked.get("jacobian"), entry.rate_hz, cls, checked, here)


def gains_of(g, where: str) -> Gains:
    """The feedback gains of a ``[gains]`` spec; keys of another design are refused."""
    for other, keys in _GAIN_KEYS.items():
        for key in keys:
            if other != g.design and getattr(g, key) is not None:
                raise ConfigError(f"{where} [gains] key '{key}': only used with design = '{other}' "
                                  f"(design is '{g.design}')")
    for key in _GAIN_KEYS[g.design]:
        if getattr(g, key) is None:
            raise ConfigError(f"{where} [gains] key '{key}': missing (needed by design = '{g.design}')")
    try:
        if g.design == "poles":
            return pole_placement(g.bandwidth, g.damping)
        if g.design == "lqr":
            return lqr(g.Q, g.R)
        return from_matrices(g.Kp, g.Kd)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ConfigError(f"{where} [gains]: {exc}") from None


def identified_estimate(cfg, where: str, base: Path, link: str) -> dict:
    """The payload estimate of an ``[identified]`` spec: ``mass``, ``com``, ``inertia`` (3x3) and where it came
    from (the config, an identification ``summary.json``, or a robot file whose ``link`` carries the estimate)."""
    direct = [k for k in ("mass", "com", "inertia") if getattr(cfg, k) is not None]
    if cfg.source is not None and direct:
        raise ConfigError(f"{where} [identified]: give either 'source' or the estimate ({', '.join(direct)}), not both")
    if direct:
        missing = [k for k in ("mass", "com", "inertia") if getattr(cfg, k) is None]
        if missing:
            raise ConfigError(f"{where} [identified] key '{missing[0]}': missing "
                              "(the estimate needs mass, com, inertia)")
        return {"mass": cfg.mass, "com": np.array(cfg.com),
                "inertia": inertia_matrix(cfg.inertia, f"{where} [identified]"), "source": "config"}
    if cfg.source is None:
        raise ConfigError(f"{where} [identified]: a controller uses the identified model; give 'source' "
                          "(an identification summary.json) or the estimate (mass, com, inertia)")
    path = in_results((base / cfg.source).resolve())
    label = f"{where} [identified] key 'source'"
    if not path.is_file():
        raise ConfigError(f"{label}: {path} not found; run the identification study first "
                          f"(ffsr run studies/{path.parent.name}.toml), or give the estimate as mass, com, inertia")
    if path.suffix == ".urdf":
        body = load_robot(path).inertial(link)
        return {"mass": float(body.mass), "com": np.array(body.com), "inertia": np.array(body.inertia),
                "source": str(path), "undetermined": []}
    return _summary_estimate(path, cfg.method, label)


def _summary_estimate(path: Path, method: str, label: str) -> dict:
    """The estimate of ``method`` in an identification ``summary.json``, refused unless it says which parameters
    its data determine and that its estimator converged."""
    try:
        methods = json.loads(path.read_text()).get("methods", {})
    except (OSError, json.JSONDecodeError, AttributeError) as exc:
        raise ConfigError(f"{label}: {path} is not a readable summary.json: {exc}") from None
    try:
        estimate = methods[method]["estimate"]
        mass, com = float(estimate["mass"]), np.asarray(estimate["com"], float).reshape(3)
        inertia = np.asarray(estimate["inertia"], float).reshape(3, 3)
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"{label}: {path} has no methods.{method}.estimate with mass, com (3) and inertia (3x3) "
                          f"(methods there: {', '.join(methods) or 'none'}; key 'method' picks one)") from None
    block = methods[method]
    determined = block.get("determined")
    if not isinstance(determined, dict) or not determined or not all(isinstance(d, bool) for d in determined.values()):
        raise ConfigError(f"{label}: {path} methods.{method} does not say which parameters its data determine (no "
                          "'determined'; a summary of an earlier version?): run the identification again")
    unknown = [n for n in determined if n not in PHI_NAMES]
    if unknown:
        raise ConfigError(f"{label}: {path} methods.{method}.determined names unknown parameters {unknown} "
                          f"(expected {', '.join(PHI_NAMES)})")
    if block.get("converged") is False:
        raise ConfigError(f"{label}: {path} methods.{method}: its estimator did not converge (status "
                          f"{block.get('status')!r}): the values are where it stopped, not an estimate; identify "
                          "again (more iterations, other data) or give the estimate as mass, com, inertia")
    undetermined = [n for n, d in determined.items() if not d]
    return {"mass": mass, "com": com, "inertia": inertia, "source": str(path), "method": method,
            "undetermined": undetermined}


def complete_estimate(estimate: dict, robot: Robot, link: str, how: str, where: str) -> dict:
    """The estimate with its undetermined parameters (φ coordinates) refused or taken from the robot file's
    ``link`` (``how`` = "refuse" or "nominal"; then ``estimate`` records ``filled_from_nominal``); a
    non-finite estimate is refused."""
    label = f"{where} [identified] ({estimate['source']})"
    missing = estimate.get("undetermined", [])
    if missing and how == "refuse":
        raise ConfigError(f"{label}: the data leave {', '.join(missing)} undetermined (the estimate is a "
                          "minimum-norm solution there, not an estimate); identify with more motions, or set "
                          "[identified] undetermined = \"nominal\" to take them from the robot file's link")
    if missing:
        mass = estimate["mass"]
        phi = phi_of(mass, estimate["com"], estimate["inertia"]) if np.isfinite(mass) and mass != 0 else np.r_[
            0.0, estimate["com"], sharp(estimate["inertia"])]  # an infinite mass: 1/m = 0
        nominal = BodyInertia.of(robot.inertial(link)).to_phi()
        for name in missing:
            phi[PHI_NAMES.index(name)] = nominal[PHI_NAMES.index(name)]
        theta = theta_of_phi(phi)
        estimate = {**estimate, "mass": float(theta[0]), "com": theta[1:4], "inertia": from_sharp(theta[4:]),
                    "filled_from_nominal": missing}
    values = (estimate["mass"], *estimate["com"], *np.ravel(estimate["inertia"]))
    if not np.all(np.isfinite(values)):
        raise ConfigError(f"{label}: the {estimate.get('method', '')} estimate is not finite (mass "
                          f"{estimate['mass']}, com {np.asarray(estimate['com']).tolist()})")
    return estimate


def physical_inertia(mass: float, com, inertia: np.ndarray) -> np.ndarray:
    """The inertia of the nearest physical body to ``(mass, com, inertia)`` (a positive mass), in the plain
    distance between bodies (``physical.BODY_METRIC``: the inertia's Frobenius norm; the mass and mass
    centre, free to stay, stay); a physical inertia is returned unchanged."""
    theta = theta_of(mass, com, inertia)
    fit = nearest_physical(theta, BODY_METRIC)
    return np.asarray(inertia, dtype=float) if not fit.active else fit.inertia


def identified_model(robot: Robot, link: str, estimate: dict, physical: str, where: str) -> Robot:
    """The robot with ``link`` replaced by the estimate; a non-physical inertia is refused or projected
    (then ``estimate`` records ``inertia_projected``)."""
    label = f"{where} [identified] ({estimate['source']})"
    inertia = estimate["inertia"]
    if physical == "project" and estimate["mass"] > 0:  # a body without positive mass has no physical neighbour
        try:
            projected = physical_inertia(estimate["mass"], estimate["com"], inertia)
        except ValueError as exc:
            raise ConfigError(f"{label}: {exc}") from None
        if not np.allclose(projected, inertia, rtol=0, atol=1e-12):
            estimate["inertia_projected"] = inertia = projected
            say(f"  identified: the inertia estimate is not physical; using its nearest physical neighbour "
                f"(principal moments {np.round(np.linalg.eigvalsh(projected), 3).tolist()} kg m^2)")
    try:
        return robot.with_payload(link, estimate["mass"], estimate["com"], inertia)
    except ModelError as exc:
        hint = (" (physical = 'project' uses the nearest physical inertia instead)"
                if physical == "require" and estimate["mass"] > 0 else "")
        raise ConfigError(f"{label}: not a physical payload, so no controller model: {exc}{hint}") from None


def setup(spec) -> Setup:
    """Check a control spec's content beyond its types and build the plant, models, path and controller settings."""
    where = spec.source
    robot, plant = robot_of(spec.robot, where)
    if plant is None:
        raise ConfigError(f"{where} [robot.payload]: the control studies need the grasped object (link, mass, com, "
                          "inertia): the plant is the robot carrying it")
    task = task_of(spec, plant, where)
    link = spec.robot.payload.link
    names = [c.name for c in spec.controllers]
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"{where} key 'controllers': need at least one, with distinct names (got {names})")
    choices = tuple(choice_of(entry, where, Path(where).parent) for entry in spec.controllers)
    feedback = fb.from_config(spec.feedback, where, Path(where).parent)
    for choice in choices:
        _check_rate(spec, choice, feedback, robot)
    models = {"true": plant, "nominal": robot}
    identified = None
    if any(c.model == "identified" for c in choices):
        identified = complete_estimate(identified_estimate(spec.identified, where, Path(where).parent, link), robot,
                                       link, spec.identified.undetermined, where)
        models["identified"] = identified_model(robot, link, identified, spec.identified.physical, where)
    x0 = plant.rest_state(angles_rad(spec.initial.q_deg, plant, f"{where} [initial] key 'q_deg'"))  # at rest, zero
    p0, R0 = plant.hand_pose(x0)  # momentum, the system's mass centre at Σ_I's origin
    pc = spec.path
    path = StraightLinePath(p0, R0, np.array(pc.displacement), np.radians(pc.rotation_deg), pc.duration)
    _within_reach(plant, x0, path, where)
    try:
        inverse = DampedLeastSquares(spec.singularity.threshold, spec.singularity.max_damping)
    except ValueError as exc:
        raise ConfigError(f"{where} [singularity]: {exc}") from None
    base = spec.gains.base
    base_gains = None if base.bandwidth is None else pole_placement(base.bandwidth, base.damping)
    return Setup(spec, plant, models, link, x0, path, gains_of(spec.gains, where), inverse,
                 torque_limit_of(spec, plant, where), identified, choices, feedback, task, base_gains)


def task_of(spec, plant: Robot, where: str) -> Task:
    """The spec's ``[task]``: its dimension within the robot's joints, the path's free part zero."""
    t = spec.task
    task = task_from_config({"dofs": t.dofs, "redundancy": t.redundancy, "centring_bandwidth": t.centring_bandwidth},
                            where)
    if plant.n < task.size:
        raise ConfigError(f"{where} [task] dofs = {task.dofs!r}: {task.description} needs at least {task.size} "
                          f"joints, {plant.name} has {plant.n}")
    free = {"position": ("rotation_deg", "the orientation"), "orientation": ("displacement", "the position")}
    if task.dofs in free:
        key, what = free[task.dofs]
        if np.any(np.asarray(getattr(spec.path, key)) != 0):
            raise ConfigError(f"{where} [path] key '{key}': the {task.dofs} task leaves {what} free; give it as zeros "
                              f"(got {list(getattr(spec.path, key))})")
    return task


def torque_limit_of(spec, plant: Robot, where: str) -> np.ndarray | None:
    """``[control] torque_limit``: none, 1 or n numbers, or ``"urdf"`` (every joint's effort from the robot file)."""
    limit = spec.control.torque_limit
    if limit == "urdf":
        effort = plant.joint_limits.effort
        missing = [name for name, e in zip(plant.joint_names, effort) if not np.isfinite(e)]
        if missing:
            raise ConfigError(f"{where} [control] torque_limit = \"urdf\": the robot file sets no <limit effort> for "
                              f"joint{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
        return effort.copy()
    if limit is not None and len(limit) not in (1, plant.n):
        raise ConfigError(f"{where} [control] key 'torque_limit': 1 or {plant.n} numbers, got {len(limit)}")
    return None if limit is None else np.array(limit)


def _check_rate(spec, choice: Choice, feedback: fb.Feedback, robot: Robot) -> None:
    """A controller's control rate against what it and the feedback need; the feedback's parts built once."""
    rate = control_rate(spec, choice.rate_hz)
    try:
        feedback.check(robot, 1.0 / rate if rate else None, spec.simulation.t_end)
    except ValueError as exc:
        raise ConfigError(f"{spec.source} [feedback]: {exc}") from None
    if not rate and not offers(choice.cls, "continuous"):
        raise ConfigError(f"{choice.where}: controller type {choice.type!r} keeps state between steps, so it "
                          "needs a control rate: give 'rate_hz' (here or in [control])")
    if not rate and not feedback.ideal:
        raise ConfigError(f"{choice.where}: [feedback] through sensors or with a delay needs a control rate "
                          "(give [feedback] rate_hz, [control] rate_hz or the controller's rate_hz)")


def reach(robot: Robot, x0: np.ndarray) -> float:
    """A bound on how far the hand can get from the system's mass centre (fixed: zero momentum): twice the
    length of the chain from the base to the hand (the base's offset from the mass centre is at most that)."""
    desc, hand = robot.description, robot.description.frames[robot.hand]
    length, body = float(np.linalg.norm(hand.xyz)), hand.body
    while body > 0:
        length += float(np.linalg.norm(desc.bodies[body].origin_xyz))
        body = desc.bodies[body].parent
    return 2.0 * length


def _within_reach(plant: Robot, x0: np.ndarray, path: StraightLinePath, where: str) -> None:
    """Refuse a path whose end the hand cannot reach (the run would be a long wrestle with a singularity)."""
    centre = plant.system_com(x0)
    end = float(np.linalg.norm(path.p0 + np.asarray(path.displacement) - centre))
    limit = reach(plant, x0)
    if end > limit:
        raise ConfigError(f"{where} [path] key 'displacement': the path ends {end:.3g} m from the system's mass "
                          f"centre, beyond any reach of the arm ({limit:.3g} m: twice its chain from the base)")


def control_rate(spec, own: float | None) -> float:
    """A controller's control rate: its ``own`` (its ``rate_hz``), else ``[feedback] rate_hz``, else ``[control]
    rate_hz`` of the study's ``spec``."""
    for rate in (own, spec.feedback.rate_hz):
        if rate is not None:
            return rate
    return spec.control.rate_hz


def watch(s: Setup) -> Watch:
    """When a run of the setup's study has diverged: ``[task] diverged_above_m`` (default from the path) and
    ``diverged_above_rad`` (default :data:`DIVERGED_ABOVE_RAD` for a task that leaves the position free, else
    unchecked), each checked where a run's task tracks it (:meth:`controllers.loop.Watch.bounds`)."""
    meters, radians = s.spec.task.diverged_above_m, s.spec.task.diverged_above_rad
    if meters is None:
        meters = max(DIVERGED_AT_LEAST_M, float(np.linalg.norm(s.path.displacement)))
    if radians is None and not set(s.task.rows) & {0, 1, 2}:
        radians = DIVERGED_ABOVE_RAD
    return Watch(meters, radians)


def run_controllers(s: Setup) -> dict[str, ClosedLoopRun]:
    """Every configured controller in closed loop with the plant, from the start state."""
    sim = s.spec.simulation
    runs = {}
    for choice in s.choices:
        rate = control_rate(s.spec, choice.rate_hz)
        runs[choice.name] = run = simulate_closed_loop(
            s.plant, s.controller(choice), s.x0, sim.t_end, rate or None, feedback=s.feedback, loop=sim.loop,
            watch=watch(s), method=sim.method, rtol=sim.rtol, atol=sim.atol, dt=sim.dt)
        m = run.metrics
        sigma = f"; sigma_min {m['min_singular_value']:.3g}" if "min_singular_value" in m else ""
        say(f"  {choice.name:>12}: peak {m['max_position_error_m']:.3g} m, {m['max_orientation_error_rad']:.3g} rad"
            + sigma)
        if not run.ok:
            say(f"  {choice.name:>12}: {run.status.upper()}: {run.message}")
        if m.get("damped_fraction", 0) > 0:
            say(f"  {choice.name:>12}: damped least squares active for {100 * m['damped_fraction']:.1f} % of the run")
    return runs
