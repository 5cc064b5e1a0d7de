"""LQG-Obstacles (van den Berg et al., ICRA 2012) on the Drake robotics toolbox.

The numerical core (``linear``, ``prediction``, ``geometry``, ``obstacle``, ``selection``) is
plain vectorised numpy plus Drake's solvers; ``systems`` wraps it in Drake ``LeafSystem`` s,
``diagram`` wires them, ``simulate`` runs scenarios.
"""

from .errors import LQGObsError, ModelError, NumericalError, ScenarioError
from .core.geometry import Box, Disc, Sphere
from .core.linear import ClosedLoop, LinearGaussianModel, closed_loop
from .core.obstacle import LQGObstacle
from .core.prediction import PredictionTables, prediction_tables
from .robots import PlanarRobot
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
