"""One type for a body's ten inertial parameters: its coordinates, their names, and what is physical."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from framework.errors import ModelError
from framework.inertia import LOG_CHOLESKY_NAMES, PARAMETER_NAMES, PHI_NAMES, PLANAR_NAMES, BodyInertia, phi_names
from framework.urdf import Inertial, check_inertial

R = Rotation.from_rotvec([0.3, -0.5, 0.7]).as_matrix()
BODY = BodyInertia(40.0, [0.5, 0.1, -0.05], R @ np.diag([3.0, 4.0, 5.0]) @ R.T)


def test_one_tuple_of_names_and_its_phi_form():
    assert PARAMETER_NAMES == ("m", "a1", "a2", "a3", "I11", "I12", "I13", "I22", "I23", "I33")
    assert PHI_NAMES == ("1/m", *PARAMETER_NAMES[1:]) and phi_names(PLANAR_NAMES) == ("1/m", "a1", "a2", "I33")
    assert set(PLANAR_NAMES) <= set(PARAMETER_NAMES) and len(LOG_CHOLESKY_NAMES) == 10
    # the identification modules use these very tuples, not copies
    from framework.identification import PARAMETERS, PLANAR_PARAMETERS
    from framework.identification import likelihood as lk
    from framework.studies import identification as ident
    assert PARAMETERS is PHI_NAMES and lk.THETA is PARAMETER_NAMES and ident.PHYSICAL is PARAMETER_NAMES
    assert PLANAR_PARAMETERS == phi_names(PLANAR_NAMES)


def test_conversions_are_inverse():
    theta = BODY.to_theta()
    assert theta[0] == 40.0 and np.array_equal(theta[1:4], BODY.com) and np.array_equal(theta[4:], BODY.sharp)
    assert BodyInertia.from_theta(theta) == BODY  # exact
    phi = BODY.to_phi()
    assert phi[0] == 1 / 40.0 and np.array_equal(phi[1:], theta[1:])
    assert np.allclose(BodyInertia.from_phi(phi).to_theta(), theta, rtol=1e-15, atol=0)
    for other in (BodyInertia.from_pseudo_inertia(BODY.to_pseudo_inertia()),
                  BodyInertia.from_log_cholesky(BODY.to_log_cholesky())):
        assert np.allclose(other.to_theta(), theta, rtol=1e-12, atol=1e-12)
    # the sharp six-vector is the URDF reader's, and the pseudo-inertia's corner is the mass
    J = BODY.to_pseudo_inertia()
    assert J[3, 3] == 40.0 and np.allclose(J[:3, 3], 40.0 * BODY.com) and np.linalg.eigvalsh(J).min() > 0
    assert BodyInertia.of(Inertial(BODY.mass, BODY.com, BODY.inertia)) == BODY


def test_a_value_type():
    with pytest.raises(dataclasses.FrozenInstanceError):
        BODY.mass = 1.0
    with pytest.raises(ValueError):
        BODY.com[0] = 1.0  # read-only arrays
    assert hash(BodyInertia.from_theta(BODY.to_theta())) == hash(BODY)
    assert BODY != BodyInertia(41.0, BODY.com, BODY.inertia)
    with pytest.raises(ValueError, match="shape"):
        BodyInertia(1.0, [0.0, 0.0], np.eye(3))
    assert BODY.as_dict() == {"mass": 40.0, "com": BODY.com.tolist(), "inertia": BODY.inertia.tolist()}


@pytest.mark.parametrize("moments, mass, physical", [
    ((3.0, 4.0, 5.0), 40.0, True), ((3.0, 4.0, -0.5), 40.0, False), ((1.0, 1.0, 3.0), 40.0, False),
    ((3.0, 4.0, 5.0), -1.0, False)])
def test_is_physical_agrees_with_the_robot_model(moments, mass, physical):
    body = BodyInertia(mass, BODY.com, R @ np.diag(moments) @ R.T)
    assert body.is_physical() == physical
    try:
        check_inertial(Inertial(body.mass, body.com, body.inertia), "body")
        accepted = True
    except ModelError:
        accepted = False
    assert accepted == physical
    if not physical:
        with pytest.raises(ValueError, match="not a physical body"):
            body.to_log_cholesky()
