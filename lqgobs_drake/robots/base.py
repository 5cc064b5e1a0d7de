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
* how to read its configuration from its state (``configuration``);
* its physical ``limits`` (``core.model.limits.Limits``: input bounds, at which the plant saturates,
  and the trusted state region the selector certifies; docs/method.md, "Limits and the
  trusted region"), or None (the default: off until a scenario asks for them).

A scenario's ``limits:`` mapping on a robot is read by the type's ``from_spec``, with the
helpers ``limit_values``, ``limits_requested`` and ``limit_share`` of this module (every error
names the file and the field).

See ``docs/method.md`` ("Design of the package").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..core.model.limits import DEFAULT_LIMIT_SHARE, Limits
from ..core.model.linear import ClosedLoop
from ..core.model.prediction import PredictionTables
from ..errors import ScenarioError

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
    of ``core.obstacle.obstacle.LQGObstacle``.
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

    ``limits``: the robot's physical limits, a ``core.model.limits.Limits`` (input bounds on the
    total input u (m,), in the input's units, at which the plant saturates; bounds on rows of
    the true state x (n,) in the model's own coordinates; the share of p they get), or None
    when they are turned off (then nothing is certified beyond the collision bound). Every
    model has its defaults, documented with its constants.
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
    limits: Limits | None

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

    def limit_report(self, states, commanded) -> dict:
        """What the robot did against its limits, from true states (N, n) and commanded
        inputs (N, m) logged at the same instants: JSON-ready numbers (finite or None)."""


#: What a scenario's ``limits:`` may be besides a mapping: off (YAML ``off``/``false`` or the
#: string ``"off"``) or on with the defaults (``on``/``true``).
LIMITS_OFF = (False, "off")
LIMITS_ON = (True, "on")


def limits_requested(raw, key: str, source: str, allowed) -> dict | None:
    """A scenario's ``limits`` field ``raw`` (named ``key``) as a mapping of overrides
    ({} for the defaults), or None when it turns the limits off; refuses keys not in
    ``allowed`` and anything else than a mapping, on or off."""
    if raw is True or (isinstance(raw, str) and raw in LIMITS_ON):
        return {}
    if raw is False or (isinstance(raw, str) and raw in LIMITS_OFF):
        return None
    if not isinstance(raw, dict):
        raise ScenarioError(
            f"{source}: field '{key}' must be a mapping of {sorted(allowed)}, or off, got {raw!r}"
        )
    unknown = set(raw) - set(allowed)
    if unknown:
        raise ScenarioError(
            f"{source}: field '{key}' has unknown keys {sorted(map(str, unknown))} "
            f"(known: {sorted(allowed)})"
        )
    return dict(raw)


def limit_values(value, size: int, key: str, source: str, *, upper: float | None = None):
    """A limit of a scenario file, ``value`` (named ``key``): None (no bound: returns None),
    a number or ``size`` numbers, each finite and > 0 (and ≤ ``upper`` if given); returns an
    array (size,)."""
    if value is None:
        return None
    items = value if isinstance(value, (list, tuple)) else [value] * size
    if len(items) != size:
        raise ScenarioError(
            f"{source}: field '{key}' must be a number or {size} numbers, got {value!r}"
        )
    out = np.empty(size)
    for i, item in enumerate(items):
        out[i] = limit_number(item, key, source, upper=upper)
    return out


def check_numbers(value, key: str, source: str):
    """``value`` (field ``key``), a number or nested lists of numbers (a noise matrix of a
    scenario file); a string that reads as a number, or a bool, is a ``ScenarioError``
    naming the field. Returns ``value``."""
    items = value if isinstance(value, (list, tuple)) else [value]
    for item in items:
        if isinstance(item, (list, tuple)):
            check_numbers(item, key, source)
        elif isinstance(item, bool) or not isinstance(item, (int, float, np.floating, np.integer)):
            raise ScenarioError(f"{source}: field '{key}' must hold numbers, got {item!r}")
    return value


def limit_number(value, key: str, source: str, *, upper: float | None = None, lower=0.0):
    """``value`` (field ``key``) as a finite float > ``lower`` (≥ 0 when ``lower`` is None,
    for a thrust floor) and ≤ ``upper``; else ``ScenarioError`` naming the field."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ScenarioError(f"{source}: field '{key}' must be a number, got {value!r}")
    val = float(value)
    if not np.isfinite(val):
        raise ScenarioError(
            f"{source}: field '{key}' must be finite (null for no bound), got {value!r}"
        )
    if lower is None:
        if val < 0:
            raise ScenarioError(f"{source}: field '{key}' must be >= 0, got {value!r}")
    elif val <= lower:
        raise ScenarioError(f"{source}: field '{key}' must be > {lower:g}, got {value!r}")
    if upper is not None and val > upper:
        raise ScenarioError(f"{source}: field '{key}' must be <= {upper:.4g}, got {value!r}")
    return val


def limit_share(raw: dict, key: str, source: str) -> float:
    """The ``share`` of p a scenario's limits get (field ``key``), in (0, 1); default
    ``core.model.limits.DEFAULT_LIMIT_SHARE``."""
    if raw.get("share") is None:
        return DEFAULT_LIMIT_SHARE
    share = limit_number(raw["share"], key, source)
    if share >= 1.0:
        raise ScenarioError(f"{source}: field '{key}' must be < 1, got {raw['share']!r}")
    return share


def applied_input(limits: Limits | None, commanded) -> np.ndarray:
    """The input (..., m) that reaches the plant for ``commanded`` (..., m): clipped to the
    input bounds of ``limits`` (unchanged when None), as the plant's saturation does."""
    u = np.asarray(commanded, dtype=float)
    if limits is None:
        return u
    return np.clip(u, limits.input_lower, limits.input_upper)


def finite_or_none(value) -> float | None:
    """``value`` as a float, or None if it is not finite (for strict JSON)."""
    val = float(value)
    return val if np.isfinite(val) else None
