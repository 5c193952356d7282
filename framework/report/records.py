"""Tables and the identified URDFs of the ``records`` study (identification from logs)."""

from __future__ import annotations

from ..inertia import PARAMETER_NAMES as THETA
from ..inertia import from_sharp
from ..output import Table
from ..studies.records import RecordsResult
from ..urdf import Inertial, write_inertial


def estimates_table(r: RecordsResult) -> Table:
    """Each estimator's estimate and standard error per parameter (and the truth and error with a truth)."""
    head = ["method", "estimator", "status", "parameter", "estimate", "std error"]
    if r.truth:
        head += ["truth", "relative error %"]
    table = Table(head, title="Estimates and standard errors (θ: m, mass centre, inertia about it; link frame); "
                  "an ML status other than converged: where it stopped, not an estimate")
    for m, block in r.methods.items():
        for name, e in block["estimators"].items():
            for p in THETA:
                row = [m, name, e.get("status", "solved"), p, e["theta"][p], e["std_error"][p]]
                if r.truth:
                    row += [r.truth[p], e["error_percent"][p]]
                table.add(*row)
    return table


def identifiability_table(r: RecordsResult) -> Table:
    table = Table(["method", "estimator", "rank", "condition", "undetermined", "residual RMS (LS: equations; ML: / sigma)",
                   "physical",
                   "status"], title="What the data determine, and how well each estimate fits them")
    for m, block in r.methods.items():
        for name, e in block["estimators"].items():
            undetermined = "; ".join(e["undetermined"]) or "-"
            table.add(m, name, e["rank"], e["condition"], undetermined, e["residual_rms"], e["physical"],
                      e.get("status", "-"))
    return table


def bound_table(r: RecordsResult) -> Table:
    table = Table(["method", "estimator", *[f"{p} %" for p in THETA]],
                  title="Cramér-Rao bound with joint noise at the ML estimate (std, % of scale)")
    for m, block in r.methods.items():
        for name, e in block["estimators"].items():
            if "bound_joint_noise" in e:
                table.add(m, name, *[e["bound_joint_noise"]["percent"][p] for p in THETA])
    return table


def noise_table(r: RecordsResult) -> Table:
    table = Table(["signal", "sigma", "source"], title="Noise levels (SI units) and where they come from")
    for name, block in r.noise.items():
        table.add(name, block["sigma"], block["source"])
    return table


def trials_table(r: RecordsResult) -> Table:
    signals = sorted({s for t in r.trials for s in t["fit_residual_rms"]})
    table = Table(["trial", "samples", "duration s", "derived", "flags", *[f"{s} fit residual RMS" for s in signals]],
                  title="The logs: derived signals, flags, and the RMS residual of the preprocessing fit")
    for t in r.trials:
        table.add(t["file"], t["samples"], t["duration_s"], ", ".join(t["derived"]) or "-",
                  ", ".join(t["flags"]) or "-", *[t["fit_residual_rms"].get(s) for s in signals])
    return table


def write_urdfs(r: RecordsResult, out) -> None:
    """The robot file with the unknown link replaced by each method's chosen (physical) estimate."""
    for m, block in r.methods.items():
        if block["urdf"] is None:  # not converged: no estimate to write
            continue
        theta = r.bodies[m]
        note = f"from logs: {m} data, estimator {block['estimator']}" + \
            (" (nearest physical body of the estimate)" if block["projected"] else "")
        write_inertial(r.urdf_source, r.unknown_link, Inertial(theta[0], theta[1:4], from_sharp(theta[4:])),
                       out.path(block["urdf"]), note=note)


def write(r: RecordsResult, out) -> None:
    out.table(estimates_table(r), "estimates")
    out.table(identifiability_table(r), "identifiability")
    if any("bound_joint_noise" in e for b in r.methods.values() for e in b["estimators"].values()):
        out.table(bound_table(r), "bound")
    out.table(noise_table(r), "noise")
    out.table(trials_table(r), "trials")
    write_urdfs(r, out)
