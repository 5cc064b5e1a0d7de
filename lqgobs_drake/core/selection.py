"""Target selection along a guiding path (docs/method.md §5), free of any simulation.

``GuidingPath`` samples candidate targets along a polyline; ``select_target`` picks the one
furthest along that lies outside the LQG-Obstacle, and when none does, falls back to a safe
choice and says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LQGObsError

#: Most candidate targets a guiding path may have (length / spacing).
MAX_CANDIDATES = 100_000


class GuidingPath:
    """A polyline through free space, ``points`` (w, d), sampled every ``spacing`` m.

    ``candidates`` (k, d) are ordered from the first point to the last (the goal, always
    included); ``arc_length`` (k,) is each candidate's distance along the path (m).
    """

    def __init__(self, points, spacing: float = 0.05):
        try:
            pts = np.asarray(points, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(
                f"guiding path points must be a list of 2-D or 3-D points, got {points!r}"
            ) from exc
        if pts.ndim != 2 or pts.shape[0] == 0:
            raise LQGObsError("the guiding path is empty: give at least one point")
        if pts.shape[1] not in (2, 3) or not np.all(np.isfinite(pts)):
            raise LQGObsError(
                f"guiding path points must be finite 2-D or 3-D, got shape {pts.shape}"
            )
        try:
            spacing = float(spacing)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(f"candidate spacing must be a number, got {spacing!r}") from exc
        if not (np.isfinite(spacing) and spacing > 0):
            raise LQGObsError(f"candidate spacing must be > 0, got {spacing!r}")
        self.points = pts
        self.spacing = spacing
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(cum[-1])
        if not np.isfinite(self.length) or self.length / spacing > MAX_CANDIDATES:
            raise LQGObsError(
                f"the guiding path ({self.length:.6g} m) at spacing {spacing:g} m would give more "
                f"than {MAX_CANDIDATES} candidates: use a larger spacing"
            )
        s = np.arange(0.0, self.length, spacing)
        s = np.append(s, self.length) if self.length > 0 else np.zeros(1)
        s = s[np.concatenate([np.diff(s) > 1e-9, [True]])]
        if seg.size == 0:
            cand = np.repeat(pts[:1], s.size, axis=0)
        else:
            idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, seg.size - 1)
            frac = np.where(seg[idx] > 0, (s - cum[idx]) / np.where(seg[idx] > 0, seg[idx], 1), 0)
            cand = pts[idx] + frac[:, None] * (pts[idx + 1] - pts[idx])
            cand[-1] = pts[-1]  # the goal exactly, not up to round-off
        self.candidates = cand
        self.arc_length = s

    @property
    def goal(self) -> np.ndarray:
        """The path's last point (d,)."""
        return self.points[-1]


@dataclass(frozen=True)
class Selection:
    """The outcome of one selection: ``target`` (d,), the candidate ``index`` (−1 when no
    path candidate was free), ``blocked`` (no path candidate was free) and ``fallback`` (what
    was chosen then: ``"last_target"``, ``"stop"``, ``"none_free"``, or ``"overrun"`` for a
    late result that was discarded); ``key``: the loop cell the selection used (``()`` for a
    single linear model; None: keep the held one)."""

    target: np.ndarray
    index: int
    blocked: bool
    fallback: str = ""
    key: tuple | None = ()


def select_target(obstacle, path, x_hat, last_target) -> Selection:
    """Choose the candidate furthest along ``path`` outside ``obstacle``'s LQG-Obstacle.

    ``path``: a ``GuidingPath`` or its candidates (k, d), ordered towards the goal.

    When every path candidate is inside (a *blocked* cycle), the robot must still do
    something safe, in this order:

    1. ``"last_target"``: keep the target it holds if that is still outside the obstacle
       (the prediction behind it assumed it held forever, so holding it keeps the guarantee);
    2. ``"stop"``: else stop where it estimates it is (target ``C x̂``) if that is outside;
    3. ``"none_free"``: else keep the last target anyway (nothing certified is left; the
       held target was certified most recently).

    All three count as blocked (``status.blocked_cycles``). Degenerate scenarios end here: a
    guiding path through a wall, or a corridor narrower than the robot, leaves candidates
    before the obstruction free, so the robot stops short of it (not blocked); a path whose
    every candidate lies beyond an obstruction blocks every cycle and the robot holds its
    start (fallback 1). Neither collides; both report ``reached_goal: false``.
    """
    candidates = path.candidates if isinstance(path, GuidingPath) else np.asarray(path, float)
    index = obstacle.furthest_free(x_hat, candidates)
    if index >= 0:
        return Selection(candidates[index].copy(), index, False)
    last = np.asarray(last_target, dtype=float)
    here = obstacle.robot.closed_loop.model.C @ np.asarray(x_hat, dtype=float)
    inside = obstacle.contains(x_hat, np.vstack([last, here]))
    if not inside[0]:
        return Selection(last.copy(), -1, True, "last_target")
    if not inside[1]:
        return Selection(here, -1, True, "stop")
    return Selection(last.copy(), -1, True, "none_free")
