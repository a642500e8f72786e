"""Range checks before anything is written, and full disks in ``train`` and ``evaluate``
(one line, exit 4, the old files whole)."""

from __future__ import annotations

import errno
import json

import numpy as np
import pytest

from davs.cli import main
from davs.envs.config import CubeBagConfig
from davs.experiments.config import PPOConfig, TrainConfig

TINY_ENV = CubeBagConfig(image_size=36, max_steps=30)
PPO32 = PPOConfig(n_steps=32, batch_size=32, n_epochs=1)
#: the command line of the tiny ppo run below, without --out
TINY_ARGS = ["--method", "ppo", "--n-steps", "32", "--n-envs", "1", "--image-size", "36",
             "--no-progress"]


def _code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse errors
        return int(exc.code)


def _err_lines(capsys) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


# ------------------------------------------------------------------------ refusals
@pytest.mark.parametrize("argv,flag", [
    (["train", "--seed", "18446744073709551616"], "--seed: must be <= 4294967295"),
    (["train", "--seed", "4294967296"], "--seed: must be <= 4294967295"),
    (["train", "--n-envs", "100000"], "--n-envs: must be <= 64"),
    (["evaluate", "--policy", "oracle", "--episodes", "1000000000000000000"],
     "--episodes: must be <= 100000"),
    (["finetune", "--checkpoint", "x", "--seed", "4294967296"], "--seed: must be <= "),
])
def test_out_of_range_seeds_workers_and_episodes_are_refused_before_anything(
        tmp_path, capsys, argv, flag):
    out = tmp_path / "out"
    assert _code([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert flag in captured.err.strip().splitlines()[-1]
    assert "training" not in captured.out and not out.exists()


def test_the_configs_refuse_seeds_workers_and_episodes_out_of_range():
    from davs.experiments.evaluate import evaluate

    with pytest.raises(ValueError, match=r"seed must be in \[0, 4294967295\]"):
        TrainConfig(seed=2**32)
    assert TrainConfig(seed=2**32 - 1).seed == 2**32 - 1
    with pytest.raises(ValueError, match=r"n_envs must be in \[1, 64\]"):
        TrainConfig(n_envs=65)
    with pytest.raises(ValueError, match=r"episodes must be in \[1, 100000\]"):
        evaluate(policy="oracle", episodes=10**18)


# ------------------------------------------------------------------------ full disks
def test_a_full_disk_in_training_is_one_line_exit_4_and_leaves_no_torn_checkpoint(
        tmp_path, capsys, monkeypatch):
    from stable_baselines3 import PPO

    def save(self, path, *a, **k):  # 4 KB of the model, then the disk is full
        with open(path, "wb") as fh:
            fh.write(b"PK" + bytes(4094))
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(PPO, "save", save)
    out = tmp_path / "run"
    assert _code(["train", *TINY_ARGS, "--steps", "32", "--out", str(out)]) == 4
    err = _err_lines(capsys)
    assert err == [f"davs train: error: could not write {out / 'checkpoints' / 'step_000000032'}"
                   f": No space left on device"], err
    assert not list(out.rglob("*.tmp")) and not list(out.rglob("*.old"))
    assert not (out / "checkpoints").exists() or not any((out / "checkpoints").iterdir())


def test_evaluate_onto_a_full_disk_prints_the_summary_then_one_line_exit_4(
        tmp_path, capsys, full_disk):
    out = tmp_path / "eval.json"
    out.write_text('{"old": "evaluation"}')
    full_disk("eval.json.tmp", room=100)
    assert _code(["evaluate", "--policy", "oracle", "--episodes", "1", "--out",
                  str(out)]) == 4
    captured = capsys.readouterr()
    assert "success rate" in captured.out  # the results are not lost with the file
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert summary["episodes"] == 1
    assert captured.err.strip().splitlines() == [
        f"davs evaluate: error: could not write {out}: No space left on device"]
    assert out.read_text() == '{"old": "evaluation"}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.json"]


def test_a_trace_that_cannot_be_written_keeps_the_old_one_and_the_json_is_written(
        tmp_path, capsys, monkeypatch):
    import davs.experiments.trace as trace_mod

    def savez_compressed(fh, **arrays):  # 4 KB of the archive, then the disk is full
        fh.write(b"PK\x03\x04" + bytes(4092))
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(trace_mod.np, "savez_compressed", savez_compressed)
    out, trace = tmp_path / "eval.json", tmp_path / "trace.npz"
    trace.write_bytes(b"old trace")
    assert _code(["evaluate", "--policy", "oracle", "--episodes", "1", "--out", str(out),
                  "--trace", str(trace)]) == 4
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [
        f"davs evaluate: error: could not write {trace}: No space left on device"]
    assert f"wrote {out}" in captured.out and f"wrote {trace}" not in captured.out
    assert trace.read_bytes() == b"old trace"  # neither destroyed nor torn
    res = json.loads(out.read_text())
    assert res["summary"]["episodes"] == 1 and "trace" not in res["meta"]
    assert "behaviour" in res
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.json", "trace.npz"]


def test_numpy_reads_a_trace_written_through_the_atomic_writer(tmp_path):
    from davs.experiments.trace import write_trace

    p = tmp_path / "t.npz"
    write_trace(p, {"a": np.arange(3)})
    with np.load(p) as d:
        assert d["a"].tolist() == [0, 1, 2]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["t.npz"]
