"""The one check of an action vector, shared by the env and the method wrappers."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["check_action"]

#: numpy dtype kinds that are real numbers: signed ints, unsigned ints, floats. Not bools,
#: complex numbers (their imaginary part would be dropped), strings (``"1"`` would be parsed)
#: or objects (a dict, a set, an int too large for a float64).
_REAL_KINDS = "iuf"

#: how an error names the values of a refused dtype kind
_KIND_NAMES = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes",
               "O": "Python objects (e.g. ints too large for a float64)"}


def check_action(action: Any, n: int) -> np.ndarray:
    """``(n,)`` float64 copy of ``action`` clipped to [-1, 1].

    Raises:
        ValueError: ``action`` is not real numbers (a dict, a set, strings, complex numbers,
            booleans, objects, a ragged list, an int too large for a float64), the shape is
            not ``(n,)``, or a component is NaN or infinite (bad input gets a clear one-line
            error and changes nothing; out-of-range values are only clipped).
    """
    what = f"action must be {n} real numbers (ints or floats)"
    try:
        raw = np.asarray(action)
    except (TypeError, ValueError, OverflowError) as exc:  # e.g. a ragged list
        raise ValueError(f"{what}, got {type(action).__name__}: {exc}") from None
    if raw.dtype.kind not in _REAL_KINDS:
        got = (type(action).__name__ if raw.ndim == 0 else
               _KIND_NAMES.get(raw.dtype.kind, f"dtype {raw.dtype}"))
        raise ValueError(f"{what}, got {got}")
    a = raw.astype(np.float64)  # a copy: the caller's array is never changed
    if a.shape != (n,):
        raise ValueError(f"action must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return np.clip(a, -1.0, 1.0)
