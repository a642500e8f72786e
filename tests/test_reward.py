"""The pure reward of Eq. (6)."""

import numpy as np
import pytest

from davs.envs.reward import Visibility, is_success, potential, reward

KW = dict(t_max=200, radius=3.0, cube_threshold=0.016, ring_threshold=0.5,
          shaping_rigid=5.0, shaping_ring=5.0, final_scale=100.0)


def test_golden_success_step():
    prev = Visibility(0.0, 10, 36, 3.0)
    cur = Visibility(0.016, 18, 36, 3.0)
    r, terms = reward(prev, cur, 39, **KW)
    assert terms["final"] == 100 * (200 - 39)
    assert terms["rigid"] == pytest.approx(5.0)  # at the threshold, at distance r
    assert terms["ring"] == pytest.approx(5.0 / 36 * 8)
    assert r == terms["rigid"] + terms["ring"] + terms["final"]


def test_shaping_telescopes_and_compensates_distance():
    a = Visibility(0.004, 5, 36, 3.0)
    b = Visibility(0.010, 20, 36, 3.0)
    c = Visibility(0.002, 12, 36, 6.0)  # twice as far: 4x the weight per pixel
    r1, _ = reward(a, b, 1, **KW)
    r2, _ = reward(b, c, 2, **KW)
    direct, _ = reward(a, c, 2, **KW)
    assert r1 + r2 == pytest.approx(direct)
    _, t = reward(Visibility(0, 0, 36, 6.0), c, 1, **KW)
    assert t["rigid"] == pytest.approx(5.0 / 0.016 * 4 * 0.002)


def test_no_final_reward_without_both_thresholds():
    assert not is_success(Visibility(0.05, 10, 36, 3.0), 0.016, 0.5)
    assert not is_success(Visibility(0.01, 36, 36, 3.0), 0.016, 0.5)
    _, t = reward(Visibility(0, 0, 36, 3), Visibility(0.05, 10, 36, 3), 5, **KW)
    assert t["final"] == 0.0


POT = {k: KW[k] for k in ("radius", "cube_threshold", "shaping_rigid", "shaping_ring")}


def _random_visibilities(n: int, seed: int = 0) -> list[Visibility]:
    rng = np.random.default_rng(seed)
    return [Visibility(float(rng.uniform(0, 0.05)), int(rng.integers(0, 37)), 36,
                       float(rng.uniform(2.0, 4.5))) for _ in range(n)]


def test_shaping_terms_are_the_potential_difference():
    vis = _random_visibilities(50)
    for prev, cur in zip(vis, vis[1:], strict=False):
        _, t = reward(prev, cur, 3, **KW)
        want = potential(cur, **POT) - potential(prev, **POT)
        assert t["rigid"] + t["ring"] == pytest.approx(want, rel=1e-12, abs=1e-12)
    # The golden step: at the thresholds and at distance r the potential is 5 + 5 * 18/36.
    assert potential(Visibility(0.016, 18, 36, 3.0), **POT) == pytest.approx(7.5)
    assert potential(Visibility(0.0, 0, 0, 3.0), **POT) == 0.0  # no rim: no ring weight


def test_reward_is_bit_for_bit_the_formula_it_was():
    """The rewards before ``potential`` existed, written out: the same floats exactly."""
    def old(prev, cur, t, *, t_max, radius, cube_threshold, ring_threshold, shaping_rigid,
            shaping_ring, final_scale):
        lam = shaping_rigid / cube_threshold
        rigid = (lam * (cur.camera_cube_distance / radius) ** 2 * cur.cube_fraction
                 - lam * (prev.camera_cube_distance / radius) ** 2 * prev.cube_fraction)
        lam_d = shaping_ring / cur.ring_total if cur.ring_total else 0.0
        ring = lam_d * (cur.ring_visible - prev.ring_visible)
        ok = cur.cube_fraction >= cube_threshold and cur.ring_fraction >= ring_threshold
        final = final_scale * (t_max - t) if ok else 0.0
        return float(rigid) + float(ring) + float(final), (float(rigid), float(ring),
                                                            float(final))

    vis = _random_visibilities(200, seed=1)
    for k, (prev, cur) in enumerate(zip(vis, vis[1:], strict=False)):
        r, t = reward(prev, cur, k + 1, **KW)
        r0, t0 = old(prev, cur, k + 1, **KW)
        assert r == r0 and (t["rigid"], t["ring"], t["final"]) == t0
