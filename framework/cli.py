"""The ``ffsr`` command line (also ``python -m framework``).

    ffsr list [DIR]                 the studies in DIR (default: studies/), one line each
    ffsr run STUDY.toml [--out DIR] run one study, writing results/<study>/ (or DIR)

Bad input (config, robot file, request) is reported in one line naming the
file and the key, with exit code 2; a failure while running exits with 1.
"""

from __future__ import annotations

import argparse
import os
import sys

from .errors import FrameworkError


def _list(args) -> int:
    from .studies import list_studies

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
    from .studies import run_study

    run_study(args.config, args.out, quiet=args.quiet, workers=args.workers, scheduler=args.scheduler)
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
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except FrameworkError as exc:
        print(f"ffsr: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("ffsr: interrupted; results already in place are unchanged", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
