"""The control methods a diagram can run, and the MPC peers' settings from a scenario.

``METHODS``: ``"lqg-obstacles"`` (the selector and the LQG law, van den Berg et al., ICRA 2012)
and the two peers of ``peers.mpc``, ``"cc-mpc"`` and ``"mpc"``. ``MpcOptions`` are what a user
chooses of a peer (horizon, solver, reference speed, constraint radius); ``mpc_settings`` fills
in the rest from the scenario and the robot, so that the peers are given what the
LQG-Obstacles method is given (``docs/method.md``, "The peers"): the same guiding path, the
same LQR weights Q, R (the robot model's), the same p (δ = p), the same control period, and the
input limits of ``INPUT_LIMITS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

from ..errors import LQGObsError
from .mpc import SOLVER_NAMES, MpcSettings

#: The control methods of ``diagram.build_diagram(method=...)``.
METHODS = ("lqg-obstacles", "cc-mpc", "mpc")
#: The methods that are MPC peers (``peers.mpc``).
MPC_METHODS = ("cc-mpc", "mpc")
#: The peers' input limit ‖u − ū‖_∞ per robot type, in the robot's input units (m/s² for the
#: planar and point3d double integrators). 3 m/s² is above the LQG law's largest input in the
#: built-in planar scenarios (1.9 m/s² on disc, seed 0), so the limit rarely binds where the
#: LQG-Obstacles method (which has none) would not need it. The quadrotor's input mixes body
#: rates (rad/s) and thrust (N), which one ∞-norm bound cannot weigh: None (unlimited).
INPUT_LIMITS = MappingProxyType({"planar": 3.0, "point3d": 3.0, "quadrotor": None})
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
    method: str, *, robot_type: str, p: float, period: float, options: MpcOptions | None = None
) -> MpcSettings:
    """The ``MpcSettings`` of peer ``method`` (``MPC_METHODS``) for a robot of type
    ``robot_type`` at collision probability ``p`` (δ = p) and control period ``period`` (s,
    the MPC's step dt); ``options`` default to ``MpcOptions()``."""
    if check_method(method) not in MPC_METHODS:
        raise LQGObsError(f"{method!r} is not an MPC peer (one of {', '.join(MPC_METHODS)})")
    opts = MpcOptions() if options is None else options
    return MpcSettings(
        horizon=opts.horizon,
        dt=period,
        input_limit=INPUT_LIMITS.get(robot_type),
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
    "mpc_settings",
]
