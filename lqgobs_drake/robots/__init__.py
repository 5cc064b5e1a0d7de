"""Robot models behind one protocol (``base.RobotModel``), and their registry.

A scenario's ``robot: {type: NAME, ...}`` picks ``ROBOTS[NAME]``; adding a robot is one
module and one line here.
"""

from types import MappingProxyType

from .base import LoopCell, RobotModel, RobotSpec, RobotSystems
from .planar import DoubleIntegratorRobot, PlanarRobot
from .point3d import Point3DRobot
from .quadrotor.model import QuadrotorRobot

#: Robot type name (as in scenario files) → model class (``from_spec``, ``dim``).
ROBOTS = MappingProxyType(
    {
        "planar": PlanarRobot,
        "quadrotor": QuadrotorRobot,
        "point3d": Point3DRobot,
    }
)

__all__ = [
    "ROBOTS",
    "DoubleIntegratorRobot",
    "LoopCell",
    "PlanarRobot",
    "Point3DRobot",
    "QuadrotorRobot",
    "RobotModel",
    "RobotSpec",
    "RobotSystems",
]
