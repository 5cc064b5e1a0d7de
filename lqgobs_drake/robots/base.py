"""The one protocol every robot model implements, and what it hands to the diagram.

A robot model is the only place that knows a robot's dynamics, sensors and controller design.
Everything else (the selector, the factory in ``diagram.py``, the simulation, faults, the
benchmarks) talks to it through ``RobotModel``:

* its scenario configuration (``from_spec``), configuration dimension ``dim``, radius, state
  and input sizes;
* how it adds its plant, sensors and estimator to a ``DiagramBuilder`` under a name prefix
  (``add_systems``, returning ``RobotSystems``);
* its linear loop and prediction tables at an estimate (``cell_at``: a ``LoopCell``, the
  "robot" an ``LQGObstacle`` is built for), and the coordinates the tables use
  (``linear_coordinates``);
* its sensor groups (rows of the measurement) for fault injection;
* how to read its configuration from its state (``configuration``).

See ``docs/method.md`` ("Design of the package").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..core.linear import ClosedLoop
from ..core.prediction import PredictionTables

#: Noise is scaled by ``noise_scale`` in standard deviation; a zero scale is floored at this
#: value in every robot's *model* only, so that its Kalman filter stays well posed (the
#: simulation then runs noise-free and the LQG-Obstacle is the LQR-Obstacle within 1e-6 of the
#: noise).
MODEL_NOISE_FLOOR = 1e-6


@dataclass(frozen=True)
class RobotSpec:
    """A robot as a scenario file describes it: ``type`` (a registry name), ``radius`` (m)
    and the type's own ``options`` (validated by the type's ``from_spec``); ``factory``: the
    robot type ``type`` resolved to (``robots.RobotRegistry``; None: a built-in)."""

    type: str
    radius: float = 0.0
    options: dict = field(default_factory=dict, compare=False)
    factory: Any = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class LoopCell:
    """The closed loop at one linearisation point, as the LQG-Obstacle needs it.

    ``key``: the cell's key (``()`` for a robot with a single linear model); ``closed_loop``:
    gains and augmented matrices; ``tables``: prediction tables of the loop as it really runs
    (continuous or sampled-data); ``radius`` (m) and ``num_configurations`` d. Attributes
    ``closed_loop``, ``radius`` and ``num_configurations`` make it a valid ``robot`` argument
    of ``core.obstacle.LQGObstacle``.
    """

    key: tuple
    closed_loop: ClosedLoop
    tables: PredictionTables
    radius: float
    num_configurations: int
    extra: Any = field(default=None, compare=False, repr=False)


@dataclass
class RobotSystems:
    """The Drake systems a robot model added to a builder (all named with its prefix).

    ``plant``: input ``"u"``, output ``"state"``; ``sensors``: output ``"z"``; ``estimator``:
    inputs ``"z"`` and ``"u"`` (and ``"linearization"`` for a relinearised model), outputs
    ``"x_hat"`` and ``"rejected_measurements"`` (and ``"covariance"``, ``"degraded"`` when it
    tracks its covariance); ``measurement``: the output port that carries the measurement to
    the estimator (the sensors' ``"z"``, or a fault injector's); ``fault_injector`` or None.
    """

    plant: Any
    sensors: Any
    estimator: Any
    measurement: Any
    fault_injector: Any = None


@runtime_checkable
class RobotModel(Protocol):
    """What every robot model provides (see the module doc).

    Attributes: ``type_name`` (registry name), ``dim`` (configuration dimension d),
    ``radius`` (m), ``num_states`` n, ``num_inputs`` m, ``num_measurements`` k,
    ``sensor_groups`` (group name → row indices of z), ``default_outliers`` (group name →
    offsets used by an outlier fault without its own), ``lookahead`` (m: only path
    candidates this close are offered; None for the whole path), ``linearization_size``
    (length of the cell key the estimator needs from the selector; 0 for a single linear
    model), ``frame_period`` (s: the estimator's update period, or None for a continuous
    filter), ``noise_scale``, ``controller_offsets`` (x̄ (n,), ū (m,)) and ``L``, ``E``.
    """

    type_name: str
    dim: int
    radius: float
    num_states: int
    num_inputs: int
    num_measurements: int
    sensor_groups: dict
    default_outliers: dict
    lookahead: float | None
    linearization_size: int
    frame_period: float | None
    noise_scale: float

    def initial_state(self, start, start_velocity) -> np.ndarray:
        """The state (n,) at rest (or moving at ``start_velocity`` (d,)) at ``start`` (d,)."""

    def configuration(self, states) -> np.ndarray:
        """Configurations (..., d) of states (..., n)."""

    def linear_coordinates(self, x_hat) -> np.ndarray:
        """The coordinates (..., n) of estimates in which the tables' means are linear."""

    def cell_at(self, x_hat) -> LoopCell:
        """The loop cell to use at estimate ``x_hat`` (n,)."""

    def cell_key(self, x_hat) -> tuple:
        """The key of ``cell_at(x_hat)`` without building it."""

    def warm_along(self, points) -> int:
        """Build the cells along a polyline (w, d) before a run; returns how many."""

    def cell(self, key) -> LoopCell:
        """The loop cell of ``key``."""

    def cached_keys(self) -> list:
        """Keys of the cells built so far."""

    def controller_gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(L, E, x_bar, u_bar)``: the law ``u = ū − L (x̂ − x̄) + E c``."""

    def add_systems(
        self,
        builder,
        *,
        prefix: str,
        initial_state,
        simulated_noise_scale: float,
        faults=None,
    ) -> RobotSystems:
        """Add plant, noise sources, sensors, optional fault injector and estimator."""
