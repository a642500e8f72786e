"""`davs demo` end to end (one oracle episode, one random episode)."""

import json

import pytest

from davs.cli import main


def test_demo_writes_media_and_ends_with_json(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--episodes", "1", "--seed", "0", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    # the summary of `davs evaluate` (one summary for every command)
    assert {"episodes", "success_rate", "success_rate_ci95", "mean_length", "mean_reward",
            "sim_failures"} <= set(summary)
    assert lines[0].startswith("seed    0  success 1")
    assert summary["episodes"] == 1 and summary["success_rate"] == 1.0
    assert (out / "episodes.json").exists() and (out / "episode0_filmstrip.png").stat().st_size
    assert any(out.glob("episode0_camera.*"))
    rows = json.loads((out / "episodes.json").read_text())["episodes"]
    assert rows[0]["seed"] == 0 and rows[0]["success"]


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_demo_random_no_video(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["demo", "--policy", "random", "--episodes", "1", "--no-video",
                 "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 1
    assert not any(out.glob("episode0_camera.*"))


def test_video_frame_has_the_filmstrips_layout_step_success_and_legend():
    import numpy as np

    from davs.viz.media import LEGEND, video_frame

    top = np.full((40, 160, 3), 10, np.uint8)
    bottom = np.full((30, 160, 3), 200, np.uint8)
    plain, done = video_frame(top, bottom, 7, False), video_frame(top, bottom, 7, True)
    assert plain.shape == done.shape and plain.dtype == np.uint8
    assert plain.shape[0] % 2 == 0 and plain.shape[1] % 2 == 0
    rows_top = np.flatnonzero((plain == 10).all(axis=(1, 2)))
    rows_bottom = np.flatnonzero((plain == 200).all(axis=(1, 2)))
    # the upper view over the lower one, each whole, with a header above them
    assert len(rows_top) == 40 and len(rows_bottom) == 30
    assert rows_top[0] > 0 and rows_top[-1] + 1 == rows_bottom[0]
    header, legend = plain[: rows_top[0]], plain[rows_bottom[-1] + 1:]
    assert (header < 100).any()  # the step count is drawn
    for _, colour in LEGEND:
        assert (legend == [round(255 * c) for c in colour]).all(axis=2).any()

    def green(a):
        return ((a[..., 1] > 120) & (a[..., 0] < 60) & (a[..., 2] < 60)).any()

    assert green(done[: rows_top[0]]) and not green(header)
    # the step count is text, so another step draws another header
    assert not np.array_equal(video_frame(top, bottom, 8, False)[: rows_top[0]], header)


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
