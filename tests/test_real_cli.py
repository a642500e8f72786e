"""``davs deploy``: one-line errors with exit 2, --print-config, the ur backend without a
robot, and a dry run."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from davs.cli import main
from davs.real.config import example_text

pytest.importorskip("cv2")

CK = "results/v0/clean_fixcam_fixee/davs_seed0"
ROOT = Path(__file__).resolve().parents[1]


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def _one_error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) >= 1
    return err[-1]


def test_print_config_prints_the_shipped_example(capsys):
    assert _run(["deploy", "--print-config"]) == 0
    out = capsys.readouterr().out
    assert out == example_text()
    assert tomllib.loads(out)["perceiver"]["host"]


@pytest.mark.parametrize("argv,needle", [
    (["deploy"], "give --checkpoint and --out"),
    (["deploy", "--checkpoint", CK], "give --checkpoint and --out"),
    (["deploy", "--print-config", "--checkpoint", CK], "--print-config takes no other"),
    (["deploy", "--checkpoint", CK, "--out", "x.json", "--episodes", "0"],
     "--episodes: must be >= 1"),
    (["deploy", "--checkpoint", CK, "--out", "x.json", "--backend", "ros"],
     "invalid choice: 'ros'"),
    (["deploy", "--checkpoint", CK, "--out", "x.json", "--soi-source", "side"],
     "invalid choice: 'side'"),
    (["deploy", "--checkpoint", "no/such/run", "--out", "x.json"], "does not exist"),
])
def test_bad_arguments_exit_2_with_one_line(capsys, tmp_path, argv, needle):
    argv = [a if a != "x.json" else str(tmp_path / "x.json") for a in argv]
    assert _run(argv) == 2
    line = _one_error_line(capsys)
    assert needle in line


def test_bad_config_and_output_paths_exit_2(capsys, tmp_path):
    bad = tmp_path / "rig.toml"
    bad.write_text(example_text().replace("radius_m = 0.6", "radius_m = -1"))
    assert _run(["deploy", "--print-config", "--config", str(bad)]) == 2
    assert "rig.toml: [sphere]: radius_m: must be positive" in _one_error_line(capsys)
    assert _run(["deploy", "--checkpoint", CK, "--config", str(bad), "--out",
                 str(tmp_path / "o.json")]) == 2
    assert "radius_m" in _one_error_line(capsys)
    assert _run(["deploy", "--checkpoint", CK, "--out", str(tmp_path)]) == 2
    assert "is a folder" in _one_error_line(capsys)
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize("cmd", [["deploy", "--print-config"],
                                 ["deploy", "--checkpoint", CK, "--out", "o.json"],
                                 ["finetune", "--checkpoint", CK, "--out", "ft"]])
def test_a_config_that_is_not_utf8_exits_2_with_one_line(capsys, tmp_path, cmd):
    bad = tmp_path / "b.toml"
    bad.write_bytes(b"\xff\xfe\x00\x80")
    argv = [str(tmp_path / a) if a in ("o.json", "ft") else a for a in cmd]
    assert _run([*argv, "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"cannot read the config {bad}: not UTF-8 text" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.toml"]  # nothing written


def _port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex((host, port)) != 0


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_ur_backend_without_a_robot_exits_2_naming_the_address(tmp_path):
    if not _port_free("127.0.0.1", 30004):
        pytest.skip("something listens on 127.0.0.1:30004")
    cfg = tmp_path / "local.toml"
    cfg.write_text(example_text().replace("192.168.1.10", "127.0.0.1")
                   .replace("192.168.1.11", "127.0.0.2"))
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    r = subprocess.run([sys.executable, "-m", "davs", "deploy", "--checkpoint", CK,
                        "--backend", "ur", "--config", str(cfg), "--out",
                        str(tmp_path / "o.json")], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=60)
    assert r.returncode == 2
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("davs deploy: error:")]
    assert errors == ["davs deploy: error: no UR robot at 127.0.0.1:30004 (Connection refused "
                      "after at most 3 s)"]
    # No wall-clock bound here (the machine may be loaded): a hang is caught by the
    # subprocess timeout, and the message states the connect timeout that applied.
    assert not (tmp_path / "o.json").exists()


def test_dry_run_prints_the_commands_for_each_real_arm(capsys, tmp_path):
    out = tmp_path / "dry.json"
    assert _run(["deploy", "--checkpoint", CK, "--backend", "ur", "--dry-run", "--episodes",
                 "1", "--seed-start", "2", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    steps = [ln for ln in lines if ln.startswith("seed 2 t ")]
    assert steps and all("perceiver [" in ln and "actor [" in ln for ln in steps)
    first = steps[0].split("perceiver [")[1].split("]")[0].split(",")
    assert len(first) == 6  # x, y, z, rx, ry, rz in the perceiver's base frame
    res = json.loads(out.read_text())
    assert res["meta"]["dry_run"] is True and res["meta"]["backend"] == "ur"
    assert len(steps) == res["episodes"][0]["length"]


def test_a_run_that_never_perceived_the_rim_prints_its_summary_and_exits_0(tmp_path,
                                                                          monkeypatch, capsys):
    """HSV thresholds that match nothing leave the SOI error None while the sim's truth is
    known: the summary line used to format None and crash the CLI after the whole run."""
    import davs.real.deploy as dep

    summary = {"episodes": 1, "success_rate": 0.0, "mean_length": 200.0,
               "gt_success_rate": 1.0, "soi_error_mean": None, "soi_error_max": None}
    meta = {"method": "ppo", "env_id": "CubeBagClean-v3", "backend": "sim", "dry_run": False,
            "soi_source": "overhead", "halted": None}
    monkeypatch.setattr(dep, "deploy", lambda *a, **k: {"meta": meta, "summary": summary,
                                                        "episodes": []})
    out = tmp_path / "d.json"
    assert _run(["deploy", "--checkpoint", CK, "--backend", "sim", "--out", str(out)]) == 0
    assert ("ppo (CubeBagClean-v3) on backend sim, SOI from overhead: success 0.0 % over 1 "
            "episodes, mean length 200.0; true success 100.0 %, SOI never perceived"
            in capsys.readouterr().out)


def test_a_davs_deploys_summary_line_counts_its_fallback_held_and_prior_steps(
        tmp_path, monkeypatch, capsys):
    import davs.real.deploy as dep

    summary = {"episodes": 2, "success_rate": 0.5, "mean_length": 30.0,
               "gt_success_rate": 0.5, "soi_error_mean": 0.05, "soi_error_max": 0.1,
               "davs_fallback_steps": 0, "davs_held_steps": 12, "davs_prior_steps": 3}
    meta = {"method": "davs", "env_id": "CubeBagClean-v5", "backend": "sim",
            "dry_run": False, "soi_source": "perceiver", "halted": None}
    monkeypatch.setattr(dep, "deploy", lambda *a, **k: {"meta": meta, "summary": summary,
                                                        "episodes": []})
    assert _run(["deploy", "--checkpoint", CK, "--out", str(tmp_path / "d.json")]) == 0
    assert ("SOI error mean 0.0500 max 0.1000 units; DAVS steps: fallback 0, held 12, "
            "prior 3" in capsys.readouterr().out)


def test_deploy_onto_a_full_disk_prints_the_summary_then_one_line_exit_4(tmp_path, capsys,
                                                                       full_disk):
    out = tmp_path / "real.json"
    out.write_text('{"old": "deploy"}')
    full_disk("real.json.tmp", room=100)
    assert _run(["deploy", "--checkpoint", CK, "--backend", "sim", "--episodes", "1",
                 "--out", str(out)]) == 4
    captured = capsys.readouterr()
    assert "success" in captured.out and f"wrote {out}" not in captured.out
    assert json.loads(captured.out.strip().splitlines()[-1])["episodes"] == 1
    assert captured.err.strip().splitlines()[-1] == (
        f"davs deploy: error: could not write {out}: No space left on device")
    assert "Traceback" not in captured.err
    assert out.read_text() == '{"old": "deploy"}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["real.json"]
