"""Lateral candidates: stepping aside from the guiding path for a robot in a team
(docs/method.md §9, "Stepping aside").

When the path candidates ahead are covered by a moving obstacle (a peer robot), the robot is
offered candidates offset perpendicular to its path, to the right of its direction of travel
(a convention every robot shares: two robots meeting head-on both step to their own right and
pass; several meeting at one point turn the same way round it). They are ranked by the
progress of their station along the path and tested with the very same ``furthest_free`` of
the same LQG-Obstacle as the path candidates, so the choice is certified exactly as a path
candidate is; the next cycle offers the path first again, so the robot returns to its path as
soon as the path ahead is free. Free of any simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import LQGObsError
from .selection import Selection, blocked_selection, stop_point

#: Lateral offsets tried by default, in robot radii to the right of the path.
DEFAULT_WIDTHS_IN_RADII = (2.0, 4.0, 6.0, 8.0, 12.0, 16.0)
#: At most this many stations (path candidates) carry lateral candidates each cycle; more are
#: thinned evenly (the furthest always kept), which bounds the cycle's cost.
MAX_STATIONS = 24
#: ``select_or_step_aside`` tests this many of the last offered path candidates first.
PATH_HEAD = 24


@dataclass(frozen=True)
class LateralOptions:
    """How a robot steps aside (module doc); every option keyword-only.

    ``widths`` (m, > 0): offsets perpendicular to the path tried at each station; None:
    ``DEFAULT_WIDTHS_IN_RADII`` times the robot's radius. ``side``: +1 to the right of travel,
    −1 to the left (every robot of a team must share it). ``min_gain`` (m of arc length, ≥ 0;
    None: two candidate spacings): a lateral candidate is taken only when its station lies at
    least this much further along the path than the path's own choice (or than the robot's
    projection on the path, when no path candidate is free). ``max_stations``: stations per
    cycle (``MAX_STATIONS``).
    """

    widths: tuple | None = None
    side: int = 1
    min_gain: float | None = None
    max_stations: int = MAX_STATIONS

    def __post_init__(self):
        if self.side not in (1, -1):
            raise LQGObsError(f"side must be +1 (right) or -1 (left), got {self.side!r}")
        if self.widths is not None:
            widths = tuple(float(w) for w in self.widths)
            if not widths or not all(np.isfinite(w) and w > 0 for w in widths):
                raise LQGObsError(f"lateral widths must be finite and > 0 m, got {self.widths!r}")
            object.__setattr__(self, "widths", widths)
        if self.min_gain is not None and not (
            np.isfinite(float(self.min_gain)) and float(self.min_gain) >= 0
        ):
            raise LQGObsError(f"min_gain must be >= 0 m, got {self.min_gain!r}")
        if int(self.max_stations) < 1:
            raise LQGObsError(f"max_stations must be >= 1, got {self.max_stations!r}")

    def resolved_widths(self, radius: float) -> np.ndarray:
        """The offsets (w,) m for a robot of ``radius`` m, ascending."""
        if self.widths is not None:
            return np.sort(np.asarray(self.widths, dtype=float))
        return float(radius) * np.asarray(DEFAULT_WIDTHS_IN_RADII, dtype=float)

    def resolved_gain(self, spacing: float) -> float:
        """``min_gain`` (m) for a path of candidate ``spacing`` m."""
        return 2.0 * float(spacing) if self.min_gain is None else float(self.min_gain)


def right_normals(tangents) -> np.ndarray:
    """Unit vectors (k, d) to the right of the unit ``tangents`` (k, d), d = 2 or 3: in 2-D
    the tangent turned by −90°; in 3-D the horizontal ``t × e_z`` normalised (z up). Rows where
    the tangent is vertical (no horizontal right) are zero."""
    t = np.asarray(tangents, dtype=float)
    out = np.zeros_like(t)
    out[:, 0], out[:, 1] = t[:, 1], -t[:, 0]
    norm = np.linalg.norm(out, axis=1)
    ok = norm > 1e-9
    out[ok] /= norm[ok, None]
    out[~ok] = 0.0
    return out


def thin(indices, count: int) -> np.ndarray:
    """At most ``count`` of ``indices`` (ascending), evenly spread, the last always kept."""
    indices = np.asarray(indices)
    if indices.size <= count:
        return indices
    pick = np.round(np.linspace(indices.size - 1, 0, count)).astype(int)[::-1]
    return indices[np.unique(pick)]


def lateral_candidates(path, stations, widths, side: int = 1):
    """The lateral candidates of ``path`` (``selection.GuidingPath``) at the path candidate
    indices ``stations`` (s,), ascending, for offsets ``widths`` (w,) m, ascending.

    Returns ``(targets (m, d), station (m,), width (m,))``, ordered by increasing preference:
    by station (further along is better), then by width descending (at one station the least
    offset is best), so that the *last* free one is the choice (``furthest_free``). Stations
    where the path is vertical (3-D) carry none."""
    stations = np.asarray(stations, dtype=int)
    widths = np.asarray(widths, dtype=float)
    normal = right_normals(path.tangents[stations]) * float(side)
    keep = np.linalg.norm(normal, axis=1) > 0
    stations, normal = stations[keep], normal[keep]
    w_desc = widths[::-1]
    base = path.candidates[stations]  # (s, d)
    targets = base[:, None, :] + w_desc[None, :, None] * normal[:, None, :]  # (s, w, d)
    d = base.shape[1]
    return (
        targets.reshape(-1, d),
        np.repeat(stations, w_desc.size),
        np.tile(w_desc, stations.size),
    )


def step_aside(obstacle, unhindered, x_lin, path, offered, path_index, here_index, options, *,
               radius: float, reach: UnhinderedReach | None = None):  # fmt: skip
    """The lateral choice of one cycle, or None (module doc).

    ``obstacle``: the cycle's whole LQG-Obstacle (static, moving, peers, control); its
    ``furthest_free`` certifies the choice. ``unhindered``: the same without the moving
    obstacles; ``x_lin`` (n,) the estimate in its coordinates. ``offered``: the path
    candidate indices (ascending) offered this cycle; ``path_index``: the path's own choice
    (−1: none free); ``here_index``: the offered candidate nearest the robot. ``radius`` (m):
    the robot's.

    Lateral candidates are tried only when the moving obstacles cost the path choice at least
    ``min_gain`` of progress (the furthest offered candidate free of ``unhindered`` lies that
    much beyond the path's choice), at stations strictly beyond the reference (the path's
    choice, else the robot's projection) and not beyond that unhindered choice. Returns
    ``(target (d,), station index, width m)`` of the last free lateral candidate, if its
    station is at least ``min_gain`` further along than the reference; else None. ``reach``:
    the cycle's ``UnhinderedReach`` of ``unhindered`` (None: a new one).
    """
    ref = path_index if path_index >= 0 else here_index
    if reach is None:
        reach = UnhinderedReach(unhindered, x_lin, path, offered)
    offer = lateral_offer(reach, path, offered, ref, options, radius=radius)
    if offer is None:
        return None
    return lateral_pick(offer, obstacle.furthest_free(x_lin, offer[0]), path, ref, options)


class UnhinderedReach:
    """The furthest offered path candidate free of the obstacle without the moving ones
    (``unhindered.furthest_free`` of the offered candidates, as a path index; −1: none),
    computed on the first call and kept: a cycle may ask for it at two references."""

    def __init__(self, unhindered, x_lin, path, offered):
        self._args = (unhindered, x_lin, path, offered)
        self._value: int | None = None

    def __call__(self) -> int:
        if self._value is None:
            unhindered, x_lin, path, offered = self._args
            free = unhindered.furthest_free(x_lin, path.candidates[offered])
            self._value = int(offered[free]) if free >= 0 else -1
        return self._value


def lateral_offer(reach: UnhinderedReach, path, offered, ref, options, *, radius: float):
    """The lateral candidates ``(targets (m, d), station (m,), width (m,))`` that
    ``step_aside`` tries for the reference path candidate ``ref`` (an index of ``path``), or
    None when it tries none (nothing to gain, or no hindrance by a moving obstacle);
    ``reach`` is asked only when there is something to gain."""
    arc = path.arc_length
    gain = options.resolved_gain(path.spacing)
    if arc[offered[-1]] < arc[ref] + gain:
        return None  # no offered candidate lies far enough beyond: nothing to gain
    reach = reach()
    if reach < 0:
        return None
    if arc[reach] < arc[ref] + gain:
        return None  # not hindered by a moving obstacle
    stations = offered[(arc[offered] > arc[ref]) & (arc[offered] <= arc[reach])]
    stations = thin(stations, options.max_stations)
    if stations.size == 0:
        return None
    offer = lateral_candidates(path, stations, options.resolved_widths(radius), options.side)
    return offer if offer[0].shape[0] else None


def lateral_pick(offer, k: int, path, ref: int, options):
    """``step_aside``'s answer from ``lateral_offer``'s ``offer`` and the index ``k`` of its
    last free target (−1: none): that target, its station and width, if the station lies at
    least ``min_gain`` beyond the reference ``ref``; else None."""
    targets, station, width = offer
    arc = path.arc_length
    if k < 0 or arc[station[k]] < arc[ref] + options.resolved_gain(path.spacing):
        return None
    return targets[k].copy(), int(station[k]), float(width[k])


def select_or_step_aside(obstacle, unhindered, x_lin, path, offered, here_index, last_target,
                         options, *, radius: float) -> Selection:  # fmt: skip
    """``selection.select_target`` on the offered path candidates, then ``step_aside``: the
    same choice, with fewer membership tests in a crowded cycle. ``path``: the
    ``GuidingPath``; ``offered``, ``here_index`` (path indices) and the rest as for
    ``step_aside``; ``last_target`` (d,) the held target. The returned ``Selection``'s
    ``index`` is a path index (−1: none), its ``key`` the default.

    The last ``PATH_HEAD`` path candidates are tested first, where the free stretch usually
    ends. When none of them is free, one call tests the other path candidates, the held
    target, the stop point and the last ``PATH_HEAD`` lateral candidates a blocked cycle
    would offer; a second one tests the other lateral candidates if the cycle is blocked and
    none of those is free. ``select_target`` and ``step_aside`` would have asked two calls
    more. If a path candidate turns out free, the speculative part (a few targets) is dropped
    and ``step_aside`` runs as usual, reusing the reach free of the moving obstacles
    (``UnhinderedReach``) found for it. A blocked cycle that steps aside skips the least-risk
    fallback it would have discarded. The order of the calls never changes the choice.
    """
    cands = path.candidates[offered]
    head = max(0, cands.shape[0] - PATH_HEAD)
    index = obstacle.furthest_free(x_lin, cands[head:])
    index = head + index if index >= 0 else -1
    reach = UnhinderedReach(unhindered, x_lin, path, offered)
    if index < 0:
        last = np.asarray(last_target, dtype=float)
        here = stop_point(obstacle, x_lin)
        offer = lateral_offer(reach, path, offered, here_index, options, radius=radius)
        lateral = np.empty((0, cands.shape[1])) if offer is None else offer[0]
        tail = max(0, lateral.shape[0] - PATH_HEAD)
        inside = obstacle.contains(x_lin, np.vstack([cands[:head], last, here, lateral[tail:]]))
        free = np.flatnonzero(~inside[:head])
        if free.size:
            index = int(free[-1])
        else:
            free = tail + np.flatnonzero(~inside[head + 2 :])
            if free.size == 0 and tail > 0:
                free = np.flatnonzero(~obstacle.contains(x_lin, lateral[:tail]))
            if offer is not None:
                k = int(free[-1]) if free.size else -1
                aside = lateral_pick(offer, k, path, here_index, options)
                if aside is not None:
                    return Selection(aside[0], aside[1], False, "", lateral=aside[2])
            return blocked_selection(obstacle, x_lin, cands, last, here, inside[head : head + 2])
    path_index = int(offered[index])
    aside = step_aside(
        obstacle, unhindered, x_lin, path, offered, path_index, here_index, options,
        radius=radius, reach=reach,
    )  # fmt: skip
    if aside is None:
        return Selection(cands[index].copy(), path_index, False)
    return Selection(aside[0], aside[1], False, "", lateral=aside[2])
