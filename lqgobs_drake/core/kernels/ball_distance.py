"""The exact Mahalanobis distance from points to balls, compiled (docs/method.md §4).

The distance from a mean ``μ`` to a ball of centre ``o`` and radius ``ρ`` under the metric
``W = U diag(w) Uᵀ`` is ``min_{|x − o| ≤ ρ} |x − μ|_W``. In the eigen-coordinates
``y = Uᵀ(μ − o)``, outside the ball, the closest point is ``x_a = y_a w_a / (w_a + λ)`` with
``λ ≥ 0`` the root of the secular equation ``|x(λ)| = ρ``; the distance is then
``√(Σ_a w_a (λ y_a / (w_a + λ))²)``, and 0 inside.

``balls_mahalanobis`` finds ``λ`` by Newton on ``ψ(λ) = 1/|x(λ)| − 1/ρ``, which is increasing
and nearly linear, so that Newton from ``λ = 0`` converges monotonically (in one step when all
``w_a`` are equal). Each ball iterates until all of its own points have converged (steps below
1e-13 relative), so a ball's distances are the same to the bit alone or in a batch. The loop
is compiled: the least-risk fallback asks it for a few targets against every peer at every
tabulated time, where numpy's whole-array iterations cost tens of operations per ball.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit

__all__ = ["balls_mahalanobis"]

#: Newton iterations at most (convergence takes a handful).
_MAX_ITERATIONS = 60


@jit
def _balls_mahalanobis(y, w, radius, out):
    # Inline loops (a helper per point costs several times the arithmetic); the sums over the
    # d axes run in order from the first term, as numpy's over a short axis.
    B, J, k, d = y.shape
    lam = np.zeros((J, k))
    outside = np.zeros((J, k), dtype=np.bool_)
    for b in range(B):
        r2 = radius[b] * radius[b]
        inv_r = 1.0 / radius[b]
        for j in range(J):
            for c in range(k):
                acc = y[b, j, c, 0] * y[b, j, c, 0]
                for a in range(1, d):
                    acc += y[b, j, c, a] * y[b, j, c, a]
                outside[j, c] = acc > r2
                lam[j, c] = 0.0
        for _ in range(_MAX_ITERATIONS):
            done = True
            for j in range(J):
                for c in range(k):
                    if not outside[j, c]:
                        continue  # inside: λ stays 0 (its Newton step would be 0)
                    la = lam[j, c]
                    z2 = 0.0
                    dz = 0.0
                    for a in range(d):
                        den = w[b, j, a] + la
                        ratio = w[b, j, a] / den
                        t = ratio * y[b, j, c, a]
                        term = ratio * ratio * (y[b, j, c, a] * y[b, j, c, a]) / den
                        if a == 0:
                            z2 = t * t
                            dz = term
                        else:
                            z2 += t * t
                            dz += term
                    norm_z = math.sqrt(max(z2, 1e-300))
                    psi = 1.0 / norm_z - inv_r
                    dpsi = -0.5 * (-2.0 * dz) / (norm_z * norm_z * norm_z)
                    step = -psi / max(dpsi, 1e-300)
                    la = max(la + step, 0.0)
                    lam[j, c] = la
                    if not abs(step) <= 1e-13 * (1.0 + la):
                        done = False
            if done:
                break
        for j in range(J):
            for c in range(k):
                if not outside[j, c]:
                    out[b, j, c] = 0.0
                    continue
                la = lam[j, c]
                acc = 0.0
                for a in range(d):
                    t = la / (w[b, j, a] + la) * y[b, j, c, a]
                    if a == 0:
                        acc = w[b, j, a] * (t * t)
                    else:
                        acc += w[b, j, a] * (t * t)
                out[b, j, c] = math.sqrt(acc)


def balls_mahalanobis(y: np.ndarray, w: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Exact Mahalanobis distances (B, J, k) of B balls at once (module doc): ``y``
    (B, J, k, d) the means' eigen-coordinates relative to each ball's centre under its metric,
    ``w`` (B, J, d) the metric's eigenvalues (1/m²), ``radius`` (B,) m."""
    y = np.ascontiguousarray(y, dtype=float)
    w = np.ascontiguousarray(w, dtype=float)
    radius = np.ascontiguousarray(radius, dtype=float).reshape(-1)
    if y.ndim != 4 or w.shape != (y.shape[0], y.shape[1], y.shape[3]) or radius.size != y.shape[0]:
        raise ValueError(
            f"balls_mahalanobis: y {y.shape}, w {w.shape} and radius {radius.shape} do not agree"
        )
    out = np.empty(y.shape[:-1])
    _balls_mahalanobis(y, w, radius, out)
    return out
