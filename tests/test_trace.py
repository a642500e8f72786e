"""Tests of ``davs evaluate --trace``: per-step trajectories and the behaviour summary."""

from __future__ import annotations

import json

import numpy as np
import pytest

from davs.cli import main
from davs.experiments.trace import TraceRecorder, summarize_behaviour, write_trace


def _info(pitch_deg, yaw_deg, ee, cube, ring, rterms=(0.0, 0.0, 0.0)):
    return {"camera_pitch_yaw": np.radians([pitch_deg, yaw_deg]),
            "ee_world": np.asarray(ee, float) + [1.0, 2.0, 3.0],
            "ee_rest_world": np.array([1.0, 2.0, 3.0]),
            "cube_fraction": cube, "ring_fraction": ring,
            "reward_terms": dict(zip(("rigid", "ring", "final"), rterms, strict=True))}


def _synthetic() -> dict[str, np.ndarray]:
    rec = TraceRecorder(max_steps=4)
    # episode 0: 2 steps, the EE rises to 0.3 then comes back to 0.1
    rec.on_step({}, _info(-35, 60, [0, 0, 0], 0.0, 0.1), None)
    rec.on_step({}, _info(-37, 61, [0.1, 0, 0.3], 0.01, 0.2, (0.5, 0.25, 0)), np.zeros(5))
    rec.on_step({}, _info(-39, 62, [0.2, -0.1, 0.1], 0.03, 0.6, (1, 0, 196)), np.zeros(5))
    rec.end_episode(seed=7, length=2, success=True)
    # episode 1: 4 steps (the full budget), the EE goes down only
    rec.on_step({}, _info(-35, 60, [0, 0, 0], 0.0, 0.0), None)
    for t in range(1, 5):
        rec.on_step({}, _info(-35 - t, 60, [0, 0, -0.1 * t], 0.0, 0.05 * t), np.zeros(5))
    rec.end_episode(seed=8, length=4, success=False)
    return rec.arrays()


def test_trace_rows_layout_and_padding():
    tr = _synthetic()
    assert tr["seed"].tolist() == [7, 8] and tr["length"].tolist() == [2, 4]
    assert tr["success"].tolist() == [True, False]
    assert tr["camera_pitch_yaw_deg"].shape == (2, 5, 2)
    # pitch first, then yaw
    np.testing.assert_allclose(tr["camera_pitch_yaw_deg"][0, :3], [[-35, 60], [-37, 61],
                                                                    [-39, 62]])
    assert np.isnan(tr["camera_pitch_yaw_deg"][0, 3:]).all()
    # offsets are relative to the rest position, in x, y, z order
    np.testing.assert_allclose(tr["ee_offset_world"][0, 2], [0.2, -0.1, 0.1])
    # the reward of a row is the step that led to it; row 0 (reset) and padding are 0
    np.testing.assert_allclose(tr["reward"][0], [0, 0.75, 197, 0, 0])
    np.testing.assert_allclose(tr["ring_fraction"][1], [0, 0.05, 0.1, 0.15, 0.2])


def test_behaviour_summary_golden():
    b = summarize_behaviour(_synthetic())
    assert b["episodes"] == 2
    assert b["ee_max_lift"]["max"] == pytest.approx(0.3)
    assert b["ee_max_lift"]["min"] == pytest.approx(0.0)  # episode 1 only goes down
    assert b["ee_final_offset_z"]["mean"] == pytest.approx((0.1 - 0.4) / 2)
    assert b["ee_final_offset_x"]["mean"] == pytest.approx(0.1)
    assert b["ee_max_displacement"]["max"] == pytest.approx(0.4)
    assert b["camera_final_pitch_deg"]["mean"] == pytest.approx((-39 - 39) / 2)
    assert b["camera_final_yaw_deg"]["mean"] == pytest.approx((62 + 60) / 2)
    assert b["max_cube_fraction"]["max"] == pytest.approx(0.03)
    assert b["max_ring_fraction"]["mean"] == pytest.approx((0.6 + 0.2) / 2)


def test_trace_errors():
    with pytest.raises(ValueError, match="no episode"):
        summarize_behaviour(TraceRecorder(3).arrays())
    rec = TraceRecorder(3)
    with pytest.raises(RuntimeError):
        rec.end_episode(0, 1, False)


def test_write_trace_keeps_the_name(tmp_path):
    p = write_trace(tmp_path / "t.trace", _synthetic())
    assert p.name == "t.trace"
    with np.load(p) as z:
        np.testing.assert_array_equal(z["length"], [2, 4])


def test_evaluate_trace_matches_the_episodes(tmp_path, capsys):
    """The oracle on two v1 scenes: the trace agrees with the evaluation rows step for step."""
    out, trace = tmp_path / "e.json", tmp_path / "t.npz"
    assert main(["evaluate", "--policy", "oracle", "--env", "CubeBagClean-v1", "--episodes",
                 "2", "--seed-start", "3", "--out", str(out), "--trace", str(trace)]) == 0
    assert "behaviour (mean ± std over episodes): ee_max_lift" in capsys.readouterr().out
    res = json.loads(out.read_text())
    with np.load(trace) as z:
        tr = {k: z[k] for k in z.files}
    assert tr["seed"].tolist() == [3, 4]
    for i, ep in enumerate(res["episodes"]):
        n = ep["length"]
        assert tr["length"][i] == n and tr["success"][i] == ep["success"]
        assert not np.isnan(tr["cube_fraction"][i, : n + 1]).any()
        assert np.isnan(tr["cube_fraction"][i, n + 1:]).all()
        # the per-step rewards add up to the episode's return, undiscounted and discounted
        assert tr["reward"][i].sum() == pytest.approx(ep["reward"])
        g = 0.99 ** np.arange(n)
        assert (tr["reward"][i, 1: n + 1] * g).sum() == pytest.approx(ep["discounted_return"])
    # fixed birth: the camera starts at camera_fixed_deg (pitch, yaw), the EE at its rest
    np.testing.assert_allclose(tr["camera_pitch_yaw_deg"][:, 0], [[-35, 60], [-35, 60]],
                               atol=1e-6)
    np.testing.assert_allclose(tr["ee_offset_world"][:, 0], 0.0, atol=0.02)
    # the oracle opens the bag: the EE rises and a success ends on a visible cube
    assert res["behaviour"]["ee_max_lift"]["min"] > 0.05
    ok = tr["success"]
    assert ok.any()
    last = tr["length"][ok]
    assert (tr["cube_fraction"][ok, last] >= 0.02).all()


def _ladder_trace() -> dict[str, np.ndarray]:
    """Two episodes with known camera paths, cube sightings, openings and potentials."""
    rec = TraceRecorder(max_steps=6)

    def step(pitch, yaw, cube, phi, mouth, first=False):
        info = _info(pitch, yaw, [0, 0, 0], cube, 0.5)
        info.update(potential=phi, mouth_area=mouth)
        rec.on_step({}, info, None if first else np.zeros(5))

    # episode 0 (success at action 5): the camera climbs 1 deg of pitch per action; Phi
    # rises at actions 1 and 2, stays flat over 3 and 4 (a plateau of 2), and the end
    # (action 5) is high; the mouth opens 0.3 -> 0.5; a cube pixel from row 3.
    phis = [0.0, 0.5, 1.0, 1.0, 1.0, 3.0]
    for t, phi in enumerate(phis):
        step(-35 - t, 60, 0.0 if t < 3 else 0.01, phi, 0.3 + 0.04 * t, first=t == 0)
    rec.end_episode(seed=0, length=5, success=True)
    # episode 1 (the full 6 actions, no success): the yaw turns 2 deg per action at a pitch
    # of 0 (the equator, where a degree of yaw is a degree of arc); Phi falls by 0.6 after
    # birth and never rises; no cube pixel; the mouth stays shut at 0.2.
    for t in range(7):
        step(0.0 - 1e-9, 60 + 2 * t, 0.0, 0.0 if t == 0 else -0.6, 0.2, first=t == 0)
    rec.end_episode(seed=1, length=6, success=False)
    return rec.arrays()


def test_behaviour_summary_reads_the_camera_path_the_opening_and_the_ladder():
    b = summarize_behaviour(_ladder_trace(), delta=0.1)
    path = b["camera_path_deg"]
    assert path["min"] == pytest.approx(5.0)  # episode 0: 5 actions of 1 deg of pitch
    assert path["max"] == pytest.approx(12.0)  # episode 1: 6 actions of 2 deg at the equator
    assert b["episodes_with_cube_pixel"] == 1
    assert b["first_cube_pixel_step"]["mean"] == 3
    assert b["mouth_area_birth"]["mean"] == pytest.approx((0.3 + 0.2) / 2)
    assert b["mouth_area_max"]["max"] == pytest.approx(0.5)
    assert b["mouth_area_final"]["min"] == pytest.approx(0.2)
    assert b["potential_birth"]["mean"] == 0.0
    assert b["potential_max"]["max"] == 3.0 and b["potential_final"]["min"] == -0.6
    # episode 0: rises at 1 and 2, then the plateau 3..4 up to the end event at 5
    # episode 1: no rise, one plateau of 6 - 1 actions; drawdown 0.6
    lp, fr, lr, dd = (b[f"potential_{k}"] for k in ("longest_plateau", "first_rise",
                                                     "last_rise", "drawdown"))
    assert (lp["min"], lp["max"]) == (2, 5)
    assert (fr["min"], fr["max"]) == (1, 6)
    assert (lr["min"], lr["max"]) == (0, 2)
    assert (dd["min"], dd["max"]) == (0.0, pytest.approx(0.6))


def test_behaviour_summary_of_an_old_trace_without_potential():
    tr = _synthetic()
    b = summarize_behaviour(tr)
    assert "potential_birth" not in b and "mouth_area_max" not in b
    assert b["episodes_with_cube_pixel"] == 1 and b["first_cube_pixel_step"]["mean"] == 1
