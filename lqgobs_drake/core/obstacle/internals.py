"""The internal interface of an ``LQGObstacle`` for code that tests many pairs against it at once.

A group of moving balls (``core.moving.ball_group``) and a world of moving obstacles
(``core.moving.moving_world``) run the obstacle's own passes on their own relative means and
chords, with the thresholds the obstacle derived from its tables (docs/method.md §4 and §9,
"Many peers"). ``ObstacleInternals`` names what they use, so that the obstacle's private
attributes stay private: what is listed here is the contract, and the obstacle's other
attributes may change freely.
"""

from __future__ import annotations

__all__ = ["ObstacleInternals"]


class ObstacleInternals:
    """What of one ``LQGObstacle`` (``obstacle.internals()``) the pair tests use; the arrays are
    the obstacle's own (read them, never write them), the callables its bound methods.

    Always set:

    * ``all_times`` (J,) int: every table index;
    * ``metric_eig``: the eigen-decomposition ``(w (J, d), U (J, d, d))`` of the metrics
      ``Σ_q⁻¹`` at the table times;
    * ``halfspace_reach`` (m): the distance beyond which a primitive's half-space risk is 0.0;
    * ``bounds_lo``, ``bounds_hi`` (P, d) m: the grown primitives' bounding boxes;
    * ``primitive_radius`` (P,) m: each grown primitive's radius (``PrimitiveArrays.radius``);
    * ``check_inputs(x_hat, targets)``: the checked ``(x_hat (n,), targets (k, d))`` (else
      ``LQGObsError``); ``contains_checked(x_hat, targets)``: ``contains`` of checked inputs;
    * ``inside(means_cm, times)``: the grid test of coordinate-major means (d, J, k) at table
      indices ``times``;
    * ``risk_primitives(means)``: the primitives within the half-space reach of means (J, k, d).

    With between-sample bounds (``between_samples=True``; None otherwise):

    * ``tube_cond``: the largest condition number of the between-samples metrics;
    * ``first_midx`` (N + 1,) int: each first-pass ball's metric (one per step, the ∞ entry
      last); ``first_s_max``, ``first_cond``, ``first_r_lo``, ``first_c_hi`` (N + 1, 1): its
      thresholds ``√λ_max``, ``√λ_max/√λ_min``, ``r_p/√λ_min`` and ``r_p/√λ_max``;
    * ``between_first_values(points, half, err)``: the first pass from chords (a
      ``BetweenPass``), ``between_refine(first, inside, targets=None)`` its refinement, and
      ``pair_tube_bounds(prim, coords, midx, threshold)`` the bounds on pairs' distances under
      the between-samples metrics.
    """

    __slots__ = (
        "all_times",
        "metric_eig",
        "halfspace_reach",
        "bounds_lo",
        "bounds_hi",
        "primitive_radius",
        "check_inputs",
        "contains_checked",
        "inside",
        "risk_primitives",
        "tube_cond",
        "first_midx",
        "first_s_max",
        "first_cond",
        "first_r_lo",
        "first_c_hi",
        "between_first_values",
        "between_refine",
        "pair_tube_bounds",
    )

    def __init__(self, **fields):
        unknown = set(fields) - set(self.__slots__)
        if unknown:
            raise TypeError(f"ObstacleInternals has no fields {sorted(unknown)}")
        for name in self.__slots__:
            setattr(self, name, fields.get(name))
