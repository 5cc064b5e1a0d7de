"""Monte Carlo of the noisy closed loop against the stated bound (docs/method.md §4).

The closed loop is linear Gaussian, so it is sampled exactly at t_j = jΔ with the exact
one-step transition of the augmented state (``prediction.discrete_step``), independently of
the obstacle code; only the target is chosen with ``LQGObstacle``.
"""

import numpy as np
import pytest

from lqgobs_drake import Disc, LQGObstacle, PlanarRobot
from lqgobs_drake.core.model.prediction import discrete_step

DISC = Disc((2.0, 0.3), 0.5)
X0 = np.array([0.0, 0.0, 1.0, 0.0])


def _boundary_target(obs, x_hat):
    """Bisect along x = 3 m, downwards, to the obstacle's boundary; return a point 1 mm out."""
    lo, hi = 0.3, -6.0  # inside (behind the disc), outside
    assert obs.contains(x_hat, [[3.0, lo]])[0] and not obs.contains(x_hat, [[3.0, hi]])[0]
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if obs.contains(x_hat, [[3.0, mid]])[0] else (lo, mid)
    return np.array([3.0, hi - 1e-3])


def _collision_fractions(robot, target, trials, dt, duration, seed):
    loop = robot.closed_loop
    F, G, Q = discrete_step(loop.A_aug, loop.B_aug, loop.M_aug, dt)
    rng = np.random.default_rng(seed)
    chol_P = np.linalg.cholesky(loop.P)
    chol_Q = np.linalg.cholesky(Q + 1e-15 * np.eye(8))
    x = X0 + rng.standard_normal((trials, 4)) @ chol_P.T  # x(0) ~ N(x̂(0), P)
    y = np.hstack([x, np.repeat(X0[None], trials, axis=0)])
    drift = G @ target
    inst, ever = [], np.zeros(trials, dtype=bool)
    for _ in range(int(round(duration / dt)) + 1):
        hit = DISC.signed_distance(y[:, :2]) < 0
        ever |= hit
        inst.append(hit.mean())
        y = y @ F.T + drift + rng.standard_normal((trials, 8)) @ chol_Q.T
    return np.array(inst), ever.mean()


@pytest.mark.parametrize("bound", ["ellipsoid", "halfspace"])
def test_instant_collision_probability_stays_below_p(bound):
    robot = PlanarRobot()
    p = 0.01
    obs = LQGObstacle(robot, [DISC], p=p, bound=bound)
    target = _boundary_target(obs, X0)
    trials = 20_000
    inst, cumulative = _collision_fractions(robot, target, trials, 1 / 30, 8.0, seed=11)
    # At every instant the measured probability is below p, by at least three binomial
    # standard errors of the largest one (the halfspace bound is tight: there the largest is
    # about 0.0074 ± 0.0006 with these seeds; the paper's ellipsoid stays near 0.0008).
    worst = inst.max()
    assert worst + 3 * np.sqrt(worst * (1 - worst) / trials) < p, worst
    if bound == "ellipsoid":
        assert worst < p / 5  # the paper's bound is very conservative
    # The target is on the boundary: collisions do occur (the bound is not vacuous) ...
    assert cumulative > inst.max()
    if bound == "halfspace":
        # ... and the tighter bound brings the risk closer to p than the paper's ellipsoid.
        ell = LQGObstacle(robot, [DISC], p=p, tables=obs.tables)
        inst_ell, _ = _collision_fractions(
            robot, _boundary_target(ell, X0), trials, 1 / 30, 8.0, seed=11
        )
        assert inst.max() > inst_ell.max()
