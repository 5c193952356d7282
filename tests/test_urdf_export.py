"""Writing an identified body back into a URDF: round trip, fixed links, and every refusal."""

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import PAPER_URDF, SKEWED_URDF, random_state

import framework as fw
from framework.errors import ModelError
from framework.model import _structure_key
from framework.urdf import Inertial, write_inertial

# a full inertia tensor (principal moments 3, 4, 5 on rotated axes) and an off-axis mass centre
R = Rotation.from_rotvec([0.3, -0.5, 0.7]).as_matrix()
ESTIMATE = Inertial(40.0, np.array([0.5, 0.1, -0.05]), R @ np.diag([3.0, 4.0, 5.0]) @ R.T)


def assert_inertial(actual: Inertial, expected: Inertial, tol=1e-12):
    assert actual.mass == pytest.approx(expected.mass, abs=tol, rel=0)
    np.testing.assert_allclose(actual.com, expected.com, atol=tol, rtol=0)
    np.testing.assert_allclose(actual.inertia, expected.inertia, atol=tol, rtol=0)


def link_block(text: str, name: str) -> str:
    return re.search(rf'<link name="{name}"(/>|>.*?</link>)', text, re.S).group(0)


def test_round_trip_paper_link6(paper, tmp_path):
    assert np.abs(ESTIMATE.inertia[np.triu_indices(3, 1)]).min() > 0.1  # every off-diagonal term is there
    out = write_inertial(PAPER_URDF, "link6", ESTIMATE, tmp_path / "identified.urdf", note="EM -- results/table3")
    loaded = fw.load_robot(out)

    assert_inertial(loaded.inertial("link6"), ESTIMATE)
    six = paper.description.body_index("link6")
    for i, (old, new) in enumerate(zip(paper.description.bodies, loaded.description.bodies)):
        if i != six:
            assert old.name == new.name and np.array_equal(old.inertial.vector(), new.inertial.vector())
    assert _structure_key(loaded.description, "hand") == _structure_key(paper.description, "hand")

    payload = paper.with_payload("link6", ESTIMATE.mass, ESTIMATE.com, ESTIMATE.inertia)
    x = random_state(paper, 7)
    tau = np.random.default_rng(7).normal(size=paper.n) * 20
    np.testing.assert_allclose(loaded.forward_dynamics(x, tau), payload.forward_dynamics(x, tau), rtol=1e-12, atol=1e-12)

    # only link 6's element changed; the rest of the file (prolog comment included) is the same text
    source, written = PAPER_URDF.read_text(), out.read_text()
    block = link_block(written, "link6")
    assert "identified inertial" in block and "EM - - results/table3" in block  # "--" is illegal in a comment
    assert written.replace(block, "") == source.replace(link_block(source, "link6"), "")


def test_fixed_child_is_not_counted_twice(skewed, tmp_path):
    """a2_motor is fixed to a2_link: the estimate is the whole body's, so the motor's own inertial goes."""
    out = write_inertial(SKEWED_URDF, "a2_link", ESTIMATE, tmp_path / "skewed_id.urdf")
    loaded = fw.load_robot(out)
    assert_inertial(loaded.inertial("a2_link"), ESTIMATE)
    assert_inertial(loaded.inertial("a2_motor"), ESTIMATE)  # the same body
    before = skewed.inertial("a2_link").mass
    assert loaded.total_mass == pytest.approx(skewed.total_mass - before + ESTIMATE.mass, abs=1e-12)
    motor = ET.parse(out).getroot().find("link[@name='a2_motor']")
    assert motor.find("inertial") is None
    assert "inertial removed" in link_block(out.read_text(), "a2_motor")


def test_fixed_child_link_as_target_matches_with_payload(skewed, tmp_path):
    """Parameters given in a fixed child's frame (as with_payload takes them) land in its <inertial>."""
    out = write_inertial(SKEWED_URDF, "a2_motor", ESTIMATE, tmp_path / "motor_id.urdf")
    loaded = fw.load_robot(out)
    payload = skewed.with_payload("a2_motor", ESTIMATE.mass, ESTIMATE.com, ESTIMATE.inertia)
    assert_inertial(loaded.inertial("a2_link"), payload.inertial("a2_link"))
    assert not np.allclose(payload.inertial("a2_link").com, ESTIMATE.com)  # the frame transform mattered
    assert ET.parse(out).getroot().find("link[@name='a2_link']").find("inertial") is None
    x = random_state(skewed, 3)
    tau = np.random.default_rng(3).normal(size=skewed.n)
    np.testing.assert_allclose(loaded.forward_dynamics(x, tau), payload.forward_dynamics(x, tau), rtol=1e-12, atol=1e-12)


def test_massless_link_gets_an_inertial(paper, tmp_path):
    """The hand link has no <inertial> (massless); written there, link 6's own inertial is removed."""
    out = write_inertial(PAPER_URDF, "hand", ESTIMATE, tmp_path / "hand_id.urdf")
    loaded = fw.load_robot(out)
    payload = paper.with_payload("hand", ESTIMATE.mass, ESTIMATE.com, ESTIMATE.inertia)
    assert_inertial(loaded.inertial("link6"), payload.inertial("link6"))
    assert loaded.total_mass == pytest.approx(paper.total_mass - 5.0 + ESTIMATE.mass)


NEGATIVE = Inertial(40.0, np.zeros(3), R @ np.diag([3.0, 4.0, -0.5]) @ R.T)
TRIANGLE = Inertial(40.0, np.zeros(3), R @ np.diag([1.0, 1.0, 3.0]) @ R.T)


@pytest.mark.parametrize(
    "link, inertial, problem",
    [
        ("link6", NEGATIVE, "not positive definite"),
        ("link6", TRIANGLE, "triangle inequality"),
        ("link6", Inertial(0.0, np.zeros(3), np.zeros((3, 3))), "mass must be positive"),
        ("link6", Inertial(-1.0, ESTIMATE.com, ESTIMATE.inertia), "mass must be positive"),
        ("link9", ESTIMATE, "no link named 'link9'"),
        ("base", ESTIMATE, "base body"),
    ],
    ids=["negative-moment", "triangle", "zero-mass", "negative-mass", "unknown-link", "base"],
)
def test_refusals_name_link_and_problem(tmp_path, link, inertial, problem):
    out = tmp_path / "out.urdf"
    out.write_text("old")
    with pytest.raises(ModelError, match=problem) as info:
        write_inertial(PAPER_URDF, link, inertial, out)
    assert f"'{link}'" in str(info.value)
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out.urdf"]


def test_refuses_to_overwrite_the_source(tmp_path):
    copy = tmp_path / "robot.urdf"
    copy.write_text(PAPER_URDF.read_text())
    (tmp_path / "sub").mkdir()
    for out in (copy, tmp_path / "sub" / ".." / "robot.urdf"):
        with pytest.raises(ModelError, match="source file itself"):
            write_inertial(copy, "link6", ESTIMATE, out)
    assert copy.read_text() == PAPER_URDF.read_text()
