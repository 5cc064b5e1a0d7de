"""Drake ``LeafSystem`` s: thin wrappers around the numerical core."""

from .common import (
    ClearanceMonitor,
    LQGController,
    LQGObstacleSelector,
    RobotPose,
    SteadyStateKalmanFilterSystem,
)
from .planar import PlanarRobotPlant, PlanarRobotPlant_, PositionSensor

__all__ = [
    "ClearanceMonitor",
    "LQGController",
    "LQGObstacleSelector",
    "PlanarRobotPlant",
    "PlanarRobotPlant_",
    "PositionSensor",
    "RobotPose",
    "SteadyStateKalmanFilterSystem",
]
