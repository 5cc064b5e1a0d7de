"""Exact binomial confidence bounds for Monte Carlo event rates (collisions, goal reached).

``clopper_pearson`` gives the two-sided exact (Clopper–Pearson) interval, ``upper_bound`` the
one-sided exact upper bound (with no events in n runs it is 1 − (1 − confidence)^(1/n), the
"rule of three" ≈ 3/n at 95 %), and ``rate_summary`` both, as strict-JSON-ready floats.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import LQGObsError


def _check(successes, trials, confidence) -> tuple[int, int, float]:
    for name, value in (("successes", successes), ("trials", trials)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise LQGObsError(f"{name} must be an integer, got {value!r}")
    k, n = int(successes), int(trials)
    if n < 0:
        raise LQGObsError(f"trials must be >= 0, got {n}")
    if not 0 <= k <= n:
        raise LQGObsError(f"successes must be in 0..trials = 0..{n}, got {k}")
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float, np.floating)):
        raise LQGObsError(f"confidence must be a number in (0, 1), got {confidence!r}")
    c = float(confidence)
    if not (math.isfinite(c) and 0.0 < c < 1.0):
        raise LQGObsError(f"confidence must be in (0, 1), got {confidence!r}")
    return k, n, c


def _need_trials(n: int) -> None:
    if n == 0:
        raise LQGObsError("no trials: a confidence bound needs trials >= 1")


def clopper_pearson(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided exact interval (lower, upper) for a binomial rate, each in [0, 1].

    k successes in n ≥ 1 trials; lower = 0 when k = 0, upper = 1 when k = n. Matches
    ``scipy.stats.binomtest(k, n).proportion_ci(confidence, method="exact")``.
    """
    from scipy.stats import beta

    k, n, c = _check(successes, trials, confidence)
    _need_trials(n)
    alpha = 1.0 - c
    lower = 0.0 if k == 0 else float(beta.ppf(alpha / 2, k, n - k + 1))
    upper = 1.0 if k == n else float(beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lower, upper


def upper_bound(successes: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided exact upper bound on a binomial rate: P(rate ≤ bound) = ``confidence``.

    With k = 0 it is 1 − (1 − confidence)^(1/n): 0 of 100 → 0.0295, 0 of 1000 → 0.0030.
    """
    from scipy.stats import beta

    k, n, c = _check(successes, trials, confidence)
    _need_trials(n)
    if k == n:
        return 1.0
    if k == 0:
        return float(-math.expm1(math.log1p(-c) / n))  # 1 − (1 − c)^(1/n), exact form
    return float(beta.ppf(c, k + 1, n - k))


def rate_summary(successes: int, trials: int, confidence: float = 0.95) -> dict:
    """``{successes, trials, confidence, rate, interval: [lo, hi], upper_bound}`` (floats).

    Strict JSON: with trials = 0 the rate, interval and bound are None (never NaN).
    """
    k, n, c = _check(successes, trials, confidence)
    if n == 0:
        return {
            "successes": 0,
            "trials": 0,
            "confidence": c,
            "rate": None,
            "interval": None,
            "upper_bound": None,
        }
    lo, hi = clopper_pearson(k, n, c)
    return {
        "successes": k,
        "trials": n,
        "confidence": c,
        "rate": k / n,
        "interval": [lo, hi],
        "upper_bound": upper_bound(k, n, c),
    }
