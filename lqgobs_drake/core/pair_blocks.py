"""The first pass of a ball group's between-samples test in blocks of time steps
(docs/method.md §9, "Many peers").

A ``core.ball_group.BallGroup`` tests (ball, target) pairs: the relative chords
``μ(·, c) − μ_b`` at the P = N + 1 steps of the between-samples test (N chords and the ∞
entry) against one ball at the origin. In a crowded cycle most pairs come within the test's
reach at some time, but only at a few of their steps: a peer passes by. So the steps are cut
into blocks of ``BLOCK_STEPS`` (the ∞ entry a block of its own), and a block of a pair is
tested only when it can matter:

* over a block, the robot's midpoints for target c lie in a box, and so do ball b's; the
  relative points lie in their difference box, whose distance to the ball bounds every
  step's ``d_E`` from below;
* every step's relative radius ``ρ`` (half chord plus error) is at most the robot's largest in
  the block plus the ball's (triangle inequality);
* a step matters only when ``d_E < max(c_hi + ρ, cond ρ + r_lo)`` (it is flagged, or
  undecided by the Euclidean bracket); with the block's largest ``cond``, ``c_hi`` and
  ``r_lo`` the bound decides the whole block.

The kept blocks get the very operations of ``LQGObstacle``'s first pass, element by element
(the same differences, sums in the same order, the same comparisons), so the flags and the
targets found inside are the same; the refinement then runs unchanged on the flagged steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .obstacle import _BetweenPass
from .pairs import _ball_euclidean

__all__ = [
    "BLOCK_STEPS",
    "BlockLayout",
    "BlockedChords",
    "block_layout",
    "blocked_chords",
    "blocked_first_pass",
    "kept_blocks",
]

#: Steps per block (the last block of chords may be shorter; the ∞ entry is a block alone).
BLOCK_STEPS = 16
#: Relative margin by which the block bound keeps more than it must (its box arithmetic
#: rounds otherwise than the per-step distances).
_MARGIN = 1e-9


@dataclass(frozen=True)
class BlockLayout:
    """The blocks of a between-samples test of N chords: ``starts`` (nb,) the first step of
    each (the last one is N, the ∞ entry); ``steps`` (nb, L) the steps of each, padded with
    P = N + 1 (a step that is never near); per step, with the pad last (P + 1,): the test's
    ``c_hi``, ``cond``, ``r_lo``, ``s_max`` and metric index ``midx``; per block (nb,):
    ``slope`` and ``const`` with ``d_E ≥ slope ρ + const`` certifying every step of it."""

    starts: np.ndarray
    steps: np.ndarray
    c_hi: np.ndarray
    cond: np.ndarray
    r_lo: np.ndarray
    s_max: np.ndarray
    midx: np.ndarray
    slope: np.ndarray
    const: np.ndarray


def block_layout(test) -> BlockLayout:
    """The ``BlockLayout`` of the between-samples ``LQGObstacle`` ``test`` (ellipsoid bound,
    p < 1), memoised on it."""
    found = vars(test).get("_block_layout")
    if found is not None:
        return found
    N = test.tables.num_times - 2
    P = N + 1
    starts = np.append(np.arange(0, N, BLOCK_STEPS), N)
    ends = np.append(starts[1:], P)
    steps = np.full((starts.size, BLOCK_STEPS), P, dtype=np.intp)
    for b, (s, e) in enumerate(zip(starts, ends, strict=True)):
        steps[b, : e - s] = np.arange(s, e)

    def padded(values):  # (P,) + a finite pad (a pad's distance is ∞: it never passes)
        values = np.asarray(values).reshape(-1)
        return np.append(values, values[0])

    c_hi, cond, r_lo, s_max = (
        padded(a) for a in (test._first_c_hi, test._first_cond, test._first_r_lo, test._first_s_max)
    )
    found = BlockLayout(
        starts=starts,
        steps=steps,
        c_hi=c_hi,
        cond=cond,
        r_lo=r_lo,
        s_max=s_max,
        midx=padded(test._first_midx),
        slope=np.maximum(cond, 1.0)[steps].max(axis=1),
        const=np.maximum(c_hi, r_lo)[steps].max(axis=1),
    )
    vars(test)["_block_layout"] = found
    return found


@dataclass(frozen=True)
class BlockedChords:
    """Chords (of the robot per target, or of the balls) laid out per column and block, each
    block's steps contiguous: midpoints ``mid`` and half-vectors ``half`` (c, nb, d, L) m,
    errors ``err`` (c, nb, L) m (a pad's midpoint is NaN, never near; its chord 0, as the ∞
    entry's); each block's box ``lo``, ``hi`` (c, nb, d) of the midpoints and largest radius
    ``rho`` (c, nb) (half length plus error)."""

    mid: np.ndarray
    half: np.ndarray
    err: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    rho: np.ndarray


def blocked_chords(layout: BlockLayout, mid, half, err, rho) -> BlockedChords:
    """``BlockedChords`` of midpoints ``mid`` (d, N + 1, c) (the ∞ entry last), half-vectors
    ``half`` (d, N, c), errors ``err`` (N, c) and radii ``rho`` (N, c) (half length plus
    error), in m."""
    d, P, c = mid.shape
    N = P - 1
    nb, L = layout.steps.shape
    full = N // L  # the blocks of L chords
    blocked_mid = np.full((c, nb, d, L), np.nan)
    blocked_half = np.zeros((c, nb, d, L))
    blocked_err = np.zeros((c, nb, L))
    for out, values in ((blocked_mid, mid[:, :N]), (blocked_half, half)):
        out[:, :full] = values[:, : full * L].reshape(d, full, L, c).transpose(3, 1, 0, 2)
        out[:, full : nb - 1, :, : N - full * L] = values[:, full * L :, None].transpose(3, 2, 0, 1)
    blocked_err[:, :full] = err[: full * L].reshape(full, L, c).transpose(2, 0, 1)
    blocked_err[:, full : nb - 1, : N - full * L] = err[full * L :, None].transpose(2, 1, 0)
    blocked_mid[:, -1, :, 0] = mid[:, N].T  # the ∞ entry
    rho = np.concatenate([rho, np.zeros((1, c))])[None]
    return BlockedChords(
        blocked_mid,
        blocked_half,
        blocked_err,
        _per_block(np.min, mid).transpose(2, 1, 0),  # (c, nb, d)
        _per_block(np.max, mid).transpose(2, 1, 0),
        _per_block(np.max, rho)[0].T,  # (c, nb)
    )


def _per_block(reduce, values) -> np.ndarray:
    """``reduce`` (``np.min`` or ``np.max``) of ``values`` (d, N + 1, c) over each block of
    steps (``block_layout``'s: ``BLOCK_STEPS`` chords each, the ∞ entry last): (d, nb, c);
    the full blocks of chords in one reshape, the shorter last one and the ∞ entry apart."""
    d, P, c = values.shape
    N = P - 1
    full = N // BLOCK_STEPS * BLOCK_STEPS
    parts = [reduce(values[:, :full].reshape(d, -1, BLOCK_STEPS, c), axis=2)]
    if full < N:
        parts.append(reduce(values[:, full:N], axis=1, keepdims=True))
    parts.append(values[:, N:])
    return np.concatenate(parts, axis=1)


def kept_blocks(layout: BlockLayout, robot: BlockedChords, ball: BlockedChords, bb, kk,
                radius: float):  # fmt: skip
    """The (pair, block) couples that can matter, as ``(pair (n,), block (n,))``: ``robot``
    holds the robot's chords per target, ``ball`` the balls', ``(bb, kk)`` (m,) are the
    pairs (ball, target) and ``radius`` (m) the test's ball (module doc)."""
    below = robot.lo[kk] - ball.hi[bb]  # (m, nb, d): the relative points' box
    above = ball.lo[bb] - robot.hi[kk]
    gap = np.maximum(np.maximum(below, above), 0.0)
    dist = np.sqrt(np.einsum("mbd,mbd->mb", gap, gap)) - radius  # ≤ d_E at every step
    rho = robot.rho[kk] + ball.rho[bb]  # ≥ ρ at every step
    reach = layout.slope * rho + layout.const
    return np.nonzero(dist < reach * (1.0 + _MARGIN) + _MARGIN)


def blocked_first_pass(test, layout: BlockLayout, robot: BlockedChords, ball: BlockedChords,
                       bb, kk, pair, block) -> _BetweenPass:  # fmt: skip
    """``LQGObstacle._between_first_values`` of the pairs ``(bb, kk)`` (m,) (ball, target)
    on their kept blocks ``(pair, block)`` (``kept_blocks``): the same ``_BetweenPass``
    (inside per pair, flagged steps and owners) for ``test._between_refine``; its chord
    arrays hold the flagged steps' values only, and ``near`` keeps every pair."""
    m = bb.size
    N = layout.starts[-1]  # the ∞ entry's step; N + 1 pads
    steps = layout.steps[block]  # (n, L)
    ca, cb = kk[pair], bb[pair]
    points = robot.mid[ca, block] - ball.mid[cb, block]  # (n, d, L)
    half = robot.half[ca, block] - ball.half[cb, block]
    err = robot.err[ca, block] + ball.err[cb, block]  # (n, L)
    length = np.sqrt(np.einsum("ndl,ndl->nl", half, half))
    rho = length + err
    length *= 2.0  # the chords' lengths
    radius = test._arrays.radius[0]
    d_e = _ball_euclidean(np.ascontiguousarray(points.transpose(1, 0, 2)), radius)  # (n, L)
    c_hi = layout.c_hi[steps]
    inside = np.zeros(m, dtype=bool)
    inside[pair[(d_e < c_hi).any(axis=1)]] = True
    maybe = d_e < c_hi + rho
    und = (d_e < layout.cond[steps] * rho + layout.r_lo[steps]) & ~maybe
    ii, ll = (und & ~inside[pair][:, None]).nonzero()
    if ii.size:
        thr = test.radius + rho[ii, ll] * layout.s_max[steps[ii, ll]]
        lower, upper = test._pair_tube_bounds(
            np.zeros(ii.size, dtype=np.intp), points[ii, :, ll].T, layout.midx[steps[ii, ll]],
            thr,
        )  # fmt: skip
        flag = lower < thr
        maybe[ii[flag], ll[flag]] = True
        inside[pair[ii[upper < test.radius]]] = True
    ii, ll = (maybe & ~inside[pair][:, None]).nonzero()
    step, owner = steps[ii, ll], pair[ii]
    at_infinity = step == N  # ρ = 0 there: a flagged ∞ entry is inside, as in the test
    inside[owner[at_infinity]] = True
    keep = ~at_infinity & ~inside[owner]
    ii, ll, step, owner = ii[keep], ll[keep], step[keep], owner[keep]
    d = points.shape[1]
    full_points = np.empty((d, N + 1, m))
    full_half = np.empty((d, N, m))
    full_length = np.empty((N, m))
    full_err = np.empty((N, m))
    full_points[:, step, owner] = points[ii, :, ll].T
    full_half[:, step, owner] = half[ii, :, ll].T
    full_length[step, owner] = length[ii, ll]
    full_err[step, owner] = err[ii, ll]
    near = (np.zeros(1, dtype=np.intp), [np.ones((1, m), dtype=bool)])
    return _BetweenPass(inside, step, owner, full_points, full_half, full_length, full_err, near)
