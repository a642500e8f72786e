"""RealCubeBagEnv on the sim backend: the sim env's spaces, sensor-only observations, the
sim lab's cameras, and a tiny deploy."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("cv2")

from davs.envs.config import CubeBagConfig  # noqa: E402
from davs.real.config import load_config  # noqa: E402
from davs.real.env import RealCubeBagEnv  # noqa: E402
from davs.real.sim import SimLab, SimSceneReset  # noqa: E402

CFG = load_config()


def _env(env_id="CubeBagClean-v1", soi_source="overhead", **kw):
    ec = CubeBagConfig.for_env(env_id, **kw)
    cfg = CFG.replace(soi_source=soi_source)
    lab = SimLab(cfg, env_id, ec)
    return lab, RealCubeBagEnv(lab.rig(soi_source), cfg, ec, SimSceneReset(lab))


@pytest.mark.parametrize("env_id,kw", [("CubeBagClean-v1", {}), ("CubeBagObst-v1", {}),
                                       ("CubeBagClean-v0", {}),
                                       ("CubeBagClean-v1", {"image_size": 48})])
def test_spaces_equal_the_sim_envs(env_id, kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        sim = gym.make(env_id, **kw)
        lab, env = _env(env_id, **kw)
    try:
        assert env.observation_space == sim.observation_space
        assert env.action_space == sim.action_space
    finally:
        sim.close()
        env.close()


def test_radius_mismatch_is_refused():
    ec = CubeBagConfig.for_env("CubeBagClean-v1")
    cfg = CFG.replace(radius_m=0.7)
    lab = SimLab(cfg, "CubeBagClean-v1", ec)
    try:
        with pytest.raises(ValueError, match="3.500 units"):
            RealCubeBagEnv(lab.rig("overhead"), cfg, ec, SimSceneReset(lab))
    finally:
        lab.close()


def test_sim_camera_depth_and_scale_golden():
    lab, env = _env()
    try:
        env.reset(seed=0)
        f = lab.overhead.frame()
        assert f.color_rgb.shape == (480, 640, 3) and f.depth_m.shape == (480, 640)
        assert f.intrinsics == CFG.overhead.intrinsics()
        # The overhead looks straight down from 1.0 m above the sphere centre; the floor's
        # top (PyBullet z = 0) is focus_z units below the centre: a flat depth at the corners.
        want = 1.0 + lab.env.camera.focus_world[2] * CFG.scale_m_per_unit
        np.testing.assert_allclose(f.depth_m[[0, 0, -1, -1], [0, -1, 0, -1]], want, atol=2e-3)
    finally:
        env.close()


def test_perceived_soi_is_close_to_the_true_rim_and_obs_valid():
    lab, env = _env("CubeBagClean-v0")
    try:
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        gt = lab.ground_truth()
        from davs.real.deploy import polyline_distance

        soi = info["soi_world"]
        assert len(soi) >= 24  # of 36 bins: the closed, pinched mouth hides some
        assert polyline_distance(soi, gt["rim_world"]).max() < 0.08  # units
        # In the fixed birth the cube is hidden: neither perceived nor true success.
        assert not info["success"] and not gt["success"]
        # The camera obs is the measured pose, normalised as in the sim (-35, 60 deg).
        sim_cam = (2 * (-35 + 89) / 59 - 1, 2 * (60 - 45) / 90 - 1)
        np.testing.assert_allclose(obs["camera"], sim_cam, atol=1e-5)
        np.testing.assert_allclose(obs["ee"], [-1 + 2 * 0.1 / 1.5, 0, -1 + 2 * 0.8 / 1.2],
                                   atol=0.02)
        obs2, r, term, trunc, info2 = env.step(np.array([0, 0, 1.0, 1.0, 0.0], np.float32))
        assert env.observation_space.contains(obs2)
        # The camera climbed one 5-degree step, as the sim's would.
        assert math.degrees(info2["camera_pitch_yaw"][0]) == pytest.approx(-40.0, abs=1e-6)
        # The actor was sent up by a full-speed action, 2 units/s * 16 ms = 0.032 units; from
        # rest, under the sim's force limit, it gets part of the way (the sim env's own first
        # step: 0.008).
        dz = info2["ee_world"][2] - info["ee_world"][2]
        assert 0.005 < dz <= 0.0325
        np.testing.assert_allclose(info2["ee_world"][:2], info["ee_world"][:2], atol=2e-3)
        assert info2["commands"]["perceiver"] is not None and len(info2["commands"]["actor"]) == 6
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([np.nan, 0, 0, 0, 0]))
    finally:
        env.close()


def test_the_real_envs_reward_pays_the_change_from_the_last_view_to_this_one():
    lab, env = _env("CubeBagClean-v0")
    try:
        _, info0 = env.reset(seed=3)
        # one camera step up: the perceived rim loses a vertex (26 -> 25 of 36)
        _, r, _, _, info1 = env.step(np.array([0, 0, 0, 1.0, 0.0], np.float32))
        assert info1["ring_visible"] != info0["ring_visible"]
        terms = info1["reward_terms"]
        want = env.env_config.shaping_ring * (info1["ring_fraction"] - info0["ring_fraction"])
        assert terms["ring"] == pytest.approx(want, rel=1e-9)
        assert terms["rigid"] == 0.0 == terms["final"]  # the cube is hidden, as in the sim
        assert r == sum(terms.values())
    finally:
        env.close()


def test_perceiver_source_sees_a_partial_ring():
    lab, env = _env("CubeBagClean-v0", soi_source="perceiver")
    try:
        obs, info = env.reset(seed=0)
        n_own = len(info["soi_world"])
        assert 5 <= n_own < 36  # only part of the rim from the side view
        assert env.rig.overhead is None
    finally:
        env.close()


def test_protective_stop_on_the_sim_arm_halts_the_env():
    from davs.real.fake_ur import PROTECTIVE_STOP_BITS
    from davs.real.interfaces import SafetyStatus
    from davs.real.safety import SafetyStop

    lab, env = _env("CubeBagClean-v0")
    try:
        env.reset(seed=0)
        lab.actor.status = SafetyStatus(PROTECTIVE_STOP_BITS)
        with pytest.raises(SafetyStop, match="actor: safety status protective_stopped"):
            env.step(np.zeros(5, np.float32))
        lab.actor.status = SafetyStatus(1)
        with pytest.raises(SafetyStop):  # latched
            env.step(np.zeros(5, np.float32))
    finally:
        env.close()


def test_tiny_sim_deploy_reports_truth_and_soi_error(tmp_path):
    from davs.real.deploy import deploy

    out = tmp_path / "d.json"
    res = deploy("results/v0/clean_fixcam_fixee/davs_seed0", backend="sim", episodes=1,
                 seed_start=5, out=out)
    s, row, m = res["summary"], res["episodes"][0], res["meta"]
    assert out.is_file()
    assert m["env_id"] == "CubeBagClean-v0" and m["task_version"] == 0  # the trained env
    assert m["method"] == "davs" and m["backend"] == "sim"
    assert row["seed"] == 5 and row["gt_success"] is not None
    assert 0 < s["soi_error_mean"] <= s["soi_error_max"] < 0.2
    assert 0 <= row["davs_centroid_error_deg"] < 15 and row["davs_direction_error_deg"] >= 0
    assert row["length"] <= 200 and isinstance(row["success"], bool)
    # The events by kind add up to the count, per episode and in the summary.
    assert sum(row["safety_event_counts"].values()) == row["safety_events"]
    assert s["safety_event_counts"] == row["safety_event_counts"]


def test_event_counts_golden():
    from davs.real.deploy import event_counts

    assert event_counts(["actor: step 21.3 mm cut to 15.0 mm", "perceiver: step scaled to "
                         "0.42 (max_step_m 0.07 m)", "actor: step 17.9 mm cut to 15.0 mm",
                         "actor: target clamped to the rig's box"]) == {
        "actor: step # mm cut to # mm": 2,
        "actor: target clamped to the rig's box": 1,
        "perceiver: step scaled to # (max_step_m # m)": 1,
    }
    assert event_counts([]) == {}


def test_rim_paint_sits_on_the_rim_and_leaves_the_physics_alone():
    import davs  # noqa: F401
    from davs.sim.markers import RimPaint

    nodes = []
    for paint in (False, True):
        env = gym.make("CubeBagClean-v1").unwrapped
        try:
            env.reset(seed=1)
            if paint:
                rp = RimPaint(env.scene)
                rp.attach()
                rim = env.scene.bag_nodes_world()[env.scene.mesh.rim]
                np.testing.assert_allclose(rp.points()[::rp.per_edge], rim)
            for _ in range(5):
                env.scene.step(np.array([1.0, 0.0, 1.0]))
            nodes.append(env.scene.bag_nodes_world())
        finally:
            env.close()
    np.testing.assert_array_equal(nodes[0], nodes[1])


def test_polyline_distance_golden():
    from davs.real.deploy import polyline_distance

    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    d = polyline_distance(np.array([[0.5, 0.5, 0], [0.5, 0, 0], [0.2, 1.0, 0.3],
                                    [-1.0, 0.5, 0]]), square)
    np.testing.assert_allclose(d, [0.5, 0.0, 0.3, 1.0])  # the closing edge counts too


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_the_next_reset_brings_the_camera_back_to_its_fixed_birth_from_the_pole():
    """A reset's camera path scaled down near the pole (the rotation limit) used to end
    short: the second episode started some 15 degrees from the fixed birth."""
    lab, env = _env("CubeBagClean-v3")
    try:
        env.reset(seed=0)
        up_and_round = np.array([0, 0, 0, 1, 1], dtype=np.float32)
        for _ in range(45):  # to the top of the camera's range, turning
            _, _, term, trunc, info = env.step(up_and_round)
            if term or trunc:
                break
        assert info["camera_pitch_yaw"][0] < math.radians(-85)
        _, info = env.reset(seed=1)
        birth = np.radians(env.env_config.camera_fixed_deg)
        np.testing.assert_allclose(info["camera_pitch_yaw"], birth, atol=math.radians(0.3))
    finally:
        env.close()


@pytest.mark.parametrize("env_id,focus", [("CubeBagClean-v3", (-0.6, 0.0, -0.3)),
                                          ("CubeBagClean-v0", (0.0, 0.0, 0.0))])
def test_the_rim_is_binned_about_v0_less_the_tasks_focus_offset(env_id, focus):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        lab, env = _env(env_id)
    try:
        np.testing.assert_allclose(env.perception.axis_world_units,
                                   CFG.centre_world_units - np.asarray(focus))
    finally:
        env.close()


# ---------------------------------------------------------------- the prior SOI
#: the prior (the tote's rim at rest) against the sim's SOI at reset, both from V0: measured
#: on CubeBagClean-v5, scenes 0-19, at most 0.19 units per vertex with fixed births and 0.21
#: with random ones (the settling the rest shape has not had), the DAVS centroid at the birth
#: camera at most 2.1 and 4.3 deg off (davs.real.prior's header); pinned with some margin
PRIOR_TOL_UNITS = 0.25
PRIOR_TOL_CENTROID_DEG = 5.0


@pytest.mark.parametrize("kw,seeds", [({}, (0, 1)),
                                      ({"camera_birth": "random", "ee_birth": "random"}, (2,))])
def test_the_prior_is_the_sim_env_soi_at_reset_within_the_measured_tolerance(kw, seeds):
    from davs.geometry import sphere
    from davs.geometry.davs import build_davs
    from davs.real.prior import rest_rim_from_focus

    sim = gym.make("CubeBagClean-v5", image_size=36, **kw)
    try:
        prior = rest_rim_from_focus(sim.unwrapped.config)
        assert prior.shape == (36, 3) and np.isfinite(prior).all()
        for seed in seeds:
            _, info = sim.reset(seed=seed)
            v0 = info["focus_world"]
            d = np.linalg.norm(info["soi_world"] - v0 - prior, axis=1)  # vertex by vertex
            assert d.max() < PRIOR_TOL_UNITS, (seed, d.max())
            args = (info["camera_world"], v0, info["sphere_radius"])
            a, b = build_davs(info["soi_world"], *args), build_davs(prior + v0, *args)
            deg = math.degrees(float(sphere.angle_between(a.centroid - v0, b.centroid - v0)))
            assert deg < PRIOR_TOL_CENTROID_DEG, (seed, deg)
    finally:
        sim.close()


def test_the_real_env_hands_the_prior_and_the_davs_camera_moves_at_birth():
    """With the perceiver's own SOI the lid hides the rim at birth: no SOI perceived, so the
    DAVS is the prior's (the tote's rim at rest about the config's centre, where the lab's
    true rim is) and the camera moves at the first step."""
    from davs.methods.wrappers import make_env
    from davs.real.env import ENV_ID
    from davs.real.prior import rest_rim_from_focus

    ec = CubeBagConfig.for_env("CubeBagClean-v5")
    cfg = CFG.replace(soi_source="perceiver")
    lab = SimLab(cfg, "CubeBagClean-v5", ec)
    env = make_env(ENV_ID, {"rig": lab.rig("perceiver"), "config": cfg, "env_config": ec,
                            "scene_reset": SimSceneReset(lab)}, "davs", stats=False)
    try:
        _, info = env.reset(seed=0)
        prior = info["soi_prior_world"]
        np.testing.assert_allclose(prior, rest_rim_from_focus(ec) + CFG.centre_world_units)
        rim = lab.ground_truth()["rim_world"]
        assert np.linalg.norm(rim - prior, axis=1).max() < PRIOR_TOL_UNITS
        assert len(info["soi_world"]) == 0
        assert info["davs_soi_source"] == "prior" and info["davs_fallback"] == 0
        _, _, _, _, info1 = env.step(np.array([0, 0, 0, 0.0, 1.0], np.float32))
        assert math.hypot(*info1["camera_action_env"]) == pytest.approx(1.0)
        moved = np.degrees(np.abs(info1["camera_pitch_yaw"] - info["camera_pitch_yaw"]))
        assert moved.max() > 1.0
        np.testing.assert_array_equal(info1["soi_prior_world"], prior)
    finally:
        env.close()


def test_the_configs_prior_overrides_the_sim_totes():
    import dataclasses

    pts = ((0.1, -0.1, 0.26), (0.15, 0.0, 0.26), (0.1, 0.1, 0.26), (0.05, 0.0, 0.26))
    cfg = CFG.replace(perception=dataclasses.replace(CFG.perception, prior_soi_world_m=pts))
    lab, env = _env("CubeBagClean-v5")
    try:
        env2 = RealCubeBagEnv(lab.rig("overhead"), cfg, env.env_config, SimSceneReset(lab))
        np.testing.assert_allclose(env2.soi_prior_world, np.asarray(pts) / 0.2)
    finally:
        env.close()


def test_the_real_env_and_its_prior_import_no_pybullet():
    import subprocess
    import sys

    code = ("import sys, davs.real.env, davs.real.prior; "
            "sys.exit('pybullet' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0
