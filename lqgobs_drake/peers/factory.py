"""The control methods a diagram can run, and the MPC peers' settings from a scenario.

``METHODS``: ``"lqg-obstacles"`` (the selector and the LQG law, van den Berg et al., ICRA 2012)
and the two peers of ``peers.mpc``, ``"cc-mpc"`` and ``"mpc"``. ``MpcOptions`` are what a user
chooses of a peer (horizon, solver, reference speed and stop, input limit, constraint radius,
soft-constraint weight); ``mpc_settings`` fills
in the rest from the scenario and the robot, so that the peers are given what the
LQG-Obstacles method is given (``docs/method.md``, "The peers"): the same guiding path, the
same LQR weights Q, R (the robot model's), the same p (δ = p), the same control period, and the
robot's own input bounds (``robots.RobotModel.limits``; ``mpc_input_limit`` maps them onto the
peer's box on ``u − ū``) unless the user gives the peer another box.
"""

from __future__ import annotations

from dataclasses import dataclass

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


def default_input_limit(robot_type: str):
    """The peer's box on ``u − ū`` for the default limits of ``robot_type``
    (``robots.ROBOTS``; m/s² for the planar and point3d double integrators; rad/s for the
    quadrotor's three body rates, then N for its rotor force). Only for a peer built without
    a robot model (``mpc_settings(limits="default")``): a diagram gives the peer its robot's
    own limits."""
    if robot_type not in ROBOTS:
        raise LQGObsError(f"robot type must be one of {', '.join(ROBOTS)}, got {robot_type!r}")
    return mpc_input_limit(*ROBOTS[robot_type].default_limits())


#: Default MPC horizon, steps (25 steps of 1/30 s: 0.83 s ahead).
DEFAULT_HORIZON = 25
#: Default weight ρ of a soft obstacle half-space's slack σ (cost ρ (σ + σ²), σ in m).
DEFAULT_SLACK_WEIGHT = 1e4
#: Default deceleration of the peers' reference as it comes to a stop at the goal, m/s².
DEFAULT_STOP_DECELERATION = 1.0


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
    close to a step's linearisation point are constrained at that step); ``input_limit``
    (the box on ``|u_i − ū_i|``, a number or one per input, robot units; None: the robot's
    own limits, ``mpc_input_limit``); ``slack_weight`` (ρ per m, > 0: soft obstacle
    constraints; None: hard); ``stop_deceleration`` (m/s², > 0: the reference's braking to a
    stop at the goal; None: an abrupt stop). See ``peers.mpc.MpcSettings``.
    """

    horizon: int = DEFAULT_HORIZON
    solver: str = "osqp"
    v_ref: float = 1.0
    obstacle_radius: float = 1.5
    input_limit: float | tuple | None = None
    slack_weight: float | None = DEFAULT_SLACK_WEIGHT
    stop_deceleration: float | None = DEFAULT_STOP_DECELERATION

    def __post_init__(self):
        checked = MpcSettings(
            horizon=self.horizon,
            solver=self.solver,
            v_ref=self.v_ref,
            obstacle_radius=self.obstacle_radius,
            input_limit=self.input_limit,
            slack_weight=self.slack_weight,
            stop_deceleration=self.stop_deceleration,
        )
        for name in ("horizon", "v_ref", "obstacle_radius", "input_limit", "slack_weight",
                     "stop_deceleration"):  # fmt: skip
            object.__setattr__(self, name, getattr(checked, name))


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
    (``robots.RobotModel.limits``, None when off: no box) with its steady input ``u_bar``
    (m,), mapped by ``mpc_input_limit``; ``"default"``: the type's default limits
    (``default_input_limit``). An ``input_limit`` of the options replaces either."""
    if check_method(method) not in MPC_METHODS:
        raise LQGObsError(f"{method!r} is not an MPC peer (one of {', '.join(MPC_METHODS)})")
    opts = MpcOptions() if options is None else options
    return MpcSettings(
        horizon=opts.horizon,
        dt=period,
        input_limit=_input_limit(opts, robot_type, limits, u_bar),
        chance=method == "cc-mpc",
        p=p,
        solver=opts.solver,
        v_ref=opts.v_ref,
        obstacle_radius=opts.obstacle_radius,
        slack_weight=opts.slack_weight,
        stop_deceleration=opts.stop_deceleration,
    )


def _input_limit(opts: MpcOptions, robot_type: str, limits, u_bar):
    """The peer's box: the options', else the robot's limits' (or its type's defaults)."""
    if opts.input_limit is not None:
        return opts.input_limit
    if isinstance(limits, str) and limits == "default":
        return default_input_limit(robot_type)
    return mpc_input_limit(limits, u_bar)


__all__ = [
    "DEFAULT_HORIZON",
    "DEFAULT_SLACK_WEIGHT",
    "DEFAULT_STOP_DECELERATION",
    "METHODS",
    "MPC_METHODS",
    "SOLVER_NAMES",
    "MpcOptions",
    "check_method",
    "default_input_limit",
    "mpc_input_limit",
    "mpc_settings",
]
