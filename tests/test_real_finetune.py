"""``davs finetune``: PPO fine-tuning of a checkpoint on RealCubeBagEnv (sim backend and the
ur backend against the ur-rtde fake), budget, resume, stops, operator reset, CLI errors."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("cv2")

from _real_synth import ring_frame  # noqa: E402

from davs.cli import main  # noqa: E402
from davs.cli.finetune_cmds import PROMPT, confirm_from_stream  # noqa: E402
from davs.envs.config import CubeBagConfig  # noqa: E402
from davs.experiments.checkpoint import find_latest, read_checkpoint  # noqa: E402
from davs.experiments.config import PPOConfig, TrainConfig  # noqa: E402
from davs.experiments.monitor import read_monitor  # noqa: E402
from davs.experiments.train import train  # noqa: E402
from davs.real.config import load_config  # noqa: E402
from davs.real.fake_ur import FakeController, fake_modules  # noqa: E402
from davs.real.finetune import RigStopFlag, finetune  # noqa: E402
from davs.real.interfaces import RGBDCamera  # noqa: E402
from davs.real.safety import Interrupted  # noqa: E402
from davs.real.transforms import invert, perceiver_tcp_pose, ur_pose_from_matrix  # noqa: E402

MAX_STEPS = 24  # every fake-UR episode runs to the time limit (no cube in its frames)
N_STEPS = 16


def _small_camera(cam, k: int = 4):
    """The D435 at 1/k of the resolution (same field of view): fast frames."""
    return dataclasses.replace(cam, width=cam.width // k, height=cam.height // k,
                               fx=cam.fx / k, fy=cam.fy / k, cx=(cam.cx + 0.5) / k - 0.5,
                               cy=(cam.cy + 0.5) / k - 0.5)


_BASE = load_config()
CFG = _BASE.replace(camera=_small_camera(_BASE.camera), overhead=_small_camera(_BASE.overhead))


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A tiny davs checkpoint (36 px images, 24-step episodes) to fine-tune."""
    out = tmp_path_factory.mktemp("src") / "davs"
    cfg = TrainConfig(env=CubeBagConfig(image_size=36, max_steps=MAX_STEPS), method="davs",
                      total_steps=32, n_envs=1, ppo=PPOConfig(n_steps=32, batch_size=32,
                                                              n_epochs=1))
    train(cfg, out)
    return out


class SynthCamera(RGBDCamera):
    """The perceiver's camera on the fake arm: a green ring about the sphere centre, no cube
    (so no episode succeeds and each one lasts ``max_steps``)."""

    name = "camera"

    def __init__(self, cfg, perceiver) -> None:
        self.cfg, self.perceiver = cfg, perceiver
        self.intr = cfg.camera.intrinsics()
        self.frames = 0

    def frame(self):
        self.frames += 1
        t = self.cfg.perceiver.T_world_base.matrix() @ self.perceiver.tcp_pose()
        c = np.asarray(self.cfg.centre_world_m) + np.array([0.0, 0.0, 0.08])
        return ring_frame(self.intr, t, c, 0.15, 0.03, floor_z=c[2] - 0.3)


def _controllers(cfg=CFG):
    birth = perceiver_tcp_pose(math.radians(-35.0), math.radians(60.0),
                               np.asarray(cfg.centre_world_m), cfg.radius_m,
                               cfg.perceiver.T_world_base.matrix())
    rest = np.eye(4)
    rest[:3, :3] = np.diag([1.0, -1.0, -1.0])
    rest[:3, 3] = cfg.actor.rest_world_m
    rest = invert(cfg.actor.T_world_base.matrix()) @ rest
    return (FakeController(cfg.perceiver.host, tcp_pose=ur_pose_from_matrix(birth)),
            FakeController(cfg.actor.host, tcp_pose=ur_pose_from_matrix(rest)))


def _ur(source, out, ctrls, **kw):
    cams = {}

    def cameras(cfg, perceiver):
        cams["camera"] = SynthCamera(cfg, perceiver)
        return cams["camera"], None

    kw.setdefault("reset", "scripted")
    res = finetune(source, out, backend="ur", config=CFG.replace(soi_source="perceiver"),
                   n_steps=N_STEPS, ur_modules=fake_modules(*ctrls), cameras=cameras, **kw)
    return res, cams


def _stops_after_last_move(c: FakeController) -> int:
    names = c.names()
    last = max(i for i, n in enumerate(names) if n == "moveL")
    return names[last:].count("stopL")


def _vn(path):
    with open(path, "rb") as fh:
        return pickle.load(fh)


def test_sim_backend_finetune_is_a_train_run(source, tmp_path):
    out = tmp_path / "ft"
    res = finetune(source, out, backend="sim", config=CFG, episodes=1, n_steps=N_STEPS)
    assert res.stopped is None and res.episodes >= 1
    # The small overhead sees no rim at birth: the first DAVS is the prior's, and counted.
    assert res.method == "davs" and res.davs_steps["prior"] >= 1
    assert set(res.davs_steps) == {"fallback", "held", "prior"}
    final = read_checkpoint(out / "final")
    # the first rollout boundary at or after the first episode's end
    rows = read_monitor(out / "monitor.csv")
    assert final.num_timesteps % N_STEPS == 0
    assert rows[0]["timesteps"] <= final.num_timesteps < rows[0]["timesteps"] + N_STEPS
    assert [r["episode"] for r in rows] == list(range(len(rows)))
    # the checkpoint is the source's sim run with the fine-tuning PPO settings
    src = read_checkpoint(source / "final")
    assert final.config.env_id == src.config.env_id and final.config.env == src.config.env
    assert (final.config.n_envs, final.config.ppo.n_steps, final.config.ppo.batch_size) == \
        (1, N_STEPS, N_STEPS)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["finetune"]["source"] == str(source) and cfg["finetune"]["backend"] == "sim"
    assert cfg["init_from"] == str(source / "final") and cfg["finetune"]["reset"] == "scripted"
    assert any((out / "tb").rglob("events.out.tfevents.*"))
    # normalisation statistics kept as the source's; the policy itself changed
    a, b = _vn(source / "final" / "vecnormalize.pkl"), _vn(out / "final" / "vecnormalize.pkl")
    for k in a.obs_rms:
        np.testing.assert_array_equal(a.obs_rms[k].mean, b.obs_rms[k].mean)
    np.testing.assert_array_equal(a.ret_rms.var, b.ret_rms.var)
    from davs.experiments.checkpoint import load_ppo

    pa = load_ppo(source / "final" / "model.zip").policy.state_dict()
    pb = load_ppo(out / "final" / "model.zip").policy.state_dict()
    assert any(not np.array_equal(pa[k].numpy(), pb[k].numpy()) for k in pa)
    # davs evaluate runs the fine-tuned policy in the source's sim env
    from davs.experiments.evaluate import evaluate

    ev = evaluate(out, episodes=1, seed_start=3)
    assert ev["meta"]["checkpoint"] == str(out / "final")
    assert ev["meta"]["env_id"] == src.config.env_id


def test_a_deploy_with_the_perceivers_own_soi_moves_the_camera_at_birth(source, tmp_path):
    """The lid hides the rim at birth, so the perceiver sees no SOI: the camera used not to
    move at all (v3's davs: 0/20). Now the DAVS is the prior's at step 0, the held SOI's
    later, and the deploy counts both."""
    from davs.real.deploy import deploy

    infos = []
    res = deploy(source, backend="sim", config=CFG.replace(soi_source="perceiver"),
                 episodes=1, seed_start=0, out=tmp_path / "d.json",
                 on_step=lambda seed, info: infos.append(info))
    row, s = res["episodes"][0], res["summary"]
    assert len(infos[0]["soi_world"]) == 0 and infos[0]["davs_soi_source"] == "prior"
    assert math.hypot(*infos[1]["camera_action_env"]) > 0
    moved = np.degrees(np.abs(infos[1]["camera_pitch_yaw"] - infos[0]["camera_pitch_yaw"]))
    assert moved.max() > 0.1
    last = infos[-1]
    assert (row["davs_held"], row["davs_prior"], row["davs_fallback"]) == (
        last["davs_held"], last["davs_prior"], last["davs_fallback"])
    assert row["davs_prior"] >= 1
    sources = [i["davs_soi_source"] for i in infos]
    assert sources.count("prior") == row["davs_prior"]
    assert sources.count("held") == row["davs_held"]
    assert (s["davs_prior_steps"], s["davs_held_steps"], s["davs_fallback_steps"]) == (
        row["davs_prior"], row["davs_held"], row["davs_fallback"])
    assert json.loads((tmp_path / "d.json").read_text())["summary"]["davs_prior_steps"] >= 1


def test_the_finetune_cli_prints_the_davs_step_counts(monkeypatch, tmp_path, capsys, source):
    import types

    import davs.real.finetune as ft

    train = types.SimpleNamespace(run_dir=tmp_path, num_timesteps=32, session_steps=32,
                                  wall_seconds=1.0, final_checkpoint=tmp_path / "final")
    done = ft.FinetuneResult(train, ft.FinetuneConfig(source=str(source),
                                                      source_num_timesteps=32),
                             method="davs", davs_steps={"fallback": 1, "held": 5, "prior": 2})
    monkeypatch.setattr(ft, "finetune", lambda *a, **k: done)
    assert main(["finetune", "--checkpoint", str(source), "--out", str(tmp_path / "o")]) == 0
    assert "DAVS steps this session: fallback 1, held 5, prior 2" in capsys.readouterr().out


def test_fake_ur_finetune_goes_through_the_safety_layer(source, tmp_path):
    ctrls = _controllers()
    res, cams = _ur(source, tmp_path / "ur", ctrls, episodes=2)
    assert res.stopped is None
    rows = read_monitor(tmp_path / "ur" / "monitor.csv")
    assert [r["length"] for r in rows] == [MAX_STEPS, MAX_STEPS]
    assert [r["success"] for r in rows] == [0, 0]
    # 2 x 24 steps end exactly on the boundary at 48, where the budget is checked
    assert read_checkpoint(tmp_path / "ur" / "final").num_timesteps == 48
    pc, ac = ctrls
    for c in ctrls:
        assert c.watchdog_hz == CFG.rtde.watchdog_min_hz and c.names().count("moveL") > 20
        # finished: only the close path stops the arms (Rig.stop, then URArm.close)
        assert _stops_after_last_move(c) == 2
        assert c.names()[-3:] == ["stopScript", "disconnect[control]", "disconnect[receive]"]
    # every actor target was clamped to the workspace box in the world frame
    t = CFG.actor.T_world_base.matrix()
    from davs.real.transforms import matrix_from_ur_pose

    for name, args in ac.calls:
        if name == "moveL":
            p = (t @ matrix_from_ur_pose(args[0]))[:3, 3]
            assert np.all(p >= np.asarray(CFG.actor.box_low_world_m) - 1e-9)
            assert np.all(p <= np.asarray(CFG.actor.box_high_world_m) + 1e-9)
    # the watchdogs were kicked during the PPO updates too (more kicks than moves + polls)
    assert pc.names().count("kickWatchdog") > pc.names().count("getAsyncOperationProgress")
    assert cams["camera"].frames >= 48


def test_sigterm_mid_rollout_stops_the_arms_and_resume_ends_at_the_same_total(source,
                                                                             tmp_path):
    ref, _ = _ur(source, tmp_path / "ref", _controllers(), episodes=3)
    ref_steps = read_checkpoint(tmp_path / "ref" / "final").num_timesteps
    assert ref.stopped is None and ref_steps == 80  # episodes end at 24, 48, 72

    ctrls = _controllers()
    armed = {"on": False, "sent": 0}

    def on_episode(k, st):
        armed["on"] = k == 1  # after the second episode: SIGTERM during the next move

    def on_poll(c):
        if armed["on"] and not armed["sent"]:
            armed["sent"] = 1
            os.kill(os.getpid(), signal.SIGTERM)

    ctrls[0].on_poll = on_poll
    out = tmp_path / "cut"
    res, _ = _ur(source, out, ctrls, episodes=3, on_episode=on_episode)
    assert armed["sent"] and res.stopped == "signal" and "SIGTERM" in res.reason
    ck = find_latest(out)
    # the move under way was stopped: both arms got stopL from the safety layer's execute
    # and again from the fine-tuning's stop, before the rig's own stop and close (2)
    for c in ctrls:
        assert _stops_after_last_move(c) == 4
    # the cut rollout is dropped: the checkpoint is the last boundary's, labelled so
    assert ck.kind == "interrupt" and ck.num_timesteps == 48
    assert len(read_monitor(out / "monitor.csv")) == 2
    res2, _ = _ur(None, out, _controllers(), episodes=3, resume=True)
    assert res2.stopped is None and res2.episodes == ref.episodes == 3
    assert read_checkpoint(out / "final").num_timesteps == ref_steps
    rows = read_monitor(out / "monitor.csv")
    assert [r["episode"] for r in rows] == [0, 1, 2]
    assert [r["timesteps"] for r in rows] == [24, 48, 72]


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_episodes_finished_in_a_dropped_rollout_do_not_count(source, tmp_path):
    ctrls = _controllers()
    armed = {"on": False}

    def on_episode(k, st):
        armed["on"] = k == 2  # episode 2 ends at step 72, inside the rollout from 64

    def on_poll(c):
        if armed["on"]:
            armed["on"] = False
            os.kill(os.getpid(), signal.SIGINT)

    ctrls[0].on_poll = on_poll
    res, _ = _ur(source, tmp_path / "drop", ctrls, episodes=5, on_episode=on_episode)
    assert res.stopped == "signal" and "SIGINT" in res.reason
    assert res.train.num_timesteps == 64 and find_latest(tmp_path / "drop").num_timesteps == 64
    # monitor.csv still has episode 2's row (--resume drops it); the count does not
    assert len(read_monitor(tmp_path / "drop" / "monitor.csv")) == 3 and res.episodes == 2


def test_stop_request_during_an_update_stops_before_the_next_move(source, tmp_path,
                                                                  monkeypatch):
    import torch

    ctrls = _controllers()
    seen = {}
    inner = torch.optim.Adam.step

    def step(self, *a, **k):
        if not seen:
            seen["moves"] = ctrls[1].names().count("moveL")
            os.kill(os.getpid(), signal.SIGTERM)
        return inner(self, *a, **k)

    monkeypatch.setattr(torch.optim.Adam, "step", step)
    res, _ = _ur(source, tmp_path / "upd", ctrls, episodes=3)
    assert res.stopped == "signal"
    ck = find_latest(tmp_path / "upd")
    # the update finished and was saved at its boundary; the arms did not move again
    assert ck.kind == "interrupt" and ck.num_timesteps == N_STEPS
    assert ctrls[1].names().count("moveL") == seen["moves"]


def test_rig_stop_flag_raises_while_moving_and_defers_during_updates():
    f = RigStopFlag()
    f.moving = False
    f._handler(signal.SIGTERM, None)
    assert f.requested and f.signal == signal.SIGTERM
    with pytest.raises(Interrupted, match="SIGINT"):  # a second signal: at once
        f._handler(signal.SIGINT, None)
    g = RigStopFlag()
    with pytest.raises(Interrupted, match="SIGTERM"):
        g._handler(signal.SIGTERM, None)


def test_operator_reset_reads_the_injected_stream(source, tmp_path):
    stream, shown = io.StringIO("\n" * 5), io.StringIO()
    res, _ = _ur(source, tmp_path / "op", _controllers(), episodes=2, reset="operator",
                 confirm=confirm_from_stream(stream, shown))
    assert res.stopped is None
    # resets at steps 0, 24 and 48 (the one after the last episode): one line each
    assert shown.getvalue().count(PROMPT) == 3
    assert stream.read() == "\n" * 2
    # the input ends before the second reset: a safety stop, the last boundary saved
    ctrls = _controllers()
    res, _ = _ur(source, tmp_path / "op2", ctrls, episodes=2, reset="operator",
                 confirm=confirm_from_stream(io.StringIO("\n"), io.StringIO()))
    assert res.stopped == "safety" and "input closed" in res.reason
    assert find_latest(tmp_path / "op2").num_timesteps == N_STEPS
    # episode 0's last step never returned (its reset raised): nothing was recorded
    assert res.episodes == 0 and read_monitor(tmp_path / "op2" / "monitor.csv") == []
    for c in ctrls:  # the fine-tuning's stop, then the rig's stop and close
        assert _stops_after_last_move(c) == 3


def _one_error_line(capsys) -> str:
    """The error line: the only stderr line (ours), or argparse's after its usage; both
    with argparse's prefix."""
    err = capsys.readouterr().err.strip().splitlines()
    if err and err[0].startswith("usage:"):
        assert err[-1].startswith("davs finetune: error:"), err
        return err[-1]
    assert len(err) == 1 and err[0].startswith("davs finetune: error:"), err
    return err[0]


def test_cli_bad_input_exits_2_with_one_line_and_creates_nothing(source, tmp_path, capsys):
    out = tmp_path / "o"
    base = ["finetune", "--backend", "sim", "--out", str(out)]
    assert main(base + ["--checkpoint", str(tmp_path / "missing")]) == 2
    assert "does not exist" in _one_error_line(capsys)
    assert not out.exists()
    with pytest.raises(SystemExit) as e:
        main(base + ["--checkpoint", str(source), "--episodes", "0"])
    assert e.value.code == 2 and "must be >= 1" in _one_error_line(capsys)
    f = tmp_path / "file"
    f.write_text("keep")
    with pytest.raises(SystemExit) as e:
        main(["finetune", "--checkpoint", str(source), "--out", str(f)])
    assert e.value.code == 2 and "is a file" in _one_error_line(capsys)
    assert f.read_text() == "keep"
    assert main(base + ["--resume"]) == 2
    assert "holds no run" in _one_error_line(capsys)
    # a train run is not resumed as a fine-tuning run
    assert main(["finetune", "--resume", "--out", str(source)]) == 2
    assert "not a fine-tuning run" in _one_error_line(capsys)


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_cli_sigint_exits_130_with_a_checkpoint_then_resume_finishes(source, tmp_path,
                                                                     monkeypatch, capsys):
    from davs.real import sim

    calls = {"n": 0}
    inner = sim.SimArm.wait

    def wait(self, timeout_s):
        calls["n"] += 1
        if calls["n"] == 40:  # during a rollout (each step waits for both arms)
            os.kill(os.getpid(), signal.SIGINT)
        return inner(self, timeout_s)

    monkeypatch.setattr(sim.SimArm, "wait", wait)
    out = tmp_path / "cli"
    argv = ["finetune", "--backend", "sim", "--episodes", "1", "--n-steps", str(N_STEPS),
            "--out", str(out)]
    assert main(argv + ["--checkpoint", str(source)]) == 130
    err = capsys.readouterr().err
    assert "interrupted: SIGINT received" in err and "Traceback" not in err
    ck = find_latest(out)
    assert ck.kind == "interrupt" and ck.num_timesteps % N_STEPS == 0
    monkeypatch.setattr(sim.SimArm, "wait", inner)
    assert main(argv + ["--resume"]) == 0
    assert read_checkpoint(out / "final").num_timesteps % N_STEPS == 0
    assert len(read_monitor(out / "monitor.csv")) >= 1


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_resume_with_its_budget_met_is_nothing_to_do_and_opens_no_rig(source, tmp_path,
                                                                     monkeypatch, capsys):
    import davs.real.deploy as deploy_mod

    out = tmp_path / "done"
    argv = ["finetune", "--backend", "sim", "--episodes", "1", "--n-steps", str(N_STEPS),
            "--out", str(out)]
    assert main(argv + ["--checkpoint", str(source)]) == 0
    before = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
              if p.is_file() and "tb" not in p.parts}
    opened = []

    def open_rig(*a, **k):
        opened.append(1)
        raise AssertionError("the rig was opened")

    monkeypatch.setattr(deploy_mod, "open_rig", open_rig)
    monkeypatch.setattr("sys.stdin", io.StringIO(""))  # nobody there to reset the bag
    capsys.readouterr()
    assert main(argv + ["--resume"]) == 0
    captured = capsys.readouterr()
    assert "nothing to do" in captured.out and captured.err == ""
    assert not opened
    after = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
             if p.is_file() and "tb" not in p.parts}
    assert after == before  # no checkpoint, no config.json rewritten


def test_a_met_budget_is_checked_before_the_rig_opens(source, tmp_path, monkeypatch, capsys):
    """The fast twin of the test above: the finished fine-tuning run is the source's own
    folder under a ``finetune`` block of one episode (its 32 steps end a 24-step one)."""
    import davs.real.deploy as deploy_mod
    from davs.real.finetune import _rig_dict
    from davs.real.finetune_config import FinetuneConfig

    out = tmp_path / "done"
    shutil.copytree(source, out)
    raw = json.loads((out / "config.json").read_text())
    raw["finetune"] = FinetuneConfig(source=str(source), source_num_timesteps=32,
                                     episodes=1, n_steps=N_STEPS,
                                     rig=_rig_dict(load_config())).to_dict()
    (out / "config.json").write_text(json.dumps(raw))
    before = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
              if p.is_file()}

    def open_rig(*a, **k):
        raise AssertionError("the rig was opened")

    monkeypatch.setattr(deploy_mod, "open_rig", open_rig)
    monkeypatch.setattr("sys.stdin", io.StringIO(""))  # nobody there to reset the bag
    assert main(["finetune", "--resume", "--episodes", "1", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("nothing to do: ") and captured.err == "", captured
    after = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
             if p.is_file()}
    assert after == before  # nothing moved, nothing written


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_a_sim_failure_ends_the_episode_and_training_goes_on(source, tmp_path, monkeypatch):
    from davs.real import sim
    from davs.sim.scene import SimFailure

    calls = {"n": 0}
    inner = sim.SimLab.check_physics

    def check(self):
        calls["n"] += 1
        if calls["n"] == 5:
            raise SimFailure("cloth edge stretch 9.99 exceeds 3.00")
        return inner(self)

    monkeypatch.setattr(sim.SimLab, "check_physics", check)
    res = finetune(source, tmp_path / "sf", backend="sim", config=CFG, episodes=2,
                   n_steps=N_STEPS)
    assert res.stopped is None
    rows = read_monitor(tmp_path / "sf" / "monitor.csv")
    # the 5th physics check is the 4th step's (the 1st is the reset's actor move): it ended
    # episode 0 there as a failure, and episode 1 ran on
    assert "stretch 9.99" in rows[0]["sim_failure"] and rows[0]["success"] == 0
    assert rows[0]["length"] == 4
    assert len(rows) >= 2 and rows[1]["sim_failure"] is None


# ---------------------------------------------------------------- a start that is cut short
@pytest.fixture(scope="module")
def small_toml(tmp_path_factory):
    """The shipped config with the cameras at 1/4 of the resolution (as ``CFG``), for the
    CLI: fast frames."""
    from davs.real.config import example_text

    t = example_text()
    for a, b in (("width = 640", "width = 160"), ("height = 480", "height = 120"),
                 ("fx = 615.0", "fx = 153.75"), ("fy = 615.0", "fy = 153.75"),
                 ("cx = 319.5", "cx = 79.5"), ("cy = 239.5", "cy = 59.5")):
        assert t.count(a) == 2, a
        t = t.replace(a, b)
    p = tmp_path_factory.mktemp("rig") / "small.toml"
    p.write_text(t)
    assert load_config(p).camera == CFG.camera
    return str(p)


def _max_weight_change(a, b) -> float:
    from davs.experiments.checkpoint import load_ppo

    pa = load_ppo(a / "model.zip").policy.state_dict()
    pb = load_ppo(b / "model.zip").policy.state_dict()
    return max(float((pa[k] - pb[k]).abs().max()) for k in pa)


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_resume_without_a_checkpoint_of_its_own_starts_again_from_the_source(source,
                                                                            tmp_path):
    out = tmp_path / "ft"
    # another seed than the source's: fresh weights of this seed are far from the source's
    assert finetune(source, out, backend="sim", config=CFG, episodes=1, n_steps=N_STEPS,
                    seed=7).stopped is None
    # what a SIGKILL in the first rollout leaves: config.json, tb/, maybe monitor rows
    for d in ("checkpoints", "final"):
        shutil.rmtree(out / d)
    res = finetune(None, out, backend="sim", config=CFG, episodes=1, resume=True)
    assert res.stopped is None and res.train.session_steps > 0
    # one or two small PPO updates away from the source's weights, not fresh ones (a fresh
    # init differs from the source by far more than an update moves them)
    assert _max_weight_change(source / "final", out / "final") < 0.05
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["init_from"] == str(source / "final")
    rows = read_monitor(out / "monitor.csv")
    assert [r["episode"] for r in rows] == list(range(len(rows)))


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_resume_of_a_run_whose_source_does_not_load_exits_2_and_changes_nothing(
        source, tmp_path, capsys):
    src = tmp_path / "src"
    shutil.copytree(source, src)
    with open(src / "final" / "vecnormalize.pkl", "r+b") as fh:
        fh.truncate(200)
    out = tmp_path / "ft"
    argv = ["finetune", "--backend", "sim", "--episodes", "1", "--n-steps", str(N_STEPS),
            "--out", str(out)]
    # the first start refuses the torn source before it makes the run folder
    assert main(argv + ["--checkpoint", str(src)]) == 2
    assert "cannot load the normalisation statistics" in _one_error_line(capsys)
    assert not out.exists()
    # a run folder holding only config.json (a kill before the first checkpoint): resume
    # would start again from the source, which does not load
    assert finetune(source, out, backend="sim", config=CFG, episodes=1,
                    n_steps=N_STEPS).stopped is None
    cfg = json.loads((out / "config.json").read_text())
    cfg["finetune"]["source"] = str(src)
    (out / "config.json").write_text(json.dumps(cfg))
    for d in ("checkpoints", "final"):
        shutil.rmtree(out / d)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    from davs.experiments.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="cannot load the normalisation statistics"):
        finetune(None, out, backend="sim", config=CFG, episodes=1, resume=True)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def _moves(monkeypatch):
    """Count the sim arms' moves."""
    from davs.real import sim

    n = {"moves": 0}
    inner = sim.SimArm.move_to

    def move_to(self, *a, **k):
        n["moves"] += 1
        return inner(self, *a, **k)

    monkeypatch.setattr(sim.SimArm, "move_to", move_to)
    return n


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_operator_input_closed_in_the_first_reset_halts_with_one_line(source, tmp_path,
                                                                       monkeypatch, capsys,
                                                                       small_toml):
    out = tmp_path / "op"
    argv = ["finetune", "--backend", "sim", "--reset", "operator", "--episodes", "1",
            "--n-steps", str(N_STEPS), "--config", small_toml, "--out", str(out)]
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(argv + ["--checkpoint", str(source)]) == 1
    err = capsys.readouterr().err
    assert "halted: SafetyStop: the operator's input closed" in err and "Traceback" not in err
    ck = find_latest(out)  # the source-initialised model, before any step
    assert (ck.kind, ck.num_timesteps) == ("interrupt", 0)
    monkeypatch.setattr("sys.stdin", io.StringIO("\n" * 10))
    assert main(argv + ["--resume"]) == 0
    assert read_checkpoint(out / "final").num_timesteps % N_STEPS == 0
    assert _max_weight_change(source / "final", out / "final") < 0.05


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_a_signal_while_the_model_is_built_stops_before_the_first_move(source, tmp_path,
                                                                        monkeypatch, capsys,
                                                                        small_toml):
    from davs.experiments import train as train_mod

    inner, moves = train_mod.build_model, _moves(monkeypatch)

    def build_model(*a, **k):
        os.kill(os.getpid(), signal.SIGTERM)
        return inner(*a, **k)

    monkeypatch.setattr(train_mod, "build_model", build_model)
    out = tmp_path / "sig"
    argv = ["finetune", "--backend", "sim", "--episodes", "1", "--n-steps", str(N_STEPS),
            "--config", small_toml, "--out", str(out)]
    before = moves["moves"]
    assert main(argv + ["--checkpoint", str(source)]) == 130
    err = capsys.readouterr().err
    assert "interrupted: SIGTERM received before the first reset" in err
    assert "Traceback" not in err
    # the lab's scene build does not move the arms: nothing did
    assert moves["moves"] == before
    assert find_latest(out).num_timesteps == 0
    monkeypatch.setattr(train_mod, "build_model", inner)
    assert main(argv + ["--resume"]) == 0


def test_a_signal_in_the_first_reset_stops_both_arms_with_one_line(source, tmp_path,
                                                                    monkeypatch, capsys,
                                                                    small_toml):
    from davs.real import sim

    inner, sent = sim.SimArm.wait, {"n": 0}

    def wait(self, timeout_s):
        if not sent["n"]:  # the first reset's first move
            sent["n"] = 1
            os.kill(os.getpid(), signal.SIGINT)
        return inner(self, timeout_s)

    monkeypatch.setattr(sim.SimArm, "wait", wait)
    out = tmp_path / "reset"
    assert main(["finetune", "--backend", "sim", "--episodes", "1", "--n-steps",
                 str(N_STEPS), "--config", small_toml, "--checkpoint", str(source), "--out",
                 str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted: SIGINT received: both arms stopped" in err and "Traceback" not in err
    assert (find_latest(out).kind, find_latest(out).num_timesteps) == ("interrupt", 0)


_SIGNAL_IN_SETUP = """
import os, signal, sys
import davs.experiments.checkpoint as ck
from davs.cli import main
inner = ck.resolve_checkpoint
def resolve(p):
    os.kill(os.getpid(), signal.SIGTERM)
    return inner(p)
ck.resolve_checkpoint = resolve
sys.exit(main(sys.argv[1:]))
"""


def _sigcgt(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        return int(next(x for x in fh if x.startswith("SigCgt:")).split()[1], 16)


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_a_signal_during_the_set_up_or_the_imports_is_one_line_and_exit_130(source,
                                                                             tmp_path,
                                                                             small_toml):
    # in a child process: before the fix these signals kill it or print a traceback
    out = tmp_path / "setup"
    argv = ["finetune", "--backend", "sim", "--episodes", "1", "--config", small_toml,
            "--checkpoint", str(source)]
    p = subprocess.run([sys.executable, "-c", _SIGNAL_IN_SETUP, *argv, "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 130, p.stderr
    assert "interrupted: SIGTERM received before fine-tuning started; nothing moved" in \
        p.stderr and "Traceback" not in p.stderr
    assert not out.exists()
    # a SIGINT during the imports, once the CLI holds the signals (its SIGTERM handler is
    # in: SigCgt bit 15), before the rig is open
    out = tmp_path / "imports"
    q = subprocess.Popen([sys.executable, "-m", "davs", *argv, "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while not _sigcgt(q.pid) & (1 << (signal.SIGTERM - 1)):
        assert q.poll() is None
        time.sleep(0.005)
    q.send_signal(signal.SIGINT)
    _, err = q.communicate(timeout=120)
    assert q.returncode == 130, err
    assert "interrupted:" in err and "Traceback" not in err
    assert find_latest(out) is None if out.exists() else True


def test_a_default_prior_is_left_out_of_the_saved_rig_so_older_runs_resume():
    from davs.real.finetune import _rig_dict

    d = _rig_dict(CFG)
    assert "prior_soi_world_m" not in d["perception"]  # as written before the key existed
    pts = ((0.1, -0.1, 0.26), (0.15, 0.0, 0.26), (0.1, 0.1, 0.26))
    given = CFG.replace(perception=dataclasses.replace(CFG.perception, prior_soi_world_m=pts))
    assert _rig_dict(given)["perception"]["prior_soi_world_m"] == [list(p) for p in pts]
    assert _rig_dict(given) != d  # a changed prior is a changed rig on --resume
