"""`davs demo` end to end (one oracle episode, one random episode)."""

import json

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


def test_demo_random_no_video(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["demo", "--policy", "random", "--episodes", "1", "--no-video",
                 "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 1
    assert not any(out.glob("episode0_camera.*"))
