"""The layout of a free-floating robot's state vector: the one place that knows where each part sits.

    x = [r_B (3), quat_B (4, x y z w), q (n), v_B (3), w_B (3), qd (n)]

``r_B`` is the base link frame origin in Σ_I, ``quat_B`` the base attitude (base frame -> Σ_I), ``q`` the
joint angles, ``v_B`` the inertial velocity of the base frame origin and ``w_B`` the base angular velocity,
both in Σ_I, ``qd`` the joint rates. The velocity coordinates are ``nu = [v_B, w_B, qd]``.

As Pinocchio's ``nq``/``nv``/``idx_q``: every other module asks a :class:`StateLayout` for slices
(``layout.q``) or named views (``layout.view(x).q``) instead of writing index arithmetic; a test checks that
none does. Views work on one state (nx,), on rows of states (..., nx), and on CasADi vectors.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

PARTS = ("r_B", "quat_B", "q", "v_B", "w_B", "qd")
R_B, QUAT_B = slice(0, 3), slice(3, 7)  # the parts whose place does not depend on the joint count


class StateView(NamedTuple):
    """The parts of a state (or of states along the last axis): views, not copies, of a NumPy array."""

    r_B: object
    quat_B: object
    q: object
    v_B: object
    w_B: object
    qd: object


@dataclass(frozen=True)
class StateLayout:
    """Where each part of the state of a robot with ``n`` joints sits (module docstring)."""

    n: int

    @property
    def nx(self) -> int:
        """The state's length, ``13 + 2 n``."""
        return 13 + 2 * self.n

    @property
    def nv(self) -> int:
        """The velocity coordinates' length, ``6 + n``."""
        return 6 + self.n

    r_B = property(lambda self: R_B, doc="base position in Σ_I")
    quat_B = property(lambda self: QUAT_B, doc="base attitude quaternion (x y z w)")
    q = property(lambda self: slice(7, 7 + self.n), doc="joint angles")
    v_B = property(lambda self: slice(7 + self.n, 10 + self.n), doc="base origin velocity in Σ_I")
    w_B = property(lambda self: slice(10 + self.n, 13 + self.n), doc="base angular velocity in Σ_I")
    qd = property(lambda self: slice(13 + self.n, 13 + 2 * self.n), doc="joint rates")
    position = property(lambda self: slice(0, 7 + self.n), doc="[r_B, quat_B, q]")
    velocity = property(lambda self: slice(7 + self.n, 13 + 2 * self.n), doc="nu = [v_B, w_B, qd]")
    base_velocity = property(lambda self: slice(7 + self.n, 13 + self.n), doc="[v_B, w_B]")

    def slices(self) -> dict[str, slice]:
        """Every part's slice, by name (:data:`PARTS`)."""
        return dict(zip(PARTS, self._slices))

    @cached_property
    def _slices(self) -> tuple[slice, ...]:
        return tuple(getattr(self, name) for name in PARTS)

    def view(self, x) -> StateView:
        """The named parts of ``x`` (nx,) or (..., nx); NumPy views share memory with ``x``."""
        if isinstance(x, np.ndarray):
            return StateView(*(x[..., s] for s in self._slices))
        return StateView(*(x[s] for s in self._slices))

    def pack(self, r_B, quat_B, q, v_B, w_B, qd) -> np.ndarray:
        """The state of its parts (each one part, or rows of parts with the same leading shape)."""
        parts = [np.asarray(p, dtype=float) for p in (r_B, quat_B, q, v_B, w_B, qd)]
        return np.concatenate(parts, axis=-1)
