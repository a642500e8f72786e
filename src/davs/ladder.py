"""Measures of a reward ladder on a trace of the potential Phi (task v3's L2-L4, issue 19; L5,
issue 29).

Pure functions on numbers (numpy only), no simulation. A *trace* is a 1-D sequence of Phi:
``phi[0]`` after the reset (or wherever the measured stretch starts), ``phi[t]`` after
action ``t``. It ends **before** its end event (success in L2, the oracle counting the bag
as opened in L3): the event happens at action ``n = len(phi)``, which is not in the trace.
Phi is :func:`davs.envs.reward.potential`.

The issue's definitions ("Definitions used below"), and how this module reads them where
the issue is silent:

* ``delta = 1 %`` of ``shaping_rigid + shaping_ring`` (:func:`ladder_delta`).
* **Best so far.** At the start it is ``phi[0]``, Phi at the reset. It changes only at a
  rise: "the best then becomes the lower of the two", a value that can lie below the
  running maximum, so the best is the level the last rise established, not ``max(phi)``.
  A value held for one action only (a flicker) never becomes the best, and neither does a
  gain below ``delta``; a slow creep of less than ``delta`` per action still rises once its
  total reaches ``delta``, since it is measured against the fixed best.
* **Rise** at action ``t`` (``t >= 1``): ``phi[t] >= best + delta`` and
  ``phi[t + 1] >= best + delta`` (the same, old, best). The best then becomes
  ``min(phi[t], phi[t + 1])`` and the search goes on at ``t + 1``, judged against the new
  best: a steady climb of ``delta`` or more per action rises at every action. The last
  action's "one action later" is the end event's state: its Phi (``after``) may confirm a
  rise there but is otherwise not part of the trace (no plateau, no drawdown); without
  ``after`` the last action is never a rise.
* **Plateau**: the actions between two rises, or from reset to the first rise. The reset
  counts as a rise at action 0 and the end event as one at action ``n``: rises at ``k`` and
  ``m`` leave ``m - k - 1``, the first plateau is ``first_rise - 1`` and the last, from the
  last rise to the end event, is ``n - last_rise - 1`` (the issue measures "before
  success", so that final stretch counts too). A trace without a rise is one plateau of
  ``n - 1`` actions.
* **First rise**: the action of the first rise, or ``n`` (the end event) when there is
  none.
* **Drawdown**: the largest ``best - phi[t]`` over the trace, with the best as above (so a
  flicker up and back is no drawdown); 0 when Phi never falls below its best.

L4's direction rule is :func:`direction_verdict`.

L5's walks from the EE box's corners (:func:`corner_walks`) take Phi from a callable, so
that the arithmetic (the path's points, the drop below the corner, the worst corner) is
tested on a synthetic field:

* **Path.** From the start (the EE's rest pose) to a corner in :data:`L5_LEGS` equal legs,
  then from the corner towards the target (the oracle's opening target, clipped to the
  box) in as many: ``2 * legs`` points, the corner the ``legs``-th, the target the last
  (:func:`corner_path`). The start itself is not a point.
* **Drop.** Phi at the corner minus the lowest Phi on the way from the corner to the
  target (the ``legs`` points after it), or 0 when it never falls below the corner's
  (:func:`corner_drop`). Phi on the way out to the corner does not count.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["L4_CONE_DEG", "L5_LEGS", "CornerWalks", "DirectionVerdict", "Ladder", "angle_deg",
           "box_corners", "corner_drop", "corner_path", "corner_walks", "direction_verdict",
           "ladder", "ladder_delta", "plateaus", "rises"]

#: L4: the half-angle (degrees) of the cone around the opening direction
L4_CONE_DEG = 60.0
#: L5: equal legs from the rest pose to a corner, and as many from the corner to the target
L5_LEGS = 5


def ladder_delta(shaping_rigid: float, shaping_ring: float) -> float:
    """``delta``: 1 % of ``shaping_rigid + shaping_ring`` (0.1 with Eq. 6's scales)."""
    return 0.01 * (float(shaping_rigid) + float(shaping_ring))


def _trace(phi: Sequence[float] | np.ndarray) -> np.ndarray:
    x = np.asarray(phi, dtype=float)
    if x.ndim != 1 or x.size < 1:
        raise ValueError(f"phi must be a non-empty 1-D sequence, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("phi must be finite")
    return x


def _check_delta(delta: float) -> float:
    d = float(delta)
    if not (math.isfinite(d) and d >= 0):
        raise ValueError(f"delta must be a finite number >= 0, got {delta!r}")
    return d


def _after(after: float | None) -> float | None:
    if after is None:
        return None
    a = float(after)
    if not math.isfinite(a):
        raise ValueError(f"after must be finite, got {after!r}")
    return a


def _walk(x: np.ndarray, delta: float, after: float | None) -> tuple[list[int], np.ndarray]:
    """``(rises, best)``: the actions of the rises and the best so far after each action."""
    best = float(x[0])
    out: list[int] = []
    bests = np.empty_like(x)
    bests[0] = best
    n = len(x)
    for t in range(1, n):
        nxt = x[t + 1] if t + 1 < n else after
        if nxt is not None and x[t] >= best + delta and nxt >= best + delta:
            out.append(t)
            best = float(min(x[t], nxt))
        bests[t] = best
    return out, bests


def rises(phi: Sequence[float] | np.ndarray, delta: float,
          after: float | None = None) -> list[int]:
    """The actions ``t`` at which Phi rises (module docstring), ascending.

    Args:
        phi: the trace.
        delta: the least rise.
        after: Phi at the end event's state, or None.

    Raises:
        ValueError: ``phi`` empty, not 1-D or not finite; ``delta`` negative or not finite;
            ``after`` not finite.
    """
    return _walk(_trace(phi), _check_delta(delta), _after(after))[0]


def plateaus(rise_actions: Sequence[int], n: int) -> list[int]:
    """Plateau lengths (actions) between the reset (a rise at 0), the rises and the end
    event at action ``n``: rises at ``k`` and ``m`` leave ``m - k - 1``.

    Args:
        rise_actions: ascending actions in ``1 .. n - 1``.
        n: the end event's action (the trace's length).

    Raises:
        ValueError: rises not strictly ascending inside ``1 .. n - 1``.
    """
    bounds = [0, *(int(k) for k in rise_actions), int(n)]
    if any(b <= a for a, b in zip(bounds, bounds[1:], strict=False)):
        raise ValueError(f"rises {list(rise_actions)} must ascend strictly in 1 .. {n - 1}")
    return [b - a - 1 for a, b in zip(bounds, bounds[1:], strict=False)]


@dataclass(frozen=True)
class Ladder:
    """The ladder measures of one trace (module docstring).

    Attributes:
        n: the end event's action (the trace's length).
        rises: the actions of the rises.
        plateaus: plateau lengths, from the reset to the end event.
        longest_plateau: the longest of them.
        first_rise: the first rise's action, ``n`` without a rise.
        drawdown: the largest fall of Phi below its best so far (>= 0).
    """

    n: int
    rises: tuple[int, ...]
    plateaus: tuple[int, ...]
    longest_plateau: int
    first_rise: int
    drawdown: float


def ladder(phi: Sequence[float] | np.ndarray, delta: float,
           after: float | None = None) -> Ladder:
    """All the measures of a trace ``phi`` (Phi after the reset, then after each action,
    ending before the end event); ``after`` is Phi at the end event's state, which only
    confirms a rise at the last action.

    Raises:
        ValueError: as :func:`rises`.
    """
    x = _trace(phi)
    r, bests = _walk(x, _check_delta(delta), _after(after))
    n = len(x)
    p = plateaus(r, n)
    draw = float(max(0.0, float(np.max(bests - x))))
    return Ladder(n=n, rises=tuple(r), plateaus=tuple(p), longest_plateau=max(p),
                  first_rise=r[0] if r else n, drawdown=draw)


def angle_deg(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> float:
    """The angle (degrees, 0..180) between two non-zero vectors.

    Raises:
        ValueError: a zero or non-finite vector.
    """
    u, v = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    nu, nv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    if not (nu > 0 and nv > 0 and math.isfinite(nu) and math.isfinite(nv)):
        raise ValueError("angle_deg needs two non-zero finite vectors")
    return math.degrees(math.acos(float(np.clip(u @ v / (nu * nv), -1.0, 1.0))))


@dataclass(frozen=True)
class DirectionVerdict:
    """L4 on one scene (:func:`direction_verdict`).

    Attributes:
        towards_opening: the rule holds.
        margin: the best Phi inside the cone minus the highest of the rest pose's and the
            directions' outside it; ``-inf`` if no direction lies inside the cone.
        best_index: the direction with the highest Phi (the first of a tie).
        best_angle_deg: its angle from the opening direction.
    """

    towards_opening: bool
    margin: float
    best_index: int
    best_angle_deg: float


def direction_verdict(best_phi: Sequence[float] | np.ndarray, rest_phi: float,
                      directions: np.ndarray, opening: Sequence[float] | np.ndarray,
                      delta: float, cone_deg: float = L4_CONE_DEG) -> DirectionVerdict:
    """L4's rule: "the best direction lies within 60 deg of the opening direction and beats
    the rest pose and every direction outside that 60 deg cone by >= 2 delta; a tie does not
    count."

    Read as: with ``margin = max(phi inside the cone) - max(rest, phi outside the cone)``
    (a direction at exactly ``cone_deg`` is inside), the rule holds iff
    ``margin >= 2 delta`` and ``margin > 0``. That is the same rule: a positive margin puts
    the best direction inside the cone, beating everything outside and the rest pose by the
    margin. ``margin > 0`` is what "a tie does not count" adds when ``delta`` is 0; a tie
    for the best between the cone and the rest pose or a direction outside gives margin 0.

    Args:
        best_phi: ``(D,)`` per direction, the highest Phi over the grid poses.
        rest_phi: the same at the rest pose.
        directions: ``(D, 3)`` the directions (e.g. :func:`davs.probe.probe_directions`).
        opening: ``(3,)`` the opening direction (any non-zero length).
        delta: the ladder's ``delta`` (:func:`ladder_delta`).
        cone_deg: the cone's half-angle.

    Raises:
        ValueError: mismatched shapes, non-finite values, a zero opening direction.
    """
    phi = np.asarray(best_phi, dtype=float)
    dirs = np.asarray(directions, dtype=float)
    if phi.ndim != 1 or dirs.shape != (len(phi), 3) or len(phi) < 1:
        raise ValueError(f"best_phi (D,) and directions (D, 3) must match, got {phi.shape} "
                         f"and {dirs.shape}")
    if not (np.all(np.isfinite(phi)) and math.isfinite(float(rest_phi))):
        raise ValueError("best_phi and rest_phi must be finite")
    d = _check_delta(delta)
    angles = np.array([angle_deg(v, opening) for v in dirs])
    inside = angles <= cone_deg + 1e-9
    best = int(np.argmax(phi))
    if not inside.any():
        return DirectionVerdict(False, -math.inf, best, float(angles[best]))
    rivals = [float(rest_phi), *phi[~inside].tolist()]
    margin = float(phi[inside].max() - max(rivals))
    ok = margin > 0 and margin >= 2.0 * d
    return DirectionVerdict(bool(ok), margin, best, float(angles[best]))


def box_corners(low: Sequence[float] | np.ndarray, high: Sequence[float] | np.ndarray
                ) -> np.ndarray:
    """``(8, 3)`` the corners of the box ``low .. high``; corner ``i`` takes ``high`` on axis
    ``k`` where bit ``2 - k`` of ``i`` is set (x-major: ``0`` is ``low``, ``7`` is ``high``).

    Raises:
        ValueError: ``low`` or ``high`` not ``(3,)`` finite, or ``low > high`` on an axis.
    """
    lo, hi = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(np.r_[lo, hi])):
        raise ValueError(f"low and high must be finite (3,), got {lo.shape} and {hi.shape}")
    if np.any(lo > hi):
        raise ValueError(f"low {lo.tolist()} must not exceed high {hi.tolist()}")
    return np.array([[hi[k] if b else lo[k] for k, b in enumerate(bits)]
                     for bits in itertools.product((0, 1), repeat=3)])


def corner_path(start: Sequence[float] | np.ndarray, corner: Sequence[float] | np.ndarray,
                target: Sequence[float] | np.ndarray, legs: int = L5_LEGS) -> np.ndarray:
    """``(2 * legs, 3)`` L5's points: ``start + k / legs * (corner - start)`` for
    ``k = 1 .. legs`` (the last is the corner), then ``corner + k / legs * (target -
    corner)`` (the last is the target).

    Raises:
        ValueError: ``legs < 1`` or a point not ``(3,)``.
    """
    if not isinstance(legs, int) or legs < 1:
        raise ValueError(f"legs must be an int >= 1, got {legs!r}")
    a, c, t = (np.asarray(x, dtype=float) for x in (start, corner, target))
    if a.shape != (3,) or c.shape != (3,) or t.shape != (3,):
        raise ValueError("start, corner and target must be (3,)")
    f = np.arange(1, legs + 1, dtype=float)[:, None] / legs
    return np.vstack([a + f * (c - a), c + f * (t - c)])


def corner_drop(values: Sequence[float] | np.ndarray, legs: int = L5_LEGS) -> float:
    """L5's drop on one walk: Phi at the corner (``values[legs - 1]``) minus the lowest of the
    ``legs`` values after it, or 0 when none is below the corner's.

    Raises:
        ValueError: not ``2 * legs`` finite values.
    """
    x = np.asarray(values, dtype=float)
    if x.shape != (2 * legs,) or not np.all(np.isfinite(x)):
        raise ValueError(f"values must be {2 * legs} finite numbers, got shape {x.shape}")
    return float(max(0.0, x[legs - 1] - float(x[legs:].min())))


@dataclass(frozen=True)
class CornerWalks:
    """L5 on one scene (:func:`corner_walks`).

    Attributes:
        corners: ``(8, 3)`` the box's corners (:func:`box_corners`' order).
        target: ``(3,)`` the target, clipped to the box.
        values: per corner (8), Phi at each of the ``2 * legs`` points (None where the walk
            was not asked for or left out: ``best_phi_at`` gave None or a non-finite value).
        drops: per corner, :func:`corner_drop` (None where ``values`` is).
        max_drop: the largest drop (None when every walk was left out).
        worst: the corner with that drop (the first of a tie; None when ``max_drop`` is 0 or
            None: no corner traps).
    """

    corners: np.ndarray
    target: np.ndarray
    values: tuple[tuple[float, ...] | None, ...]
    drops: tuple[float | None, ...]
    max_drop: float | None
    worst: int | None


def corner_walks(start: Sequence[float] | np.ndarray, low: Sequence[float] | np.ndarray,
                 high: Sequence[float] | np.ndarray, target: Sequence[float] | np.ndarray,
                 best_phi_at: Callable[[np.ndarray], float | None], legs: int = L5_LEGS,
                 on_corner: Callable[[int, np.ndarray], None] | None = None,
                 corners: Sequence[int] | None = None) -> CornerWalks:
    """L5 on one scene: each corner's walk (:func:`corner_path`, the target clipped to the
    box) and its drop (:func:`corner_drop`).

    ``best_phi_at(point)`` is called on each walk's points in path order, corner by corner,
    so that a simulation can drive the EE on from the last point; ``on_corner(i, corner)``
    is called before corner ``i``'s first point (a simulation resets there). A walk whose
    ``best_phi_at`` returns None or a non-finite value is left out at that point (its
    remaining points are not asked for).

    Args:
        start: ``(3,)`` where each walk starts (the EE's rest pose).
        low, high: ``(3,)`` the box.
        target: ``(3,)`` the opening target (clipped to the box here).
        best_phi_at: Phi at a point (the best over the camera grid, in the probe).
        legs: legs each way.
        on_corner: called before each corner's walk.
        corners: indices of the corners to walk (default all 8; for quick tests).

    Raises:
        ValueError: as :func:`box_corners` and :func:`corner_path`.
    """
    box = box_corners(low, high)
    goal = np.clip(np.asarray(target, dtype=float), box[0], box[-1])
    values: list[tuple[float, ...] | None] = [None] * len(box)
    drops: list[float | None] = [None] * len(box)
    for i in (range(len(box)) if corners is None else corners):
        if on_corner is not None:
            on_corner(int(i), box[i])
        vals: list[float] | None = []
        for p in corner_path(start, box[i], goal, legs):
            v = best_phi_at(p)
            if v is None or not math.isfinite(float(v)):
                vals = None
                break
            vals.append(float(v))
        if vals is not None:
            values[i] = tuple(vals)
            drops[i] = corner_drop(vals, legs)
    max_drop = max((d for d in drops if d is not None), default=None)
    # 0 or None: no corner traps, so no corner is named
    worst = drops.index(max_drop) if max_drop else None
    return CornerWalks(box, goal, tuple(values), tuple(drops), max_drop, worst)
