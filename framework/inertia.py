"""A rigid body's ten inertial parameters: one type, :class:`BodyInertia`, its coordinates and their names.

A body is its mass ``m``, its mass centre ``c`` (from the frame origin) and its inertia ``I`` about the
mass centre, all in the body's own frame (the convention of the URDF and of the robot model). The same
ten numbers appear in several coordinates:

* ``θ = (m, c, I#)``: what the likelihood and the physical-consistency code estimate
  (:data:`PARAMETER_NAMES`);
* ``φ = (1/m, a, I#)``: the unknowns of the MC and EM regressors (paper Eqs. 15-24; ``a = c``), named
  :data:`PHI_NAMES` (the same names, the inverse mass first);
* ``I# = (I11, I12, I13, I22, I23, I33)``: the sharp six-vector of the inertia (paper Eq. 23);
* the pseudo-inertia ``J = [[S, m c], [m c^T, m]]`` (4x4, about the frame origin), with ``S`` the second
  moment of the mass about the frame origin;
* log-Cholesky coordinates ``z`` (:data:`LOG_CHOLESKY_NAMES`; Rucker and Wensing, "Smooth parameterization
  of rigid-body inertia", IEEE RA-L 2022): ``J = U U^T`` with ::

      U = e^alpha [[e^d1, s12, s13, t1],
                   [0,    e^d2, s23, t2],
                   [0,    0,    e^d3, t3],
                   [0,    0,    0,    1 ]],

  so ``m = e^(2 alpha)``, ``c = t`` and ``Sigma = m L L^T`` (``L`` the upper 3x3 block without ``e^alpha``).

A body is *physical* when ``J`` is positive definite: ``m > 0`` and the second moment about the mass
centre ``Sigma = tr(I)/2 1 - I`` positive definite (``I`` positive definite with its principal moments
obeying the strict triangle inequality). Every real ``z`` is a physical body and every physical body has
exactly one ``z``. In θ and in φ the physical bodies form a convex set.

The maps on arrays work on NumPy arrays; :func:`theta_of_log_cholesky` and :func:`theta_of_factor` also on
CasADi symbols, so that they can sit inside a nonlinear program.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

PARAMETER_NAMES = ("m", "a1", "a2", "a3", "I11", "I12", "I13", "I22", "I23", "I33")
PLANAR_NAMES = ("m", "a1", "a2", "I33")  # what the in-plane equations of a planar robot determine


def phi_names(names=PARAMETER_NAMES) -> tuple[str, ...]:
    """The names of φ's coordinates for parameter names: the mass's coordinate is its inverse, ``1/m``."""
    return tuple("1/m" if name == "m" else name for name in names)


PHI_NAMES = phi_names()
LOG_CHOLESKY_NAMES = ("alpha", "d1", "d2", "d3", "s12", "s23", "s13", "t1", "t2", "t3")


# --- the maps on arrays -------------------------------------------------------------------------------------

def sharp(inertia) -> np.ndarray:
    """``I# = (I11, I12, I13, I22, I23, I33)`` of a symmetric 3x3 inertia (paper Eq. 23)."""
    I = np.asarray(inertia, dtype=float)
    return np.array([I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2]])


def from_sharp(v) -> np.ndarray:
    """The symmetric 3x3 inertia of ``I# = (I11, I12, I13, I22, I23, I33)``."""
    v = np.asarray(v, dtype=float)
    return np.array([[v[0], v[1], v[2]], [v[1], v[3], v[4]], [v[2], v[4], v[5]]])


def second_moment(inertia) -> np.ndarray:
    """``Sigma = tr(I)/2 1 - I``: the second moment of the mass about the mass centre, from the inertia about it."""
    I = np.asarray(inertia, dtype=float)
    I = 0.5 * (I + I.T)
    return 0.5 * np.trace(I) * np.eye(3) - I


def theta_of(mass: float, com, inertia) -> np.ndarray:
    """``θ = (m, c, I#)`` of a body's mass, mass centre and 3x3 inertia about the mass centre."""
    return np.array([float(mass), *np.asarray(com, dtype=float), *sharp(inertia)])


def phi_of_theta(theta) -> np.ndarray:
    """``φ = (1/m, c, I#)`` of ``θ`` (1/m infinite for m = 0)."""
    phi = np.array(theta, dtype=float)
    phi[0] = 1.0 / phi[0] if phi[0] != 0 else np.inf
    return phi


def theta_of_phi(phi) -> np.ndarray:
    """``θ`` of ``φ``: the same map (m = 1/(1/m))."""
    return phi_of_theta(phi)


def phi_of(mass: float, com, inertia) -> np.ndarray:
    """``φ = (1/m, c, I#)`` of a body's mass, mass centre and 3x3 inertia about the mass centre."""
    return phi_of_theta(theta_of(mass, com, inertia))


def _split(theta):
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (10,):
        raise ValueError(f"a body has 10 parameters (m, c, I#), got shape {theta.shape}")
    return theta[0], theta[1:4], from_sharp(theta[4:10])


def pseudo_inertia(theta) -> np.ndarray:
    """The 4x4 pseudo-inertia ``J = [[S, m c], [m c^T, m]]`` of ``θ`` (about the frame origin)."""
    m, c, I = _split(theta)
    S = second_moment(I) + m * np.outer(c, c)
    J = np.empty((4, 4))
    J[:3, :3], J[:3, 3], J[3, :3], J[3, 3] = S, m * c, m * c, m
    return J


def theta_of_pseudo(J) -> np.ndarray:
    """``θ`` of a pseudo-inertia (inverse of :func:`pseudo_inertia`; needs ``J[3, 3] != 0``)."""
    J = np.asarray(J, dtype=float)
    J = 0.5 * (J + J.T)
    m = J[3, 3]
    c = J[:3, 3] / m
    sigma = J[:3, :3] - m * np.outer(c, c)
    return theta_of(m, c, np.trace(sigma) * np.eye(3) - sigma)


def is_physical(theta, tol: float = 1e-9) -> bool:
    """Whether ``θ`` is a physical body: finite, ``m > 0`` and every principal second moment about the mass
    centre above ``tol`` times their sum (``tol = 0``: the pseudo-inertia is positive definite)."""
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (10,) or not np.all(np.isfinite(theta)) or not theta[0] > 0:
        return False
    values = np.linalg.eigvalsh(second_moment(from_sharp(theta[4:10])))
    return bool(values.min() > tol * max(values.sum(), 0.0) and values.sum() > 0)


def _upper_cholesky(P: np.ndarray) -> np.ndarray:
    """Upper-triangular ``L`` with positive diagonal and ``L L^T = P`` (raises LinAlgError if P is not PD)."""
    E = np.eye(3)[::-1]
    return E @ np.linalg.cholesky(E @ P @ E) @ E


def cholesky_factor(theta, margin: float = 0.0):
    """``(m, c, L)`` of a physical ``θ`` with ``Sigma = L L^T + margin tr(L L^T) 1`` (``L`` upper triangular,
    positive diagonal). Raises ``ValueError`` for a body that is not physical (or not inside the margin)."""
    m, c, I = _split(theta)
    if not (np.isfinite(m) and m > 0 and np.all(np.isfinite(c)) and np.all(np.isfinite(I))):
        raise ValueError(f"not a physical body (mass {m}, or parameters not finite)")
    sigma = second_moment(I)
    try:
        L = _upper_cholesky(sigma - margin * np.trace(sigma) / (1.0 + 3.0 * margin) * np.eye(3))
    except np.linalg.LinAlgError:
        raise ValueError(f"not a physical body: second moments about the mass centre "
                         f"{np.linalg.eigvalsh(sigma).round(12).tolist()}"
                         + (f" (margin {margin:g} of their sum)" if margin else "")) from None
    return m, c, L


def theta_of_factor(m, c, a, s12, s23, s13, margin=0.0):
    """``θ`` of mass ``m``, mass centre ``c`` and ``Sigma = L L^T + margin tr(L L^T) 1`` with
    ``L = [[a1, s12, s13], [0, a2, s23], [0, 0, a3]]``; NumPy (an array) or CasADi (a 10x1 expression)."""
    symbolic = any(isinstance(x, (ca.SX, ca.MX, ca.DM)) for x in (m, c, *a, s12, s23, s13, margin))
    P11 = a[0] * a[0] + s12 * s12 + s13 * s13
    P22 = a[1] * a[1] + s23 * s23
    P33 = a[2] * a[2]
    P12, P13, P23 = s12 * a[1] + s13 * s23, s13 * a[2], s23 * a[2]
    shift = margin * (P11 + P22 + P33)
    Q11, Q22, Q33 = P11 + shift, P22 + shift, P33 + shift
    # I = tr(Sigma) 1 - Sigma
    entries = [m, c[0], c[1], c[2], Q22 + Q33, -P12, -P13, Q11 + Q33, -P23, Q11 + Q22]
    return ca.vertcat(*entries) if symbolic else np.array(entries, dtype=float)


def coordinates(z):
    """``(z, exp)``: ten coordinates as a NumPy array (checked) or a CasADi symbol, and the matching ``exp``."""
    if isinstance(z, (ca.SX, ca.MX, ca.DM)):
        return z, ca.exp
    z = np.asarray(z, dtype=float)
    if z.shape != (10,):
        raise ValueError(f"log-Cholesky coordinates have 10 entries, got shape {z.shape}")
    return z, np.exp


def log_cholesky(theta, margin: float = 0.0) -> np.ndarray:
    """The log-Cholesky coordinates ``z`` (:data:`LOG_CHOLESKY_NAMES`) of a physical body.

    With ``margin > 0`` the coordinates are those of the map with that margin (see
    :func:`theta_of_log_cholesky`); the body must then lie inside it. Raises ``ValueError`` for a body that
    is not physical (or not inside the margin)."""
    m, c, L = cholesky_factor(theta, margin)
    root = math.sqrt(m)  # Rucker and Wensing factor e^alpha = sqrt(m) out of L
    return np.array([0.5 * math.log(m), *np.log(np.diag(L) / root), L[0, 1] / root, L[1, 2] / root,
                     L[0, 2] / root, *c])


def theta_of_log_cholesky(z, margin=0.0):
    """``θ`` of log-Cholesky coordinates ``z``: always a physical body.

    NumPy arrays give an array, CasADi ``SX``/``MX``/``DM`` column vectors a 10x1 expression. With
    ``margin = eps > 0`` the second moment about the mass centre is ``Sigma = m (L L^T + eps tr(L L^T) 1)``:
    every principal second moment is then at least about ``eps`` times their sum (strictly inside the
    physical set)."""
    z, exp = coordinates(z)
    root = exp(z[0])
    a = [exp(z[0] + z[1]), exp(z[0] + z[2]), exp(z[0] + z[3])]
    return theta_of_factor(root * root, z[7:10], a, root * z[4], root * z[5], root * z[6], margin)


def combination(v: np.ndarray, names) -> str:
    """A null-space direction as a readable combination, largest terms first."""
    v = v / np.abs(v).max()
    order = np.argsort(-np.abs(v))
    terms = [f"{v[k]:+.3g} {names[k]}" for k in order if abs(v[k]) > 1e-6]
    return " ".join(terms)


# --- the type -------------------------------------------------------------------------------------------------

def _frozen(values, shape, what: str) -> np.ndarray:
    out = np.array(values, dtype=float)
    if out.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {out.shape}")
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class BodyInertia:
    """A body's ten inertial parameters: ``mass``, ``com`` (3,) from the frame origin and ``inertia`` (3x3)
    about the mass centre, in the body's frame. Not necessarily physical (an estimate may not be):
    :meth:`is_physical` says."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "com", _frozen(self.com, (3,), "com"))
        object.__setattr__(self, "inertia", _frozen(self.inertia, (3, 3), "inertia"))

    def __eq__(self, other) -> bool:
        return isinstance(other, BodyInertia) and np.array_equal(self.to_theta(), other.to_theta())

    def __hash__(self) -> int:
        return hash(self.to_theta().tobytes())

    @classmethod
    def of(cls, body) -> "BodyInertia":
        """From any object with ``mass``, ``com`` and ``inertia`` (e.g. a URDF ``Inertial``)."""
        return cls(body.mass, body.com, body.inertia)

    @classmethod
    def from_theta(cls, theta) -> "BodyInertia":
        """From ``θ = (m, c, I#)``."""
        m, c, I = _split(theta)
        return cls(m, c, I)

    @classmethod
    def from_phi(cls, phi) -> "BodyInertia":
        """From ``φ = (1/m, c, I#)``, the regressors' unknowns."""
        return cls.from_theta(theta_of_phi(phi))

    @classmethod
    def from_pseudo_inertia(cls, J) -> "BodyInertia":
        """From the 4x4 pseudo-inertia about the frame origin."""
        return cls.from_theta(theta_of_pseudo(J))

    @classmethod
    def from_log_cholesky(cls, z, margin: float = 0.0) -> "BodyInertia":
        """From log-Cholesky coordinates (every real ``z`` is a physical body)."""
        return cls.from_theta(theta_of_log_cholesky(z, margin))

    @property
    def sharp(self) -> np.ndarray:
        """``I# = (I11, I12, I13, I22, I23, I33)``."""
        return sharp(self.inertia)

    def to_theta(self) -> np.ndarray:
        """``θ = (m, c, I#)``, named :data:`PARAMETER_NAMES`."""
        return theta_of(self.mass, self.com, self.inertia)

    def to_phi(self) -> np.ndarray:
        """``φ = (1/m, c, I#)``, named :data:`PHI_NAMES`."""
        return phi_of_theta(self.to_theta())

    def to_pseudo_inertia(self) -> np.ndarray:
        """The 4x4 pseudo-inertia ``[[S, m c], [m c^T, m]]`` about the frame origin."""
        return pseudo_inertia(self.to_theta())

    def to_log_cholesky(self, margin: float = 0.0) -> np.ndarray:
        """Raises ``ValueError`` when the body is not physical."""
        return log_cholesky(self.to_theta(), margin)

    def is_physical(self, tol: float = 1e-9) -> bool:
        """Whether the body can exist: its pseudo-inertia positive definite (to ``tol``)."""
        return is_physical(self.to_theta(), tol)

    def as_dict(self) -> dict:
        """``{"mass", "com", "inertia"}`` as plain floats and lists (what summaries hold)."""
        return {"mass": self.mass, "com": self.com.tolist(), "inertia": self.inertia.tolist()}
