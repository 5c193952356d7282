"""From logs to a controller: read the example logs, identify the object, inject it, and compare the hand error.

    python examples/identify_from_logs.py [OUT]

The logs (studies/examples/logs, one CSV per trial) are of the paper's robot carrying a 105 kg object; the robot
file knows only link 6 without it. The script prints the estimate with its standard errors, checks it is a
physical body (projecting it if not), runs the Fig. 5 task with the nominal and the identified model, and writes
the summary of a study run into OUT (default: a temporary folder) to read it back with ``load_result``.
"""

import sys
import tempfile
from pathlib import Path

import framework as fw
from framework.runner import run_study

ROOT = Path(__file__).resolve().parents[1]

def main(out: Path) -> dict:
    robot = fw.load_robot(ROOT / "studies/robots/paper6dof.urdf")                 # the known bodies
    records = fw.read_logs([ROOT / "studies/examples/logs/trial_*.csv"], robot)   # one record per trial
    estimate = fw.identify(robot, "link6", records, method="MC", estimator="ml")  # noise estimated from the logs
    print(f"{estimate.method}: rank {estimate.rank}, mass {estimate.body.mass:.2f} ± {estimate.std['m']:.2f} kg, "
          f"a1 {estimate.body.com[0]:.3f} ± {estimate.std['a1']:.3f} m, physical: {estimate.is_physical()}")
    body = estimate.project().body                                                # itself when physical
    identified = robot.with_payload("link6", body)

    # the Fig. 5 task, before and after: a study run, read back as a notebook would
    config = out / "fig5.toml"
    config.write_text((ROOT / "studies/fig5.toml").read_text()
                      .replace('"robots/', f'"{ROOT}/studies/robots/')
                      .replace('source = "../results/table3/summary.json"', "")
                      .replace("[identified]", "[identified]\n" + _estimate_toml(body)))
    run_study(config, out / "fig5", quiet=True, figures=False)
    result = fw.load_result(out / "fig5")
    errors = {row["controller"]: row["max_position_error_m"] for row in result.rows("errors")}
    print(f"peak hand error: nominal {errors['nominal']:.3g} m, identified {errors['identified']:.3g} m")
    return {"estimate": estimate, "identified": identified, "errors": errors}

def _estimate_toml(body: fw.BodyInertia) -> str:
    I = body.inertia.tolist()
    return (f"mass = {body.mass!r}\ncom = {body.com.tolist()!r}\n"
            f"inertia = {[I[0][0], I[0][1], I[0][2], I[1][1], I[1][2], I[2][2]]!r}\n")

if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as scratch:
        main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(scratch))
