"""The ``ffsr`` command line (also ``python -m framework``).

    ffsr list [DIR]                 the studies in DIR (default: studies/), one line each
    ffsr run STUDY.toml [--out DIR] run one study (or sweep), writing results/<study>/ (or DIR)
    ffsr paper                      the paper's studies, then results/README.md (paper beside ours)
    ffsr all                        every study in studies/, then results/README.md
    ffsr compare DIR DIR ...        summaries side by side (Markdown table and a plot)
    ffsr schema KIND                a study kind's keys: type, default, unit, meaning
    ffsr new KIND [FILE]            a commented template config of a study kind
    ffsr bag ROBOT LOG.csv OUT      a trial's CSV log written as a ROS 2 bag

Bad input (config, robot file, request) is reported in one line naming the
file and the key, with exit code 2; a failure while running exits with 1.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from .compare import compare
from .docs import schema_text, template
from .errors import ConfigError, FrameworkError, Terminated, terminate
from .identification.bags import write_bag
from .identification.logs import read_log
from .model import load_robot
from .process import configure as configure_process
from .runner import default_results_dir, default_studies_dir, list_studies, paper, run_study
from .studies import KINDS


def _list(args) -> int:
    rows = list_studies(args.dir)
    if not rows:
        print(f"no study configs (*.toml) in {args.dir or 'studies/'}")
        return 0
    width = max(len(r[0]) for r in rows)
    kind_width = max(len(r[1]) for r in rows)
    for name, kind, title in rows:
        print(f"{name:<{width}}  {kind:<{kind_width}}  {title}")
    return 0


def _run(args) -> int:
    run_study(args.config, args.out, quiet=args.quiet, workers=args.workers, scheduler=args.scheduler)
    return 0


def _paper(args, everything=False) -> int:
    studies = default_studies_dir()
    results = Path(args.results) if args.results else default_results_dir()
    paper(studies, results, args.workers, everything=everything)
    return 0


def _compare(args) -> int:
    print(compare(args.dirs, args.out), end="")
    return 0


def _schema(args) -> int:
    print(schema_text(args.kind), end="")
    return 0


def _new(args) -> int:
    text = template(args.kind)
    if args.file is None:
        print(text, end="")
        return 0
    path = Path(args.file)
    if path.exists():
        raise ConfigError(f"{path}: already exists; ffsr new writes only a new file")
    path.write_text(text)
    print(f"wrote {path}: fill in the keys marked '= ...', then: ffsr run {path}")
    return 0


def _bag(args) -> int:
    robot = load_robot(args.robot)
    log = read_log(args.log, robot.joint_names)
    topics = {"base_imu": "/base/imu"} if args.imu else {}
    write_bag(args.out, log.record, robot.joint_names, topics, "mcap" if args.mcap else "sqlite3")
    print(f"wrote {args.out}: the trial of {args.log} as a ROS 2 bag")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ffsr", description="Free-flying space robot studies")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("list", help="list the studies in a folder")
    p.add_argument("dir", nargs="?", default=None, help="folder of study configs (default: studies/)")
    p.set_defaults(func=_list)
    p = sub.add_parser("run", help="run one study config")
    p.add_argument("config", help="a study config (TOML)")
    p.add_argument("--out", default=None, help="result folder (default: results/<study>/)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="local processes for the points of a sweep (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the points of a sweep on this Dask distributed scheduler (e.g. tcp://host:8786)")
    p.set_defaults(func=_run)
    for name, everything, text in (("paper", False, "run the paper's studies (Tables 2-4, Figs. 4-5) and write results/README.md"),
                                   ("all", True, "run every study in studies/ and write results/README.md")):
        p = sub.add_parser(name, help=text)
        p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="studies run in parallel")
        p.add_argument("--results", default=None, help="results folder (default: results/)")
        p.set_defaults(func=lambda a, e=everything: _paper(a, e))
    p = sub.add_parser("schema", help="the keys of a study kind: types, defaults, units, meanings")
    p.add_argument("kind", choices=list(KINDS), help="the study kind")
    p.set_defaults(func=_schema)
    p = sub.add_parser("new", help="write a commented template config of a study kind")
    p.add_argument("kind", choices=list(KINDS), help="the study kind")
    p.add_argument("file", nargs="?", default=None, help="the config to write (default: print it)")
    p.set_defaults(func=_new)
    p = sub.add_parser("bag", help="write a trial's CSV log as a ROS 2 bag (the records study reads either)")
    p.add_argument("robot", help="the robot file (URDF) the log is of")
    p.add_argument("log", help="the trial's CSV log")
    p.add_argument("out", help="the bag folder to write (new)")
    p.add_argument("--mcap", action="store_true", help="MCAP storage (default: SQLite3)")
    p.add_argument("--imu", action="store_true", help="also a sensor_msgs/msg/Imu topic, /base/imu, with a_B")
    p.set_defaults(func=_bag)
    p = sub.add_parser("compare", help="put the summaries of several result folders side by side")
    p.add_argument("dirs", nargs="+", help="result folders (each with a summary.json)")
    p.add_argument("--out", default=None, help="also write compare.md/.csv/.png/.pdf into this folder")
    p.set_defaults(func=_compare)
    args = parser.parse_args(argv)
    configure_process()
    signal.signal(signal.SIGTERM, terminate)
    try:
        return args.func(args)
    except FrameworkError as exc:
        print(f"ffsr: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("ffsr: interrupted; results already in place are unchanged", file=sys.stderr)
        return 130
    except Terminated:
        print("ffsr: terminated; results already in place are unchanged", file=sys.stderr)
        return 143


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
