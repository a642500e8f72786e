"""What ``davs train --resume`` keeps of its run (the run's own settings, a fine-tuning
run's kind, the releases that trained it), what ``--init-from`` and the range checks refuse
before anything is written, and full disks in ``train`` and ``evaluate`` (one line, exit 4,
the old files whole)."""

from __future__ import annotations

import errno
import json
import shutil

import numpy as np
import pytest

from davs import __version__
from davs.cli import main
from davs.env_specs import ENV_IDS
from davs.envs.config import CubeBagConfig
from davs.experiments.checkpoint import CheckpointError, read_checkpoint
from davs.experiments.config import PPOConfig, TrainConfig
from davs.experiments.train import release_history, train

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


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    """A finished 32-step ppo run (fixed births, seed 0, n_steps 32, 36 px)."""
    out = tmp_path_factory.mktemp("runs") / "ppo"
    train(TrainConfig(env=TINY_ENV, method="ppo", total_steps=32, n_envs=1, ppo=PPO32), out)
    return out


@pytest.fixture
def run_copy(ppo_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(ppo_run, out)
    return out


def _files(d) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------ resume
def test_train_resume_refuses_a_fine_tuning_run(run_copy, capsys):
    cfg = json.loads((run_copy / "config.json").read_text())
    cfg["finetune"] = {"source": "elsewhere", "source_num_timesteps": 32, "backend": "sim"}
    (run_copy / "config.json").write_text(json.dumps(cfg))
    before = _files(run_copy)
    assert _code(["train", "--resume", "--out", str(run_copy), "--no-progress"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "is a fine-tuning run" in err[0], err
    assert captured.out == ""  # refused before the line that says training starts
    assert "davs finetune --resume" in err[0]
    assert _files(run_copy) == before  # the finetune block and the run untouched


def test_resume_without_config_json_takes_the_checkpoints_settings(run_copy, capsys):
    (run_copy / "config.json").unlink()
    # the command line's settings that differ from the checkpoint's are refused, by flag
    assert _code(["train", "--resume", "--ee-birth", "random", "--seed", "7", "--out",
                  str(run_copy), "--no-progress"]) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and "--ee-birth random (the run's: fixed)" in err[0], err
    assert "--seed 7 (the run's: 0)" in err[0] and "meta.json" in err[0]
    assert not (run_copy / "config.json").exists()
    # those not given are the checkpoint's, not the command line's defaults
    assert _code(["train", "--resume", "--steps", "64", "--out", str(run_copy),
                  "--no-progress"]) == 0
    cfg = json.loads((run_copy / "config.json").read_text())
    assert (cfg["seed"], cfg["ppo"]["n_steps"], cfg["env"]["image_size"], cfg["method"],
            cfg["env"]["ee_birth"], cfg["n_envs"]) == (0, 32, 36, "ppo", "fixed", 1)
    assert read_checkpoint(run_copy / "final").num_timesteps == 64


def test_resume_refuses_run_settings_that_differ_and_takes_budget_workers_interval(
        run_copy, capsys):
    final = (run_copy / "final" / "model.zip").read_bytes()
    clean, obst = ENV_IDS  # the run's env is the newest clean one
    assert _code(["train", "--resume", "--method", "davs", "--env", obst, "--out",
                  str(run_copy), "--no-progress"]) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and "--method davs (the run's: ppo)" in err[0], err
    assert f"--env {obst} (the run's: {clean})" in err[0]
    assert (run_copy / "final" / "model.zip").read_bytes() == final  # not rewritten
    # the run's own values given again, and what a resume may change (the grid's extension)
    assert _code(["train", "--resume", *TINY_ARGS, "--steps", "64", "--checkpoint-minutes",
                  "5", "--out", str(run_copy)]) == 0
    cfg = json.loads((run_copy / "config.json").read_text())
    assert (cfg["total_steps"], cfg["checkpoint_minutes"], cfg["method"]) == (64, 5.0, "ppo")


def test_a_resume_with_its_budget_met_is_nothing_to_do_and_writes_nothing(run_copy, capsys):
    before = _files(run_copy)
    assert _code(["train", "--resume", "--out", str(run_copy), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"nothing to do: {run_copy} has trained 32 steps of its budget of "
                          "32 (step_000000032)"), out
    assert "training" not in out
    assert _files(run_copy) == before  # final/, config.json's versions, no new checkpoint


def test_a_resume_under_a_newer_release_records_which_release_trained_which_steps(run_copy):
    from davs.experiments.grid import scan_status

    cfg = json.loads((run_copy / "config.json").read_text())
    assert cfg["version"] == __version__
    assert cfg["versions"] == [{"version": __version__, "from_step": 0, "to_step": 32}]
    # as a run an older release trained (no history yet)
    cfg["version"] = "0.0.1"
    del cfg["versions"]
    (run_copy / "config.json").write_text(json.dumps(cfg))
    res = train(TrainConfig(env=TINY_ENV, method="ppo", total_steps=64, n_envs=1, ppo=PPO32,
                            version="0.0.1"), run_copy, resume=True)
    assert res.num_timesteps == 64
    cfg = json.loads((run_copy / "config.json").read_text())
    assert cfg["version"] == __version__
    assert cfg["versions"] == [{"version": "0.0.1", "from_step": 0, "to_step": 32},
                               {"version": __version__, "from_step": 32, "to_step": 64}]
    # the grid reads the folder as the run it is, not as a conflict
    st = scan_status(run_copy.parent)
    assert [r.state for r in st.runs] == ["finished"]


def test_release_history_is_cut_at_the_step_a_resume_starts_from():
    old = [{"version": "0.0.1", "from_step": 0, "to_step": 100},
           {"version": "0.0.2", "from_step": 100, "to_step": 180}]
    # a resume from an older checkpoint drops the steps after it
    assert release_history({"versions": old}, None, 150) == [
        {"version": "0.0.1", "from_step": 0, "to_step": 100},
        {"version": "0.0.2", "from_step": 100, "to_step": 150},
        {"version": __version__, "from_step": 150, "to_step": 150}]
    # a session killed before it recorded its end trained up to the checkpoint
    assert release_history({"versions": old[:1]}, None, 120)[0]["to_step"] == 120
    # the same release goes on in its own entry; a fresh start has one entry
    same = [{"version": __version__, "from_step": 0, "to_step": 64}]
    assert release_history({"versions": same}, None, 96) == [
        {"version": __version__, "from_step": 0, "to_step": 96}]
    assert release_history({"versions": old}, None, 0) == [
        {"version": __version__, "from_step": 0, "to_step": 0}]


def test_the_resume_of_an_init_from_run_without_a_checkpoint_logs_only_its_restart(
        ppo_run, tmp_path, monkeypatch, caplog):
    import davs.experiments.train as train_mod
    from davs.experiments.train import read_config

    out = tmp_path / "ft"  # an --init-from run stopped before its first checkpoint
    out.mkdir()
    cfg = json.loads((ppo_run / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**cfg, "init_from": str(ppo_run / "final")}))

    class Built(Exception):
        pass

    def make_vec_env(*a, **k):  # the start is logged before the workers: stop there
        raise Built

    monkeypatch.setattr(train_mod, "make_vec_env", make_vec_env)
    with caplog.at_level("WARNING", logger="davs"), pytest.raises(Built):
        train(read_config(out), out, resume=True)
    assert f"no checkpoint in {out}: restarting from its --init-from" in caplog.text
    assert "starting from scratch" not in caplog.text  # what it does not do


# ------------------------------------------------------------------------ refusals
def test_init_from_a_checkpoint_of_another_method_is_refused_before_anything_is_written(
        ppo_run, tmp_path, capsys):
    out = tmp_path / "ft"
    argv = ["train", "--method", "davs", "--init-from", str(ppo_run), "--steps", "32",
            "--n-steps", "32", "--n-envs", "1", "--image-size", "36", "--out", str(out),
            "--no-progress"]
    assert _code(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "observation space" in err[0] and "a ppo checkpoint" in err[0]
    assert "training" not in captured.out and not out.exists()
    # the library too: no config.json names the unusable source
    with pytest.raises(CheckpointError, match="observation space"):
        train(TrainConfig(env=TINY_ENV, method="davs", total_steps=32, n_envs=1, ppo=PPO32),
              out, init_from=ppo_run)
    assert not (out / "config.json").exists()


def test_method_spaces_are_those_of_the_built_envs():
    from davs.experiments.checkpoint import spaces_summary
    from davs.methods.wrappers import make_env, method_spaces

    for method in ("ppo", "davs", "vs", "static"):
        env = make_env(ENV_IDS[0], {"image_size": 36}, method, 1.0, stats=False)
        try:
            obs, act = method_spaces(method, 36)
            assert spaces_summary(obs) == spaces_summary(env.observation_space), method
            assert act.shape == env.action_space.shape, method
        finally:
            env.close()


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
