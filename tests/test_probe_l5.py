"""L5 (issue 29): the walks from the EE box's corners on synthetic Phi fields of known answer,
and the probe's walk on the env with small settings."""

import math

import numpy as np
import pytest

from davs.ladder import L5_LEGS, box_corners, corner_drop, corner_path, corner_walks

LOW = np.array([-1.8, -0.4, -0.6])
HIGH = np.array([0.3, 0.4, 0.9])
START = np.zeros(3)
TARGET = np.array([-1.5, 0.0, 0.6])
TRAP = 6  # (+x high, +y high, z low): box_corners' bits 1 1 0, v3's (+0.3, +0.4, -0.6)


def test_box_corners_order_and_the_trap_corner():
    c = box_corners(LOW, HIGH)
    assert c.shape == (8, 3)
    np.testing.assert_array_equal(c[0], LOW)
    np.testing.assert_array_equal(c[7], HIGH)
    np.testing.assert_array_equal(c[TRAP], [0.3, 0.4, -0.6])
    assert len({tuple(x) for x in c}) == 8
    with pytest.raises(ValueError):
        box_corners(HIGH, LOW)


def test_corner_path_has_five_legs_each_way():
    corner = np.array([0.3, 0.4, -0.6])
    p = corner_path(START, corner, TARGET)
    assert p.shape == (2 * L5_LEGS, 3)
    np.testing.assert_allclose(p[0], corner / 5)  # the start itself is not a point
    np.testing.assert_allclose(p[L5_LEGS - 1], corner)
    np.testing.assert_allclose(p[L5_LEGS], corner + (TARGET - corner) / 5)
    np.testing.assert_allclose(p[-1], TARGET)
    steps = np.linalg.norm(np.diff(np.vstack([START, p]), axis=0), axis=1)
    np.testing.assert_allclose(steps[:5], np.linalg.norm(corner) / 5)  # equal legs
    np.testing.assert_allclose(steps[5:], np.linalg.norm(TARGET - corner) / 5)


def test_corner_drop_counts_the_way_back_only():
    # the way out falls far below the corner (index 4): not counted
    assert corner_drop([9, -9, -9, -9, 1.0, 1.5, 2, 3, 4, 5]) == 0.0
    assert corner_drop([0, 0, 0, 0, 1.0, 0.7, 0.2, 0.9, 4, 5]) == pytest.approx(0.8)
    assert corner_drop([0, 0, 0, 0, 1.0, 2, 3, 4, 5, 0.4]) == pytest.approx(0.6)  # at target
    with pytest.raises(ValueError):
        corner_drop([0.0] * 9)
    with pytest.raises(ValueError):
        corner_drop([0.0] * 9 + [math.nan])


def _bump_field(bump: float, at: np.ndarray):
    """Phi = -|p - target| (the target clipped into the box: TARGET is inside), plus
    ``bump`` within 1e-6 of the corner ``at``: a local maximum at that corner only."""
    def phi(p: np.ndarray) -> float:
        near = float(np.linalg.norm(p - at)) < 1e-6
        return -float(np.linalg.norm(p - TARGET)) + (bump if near else 0.0)
    return phi


def test_a_bump_at_one_corner_gives_its_known_drop():
    corners = box_corners(LOW, HIGH)
    d = float(np.linalg.norm(corners[TRAP] - TARGET))
    # at the corner -d + 2; one leg on -4d/5: the drop is 2 - d/5
    calls, starts = [], []
    w = corner_walks(START, LOW, HIGH, TARGET, lambda p: calls.append(p.copy()) or
                     _bump_field(2.0, corners[TRAP])(p),
                     on_corner=lambda i, c: starts.append((i, len(calls))))
    assert w.max_drop == pytest.approx(2.0 - d / 5, abs=1e-12)
    assert w.worst == TRAP
    assert [x for x in w.drops if x] == [w.drops[TRAP]]  # every other corner: 0
    assert w.values[TRAP][L5_LEGS - 1] == pytest.approx(-d + 2.0)
    assert w.values[TRAP][L5_LEGS] == pytest.approx(-0.8 * d)
    # called in path order, corner by corner, with on_corner before each walk
    assert starts == [(i, 10 * i) for i in range(8)]
    np.testing.assert_allclose(calls[10 * TRAP + 4], corners[TRAP])
    np.testing.assert_allclose(calls[10 * TRAP + 9], TARGET)


def test_a_bump_below_one_leg_of_climb_is_no_drop():
    corners = box_corners(LOW, HIGH)
    d = float(np.linalg.norm(corners[TRAP] - TARGET))
    w = corner_walks(START, LOW, HIGH, TARGET, _bump_field(0.9 * d / 5, corners[TRAP]))
    assert w.max_drop == 0.0 and w.worst is None


def test_a_monotone_field_gives_no_drop_and_a_field_that_falls_does():
    w = corner_walks(START, LOW, HIGH, TARGET, lambda p: -float(np.linalg.norm(p - TARGET)))
    assert w.max_drop == 0.0 and w.worst is None
    assert all(d == 0.0 for d in w.drops)
    # the sign: Phi = +|p - target| falls all the way from each corner to the target
    w = corner_walks(START, LOW, HIGH, TARGET, lambda p: float(np.linalg.norm(p - TARGET)))
    far = box_corners(LOW, HIGH) - TARGET
    assert w.max_drop == pytest.approx(float(np.linalg.norm(far, axis=1).max()))
    assert w.worst == int(np.argmax(np.linalg.norm(far, axis=1)))


def test_the_target_is_clipped_and_a_failed_walk_is_left_out():
    calls = []
    w = corner_walks(START, LOW, HIGH, [-5.0, 0.0, 0.6],
                     lambda p: calls.append(p.copy()) or (None if len(calls) == 3 else 0.0))
    np.testing.assert_allclose(w.target, [-1.8, 0.0, 0.6])
    np.testing.assert_allclose(calls[-1], [-1.8, 0.0, 0.6])
    assert w.values[0] is None and w.drops[0] is None  # stopped at its third point
    assert len(calls) == 3 + 7 * 10
    assert all(v is not None for v in w.values[1:]) and w.max_drop == 0.0
    only = corner_walks(START, LOW, HIGH, TARGET, lambda p: 0.0, corners=[TRAP])
    assert [v is not None for v in only.values] == [i == TRAP for i in range(8)]


def test_probe_l5_on_one_corner_of_one_scene():
    """On the env with a 2 x 2 grid and a hold of 1: the walk's 10 points are measured, the
    corner offsets are the config's EE box, and the values are Phi from the grid."""
    import gymnasium as gym

    from davs.probe import _views_phi, camera_grid, probe_l5

    env = gym.make("CubeBagClean-v4", max_steps=2000)
    try:
        cfg = env.unwrapped.config
        grid = camera_grid(cfg, 2, 2)
        r = probe_l5(env, [0], grid, hold=1, corners=[TRAP])
        per = r.per_scene
        assert per["l5_end"] == [["done" if i == TRAP else None for i in range(8)]]
        np.testing.assert_allclose(per["l5_corner_offsets"][0][TRAP],
                                   [cfg.ee_box_high[0], cfg.ee_box_high[1], cfg.ee_box_low[2]],
                                   atol=1e-9)
        vals = per["l5_phi"][0][TRAP]
        assert len(vals) == 10 and all(math.isfinite(v) for v in vals)
        # the last point is the opening target: Phi there is the grid's best, as measured now
        assert max(_views_phi(env, [env.unwrapped.view_from(p, y) for p, y in grid])) == \
            pytest.approx(vals[-1], abs=1e-4)
        assert r.l5_max_corner_drop == pytest.approx(corner_drop(vals), abs=1e-4)
        assert r.sim_failures == 0
        assert (r.l5_worst_corner is None) == (r.l5_max_corner_drop == 0.0)
        assert r.message().startswith("L5: ")
    finally:
        env.close()
