"""The test run's time, as `make test` runs it, and the tests that cost the most CPU.

    python benchmarks/bench_tests.py            # empty compile cache (a clean clone's first run)
    python benchmarks/bench_tests.py --warm     # the usual compile cache

Runs ``pytest -q -n auto --dist worksteal`` (as ``make test``) in a subprocess and prints its wall time and CPU
time (every test process and compiler, user and system). With this module as a pytest plugin, each test's CPU
time (its process's and its children's: compilers, subprocesses) is recorded; the most expensive are listed,
with the compilers' share of the run (a cold cache compiles each library once, in whichever test needs it first).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RECORD = "FFSR_BENCH_TESTS_RECORD"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):  # noqa: ARG001  (a pytest hook: this module is also the plugin)
    """Around each test (setup, call, teardown): append its CPU time to the record file."""
    cpu, children = time.process_time(), resource.getrusage(resource.RUSAGE_CHILDREN)
    yield
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    record = {"test": item.nodeid, "cpu": time.process_time() - cpu,
              "children": after.ru_utime - children.ru_utime + after.ru_stime - children.ru_stime}
    with open(os.environ[RECORD], "a") as f:
        f.write(json.dumps(record) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm", action="store_true", help="use the usual compile cache (default: an empty one)")
    parser.add_argument("--top", type=int, default=20, help="how many of the most expensive tests to list")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]),
                   **{RECORD: str(Path(tmp) / "tests.jsonl")})
        if not args.warm:
            env["FFSR_CACHE"] = str(Path(tmp) / "cache")
        print(f"test run: {'warm' if args.warm else 'empty'} compile cache, {os.cpu_count()} cores, load average "
              f"{os.getloadavg()[0]:.2f} ...", flush=True)
        before, start = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "auto", "--dist", "worksteal",
                               "-p", "bench_tests", "-p", "no:cacheprovider"], cwd=ROOT, env=env,
                              capture_output=True, text=True)
        wall, after = time.perf_counter() - start, resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
        lines = done.stdout.strip().splitlines()
        for line in lines:  # the short summary's failures and errors (-ra), so that a slow run's cause is seen
            if line.startswith(("FAILED", "ERROR")):
                print(line)
        print(lines[-1] if lines else done.stderr[-2000:])
        print(f"test run: {wall:.1f} s wall, {cpu:.1f} s CPU (load average now {os.getloadavg()[0]:.2f})")
        records = [json.loads(line) for line in (Path(tmp) / "tests.jsonl").read_text().splitlines()]
    total = sum(r["cpu"] + r["children"] for r in records)
    print(f"\n{len(records)} tests, {total:.1f} s CPU in the tests themselves; the {args.top} most expensive "
          "(CPU s: the test process, its children: compilers, subprocesses):")
    for r in sorted(records, key=lambda r: -(r["cpu"] + r["children"]))[: args.top]:
        print(f"  {r['cpu'] + r['children']:6.1f}  ({r['cpu']:5.1f} + {r['children']:5.1f})  {r['test']}")
    by_file: dict[str, float] = {}
    for r in records:
        by_file[r["test"].split("::")[0]] = by_file.get(r["test"].split("::")[0], 0.0) + r["cpu"] + r["children"]
    print(f"\nby file, the {args.top} most expensive (CPU s):")
    for name, seconds in sorted(by_file.items(), key=lambda kv: -kv[1])[: args.top]:
        print(f"  {seconds:6.1f}  {name}")


if __name__ == "__main__":
    main()
