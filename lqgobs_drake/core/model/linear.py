"""The linear closed loop (docs/method.md §1): LQR gains, steady-state Kalman gain, augmented loop.

All gains come from Drake's solvers (``LinearQuadraticRegulator``,
``SteadyStateKalmanFilter``, ``ContinuousAlgebraicRiccatiEquation``); this module validates the
inputs, checks the solutions' residuals and assembles the augmented matrices.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import ContinuousAlgebraicRiccatiEquation
from pydrake.systems.controllers import LinearQuadraticRegulator
from pydrake.systems.estimators import SteadyStateKalmanFilter

from ...errors import ModelError, NumericalError


def as_matrix(value, name: str, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Return ``value`` as a finite float matrix, raising ``ModelError`` naming ``name``."""
    try:
        mat = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ModelError(f"{name} must be a numeric matrix, got {value!r}") from exc
    if mat.ndim == 0:
        mat = mat.reshape(1, 1)
    if mat.ndim != 2:
        raise ModelError(f"{name} must be 2-D, got shape {mat.shape}")
    if shape is not None and mat.shape != shape:
        raise ModelError(f"{name} must have shape {shape}, got {mat.shape}")
    if not np.all(np.isfinite(mat)):
        raise ModelError(f"{name} has non-finite entries")
    return mat


def check_psd(mat: np.ndarray, name: str, *, definite: bool = False) -> np.ndarray:
    """Check that ``mat`` is symmetric positive semidefinite (definite if asked).

    Symmetry is tested to 1e-9 relative to the largest entry; eigenvalues may be negative by
    at most 1e-12 of the largest (round-off), else ``ModelError`` names the matrix.
    """
    mat = as_matrix(mat, name)
    if mat.shape[0] != mat.shape[1]:
        raise ModelError(f"{name} must be square, got shape {mat.shape}")
    scale = max(1.0, float(np.max(np.abs(mat))))
    if np.max(np.abs(mat - mat.T)) > 1e-9 * scale:
        raise ModelError(f"{name} is not symmetric")
    eig = np.linalg.eigvalsh(0.5 * (mat + mat.T))
    if definite and eig.min() <= 1e-12 * scale:
        raise ModelError(f"{name} must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if eig.min() < -1e-12 * scale:
        raise ModelError(
            f"{name} is not positive semidefinite (smallest eigenvalue {eig.min():.3g})"
        )
    return 0.5 * (mat + mat.T)


def pbh_uncontrollable_modes(A: np.ndarray, B: np.ndarray, *, rtol: float = 1e-9) -> list[complex]:
    """Eigenvalues of A that fail the PBH rank test rank([λI − A, B]) = n.

    The PBH test is used instead of the rank of the controllability matrix, which is
    numerically meaningless for stiff models (gains of 20–40 s⁻¹ raised to the 12th power).
    """
    n = A.shape[0]
    scale = max(1.0, np.linalg.norm(A, 2), np.linalg.norm(B, 2))
    bad = []
    for lam in np.unique(np.round(np.linalg.eigvals(A), 9)):
        sv = np.linalg.svd(np.hstack([lam * np.eye(n) - A, B]), compute_uv=False)
        if sv[n - 1] <= rtol * scale:
            bad.append(complex(lam))
    return bad


def pbh_unobservable_modes(A: np.ndarray, H: np.ndarray, *, rtol: float = 1e-9) -> list[complex]:
    """Eigenvalues of A that fail the PBH observability test (dual of the above)."""
    return pbh_uncontrollable_modes(A.T, H.T, rtol=rtol)


def _care_residual(A, B, Q, R, S) -> float:
    res = A.T @ S + S @ A - S @ B @ np.linalg.solve(R, B.T @ S) + Q
    return float(np.max(np.abs(res)) / max(1.0, np.max(np.abs(Q)), np.max(np.abs(S))))


@dataclass(frozen=True)
class LinearGaussianModel:
    """A linear Gaussian robot model ``ẋ = A x + B u + V m``, ``z = H x + n`` (docs/method.md §1).

    Shapes: ``A`` (n, n), ``B`` (n, m), ``C`` (d, n) maps the state to the configuration,
    ``H`` (k, n), ``motion_noise`` (n, n) = V M Vᵀ and ``measurement_noise`` (k, k) are
    continuous-time spectral densities; ``Q`` (d, d) weighs the configuration error and ``R``
    (m, m) the input; ``state_cost`` (n, n) is an optional extra state cost added to CᵀQC
    (needed where (A, Q^½C) is not detectable). ``name`` appears in error messages.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    H: np.ndarray
    motion_noise: np.ndarray
    measurement_noise: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    state_cost: np.ndarray | None = None
    steady_state_map: tuple[np.ndarray, np.ndarray] | None = None
    name: str = "model"

    def __post_init__(self):
        A = as_matrix(self.A, f"{self.name}: A")
        n = A.shape[0]
        if A.shape != (n, n):
            raise ModelError(f"{self.name}: A must be square, got shape {A.shape}")
        B = as_matrix(self.B, f"{self.name}: B")
        C = as_matrix(self.C, f"{self.name}: C")
        H = as_matrix(self.H, f"{self.name}: H")
        for mat, label in ((B, "B"), (C, "C"), (H, "H")):
            axis = 0 if label == "B" else 1
            if mat.shape[axis] != n:
                raise ModelError(
                    f"{self.name}: {label} has shape {mat.shape}, incompatible with n={n}"
                )
        d, m, k = C.shape[0], B.shape[1], H.shape[0]
        M = check_psd(self.motion_noise, f"{self.name}: motion noise M")
        N = check_psd(self.measurement_noise, f"{self.name}: measurement noise N")
        Q = check_psd(self.Q, f"{self.name}: Q", definite=True)
        R = check_psd(self.R, f"{self.name}: R", definite=True)
        for mat, label, size in (
            (M, "motion noise M", n),
            (N, "measurement noise N", k),
            (Q, "Q", d),
            (R, "R", m),
        ):
            if mat.shape != (size, size):
                raise ModelError(f"{self.name}: {label} must be {size}x{size}, got {mat.shape}")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "motion_noise", M)
        object.__setattr__(self, "measurement_noise", N)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "R", R)
        if self.state_cost is not None:
            Qx = check_psd(self.state_cost, f"{self.name}: state cost")
            if Qx.shape != (n, n):
                raise ModelError(f"{self.name}: state cost must be {n}x{n}, got {Qx.shape}")
            object.__setattr__(self, "state_cost", Qx)

    @property
    def num_states(self) -> int:
        """n, the state dimension."""
        return self.A.shape[0]

    @property
    def num_inputs(self) -> int:
        """m, the input dimension."""
        return self.B.shape[1]

    @property
    def num_configurations(self) -> int:
        """d, the configuration dimension (2 or 3)."""
        return self.C.shape[0]


@dataclass(frozen=True)
class ClosedLoop:
    """The LQG closed loop of docs/method.md §1 for one linear Gaussian model.

    ``L`` (m, n) and ``E`` (m, d): the law ``u = −L x̂ + E c``; ``S`` (n, n) the control Riccati
    solution; ``K`` (n, k) the Kalman gain, ``P`` (n, n) the steady-state error covariance;
    ``A_aug`` (2n, 2n), ``B_aug`` (2n, d), ``M_aug`` (2n, 2n): the augmented state
    ``y = (x, x̂)`` obeys ``ẏ = A_aug y + B_aug c + m̃`` with ``m̃ ~ N(0, M_aug)``.
    """

    model: LinearGaussianModel
    L: np.ndarray
    E: np.ndarray
    S: np.ndarray
    K: np.ndarray
    P: np.ndarray
    A_aug: np.ndarray = field(repr=False)
    B_aug: np.ndarray = field(repr=False)
    M_aug: np.ndarray = field(repr=False)

    @property
    def C_aug(self) -> np.ndarray:
        """C̃ = [C, 0] (d, 2n): the configuration of the augmented state."""
        C = self.model.C
        return np.hstack([C, np.zeros_like(C)])


def closed_loop(model: LinearGaussianModel) -> ClosedLoop:
    """Compute the LQR and Kalman gains of ``model`` with Drake and assemble the closed loop.

    Raises ``ModelError`` naming the model and the offending eigenvalues if (A, B) is not
    controllable or (A, H) not observable (only detectability is needed for a Kalman filter
    with positive definite noise, but an unobservable mode makes the estimate meaningless
    for this method), and ``NumericalError`` if a Riccati residual is not small.
    """
    A, B, C, H = model.A, model.B, model.C, model.H
    n = model.num_states
    bad = pbh_uncontrollable_modes(A, B)
    if bad:
        raise ModelError(
            f"{model.name}: (A, B) is not controllable; uncontrollable modes at "
            f"{', '.join(f'{z:.4g}' for z in bad)}"
        )
    Qx = C.T @ model.Q @ C
    if model.state_cost is not None:
        Qx = Qx + model.state_cost
    try:
        L, S = LinearQuadraticRegulator(A, B, Qx, model.R)
    except RuntimeError as exc:
        raise ModelError(f"{model.name}: LQR failed ({exc}); is (A, Q^½C) detectable?") from exc
    if _care_residual(A, B, Qx, model.R, S) > 1e-8:
        raise NumericalError(f"{model.name}: LQR Riccati residual too large")
    if model.steady_state_map is not None:
        X_c, U_c = (np.asarray(v, dtype=float) for v in model.steady_state_map)
        E = L @ X_c + U_c
    else:
        # E = R⁻¹Bᵀ(BL − A)⁻ᵀCᵀQ makes the closed loop settle at C x = c (docs/method.md §1).
        E = np.linalg.solve(model.R, B.T @ np.linalg.solve((B @ L - A).T, C.T @ model.Q))
    A_cl = A - B @ L
    if np.max(np.linalg.eigvals(A_cl).real) >= 0:
        raise ModelError(f"{model.name}: LQR closed loop is not stable")

    Mn, Nn = model.motion_noise, model.measurement_noise
    bad = pbh_unobservable_modes(A, H)
    if bad:
        raise ModelError(
            f"{model.name}: (A, H) is not observable; unobservable modes at "
            f"{', '.join(f'{z:.4g}' for z in bad)}"
        )
    if np.linalg.eigvalsh(Nn).min() <= 0:
        raise ModelError(f"{model.name}: measurement noise N must be positive definite")
    # The filter Riccati equation is the dual CARE: A P + P Aᵀ + M − P Hᵀ N⁻¹ H P = 0.
    # A tiny regularisation of M keeps Drake's CARE solver well posed when M = 0 (noise-free).
    M_reg = Mn + 1e-12 * np.eye(n) * max(1.0, float(np.max(np.abs(Nn))))
    K = SteadyStateKalmanFilter(A, H, M_reg, Nn)
    P = ContinuousAlgebraicRiccatiEquation(A.T, H.T, M_reg, Nn)
    if _care_residual(A.T, H.T, M_reg, Nn, P) > 1e-8:
        raise NumericalError(f"{model.name}: Kalman Riccati residual too large")
    BL, BE, KH = B @ L, B @ E, K @ H
    A_aug = np.block([[A, -BL], [KH, A - BL - KH]])
    B_aug = np.vstack([BE, BE])
    M_aug = np.block([[Mn, np.zeros((n, n))], [np.zeros((n, n)), K @ Nn @ K.T]])
    return ClosedLoop(model, L, E, S, K, P, A_aug, B_aug, M_aug)
