"""Each task version's settings are written out in full, physics and mesh included, and the
released versions stay what they were, bit for bit."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest

import davs  # noqa: F401 - registers the envs
from davs.env_specs import LATEST_VERSION, SAME_TASK, SPECS, same_task, task_id
from davs.envs.config import OPTION_DEFAULTS, VERSION_DEFAULTS, VERSION_SETTINGS, CubeBagConfig

FIELDS = {f.name for f in dataclasses.fields(CubeBagConfig)} - {"obstacle", "task_version"}

#: sha256 (first 32 hex digits) of the observations and rewards of 12 seeded random actions
#: (``_fingerprint``): v0-v2 recorded at f3329ad, before the versions were written out and
#: the physics became config fields; v3 and v4 when they were frozen.
GOLDEN = {
    ("CubeBagClean-v2", (), 0): "705476e5c84778f7db78dcf935edb112",
    ("CubeBagClean-v2", (("camera_birth", "random"), ("ee_birth", "random")), 3):
        "e014565a6388134376f8e3007e81f5ed",
    ("CubeBagObst-v2", (("ee_birth", "random"),), 1): "7e8d052a40f692d55ad39363e4416a9d",
    ("CubeBagClean-v1", (), 0): "b55639344a03939c9fcc537773da5a23",
    ("CubeBagClean-v0", (), 0): "ce7fe99aecd4afccdaae54b9e3763bf9",
    # v3 as calibrated (docs/task-calibration.md, "Task v3"), recorded when it was frozen
    ("CubeBagClean-v3", (), 0): "ba5c1763a8fadc556b1f3ff14258b8ff",
    ("CubeBagObst-v3", (("camera_birth", "random"), ("ee_birth", "random")), 2):
        "bc0cc1fb63624a3046e1fd81e3e7e800",
    # v4: Clean is v3's task unchanged, so its fingerprints are v3's; Obst's disc moved
    ("CubeBagClean-v4", (), 0): "ba5c1763a8fadc556b1f3ff14258b8ff",
    ("CubeBagObst-v4", (("camera_birth", "random"), ("ee_birth", "random")), 2):
        "0d94e07011c7dc81932499dcc9874d1e",
    # v5: Clean is v3's task unchanged again; Obst's disc is new
    ("CubeBagClean-v5", (), 0): "ba5c1763a8fadc556b1f3ff14258b8ff",
    # (seed 3: from seed 2's random birth neither disc is in view within 12 actions)
    ("CubeBagObst-v5", (("camera_birth", "random"), ("ee_birth", "random")), 3):
        "380fddfb207e5dc4ad115bae60e23c22",
}


def _fingerprint(env_id: str, kwargs: dict, seed: int) -> str:
    """Reset ``seed``, then 12 actions from ``np.random.default_rng(seed)`` (uniform in
    [-1, 1]^5, float32); hash image, ee and camera of every observation (reset's too) and each
    reward as float64. Computed once per session for each (id, kwargs, seed): the tests below
    ask for several more than once (a golden one is also one side of a comparison), and one
    process gives one scene and episode per seed (test_env.py's seeded determinism)."""
    return _fingerprint_once(env_id, tuple(sorted(kwargs.items())), seed)


@functools.cache
def _fingerprint_once(env_id: str, items: tuple, seed: int) -> str:
    kwargs = dict(items)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        env = gym.make(env_id, **kwargs)
    try:
        obs, _ = env.reset(seed=seed)
        h = hashlib.sha256()
        rng = np.random.default_rng(seed)

        def add(o: dict) -> None:
            for k in ("image", "ee", "camera"):
                h.update(np.ascontiguousarray(o[k]).tobytes())

        add(obs)
        for _ in range(12):
            obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 5).astype(np.float32))
            add(obs)
            h.update(np.float64(r).tobytes())
            if term or trunc:
                break
        return h.hexdigest()[:32]
    finally:
        env.close()


@pytest.mark.parametrize("version", sorted(VERSION_SETTINGS))
def test_every_version_names_every_setting(version):
    settings = VERSION_SETTINGS[version]
    assert not set(settings) & set(OPTION_DEFAULTS)
    assert set(settings) | set(OPTION_DEFAULTS) == FIELDS
    assert VERSION_DEFAULTS[version] == {**OPTION_DEFAULTS, **settings}
    # The dict builds that version's config with nothing left to the field defaults.
    cfg = CubeBagConfig(task_version=version, **VERSION_DEFAULTS[version])
    assert cfg.to_dict() == CubeBagConfig.from_dict({"task_version": version}).to_dict()


def test_field_defaults_are_the_newest_versions():
    default = CubeBagConfig()
    assert default.task_version == LATEST_VERSION
    for name, value in VERSION_DEFAULTS[LATEST_VERSION].items():
        assert getattr(default, name) == CubeBagConfig(**{name: value}).__getattribute__(name)
    assert CubeBagConfig() == CubeBagConfig.from_dict({"task_version": LATEST_VERSION})


def test_every_registered_version_has_settings():
    assert {s.version for s in SPECS.values()} == set(VERSION_SETTINGS)


def test_versions_differ_where_their_history_says():
    v0, v1, v2 = (CubeBagConfig.from_dict({"task_version": v}) for v in (0, 1, 2))
    assert (v0.flap_length, v1.flap_length, v2.flap_length) == (0.0, 0.7, 0.7)
    assert (v0.cube_placement, v1.cube_placement, v2.cube_placement) == ("drop", "drop", "laid")
    assert (v0.camera_max_step_deg, v1.camera_max_step_deg) == (5.0, 2.0)
    diff = {k for k in FIELDS if getattr(v1, k) != getattr(v2, k)}
    assert diff == {"cube_placement"}


def test_v4_moves_only_the_disc_from_v3():
    v3, v4 = (CubeBagConfig.from_dict({"task_version": v}) for v in (3, 4))
    assert {k for k in FIELDS if getattr(v3, k) != getattr(v4, k)} == {"obstacle_offset"}
    assert (v3.obstacle_offset, v4.obstacle_offset) == ((-0.4, 0.0, 0.9), (-0.5, 0.0, 0.9))


def test_v5_changes_only_the_disc_from_v4():
    v4, v5 = (CubeBagConfig.from_dict({"task_version": v}) for v in (4, 5))
    assert {k for k in FIELDS if getattr(v4, k) != getattr(v5, k)} == {
        "obstacle_offset", "obstacle_radius"}


@pytest.mark.parametrize("kwargs,seed", [({}, 1),
                                         ({"camera_birth": "random", "ee_birth": "random"}, 3)])
def test_clean_v5_is_clean_v4_bit_for_bit(kwargs, seed):
    """CubeBagClean has no disc, so v5's new disc leaves its episodes as they were."""
    assert _fingerprint("CubeBagClean-v5", kwargs, seed) == _fingerprint(
        "CubeBagClean-v4", kwargs, seed)


def test_obst_v5_differs_from_obst_v4():
    kwargs = {"camera_birth": "random", "ee_birth": "random"}
    assert _fingerprint("CubeBagObst-v5", kwargs, 3) != _fingerprint("CubeBagObst-v4", kwargs, 3)


def test_the_disc_tilts_as_its_normal_says():
    """A disc tilted 30 deg towards +x: its normal (the cylinder's z axis) leans to +x."""
    import pybullet as p

    from davs.sim.scene import disc_orientation

    for tilt, az, want in ((30.0, 0.0, (0.5, 0.0, 0.866)), (30.0, 90.0, (0.0, 0.5, 0.866)),
                           (0.0, 45.0, (0.0, 0.0, 1.0)), (90.0, 180.0, (-1.0, 0.0, 0.0))):
        m = np.array(p.getMatrixFromQuaternion(disc_orientation(tilt, az))).reshape(3, 3)
        np.testing.assert_allclose(m[:, 2], want, atol=1e-3)
    with pytest.raises(ValueError, match="obstacle_tilt_deg"):
        CubeBagConfig(obstacle_tilt_deg=(95.0, 0.0))
    with pytest.raises(ValueError, match="obstacle_radius"):
        CubeBagConfig(obstacle_radius=0.0)


@pytest.mark.parametrize("kwargs,seed", [({}, 1),
                                         ({"camera_birth": "random", "ee_birth": "random"}, 3)])
def test_clean_v4_is_clean_v3_bit_for_bit(kwargs, seed):
    """CubeBagClean has no disc, so the disc's move leaves its episodes as they were."""
    assert _fingerprint("CubeBagClean-v4", kwargs, seed) == _fingerprint(
        "CubeBagClean-v3", kwargs, seed)


def test_the_sets_declared_one_task_hold_registered_ids_each_in_one_set():
    ids = [i for group in SAME_TASK for i in group]
    assert set(ids) <= set(SPECS) and len(ids) == len(set(ids))
    assert all(len(group) >= 2 for group in SAME_TASK)
    # one task is one scene: a clean id is never declared equal to an obstacle id
    assert all(len({SPECS[i].obstacle for i in group}) == 1 for group in SAME_TASK)


def test_task_id_is_the_newest_id_of_its_set():
    assert task_id("CubeBagClean-v3") == task_id("CubeBagClean-v4") == "CubeBagClean-v5"
    assert same_task("CubeBagClean-v4") == ("CubeBagClean-v3", "CubeBagClean-v4",
                                            "CubeBagClean-v5")
    assert task_id("CubeBagObst-v4") == "CubeBagObst-v4"
    # declared equal to nothing: its own task, whether davs knows the id or not
    assert task_id("CubeBagObst-v3") == "CubeBagObst-v3"
    assert task_id("CubeBagClean-v2") == "CubeBagClean-v2"
    assert task_id("SomeOtherEnv-v9") == "SomeOtherEnv-v9"
    for group in SAME_TASK:
        newest = max(group, key=lambda i: SPECS[i].version)
        assert {task_id(i) for i in group} == {newest}


@pytest.mark.parametrize("pair", [(group[0], other) for group in SAME_TASK
                                  for other in group[1:]], ids="-is-".join)
def test_the_ids_declared_one_task_play_bit_for_bit_alike(pair):
    """What the report pools as one task (``SAME_TASK``) must be one task: the same seed
    and actions give the same observations and rewards."""
    assert _fingerprint(pair[1], {}, 1) == _fingerprint(pair[0], {}, 1)


def test_obst_v4_differs_from_obst_v3():
    """The disc moved: the same seed and actions give other observations."""
    kwargs = {"camera_birth": "random", "ee_birth": "random"}
    assert _fingerprint("CubeBagObst-v4", kwargs, 2) != _fingerprint("CubeBagObst-v3", kwargs, 2)


@pytest.mark.parametrize("case", sorted(GOLDEN, key=str), ids=lambda c: f"{c[0]}-seed{c[2]}")
def test_released_versions_are_bit_for_bit_what_they_were(case):
    """A change that alters any released version's episodes needs a new version."""
    env_id, kwargs, seed = case
    assert _fingerprint(env_id, dict(kwargs), seed) == GOLDEN[case]


def test_physics_and_mesh_settings_reach_the_scene():
    env = gym.make("CubeBagClean-v2", physics_substeps=6, physics_time_step=0.0025,
                   cloth_spacing=0.2)
    try:
        env.reset(seed=0)
        sc = env.unwrapped.scene
        assert (sc.params.substeps, sc.params.time_step) == (6, 0.0025)
        coarse = sc.mesh.num_nodes
    finally:
        env.close()
    env = gym.make("CubeBagClean-v2")
    try:
        env.reset(seed=0)
        assert env.unwrapped.scene.mesh.num_nodes == 387 > coarse
        assert env.unwrapped.scene.params.substeps == 8
    finally:
        env.close()


@pytest.mark.parametrize("bad", [{"physics_substeps": 0}, {"physics_substeps": 2.5},
                                 {"physics_substeps": True}, {"physics_time_step": 0.0},
                                 {"physics_time_step": float("nan")}, {"cloth_spacing": 0.01},
                                 {"cloth_spacing": 1.0}])
def test_bad_physics_settings_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        CubeBagConfig.for_env("CubeBagClean-v2", **bad)


def test_settings_round_trip_through_json():
    cfg = CubeBagConfig.for_env("CubeBagObst-v2", physics_substeps=4)
    back = CubeBagConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and back.physics_substeps == 4


def test_v3_changes_only_the_tote_focus_disc_and_ee_boxes_from_v2():
    v2, v3 = (CubeBagConfig.from_dict({"task_version": v}) for v in (2, 3))
    diff = {k for k in FIELDS if getattr(v2, k) != getattr(v3, k)}
    assert diff == {"tote", "flap_length", "focus_offset", "ee_box_low", "ee_box_high",
                    "ee_random_low", "ee_random_high", "obstacle_offset"}
    # What the issue keeps: the camera birth, limits and step, the thresholds, Eq. 6's scales.
    for k in ("camera_fixed_deg", "pitch_limits_deg", "yaw_limits_deg", "camera_max_step_deg",
              "success_cube_fraction", "success_ring_fraction", "shaping_rigid",
              "shaping_ring", "final_scale", "physics_substeps", "physics_time_step"):
        assert getattr(v2, k) == getattr(v3, k)
    assert (v3.tote, v3.flap_length) == ("lid", 0.0)
    with pytest.raises(ValueError, match="flap or a"):
        CubeBagConfig.for_env("CubeBagClean-v3", flap_length=0.7)
    with pytest.raises(ValueError, match="tote"):
        CubeBagConfig.for_env("CubeBagClean-v3", tote="sack")


def test_v3_builds_the_lid_tote_and_v2_the_flap_tote():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        envs = {v: gym.make(f"CubeBagClean-v{v}") for v in (2, 3)}
    try:
        for env in envs.values():
            env.reset(seed=0)
        m3, m2 = (envs[v].unwrapped.scene.mesh for v in (3, 2))
        assert m3.meta["shape"].lid and not m2.meta["shape"].lid
        assert m2.meta["shape"].flap == 0.7 and m3.meta["shape"].flap == 0.0
        # the same rim (the SOI) on both totes
        assert len(m3.rim) == len(m2.rim) == 36
    finally:
        for env in envs.values():
            env.close()
