"""The region obstacle's membership test compiled (``core.region``; docs/method.md, "Limits
and the trusted region").

One loop per target over the blocks of sub-steps in time order: the block's certified
interval of every row's mean (``region.RegionBlocks``) clears both bounds by ``z_in`` of the
block's largest deviation, or the block is tested exactly (its grid times and sub-steps, the
chord error of each sub-step as ``prediction.BetweenSamples`` gives it), and the target's
loop stops at the first instant whose Boole sum of tails exceeds p. The tails are
``½ erfc(z / √2)``; entries below ``z_out`` are inside without them, instants whose every
margin is above ``z_in`` outside without them, and the others outside without them when a
table's upper bound of their sum (the tail at z rounded down to a grid) is within p.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit

__all__ = ["region_contains", "region_furthest_free", "tail_table"]

_SQRT_HALF = 1.0 / math.sqrt(2.0)


#: Steps per unit of z of the tail table (``tail_table``).
TABLE_STEPS = 64
#: The table's last z; beyond it each tail is bounded by the last entry.
TABLE_END = 12.0


def tail_table() -> np.ndarray:
    """``Φ(−i / TABLE_STEPS)`` for i = 0 … TABLE_END · TABLE_STEPS: since the tail decreases,
    the entry at ``floor(z · TABLE_STEPS)`` bounds ``Φ(−z)`` above for every z ≥ 0."""
    from scipy.special import ndtr

    return ndtr(-np.arange(int(TABLE_END * TABLE_STEPS) + 1) / TABLE_STEPS)


@jit
def _table_tail(z, table):
    """An upper bound of Φ(−z) for z ≥ 0 from ``table`` (``tail_table``)."""
    i = int(math.floor(z * TABLE_STEPS))
    if i >= table.shape[0]:
        return table[table.shape[0] - 1]
    return table[max(i, 0)]


@jit
def _point_inside(zh, zl, z_out, z_in, p, table):
    """Whether one instant's margins (r,) to the upper and lower bounds put it inside: the
    table's upper bound of the sum first, the exact tails only where it exceeds p."""
    r = zh.shape[0]
    zmin = math.inf
    for i in range(r):
        zmin = min(zmin, zh[i], zl[i])
    if zmin < z_out:
        return True
    if zmin >= z_in:
        return False
    total = 0.0
    for i in range(r):
        total += _table_tail(zh[i], table) + _table_tail(zl[i], table)
    if total <= p:
        return False
    total = 0.0
    for i in range(r):
        total += 0.5 * math.erfc(zh[i] * _SQRT_HALF) + 0.5 * math.erfc(zl[i] * _SQRT_HALF)
    return total > p


@jit
def _scratch(r, n, d, B):
    """Work arrays of ``_inside``: |δ| and |c| (n + d), the centres, the margins (r each), the
    open block's means (B + 1, r)."""
    return np.empty(n + d), np.empty(r), np.empty(r), np.empty(r), np.empty((B + 1, r))


@jit
def _block_free(blocks, bounds, cycle, targets, k, b, both, centre):
    """Whether block b's certified interval of every row's mean clears both bounds by
    ``z_in`` of the block's largest deviation for target k (``centre``: its ∞ part)."""
    mid_steady, spread, gain, sd_max, _, _, scale, _, _ = blocks
    upper, lower, _, z_in, _, _ = bounds
    mid_x, slack = cycle[0], cycle[1]
    r, d = mid_steady.shape[1:]
    chord = 0.0
    for m in range(both.shape[0]):
        chord += gain[b, m] * both[m]
    for i in range(r):
        # The centre r0 + R∞ c + mid_b (x̂ − M c), its x̂ part from the cycle's data.
        centre_b = centre[i] + mid_x[b, i]
        half = chord * scale[i] + slack[b, i]
        for a in range(d):
            centre_b -= mid_steady[b, i, a] * targets[k, a]
        for m in range(both.shape[0]):
            half += spread[b, i, m] * both[m]
        need = z_in * sd_max[b, i]
        if upper[i] - (centre_b + half) < need or (centre_b - half) - lower[i] < need:
            return False
    return True


@jit
def _open_block(exact, cycle, x_hat, b):
    """The x̂ parts of block b's means and chord accelerations, into the cycle's data."""
    UF, accel_x, offset_g = exact[0], exact[2], exact[8]
    base_g, acc0, ready = cycle[2], cycle[3], cycle[4]
    B, r, n = accel_x.shape[1:]
    for j in range(B + 1):
        for i in range(r):
            acc = offset_g[i]
            for m in range(n):
                acc += UF[b, j, i, m] * x_hat[m]
            base_g[b, j, i] = acc
    for j in range(B):
        for i in range(r):
            acc = 0.0
            for m in range(n):
                acc += accel_x[b, j, i, m] * x_hat[m]
            acc0[b, j, i] = acc
    ready[b] = True


@jit
def _block_inside(exact, bounds, cycle, targets, k, b, both, cnorm, work):
    """Whether some instant of block b (its grid times, then its sub-steps' chord bounds)
    puts target k inside (the block opened: ``_open_block``)."""
    _, UG, _, accel_c, rate_gain, rate_offset, inv, chord_scale, _ = exact
    upper, lower, z_out, z_in, p, table = bounds
    base_g, acc0 = cycle[2], cycle[3]
    zh, zl, mean, scale = work
    B, r, d = accel_c.shape[1:]
    n = rate_gain.shape[2]
    for j in range(B + 1):
        for i in range(r):
            acc = base_g[b, j, i]
            for a in range(d):
                acc += UG[b, j, i, a] * targets[k, a]
            mean[j, i] = acc
            zh[i] = (upper[i] - acc) * inv[b, j, i]
            zl[i] = (acc - lower[i]) * inv[b, j, i]
        if _point_inside(zh, zl, z_out, z_in, p, table):
            return True
    for j in range(B):
        sq = 0.0
        for i in range(r):
            acc = acc0[b, j, i]
            for a in range(d):
                acc += accel_c[b, j, i, a] * targets[k, a]
            sq += acc * acc
        err = chord_scale * math.sqrt(sq) + rate_offset[b, j] * cnorm
        for m in range(n):
            err += rate_gain[b, j, m] * both[m]
        for i in range(r):
            e = err * scale[i]
            hi = max(mean[j, i], mean[j + 1, i]) + e
            lo = min(mean[j, i], mean[j + 1, i]) - e
            zh[i] = (upper[i] - hi) * inv[b, B + 1 + j, i]
            zl[i] = (lo - lower[i]) * inv[b, B + 1 + j, i]
        if _point_inside(zh, zl, z_out, z_in, p, table):
            return True
    return False


@jit
def _inside(blocks, exact, bounds, cycle, x_hat, targets, k, work):
    """Whether target k of ``targets`` is inside (``region_contains``' data; ``work`` from
    ``_scratch``): the ∞ entry, then the blocks in time order, each certified free by its
    interval or tested exactly, until an instant is inside."""
    R_inf, offset, scale, M, inv_inf = blocks[4], blocks[5], blocks[6], blocks[7], blocks[8]
    upper, lower, z_out, z_in, p, table = bounds
    both, centre, zh, zl, mean = work
    nb, r, d = blocks[0].shape
    n = x_hat.shape[0]
    cnorm = 0.0
    for a in range(d):
        cnorm += targets[k, a] * targets[k, a]
        both[n + a] = abs(targets[k, a])
    cnorm = math.sqrt(cnorm)
    for m in range(n):
        acc = x_hat[m]
        for a in range(d):
            acc -= M[m, a] * targets[k, a]
        both[m] = abs(acc)
    for i in range(r):
        acc = offset[i]
        for a in range(d):
            acc += R_inf[i, a] * targets[k, a]
        centre[i] = acc
        zh[i] = (upper[i] - acc) * inv_inf[i]
        zl[i] = (acc - lower[i]) * inv_inf[i]
    if _point_inside(zh, zl, z_out, z_in, p, table):
        return True
    ready = cycle[4]
    for b in range(nb):
        if _block_free(blocks, bounds, cycle, targets, k, b, both, centre):
            continue
        if not ready[b]:
            _open_block(exact, cycle, x_hat, b)
        if _block_inside(exact, bounds, cycle, targets, k, b, both, cnorm,
                         (zh, zl, mean, scale)):  # fmt: skip
            return True
    return False


@jit
def _contains(blocks, exact, bounds, cycle, x_hat, targets, inside):
    r, d = blocks[0].shape[1:]
    work = _scratch(r, x_hat.shape[0], d, exact[2].shape[1])
    for k in range(targets.shape[0]):
        inside[k] = _inside(blocks, exact, bounds, cycle, x_hat, targets, k, work)


@jit
def _furthest_free(blocks, exact, bounds, cycle, x_hat, targets):
    r, d = blocks[0].shape[1:]
    work = _scratch(r, x_hat.shape[0], d, exact[2].shape[1])
    for k in range(targets.shape[0] - 1, -1, -1):
        if not _inside(blocks, exact, bounds, cycle, x_hat, targets, k, work):
            return k
    return -1


def region_contains(blocks: tuple, exact: tuple, bounds: tuple, cycle: tuple, x_hat,
                    targets) -> np.ndarray:  # fmt: skip
    """(k,) bool: which ``targets`` (k, d) are inside, for the block data ``blocks`` (the
    block centres' gain on the target ``mid_b M`` (nb, r, d), ``spread`` (nb, r, n + d),
    ``gain`` (nb, n + d), ``sd_max`` (nb, r), ``R_inf`` (r, d), ``offset`` (r,), ``scale``
    (r,), ``M`` (n, d), the ∞ entry's inverse deviations (r,)), the exact data ``exact`` (the
    means' gains on x̂ (nb, B + 1, r, n) and on the target (nb, B + 1, r, d), the chord
    accelerations' gains on x̂ (nb, B, r, n) and on the target (nb, B, r, d), the rate gains
    (nb, B, n) and offsets (nb, B), the inverse deviations (nb, 2B + 1, r), the chord scale,
    the rows' offset (r,)), ``bounds`` (``upper``, ``lower`` (r,), ``z_out``, ``z_in``, p,
    ``tail_table()``) and the estimate's ``cycle`` data (``region.RegionObstacle.cycle_data``:
    the centres' x̂ part (nb, r), its rounding allowance (nb, r), and the x̂ parts of the
    blocks' means (nb, B + 1, r) and chord accelerations (nb, B, r), filled here on a block's
    first opening as its ``ready`` (nb,) flag says), at the estimate ``x_hat`` (n,)."""
    targets = np.ascontiguousarray(targets, dtype=float)
    inside = np.zeros(targets.shape[0], dtype=np.bool_)
    x_hat = np.ascontiguousarray(x_hat, dtype=float)
    _contains(blocks, exact, bounds, cycle, x_hat, targets, inside)
    return inside


def region_furthest_free(blocks: tuple, exact: tuple, bounds: tuple, cycle: tuple, x_hat,
                         targets) -> int:  # fmt: skip
    """Index of the last of ``targets`` (k, d) outside, or −1: ``region_contains``' test on
    one target at a time from the end, stopping at the first outside."""
    targets = np.ascontiguousarray(targets, dtype=float)
    x_hat = np.ascontiguousarray(x_hat, dtype=float)
    return int(_furthest_free(blocks, exact, bounds, cycle, x_hat, targets))
