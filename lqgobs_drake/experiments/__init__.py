"""The paper's experiments (the paper §V): each writes ``DIR/NAME.json`` and ``DIR/NAME.png``.

* ``collision_probability_experiment`` (Fig. 6): exact linear-Gaussian sampling of the
  closed loop towards a target on the LQG-Obstacle's boundary; ``compare_with_drake`` checks the
  sampler against the full Drake diagram.
* ``traces_experiment`` (Fig. 5): maximum-likelihood and noisy runs through the L-corridor.
"""

from .collision_probability import (
    collision_probability_experiment,
    compare_with_drake,
    plot_collision_probability,
    run_collision_probability,
)
from .traces import plot_traces, run_traces, traces_experiment

__all__ = [
    "collision_probability_experiment",
    "compare_with_drake",
    "plot_collision_probability",
    "plot_traces",
    "run_collision_probability",
    "run_traces",
    "traces_experiment",
]
