"""`davs demo` end to end (one oracle episode, one random episode)."""

import json

import pytest

from davs.cli import main


def _demo_writes_media_and_ends_with_json(out, capsys, success: bool) -> list[dict]:
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    # the summary of `davs evaluate` (one summary for every command)
    assert {"episodes", "success_rate", "success_rate_ci95", "mean_length", "mean_reward",
            "sim_failures"} <= set(summary)
    assert lines[0].startswith(f"seed    0  success {int(success)}")
    assert summary["episodes"] == 1 and summary["success_rate"] == float(success)
    assert (out / "episodes.json").exists() and (out / "episode0_filmstrip.png").stat().st_size
    rows = json.loads((out / "episodes.json").read_text())["episodes"]
    assert rows[0]["seed"] == 0 and bool(rows[0]["success"]) is success
    # A video a person can watch: an H.264 MP4 every player reads, at least 480 px tall,
    # 12 frames per second, each step a quarter of a second, the last one held for two.
    import imageio.v2 as imageio

    video = out / "episode0_camera.mp4"
    assert video.stat().st_size < 2_000_000
    with imageio.get_reader(video) as reader:
        meta = reader.get_meta_data()
        frames = [f for f in reader]
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert meta["fps"] == 12
    assert frames[0].shape[0] >= 480 and frames[0].shape[1] >= 2 * 480
    assert len(frames) == 3 * (rows[0]["length"] + 1) + 24
    return rows


def test_demo_writes_media_and_ends_with_json(tmp_path, capsys, monkeypatch):
    """The command as the README runs it, on an episode cut to 3 actions: each step of the
    video is rendered at full size, so this keeps the default run short. The whole oracle
    episode, with its success, is the slow test below."""
    import davs.demo

    real = davs.demo.run_demo

    def three_actions(**kw):
        return real(**{**kw, "env_kwargs": {**kw["env_kwargs"], "max_steps": 3}})

    monkeypatch.setattr(davs.demo, "run_demo", three_actions)
    out = tmp_path / "demo"
    assert main(["demo", "--episodes", "1", "--seed", "0", "--out", str(out)]) == 0
    rows = _demo_writes_media_and_ends_with_json(out, capsys, success=False)
    assert rows[0]["length"] == 3


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_demo_writes_media_of_a_whole_oracle_episode(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--episodes", "1", "--seed", "0", "--out", str(out)]) == 0
    _demo_writes_media_and_ends_with_json(out, capsys, success=True)


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_demo_random_no_video(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["demo", "--policy", "random", "--episodes", "1", "--no-video",
                 "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 1
    assert not any(out.glob("episode0_camera.*"))


def test_video_frame_puts_the_views_side_by_side_under_the_step_with_the_legend_below():
    import numpy as np

    from davs.viz.media import video_frame
    from davs.viz.scene_view import LegendEntry

    legend = [LegendEntry("cube", (0.1, 0.2, 0.9)),
              LegendEntry("rim", (0.9, 0.1, 0.8), "line"),
              LegendEntry("end-effector", (0.9, 0.2, 0.2), "ring")]
    # colours no text or legend swatch has
    a, b = [37, 91, 173], [201, 113, 7]
    left = np.full((480, 480, 3), a, np.uint8)
    right = np.full((480, 480, 3), b, np.uint8)
    views = [("third person", left), ("perceiver's camera", right)]
    plain, done = video_frame(views, 7, False, legend), video_frame(views, 7, True, legend)
    assert plain.shape == done.shape and plain.dtype == np.uint8
    assert plain.shape[0] % 2 == 0 and plain.shape[1] % 2 == 0
    assert plain.shape[0] >= 480 + 40  # the views whole, with a header and a legend
    cols_left = np.flatnonzero((plain == a).all(axis=2).sum(axis=0) == 480)
    cols_right = np.flatnonzero((plain == b).all(axis=2).sum(axis=0) == 480)
    rows_left = np.flatnonzero((plain == a).all(axis=2).sum(axis=1) == 480)
    rows_right = np.flatnonzero((plain == b).all(axis=2).sum(axis=1) == 480)
    # the two views side by side, each whole, on the same rows, below a header
    assert len(cols_left) == 480 and len(rows_left) == 480 and len(cols_right) == 480
    assert cols_left[-1] < cols_right[0]
    assert np.array_equal(rows_left, rows_right) and rows_left[0] > 0
    header, legend_rows = plain[: rows_left[0]], plain[rows_left[-1] + 1:]
    assert (header < 100).any()  # the step count and the titles are drawn
    for e in legend:
        assert (legend_rows == [round(255 * c) for c in e.colour]).all(axis=2).any(), e.name

    def green(a):
        return ((a[..., 1] > 120) & (a[..., 0] < 60) & (a[..., 2] < 60)).any()

    assert green(done[: rows_left[0]]) and not green(header)
    # the step count is text, so another step draws another header
    assert not np.array_equal(video_frame(views, 8, False, legend)[: rows_left[0]], header)


def _oracle(env_id: str, **kwargs):
    """A bare env and the oracle's agent on it."""
    import gymnasium as gym

    from davs.experiments.evaluate import Agent
    from davs.methods.scripted import make_scripted

    env = gym.make(env_id, **kwargs).unwrapped
    pol = make_scripted("oracle", seed=0, obstacle=bool(env.config.obstacle),
                        task_version=env.config.task_version)
    return env, Agent("oracle", env_id, env.config, None, pol, pol.reset)


def test_the_legend_lists_what_the_scene_holds_and_the_pictures_show_it():
    import numpy as np

    from davs.viz.scene_view import COLOURS, camera_view, scene_legend, third_person_view

    names = {}
    for env_id in ("CubeBagClean-v5", "CubeBagObst-v5"):
        env, _ = _oracle(env_id, image_size=36)
        try:
            env.reset(seed=0)
            names[env_id] = [e.name for e in scene_legend(env)]
            third = third_person_view(env, 160).rgb
            cam = camera_view(env, 160)
        finally:
            env.close()
        # the lid, the rim and the perceiver are drawn in their legend colours
        for name, img in (("cover", third), ("rim", third), ("perceiver", third),
                          ("cover", cam)):
            colour = np.array(COLOURS[name]) * 255
            near = np.abs(img.astype(float) - colour).max(axis=2) < 40
            if name == "cover":  # shaded as rendered: its hue, at any brightness
                hue = img.astype(float) / np.maximum(img.max(axis=2, keepdims=True), 1)
                near = np.abs(hue - colour / colour.max()).max(axis=2) < 0.12
            assert near.sum() > 10, (env_id, name)
    clean, obst = names["CubeBagClean-v5"], names["CubeBagObst-v5"]
    assert not any("obstacle" in n for n in clean)
    assert any("obstacle" in n for n in obst)
    for n in (clean, obst):
        assert {"cube", "bag", "lid"} <= set(n)
        assert any(x.startswith("rim") for x in n) and any(x.startswith("perceiver") for x in n)
        assert any(x.startswith("end-effector") for x in n)
    # the bag and the rim are told apart by colour, not by a shade of one green
    assert np.abs(np.subtract(COLOURS["bag"], COLOURS["rim"])).max() > 0.5
    assert np.abs(np.subtract(COLOURS["bag"], COLOURS["cover"])).max() > 0.5


def test_fit_view_frames_every_point_and_is_tight():
    import numpy as np

    from davs.envs.camera import fit_view
    from davs.perception import perspective, project_points

    rng = np.random.default_rng(0)
    for _ in range(50):
        pts = rng.normal(size=(8, 3)) * rng.uniform(0.1, 3.0, 3) + rng.normal(size=3) * 3
        fov, aspect, fill = rng.uniform(10, 80), rng.uniform(0.5, 2.0), rng.uniform(0.5, 1.0)
        view = fit_view(pts, rng.normal(size=3), rng.normal(size=3), fov, aspect, fill)
        pix, depth = project_points(pts, view, perspective(fov, aspect, 0.01, 100.0), 200,
                                    100)
        ndc = np.c_[(pix[:, 1] + 0.5) / 200 * 2 - 1, 1 - (pix[:, 0] + 0.5) / 100 * 2]
        assert (depth > 0).all()
        # within `fill` of the half field, and touching it on one axis: no closer eye would do
        assert np.abs(ndc).max() == pytest.approx(fill, abs=1e-9)


def test_the_third_person_view_holds_the_ee_the_bag_and_the_perceiver_in_every_frame():
    import numpy as np

    from davs.experiments.evaluate import run_episode
    from davs.geometry import sphere
    from davs.perception import project_points
    from davs.viz.scene_view import crop_to_content, third_person_view

    size = 96
    env, agent = _oracle("CubeBagClean-v5", image_size=36)
    pics, boxes = [], []

    def inside(pix, n=size):
        return bool(np.isfinite(pix).all() and (pix >= 0).all() and (pix <= n - 1).all())

    def on_step(obs, info, action):
        pics.append(third_person_view(env, size))
        if len(pics) == 1:
            # What the framing promises for the whole episode: the EE's box and every pose
            # of the perceiver (its limits' corners) are in view.
            view, proj = env.third_person_camera()
            sc, cam = env.scene, env.camera
            corners = np.array([[x, y, z] for x in (sc.ee_low[0], sc.ee_high[0])
                                for y in (sc.ee_low[1], sc.ee_high[1])
                                for z in (sc.ee_low[2], sc.ee_high[2])])
            poses = np.array([sphere.camera_position(cam.focus_world, cam.radius, p, y)
                              for p in cam.pitch_limits_rad for y in cam.yaw_limits_rad])
            boxes.append(project_points(np.vstack([corners, poses]), view, proj, size,
                                        size)[0])

    try:
        ep = run_episode(agent, env, 0, on_step=on_step)
    finally:
        env.close()
    assert ep.success and len(pics) == ep.length + 1
    assert inside(boxes[0])
    for t, p in enumerate(pics):
        assert inside(p.ee_pixel) and inside(p.camera_pixel) and inside(p.bag_pixels), t
    # The crop to the episode's content keeps them all in every frame, and uses the room.
    crops, (row0, col0, side) = crop_to_content(pics, 120)
    assert all(c.shape == (120, 120, 3) for c in crops)
    for t, p in enumerate(pics):
        for pix in (p.ee_pixel[None], p.camera_pixel[None], p.bag_pixels):
            moved = (pix - [row0, col0]) * 120 / side
            assert inside(moved, 120), t
    assert side < size


def test_the_pictures_leave_the_observations_and_rewards_as_they_are():
    import numpy as np

    from davs.experiments.evaluate import run_episode
    from davs.viz.scene_view import camera_view, third_person_view

    runs = []
    for draw in (False, True):
        env, agent = _oracle("CubeBagClean-v5", image_size=36, max_steps=6)
        seen = []

        def on_step(obs, info, action, env=env, seen=seen, draw=draw):
            if draw:
                third_person_view(env, 64)
                camera_view(env, 64)
            seen.append((obs["image"].copy(), obs["ee"].copy(), obs["camera"].copy(),
                         info.get("reward_terms")))

        try:
            ep = run_episode(agent, env, 0, on_step=on_step)
        finally:
            env.close()
        runs.append((ep.reward, seen))
    assert runs[0][0] == runs[1][0]
    for a, b in zip(runs[0][1], runs[1][1], strict=True):
        for x, y in zip(a[:3], b[:3], strict=True):
            assert np.array_equal(x, y)
        assert a[3] == b[3]


def test_a_second_demo_into_one_folder_warns_that_it_replaces_the_first(tmp_path, caplog):
    from davs.demo import run_demo

    out = tmp_path / "demo"
    kw = {"policy": "random", "episodes": 1, "out_dir": str(out), "video": False,
          "env_kwargs": {"max_steps": 2, "image_size": 36}}
    with caplog.at_level("WARNING", logger="davs"):
        run_demo(**kw)
        assert not caplog.records  # nothing replaced yet
        run_demo(**{**kw, "seed": 3})
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1, warnings
    assert f"replaced {out / 'episodes.json'}, which held 1 episode(s) of random on" in \
        warnings[0]
    assert json.loads((out / "episodes.json").read_text())["episodes"][0]["seed"] == 3
    assert sorted(p.name for p in out.iterdir()) == ["episodes.json"]
