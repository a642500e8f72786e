"""Smoke tests of training, checkpoints, resume, evaluation, recording and their CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest

from davs.cli import main
from davs.env_specs import ENV_IDS
from davs.envs.config import CubeBagConfig
from davs.experiments.checkpoint import CheckpointError, find_latest, read_checkpoint
from davs.experiments.config import PPOConfig, TrainConfig
from davs.experiments.evaluate import evaluate, mean_ci, wilson_interval
from davs.experiments.monitor import MONITOR_COLUMNS, read_monitor
from davs.experiments.train import train

TINY_PPO = PPOConfig(n_steps=64, batch_size=32, n_epochs=1)
# short episodes so that a few hundred steps finish some of them
TINY_ENV = CubeBagConfig(image_size=36, max_steps=30)


def tiny_cfg(method: str, steps: int = 128, **kw) -> TrainConfig:
    return TrainConfig(env=kw.pop("env", TINY_ENV), method=method, total_steps=steps,
                       n_envs=1, ppo=TINY_PPO, **kw)


@pytest.fixture(scope="module")
def davs_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "davs"
    res = train(tiny_cfg("davs", steps=128), out)  # two rollouts, two updates
    return out, res


def test_davs_run_layout(davs_run):
    out, res = davs_run
    assert res.num_timesteps == 128 and not res.interrupted
    assert res.session_steps == 128 and res.wall_seconds > 0
    assert res.steps_per_second == pytest.approx(res.session_steps / res.wall_seconds)
    for f in ("config.json", "monitor.csv", "final/model.zip", "final/vecnormalize.pkl",
              "final/meta.json"):
        assert (out / f).exists(), f
    assert any((out / "tb").rglob("events.out.tfevents.*"))
    # the final checkpoint carries no Adam moments (a few MB to commit)
    import zipfile

    with zipfile.ZipFile(out / "final" / "model.zip") as z:
        sizes = {i.filename: i.file_size for i in z.infolist()}
    assert sizes["policy.optimizer.pth"] < 0.1 * sizes["policy.pth"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["method"] == "davs" and cfg["omega"] == 1.0 and cfg["ppo"]["n_steps"] == 64
    assert cfg["env"]["image_size"] == 36 and "version" in cfg
    rows = read_monitor(out / "monitor.csv")
    assert rows, "30-step episodes must finish within 128 steps"
    header = (out / "monitor.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == MONITOR_COLUMNS
    r = rows[0]
    assert r["length"] <= 30
    timing = res.time_split()
    assert timing["davs"] > 0 and timing["physics"] > 0


# All slow (the default run's time budget: see README.md, Set-up): the davs_run fixture
# trains and evaluates davs, test_cli_train_and_record static, test_grid's runs ppo.
@pytest.mark.slow
@pytest.mark.parametrize("method", ["ppo", "vs", "static"])
def test_smoke_methods_train_and_evaluate(tmp_path, method):
    out = tmp_path / method
    res = train(tiny_cfg(method), out)
    assert read_checkpoint(out / "final").num_timesteps == res.num_timesteps == 128
    ev = evaluate(out, episodes=1, seed_start=5, out=tmp_path / "eval.json")
    assert ev["meta"]["method"] == method and ev["meta"]["num_timesteps"] == 128
    assert ev["episodes"][0]["seed"] == 5
    assert (tmp_path / "eval.json").exists()


def test_evaluate_davs_checkpoint_and_overrides(davs_run, tmp_path):
    out, _ = davs_run
    ev = evaluate(out / "final", episodes=2, seed_start=0, overrides={"dynamics": "new"})
    m, s = ev["meta"], ev["summary"]
    assert m["dynamics"] == "new" and m["omega"] == 1.0 and m["train_seed"] == 0
    assert s["episodes"] == 2
    assert s["successes"] == sum(e["success"] for e in ev["episodes"])
    assert s["success_rate"] == s["successes"] / 2
    assert s["mean_length"] == pytest.approx(np.mean([e["length"] for e in ev["episodes"]]))
    assert len(s["success_rate_ci95"]) == 2
    for e in ev["episodes"]:
        assert 1 <= e["length"] <= 30
    # deterministic: the same scene gives the same episode
    ev2 = evaluate(out / "final" / "model.zip", episodes=1, seed_start=0,
                   overrides={"dynamics": "new"})
    assert ev2["episodes"][0] == ev["episodes"][0]


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_resume_continues_step_count(tmp_path):
    out = tmp_path / "run"
    train(tiny_cfg("davs", steps=64), out)
    rows1 = read_monitor(out / "monitor.csv")
    with pytest.raises(ValueError, match="--resume"):
        train(tiny_cfg("davs", steps=128), out)
    with pytest.raises(ValueError, match="differs"):
        train(tiny_cfg("davs", steps=128, seed=3), out, resume=True)
    res = train(tiny_cfg("davs", steps=192), out, resume=True)
    assert res.num_timesteps == 192 and res.session_steps == 128
    assert read_checkpoint(out / "final").num_timesteps == 192
    rows2 = read_monitor(out / "monitor.csv")
    assert rows2[: len(rows1)] == rows1 and len(rows2) > len(rows1)
    assert all(r["timesteps"] > 64 for r in rows2[len(rows1):])
    assert [r["episode"] for r in rows2] == list(range(len(rows2)))
    lines = (out / "throughput.jsonl").read_text().splitlines()
    assert [json.loads(x)["num_timesteps"] for x in lines] == [64, 192]


class _SigtermAtStep(gym.Wrapper):
    """Sends this process SIGTERM just before its ``at``-th step (a stop mid-rollout)."""

    def __init__(self, env, at: int):
        super().__init__(env)
        self.at, self.n = at, 0

    def step(self, action):
        self.n += 1
        if self.n == self.at:
            os.kill(os.getpid(), signal.SIGTERM)
        return self.env.step(action)


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_stop_mid_rollout_then_resume_ends_where_an_uninterrupted_run_does(tmp_path,
                                                                          monkeypatch):
    """Issue 9: a 3000 budget resumed after a SIGTERM ended at 3490 (uninterrupted 3072).

    Here the budget (100) is not a multiple of the rollout (32 steps), and the signal comes
    at step 40, in the middle of the second rollout."""
    from davs.methods import wrappers

    def cfg():
        return TrainConfig(env=TINY_ENV, method="ppo", total_steps=100, n_envs=1,
                           ppo=PPOConfig(n_steps=32, batch_size=32, n_epochs=1))

    ref = train(cfg(), tmp_path / "ref")
    assert ref.num_timesteps == 128 == read_checkpoint(tmp_path / "ref" / "final").num_timesteps
    real_make_env = wrappers.make_env
    monkeypatch.setattr(wrappers, "make_env",
                        lambda *a, **k: _SigtermAtStep(real_make_env(*a, **k), 40))
    out = tmp_path / "cut"
    cut = train(cfg(), out)
    # the rollout under way (steps 33-64) is finished and trained on, then saved
    assert cut.interrupted and cut.num_timesteps == 64 and cut.session_steps == 64
    ck = find_latest(out)
    assert ck.kind == "interrupt" and ck.num_timesteps == 64
    monkeypatch.undo()
    res = train(cfg(), out, resume=True)
    assert res.num_timesteps == ref.num_timesteps
    assert read_checkpoint(out / "final").num_timesteps == ref.num_timesteps
    # no collected step dropped or counted twice
    assert cut.session_steps + res.session_steps == ref.session_steps
    rows = read_monitor(out / "monitor.csv")
    assert [r["episode"] for r in rows] == list(range(len(rows)))
    assert [r["timesteps"] for r in rows] == sorted(r["timesteps"] for r in rows)
    assert all(r["timesteps"] <= ref.num_timesteps for r in rows)


def test_init_from_other_env_config(davs_run, tmp_path):
    src, _ = davs_run
    env = TINY_ENV.replace(ee_birth="random", camera_birth="random")
    res = train(tiny_cfg("davs", steps=64, env=env), tmp_path / "ft", init_from=src)
    assert res.num_timesteps == 64
    cfg = json.loads((tmp_path / "ft" / "config.json").read_text())
    assert cfg["init_from"] == str(src) and cfg["env"]["ee_birth"] == "random"
    # a different method's policy does not fit
    with pytest.raises(CheckpointError, match="observation space"):
        train(tiny_cfg("ppo", steps=64), tmp_path / "bad", init_from=src)


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_resume_of_an_init_from_run_without_checkpoint_restarts_from_its_source(
        davs_run, tmp_path, caplog):
    """A run started with init_from and stopped before its first checkpoint restarts from its
    source's weights, not from fresh ones, and says only that."""
    import shutil

    from davs.experiments.checkpoint import load_ppo, resolve_checkpoint

    src, _ = davs_run
    out = tmp_path / "ft"
    cfg = tiny_cfg("davs", steps=64, seed=5)  # another seed: fresh weights differ from src's
    train(cfg, out, init_from=src)
    # as after a stop before the first checkpoint: config.json only
    for p in out.iterdir():
        if p.name != "config.json":
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    with caplog.at_level("WARNING", logger="davs"):
        res = train(cfg, out, resume=True)
    assert res.num_timesteps == 64
    assert "restarting from its --init-from" in caplog.text
    assert "starting from scratch" not in caplog.text  # what it does not do
    want = load_ppo(resolve_checkpoint(src).model_path).policy.state_dict()
    got = load_ppo(resolve_checkpoint(out).model_path).policy.state_dict()
    # one PPO update (2 Adam steps of ~3e-4 each) away from the source; fresh weights of
    # seed 5 lie some 0.1 away
    gap = max(float((want[k] - got[k]).abs().max()) for k in want)
    assert gap < 5e-3, gap
    assert json.loads((out / "config.json").read_text())["init_from"] == str(src)


def test_cli_errors_on_bad_checkpoints(davs_run, tmp_path, capsys):
    out, _ = davs_run
    # missing
    assert main(["evaluate", "--checkpoint", str(tmp_path / "nope"), "--episodes", "1"]) == 2
    assert "does not exist" in capsys.readouterr().err
    # corrupt model.zip
    bad = tmp_path / "corrupt"
    bad.mkdir()
    (bad / "model.zip").write_bytes(b"not a zip")
    (bad / "meta.json").write_text((out / "final" / "meta.json").read_text())
    assert main(["evaluate", "--checkpoint", str(bad), "--episodes", "1"]) == 2
    assert "cannot load the model" in capsys.readouterr().err
    # corrupt metadata
    (bad / "meta.json").write_text("{")
    assert main(["evaluate", "--checkpoint", str(bad), "--episodes", "1"]) == 2
    assert "corrupt checkpoint metadata" in capsys.readouterr().err
    # mismatched: a davs policy claimed to be ppo (no "davs" observation key)
    mis = tmp_path / "mismatch"
    mis.mkdir()
    for f in ("model.zip", "vecnormalize.pkl"):
        (mis / f).write_bytes((out / "final" / f).read_bytes())
    meta = json.loads((out / "final" / "meta.json").read_text())
    meta["config"]["method"] = "ppo"
    (mis / "meta.json").write_text(json.dumps(meta))
    assert main(["evaluate", "--checkpoint", str(mis), "--episodes", "1"]) == 2
    assert "observation space" in capsys.readouterr().err
    # neither / both sources
    assert main(["evaluate", "--episodes", "1"]) == 2


def test_a_wrong_pickle_or_an_overflowing_number_is_a_checkpoint_error(davs_run, tmp_path,
                                                                          capsys, caplog):
    import pickle
    import shutil

    from davs.experiments.checkpoint import CheckpointError

    out, _ = davs_run
    # A whole pickle of another object passes check_files, and used to crash every consumer
    # with an AttributeError.
    wrong = tmp_path / "wrong"
    shutil.copytree(out / "final", wrong)
    (wrong / "vecnormalize.pkl").write_bytes(pickle.dumps({"obs_rms": None}))
    assert main(["evaluate", "--checkpoint", str(wrong), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "holds a builtins.dict, not SB3's VecNormalize" in err and len(err.splitlines()) == 1
    # --init-from refuses it before config.json names it.
    with pytest.raises(CheckpointError, match="not SB3's VecNormalize"):
        train(tiny_cfg("davs", steps=64), tmp_path / "init", init_from=wrong)
    assert not (tmp_path / "init" / "config.json").exists()
    # JSON's 1e999 reads as inf: int(inf) overflowed out of read_checkpoint.
    inf = tmp_path / "inf"
    shutil.copytree(out / "final", inf)
    meta = json.loads((inf / "meta.json").read_text())
    meta["num_timesteps"] = 1e999
    (inf / "meta.json").write_text(json.dumps(meta))
    assert main(["evaluate", "--checkpoint", str(inf), "--episodes", "1"]) == 2
    assert "corrupt checkpoint metadata" in capsys.readouterr().err
    # --resume passes over a newest checkpoint with the wrong pickle to the intact one.
    run = tmp_path / "run"
    shutil.copytree(out, run)
    newest = run / "checkpoints" / "step_000000999"
    shutil.copytree(wrong, newest)
    meta = json.loads((newest / "meta.json").read_text())
    meta["num_timesteps"], meta["kind"] = 999, "periodic"
    (newest / "meta.json").write_text(json.dumps(meta))
    with caplog.at_level("WARNING", logger="davs.experiments.train"):
        res = train(tiny_cfg("davs", steps=192), run, resume=True)
    assert res.num_timesteps == 192 and res.session_steps == 64  # from final/'s 128
    assert any("cannot resume from" in r.getMessage() and "step_000000999" in r.getMessage()
               for r in caplog.records)


def test_cli_evaluate_scripted_policy(tmp_path, capsys):
    out = tmp_path / "oracle.json"
    assert main(["evaluate", "--policy", "oracle", "--episodes", "1", "--seed-start", "0",
                 "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    # the newest task's clean env by default (davs.env_specs.ENV_IDS[0])
    assert d["meta"]["method"] == "oracle" and d["meta"]["env_id"] == ENV_IDS[0]
    assert d["meta"]["camera_birth"] == "fixed"
    assert "success rate" in capsys.readouterr().out


def test_cli_train_and_record(davs_run, tmp_path, capsys):
    out = tmp_path / "cli_run"
    rc = main(["train", "--method", "static", "--steps", "64", "--n-steps", "64",
               "--n-envs", "1", "--image-size", "36", "--out", str(out), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "env steps/s" in text and "per env step" in text
    assert find_latest(out).num_timesteps == 64
    rec = tmp_path / "rec"
    src, _ = davs_run
    assert main(["record", "--checkpoint", str(src), "--seed", "0", "--out", str(rec),
                 "--frames", "3", "--size", "64"]) == 0
    assert (rec / "davs_seed0_filmstrip_seed0.png").read_bytes()[:4] == b"\x89PNG"
    assert any(rec.glob("davs_seed0_episode_seed0.*"))
    assert json.loads((rec / "davs_seed0_episode_seed0.json").read_text())["method"] == "davs"
    # a second policy into the same folder keeps the first one's files (the oracle: it ends
    # in some 25 actions, where random actions run the whole 200)
    assert main(["record", "--policy", "oracle", "--seed", "0", "--out", str(rec),
                 "--frames", "3", "--size", "64"]) == 0
    assert json.loads((rec / "oracle_episode_seed0.json").read_text())["method"] == "oracle"
    assert json.loads((rec / "davs_seed0_episode_seed0.json").read_text())["method"] == "davs"


def test_confidence_intervals():
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    m, lo, hi = mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and lo == pytest.approx(2 - 2.4843, abs=1e-3)
    assert mean_ci([5.0])[1] is None


def _train_then_sigterm(out, method: str, steps: int, n_steps: int, wait_for: str,
                        extra_wait: float) -> tuple[list[str], subprocess.Popen, str]:
    """Start `davs train` (2 workers) in a subprocess, SIGTERM it once ``out/wait_for``
    exists plus ``extra_wait`` seconds; returns the command, the process and its stderr."""
    cmd = [sys.executable, "-m", "davs", "train", "--method", method, "--steps", str(steps),
           "--n-steps", str(n_steps), "--n-envs", "2", "--image-size", "36", "--out", str(out),
           "--no-progress"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / wait_for).exists():
        time.sleep(0.05)
    time.sleep(extra_wait)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    return cmd, p, err


@pytest.mark.slow
def test_subproc_training_sigterm_then_resume(tmp_path):
    """Two workers; SIGTERM mid-run saves an 'interrupt' checkpoint; --resume finishes."""
    out = tmp_path / "sub"
    cmd, p, err = _train_then_sigterm(out, "davs", 4000, 64, "monitor.csv", 8.0)
    assert p.returncode == 130, err
    ck = find_latest(out)
    assert ck is not None and ck.kind == "interrupt" and 0 < ck.num_timesteps < 4000
    # The stop waits for the rollout under way (64 steps x 2 workers) and its update: the
    # checkpoint sits on a rollout boundary, so no collected step is lost or counted twice.
    assert ck.num_timesteps % 128 == 0
    # a budget that is not a multiple of the rollout (128 steps)
    rc = subprocess.run(cmd[:-1] + ["--resume", "--steps", str(ck.num_timesteps + 200),
                                    "--no-progress"], capture_output=True, text=True,
                        env={**os.environ}, timeout=300)
    assert rc.returncode == 0, rc.stderr
    # exactly what an uninterrupted run with this budget ends at: the first rollout
    # boundary at or past it
    assert read_checkpoint(out / "final").num_timesteps == ck.num_timesteps + 256


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_extending_a_finished_run_resumes_the_full_state(tmp_path, caplog):
    import zipfile

    from davs.experiments.checkpoint import list_checkpoints

    out = tmp_path / "run"
    train(tiny_cfg("ppo", steps=64), out)
    best = find_latest(out)
    # the full state beside the slim final, at the same step count, is the one to resume
    assert best.num_timesteps == 64 and best.kind != "final" and best.path.parent.name == \
        "checkpoints"
    with zipfile.ZipFile(best.model_path) as z:
        full = {i.filename: i.file_size for i in z.infolist()}
    assert full["policy.optimizer.pth"] > 0.5 * full["policy.pth"]  # Adam's moments kept
    assert [c.kind for c in list_checkpoints(out)][-1] == "final"
    # a torn save and a corrupt newest checkpoint (a whole zip, so that only loading finds
    # the fault; a torn one is skipped before: test_grid): cleaned, and the previous one used
    (out / "checkpoints" / "step_000000099.tmp").mkdir()
    with zipfile.ZipFile(best.model_path, "w") as z:
        z.writestr("data", "not a model")
    with caplog.at_level("WARNING"):
        res = train(tiny_cfg("ppo", steps=128), out, resume=True)
    assert res.num_timesteps == 128 and read_checkpoint(out / "final").num_timesteps == 128
    assert not (out / "checkpoints" / "step_000000099.tmp").exists()
    text = caplog.text
    assert "torn checkpoint" in text and "trying the previous checkpoint" in text
    assert "slim" in text  # it fell back to the slim final/, and says so


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_cli_resume_keeps_the_saved_workers_and_interval(tmp_path, capsys):
    out = tmp_path / "cli"
    base = ["train", "--method", "ppo", "--image-size", "36", "--n-steps", "32",
            "--out", str(out), "--no-progress"]
    assert main(base + ["--steps", "32", "--n-envs", "1", "--checkpoint-minutes", "7"]) == 0
    assert main(base + ["--steps", "64", "--resume"]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert (cfg["n_envs"], cfg["checkpoint_minutes"], cfg["total_steps"]) == (1, 7.0, 64)
    capsys.readouterr()


@pytest.mark.slow
def test_sigterm_during_set_up_exits_cleanly(tmp_path):
    """A signal while the workers start: exit 130, no traceback, a checkpoint on a boundary."""
    out = tmp_path / "early"
    _, p, err = _train_then_sigterm(out, "ppo", 2000, 32, "config.json", 0.0)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    ck = find_latest(out)
    assert ck is not None and ck.num_timesteps % 64 == 0


def _catches(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler for ``signum`` (Linux: SigCgt in /proc)."""
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) & (1 << (signum - 1)))
    return False


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads /proc")
def test_sigterm_while_torch_imports_is_a_clean_stop(tmp_path):
    """A SIGTERM as soon as `davs train` can catch one (torch and SB3 still importing):
    exit 130, one line on stderr, nothing written; before, the default action killed it
    (exit 143)."""
    out = tmp_path / "never"
    p = subprocess.Popen([sys.executable, "-m", "davs", "train", "--steps", "64", "--out",
                          str(out), "--no-progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and p.poll() is None and not _catches(p.pid, signal.SIGTERM):
        time.sleep(0.002)
    assert p.poll() is None, "the command ended before it caught SIGTERM"
    p.send_signal(signal.SIGTERM)
    stdout, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert err.strip().splitlines() == [
        "davs train: stopped by signal 15 before training started; nothing was written"]
    assert stdout == "" and not out.exists()


def test_a_stop_flag_over_one_that_caught_a_signal_starts_requested():
    """The CLI's early flag hands a signal that came before train() installed its own."""
    from davs.stop import StopFlag

    before = signal.getsignal(signal.SIGTERM)
    early = StopFlag(escalate=False, announce=False).install()
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)  # a second one is only recorded: no escalation
        assert early.requested and early.signal == signal.SIGTERM
        inner = StopFlag().install()
        try:
            assert inner.requested and inner.signal == signal.SIGTERM
        finally:
            inner.uninstall()
        assert not StopFlag().requested  # a flag not installed over it starts clear
    finally:
        early.uninstall()
    assert signal.getsignal(signal.SIGTERM) == before


def _worker_setup(index: int):
    """In a fresh process: build a worker env as SubprocVecEnv does, report its settings."""
    import torch
    from threadpoolctl import threadpool_info

    from davs.experiments.train import _worker_env

    env = _worker_env("CubeBagClean-v2", {}, "ppo", None, 0.99, True, index)
    blas = sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})
    env.close()
    return sorted(os.sched_getaffinity(0)), blas, torch.get_num_threads()


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="Linux affinity API")
def test_workers_are_pinned_round_robin_with_one_blas_and_one_torch_thread():
    import multiprocessing as mp

    cores = sorted(os.sched_getaffinity(0))
    # a fresh process per worker index, as SubprocVecEnv starts them
    with mp.get_context("spawn").Pool(1, maxtasksperchild=1) as pool:
        got = [pool.apply(_worker_setup, (i,)) for i in range(3)]
    for i, (affinity, blas, torch_threads) in enumerate(got):
        want = [cores[i % len(cores)]] if len(cores) > 1 else cores
        assert affinity == want, (i, affinity, want)
        assert blas in ([1], [])  # one BLAS thread (or no BLAS library found)
        assert torch_threads == 1


def test_learner_threads_callback_uses_more_threads_only_for_the_update():
    import torch

    from davs.experiments.monitor import LearnerThreadsCallback

    before = torch.get_num_threads()
    cb = LearnerThreadsCallback(update=2)
    try:
        cb._on_rollout_end()
        assert torch.get_num_threads() == 2
        cb._on_rollout_start()
        assert torch.get_num_threads() == 1
        cb._on_rollout_end()
        cb._on_training_end()
        assert torch.get_num_threads() == 1
        assert LearnerThreadsCallback(update=0).update == 1
    finally:
        torch.set_num_threads(before)
