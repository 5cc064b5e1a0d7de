"""LQG-Obstacles (van den Berg et al., ICRA 2012) on the Drake robotics toolbox.

The numerical core (``core``: closed loop, prediction tables, geometry, membership, selection)
is plain vectorised numpy plus Drake's solvers; ``robots`` holds the robot models behind one
protocol; ``systems`` wraps the core in Drake ``LeafSystem`` s; ``diagram`` wires a scenario's
diagram; ``simulate`` runs it; ``controller.add_lqg_obstacle_controller`` puts the method on a
Drake plant of the user's own. The method and the design: ``docs/method.md``.
"""

from .controller import LQGObstacleController, add_lqg_obstacle_controller
from .core.geometry.shapes import Box, Disc, Sphere
from .core.model.limits import Limits
from .core.model.linear import ClosedLoop, LinearGaussianModel, closed_loop
from .core.model.prediction import PredictionTables, prediction_tables
from .core.obstacle.obstacle import LQGObstacle
from .core.selection.policy import SelectionPolicy, World
from .errors import LQGObsError, ModelError, NumericalError, ScenarioError
from .robots import PlanarRobot, Point3DRobot, QuadrotorRobot, RobotRegistry
from .scenario import Scenario, builtin_scenarios, load_scenario
from .scene import ObstacleReader
from .selector_robot import LinearizedRobot, SelectorRobot
from .systems.selector import LQGObstacleSelector

__all__ = [
    "Box",
    "ClosedLoop",
    "Disc",
    "LQGObsError",
    "LQGObstacle",
    "LQGObstacleController",
    "LQGObstacleSelector",
    "Limits",
    "LinearGaussianModel",
    "LinearizedRobot",
    "ModelError",
    "NumericalError",
    "ObstacleReader",
    "PlanarRobot",
    "Point3DRobot",
    "QuadrotorRobot",
    "RobotRegistry",
    "PredictionTables",
    "Scenario",
    "SelectionPolicy",
    "SelectorRobot",
    "ScenarioError",
    "Sphere",
    "World",
    "add_lqg_obstacle_controller",
    "builtin_scenarios",
    "closed_loop",
    "load_scenario",
    "prediction_tables",
]
__version__ = "0.1.0"
