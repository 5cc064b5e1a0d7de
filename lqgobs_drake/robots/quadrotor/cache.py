"""Relinearisation with a cache: per position cell, the Kalman gain, tables and LQG-Obstacle.

The steady state nearest an estimate x̂ is hover at its position. A, B, V (hence the LQR gains)
are the same at every hover, and only the camera rows of H change with the position (see
``linearization``). The cache therefore quantises the position to a grid of ``cell_size``
(default 0.5 m): an estimate is linearised at hover over the nearest grid point (at most
``cell_size / 2`` per axis away), and per grid point it keeps the discrete Kalman gain, the
posterior covariance P⁺, the sampled-data prediction tables and an ``LQGObstacle`` that shares
them. What the quantisation costs is measured in ``tests/robots/test_quadrotor_model.py``.

A cell's ``closed_loop`` is a ``ClosedLoop`` whose ``K`` is the *discrete filter-form* gain and
``P`` the posterior covariance P⁺; its ``A_aug``/``B_aug``/``M_aug`` are the between-frame flow,
without the frame's update, so do not feed it to ``prediction.prediction_tables``: the cell's
own ``tables`` (``core.model.sampled_data``) are the right ones. The cache knows nothing of the
obstacles: the selector's policy builds the LQG-Obstacle of each cell for the world it sees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core.model.linear import ClosedLoop, LinearGaussianModel
from ...core.model.prediction import PredictionTables, discrete_step, flow_bounds
from ...core.model.sampled_data import (
    between_frames_generator,
    between_frames_step,
    sampled_data_tables,
)
from ...errors import ModelError
from ..base import MODEL_NOISE_FLOOR
from .linearization import (
    C_POSITION,
    QUADROTOR_Q,
    QUADROTOR_R,
    REGULARIZING_STATE_COST,
    X_TARGET,
    DiscreteKalman,
    HoverLinearization,
    HoverLQR,
    check_hover_model,
    hover_linearization_at,
    hover_lqr,
    kalman_from_discrete,
    linearize_hover,
)
from .params import QuadrotorParams

#: Default cell size of the linearisation grid, m.
DEFAULT_CELL_SIZE = 0.5


@dataclass
class LinearizedCell:
    """Everything the loop needs at one linearisation point (see module doc)."""

    key: tuple[int, int, int]
    linearization: HoverLinearization
    kalman: DiscreteKalman
    closed_loop: ClosedLoop
    tables: PredictionTables

    @property
    def position(self) -> np.ndarray:
        """The hover position (3,) this cell is linearised at, m."""
        return self.linearization.position

    @property
    def K(self) -> np.ndarray:
        """Filter-form Kalman gain (13, 13): x̂⁺ = x̂⁻ + K (z − h(x̂⁻))."""
        return self.kalman.K


class LinearizationCache:
    """Cells of the linearisation grid, built on first use (see module doc).

    ``noise_scale`` multiplies the noise stds of ``params``; ``cell_size`` (m) is the grid's;
    ``Q``, ``R``, ``regularization`` the LQR weights; ``horizon`` (s) of the tables (None:
    from the loop's slowest mode). ``hits`` and ``misses`` count ``cell`` calls. A cache is
    owned by its ``QuadrotorRobot``; share the robot to share its cells between runs.
    """

    def __init__(
        self,
        *,
        noise_scale: float = 1.0,
        params: QuadrotorParams | None = None,
        cell_size: float = DEFAULT_CELL_SIZE,
        Q=QUADROTOR_Q,
        R=QUADROTOR_R,
        regularization: float = REGULARIZING_STATE_COST,
        horizon: float | None = None,
    ):
        self.params = QuadrotorParams() if params is None else params
        try:
            scale = float(noise_scale)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"noise_scale must be a number, got {noise_scale!r}") from exc
        if not (np.isfinite(scale) and scale >= 0):
            raise ModelError(f"noise_scale must be finite and >= 0, got {noise_scale!r}")
        self.noise_scale = scale
        if not (np.isfinite(cell_size) and cell_size > 0):
            raise ModelError(f"cell_size must be > 0, got {cell_size!r}")
        self.cell_size = float(cell_size)
        self.frame_period = 1.0 / self.params.sample_rate
        self.horizon = horizon
        model_scale = max(scale, MODEL_NOISE_FLOOR)
        self.motion_noise = self.params.motion_noise_covariance(model_scale)  # (7, 7) density
        self.measurement_noise = self.params.measurement_noise_covariance(model_scale)  # per sample
        self._cells: dict[tuple[int, int, int], LinearizedCell] = {}
        self.hits = 0
        self.misses = 0
        # A, B do not depend on the hover position: one LQR design serves every cell.
        ref = linearize_hover([0.0, 0.0, 1.0], self.params)
        check_hover_model(ref)
        self.reference = ref
        self.lqr: HoverLQR = hover_lqr(ref.A, ref.B, Q=Q, R=R, regularization=regularization)
        # Neither the plant's discretisation nor the loop's flow between frames depends on H:
        # computed once, only the frame's update (K, H) is per cell.
        self.motion_density = ref.V @ self.motion_noise @ ref.V.T
        n = ref.A.shape[0]
        self.F, _, self.Qd = discrete_step(
            ref.A, np.zeros((n, 1)), self.motion_density, self.frame_period
        )
        self.flow = between_frames_step(
            ref.A, ref.B, self.motion_density, self.lqr.L, self.lqr.E, self.frame_period
        )
        # Nor do the flow's between-sample bounds (its sub-step, drift and chord bounds).
        self.flow_bounds = flow_bounds(
            between_frames_generator(ref.A, ref.B, self.motion_density, self.lqr.L, self.lqr.E),
            np.hstack([C_POSITION, np.zeros_like(C_POSITION)]),
            time_step=self.frame_period,
        )

    # -- keys --------------------------------------------------------------------------------
    def key(self, position) -> tuple[int, int, int]:
        """Grid key of the cell nearest ``position`` (3,)."""
        q = np.rint(np.asarray(position, dtype=float)[:3] / self.cell_size)
        return (int(q[0]), int(q[1]), int(q[2]))

    def key_position(self, key) -> np.ndarray:
        """The hover position (3,) of a cell key, m."""
        return np.asarray(key, dtype=float) * self.cell_size

    def keys(self) -> list:
        """Keys of the cells built so far."""
        return list(self._cells)

    def __len__(self) -> int:
        return len(self._cells)

    def cell_at(self, position) -> LinearizedCell:
        """The cell linearised nearest to ``position`` (3,)."""
        return self.cell(self.key(position))

    def cell(self, key) -> LinearizedCell:
        """The cell of ``key`` (3 ints), built on first use."""
        key = tuple(int(k) for k in key)
        found = self._cells.get(key)
        if found is not None:
            self.hits += 1
            return found
        self.misses += 1
        built = self._build(key)
        self._cells[key] = built
        return built

    def warm_along(self, points, *, step: float = 0.1, margin=0.0) -> int:
        """Build ahead of time the cells of a tube around a polyline ``points`` (w, 3), sampled
        every ``step`` m: every cell nearest a point within ``margin`` (m, a number or one per
        axis (3,)) of a sample, per axis. A run mostly stays near its guiding path, but cuts its
        corners; cells met outside the tube are built in the control cycle. Returns the number
        built."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        samples = [pts[:1]]
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            count = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
            samples.append(a + np.linspace(0.0, 1.0, count + 1)[1:, None] * (b - a))
        samples = np.vstack(samples)
        pad = np.broadcast_to(np.asarray(margin, dtype=float), (3,))
        if not (np.all(np.isfinite(pad)) and np.all(pad >= 0)):
            raise ModelError(f"warm margin must be finite and >= 0 m, got {margin!r}")
        lo = np.rint((samples - pad) / self.cell_size).astype(int)
        hi = np.rint((samples + pad) / self.cell_size).astype(int)
        keys: dict = {}
        for a, b in zip(lo, hi, strict=True):
            for i in range(a[0], b[0] + 1):
                for j in range(a[1], b[1] + 1):
                    for k in range(a[2], b[2] + 1):
                        keys[(i, j, k)] = None
        built = 0
        for key in keys:
            if key not in self._cells:
                self._cells[key] = self._build(key)
                built += 1
        return built

    # -- building ----------------------------------------------------------------------------
    def _build(self, key) -> LinearizedCell:
        # A, B, V are the reference's at every hover (linearization module doc); only H's
        # camera rows are new, so the controllability checked once on the reference holds.
        lin = hover_linearization_at(self.key_position(key), self.reference, self.params)
        check_hover_model(lin, controllability=False)
        density = self.motion_density
        Nd = lin.W @ self.measurement_noise @ lin.W.T
        name = f"quadrotor hover at {lin.position.tolist()}"
        kf = kalman_from_discrete(self.F, self.Qd, lin.H, Nd, self.frame_period, name=name)
        lqr = self.lqr
        tables = sampled_data_tables(
            lin.A,
            lin.B,
            density,
            lin.H,
            Nd,
            lqr.L,
            lqr.E,
            kf.K,
            kf.P_plus,
            C_POSITION,
            self.frame_period,
            horizon=self.horizon,
            flow=self.flow,
            bounds=self.flow_bounds,
        )
        model = LinearGaussianModel(
            A=lin.A,
            B=lin.B,
            C=C_POSITION,
            H=lin.H,
            motion_noise=density,
            # Spectral density equivalent to the per-sample covariance (for reference only).
            measurement_noise=Nd * self.frame_period,
            Q=lqr.Q,
            R=lqr.R,
            state_cost=lqr.Qx - C_POSITION.T @ lqr.Q @ C_POSITION,
            steady_state_map=(X_TARGET, np.zeros((lin.B.shape[1], 3))),
            name=name,
        )
        n = lin.A.shape[0]
        Z = np.zeros((n, n))
        BL, BE = lin.B @ lqr.L, lin.B @ lqr.E
        loop = ClosedLoop(
            model=model,
            L=lqr.L,
            E=lqr.E,
            S=lqr.S,
            K=kf.K,
            P=kf.P_plus,
            A_aug=np.block([[lin.A, -BL], [Z, lin.A - BL]]),
            B_aug=np.vstack([BE, BE]),
            M_aug=np.block([[density, Z], [Z, Z]]),
        )
        return LinearizedCell(key, lin, kf, loop, tables)
