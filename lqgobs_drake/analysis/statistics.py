"""Confidence statements for Monte Carlo runs: binomial rates, paired tests, bootstraps.

``clopper_pearson`` gives the two-sided exact (Clopper–Pearson) interval, ``upper_bound`` the
one-sided exact upper bound (with no events in n runs it is 1 − (1 − confidence)^(1/n), the
"rule of three" ≈ 3/n at 95 %), and ``rate_summary`` both, as strict-JSON-ready floats.

Two methods run on the same seeds are compared pair by pair: ``mcnemar_exact`` tests whether
they collide equally often (the exact McNemar test: under the null hypothesis each discordant
seed, one method collided and the other did not, is a fair coin), ``paired_bootstrap`` gives
a seeded percentile-bootstrap interval for a statistic (the median) of the per-seed
differences, and ``bootstrap_interval`` one for a quantile of one sample (median, 5th
percentile). ``outward`` rounds an interval for display so that the shown one contains it.
"""

from __future__ import annotations

import math
from decimal import ROUND_CEILING, ROUND_FLOOR, Decimal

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


#: Bootstrap resamples used unless told otherwise.
BOOTSTRAP_RESAMPLES = 4000


def mcnemar_exact(first, second) -> dict:
    """The exact McNemar test on paired binary outcomes (e.g. collided) of two methods on the
    same seeds: ``first``, ``second`` (n,) booleans, index i one seed.

    Returns ``{pairs, both, first_only, second_only, neither, p_value}``: the two-sided exact
    p-value ``min(1, 2 P(X ≤ min(b, c)))``, X ~ Binomial(b + c, ½), b and c the discordant
    counts (``first_only``, ``second_only``); 1.0 with no discordant pair. It equals
    ``scipy.stats.binomtest(b, b + c, 0.5).pvalue``."""
    from scipy.stats import binom

    a = _booleans(first, "first")
    b = _booleans(second, "second")
    if a.shape != b.shape:
        raise LQGObsError(f"paired outcomes must have one length, got {a.size} and {b.size}")
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    n = only_a + only_b
    p = 1.0 if n == 0 else min(1.0, 2.0 * float(binom.cdf(min(only_a, only_b), n, 0.5)))
    return {
        "pairs": int(a.size),
        "both": int(np.sum(a & b)),
        "first_only": only_a,
        "second_only": only_b,
        "neither": int(np.sum(~a & ~b)),
        "p_value": p,
    }


def _booleans(values, name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1 or (arr.size and arr.dtype != bool):
        raise LQGObsError(f"{name} must be a 1-d sequence of booleans, got {values!r}")
    return arr.astype(bool)


def _sample(values, name: str) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LQGObsError(f"{name} must be a sequence of numbers, got {values!r}") from exc
    if arr.ndim != 1 or not np.all(np.isfinite(arr)):
        raise LQGObsError(f"{name} must be a 1-d sequence of finite numbers, got {values!r}")
    return arr


def _check_bootstrap(resamples, confidence) -> None:
    if isinstance(resamples, bool) or not isinstance(resamples, (int, np.integer)):
        raise LQGObsError(f"resamples must be an integer >= 1, got {resamples!r}")
    if resamples < 1:
        raise LQGObsError(f"resamples must be an integer >= 1, got {resamples!r}")
    _check(0, 1, confidence)


def bootstrap_interval(
    values,
    quantile: float = 0.5,
    *,
    confidence: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> dict:
    """The percentile-bootstrap interval of the ``quantile`` (in [0, 1]; 0.5: the median,
    0.05: the 5th percentile, linear interpolation as ``numpy.quantile``) of ``values`` (n,),
    from ``resamples`` resamples with replacement drawn by ``numpy.random.default_rng(seed)``.

    Returns ``{n, quantile, estimate, interval: [lo, hi], confidence, resamples, seed}``; with
    no values the estimate and interval are None. The percentile bootstrap of a quantile
    covers at about its level once some ten values lie beyond the quantile (n ≳ 200 for the
    5th percentile); with fewer it is too narrow."""
    x = _sample(values, "values")
    _check_bootstrap(resamples, confidence)
    if not (isinstance(quantile, (int, float)) and 0.0 <= float(quantile) <= 1.0):
        raise LQGObsError(f"quantile must be in [0, 1], got {quantile!r}")
    out = {"n": int(x.size), "quantile": float(quantile), "confidence": float(confidence),
           "resamples": int(resamples), "seed": int(seed)}  # fmt: skip
    if x.size == 0:
        return {**out, "estimate": None, "interval": None}
    rng = np.random.default_rng(seed)
    draws = x[rng.integers(0, x.size, size=(int(resamples), x.size))]
    stats = np.quantile(draws, quantile, axis=1)
    alpha = 1.0 - float(confidence)
    lo, hi = np.quantile(stats, [alpha / 2, 1 - alpha / 2])
    return {**out, "estimate": float(np.quantile(x, quantile)), "interval": [float(lo), float(hi)]}


def paired_bootstrap(
    first,
    second,
    *,
    confidence: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> dict:
    """The median of the paired differences ``first − second`` (n,) each (one seed per index,
    e.g. times to goal of two methods on the seeds where both reached it) and its
    percentile-bootstrap interval (``bootstrap_interval`` of the differences, seeds resampled
    as pairs). Returns ``{pairs, median_difference, interval, confidence, resamples, seed,
    first_faster}``: ``first_faster`` counts the pairs with ``first < second``."""
    a = _sample(first, "first")
    b = _sample(second, "second")
    if a.shape != b.shape:
        raise LQGObsError(f"paired samples must have one length, got {a.size} and {b.size}")
    boot = bootstrap_interval(a - b, 0.5, confidence=confidence, resamples=resamples, seed=seed)
    return {
        "pairs": boot["n"],
        "median_difference": boot["estimate"],
        "interval": boot["interval"],
        "confidence": boot["confidence"],
        "resamples": boot["resamples"],
        "seed": boot["seed"],
        "first_faster": int(np.sum(a < b)),
    }


def outward(interval, digits: int) -> list[float] | None:
    """``interval`` [lo, hi] rounded outwards to ``digits`` decimals (lo down, hi up, in
    decimal so that a bound already on the grid stays), so the shown interval contains the
    computed one; None stays None."""
    if interval is None:
        return None
    lo, hi = (Decimal(repr(float(v))) for v in interval)
    step = Decimal(1).scaleb(-int(digits))
    return [
        float(lo.quantize(step, rounding=ROUND_FLOOR)),
        float(hi.quantize(step, rounding=ROUND_CEILING)),
    ]
