"""Robot models behind one protocol (``base.RobotModel``), and the registries of robot types.

A scenario's ``robot: {type: NAME, ...}`` names a robot type: a built-in one
(``ROBOTS``: ``planar``, ``quadrotor``, ``point3d``), one the caller registered on its own
``RobotRegistry`` (``register_robot``, then ``load_scenario(..., robots=registry)``), or an
importable factory ``"package.module:attribute"``. A robot type is either a class with a
``dim`` and ``from_spec(spec, *, noise_scale, source)`` (as the built-ins) or a function
``make(spec, *, noise_scale, source)`` returning a robot model (``base.RobotModel``).

The registry is an object the caller owns and passes on, not module state: two scenarios
loaded in one process with different registries cannot see each other's robots, and an
import string needs no registration at all (the scenario file names its code, as a Python
entry point would). The ``RobotSpec`` of a parsed scenario carries its resolved type
(``robot_type``), so a scenario keeps working wherever it is passed.
"""

from __future__ import annotations

import importlib
from types import MappingProxyType

from ..errors import LQGObsError, ScenarioError
from .base import LoopCell, RobotModel, RobotSpec, RobotSystems
from .planar import DoubleIntegratorRobot, PlanarRobot
from .point3d import Point3DRobot
from .quadrotor.model import QuadrotorRobot

#: The built-in robot type names (as in scenario files) → model class (``from_spec``, ``dim``).
ROBOTS = MappingProxyType(
    {
        "planar": PlanarRobot,
        "quadrotor": QuadrotorRobot,
        "point3d": Point3DRobot,
    }
)


class FactoryRobotType:
    """A robot type made of a function ``make(spec, *, noise_scale, source)`` that returns a
    robot model; ``dim`` is the first model's (``resolve_dim``). ``name``: as in messages."""

    def __init__(self, name: str, make, dim: int | None = None):
        self.name = name
        self.make = make
        self.dim = dim

    def from_spec(self, spec: RobotSpec, *, noise_scale: float, source: str):
        """The factory's model for ``spec``; its errors become a ``ScenarioError`` naming the
        field ``robot.type``."""
        try:
            model = self.make(spec, noise_scale=noise_scale, source=source)
        except ScenarioError:
            raise
        except Exception as exc:  # a user's factory: any failure is bad input
            raise ScenarioError(
                f"{source}: field 'robot.type': factory {self.name!r} failed "
                f"({type(exc).__name__}: {exc})"
            ) from exc
        dim = getattr(model, "dim", None)
        if dim not in (2, 3) or not callable(getattr(model, "cell_at", None)):
            raise ScenarioError(
                f"{source}: field 'robot.type': factory {self.name!r} returned {model!r}, "
                "not a robot model (a 2-D or 3-D robots.RobotModel)"
            )
        if self.dim is None:
            self.dim = int(dim)
        return model


def _import(text: str, source: str, key: str):
    module_name, _, attribute = text.partition(":")
    try:
        found = importlib.import_module(module_name)
        for part in attribute.split("."):
            found = getattr(found, part)
    except Exception as exc:  # any failure to import the user's code is bad input
        raise ScenarioError(
            f"{source}: field '{key}': cannot import the robot factory {text!r} "
            f"({type(exc).__name__}: {exc})"
        ) from exc
    return found


def _as_type(name: str, factory):
    if hasattr(factory, "from_spec") and hasattr(factory, "dim"):
        return factory
    if callable(factory):
        return FactoryRobotType(name, factory)
    raise LQGObsError(
        f"robot factory {name!r} must be a class with dim and from_spec, or a function "
        f"(spec, *, noise_scale, source) -> robot model; got {factory!r}"
    )


class RobotRegistry:
    """Robot type names → robot types (module doc), owned by whoever loads scenarios.

    Starts with the built-in ``ROBOTS``; ``register_robot(name, factory)`` adds one.
    ``resolve(type_name, source=, key=)`` returns the type of a name or of an import string
    ``"module:attribute"``; an unknown name or a failing import is a ``ScenarioError`` naming
    ``key``.
    """

    def __init__(self):
        self._types = dict(ROBOTS)

    def register_robot(self, name: str, factory) -> None:
        """Add the robot type ``factory`` under ``name`` (letters, digits, ``_`` and ``-``;
        not a built-in's)."""
        if (
            not isinstance(name, str)
            or not name
            or not name.replace("_", "").replace("-", "").isalnum()
        ):
            raise LQGObsError(f"robot type name must be letters, digits, '_', '-'; got {name!r}")
        if name in ROBOTS:
            raise LQGObsError(f"robot type name {name!r} is a built-in robot's")
        self._types[name] = _as_type(name, factory)

    def names(self) -> tuple:
        """The registered type names (built-ins first)."""
        return tuple(self._types)

    def resolve(self, type_name, *, source: str = "<memory>", key: str = "robot.type"):
        """The robot type called ``type_name`` (module doc)."""
        if isinstance(type_name, str) and type_name in self._types:
            return self._types[type_name]
        if isinstance(type_name, str) and ":" in type_name:
            found = _import(type_name, source, key)
            try:
                return _as_type(type_name, found)
            except LQGObsError as exc:
                raise ScenarioError(f"{source}: field '{key}': {exc}") from exc
        raise ScenarioError(
            f"{source}: field '{key}' must be one of {self.names()} or an importable factory "
            f"'module:attribute', got {type_name!r}"
        )


def robot_type(spec: RobotSpec):
    """The robot type of a parsed ``spec``: the one it was resolved to, else ``ROBOTS``'s."""
    return spec.factory if spec.factory is not None else ROBOTS[spec.type]


__all__ = [
    "ROBOTS",
    "DoubleIntegratorRobot",
    "FactoryRobotType",
    "LoopCell",
    "PlanarRobot",
    "Point3DRobot",
    "QuadrotorRobot",
    "RobotModel",
    "RobotRegistry",
    "RobotSpec",
    "RobotSystems",
    "robot_type",
]
