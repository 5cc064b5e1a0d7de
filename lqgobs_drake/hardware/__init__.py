"""The LQG-Obstacle controller on hardware over LCM (docs/hardware.md).

``build_lcm_controller`` (``hardware.serve``): the controller's diagram on LCM channels;
``build_lcm_hardware`` (``hardware.plant``): a diagram that plays the robot on the same
channels; ``run_in_process`` steps the two on one ``memq://`` LCM; ``run_served`` runs the
controller alone in real time (``lqgobs serve``).
"""

from .messages import SIGNAL_TYPE, LcmChannels
from .plant import LcmHardwareHandles, build_lcm_hardware, run_hardware
from .serve import (
    DEFAULT_WATCHDOG,
    LcmControllerHandles,
    build_lcm_controller,
    run_in_process,
    run_served,
    served_summary,
    status_fields,
)
from .timing import LoopTiming

__all__ = [
    "DEFAULT_WATCHDOG",
    "SIGNAL_TYPE",
    "LcmChannels",
    "LcmControllerHandles",
    "LcmHardwareHandles",
    "LoopTiming",
    "build_lcm_controller",
    "build_lcm_hardware",
    "run_hardware",
    "run_in_process",
    "run_served",
    "status_fields",
    "served_summary",
]
