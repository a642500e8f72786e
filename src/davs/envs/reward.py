"""The reward of the paper's Eq. (6), as a pure function.

``r_t = lambda_r dA_rigid + lambda_d dN_ring + lambda_f I(A_rigid, A_ring, t)``

* The two shaping terms are potential-based (Ng et al. 1999): each is the change of a
  potential between consecutive steps, so over an episode they telescope and add about
  ``shaping_rigid + shaping_ring`` (10 by default), small against the final term.
* ``lambda_r`` compensates the camera-cube distance: the cube's pixel fraction shrinks as
  ``1 / d^2``, so the rigid potential is ``Phi_r = lambda_rigid * (d / r)^2 * A_rigid`` with
  ``lambda_rigid = shaping_rigid / success_cube_fraction``.
* ``lambda_d = shaping_ring / N`` per visible rim vertex.
* Together, the potential whose differences the two shaping terms pay is
  ``Phi = lambda_r (d / r)^2 A_rigid + lambda_d N_visible`` (:func:`potential`); ``reward``
  pays ``Phi_r(cur) - Phi_r(prev)`` and ``lambda_d (N_cur - N_prev)``, the two parts of
  ``Phi(cur) - Phi(prev)``, with the weights of :func:`_weights` (the one place for them).
* ``lambda_f = final_scale * (T_max - t)`` with ``t`` the 1-based step; ``I`` is 1 when both
  visibilities pass their thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Visibility", "is_success", "potential", "reward"]


@dataclass(frozen=True)
class Visibility:
    """What the camera sees at one step.

    Attributes:
        cube_fraction: ``A_rigid``, visible cube pixels over image pixels.
        ring_visible: ``N_ring``, visible rim vertices.
        ring_total: ``N``, rim vertices.
        camera_cube_distance: distance from the camera to the cube centre (units).
    """

    cube_fraction: float
    ring_visible: int
    ring_total: int
    camera_cube_distance: float

    @property
    def ring_fraction(self) -> float:
        return self.ring_visible / self.ring_total if self.ring_total else 0.0


def is_success(vis: Visibility, cube_threshold: float, ring_threshold: float) -> bool:
    """``I(A_rigid, A_ring)``: both visibilities at or above their thresholds."""
    return vis.cube_fraction >= cube_threshold and vis.ring_fraction >= ring_threshold


def _weights(ring_total: int, cube_threshold: float, shaping_rigid: float,
             shaping_ring: float) -> tuple[float, float]:
    """``(lambda_r, lambda_d)``: the rigid potential's weight and the ring's per vertex."""
    lam_rigid = shaping_rigid / cube_threshold
    lam_d = shaping_ring / ring_total if ring_total else 0.0
    return lam_rigid, lam_d


def _rigid_potential(vis: Visibility, radius: float, lam_rigid: float) -> float:
    return lam_rigid * (vis.camera_cube_distance / radius) ** 2 * vis.cube_fraction


def potential(vis: Visibility, *, radius: float, cube_threshold: float, shaping_rigid: float,
              shaping_ring: float) -> float:
    """``Phi = lambda_r (d / r)^2 A_rigid + (shaping_ring / N) N_visible``: the potential whose
    differences the shaping terms of :func:`reward` pay.

    Args:
        vis: the visibility at one state and camera pose.
        radius: the camera sphere's radius ``r``.
        cube_threshold: ``success_cube_fraction``; ``lambda_r = shaping_rigid /
            cube_threshold``.
        shaping_rigid, shaping_ring: the shaping scales.

    Returns:
        ``Phi``; ``reward(prev, cur, ...)``'s ``rigid + ring`` equals
        ``potential(cur) - potential(prev)`` up to rounding (same ``ring_total``).
    """
    lam_rigid, lam_d = _weights(vis.ring_total, cube_threshold, shaping_rigid, shaping_ring)
    return float(_rigid_potential(vis, radius, lam_rigid) + lam_d * vis.ring_visible)


def reward(
    prev: Visibility,
    cur: Visibility,
    t: int,
    *,
    t_max: int,
    radius: float,
    cube_threshold: float,
    ring_threshold: float,
    shaping_rigid: float,
    shaping_ring: float,
    final_scale: float,
) -> tuple[float, dict[str, float]]:
    """Reward of step ``t`` (1-based) going from ``prev`` to ``cur``.

    Returns:
        ``(reward, terms)`` with ``terms = {"rigid", "ring", "final"}`` summing exactly to
        ``reward``.
    """
    # The two parts of potential(cur) - potential(prev). The ring part is lambda_d times the
    # change of the (integer) count, as it always was: bit for bit the same rewards.
    lam_rigid, lam_d = _weights(cur.ring_total, cube_threshold, shaping_rigid, shaping_ring)
    rigid = _rigid_potential(cur, radius, lam_rigid) - _rigid_potential(prev, radius, lam_rigid)
    ring = lam_d * (cur.ring_visible - prev.ring_visible)
    success = is_success(cur, cube_threshold, ring_threshold)
    final = final_scale * (t_max - t) if success else 0.0
    terms = {"rigid": float(rigid), "ring": float(ring), "final": float(final)}
    # Sum in a fixed order so that reward == sum(terms.values()) exactly.
    total = terms["rigid"] + terms["ring"] + terms["final"]
    return total, terms
