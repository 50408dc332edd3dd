"""Small checks used where data enters `sct_core`: array shapes/finiteness and config values.

Every error names the argument and what was received, so a bad call is fixed from the message alone.
"""

from __future__ import annotations

import math

import numpy as np


def as_array(value, name: str, shape: tuple[int | None, ...], dtype=np.float64) -> np.ndarray:
    """Return `value` as an array of `dtype` with the given shape (None = any length), all finite.

    Raises ValueError naming `name` when the number of dimensions, a fixed length or finiteness is
    wrong.
    """
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}: {exc}") from None
    dims = ["N" if s is None else str(s) for s in shape]
    expected = f"({dims[0]},)" if len(dims) == 1 else "(" + ", ".join(dims) + ")"
    if arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape, strict=True)):
        raise ValueError(f"{name} must have shape {expected}, got {arr.shape}")
    if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got non-finite values")
    return arr


def check_finite(name: str, value: float) -> float:
    """A real, finite number (bools rejected: they are a common slip for a flag passed positionally)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def check_nonnegative(name: str, value: float) -> float:
    v = check_finite(name, value)
    if v < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return v


def check_positive(name: str, value: float) -> float:
    v = check_finite(name, value)
    if v <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def check_unit_interval(name: str, value: float) -> float:
    v = check_finite(name, value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return v


def check_positive_int(name: str, value: int) -> int:
    return _check_int_at_least(name, value, 1)


def check_nonnegative_int(name: str, value: int) -> int:
    return _check_int_at_least(name, value, 0)


def _check_int_at_least(name: str, value: int, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)
