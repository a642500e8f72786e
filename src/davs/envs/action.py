"""The one check of an action vector, shared by the env and the method wrappers."""

from __future__ import annotations

import numpy as np

__all__ = ["check_action"]


def check_action(action: np.ndarray, n: int) -> np.ndarray:
    """``(n,)`` float64 copy of ``action`` clipped to [-1, 1].

    Raises:
        ValueError: the shape is not ``(n,)``, or a component is NaN or infinite (bad input
            gets a clear error and changes nothing; out-of-range values are only clipped).
    """
    a = np.array(action, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"action must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return np.clip(a, -1.0, 1.0)
