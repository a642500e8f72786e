"""The pure reward of Eq. (6)."""

import pytest

from davs.envs.reward import Visibility, is_success, reward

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
