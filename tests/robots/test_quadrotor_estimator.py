"""Consistency of the quadrotor's discrete Kalman filter, run through the Drake diagram.

NEES: at each camera frame, just after the update, e = x − x̂⁺ and ε = eᵀ (P⁺)⁻¹ e with P⁺ the
posterior covariance of the cell the filter used; for a consistent filter ε ~ χ²_13. Over S
independent seeds the seed-average at one frame satisfies S ε̄ ~ χ²_{13 S}; averaging further
over (correlated) frames cannot increase the variance, so the two-sided 99 % band of
χ²_{13 S} / S is a (conservative) band for the seed-and-time average. The same for the
position's 3-D NEES with P⁺'s position block (χ²_3).

The estimate starts with an error drawn from P⁻ (the prior before the first update at t = 0),
so the error covariance is stationary from the first frame on; the initial draw uses numpy's
generator in the test, the run's noise comes from the diagram's RandomSources.
"""

from __future__ import annotations

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from scipy.stats import chi2

from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.scenario import scenario_from_dict

DT = 1.0 / 30.0


def _scenario(path):
    return scenario_from_dict(
        {
            "name": "open-lab",
            "robot": {"type": "quadrotor", "radius": 0.3},
            "start": list(path[0]),
            "path": [list(p) for p in path],
            "obstacles": [],
            "p": 0.03,
            "duration": 10.0,
            "candidate_spacing": 0.2,
        }
    )


def _nees(path, seeds, duration, skip=0.0):
    scenario = _scenario(path)
    diagram, setup = build_diagram(scenario)
    cache = setup.robot.cells
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant = diagram.GetSubsystemByName("plant")
    est = diagram.GetSubsystemByName("estimator")
    sel = diagram.GetSubsystemByName("selector")
    rng = np.random.default_rng(123)
    frames = int(round(duration / DT))
    full, pos = np.zeros((len(seeds), frames)), np.zeros((len(seeds), frames))
    for s, seed in enumerate(seeds):
        ctx.SetTime(0.0)
        diagram.SetDefaultContext(ctx)
        diagram.SetRandomContext(ctx, RandomGenerator(seed))
        x0 = plant.GetMyContextFromRoot(ctx).get_continuous_state_vector().CopyToVector()
        P_minus = cache.cell_at(x0[:3]).kalman.P_minus
        est.GetMyMutableContextFromRoot(ctx).SetContinuousState(
            x0 + np.linalg.cholesky(P_minus) @ rng.standard_normal(13)
        )
        sim.Initialize()
        for k in range(frames):
            sim.AdvanceTo(k * DT + 1e-7)  # just after frame k's update
            x = plant.GetMyContextFromRoot(ctx).get_continuous_state_vector().CopyToVector()
            xh = est.GetMyContextFromRoot(ctx).get_continuous_state_vector().CopyToVector()
            # The filter applied the gain of the cell the selector named at frame k − 1.
            key = np.rint(sel.GetOutputPort("linearization").Eval(sel.GetMyContextFromRoot(ctx)))
            P_plus = cache.cell(key.astype(int)).kalman.P_plus
            e = x - xh
            full[s, k] = e @ np.linalg.solve(P_plus, e)
            pos[s, k] = e[:3] @ np.linalg.solve(P_plus[:3, :3], e[:3])
    first = int(round(skip / DT))
    return full[:, first:], pos[:, first:]


def _band(dof, seeds):
    return chi2.ppf(0.005, dof * seeds) / seeds, chi2.ppf(0.995, dof * seeds) / seeds


def test_nees_of_a_noisy_hover_is_inside_its_chi2_band():
    # 8 seeds × 4 s (120 frames each): the band is (8.83, 18.11) for the 13-D NEES, (1.24,
    # 5.69) for the position's; a filter whose covariance is off by a factor 2 (NEES 6.5 or
    # 26) falls outside either way.
    seeds = list(range(8))
    full, pos = _nees([[5.0, 2.5, 1.5]], seeds, duration=4.0)
    lo, hi = _band(13, len(seeds))
    assert lo < full.mean() < hi, (full.mean(), lo, hi)
    lo3, hi3 = _band(3, len(seeds))
    assert lo3 < pos.mean() < hi3, (pos.mean(), lo3, hi3)
    # And frame by frame the seed average is inside its band most of the time (99 % band).
    frame_means = full.mean(axis=0)
    assert np.mean((frame_means > lo) & (frame_means < hi)) > 0.9


def test_nees_of_a_noisy_flight_is_inside_its_chi2_band():
    # A 4 m flight across the camera's view, with a turn and a climb: the filter is
    # relinearised (cells change) and the robot banks up to ~30°, outside hover.
    # 8 seeds: the bands of the hover test above.
    seeds = list(range(8))
    full, pos = _nees([[7.0, 1.5, 1.2], [5.0, 2.5, 1.5], [3.0, 3.0, 2.0]], seeds, duration=5.0)
    lo, hi = _band(13, len(seeds))
    assert lo < full.mean() < hi, (full.mean(), lo, hi)
    lo3, hi3 = _band(3, len(seeds))
    assert lo3 < pos.mean() < hi3, (pos.mean(), lo3, hi3)
