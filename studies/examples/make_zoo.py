"""Write a robot of the zoo (framework/zoo.py) and a controllers study of its task: the example of a robot a
researcher brings. The default is the 5-joint arm of studies/examples/position_task.toml: its hand position is
the task (five joints cannot hold a 6-D pose), its torque limits are the robot file's efforts.

    python studies/examples/make_zoo.py                      # studies/robots/zoo9.urdf, position_task.toml
    python studies/examples/make_zoo.py --seed 3 --joints 7  # another robot (the pose task from 6 joints)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from framework import zoo
from framework.config import dump_toml
from framework.inertia import sharp

HERE = Path(__file__).resolve().parent


def config(specimen: zoo.Specimen, urdf: str, redundant: bool) -> dict:
    """A controllers study of the specimen's task: every built-in controller with the true model, RAC with the
    nominal one, adaptive RAC from the nominal one, NMPC and RAC at 20 Hz."""
    payload = specimen.payload
    link = payload["link"]
    controllers = [
        {"name": "rac true", "model": "true"},
        {"name": "rac nominal", "model": "nominal"},
        {"name": "computed torque true", "model": "true", "type": "computed_torque"},
        {"name": "adaptive nominal 200 Hz", "model": "nominal", "type": "adaptive", "rate_hz": 200.0,
         "options": {"link": link}},
        {"name": "nmpc true 20 Hz", "model": "true", "type": "nmpc", "rate_hz": 20.0, "options": {"fallback": "rac"}},
        {"name": "rac true 20 Hz", "model": "true", "rate_hz": 20.0},
    ]
    if redundant:
        controllers.append({"name": "reactionless true", "model": "true", "type": "reactionless"})
    return {
        "study": "controllers",
        "title": f"Every built-in controller on a zoo robot ({specimen.name}: {specimen.joints} joints, "
                 f"{specimen.task} task, {specimen.base_mass:.0f} kg base, torque limits from its file)",
        "robot": {"urdf": urdf, "payload": {"link": link, "mass": float(payload["mass"]),
                                            "com": np.asarray(payload["com"]).tolist(),
                                            "inertia": sharp(payload["inertia"]).tolist()}},
        "task": {"dofs": specimen.task},
        "control": {"torque_limit": "urdf"},
        "controllers": controllers,
        "initial": {"q_deg": np.degrees(specimen.q0).round(9).tolist()},
        "path": {"displacement": list(specimen.displacement),
                 "rotation_deg": np.degrees(specimen.rotation).round(12).tolist(), "duration": specimen.duration},
        "gains": {"design": "poles", "bandwidth": 4.0, "damping": 1.0},
        "simulation": {"t_end": round(specimen.duration + 1.0, 6)},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=9)
    parser.add_argument("--joints", type=int, default=5)
    parser.add_argument("--tree", action="store_true")
    parser.add_argument("--config", default=str(HERE / "position_task.toml"))
    args = parser.parse_args()
    specimen = zoo.specimen(args.seed, args.joints, args.tree)
    urdf = specimen.write(HERE.parent / "robots")
    out = Path(args.config)
    text = dump_toml(config(specimen, str(Path("..") / "robots" / urdf.name), args.joints > {"pose": 6}.get(
        specimen.task, 3)))
    out.write_text(f"# written by studies/examples/make_zoo.py --seed {args.seed} --joints {args.joints}"
                   f"{' --tree' if args.tree else ''}\n{text}")
    print(f"{urdf}\n{out}")


if __name__ == "__main__":
    main()
