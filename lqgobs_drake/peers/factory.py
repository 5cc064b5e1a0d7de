"""The control methods a diagram can run, and the MPC peers' settings from a scenario.

``METHODS``: ``"lqg-obstacles"`` (the selector and the LQG law, van den Berg et al., ICRA 2012)
and the two peers of ``peers.mpc``, ``"cc-mpc"`` and ``"mpc"``. ``MpcOptions`` are what a user
chooses of a peer (horizon, solver, reference speed, constraint radius); ``mpc_settings`` fills
in the rest from the scenario and the robot, so that the peers are given what the
LQG-Obstacles method is given (``docs/method.md``, "The peers"): the same guiding path, the
same LQR weights Q, R (the robot model's), the same p (δ = p), the same control period, and the
robot's input bounds (``robots.RobotModel.limits``; ``mpc_input_limit`` maps them onto the
peer's box on ``u − ū``).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..errors import LQGObsError
from ..robots import ROBOTS
from .mpc import SOLVER_NAMES, MpcSettings

#: The control methods of ``diagram.build_diagram(method=...)``.
METHODS = ("lqg-obstacles", "cc-mpc", "mpc")
#: The methods that are MPC peers (``peers.mpc``).
MPC_METHODS = ("cc-mpc", "mpc")


def mpc_input_limit(limits, u_bar) -> float | tuple | None:
    """The MPC peer's box ``|u_i − ū_i| ≤ b_i`` (``MpcSettings.input_limit``) within the input
    bounds ``lower ≤ u ≤ upper`` of ``limits`` (a ``core.model.limits.Limits`` or None) around the
    steady input ``u_bar`` (m,): ``b_i = min(upper_i − ū_i, ū_i − lower_i)``, the largest box
    centred on ū inside them (exact for bounds symmetric about ū, such as the double
    integrator's ±a and the quadrotor's [0, 2 m g] about m g). One number when every b_i is the
    same, a tuple otherwise; an unbounded component gets ``b_i = 1e9`` (no bound in effect);
    None when no component is bounded (or no limits)."""
    if limits is None:
        return None
    u_bar = np.asarray(u_bar, dtype=float).reshape(limits.num_inputs)
    box = np.minimum(limits.input_upper - u_bar, u_bar - limits.input_lower)
    if not np.any(np.isfinite(box)):
        return None
    box = np.where(np.isfinite(box), box, UNBOUNDED_INPUT)
    if np.all(box == box[0]):
        return float(box[0])
    return tuple(float(b) for b in box)


#: The box half-width the MPC peer gets on an input component its robot does not bound.
UNBOUNDED_INPUT = 1e9


def _default_input_limit(robot_type: str):
    """The peer's box for the default limits of ``robot_type`` (``robots.ROBOTS``)."""
    return mpc_input_limit(*ROBOTS[robot_type].default_limits())


#: The peers' box on ``u − ū`` per robot type for its default limits (m/s² for the planar
#: and point3d double integrators; rad/s for the quadrotor's three body rates, then N for its
#: rotor force). A diagram gives the peer its robot's own limits instead.
INPUT_LIMITS = MappingProxyType({name: _default_input_limit(name) for name in ROBOTS})
#: Default MPC horizon, steps (25 steps of 1/30 s: 0.83 s ahead).
DEFAULT_HORIZON = 25


def check_method(method: str) -> str:
    """``method`` if it is one of ``METHODS``, else an ``LQGObsError`` naming it."""
    if method not in METHODS:
        raise LQGObsError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    return method


@dataclass(frozen=True)
class MpcOptions:
    """What a user chooses of an MPC peer (checked on construction, as ``MpcSettings``).

    ``horizon`` H (steps, ≥ 1; each step one control period); ``solver`` (``"osqp"`` or
    ``"clarabel"``, must be available in this Drake build); ``v_ref`` (m/s, > 0: the speed
    of the reference along the guiding path); ``obstacle_radius`` (m, ≥ 0: obstacles this
    close to a step's linearisation point are constrained at that step).
    """

    horizon: int = DEFAULT_HORIZON
    solver: str = "osqp"
    v_ref: float = 1.0
    obstacle_radius: float = 1.5

    def __post_init__(self):
        checked = MpcSettings(
            horizon=self.horizon,
            solver=self.solver,
            v_ref=self.v_ref,
            obstacle_radius=self.obstacle_radius,
        )
        object.__setattr__(self, "horizon", checked.horizon)
        object.__setattr__(self, "v_ref", checked.v_ref)
        object.__setattr__(self, "obstacle_radius", checked.obstacle_radius)


def mpc_settings(
    method: str,
    *,
    robot_type: str,
    p: float,
    period: float,
    options: MpcOptions | None = None,
    limits="default",
    u_bar=None,
) -> MpcSettings:
    """The ``MpcSettings`` of peer ``method`` (``MPC_METHODS``) for a robot of type
    ``robot_type`` at collision probability ``p`` (δ = p) and control period ``period`` (s,
    the MPC's step dt); ``options`` default to ``MpcOptions()``. ``limits``: the robot's
    (``robots.RobotModel.limits``, None when off) with its steady input ``u_bar`` (m,),
    mapped by ``mpc_input_limit``; ``"default"``: the type's default limits
    (``INPUT_LIMITS``)."""
    if check_method(method) not in MPC_METHODS:
        raise LQGObsError(f"{method!r} is not an MPC peer (one of {', '.join(MPC_METHODS)})")
    opts = MpcOptions() if options is None else options
    return MpcSettings(
        horizon=opts.horizon,
        dt=period,
        input_limit=(
            INPUT_LIMITS.get(robot_type)
            if isinstance(limits, str) and limits == "default"
            else mpc_input_limit(limits, u_bar)
        ),
        chance=method == "cc-mpc",
        p=p,
        solver=opts.solver,
        v_ref=opts.v_ref,
        obstacle_radius=opts.obstacle_radius,
    )


__all__ = [
    "DEFAULT_HORIZON",
    "INPUT_LIMITS",
    "METHODS",
    "MPC_METHODS",
    "SOLVER_NAMES",
    "MpcOptions",
    "check_method",
    "mpc_input_limit",
    "mpc_settings",
]
