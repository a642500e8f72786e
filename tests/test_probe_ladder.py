"""Task v3's ladder measures (L2-L4 of issue 19) on synthetic traces of known answer."""

import math

import numpy as np
import pytest

from davs.ladder import (
    angle_deg,
    direction_verdict,
    ladder,
    ladder_delta,
    plateaus,
    rises,
)

D = 0.1  # delta with Eq. 6's scales: 1 % of 5 + 5


def test_delta_is_one_percent_of_the_shaping_scales():
    assert ladder_delta(5.0, 5.0) == pytest.approx(0.1)
    assert ladder_delta(0.0, 0.0) == 0.0


def test_a_flat_run_of_known_length():
    # Flat for actions 1..7, then a rise at 8 held at 9, then 3 more actions to the end.
    phi = [0.0] * 8 + [1.0] * 5
    lad = ladder(phi, D)
    assert lad.rises == (8,)
    assert lad.first_rise == 8
    assert lad.plateaus == (7, 4)  # reset..8 leaves 7; 8..end (action 13) leaves 4
    assert lad.longest_plateau == 7 and lad.n == 13
    assert lad.drawdown == 0.0


def test_plateau_lengths_catch_an_off_by_one():
    # Rises at k and m leave m - k - 1, the reset counting as a rise at 0.
    assert plateaus([3, 7], 10) == [2, 3, 2]
    assert plateaus([1, 2], 3) == [0, 0, 0]  # a rise every action: no plateau
    assert plateaus([], 5) == [4]  # no rise: one plateau, reset to the end event
    # A steady climb of delta per action rises at every action but the last, which only
    # the end event's state can confirm.
    climb = [0.1 * k for k in range(6)]
    lad = ladder(climb, D - 1e-9)
    assert lad.rises == (1, 2, 3, 4) and lad.plateaus == (0, 0, 0, 0, 1)
    lad = ladder(climb, D - 1e-9, after=0.6)
    assert lad.rises == (1, 2, 3, 4, 5) and lad.longest_plateau == 0 and lad.first_rise == 1
    with pytest.raises(ValueError):
        plateaus([3, 3], 10)
    with pytest.raises(ValueError):
        plateaus([10], 10)


def test_a_one_action_flicker_is_no_rise():
    phi = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    assert rises(phi, D) == []
    lad = ladder(phi, D)
    assert lad.longest_plateau == 5 and lad.first_rise == 6  # no rise: the end event
    assert lad.drawdown == 0.0  # the flicker never became the best


def test_the_last_action_rises_only_with_the_end_state_and_creep_counts():
    assert rises([0.0, 0.0, 0.0, 1.0], D) == []  # nothing after it confirms it
    assert rises([0.0, 0.0, 0.0, 1.0], D, after=0.5) == [3]
    assert rises([0.0, 0.0, 0.0, 1.0], D, after=0.05) == []  # the end state falls back
    lad = ladder([0.0, 0.0, 0.0], D, after=-5.0)  # the end state is no part of the trace
    assert lad.drawdown == 0.0 and lad.plateaus == (2,)
    # Gains below delta per action rise once they add up to delta over the fixed best.
    assert rises([0.0, 0.06, 0.12, 0.15, 0.2], D) == [2]


def test_the_best_becomes_the_lower_of_the_two():
    # Rise at 1 (0.5, then 0.2): the best is 0.2, not 0.5, so 0.32 rises again at 3.
    phi = [0.0, 0.5, 0.2, 0.32, 0.32]
    assert rises(phi, D) == [1, 3]
    # and falling to 0.0 after a rise whose lower value is 0.2 is a drawdown of 0.2
    assert ladder([0.0, 0.5, 0.2, 0.0], D).drawdown == pytest.approx(0.2)


def test_a_drawdown_of_0_6():
    phi = [0.0, 0.5, 0.5, -0.1, 0.2, 0.2]
    lad = ladder(phi, D)
    assert lad.rises == (1,)
    assert lad.drawdown == pytest.approx(0.6)
    # from the reset: Phi falls 0.6 below its value at reset
    assert ladder([1.0, 0.7, 0.4, 0.8], D).drawdown == pytest.approx(0.6)


def test_drawdown_sign():
    # A climb never falls below its best: 0, not the (negative) best - Phi.
    assert ladder([0.0, 1.0, 1.0, 2.0, 2.0], D).drawdown == 0.0
    # Rising above the best without a confirmed rise is no drawdown either.
    assert ladder([0.0, 0.05, 0.09], D).drawdown == 0.0
    assert ladder([0.0, -0.3], D).drawdown == pytest.approx(0.3)


def test_bad_traces_are_value_errors():
    for bad in ([], [[0.0, 1.0]], [0.0, math.nan]):
        with pytest.raises(ValueError):
            ladder(bad, D)
    with pytest.raises(ValueError):
        ladder([0.0], -1.0)
    lad = ladder([0.3], D)  # the end event right after the reset
    assert lad.plateaus == (0,) and lad.first_rise == 1


def _in_plane(deg: float) -> np.ndarray:
    return np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg)), 0.0])


def test_a_direction_at_59_degrees_counts_and_at_61_does_not():
    dirs = np.array([_in_plane(59.0), _in_plane(61.0), -_in_plane(0.0)])
    opening = [2.0, 0.0, 0.0]  # any length
    assert angle_deg(dirs[0], opening) == pytest.approx(59.0)
    v = direction_verdict([1.0, 0.5, 0.0], 0.0, dirs, opening, D)
    assert v.towards_opening and v.best_index == 0
    assert v.margin == pytest.approx(0.5) and v.best_angle_deg == pytest.approx(59.0)
    w = direction_verdict([0.5, 1.0, 0.0], 0.0, dirs, opening, D)
    assert not w.towards_opening and w.best_index == 1
    assert w.margin == pytest.approx(-0.5)


def test_the_margin_must_reach_two_delta_over_rest_and_outside():
    dirs = np.array([_in_plane(0.0), _in_plane(30.0), _in_plane(90.0)])
    # beats the outside direction by 0.5 but the rest pose by 0.15 < 2 delta
    v = direction_verdict([1.0, 0.9, 0.5], 0.85, dirs, [1, 0, 0], D)
    assert not v.towards_opening and v.margin == pytest.approx(0.15)
    # exactly 2 delta passes (0.25 apart with delta 0.125, exact in floats)
    assert direction_verdict([0.5, 0.0, 0.25], 0.0, dirs, [1, 0, 0], 0.125).towards_opening
    # another direction inside the cone may be close: only the outside ones and rest count
    assert direction_verdict([1.0, 0.99, 0.5], 0.0, dirs, [1, 0, 0], D).towards_opening


def test_a_tie_does_not_count():
    dirs = np.array([_in_plane(0.0), _in_plane(120.0)])
    # with a direction outside the cone
    v = direction_verdict([1.0, 1.0], 0.0, dirs, [1, 0, 0], D)
    assert not v.towards_opening and v.margin == 0.0
    # with the rest pose (v2: every grid's best sees the whole rim at rest)
    assert not direction_verdict([1.0, 0.0], 1.0, dirs, [1, 0, 0], D).towards_opening
    # even with delta 0
    assert not direction_verdict([1.0, 1.0], 0.0, dirs, [1, 0, 0], 0.0).towards_opening
    assert direction_verdict([1.0, 0.9], 0.0, dirs, [1, 0, 0], 0.0).towards_opening


def test_direction_verdict_on_the_probe_directions():
    from davs.probe import probe_directions

    dirs = probe_directions()
    opening = np.array([1.6, 0.0, 0.6])  # v2's oracle target offset
    angles = [angle_deg(d, opening) for d in dirs]
    phi = np.full(14, 4.0)
    phi[0] = 5.0  # +x, 20.6 deg from the opening direction
    v = direction_verdict(phi, 4.5, dirs, opening, D)
    assert v.towards_opening and v.best_index == 0
    assert v.best_angle_deg == pytest.approx(angles[0])
    with pytest.raises(ValueError):
        direction_verdict(phi, 4.5, dirs, [0, 0, 0], D)
    with pytest.raises(ValueError):
        direction_verdict(phi[:5], 4.5, dirs, opening, D)


def test_opening_direction_from_success_or_target():
    from davs.methods.scripted import make_scripted
    from davs.probe import opening_direction

    orc = make_scripted("oracle", task_version=2)
    rest = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(opening_direction(orc, rest, rest, rest + [1.5, 0, 0.5]),
                               [1.5, 0, 0.5])
    np.testing.assert_allclose(opening_direction(orc, rest, rest, None), orc.open_offset)
    v0 = make_scripted("oracle", task_version=0)
    np.testing.assert_allclose(opening_direction(v0, rest, rest, None), v0.open_velocity)


def test_phi_from_info_and_view_pay_the_shaping_terms():
    """On the env: the rigid + ring terms of each step are the change of Phi read from
    ``info``, and ``view_from`` at the camera's own pose reads the same Phi."""
    import gymnasium as gym

    from davs.probe import _views_phi, phi_from_info

    env = gym.make("CubeBagClean-v2")
    try:
        cfg = env.unwrapped.config
        _, info = env.reset(seed=0)
        prev = phi_from_info(info, cfg)
        for a in ([0, 0, 0, 1, 0], [1, 0, 1, 0, -1], [1, 0, 1, 1, 1]):
            _, _, _, _, info = env.step(np.array(a, dtype=np.float32))
            cur = phi_from_info(info, cfg)
            assert cur == pytest.approx(info["potential"], abs=1e-12)  # the env's own Phi
            t = info["reward_terms"]
            assert t["rigid"] + t["ring"] == pytest.approx(cur - prev, abs=1e-12)
            prev = cur
        pitch, yaw = np.degrees(info["camera_pitch_yaw"])
        view = env.unwrapped.view_from(pitch, yaw)
        assert _views_phi(env, [view])[0] == pytest.approx(prev, abs=1e-12)
        assert view["potential"] == pytest.approx(prev, abs=1e-12)
    finally:
        env.close()


L_KEYS = ("l1_birth_ring_over_threshold", "l1_max_ring_at_rest_over_threshold",
          "l2_median_longest_plateau", "l2_max_longest_plateau", "l2_max_first_rise",
          "l2_max_drawdown", "l3_median_longest_plateau", "l3_max_longest_plateau",
          "l3_max_first_rise", "l3_max_drawdown", "l4_fraction_towards_opening",
          "l4_median_margin")


def test_probe_summary_has_the_l_keys():
    from davs.probe import L4_DISTANCE, T2_DISTANCE, ProbeResult

    assert set(L_KEYS) <= set(ProbeResult.__dataclass_fields__)
    assert L4_DISTANCE == 0.3 and T2_DISTANCE == 0.45


@pytest.mark.slow
def test_probe_task_measures_l1_to_l4_on_one_scene(tmp_path, capsys):
    """On v2 (issue 19): the whole rim shows at birth, Phi drops while the flap is lifted,
    and every L4 direction at best ties the rest pose."""
    import json

    from davs.cli import main

    out = tmp_path / "probe.json"
    assert main(["probe-task", "--env", "CubeBagClean-v2", "--episodes", "1",
                 "--properties", "l1,l2,l3,l4", "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    per = json.loads(out.read_text())["per_scene"]
    assert s["ladder_delta"] == pytest.approx(0.1)
    assert s["l1_birth_ring_over_threshold"] > 0.5  # v2 fails L1
    assert s["l2_max_first_rise"] > 5 and s["l2_max_drawdown"] > 0.5  # and L2
    assert per["l3_end"] == ["opened"] and s["l3_max_longest_plateau"] is not None
    assert len(per["l4_best_phi"][0]) == 14 and s["l4_fraction_towards_opening"] == 0.0
    assert s["l4_median_margin"] <= 0.0
    assert s["t2_max_cube_over_threshold"] is None and s["l5_max_corner_drop"] is None
    phi = per["l2_phi"][0]
    assert len(phi) == per["t5_oracle_lengths"][0] + 1  # reset .. the success state
