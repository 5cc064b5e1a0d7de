"""Peers culled by reach before any per-pair work, and the team's broadcasts read as arrays
(docs/method.md §9, "Many peers").

A robot of a team tests every other robot b as an uncertain moving ball
(``core.moving.moving.peer_balls``), in one ``core.moving.ball_group.BallGroup`` per model and
radius. For a call's k targets the group tests the pairs (ball b, target c) whose relative
points can come within its test's reach, and leaves out the others, which its test would leave
free (the culling of docs/method.md §4, "Culling far primitives"). It keeps pair (b, c) when the
box

    Q_bc = [lo_c − hi_b − g_bc, hi_c − lo_b + g_bc],   g_bc = (ρ_b + ρ_c) (1 + κ)

comes within the reach R_b of the test ball's box T (``BallGroup._near_pairs``; the compiled
``core.kernels.pair_kernel.near_first_pass`` does the same): ``[lo_c, hi_c]`` the box of the
robot's relative points for target c (the chords' midpoints and the ∞ mean; on the grid alone
the means), ``[lo_b, hi_b]`` the box of ball b's centre at the same instants, ``ρ_c`` and
``ρ_b`` their largest chord half-length plus error (0 on the grid alone), κ the test's condition
ratio, R_b the reach of ball b's slot.

``near_balls`` bounds this once per ball, for all the targets together: with ``[lo, hi]`` the
box of every target's points (it holds each ``[lo_c, hi_c]``) and ``ρ = max_c ρ_c``, the box

    Q_b = [lo − hi_b − g_b, hi − lo_b + g_b],   g_b = (ρ_b + ρ) (1 + κ) ≥ g_bc,

holds every ``Q_bc``, so its distance to T is at most each pair's. A ball whose ``Q_b`` lies
farther than R_b from T (with a relative and absolute margin ``PEER_CULL_RTOL`` for the
round-off of computing the same sums in another order) is one the group's own culling drops
for every target: it is left out before any pair is formed. The compiled pass
(``core.kernels.pair_kernel.near_first_pass``) draws the same box per ball with the same
operations as its pairs' boxes; rounding is monotone, so there the bound holds for the computed
numbers as well. The others' pairs are formed in
the same order (ball by ball, then target by target) with the same arithmetic, so the group's
answers are unchanged to the bit. Each ball keeps its share of p (the risk split does not look
at where the peers are), and the risks (``BallGroup.risk``, ``risk_bounds``) see every ball.

``broadcast_groups`` reads the ``"peers"`` vector of a selector (each peer's estimate, target,
holding flag and wished target in turn) into arrays, one slicing per layout (n, d) of peers
instead of one per peer; ``cell_tables`` looks the peers' loop cells up once per model where
the model has a single linear loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...errors import LQGObsError
from ..geometry.broadphase import box_distance

__all__ = ["PEER_CULL_RTOL", "BroadcastGroup", "broadcast_groups", "cell_tables", "near_balls"]

#: Relative (and absolute, m) margin of ``near_balls`` over the group's own culling, for the
#: round-off of its boxes and growths.
PEER_CULL_RTOL = 1e-9


def near_balls(points_lo, points_hi, points_grow: float, ball_lo, ball_hi, ball_grow, test_lo,
               test_hi, reach) -> np.ndarray:  # fmt: skip
    """Indices (ascending) of the balls whose pairs with some target may lie within reach
    (module doc): ``points_lo``, ``points_hi`` (d,) m the box of every target's relative
    points, ``points_grow`` (m) their largest growth ``ρ (1 + κ)``; ``ball_lo``, ``ball_hi``
    (d, B) m each ball's box of centres and ``ball_grow`` (B,) m its growth ``ρ_b (1 + κ)``;
    ``test_lo``, ``test_hi`` (d,) m the test ball's box and ``reach`` (B,) m each ball's."""
    points_lo = np.asarray(points_lo, dtype=float)[:, None]
    points_hi = np.asarray(points_hi, dtype=float)[:, None]
    grow = np.asarray(ball_grow, dtype=float) + float(points_grow)  # (B,)
    rel_lo = points_lo - ball_hi - grow
    rel_hi = points_hi - ball_lo + grow
    lo = np.asarray(test_lo, dtype=float)[:, None]
    hi = np.asarray(test_hi, dtype=float)[:, None]
    gap = box_distance(lo, hi, rel_lo, rel_hi, axis=0)  # (B,)
    limit = (np.asarray(reach, dtype=float) + PEER_CULL_RTOL) * (1.0 + PEER_CULL_RTOL)
    return np.flatnonzero(gap <= limit)


@dataclass(frozen=True, eq=False)
class BroadcastGroup:
    """The broadcasts of the peers ``index`` (B,) (positions in the selector's list of peers,
    ascending) of one layout: estimates ``x_hats`` (B, n), targets ``targets`` (B, d) m,
    holding flags ``holding`` (B,) bool and wished targets ``wishes`` (B, d) m."""

    index: np.ndarray
    x_hats: np.ndarray
    targets: np.ndarray
    holding: np.ndarray
    wishes: np.ndarray


def broadcast_groups(layouts: Sequence[tuple[int, int]], values) -> list[BroadcastGroup]:
    """The ``"peers"`` vector ``values`` (Σ (2 d_b + n_b + 1) entries: each peer's estimate
    (n_b), target (d_b), holding flag (1: 1.0 while it holds its goal) and wished target
    (d_b) in turn) as one ``BroadcastGroup`` per layout ``(n, d)`` of ``layouts`` (one per
    peer), in order of first appearance."""
    values = np.asarray(values, dtype=float).reshape(-1)
    layouts = [(int(n), int(d)) for n, d in layouts]
    sizes = np.array([n + 2 * d + 1 for n, d in layouts], dtype=np.intp)
    if int(sizes.sum()) != values.size:
        raise LQGObsError(
            f"peers input must have {int(sizes.sum())} entries for {len(layouts)} peers, "
            f"got {values.size}"
        )
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
    members: dict = {}
    for i, layout in enumerate(layouts):
        members.setdefault(layout, []).append(i)
    out = []
    for (n, d), idx in members.items():
        index = np.array(idx, dtype=np.intp)
        base = starts[index][:, None]
        out.append(
            BroadcastGroup(
                index=index,
                x_hats=values[base + np.arange(n)],
                targets=values[base + n + np.arange(d)],
                holding=values[base[:, 0] + n + d] > 0.5,
                wishes=values[base + n + d + 1 + np.arange(d)],
            )
        )
    return out


def cell_tables(models, x_hats) -> list:
    """The prediction tables of each robot model of ``models`` at its estimate (row of
    ``x_hats`` (B, n)): ``cell_at`` once per model with a single linear loop
    (``linearization_size`` 0, its cell the same at every estimate), else once per robot."""
    fixed: dict = {}
    out = []
    for model, x_hat in zip(models, x_hats, strict=True):
        if getattr(model, "linearization_size", 1) != 0:
            out.append(model.cell_at(x_hat).tables)
            continue
        found = fixed.get(id(model))
        if found is None:
            found = fixed[id(model)] = model.cell_at(x_hat).tables
        out.append(found)
    return out
