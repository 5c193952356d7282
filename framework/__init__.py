"""ffsr: closed-loop control studies of free-flying space robots.

The flow of data (see docs/index.md): URDF -> :class:`Robot` (compiled dynamics) ->
:func:`simulate` -> :class:`Trajectory` -> sensors -> identification ->
controllers -> studies writing ``results/<study>/``.

Importing it changes nothing in the process: the command line and its workers apply the process
settings (BLAS threads, plotting backend: :mod:`framework.process`).
"""

from .actuators import Actuators, Thrusters
from .errors import ConfigError, FrameworkError, ModelError, SimulationError
from .identification import Estimate, Record
from .identification.physical import nearest_physical
from .inertia import BodyInertia
from .model import Robot, load_robot
from .motion import CosineRamp, JointMotion, SinePulse, SineSeries
from .notebook import LogRecord, SavedResult, identify, load_result, read_logs
from .simulate import Trajectory, simulate

__all__ = ["Robot", "load_robot", "Actuators", "Thrusters", "simulate", "Trajectory", "CosineRamp", "JointMotion", "SinePulse", "SineSeries",
           "BodyInertia", "Record", "LogRecord", "Estimate", "read_logs", "identify", "nearest_physical",
           "load_result", "SavedResult", "FrameworkError", "ModelError", "ConfigError", "SimulationError"]
__version__ = "0.1.0"
