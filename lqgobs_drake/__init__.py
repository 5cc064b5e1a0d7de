"""LQG-Obstacles (van den Berg et al., ICRA 2012) on the Drake robotics toolbox.

The numerical core (``core``: closed loop, prediction tables, geometry, membership, selection)
is plain vectorised numpy plus Drake's solvers; ``robots`` holds the robot models behind one
protocol; ``systems`` wraps the core in Drake ``LeafSystem`` s; ``diagram`` wires a scenario's
diagram; ``simulate`` runs it. The method and the design: ``docs/method.md``.
"""

from .core.geometry import Box, Disc, Sphere
from .core.linear import ClosedLoop, LinearGaussianModel, closed_loop
from .core.obstacle import LQGObstacle
from .core.prediction import PredictionTables, prediction_tables
from .errors import LQGObsError, ModelError, NumericalError, ScenarioError
from .robots import PlanarRobot, Point3DRobot, QuadrotorRobot
from .scenario import Scenario, builtin_scenarios, load_scenario

__all__ = [
    "Box",
    "ClosedLoop",
    "Disc",
    "LQGObsError",
    "LQGObstacle",
    "LinearGaussianModel",
    "ModelError",
    "NumericalError",
    "PlanarRobot",
    "Point3DRobot",
    "QuadrotorRobot",
    "PredictionTables",
    "Scenario",
    "ScenarioError",
    "Sphere",
    "builtin_scenarios",
    "closed_loop",
    "load_scenario",
    "prediction_tables",
]
__version__ = "0.1.0"
