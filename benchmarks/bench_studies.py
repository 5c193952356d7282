"""Where the time of ``ffsr all`` goes: each study's run time, and the phases of the two slowest.

    python benchmarks/bench_studies.py                  # run `ffsr all` (2 workers, cold compile cache)
    python benchmarks/bench_studies.py --warm           # the same with the usual compile cache
    python benchmarks/bench_studies.py --from results   # read the run times of an earlier run, run nothing
    python benchmarks/bench_studies.py --profile 0      # the run times only

First the run times: ``ffsr all`` into a temporary results folder (its wall and CPU time, and each study's
``run_time_s`` and ``cpu_time_s`` from its summary; studies run side by side, so they add up to more than the wall
time).
Then each of the two slowest studies is run again alone, in this process (warm: once plain, then under
cProfile; what it needs read from the project's results/), and its time
split by phase: the cumulative time of the functions that make each phase (simulation, design,
bound, Monte Carlo per estimator, figures, compiling, ...). Phases nest (an estimator's time is part of
its Monte Carlo's); each is shown with its share of the study, and scaled to the study's unprofiled run
time measured just before (cProfile slows Python-heavy code more than compiled code: read the shares).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("FFSR_QUIET", "1")

# phase -> (file suffix, function name) whose cumulative time is the phase; the first matching entry counts
PHASES = {
    "estimators": [
        ("simulating the trials", "studies/identification.py", "_simulate"),
        ("setup: fits, grids, model check", "studies/estimators.py", "__init__"),
        ("Cramér-Rao bounds", "studies/estimators.py", "bound"),
        ("Monte Carlo (all draws, both data kinds)", "studies/estimators.py", "monte_carlo"),
        ("  noise draws", "studies/identification.py", "draw"),
        ("  paper (least squares)", "studies/identification.py", "least_squares"),
        ("  wls (+ what it shares: stacks, first estimate)", "identification/regression.py", "weighted_all_samples"),
        ("  iv", "identification/regression.py", "instrumental_variables"),
        ("  tls", "identification/regression.py", "total_least_squares"),
        ("  likelihood projection of the draws", "identification/likelihood.py", "project_data"),
        ("  ML starts", "studies/estimators.py", "starts"),
        ("  ml_physical", "identification/likelihood.py", "physical_maximum_likelihood_many"),
        ("  ml and ml_physical (Gauss-Newton)", "identification/likelihood.py", "maximum_likelihood_many"),
        ("  of which the physical projections", "identification/physical.py", "nearest_physical"),
        ("error-against-noise levels (part of the Monte Carlo)", "studies/estimators.py", "_noise_levels"),
        ("figures and tables", "report/__init__.py", "write"),
        ("compiling (cold cache)", "framework/compiled.py", "_build_library"),
    ],
    "excitation": [
        ("simulating the trials (reference and designed)", "studies/identification.py", "_simulate"),
        ("setup: grids, model check", "studies/estimators.py", "__init__"),
        ("design (IPOPT)", "identification/excitation.py", "design"),
        ("Cramér-Rao bounds", "studies/estimators.py", "bound"),
        ("Monte Carlo on the designed trials", "studies/excitation.py", "_monte_carlo"),
        ("  likelihood projection of the draws", "identification/likelihood.py", "project_data"),
        ("  ml and ml_physical (Gauss-Newton)", "identification/likelihood.py", "maximum_likelihood_many"),
        ("  of which the physical projections", "identification/physical.py", "nearest_physical"),
        ("seeded estimates", "studies/excitation.py", "_seeded_estimates"),
        ("figures and tables", "report/__init__.py", "write"),
        ("compiling (cold cache)", "framework/compiled.py", "_build_library"),
    ],
    "identification": [
        ("simulating the trials", "studies/identification.py", "_simulate"),
        ("Monte Carlo", "studies/identification.py", "_monte_carlo"),
        ("error budget", "studies/identification.py", "_error_budget"),
        ("figures and tables", "report/__init__.py", "write"),
        ("compiling (cold cache)", "framework/compiled.py", "_build_library"),
    ],
    "before_after": [
        ("simulating the trials (paper and designed)", "studies/identification.py", "_simulate"),
        ("identification of the draws", "studies/before_after.py", "draws"),
        ("closed loops side by side (control rate)", "controllers/loop.py", "_sampled"),
        ("  the sensors", "controllers/loop.py", "measure"),
        ("  the state estimators", "controllers/loop.py", "update"),
        ("  the adaptive controllers' learning", "controllers/adaptive.py", "learn"),
        ("continuous loops, one by one", "controllers/loop.py", "_continuous"),
        ("figures and tables", "report/__init__.py", "write"),
        ("compiling (cold cache)", "framework/compiled.py", "_build_library"),
    ],
    "fig5": [
        ("closed-loop simulations", "studies/tracking.py", "run_controllers"),
        ("figures and tables", "report/__init__.py", "write"),
        ("compiling (cold cache)", "framework/compiled.py", "_build_library"),
    ],
}
GENERIC = [("figures and tables", "report/__init__.py", "write"),
           ("compiling (cold cache)", "framework/compiled.py", "_build_library")]


def run_all(results: Path, cache: str | None, workers: int) -> tuple[float, float]:
    """``ffsr all`` into ``results``; its wall time and CPU time (its processes' and their compilers', user and
    system: what the run costs on a machine shared with other work)."""
    env = dict(os.environ)
    env.pop("FFSR_QUIET", None)
    if cache is not None:
        env["FFSR_CACHE"] = cache
    before, start = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    subprocess.run([sys.executable, "-m", "framework", "all", "--results", str(results), "--workers", str(workers)],
                   cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall, after = time.perf_counter() - start, resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime


def run_times(results: Path) -> dict[str, tuple[float, float]]:
    """Per study, its run time and CPU time (wall and CPU seconds; CPU NaN in a summary older than ``cpu_time_s``)."""
    out = {}
    for path in sorted(results.glob("*/summary.json")):
        summary = json.loads(path.read_text())
        out[path.parent.name] = float(summary["run_time_s"]), float(summary.get("cpu_time_s", float("nan")))
    return out


def kind_of(stem: str) -> str:
    from framework.config import read_toml

    path = ROOT / "studies" / f"{stem}.toml"
    return read_toml(path).get("study", "?") if path.exists() else "?"


def profile(stem: str) -> tuple[float, pstats.Stats]:
    """Run the study ``stem`` alone here, into a temporary folder (what it needs read from the project's
    results/): its wall time, then its profile."""
    from framework.runner import run_study

    config = ROOT / "studies" / f"{stem}.toml"
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        run_study(config, Path(tmp) / "plain", quiet=True)
        plain = time.perf_counter() - start
        profiler = cProfile.Profile()
        profiler.enable()
        run_study(config, Path(tmp) / "profiled", quiet=True)
        profiler.disable()
    return plain, pstats.Stats(profiler)


def phases(stats: pstats.Stats, kind: str) -> tuple[float, list[tuple[str, float]]]:
    """``(total, [(phase, cumulative seconds)])`` of a profile (total: the study's own run)."""
    table = stats.stats  # {(file, line, name): (cc, nc, tt, ct, callers)}
    total = max(ct for (f, _, name), (_, _, _, ct, _) in table.items() if name == "run_study")
    out = []
    for label, suffix, name in PHASES.get(kind, GENERIC):
        seconds = sum(ct for (f, _, n), (_, _, _, ct, _) in table.items() if n == name and f.endswith(suffix))
        out.append((label, seconds))
    return total, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="source", default=None, help="results folder of an earlier run (run nothing)")
    parser.add_argument("--warm", action="store_true", help="use the usual compile cache (default: a cold one)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--profile", type=int, default=2, help="how many of the slowest studies to split by phase")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        if args.source:
            results, wall = Path(args.source).resolve(), None
        else:
            results = Path(tmp) / "results"
            cache = None if args.warm else str(Path(tmp) / "cache")
            print(f"ffsr all: {args.workers} workers, {'warm' if args.warm else 'cold'} compile cache, "
                  f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} ...", flush=True)
            wall, cpu = run_all(results, cache, args.workers)
        times = run_times(results)
        if wall is not None:
            print(f"ffsr all: {wall:.1f} s wall, {cpu:.1f} s CPU (load average now {os.getloadavg()[0]:.2f})")
        print(f"{'study':<22} {'kind':<16} {'run time [s]':>12} {'CPU [s]':>9}")
        for stem, (seconds, cpu_s) in sorted(times.items(), key=lambda kv: -kv[1][0]):
            print(f"{stem:<22} {kind_of(stem):<16} {seconds:12.1f} {cpu_s:9.1f}")
        print(f"{'sum of the studies':<39} {sum(w for w, _ in times.values()):12.1f} "
              f"{sum(c for _, c in times.values()):9.1f}")
        for stem in sorted(times, key=lambda s: -times[s][0])[: args.profile]:
            kind = kind_of(stem)
            plain, stats = profile(stem)
            total, split = phases(stats, kind)
            print(f"\n{stem} ({kind}), alone, warm cache: {plain:.1f} s ({total:.1f} s under cProfile); by phase "
                  "(share of the profiled run, and that share of the plain run):")
            for label, seconds in split:
                print(f"  {label:<56} {100 * seconds / total:5.1f} %  {plain * seconds / total:7.1f} s")


if __name__ == "__main__":
    main()
