"""Peers of the LQG-Obstacle selector a user would pick instead: model-predictive control
along the guiding path, with (cc-mpc, Zhu & Alonso-Mora, RA-L 2019) or without (mpc) chance
constraints (``mpc``). The Drake system around them is ``systems.mpc_controller``."""

from .factory import METHODS, MPC_METHODS, MpcOptions, check_method, mpc_settings
from .mpc import (
    HalfSpaces,
    ModelPredictiveController,
    MpcPlan,
    MpcSettings,
    MpcStep,
    chance_quantile,
    chance_tightening,
)

__all__ = [
    "METHODS",
    "MPC_METHODS",
    "HalfSpaces",
    "ModelPredictiveController",
    "MpcOptions",
    "MpcPlan",
    "MpcSettings",
    "MpcStep",
    "chance_quantile",
    "chance_tightening",
    "check_method",
    "mpc_settings",
]
