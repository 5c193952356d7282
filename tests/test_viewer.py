"""The 3-D viewer ([output] viewer = true): a self-contained viewer.html, opened in headless Chromium, draws the
robot in every run's panel (checked from a screenshot). Under CI=true a missing Chromium fails the test."""

import os
import re
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from helpers import edits, study_text

from framework.runner import run_study

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run"]


def _chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found
    if os.environ.get("CI") == "true":
        pytest.fail("chromium is needed under CI (the viewer's test); .ci/run installs it (apt-get install chromium)",
                    pytrace=False)
    pytest.skip("chromium is not installed (apt-get install chromium)")


def test_viewer_is_self_contained_and_draws_the_robot(tmp_path):
    text = edits(study_text("fig5"), ('source = "../results/table3/summary.json"', 'source = "robots/paper6dof.urdf"'),
                 ("t_end = 6.0", "t_end = 1.0"))
    text = re.sub(r"\[\[controllers\]\]\nname = \"identified\".*", "", text, flags=re.S)  # true and nominal only
    text = text.replace('source = "robots/paper6dof.urdf"', 'mass = 105.0\ncom = [0.72, 0.0, 0.0]\n'
                        'inertia = [10.22, 13.22, 13.67]')
    (tmp_path / "v.toml").write_text(text + "\n[output]\nviewer = true\nviewer_fps = 10\n")
    run_study(tmp_path / "v.toml", tmp_path / "out", quiet=True, figures=False)
    page = (tmp_path / "out" / "viewer.html").read_text()
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=", page) and "http" not in page  # nothing fetched
    shot = tmp_path / "shot.png"
    profile = tmp_path / "profile"
    done = subprocess.run([_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--window-size=1000,520",
                           "--virtual-time-budget=1500", f"--screenshot={shot}",
                           (tmp_path / "out" / "viewer.html").as_uri()], capture_output=True, timeout=120)
    assert shot.is_file(), done.stderr.decode()[-2000:]
    pixels = np.asarray(Image.open(shot).convert("RGB"), dtype=int)
    shutil.move(shot, tmp_path.parent / f"{tmp_path.name}-viewer.png")  # a screenshot, not a figure to check
    blue = (pixels[..., 2] > pixels[..., 0] + 40) & (pixels[..., 2] > 120)  # the links' boxes (#1f77b4, filled)
    dark = pixels.max(axis=2) < 60  # the joint chain
    for half in (slice(0, 480), slice(480, 1000)):  # the two runs' panels side by side
        assert blue[100:, half].sum() > 300 and dark[100:, half].sum() > 100
