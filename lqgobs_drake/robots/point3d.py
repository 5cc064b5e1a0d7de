"""A ball robot with acceleration input in 3-D: the planar robot's model and noise in R³.

State ``(p, v)`` ∈ R⁶ (m, m/s), input acceleration ∈ R³ (m/s²), position sensor; ``Q = R = I``,
motion noise ``M = 0.01 I₆`` and measurement noise ``N = 0.01 I₃`` by default (spectral
densities), like the planar robot of the paper (§V-B) with one more axis. Scenario:
``robot: {type: point3d, radius: r}`` (optional ``motion_noise`` 6x6, ``measurement_noise``
3x3, ``limits``). Its limits are the planar robot's per axis (``planar``: |a_i| ≤ 3 m/s², |v_i|
≤ 2 m/s by default).
"""

from __future__ import annotations

from .planar import DoubleIntegratorRobot


class Point3DRobot(DoubleIntegratorRobot):
    """The 3-D double integrator (see the module doc); everything else is inherited."""

    type_name = "point3d"
    dim = 3
