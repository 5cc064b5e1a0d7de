"""The paper's experiments (the paper §V): each writes ``DIR/NAME.json`` and ``DIR/NAME.png``.

* ``collision_probability_experiment`` (Fig. 6): exact linear-Gaussian sampling of the
  closed loop towards a target on the LQG-Obstacle's boundary; ``compare_with_drake`` checks the
  sampler against the full Drake diagram.
* ``traces_experiment`` (Fig. 5): maximum-likelihood and noisy runs through the L-corridor.
* ``nonlinear_risk_experiment``: the per-instant collision probability of the full nonlinear
  quadrotor diagram, started in flight, towards targets on the selector's obstacle boundary.
"""

from .collision_probability import (
    collision_probability_experiment,
    compare_with_drake,
    plot_collision_probability,
    run_collision_probability,
)
from .nonlinear_risk import nonlinear_risk_experiment, plot_nonlinear_risk, run_nonlinear_risk
from .traces import plot_traces, run_traces, traces_experiment

__all__ = [
    "collision_probability_experiment",
    "compare_with_drake",
    "nonlinear_risk_experiment",
    "plot_collision_probability",
    "plot_nonlinear_risk",
    "plot_traces",
    "run_collision_probability",
    "run_nonlinear_risk",
    "run_traces",
    "traces_experiment",
]
