"""Errors the framework raises on bad input.

Every error carries a message that says what is wrong and where (file,
element, key, time); the command line prints it without a traceback and exits
with a non-zero code (2 for bad input, 1 for a failure while running).
"""


class FrameworkError(Exception):
    """Base class: a problem the user can act on, described by its message."""

    exit_code = 1


class InputError(FrameworkError, ValueError):
    """A wrong argument to a public function or method (shape, a non-finite value, an impossible
    request): the message names the function and the argument. Also a :class:`ValueError`."""

    exit_code = 2


class ModelError(FrameworkError):
    """A robot description (URDF) that cannot be used: malformed, unsupported or non-physical."""

    exit_code = 2


class ConfigError(FrameworkError):
    """A study config with an unknown key, a wrong type or a missing file."""

    exit_code = 2


class SimulationError(FrameworkError):
    """An integration that failed; the message gives the time and the solver's reason."""


class SimulationInputError(SimulationError, InputError):
    """A simulation asked for with a wrong argument (state, torque, times): refused before integrating."""

    exit_code = 2


class IdentificationError(FrameworkError):
    """An identification request that the data cannot answer (no samples, bad trial, ...)."""

    exit_code = 2


class ControlError(FrameworkError):
    """A controller that cannot produce a command (e.g. a singular Jacobian without damping)."""


class LogError(IdentificationError):
    """A recorded log (CSV) that cannot be used: the message names the file, the row and the column."""


class Terminated(BaseException):
    """SIGTERM, raised where the program is (see :func:`terminate`), so that it unwinds as on Ctrl-C:
    every temporary folder of the run is removed and the results in place stay as they were."""


def terminate(signum, frame) -> None:
    """A SIGTERM handler: raise :class:`Terminated`."""
    raise Terminated()
