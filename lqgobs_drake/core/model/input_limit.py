"""The ``input_limit`` keyword: a bound ``|u_i| ≤ u_max_i`` on each input component
(docs/method.md §9, "Input limits"), checked before it becomes ``Limits`` rows."""

from __future__ import annotations

import numpy as np

from ...errors import LQGObsError

__all__ = ["validate_input_limit"]


def validate_input_limit(u_max, num_inputs: int) -> np.ndarray:
    """``u_max`` (a number or ``num_inputs`` numbers, each finite and > 0) as an (m,) array,
    else ``LQGObsError`` naming ``input_limit`` and the value."""
    try:
        arr = np.array(u_max, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise LQGObsError(
            f"input_limit must be a number or {num_inputs} numbers, got {u_max!r}"
        ) from exc
    if arr.ndim == 0:
        arr = np.full(num_inputs, float(arr))
    if arr.shape != (num_inputs,):
        raise LQGObsError(
            f"input_limit must be a number or {num_inputs} numbers (one per input), "
            f"got shape {arr.shape}: {u_max!r}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise LQGObsError(f"input_limit must be finite and > 0, got {u_max!r}")
    return arr
