"""A robot's physical limits and the region where its linear prediction holds
(docs/method.md, "Limits and the trusted region").

``Limits`` is what a robot model declares and what the selector certifies (free of any
simulation):

* **input bounds** ``input_lower ≤ u ≤ input_upper`` (m,), component by component, on the
  *total* input that reaches the plant (not its deviation from the steady state), in the
  input's units; ``±inf`` for a side without a bound. The plant saturates its input at these
  bounds, as the real actuators do.
* **state bounds** ``state_lower ≤ S x ≤ state_upper`` (s,) on the rows ``state_rows`` S
  (s, n) of the *true* state, in the state's own coordinates (not the tables' linear ones):
  ``S x = S (x_lin + x̄)`` with the linear coordinates ``x_lin`` and the model's offset
  ``x̄`` (``RobotModel.controller_gains``). They bound where the linear prediction is
  trusted (a quadrotor's tilt, body rates and rotor force) or a speed the robot must not
  exceed. They are chance constraints only: nothing clips the state.

Every bound is a pair of half-spaces in the target at each instant, because the predicted
state and input are Gaussian with a mean affine in the target; ``share`` is the part of the
selector's probability bound p these constraints get (the LQG-Obstacle keeps ``1 − share``),
so that by Boole's inequality P(collision or some bound violated, at an instant) ≤ p.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...errors import LQGObsError

__all__ = ["DEFAULT_LIMIT_SHARE", "Limits"]

#: Part of p given to the limits by default (the LQG-Obstacle keeps the rest).
DEFAULT_LIMIT_SHARE = 0.1


def _vector(value, size: int, name: str, *, fill: float) -> np.ndarray:
    """``value`` (None, a number or ``size`` numbers; NaN refused) as a float array (size,)."""
    if value is None:
        return np.full(size, fill)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(f"{name} must be a number or {size} numbers, got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise LQGObsError(f"{name} must have {size} entries, got shape {arr.shape}: {value!r}")
    if np.any(np.isnan(arr)):
        raise LQGObsError(f"{name} must not be NaN, got {value!r}")
    return arr


@dataclass(frozen=True, eq=False)
class Limits:
    """A robot's input bounds and trusted state region (module doc).

    ``input_lower``, ``input_upper`` (m,): bounds on the total input (input units; ±inf: no
    bound on that side). ``state_rows`` (s, n), ``state_lower``, ``state_upper`` (s,): bounds
    on ``S x`` (state units). ``input_names`` (m,) and ``state_names`` (s,): what each bound
    is called in messages and reports (for example ``"thrust"``, ``"tilt_x"``). ``share``:
    the part of p these constraints get, in (0, 1).
    """

    input_lower: np.ndarray
    input_upper: np.ndarray
    state_rows: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    state_lower: np.ndarray = field(default_factory=lambda: np.zeros(0))
    state_upper: np.ndarray = field(default_factory=lambda: np.zeros(0))
    input_names: tuple = ()
    state_names: tuple = ()
    share: float = DEFAULT_LIMIT_SHARE

    def __post_init__(self):
        lo = _vector(self.input_lower, np.size(self.input_lower), "input_lower", fill=-np.inf)
        m = lo.size
        hi = _vector(self.input_upper, m, "input_upper", fill=np.inf)
        rows = np.asarray(self.state_rows, dtype=float)
        if rows.size == 0:
            rows = rows.reshape(0, rows.shape[1] if rows.ndim == 2 else 0)
        if rows.ndim != 2:
            raise LQGObsError(f"state_rows must be a matrix (s, n), got shape {rows.shape}")
        s = rows.shape[0]
        slo = _vector(self.state_lower, s, "state_lower", fill=-np.inf)
        shi = _vector(self.state_upper, s, "state_upper", fill=np.inf)
        for name, a, b in (("input", lo, hi), ("state", slo, shi)):
            bad = np.flatnonzero(a > b)
            if bad.size:
                i = int(bad[0])
                raise LQGObsError(
                    f"{name} bound {i}: the lower bound {a[i]:g} is above the upper {b[i]:g}"
                )
        if not np.all(np.isfinite(rows)):
            raise LQGObsError("state_rows must be finite")
        share = float(self.share)
        if not 0.0 < share < 1.0:
            raise LQGObsError(f"share must be in (0, 1), got {self.share!r}")
        in_names = tuple(self.input_names) or tuple(f"u[{i}]" for i in range(m))
        st_names = tuple(self.state_names) or tuple(f"state_row[{i}]" for i in range(s))
        if len(in_names) != m or len(st_names) != s:
            raise LQGObsError(
                f"limits need one name per bound: {m} inputs and {s} state rows, got "
                f"{len(in_names)} and {len(st_names)}"
            )
        for key, value in (
            ("input_lower", lo),
            ("input_upper", hi),
            ("state_rows", rows),
            ("state_lower", slo),
            ("state_upper", shi),
            ("input_names", in_names),
            ("state_names", st_names),
            ("share", share),
        ):
            object.__setattr__(self, key, value)

    @property
    def num_inputs(self) -> int:
        """m, the number of input bounds (one per input component)."""
        return self.input_lower.size

    @property
    def num_state_rows(self) -> int:
        """s, the number of bounded state rows."""
        return self.state_rows.shape[0]

    @property
    def active(self) -> bool:
        """Whether any bound is finite (else the limits constrain nothing)."""
        return bool(
            np.any(np.isfinite(self.input_lower))
            or np.any(np.isfinite(self.input_upper))
            or np.any(np.isfinite(self.state_lower))
            or np.any(np.isfinite(self.state_upper))
        )

    def check_inside(self, u=None, x=None, *, where: str = "") -> None:
        """Raise ``LQGObsError`` naming the first bound that the input ``u`` (m,) or the state
        ``x`` (n,) (each optional) violates; ``where`` says whose (such as the steady state)."""
        pre = f"{where}: " if where else ""
        if u is not None:
            u = np.asarray(u, dtype=float)
            for i in range(self.num_inputs):
                if not self.input_lower[i] <= u[i] <= self.input_upper[i]:
                    raise LQGObsError(
                        f"{pre}{self.input_names[i]} = {u[i]:g} is outside its limits "
                        f"[{self.input_lower[i]:g}, {self.input_upper[i]:g}]"
                    )
        if x is not None and self.num_state_rows:
            values = self.state_rows @ np.asarray(x, dtype=float)
            for i in range(self.num_state_rows):
                if not self.state_lower[i] <= values[i] <= self.state_upper[i]:
                    raise LQGObsError(
                        f"{pre}{self.state_names[i]} = {values[i]:g} is outside its limits "
                        f"[{self.state_lower[i]:g}, {self.state_upper[i]:g}]"
                    )

    def key(self) -> tuple:
        """A hashable summary (for memo keys): every bound, row and the share."""
        return (
            tuple(self.input_lower.tolist()),
            tuple(self.input_upper.tolist()),
            tuple(map(tuple, self.state_rows.tolist())),
            tuple(self.state_lower.tolist()),
            tuple(self.state_upper.tolist()),
            self.share,
        )
