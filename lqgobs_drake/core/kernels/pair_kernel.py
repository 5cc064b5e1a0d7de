"""The first pass of a ball group's between-samples test, compiled (docs/method.md §9,
"Many peers").

A ``core.moving.ball_group.BallGroup`` tests (ball, target) pairs: the relative chords
``μ(·, c) − μ_b`` at the P = N + 1 steps of the between-samples test (N chords and the ∞
entry) against one ball of radius r at the origin, under the ellipsoid bound below p = 1. Per
step, with the chord's relative midpoint ``m``, half-vector ``h`` and error ``e`` (the robot's
plus the ball's), ``ρ = |h| + e`` and ``d_E = max(|m| − r, 0)``, the first pass of
``LQGObstacle`` decides:

* ``d_E < c_hi``: the pair's target is inside;
* else ``d_E < c_hi + ρ``: the step is flagged, for the refinement;
* else ``d_E < cond ρ + r_lo``: the Euclidean bracket leaves it undecided (an exact distance
  decides it);
* else it is certified free.

The thresholds ``c_hi`` and ``r_lo`` (and the reach) depend on the test's probability; a group
whose balls have several (its slots) gives them per slot, ball b at slot ``slot[b]``.

In a crowd most of the work is there, on many pairs of which most steps are far apart, and in
numpy it is a few dozen array operations per stage of pairs. ``first_pass_pairs`` runs it as
one loop over the pairs (in the order given, a target's pairs skipped once it is inside) and
their steps, with the same operations element by element (the same differences, sums in the
same order, the same comparisons), so its flags are the numpy pass's. It returns the flagged
and undecided steps; ``pair_steps`` gives their chords back, computed as numpy computes them.

``near_first_pass`` first leaves out the pairs that cannot come within the test's reach, as
``BallGroup`` does in numpy: the box of the target's midpoints minus the box of the ball's,
grown by their largest radii ``ρ`` (times ``1 + cond``), against the test ball's box; the pairs
kept are ordered by that gap (each target's nearest ball first), then tested as above. A ball
whose box lies beyond the reach of the box of every target's midpoints, grown by the largest
radii, forms no pair at all (``core.moving.peer_reach``): its pairs are not looked at. A step
whose squared distance exceeds a bound from the largest step constants and the pair's
largest ``ρ`` (the robot's plus the ball's: the triangle inequality; with a relative margin of
1e-9 for round-off) cannot matter, and is passed over without its square roots. The steps go
in blocks of ``STEP_BLOCK``: the box of the target's midpoints over a block and the box of the
ball's over the same block are at least as far apart as any of the block's relative midpoints
from the origin (a point of each box), so a block whose boxes are farther apart than that
bound (with the same margin) holds only steps the pass would pass over, and is passed over
whole. The flags, their order and the targets found inside are the step-by-step pass's.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit

__all__ = ["first_pass_pairs", "near_first_pass", "pair_steps"]


#: Relative margin by which a step's quick rejection keeps more than it must (its bound
#: rounds otherwise than the step's own distance and radius).
_MARGIN = 1e-9
#: Steps per block of the first pass's quick rejection (module doc).
STEP_BLOCK = 16


@jit
def _block_boxes(mid, size):
    """``(lo, hi)`` (d, nb, n): per column of ``mid`` (d, P, n), the box of its points over
    each block of ``size`` steps (nb = ⌈P / size⌉, the last block the rest)."""
    d, P, n = mid.shape
    nb = (P + size - 1) // size
    lo = np.empty((d, nb, n))
    hi = np.empty((d, nb, n))
    for a in range(d):
        for q in range(nb):
            first = q * size
            for c in range(n):
                lo[a, q, c] = mid[a, first, c]
                hi[a, q, c] = mid[a, first, c]
            for s in range(first + 1, min(P, first + size)):
                for c in range(n):
                    v = mid[a, s, c]
                    lo[a, q, c] = v if v < lo[a, q, c] else lo[a, q, c]
                    hi[a, q, c] = v if v > hi[a, q, c] else hi[a, q, c]
    return lo, hi


@jit
def _append(store, count, i, s):
    """``store`` (2, capacity) with (i, s) at column ``count``, doubled when full."""
    if count == store.shape[1]:
        grown = np.empty((2, 2 * store.shape[1]), dtype=np.intp)
        grown[:, :count] = store
        store = grown
    store[0, count] = i
    store[1, count] = s
    return store


@jit
def _largest_rho(half, err):
    """Each column's largest ``ρ = |h| + e`` (n,) over the chords of ``half`` (d, N, n) and
    ``err`` (N, n), with the pass's operations (loops over the columns innermost, which the
    compiler vectorises)."""
    d, N, n = half.shape
    squares = np.empty(n)
    out = np.full(n, -np.inf)
    for s in range(N):
        for c in range(n):
            squares[c] = half[0, s, c] * half[0, s, c]
        for a in range(1, d):
            for c in range(n):
                squares[c] += half[a, s, c] * half[a, s, c]
        for c in range(n):
            v = math.sqrt(squares[c]) + err[s, c]
            out[c] = v if v > out[c] else out[c]
    return out


@jit
def _first_pass(r_mid, r_half, r_err, b_mid, b_half, b_err, bb, kk, c_hi, cond, r_lo, radius,
                inside, r_rho, b_rho, slot):  # fmt: skip
    d, P = r_mid.shape[0], r_mid.shape[1]
    N = P - 1
    m = bb.size
    flagged = np.empty((2, max(16, 2 * m)), dtype=np.intp)
    undecided = np.empty((2, 16), dtype=np.intp)
    nf = 0
    nu = 0
    # A step can matter only if d_E < max(c_hi + ρ, cond ρ + r_lo): with every step's largest
    # cond (≥ 1) and c_hi, r_lo, and the pair's largest ρ (the robot's plus the ball's, by
    # the triangle inequality), a step whose squared distance exceeds the bound's is free.
    slope = 1.0
    for s in range(P):
        slope = max(slope, cond[s])
    S = c_hi.shape[0]
    const = np.zeros(S)
    for t in range(S):
        for s in range(P):
            const[t] = max(const[t], c_hi[t, s], r_lo[t, s])
    size = STEP_BLOCK
    nb = (P + size - 1) // size
    rb_lo, rb_hi = _block_boxes(r_mid, size)
    bb_lo, bb_hi = _block_boxes(b_mid, size)
    for i in range(m):
        k = kk[i]
        if inside[k]:
            continue
        b = bb[i]
        t = slot[b]
        reach = (slope * (r_rho[k] + b_rho[b]) + const[t]) * (1.0 + _MARGIN) + _MARGIN + radius
        far = reach * reach * (1.0 + _MARGIN)
        far_block = far * (1.0 + _MARGIN)
        for q in range(nb):
            acc = 0.0
            for a in range(d):
                x = max(max(rb_lo[a, q, k] - bb_hi[a, q, b], bb_lo[a, q, b] - rb_hi[a, q, k]), 0.0)
                acc += x * x
            if acc > far_block:  # every step of the block is passed over (module doc)
                continue
            for s in range(q * size, min(P, q * size + size)):
                acc = 0.0
                for a in range(d):
                    x = r_mid[a, s, k] - b_mid[a, s, b]
                    acc += x * x
                if acc > far:
                    continue
                d_e = math.sqrt(acc) - radius
                if d_e < 0.0:
                    d_e = 0.0
                if d_e < c_hi[t, s]:
                    inside[k] = True
                    break
                rho = 0.0
                if s < N:
                    acc = 0.0
                    for a in range(d):
                        x = r_half[a, s, k] - b_half[a, s, b]
                        acc += x * x
                    rho = math.sqrt(acc) + (r_err[s, k] + b_err[s, b])
                if d_e < c_hi[t, s] + rho:
                    flagged = _append(flagged, nf, i, s)
                    nf += 1
                elif d_e < cond[s] * rho + r_lo[t, s]:
                    undecided = _append(undecided, nu, i, s)
                    nu += 1
            if inside[k]:
                break
    return flagged[:, :nf], undecided[:, :nu]


@jit
def _near_pairs(r_mid, r_rho, b_lo, b_hi, b_grow, grow, lo, hi, reach, cull, slot):
    d, P, k = r_mid.shape
    B = b_lo.shape[1]
    # Each target's box of midpoints (the ∞ entry included).
    r_lo = r_mid[:, 0, :].copy()
    r_hi = r_lo.copy()
    for a in range(d):
        for s in range(1, P):
            for c in range(k):
                v = r_mid[a, s, c]
                r_lo[a, c] = v if v < r_lo[a, c] else r_lo[a, c]
                r_hi[a, c] = v if v > r_hi[a, c] else r_hi[a, c]
    # The box of every target's midpoints and their largest ρ: a ball beyond the reach of
    # that box, grown by the largest growths, is beyond it for every target
    # (core.moving.peer_reach), and forms no pair.
    u_lo = np.empty(d)
    u_hi = np.empty(d)
    for a in range(d):
        u_lo[a] = np.inf
        u_hi[a] = -np.inf
        for c in range(k):
            u_lo[a] = r_lo[a, c] if r_lo[a, c] < u_lo[a] else u_lo[a]
            u_hi[a] = r_hi[a, c] if r_hi[a, c] > u_hi[a] else u_hi[a]
    rho_all = 0.0
    for c in range(k):
        rho_all = r_rho[c] if r_rho[c] > rho_all else rho_all
    bb = np.empty(B * k, dtype=np.intp)
    kk = np.empty(B * k, dtype=np.intp)
    gaps = np.empty(B * k)
    m = 0
    for b in range(B):
        if cull:
            g = b_grow[b] + rho_all * grow
            acc = 0.0
            for a in range(d):
                rel_lo = u_lo[a] - b_hi[a, b] - g
                rel_hi = u_hi[a] - b_lo[a, b] + g
                x = max(max(lo[a] - rel_hi, rel_lo - hi[a]), 0.0)
                acc += x * x
            if not math.sqrt(acc) <= (reach[slot[b]] + _MARGIN) * (1.0 + _MARGIN):
                continue
        for c in range(k):
            g = b_grow[b] + r_rho[c] * grow
            acc = 0.0
            for a in range(d):
                rel_lo = r_lo[a, c] - b_hi[a, b] - g
                rel_hi = r_hi[a, c] - b_lo[a, b] + g
                x = max(max(lo[a] - rel_hi, rel_lo - hi[a]), 0.0)
                acc += x * x
            gap = math.sqrt(acc)
            if cull and not gap <= reach[slot[b]]:
                continue
            bb[m] = b
            kk[m] = c
            gaps[m] = gap if cull else 0.0
            m += 1
    order = np.argsort(gaps[:m], kind="mergesort")
    return bb[:m][order], kk[:m][order]


@jit
def _near_first_pass(r_mid, r_half, r_err, b_mid, b_half, b_err, b_lo, b_hi, b_rho, grow,
                     lo, hi, reach, cull, c_hi, cond, r_lo, radius, inside, slot):  # fmt: skip
    r_rho = _largest_rho(r_half, r_err)
    bb, kk = _near_pairs(r_mid, r_rho, b_lo, b_hi, b_rho * grow, grow, lo, hi, reach, cull, slot)
    flagged, undecided = _first_pass(
        r_mid, r_half, r_err, b_mid, b_half, b_err, bb, kk, c_hi, cond, r_lo, radius, inside,
        r_rho, b_rho, slot,
    )  # fmt: skip
    return bb, kk, flagged, undecided


def _slot_steps(steps):
    """``(c_hi (S, P), cond (P,), r_lo (S, P))`` from per-slot (or one test's) thresholds."""
    c_hi, cond, r_lo = steps
    P = np.size(cond)
    return (
        np.ascontiguousarray(np.reshape(c_hi, (-1, P)), dtype=float),
        np.ascontiguousarray(np.reshape(cond, -1), dtype=float),
        np.ascontiguousarray(np.reshape(r_lo, (-1, P)), dtype=float),
    )


def near_first_pass(robot, ball, ball_boxes, reach, steps, radius: float, inside, slot=None):
    """The pairs (ball, target) within the test's reach and their first pass (module doc):
    ``(bb, kk)`` (m,) the pairs kept, nearest first, and the flagged and undecided steps as
    ``first_pass_pairs`` gives them. ``robot``, ``ball``, ``steps``, ``radius``, ``inside``
    and ``slot`` as there; ``ball_boxes``: the balls' boxes of midpoints ``(lo, hi)`` (d, B) m
    and largest ``ρ`` (B,) m; ``reach``: ``(grow, lo, hi, reach, cull)``, the factor
    ``1 + cond`` on the radii, the test ball's box (d,) m, the reach (m) of each slot's test
    (S,) (or one), and whether to cull at all (``LQGObstacle.culling``: all pairs are kept
    when not)."""
    c_hi, cond, r_lo = _slot_steps(steps)
    grow, lo, hi, distance, cull = reach
    B = ball[0].shape[2]
    slot = np.zeros(B, dtype=np.intp) if slot is None else np.asarray(slot, dtype=np.intp)
    return _near_first_pass(
        *robot, *ball, *ball_boxes, float(grow), np.ascontiguousarray(lo, dtype=float),
        np.ascontiguousarray(hi, dtype=float),
        np.ascontiguousarray(np.reshape(distance, -1), dtype=float), bool(cull), c_hi, cond,
        r_lo, float(radius), inside, slot,
    )  # fmt: skip


def first_pass_pairs(robot, ball, bb, kk, steps, radius: float, inside, slot=None):
    """The first pass of the pairs ``(bb, kk)`` (m,) (ball, target), in that order.

    ``robot`` and ``ball``: the chords ``(mid (d, N + 1, ·), half (d, N, ·), err (N, ·))`` in m
    of the robot per target and of the balls (midpoints with the ∞ entry last; the errors
    include their round-off margins); ``steps``: the per-step thresholds ``(c_hi, cond,
    r_lo)`` (``LQGObstacle._first_c_hi`` and its kin): ``cond`` (N + 1,) is shared, ``c_hi``
    and ``r_lo`` are (S, N + 1) for S tests of the same ball and covariance at different p
    (or (N + 1,) for one), ball b's test being ``slot[b]`` (default 0); ``radius`` (m) the
    ball's. Marks ``inside`` (k,) bool in place and returns the flagged and the undecided
    steps as ``(pair, step)`` (2, ·) int each, in order, leaving out those of a pair met after
    its target was found inside (the others of such a target stay).
    """
    c_hi, cond, r_lo = _slot_steps(steps)
    B = ball[0].shape[2]
    slot = np.zeros(B, dtype=np.intp) if slot is None else np.asarray(slot, dtype=np.intp)
    return _first_pass(
        *robot, *ball, np.asarray(bb, dtype=np.intp), np.asarray(kk, dtype=np.intp),
        c_hi, cond, r_lo, float(radius), inside, _largest_rho(*robot[1:]),
        _largest_rho(*ball[1:]), slot,
    )  # fmt: skip


def pair_steps(robot, ball, bb, kk, which):
    """The relative chords of the steps ``which`` = (pair, step) (2, n) of the pairs
    ``(bb, kk)``: midpoints ``(d, n)``, half-vectors ``(d, n)`` (0 at the ∞ entry), lengths
    ``|h|`` and errors ``(n,)`` (0 at the ∞ entry), with the operations of
    ``first_pass_pairs`` (and of ``LQGObstacle``'s first pass): ``ρ = length + error``."""
    pair, step = which
    k, b = kk[pair], bb[pair]
    (r_mid, r_half, r_err), (b_mid, b_half, b_err) = robot, ball
    N = r_half.shape[1]
    points = r_mid[:, step, k] - b_mid[:, step, b]
    chord = step < N
    s, kc, bc = step[chord], k[chord], b[chord]
    half = np.zeros_like(points)
    half[:, chord] = r_half[:, s, kc] - b_half[:, s, bc]
    length = np.zeros(step.size)
    length[chord] = np.sqrt(np.einsum("dn,dn->n", half[:, chord], half[:, chord]))
    err = np.zeros(step.size)
    err[chord] = r_err[s, kc] + b_err[s, bc]
    return points, half, length, err
