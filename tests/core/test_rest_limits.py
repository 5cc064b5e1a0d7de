"""A robot that cannot rest within its limits is refused: the stationary Boole bound at rest
(``SelectionPolicy.rest_risk``) against an independent Lyapunov solution, and the refusal at
the boundary (the diagram's factory, the command line, ``lqgobs check``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov
from scipy.special import ndtr

from lqgobs_drake import load_scenario
from lqgobs_drake.cli import main
from lqgobs_drake.core.selection.policy import SelectionPolicy, rest_limits_problem
from lqgobs_drake.core.selection.selection import GuidingPath
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.errors import LimitsUnmetError
from lqgobs_drake.feasibility import check_scenario


def _policy(scenario):
    model = scenario.robot_model()
    path = GuidingPath(scenario.path, scenario.candidate_spacing)
    policy = SelectionPolicy(model, path, p=scenario.p, bound=scenario.bound, limits=model.limits)
    return model, policy


@pytest.mark.parametrize("scale", [1.0, 3.0, 5.0])
def test_rest_risk_is_the_stationary_boole_sum(scale):
    """Oracle: the planar loop's stationary covariance of y = (x, x̂) from scipy's Lyapunov
    solver; at rest the speed rows v_i and the input rows u_i = −L_i x̂ have mean 0, so the
    Boole sum is Σ 2 Φ(−V/σ_v) + Σ 2 Φ(−A/σ_u) for the default bounds V = 2 m/s, A = 3 m/s².
    Tolerance: relative 1e-6 (two exact solvers of the same Lyapunov equation; the tails are
    smooth in σ)."""
    model, policy = _policy(load_scenario("l-corridor").with_overrides(noise_scale=scale))
    loop = model.closed_loop
    Y = solve_continuous_lyapunov(loop.A_aug, -loop.M_aug)
    n = loop.A_aug.shape[0] // 2
    sd_v = np.sqrt(np.diag(Y)[2:4])
    sd_u = np.sqrt(np.diag(loop.L @ Y[n:, n:] @ loop.L.T))
    expected = 2 * ndtr(-2.0 / sd_v).sum() + 2 * ndtr(-3.0 / sd_u).sum()
    risk, name = policy.rest_risk(model.initial_state(np.array([1.0, 0.0])))
    assert risk == pytest.approx(min(expected, 1.0), rel=1e-6, abs=1e-300)
    assert name in ("velocity_x", "velocity_y")  # the speed rows have the larger tails
    refused = rest_limits_problem(policy, model.initial_state(np.zeros(2))) is not None
    assert refused == (expected > policy.region_p)


def test_the_default_noise_rests_well_within_the_limits():
    # At the paper's noise the bound at rest is far below the share (about 1e-29 planar).
    for name in ("l-corridor", "s-maze"):
        model, policy = _policy(load_scenario(name))
        risk, _ = policy.rest_risk(model.initial_state(load_scenario(name).start))
        assert risk < 1e-6 * policy.region_p


def test_a_robot_that_cannot_rest_is_refused_before_the_run(capsys):
    noisy = load_scenario("l-corridor").with_overrides(noise_scale=5.0)
    with pytest.raises(LimitsUnmetError, match=r"noise_scale 5 the robot cannot rest within"):
        build_diagram(noisy, warm=False)
    assert main(["run", "l-corridor", "--noise-scale", "5", "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("lqgobs: error: l-corridor: at noise_scale 5 the robot cannot")
    assert "velocity_" in err[-1] and "limits: off" in err[-1]
    # lqgobs check says so among its warnings
    report = check_scenario(noisy)
    assert any("cannot rest within its limits" in w for w in report.warnings)
    assert not any("cannot rest" in w for w in check_scenario(load_scenario("l-corridor")).warnings)


def test_with_the_limits_off_the_same_noise_is_not_refused():
    from conftest import with_limits

    off = with_limits("l-corridor", "off").with_overrides(noise_scale=5.0)
    _, setup = build_diagram(off, warm=False)
    assert setup.policy.limits is None
