"""The rules that name a method and its sector parameter: :data:`METHODS`,
:func:`check_method` and :func:`check_omega`.

Pure Python, so both the wrappers of :mod:`davs.methods` and the run configs of
:mod:`davs.experiments` (which sits above) check against this one home.
"""

from __future__ import annotations

__all__ = ["METHODS", "check_method", "check_omega"]

#: methods trained with PPO (paper Sec. "Baseline Methods" and Alg. 1)
METHODS: tuple[str, ...] = ("ppo", "davs", "vs", "static")


def check_method(method: str) -> str:
    """Return ``method`` if it is one of :data:`METHODS`, else raise ``ValueError``."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}")
    return method


def check_omega(omega: float) -> float:
    """Return ``float(omega)`` if it lies in [0, 1] (the paper's sector parameter)."""
    try:
        w = float(omega)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"omega must be a number in [0, 1], got {omega!r}") from exc
    if not (0.0 <= w <= 1.0):  # also rejects NaN
        raise ValueError(f"omega must be in [0, 1], got {omega!r}")
    return w
