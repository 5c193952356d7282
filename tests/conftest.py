"""Shared fixtures: the paper's robot (bare and with its object) and a deliberately awkward second robot."""

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image  # matplotlib's own dependency
from scipy.spatial.transform import Rotation

# the project's modules compiled to bytecode once, by the first test process, for every later one (the command
# lines and workers the tests start) to read: under PYTHONDONTWRITEBYTECODE (set where this was measured) each
# process compiled all of them again, 0.3 s of CPU each (importing framework.cli 1.8 -> 1.5 s)
sys.dont_write_bytecode = False

import framework as fw  # noqa: E402
from controllers.paths import StraightLinePath  # noqa: E402
from framework.process import configure  # noqa: E402

configure()  # what the command line does for itself and its workers: one BLAS thread, figures to files
os.environ["FFSR_MEMO"] = "0"  # every test computes its results (the memo itself: tests/test_memo.py)
# every function at -O0 (the same bits as -O1: tests/test_compiled.py): the suite's calls are too few to pay for
# -O1's compile (a clean clone's run compiled about 37 s of CPU less, and ran about 11 s longer, measured)
os.environ["FFSR_OPT"] = "0"

ROOT = Path(__file__).resolve().parents[1]
PAPER_URDF = ROOT / "studies" / "robots" / "paper6dof.urdf"
PREVIOUS_URDF = ROOT / "studies" / "robots" / "paper6dof_rpppyr.urdf"  # the reading used before issue 15
PLANAR_URDF = ROOT / "studies" / "robots" / "planar2link.urdf"
SKEWED_URDF = ROOT / "tests" / "data" / "skewed.urdf"


def touching_border(png, margin: int = 2, tolerance: int = 24) -> list[str]:
    """The sides (top, bottom, left, right) of a PNG where something other than its background is drawn
    within ``margin`` pixels of the edge: content cut off by the canvas. The background is the corner
    pixel's colour (every figure is saved with its tight box plus padding, so its corners are background);
    a pixel differs when a channel is more than ``tolerance`` of 255 away (anti-aliasing of a faint grid
    line at the padding's edge stays below it)."""
    image = Image.open(png)
    width, height = image.size
    boxes = {"top": (0, 0, width, margin), "bottom": (0, max(height - margin, 0), width, height),
             "left": (0, 0, margin, height), "right": (max(width - margin, 0), 0, width, height)}
    strips = {side: np.asarray(image.crop(box).convert("RGB"), dtype=int) for side, box in boxes.items()}
    background = strips["top"][0, 0]  # (only the strips are read: the whole image took a third of a second)
    return [side for side, strip in strips.items() if (np.abs(strip - background).max(axis=2) > tolerance).any()]


@pytest.fixture(autouse=True)
def _figures_inside_their_canvas(request):
    """Every PNG a test writes into its ``tmp_path`` (the studies' figures, run on reduced configs by the tests
    that run them) has nothing drawn at its border: content there was cut off by the canvas."""
    if "tmp_path" not in request.fixturenames:
        yield
        return
    folder = request.getfixturevalue("tmp_path")  # before the test: torn down after this fixture
    yield
    cut = {str(p.relative_to(folder)): sides for p in sorted(folder.rglob("*.png")) if (sides := touching_border(p))}
    assert not cut, f"figures with content at their border (cut off): {cut}"


# link 6 with the grasped object (paper Table 1)
OBJECT = dict(link="link6", mass=105.0, com=[0.72, 0.0, 0.0], inertia=np.diag([10.22, 13.22, 13.67]))


@pytest.fixture(scope="session")
def paper():
    return fw.load_robot(PAPER_URDF)


@pytest.fixture(scope="session")
def paper_loaded(paper):
    return paper.with_payload(**OBJECT)


@pytest.fixture(scope="session")
def fig5_start(paper_loaded):
    """The Fig. 5 start state (at rest in the bent pose of studies/fig5.toml) and path (2 m toward the base, 1 m
    left in 4 s) for the plant with its object."""
    x0 = paper_loaded.rest_state(np.radians([0, 75, -60, 60, 90, 90]))
    p0, R0 = paper_loaded.hand_pose(x0)
    return x0, StraightLinePath(p0, R0, np.array([-2.0, 1.0, 0.0]), np.zeros(3), 4.0)


@pytest.fixture(scope="session")
def previous():
    """The robot of the reading used before issue 15 (R-P-P-P-Y-R), for tests of its physics."""
    return fw.load_robot(PREVIOUS_URDF)


@pytest.fixture(scope="session")
def previous_loaded(previous):
    return previous.with_payload(**OBJECT)


@pytest.fixture(scope="session")
def skewed():
    return fw.load_robot(SKEWED_URDF)


def random_state(robot, seed, speed=1.0):
    """A generic state: any base pose and velocity, joint angles and rates."""
    rng = np.random.default_rng(seed)
    n = robot.n
    return robot.state(
        q=rng.uniform(-np.pi, np.pi, n),
        qd=speed * rng.normal(size=n),
        r_B=rng.normal(size=3),
        quat_B=Rotation.random(random_state=seed).as_quat(),
        v_B=speed * rng.normal(size=3),
        w_B=speed * rng.normal(size=3),
    )
