"""What the LQG-Obstacle selector needs of a robot, and that robot for one linearisation.

The selector (``systems.selector.LQGObstacleSelector``) calls its policy
(``core.selection.policy.SelectionPolicy``), and the policy asks the robot for a handful of things
only: the loop cell at an estimate (closed loop and prediction tables, docs/method.md §1–§2), the
coordinates in which the tables are linear, the configuration of an estimate, the look-ahead
and radius, and the law's gains. ``SelectorRobot`` is that protocol; the package's own robot
models (``robots.RobotModel``) satisfy it and also know how to build their plant, which a
robot the user already has does not need.

``LinearizedRobot`` is the ``SelectorRobot`` of a plant linearised about one operating point
(x̄, ū), as ``controller.add_lqg_obstacle_controller`` builds it: its tables predict the
deviation from x̄, shifted along the configuration's translation directions so that the
tables' configuration is the absolute one (module doc of ``controller``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .robots.base import LoopCell

__all__ = ["LinearizedRobot", "RelinearizedRobot", "SelectorRobot", "as_key"]


@runtime_checkable
class SelectorRobot(Protocol):
    """The robot as the selector and its policy see it.

    Attributes: ``radius`` (m, the robot's bounding sphere or disc), ``lookahead`` (m: only
    guiding-path candidates this close to the estimated configuration are offered; None for
    the whole path), ``num_states`` n, ``dim`` d (2 or 3, the configuration's dimension).
    """

    radius: float
    lookahead: float | None
    num_states: int
    dim: int

    def cell_at(self, x_hat) -> LoopCell:
        """The loop cell (closed loop and prediction tables) at the estimate ``x_hat`` (n,)."""

    def cell(self, key) -> LoopCell:
        """The loop cell of ``key``."""

    def cached_keys(self) -> list:
        """Keys of the cells built so far (the policy's ``warm`` builds their obstacles)."""

    def linear_coordinates(self, x_hat) -> np.ndarray:
        """The coordinates (..., n) of estimates (..., n) in which the tables are linear."""

    def configuration(self, states) -> np.ndarray:
        """Configurations (..., d) (m) of states (..., n)."""

    def controller_gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(L, E, x̄, ū)``: the law ``u = ū − L (x̂ − x̄) + E c``."""


class LinearizedRobot:
    """A ``SelectorRobot`` with one loop ``cell`` (key ``()``) about an operating point.

    ``x_offset`` (n,): the state whose linear coordinates are 0 (x̄ − P c̄, with P the
    translation directions and c̄ the configuration at x̄); ``u_bar`` (m,): the input there;
    ``configuration_map``: a matrix C (d, n) or a function of one state (n,) returning its
    configuration (d,), in m; ``lookahead`` (m or None).
    """

    def __init__(self, cell: LoopCell, *, x_offset, u_bar, configuration_map, lookahead=None):
        self.loop_cell = cell
        self.radius = float(cell.radius)
        self.dim = int(cell.num_configurations)
        self.num_states = int(cell.closed_loop.model.num_states)
        self.num_inputs = int(cell.closed_loop.model.num_inputs)
        self.lookahead = None if lookahead is None else float(lookahead)
        self.x_offset = np.asarray(x_offset, dtype=float)
        self.u_bar = np.asarray(u_bar, dtype=float)
        self.configuration_map = configuration_map

    def cell_at(self, x_hat) -> LoopCell:
        """The one cell, whatever the estimate."""
        return self.loop_cell

    def cell_key(self, x_hat) -> tuple:
        """``()``: one linear model."""
        return ()

    def cell(self, key) -> LoopCell:
        """The one cell."""
        return self.loop_cell

    def cached_keys(self) -> list:
        """``[()]``."""
        return [()]

    def warm_along(self, points) -> int:
        """Nothing to build ahead; returns 0."""
        return 0

    def linear_coordinates(self, x_hat) -> np.ndarray:
        """``x̂ − x_offset`` (..., n)."""
        return np.asarray(x_hat, dtype=float) - self.x_offset

    def configuration(self, states) -> np.ndarray:
        """``C x`` or the configuration function along the last axis: (..., d), m."""
        states = np.asarray(states, dtype=float)
        if callable(self.configuration_map):
            flat = states.reshape(-1, states.shape[-1])
            out = np.array([np.asarray(self.configuration_map(x), float) for x in flat])
            return out.reshape(*states.shape[:-1], self.dim)
        return states @ np.asarray(self.configuration_map, dtype=float).T

    def controller_gains(self):
        """``(L, E, x_offset, ū)`` of the law ``u = ū − L (x̂ − x_offset) + E c``."""
        loop = self.loop_cell.closed_loop
        return loop.L, loop.E, self.x_offset, self.u_bar


def as_key(key) -> tuple:
    """A cell key as the selector's ``"linearization"`` output carries it: floats."""
    return tuple(float(v) for v in np.asarray(key, dtype=float).reshape(-1))


class RelinearizedRobot:
    """A ``SelectorRobot`` whose loop is relinearised per cell: ``cell_key(x_hat)`` names the
    cell of an estimate (a tuple of numbers) and ``make_cell(key)`` builds its ``CellModel``
    (an object with ``cell``, a ``LoopCell``, and ``x_offset`` (n,), ``u_bar`` (m,): as for
    ``LinearizedRobot``), once per key. ``configuration_map``, ``lookahead``: as for
    ``LinearizedRobot``; ``radius`` (m), ``dim`` d (None: the first cell's), ``num_states`` n.
    """

    def __init__(self, make_cell, cell_key, *, configuration_map, radius, dim, num_states,
                 lookahead=None):  # fmt: skip
        self.make_cell = make_cell
        self.key_of = cell_key
        self.configuration_map = configuration_map
        self.radius = float(radius)
        self.dim = None if dim is None else int(dim)
        self.num_states = int(num_states)
        self.lookahead = None if lookahead is None else float(lookahead)
        self._cells: dict = {}

    def cell_key(self, x_hat) -> tuple:
        """The key of the cell of estimate ``x_hat`` (n,)."""
        return as_key(self.key_of(np.asarray(x_hat, dtype=float)))

    def model(self, key):
        """The ``CellModel`` of ``key`` (built on first use)."""
        key = as_key(key)
        found = self._cells.get(key)
        if found is None:
            found = self._cells[key] = self.make_cell(key)
            if self.dim is None:
                self.dim = int(found.cell.num_configurations)
        return found

    def cell(self, key) -> LoopCell:
        """The loop cell of ``key``."""
        return self.model(key).cell

    def cell_at(self, x_hat) -> LoopCell:
        """The loop cell of the estimate's key."""
        return self.cell(self.cell_key(x_hat))

    def cached_keys(self) -> list:
        """Keys of the cells built so far."""
        return list(self._cells)

    def warm_along(self, points) -> int:
        """Nothing is built ahead (the keys are of states, not of path points); returns 0."""
        return 0

    def linear_coordinates(self, x_hat) -> np.ndarray:
        """``x̂ − x_offset`` of the estimate's own cell (n,)."""
        x_hat = np.asarray(x_hat, dtype=float)
        return x_hat - self.model(self.cell_key(x_hat)).x_offset

    configuration = LinearizedRobot.configuration

    def controller_gains(self):
        """``(L, E, x_offset, ū)`` of the first cell built (each cell has its own law:
        ``gains_of``)."""
        return self.gains_of(next(iter(self._cells)))

    def gains_of(self, key):
        """``(L, E, x_offset, ū)`` of the cell ``key``."""
        model = self.model(key)
        loop = model.cell.closed_loop
        return loop.L, loop.E, model.x_offset, model.u_bar
