"""Helpers that keep a test from passing by accident.

``edit`` changes a config's text and raises when the text to change is not
there (a silent ``str.replace`` miss would run the unchanged config, or read
results the test did not make). ``require`` imports an optional test
dependency: outside CI its absence skips the test; under CI (``CI=true``) it fails.
``ffsr_here`` runs the command line in the test's own process (no interpreter start-up).
"""

from __future__ import annotations

import importlib
import io
import os
import re
import signal
import subprocess
from contextlib import redirect_stderr, redirect_stdout

import pytest

from conftest import ROOT, touching_border  # noqa: F401  (touching_border: for the tests)
from framework.cli import main


# the paper's robot carrying its object (what the small control configs share)
PAPER_CARRYING = f"""[robot]
urdf = "{ROOT}/studies/robots/paper6dof.urdf"
[robot.payload]
link = "link6"
mass = 105.0
com = [0.72, 0.0, 0.0]
inertia = [10.22, 13.22, 13.67]
"""
# and identifying link 6 (what the small identification configs share)
PAPER_WITH_OBJECT = PAPER_CARRYING + """[identify]
link = "link6"
"""

# one trial of joint 2 (1 s): the cheapest identification study
ONE_TRIAL = f"""study = "identification"
{PAPER_WITH_OBJECT}[[trials]]
name = "joint 2"
joint = "joint2"
duration = 1.0
"""


def edit(text: str, old: str, new: str, count: int | None = None) -> str:
    """``text`` with every ``old`` replaced by ``new``; raises unless ``old`` occurs (exactly ``count`` times)."""
    found = text.count(old)
    if found == 0 or (count is not None and found != count):
        expected = "at least once" if count is None else f"{count} times"
        raise AssertionError(f"edit: {old!r} occurs {found} times in the text, expected {expected}")
    return text.replace(old, new)


def edits(text: str, *changes: tuple[str, str]) -> str:
    """``text`` with each ``(old, new)`` of ``changes`` applied in turn by :func:`edit`."""
    for old, new in changes:
        text = edit(text, old, new)
    return text


def study_text(name: str) -> str:
    """``studies/<name>.toml`` with its robot (and reference) paths absolute and without its ``needs`` (the
    studies beside it), to be run from a temporary folder."""
    text = edit((ROOT / "studies" / f"{name}.toml").read_text(), '"robots/', f'"{ROOT}/studies/robots/')
    text = re.sub(r"(?m)^needs = .*$", "", text)
    if '"reference/' in text:  # only the configs that compare with the paper name the reference file
        text = edit(text, '"reference/', f'"{ROOT}/studies/reference/')
    return text


def require(module: str, why: str):
    """Import ``module``; outside CI a missing one skips the test, under CI it fails the run."""
    if os.environ.get("CI") != "true":
        return pytest.importorskip(module, reason=f"{module} is not installed ({why})")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        pytest.fail(f"{module} is needed under CI ({why}) and cannot be imported: {exc}; "
                    "install the test extras: pip install -e '.[test]'", pytrace=False)


def ffsr_here(*args: str) -> subprocess.CompletedProcess:
    """``ffsr ARGS`` by ``framework.cli.main`` in this process: its exit code and what it printed, as a real
    ``python -m framework ARGS`` gives them (``__main__`` is ``sys.exit(main())``), without the 1-2 s of an
    interpreter importing NumPy, SciPy, CasADi and Matplotlib. An exception that main lets through escapes
    here and fails the test (a real run would print its traceback). Paths must be absolute (the working
    folder is the test's). The SIGTERM handler main installs is put back."""
    out, err = io.StringIO(), io.StringIO()
    handler = signal.getsignal(signal.SIGTERM)
    try:
        with redirect_stdout(out), redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exc:  # argparse: --help, a usage error
                code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    finally:
        signal.signal(signal.SIGTERM, handler)
    return subprocess.CompletedProcess(["ffsr", *args], code, out.getvalue(), err.getvalue())


def interruptible() -> None:
    """A subprocess's ``preexec_fn``: SIGINT at its default, as a terminal starts a program, also when the test
    run itself was started with SIGINT ignored (a background job of a script, nohup): an ignored SIGINT is
    inherited through exec, and Python then installs no KeyboardInterrupt handler (a Ctrl-C test would fail)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def write_estimators(tmp_path, scale: float) -> None:
    """studies/estimators.toml into ``tmp_path`` with Table 3 noise times ``scale`` (0: exact records, raw samples):
    the identification a small before_after config reads."""
    from framework.identification.sensors import TABLE3_NOISE
    estimators = study_text("estimators")
    for name, value in TABLE3_NOISE.items():
        estimators = edit(estimators, f"\n{name} = {value}", f"\n{name} = {value * scale}", count=1)
    if scale == 0:
        estimators = edit(estimators, "fit = true", "fit = false")
    (tmp_path / "estimators.toml").write_text(estimators)
