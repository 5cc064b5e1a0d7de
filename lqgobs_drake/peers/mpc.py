"""Model-predictive control along the guiding path: the peers of the LQG-Obstacle selector.

Two peers share this code (``MpcSettings.chance``):

* ``mpc``: a linear MPC that tracks the guiding path and keeps its predicted positions outside
  the obstacles grown by the robot's radius, through one linearised tangent half-space per
  nearby obstacle and step (no tightening);
* ``cc-mpc``: the same with chance constraints in the style of Zhu & Alonso-Mora (RA-L 2019):
  each half-space is tightened by the closed form of a Gaussian chance constraint,
  ``Φ⁻¹(1 − δ) √(nᵀ Σ_k n)`` with ``δ = p``.

**Model.** The robot's linear model at the estimate (``cell_at(x̂).closed_loop.model``) in its
linear coordinates ``x = linear_coordinates(x̂)`` and ``u_lin = u − ū``, discretised exactly
with a zero-order hold over ``dt`` (``core.model.prediction.discrete_step``):
``x_{k+1} = A_d x_k + B_d u_k + w_k``, ``w_k ~ N(0, Q_d)`` (Van Loan, from the model's motion
noise density). For the planar robot that is the double integrator itself; for the quadrotor the
hover linearisation in ``x_lin = (p, v, r, w, φ − m g)``.

**Cost** (the LQR's weights, ``docs/method.md`` §1): over inputs ``u_0 … u_{H−1}``,

    Σ_{k=1}^{H−1} dt (x_k − x_k^r)ᵀ Q_x (x_k − x_k^r) + (x_H − x_H^r)ᵀ S (x_H − x_H^r)
        + Σ_{k=0}^{H−1} dt (u_k − u_k^r)ᵀ R (u_k − u_k^r)

with ``Q_x = CᵀQC`` (+ the model's extra state cost, the quadrotor's regularisation), ``S`` the
continuous LQR's Riccati solution (the stage cost is scaled by ``dt`` so that the sum
approximates the LQR's integral, whose cost-to-go S is), and ``(x_k^r, u_k^r) = (X_c r_k + X_v ṙ_k,
U_c r_k + U_v ṙ_k)`` the state and input that move the robot along the reference: the reference
point ``r_k`` is the guiding-path point at arc length ``min(s_0 + k v_ref dt, length)``, ``s_0``
the arc length of the path point nearest the estimated position (searched near the previous
``s_0`` when a previous plan is given), and ``ṙ_k = (r(s_k + v_ref dt) − r(s_k))/dt`` its velocity
(``v_ref`` along the path, 0 once the reference has reached the path's end). ``(X_c, U_c)`` is
the steady state at a configuration (``A X_c + B U_c = 0``, ``C X_c = I``) and ``(X_v, U_v)``
(``velocity_maps``) adds the motion: ``A X_v + B U_v = X_c``, ``C X_v = 0``, so that
``x^r(t) = X_c y(t) + X_v ẏ`` with ``y`` moving at a constant velocity solves ``ẋ = A x + B u``
with ``C x^r = y`` exactly (for the planar robot: position ``y`` and velocity ``ẏ``). Without
the velocity part every reference point would be a standstill and the terminal cost S would
ask the plan to stop at the horizon's end, so that the robot would crawl behind its reference.

**Stopping at the goal** (``stop_deceleration`` a, optional): the reference's speed is
``min(v_ref, √(2 a (length − s)))``, a braking profile that reaches 0 at the path's end
(``reference_arcs``); its acceleration r̈_k enters the reference through ``(X_a, U_a)``, the
same relation one derivative up (``A X_a + B U_a = X_v``, ``C X_a = 0``; for the planar robot
the input r̈ itself), so that the plan is asked to brake rather than penalised for it; and the
reference keeps its own clock: ``s_0`` is the previous cycle's ``s_1``, but no more than
``REFERENCE_LEAD`` ahead of the path point nearest the robot (anchored at the robot, a braking
reference would move on with an overshooting robot, or hold one that stops short).

**Constraints.** ``|u_lin,i| ≤ input_limit_i`` (box; one number for every component or one
per component). For each obstacle grown by the robot's radius
and each step ``k = 1 … H`` whose linearisation point ``q_k`` (the previous plan's position at
``k + 1``, the last repeated; on the first cycle the reference ``r_k``) lies within
``obstacle_radius`` of it: a ball of centre ``o`` and radius ``r_o`` gives
``n_kᵀ (p_k − o) − r_o ≥ τ_k`` with ``n_k = (q_k − o)/|q_k − o|``; a box gives
``n_kᵀ (p_k − b_k) ≥ τ_k`` with ``b_k`` its point nearest ``q_k`` and ``n_k`` the outward normal
there. Each half-space contains no point of its (convex) obstacle, wherever ``q_k`` is.
Moving obstacles (known motions and tracks, ``core.moving.MovingObstacle``) are predicted along
their motion: at step k the obstacle is where it will be at ``now + k dt`` (a track's mean), and
a track's predicted position covariance ``Σ_o,k`` is added to the robot's in the tightening.
``τ_k = Φ⁻¹(1 − p) √(n_kᵀ (Σ_k + Σ_o,k) n_k)`` for cc-mpc (the quantile floored at 0, so the
mean always stays outside, as the LQG-Obstacle at p = 1 does), 0 for mpc. ``Σ_k = C X_k Cᵀ`` is
the predicted position covariance in open loop: ``X_0 = P`` (the robot's steady-state estimation
error covariance, the quadrotor's posterior ``P⁺``), ``X_{k+1} = A_d X_k A_dᵀ + Q_d``, which
ignores the future measurements and is conservative. With a ``slack_weight`` ρ the half-spaces
are soft: ``n_kᵀ p_k + σ ≥ b``, ``σ ≥ 0``, at the cost ``ρ (σ + σ²)``, an exact penalty (a
feasible hard problem keeps σ = 0 once ρ exceeds its multipliers), so that the QP stays feasible
where the hard one is not; a cycle whose slack exceeds ``ACTIVE_TOLERANCE`` is reported
``softened``.

**Solve.** One convex QP in ``z = (u_0 … u_{H−1}, x_1 … x_H)`` with the dynamics as sparse
equality constraints (multiple shooting: the obstacle rows then touch one state each, which
keeps OSQP's factorisation sparse; condensing the states out made OSQP ~9× slower with 10
obstacles, 5.5 ms against 0.6 ms), built with Drake's ``MathematicalProgram`` (``AddQuadraticCost``,
``AddLinearEqualityConstraint``, ``AddBoundingBoxConstraint``, ``AddLinearConstraint``) and
solved by ``OsqpSolver`` (tolerances ``OSQP_TOLERANCE``; polishing off, since OSQP 1.0 prints a
line on every solve whose polish finds no active constraint; a solve that reaches
``OSQP_MAX_ITER`` iterations is solved again by Clarabel) or ``ClarabelSolver``. The
predicted positions are the inputs rolled out through the model; the first input is applied.
When the solver fails (infeasible constraints), the cycle **brakes**: the LQR's law towards
stopping where the robot is, ``u_lin = −L x + E C x`` (for the planar robot ``−√2 v``), scaled
down to the input limit, and reports ``feasible=False``.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import (
    ClarabelSolver,
    MathematicalProgram,
    OsqpSolver,
    SolutionResult,
    SolverOptions,
)
from scipy import sparse
from scipy.stats import norm

from ..core.geometry.broadphase import primitive_bounds
from ..core.geometry.shapes import Ball, Box
from ..core.model.prediction import discrete_step
from ..core.selection.selection import GuidingPath
from ..errors import LQGObsError

#: Solver names ``MpcSettings.solver`` accepts.
SOLVER_NAMES = ("osqp", "clarabel")
#: OSQP tolerances (absolute and relative) used by the peers.
OSQP_TOLERANCE = 1e-6
#: OSQP's iteration limit (its own default); a solve that reaches it is handed to Clarabel.
OSQP_MAX_ITER = 4000
#: A half-space counts as active when its slack is at most this (m).
ACTIVE_TOLERANCE = 1e-5
#: How many per-cell condensed models a controller memoises.
MODEL_MEMO_SIZE = 64
#: How far (m) a reference on its own clock (``MpcSettings.stop_deceleration``) may run ahead
#: of the path point nearest the robot.
REFERENCE_LEAD = 0.25
#: How far behind the previous cycle's arc length (m) the nearest path point is searched.
PATH_SEARCH_BACK = 0.5


def _solver_instance(name: str):
    """A Drake solver of ``name`` (``SOLVER_NAMES``)."""
    return OsqpSolver() if name == "osqp" else ClarabelSolver()


def solver_available(name: str) -> bool:
    """Whether ``name`` is one of ``SOLVER_NAMES`` and this Drake build has that solver
    (``OsqpSolver().available()``, ``ClarabelSolver().available()``)."""
    return name in SOLVER_NAMES and bool(_solver_instance(name).available())


@dataclass(frozen=True)
class MpcSettings:
    """Settings of an MPC peer (see the module doc).

    ``horizon`` H (steps, ≥ 1), ``dt`` (s, > 0), ``input_limit`` (bound on each
    ``|u_i − ū_i|``, robot units (m/s² for the planar robot): a number, or a tuple of one per
    input; None: unlimited), ``chance`` (True: cc-mpc, False: mpc),
    ``p`` (the per-obstacle, per-step collision probability δ of cc-mpc, in (0, 1]), ``solver``
    (``"osqp"`` or ``"clarabel"``, must be available), ``v_ref`` (m/s, > 0: speed of the
    reference along the path), ``obstacle_radius`` (m, ≥ 0: an obstacle is constrained at the
    steps whose linearisation point is this close to it), ``slack_weight`` ρ (per m, > 0:
    the obstacle half-spaces are soft, each with a slack σ ≥ 0 costing ρ (σ + σ²); None:
    hard), ``stop_deceleration`` a (m/s², > 0: the reference slows to a stop at the path's
    end, its speed ``min(v_ref, √(2 a (length − s)))``; None: it runs at ``v_ref`` up to
    the end and stops there at once).
    """

    horizon: int = 25
    dt: float = 1.0 / 30.0
    input_limit: float | tuple | None = None
    chance: bool = True
    p: float = 0.01
    solver: str = "osqp"
    v_ref: float = 1.0
    obstacle_radius: float = 1.5
    slack_weight: float | None = None
    stop_deceleration: float | None = None

    def __post_init__(self):
        h = self.horizon
        if isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1:
            raise LQGObsError(f"MPC horizon must be an integer >= 1, got {h!r}")
        object.__setattr__(self, "horizon", int(h))
        for name, lo, strict in (("dt", 0.0, True), ("v_ref", 0.0, True)):
            object.__setattr__(self, name, _number(getattr(self, name), name, lo, strict))
        object.__setattr__(
            self, "obstacle_radius", _number(self.obstacle_radius, "obstacle_radius", 0.0, False)
        )
        if isinstance(self.input_limit, (list, tuple, np.ndarray)):
            limits = tuple(_number(v, "input_limit", 0.0, True) for v in self.input_limit)
            object.__setattr__(self, "input_limit", limits)
        elif self.input_limit is not None:
            object.__setattr__(
                self, "input_limit", _number(self.input_limit, "input_limit", 0.0, True)
            )
        for name in ("slack_weight", "stop_deceleration"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _number(getattr(self, name), name, 0.0, True))
        if not isinstance(self.chance, (bool, np.bool_)):
            raise LQGObsError(f"MPC chance must be True or False, got {self.chance!r}")
        p = _number(self.p, "p", 0.0, True)
        if p > 1.0:
            raise LQGObsError(f"MPC p must be in (0, 1], got {self.p!r}")
        object.__setattr__(self, "p", p)
        if self.solver not in SOLVER_NAMES:
            raise LQGObsError(
                f"MPC solver must be one of {', '.join(SOLVER_NAMES)}, got {self.solver!r}"
            )
        if not _solver_instance(self.solver).available():
            raise LQGObsError(f"MPC solver {self.solver!r} is not available in this Drake build")

    @property
    def name(self) -> str:
        """``"cc-mpc"`` or ``"mpc"``."""
        return "cc-mpc" if self.chance else "mpc"

    @property
    def quantile(self) -> float:
        """``max(Φ⁻¹(1 − p), 0)`` for cc-mpc, 0 for mpc: the tightening per unit std."""
        return chance_quantile(self.p) if self.chance else 0.0


def _number(value, name: str, lo: float, strict: bool) -> float:
    try:
        val = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"MPC {name} must be a number, got {value!r}") from exc
    if not math.isfinite(val) or val < lo or (strict and val == lo):
        raise LQGObsError(
            f"MPC {name} must be finite and {'>' if strict else '>='} {lo:g}, got {value!r}"
        )
    return val


def chance_quantile(p: float) -> float:
    """``max(Φ⁻¹(1 − p), 0)``: the one-dimensional Gaussian quantile of a chance constraint
    ``P(nᵀ(q − o) < r) ≤ p`` (Zhu & Alonso-Mora, RA-L 2019), floored at 0 for p ≥ 0.5."""
    return max(float(norm.isf(p)), 0.0)


def chance_tightening(normal, covariance, p: float) -> float:
    """The chance constraint's closed form ``Φ⁻¹(1 − p) √(nᵀ Σ n)`` (m) for a unit normal
    ``normal`` (d,) and position covariance ``covariance`` (d, d) (m²)."""
    n = np.asarray(normal, dtype=float)
    return chance_quantile(p) * math.sqrt(max(float(n @ np.asarray(covariance) @ n), 0.0))


@dataclass(frozen=True)
class HalfSpaces:
    """The linearised obstacle constraints ``normals[i]ᵀ p_{steps[i]} ≥ bounds[i]`` on the
    predicted positions: ``steps`` (c,) in 1 … H, ``obstacles`` (c,) (indices in the world),
    ``normals`` (c, d) (unit), ``bounds`` (c,) (m) including the ``tightening`` τ (c,) (m)."""

    steps: np.ndarray
    obstacles: np.ndarray
    normals: np.ndarray
    bounds: np.ndarray
    tightening: np.ndarray

    def __len__(self) -> int:
        return int(self.steps.size)

    def slack(self, predicted) -> np.ndarray:
        """``nᵀ p − b`` (c,) at the ``predicted`` positions (H+1, d) (≥ 0: satisfied), m."""
        return np.einsum("cd,cd->c", self.normals, np.asarray(predicted)[self.steps]) - self.bounds


@dataclass(frozen=True)
class MpcPlan:
    """What the next cycle needs of this one: ``predicted`` positions (H+1, d) and the path
    ``arc_length`` s_0 (m) of the reference's start."""

    predicted: np.ndarray
    arc_length: float


@dataclass(frozen=True)
class MpcStep:
    """One MPC cycle.

    ``u`` (m,): the input to apply, in linear coordinates ``u − ū`` (the planar robot's
    acceleration itself); ``u_plant`` (m,): ``ū + u``, what the plant takes; ``feasible``:
    the QP was solved (False: the brake input, module doc); ``solve_ms``: wall-clock time of the
    whole cycle (building and solving), ms; ``predicted`` (H+1, d): positions of the plan (of
    the brake input held, when infeasible), m; ``active_constraints``: obstacle half-spaces at
    their bound (slack ≤ ``ACTIVE_TOLERANCE``); ``constraints``: the ``HalfSpaces``;
    ``reference`` (H+1, d): the path points tracked, m; ``inputs`` (H, m): the planned inputs;
    ``arc_length``: s_0, m; ``build_ms``: of ``solve_ms``, the time to build the program (the
    model, reference, half-spaces and ``MathematicalProgram``), ms, and ``qp_ms`` the
    solver's; ``max_slack``: the largest slack of a soft half-space (m, 0 when hard);
    ``softened``: a slack exceeds ``ACTIVE_TOLERANCE`` (the hard problem would have had to
    give way).
    """

    u: np.ndarray
    u_plant: np.ndarray
    feasible: bool
    solve_ms: float
    predicted: np.ndarray
    active_constraints: int
    constraints: HalfSpaces
    reference: np.ndarray
    inputs: np.ndarray
    arc_length: float
    build_ms: float = 0.0
    qp_ms: float = 0.0
    max_slack: float = 0.0
    softened: bool = False

    @property
    def plan(self) -> MpcPlan:
        """The ``MpcPlan`` the next cycle linearises at."""
        return MpcPlan(self.predicted, self.arc_length)


@dataclass(frozen=True)
class QpModel:
    """The discretised model of one loop cell and its QP data (module doc).

    ``Ad`` (n, n), ``Bd`` (n, m), ``Qd`` (n, n); ``C`` (d, n); ``Xc`` (n, d), ``Uc`` (m, d): the
    steady state at a configuration; ``Xv`` (n, d), ``Uv`` (m, d): the part of a reference state
    and input proportional to the reference's velocity (``velocity_maps``); ``hessian`` (N, N),
    N = H(m + n): the cost is ``½ (z − z^r)ᵀ hessian (z − z^r)`` in
    ``z = (u_0 … u_{H−1}, x_1 … x_H)``; ``dynamics`` (Hn, N), sparse:
    ``dynamics z = (A_d x_0, 0, …, 0)``; ``Sigma`` (H+1, d, d): the open-loop position
    covariance; ``Xa`` (n, d), ``Ua`` (m, d): the part proportional to the reference's
    acceleration (module doc, "Stopping at the goal").
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Qd: np.ndarray
    C: np.ndarray
    Xc: np.ndarray
    Uc: np.ndarray
    Xv: np.ndarray
    Uv: np.ndarray
    hessian: np.ndarray
    dynamics: sparse.csc_matrix
    Sigma: np.ndarray
    Xa: np.ndarray | None = None
    Ua: np.ndarray | None = None


def steady_state_maps(model) -> tuple[np.ndarray, np.ndarray]:
    """``(X_c, U_c)`` (n, d), (m, d): the model's steady state at configuration c, from its
    ``steady_state_map`` or the least-norm solution of ``A x + B u = 0, C x = c``."""
    if getattr(model, "steady_state_map", None) is not None:
        Xc, Uc = model.steady_state_map
        return np.asarray(Xc, dtype=float), np.asarray(Uc, dtype=float)
    A, B, C = model.A, model.B, model.C
    n, m, d = A.shape[0], B.shape[1], C.shape[0]
    lhs = np.block([[A, B], [C, np.zeros((d, m))]])
    rhs = np.vstack([np.zeros((n, d)), np.eye(d)])
    sol = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    return sol[:n], sol[n:]


def velocity_maps(model, Xc: np.ndarray, rtol: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
    """``(X_v, U_v)`` (n, d), (m, d): with ``A X_v + B U_v = X_c`` and ``C X_v = 0``,
    ``x(t) = X_c y(t) + X_v ẏ``, ``u(t) = U_c y(t) + U_v ẏ`` is a solution of the model
    ``ẋ = A x + B u`` with ``C x = y`` for every configuration ``y(t)`` moving at a constant
    velocity ``ẏ`` (m/s) (the least-norm solution; module doc). A model that cannot follow
    such a motion exactly (relative residual above ``rtol``) gets zeros: its reference points
    are standstills."""
    A, B, C = (np.asarray(v, dtype=float) for v in (model.A, model.B, model.C))
    n, m, d = A.shape[0], B.shape[1], C.shape[0]
    lhs = np.block([[A, B], [C, np.zeros((d, m))]])
    rhs = np.vstack([Xc, np.zeros((d, d))])
    sol = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    residual = np.linalg.norm(lhs @ sol - rhs)
    if residual > rtol * max(1.0, float(np.linalg.norm(rhs))):
        return np.zeros((n, d)), np.zeros((m, d))
    return sol[:n], sol[n:]


def qp_model(closed_loop, horizon: int, dt: float) -> QpModel:
    """The ``QpModel`` of ``closed_loop`` (its model, S and P) over ``horizon`` steps of
    ``dt`` s."""
    model = closed_loop.model
    A, B, C = (np.asarray(v, dtype=float) for v in (model.A, model.B, model.C))
    n = A.shape[0]
    H = horizon
    Ad, Bd, Qd = discrete_step(A, B, np.asarray(model.motion_noise, dtype=float), dt)
    Qx = C.T @ model.Q @ C
    if getattr(model, "state_cost", None) is not None:
        Qx = Qx + model.state_cost
    S = 0.5 * (closed_loop.S + closed_loop.S.T)
    R = np.asarray(model.R, dtype=float)
    blocks = [dt * R] * H + [dt * Qx] * (H - 1) + [S]
    hessian = 2.0 * sparse.block_diag(blocks).toarray()
    # x_{k+1} − A_d x_k − B_d u_k = 0 for k = 0 … H−1 (x_0 given).
    inputs = sparse.kron(sparse.eye(H), -Bd)
    states = sparse.eye(H * n) - sparse.kron(sparse.eye(H, k=-1), Ad)
    dynamics = sparse.hstack([inputs, states]).tocsc()
    dynamics.eliminate_zeros()
    Xc, Uc = steady_state_maps(model)
    Xv, Uv = velocity_maps(model, Xc)
    Xa, Ua = velocity_maps(model, Xv)  # the same relation one derivative up: ÿ's part
    X = np.asarray(closed_loop.P, dtype=float)
    Sigma = [C @ X @ C.T]
    for _ in range(H):
        X = Ad @ X @ Ad.T + Qd
        Sigma.append(C @ X @ C.T)
    Sigma = np.stack(Sigma)
    return QpModel(
        Ad, Bd, Qd, C, Xc, Uc, Xv, Uv, hessian, dynamics,
        0.5 * (Sigma + np.swapaxes(Sigma, 1, 2)), Xa, Ua,
    )  # fmt: skip


def tangent_half_spaces(primitive, points) -> tuple[np.ndarray, np.ndarray]:
    """``(n, b)`` (K, d), (K,): the half-spaces ``n_kᵀ p ≥ b_k`` tangent to the convex
    ``primitive`` (grown) at its points nearest ``points`` (K, d), ``n_k`` the outward unit
    normal there (module doc). None contains a point of the primitive."""
    q = np.atleast_2d(np.asarray(points, dtype=float))
    if isinstance(primitive, Ball):
        diff = q - primitive.center
        dist = np.linalg.norm(diff, axis=1, keepdims=True)
        unit = np.eye(q.shape[1])[0]
        n = np.where(dist > 1e-12, diff / np.maximum(dist, 1e-300), unit)
        return n, n @ primitive.center + primitive.radius
    if isinstance(primitive, Box):
        local = primitive.to_box_frame(q)
        h = primitive.half_size
        excess = np.abs(local) - h
        outside = np.any(excess > 0, axis=1)
        nearest = np.clip(local, -h, h)
        gap = local - nearest
        n_out = gap / np.maximum(np.linalg.norm(gap, axis=1, keepdims=True), 1e-300)
        # Inside: the face of least penetration.
        axis = np.argmax(excess, axis=1)
        sign = np.where(local[np.arange(q.shape[0]), axis] >= 0, 1.0, -1.0)
        n_in = np.zeros_like(local)
        n_in[np.arange(q.shape[0]), axis] = sign
        face = local.copy()
        face[np.arange(q.shape[0]), axis] = sign * h[axis]
        n_local = np.where(outside[:, None], n_out, n_in)
        on_box = np.where(outside[:, None], nearest, face)
        n = n_local @ primitive.rotation.T
        b_point = primitive.center + on_box @ primitive.rotation.T
        return n, np.einsum("kd,kd->k", n, b_point)
    raise LQGObsError(f"MPC: obstacle {type(primitive).__name__} is not a ball or a box")


class ModelPredictiveController:
    """The MPC peer of ``settings`` for ``robot`` (a ``robots.RobotModel``) along ``path``
    (a ``GuidingPath`` or its points (w, d)); see the module doc.

    ``controller(x_hat, world, previous=None) -> MpcStep``: one cycle at the estimate
    ``x_hat`` (n,) among the ``world``'s primitives (``core.selection.policy.World``, workspace, not
    grown); ``previous``: the last cycle's ``MpcPlan`` (None on the first cycle).
    """

    def __init__(self, robot, path, settings: MpcSettings | None = None):
        self.robot = robot
        self.settings = MpcSettings() if settings is None else settings
        points = path.points if isinstance(path, GuidingPath) else path
        try:
            pts = np.array(points, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise LQGObsError(f"MPC guiding path must be a list of points, got {points!r}") from exc
        if pts.ndim != 2 or pts.shape[0] == 0 or pts.shape[1] != robot.dim:
            raise LQGObsError(
                f"MPC guiding path must be (w, {robot.dim}) points, got shape {pts.shape}"
            )
        if not np.all(np.isfinite(pts)):
            raise LQGObsError("MPC guiding path points must be finite")
        limit = self.settings.input_limit
        if isinstance(limit, tuple) and len(limit) != robot.num_inputs:
            raise LQGObsError(
                f"MPC input_limit has {len(limit)} components, the robot has "
                f"{robot.num_inputs} inputs: {limit!r}"
            )
        self.path_points = pts
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.path_length = float(self._cum[-1])
        L, E, x_bar, u_bar = robot.controller_gains()
        self._L, self._E = np.asarray(L, dtype=float), np.asarray(E, dtype=float)
        self.u_bar = np.asarray(u_bar, dtype=float)
        self._models: OrderedDict = OrderedDict()
        s = self.settings
        self._options = SolverOptions()
        self._solver = _solver_instance(s.solver)
        self._fallback = None
        self._bounds = None  # (primitives, grown, lo, hi) of the last world (``_grown``)
        if s.solver == "osqp":
            sid = self._solver.solver_id()
            self._options.SetOption(sid, "eps_abs", OSQP_TOLERANCE)
            self._options.SetOption(sid, "eps_rel", OSQP_TOLERANCE)
            self._options.SetOption(sid, "polishing", 0)
            self._options.SetOption(sid, "max_iter", OSQP_MAX_ITER)
            self._options.SetOption(sid, "verbose", 0)

    # -- the model -----------------------------------------------------------------------
    def clear_memos(self) -> None:
        """Forget the memoised per-cell QP models and grown primitives (rebuilt on demand,
        the same)."""
        self._models.clear()
        self._bounds = None

    def model_at(self, x_hat) -> QpModel:
        """The QP model of the robot's loop cell at ``x_hat`` (memoised per cell)."""
        cell = self.robot.cell_at(x_hat)
        key = cell.key
        model = self._models.get(key)
        if model is None:
            model = qp_model(cell.closed_loop, self.settings.horizon, self.settings.dt)
            self._models[key] = model
            while len(self._models) > MODEL_MEMO_SIZE:
                self._models.popitem(last=False)
        else:
            self._models.move_to_end(key)
        return model

    # -- the reference -------------------------------------------------------------------
    def nearest_arc_length(self, position, lo: float = 0.0, hi: float = math.inf) -> float:
        """Arc length (m) of the path point nearest ``position`` (d,) among arc lengths in
        ``[lo, hi]``."""
        pts, cum = self.path_points, self._cum
        if pts.shape[0] == 1 or self.path_length == 0:
            return 0.0
        lo, hi = max(lo, 0.0), min(hi, self.path_length)
        a, b = pts[:-1], pts[1:]
        seg = cum[1:] - cum[:-1]
        safe = np.where(seg > 0, seg, 1.0)
        t = np.einsum("kd,kd->k", position - a, b - a) / safe**2
        s = cum[:-1] + np.clip(t, 0.0, 1.0) * seg
        s = np.clip(s, np.maximum(cum[:-1], lo), np.minimum(cum[1:], hi))
        valid = (cum[1:] >= lo) & (cum[:-1] <= hi)
        if not np.any(valid):
            return lo
        p = self.point_at(s)
        dist = np.where(valid, np.linalg.norm(p - position, axis=1), np.inf)
        return float(s[int(np.argmin(dist))])

    def point_at(self, s) -> np.ndarray:
        """Path points (..., d) at arc lengths ``s`` (...,) (clamped to the path)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.path_length)
        pts, cum = self.path_points, self._cum
        if pts.shape[0] == 1:
            return np.broadcast_to(pts[0], s.shape + (pts.shape[1],)).copy()
        idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, pts.shape[0] - 2)
        seg = cum[idx + 1] - cum[idx]
        frac = np.where(seg > 0, (s - cum[idx]) / np.where(seg > 0, seg, 1.0), 0.0)
        out = pts[idx] + frac[..., None] * (pts[idx + 1] - pts[idx])
        return np.where((s >= self.path_length)[..., None], pts[-1], out)

    def reference(self, position, previous: MpcPlan | None = None) -> tuple[np.ndarray, float]:
        """``(r, s_0)``: reference points (H+1, d) from the path point nearest ``position``."""
        s = self.settings
        if previous is None:
            s0 = self.nearest_arc_length(position)
        else:
            ahead = s.v_ref * s.horizon * s.dt + 1.0
            s0 = self.nearest_arc_length(
                position, previous.arc_length - PATH_SEARCH_BACK, previous.arc_length + ahead
            )
            if s.stop_deceleration is not None:  # the reference keeps its own clock
                clock = float(self.reference_arcs(previous.arc_length)[1])
                s0 = min(clock, s0 + REFERENCE_LEAD)
        return self.point_at(self.reference_arcs(s0)[:-1]), s0

    def reference_arcs(self, s0: float, extra: int = 0) -> np.ndarray:
        """Arc lengths ``s_0 … s_{H+1}`` (H+2,), m, of the reference from ``s0``: steps of
        ``v_ref dt`` up to the path's end, or, with a ``stop_deceleration`` a, steps
        ``s_{k+1} = min(length, s_k + dt min(v_ref, √(2 a (length − s_k))))``, a speed that
        falls to 0 at the end (a braking profile of deceleration a); ``extra`` more points."""
        s = self.settings
        count = s.horizon + 2 + int(extra)
        if s.stop_deceleration is None:
            return np.minimum(s0 + np.arange(count) * s.v_ref * s.dt, max(self.path_length, s0))
        arcs = np.empty(count)
        arcs[0] = s0
        for k in range(1, count):
            left = max(self.path_length - arcs[k - 1], 0.0)
            speed = min(s.v_ref, math.sqrt(2.0 * s.stop_deceleration * left))
            arcs[k] = min(arcs[k - 1] + s.dt * speed, max(self.path_length, arcs[k - 1]))
        return arcs

    def reference_motion(self, s0: float) -> tuple[np.ndarray, np.ndarray]:
        """``(ṙ_k, r̈_k)`` (H+1, d) each: the reference's velocity (``reference_velocity``,
        m/s) and, with a ``stop_deceleration``, its acceleration ``(ṙ_{k+1} − ṙ_k)/dt``
        (m/s², nonzero where it turns or brakes; zeros without one, whose stop would ask for
        a jump), so that a braking reference asks for the braking input rather than
        penalising it."""
        s = self.settings
        arcs = self.reference_arcs(s0, extra=1)
        pts = self.point_at(arcs)
        vel = (pts[1:] - pts[:-1]) / s.dt
        if s.stop_deceleration is None:  # a reference that stops at once: no feedforward
            return vel[:-1], np.zeros_like(vel[:-1])
        return vel[:-1], (vel[1:] - vel[:-1]) / s.dt

    def reference_velocity(self, s0: float) -> np.ndarray:
        """``ṙ_k`` (H+1, d), m/s: the velocity of the reference that starts at arc length
        ``s0`` (m), ``(r(s_{k+1}) − r(s_k))/dt`` at its points (``reference_arcs``; module doc;
        0 past the path's end)."""
        pts = self.point_at(self.reference_arcs(s0))
        return (pts[1:] - pts[:-1]) / self.settings.dt

    # -- the cycle -----------------------------------------------------------------------
    def _grown(self, primitives) -> tuple[list, np.ndarray, np.ndarray]:
        """``(grown, lo, hi)``: ``primitives`` grown by the robot's radius and their
        axis-aligned bounding boxes (P, d) each, memoised for the last tuple seen (a static
        world's reader hands the same one every cycle)."""
        if self._bounds is None or self._bounds[0] is not primitives:
            r = self.robot.radius
            grown = [prim.grown(r) if r > 0 else prim for prim in primitives]
            lo, hi = primitive_bounds(grown, self.path_points.shape[1])
            self._bounds = (primitives, grown, lo, hi)
        return self._bounds[1:]

    def half_spaces(
        self, model: QpModel, world, linearization, moving=(), now: float = 0.0
    ) -> HalfSpaces:
        """The obstacle half-spaces at steps 1 … H for the linearisation points (H+1, d).
        Only primitives whose bounding box comes within ``obstacle_radius`` of the points'
        bounding box are examined (a broad phase: no other can be that close to a point).

        ``moving``: obstacles (``core.moving.MovingObstacle``) predicted along their motion
        from ``now`` (s): at step k each is where its motion puts it at ``now + k dt``
        (``MovingObstacle.prediction``; its mean, for a track), and cc-mpc adds its predicted
        position covariance Σ_o,k to the robot's, ``τ_k = Φ⁻¹(1 − p) √(nᵀ (Σ_k + Σ_o,k) n)``.
        Their indices in ``HalfSpaces.obstacles`` follow the world's primitives."""
        s = self.settings
        d = linearization.shape[1]
        grown, lo, hi = self._grown(world.primitives)
        points = linearization[1:]
        gap = np.maximum(np.maximum(lo - points.max(axis=0), points.min(axis=0) - hi), 0.0)
        near = np.flatnonzero(np.einsum("pd,pd->p", gap, gap) <= s.obstacle_radius**2)
        zero = np.zeros((points.shape[0], d))
        parts = [self._obstacle_rows(grown[i], i, points, zero, None) for i in near]
        if moving:
            times = np.arange(1, points.shape[0] + 1) * s.dt
            for j, obstacle in enumerate(moving):
                shift, cov = obstacle.prediction(now, times)
                prim = obstacle.shape_at(now)
                prim = prim.grown(self.robot.radius) if self.robot.radius > 0 else prim
                parts.append(self._obstacle_rows(prim, len(grown) + j, points, shift, cov))
        parts = [part for part in parts if part is not None]
        if not parts:
            empty = np.zeros(0)
            return HalfSpaces(empty.astype(int), empty.astype(int), np.zeros((0, d)), empty, empty)
        steps, obstacles, normals, bounds, extra = (
            np.concatenate(v) for v in zip(*parts, strict=True)
        )
        spread = np.einsum("kd,kde,ke->k", normals, model.Sigma[steps], normals) + extra
        tau = s.quantile * np.sqrt(np.maximum(spread, 0.0))
        return HalfSpaces(steps, obstacles, normals, bounds + tau, tau)

    def _obstacle_rows(self, prim, index: int, points, shift, cov):
        """``(steps, obstacles, normals, bounds, nᵀ Σ_o n)`` of one grown primitive ``prim``
        displaced by ``shift`` (H, d) at steps 1 … H (position covariance ``cov`` (H, d, d) or
        None), for the steps whose point (``points`` (H, d)) is within ``obstacle_radius``;
        None when there is none. A translated primitive's half-space is the unmoved one's at
        the point ``q − shift``, its offset moved by ``nᵀ shift``."""
        local = points - shift
        steps = np.flatnonzero(prim.signed_distance(local) <= self.settings.obstacle_radius)
        if not steps.size:
            return None
        normals, bounds = tangent_half_spaces(prim, local[steps])
        bounds = bounds + np.einsum("kd,kd->k", normals, shift[steps])
        extra = (
            np.zeros(steps.size)
            if cov is None
            else np.einsum("kd,kde,ke->k", normals, cov[steps], normals)
        )
        return steps + 1, np.full(steps.size, index), normals, bounds, extra

    def brake_input(self, x_lin, C) -> np.ndarray:
        """The fallback ``u_lin = −L x + E C x`` (m,) for ``x_lin`` (n,) and the model's ``C``
        (d, n), scaled into the input limit."""
        u = -self._L @ x_lin + self._E @ (C @ x_lin)
        limit = self.settings.input_limit
        if limit is None or not u.size:
            return u
        ratio = float(np.max(np.abs(u) / np.broadcast_to(np.asarray(limit, float), u.shape)))
        return u / ratio if ratio > 1.0 else u

    def _solve(self, prog: MathematicalProgram):
        """Drake's result of ``prog`` with the settings' solver; an OSQP solve that stops at
        its iteration limit (ADMM converges slowly when nearly parallel half-spaces of
        consecutive steps bind together) is solved again by Clarabel, so that a QP counts as
        infeasible only when it is."""
        result = self._solver.Solve(prog, None, self._options)
        if (
            self.settings.solver == "osqp"
            and result.get_solution_result() == SolutionResult.kIterationLimit
        ):
            if self._fallback is None:
                self._fallback = ClarabelSolver()
            result = self._fallback.Solve(prog, None, None)
        return result

    def __call__(
        self, x_hat, world, previous: MpcPlan | None = None, *, moving=(), now: float = 0.0
    ) -> MpcStep:
        """One MPC cycle (see the class doc); ``moving`` obstacles are predicted from ``now``
        s (``half_spaces``)."""
        start = time.perf_counter()
        s = self.settings
        H = s.horizon
        model = self.model_at(x_hat)
        x0 = np.asarray(self.robot.linear_coordinates(x_hat), dtype=float)
        m = model.Bd.shape[1]
        position = model.C @ x0
        ref, s0 = self.reference(position, previous)
        if previous is not None and previous.predicted.shape == ref.shape:
            lin = np.vstack([previous.predicted[1:], previous.predicted[-1:]])
        else:
            lin = ref
        constraints = self.half_spaces(model, world, lin, moving, now)
        n = x0.size
        vel, acc = self.reference_motion(s0)
        u_ref = ref[:-1] @ model.Uc.T + vel[:-1] @ model.Uv.T + acc[:-1] @ model.Ua.T
        x_ref = ref[1:] @ model.Xc.T + vel[1:] @ model.Xv.T + acc[1:] @ model.Xa.T
        z_ref = np.concatenate([u_ref.ravel(), x_ref.ravel()])
        prog = MathematicalProgram()
        z = prog.NewContinuousVariables(H * (m + n), "z")
        U = z[: H * m]
        prog.AddQuadraticCost(model.hessian, -model.hessian @ z_ref, z, is_convex=True)
        beq = np.zeros(H * n)
        beq[:n] = model.Ad @ x0
        prog.AddLinearEqualityConstraint(model.dynamics, beq, z)
        if s.input_limit is not None:
            bound = np.tile(np.broadcast_to(np.asarray(s.input_limit, float), m), H)
            prog.AddBoundingBoxConstraint(-bound, bound, U)
        slack = self._add_half_spaces(prog, z, model, constraints)
        built = time.perf_counter()
        result = self._solve(prog)
        solved = time.perf_counter()
        feasible = bool(result.is_success())
        max_slack = 0.0
        if feasible and slack is not None:
            max_slack = max(float(np.max(result.GetSolution(slack))), 0.0)
        if feasible:
            inputs = np.asarray(result.GetSolution(U), dtype=float).reshape(H, m)
        else:
            inputs = np.tile(self.brake_input(x0, model.C), (H, 1))
        states = [x0]
        for k in range(H):
            states.append(model.Ad @ states[-1] + model.Bd @ inputs[k])
        predicted = np.stack(states) @ model.C.T
        active = 0
        if feasible and len(constraints):
            active = int(np.count_nonzero(constraints.slack(predicted) <= ACTIVE_TOLERANCE))
        u = inputs[0].copy()
        return MpcStep(
            u=u,
            u_plant=self.u_bar + u,
            feasible=feasible,
            solve_ms=(time.perf_counter() - start) * 1e3,
            predicted=predicted,
            active_constraints=active,
            constraints=constraints,
            reference=ref,
            inputs=inputs,
            arc_length=s0,
            build_ms=(built - start) * 1e3,
            qp_ms=(solved - built) * 1e3,
            max_slack=max_slack,
            softened=max_slack > ACTIVE_TOLERANCE,
        )

    def _add_half_spaces(self, prog, z, model: QpModel, constraints: HalfSpaces):
        """Add the half-spaces on the states in ``z`` to ``prog``: hard, or (``slack_weight``
        ρ) soft, ``nᵀ p_k + σ ≥ b`` with ``σ ≥ 0`` at the cost ``ρ (σ + σ²)`` (exact: with ρ
        above the hard problem's multipliers a feasible hard problem keeps σ = 0). Returns
        the slack variables (None when hard or without half-spaces)."""
        if not len(constraints):
            return None
        H, n, m = self.settings.horizon, model.Ad.shape[0], model.Bd.shape[1]
        c, lb = len(constraints), constraints.bounds
        coeff = constraints.normals @ model.C  # (c, n) on x_step
        cols = H * m + (constraints.steps[:, None] - 1) * n + np.arange(n)
        rows = sparse.csc_matrix(
            (coeff.ravel(), (np.repeat(np.arange(c), n), cols.ravel())), shape=(c, z.size)
        )
        rows.eliminate_zeros()
        rho = self.settings.slack_weight
        if rho is None:
            prog.AddLinearConstraint(rows, lb, np.full(c, np.inf), z)
            return None
        slack = prog.NewContinuousVariables(c, "slack")
        prog.AddBoundingBoxConstraint(0.0, np.inf, slack)
        prog.AddQuadraticCost(2.0 * rho * np.eye(c), np.full(c, rho), slack, is_convex=True)
        both = sparse.hstack([rows, sparse.identity(c, format="csc")]).tocsc()
        prog.AddLinearConstraint(both, lb, np.full(c, np.inf), np.concatenate([z, slack]))
        return slack
