"""The grid's status, skip/resume rules, order of work and scheduling loop (no Ray: run
folders are written by hand and Ray is replaced by an in-process stand-in), and the
``davs grid`` command's errors and ``--status``."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import zipfile
from pathlib import Path
from types import SimpleNamespace

import pytest

from davs.cli import main
from davs.experiments.grid import (
    ERROR_LOG,
    GridError,
    GridResult,
    _DriverStop,
    drive,
    grid_status,
    pick_next,
    pin_threads,
    run_grid,
    scan_status,
    thread_env,
    todo,
)
from davs.experiments.plan import load_plan, parse_plan
from davs.experiments.runlock import LOCK_FILE, _zombie
from davs.experiments.runlock import process_start_time as _start_time

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "plans" / "smoke.toml"


def two_run_plan(deferred: bool = True):
    return parse_plan({
        "defaults": {"env": "CubeBagClean-v2", "steps": 256, "seeds": [0], "n_envs": 1},
        "evaluations": {"seen": {"file": "eval.json", "episodes": 2},
                        "newdyn": {"dynamics": "new", "episodes": 3, "deferred": deferred}},
        "cell": [{"name": "c", "methods": ["ppo", "vs"], "evaluations": ["seen", "newdyn"]}],
    })


def write_checkpoint(d: Path, cfg, steps: int, kind: str = "periodic") -> Path:
    """A checkpoint folder as checkpoint.save_checkpoint lays it out (the model is a
    stand-in: status reads meta.json and checks that model.zip is a whole zip archive)."""
    d.mkdir(parents=True)
    with zipfile.ZipFile(d / "model.zip", "w") as z:
        z.writestr("data", "{}")
    (d / "meta.json").write_text(json.dumps({"num_timesteps": steps, "kind": kind,
                                             "wall_seconds": 1.0, "config": cfg.to_dict()}))
    return d


def write_run(out: Path, run, checkpoints=(), final: int | None = None, config=None) -> Path:
    d = run.run_dir(out)
    d.mkdir(parents=True)
    cfg = config or run.config
    (d / "config.json").write_text(json.dumps(cfg.to_dict()))
    (d / "monitor.csv").write_text("timesteps,episode\n")
    (d / "tb").mkdir()
    for s in checkpoints:
        write_checkpoint(d / "checkpoints" / f"step_{s:09d}", cfg, s)
    if final is not None:
        write_checkpoint(d / "final", cfg, final, kind="final")
    return d


def write_eval(path: Path, *, steps: int, episodes: int = 2, method: str = "ppo",
               dynamics: str = "seen", seed: int = 0, env_id: str = "CubeBagClean-v2") -> None:
    meta = {"env_id": env_id, "camera_birth": "fixed", "ee_birth": "fixed",
            "dynamics": dynamics, "shape": "train", "method": method, "omega": None,
            "train_seed": seed, "episodes": episodes, "seed_start": 0, "num_timesteps": steps}
    path.write_text(json.dumps({"meta": meta, "summary": {
        "success_rate": 0.5, "mean_length": 40.0, "episodes": episodes}, "episodes": []}))


# ------------------------------------------------------------------------ status
def test_empty_folder_everything_to_do_in_order(tmp_path):
    st = grid_status(two_run_plan(), tmp_path / "none")
    assert [rs.state for rs in st.runs] == ["pending", "pending"]
    assert [e.state for e in st.evals] == ["pending"] * 4
    assert not st.nothing_to_do and st.files_to_commit() == []
    jobs = todo(st)
    # run 0's training and undeferred evaluation, then run 1's, then the deferred ones
    assert [j.key for j in jobs] == [
        "train c/ppo_seed0", "eval  c/ppo_seed0/eval.json",
        "train c/vs_seed0", "eval  c/vs_seed0/eval.json",
        "eval  c/ppo_seed0/eval_newdyn.json", "eval  c/vs_seed0/eval_newdyn.json"]
    assert [j.after for j in jobs] == [None, "train c/ppo_seed0", None, "train c/vs_seed0",
                                       "train c/ppo_seed0", "train c/vs_seed0"]
    assert jobs[0].resume_steps is None and jobs[0].note == "new run, 256 steps"


def test_pick_next_follows_the_order_and_the_dependencies(tmp_path):
    jobs = todo(grid_status(two_run_plan(), tmp_path))
    t0, e0, t1, e1, d0, d1 = jobs
    waiting = list(jobs)
    assert pick_next(waiting, set()) is t0
    waiting.remove(t0)
    # run 0 still training: its evaluations wait, run 1 is next
    assert pick_next(waiting, set()) is t1
    waiting.remove(t1)
    assert pick_next(waiting, set()) is None
    # run 0 trained: its undeferred evaluation before its deferred one
    assert pick_next(waiting, {t0.key}) is e0
    waiting.remove(e0)
    # nothing else ready: a deferred evaluation fills the slot
    assert pick_next(waiting, {t0.key}) is d0
    waiting.remove(d0)
    assert pick_next(waiting, {t0.key, t1.key}) is e1
    # without deferral, an evaluation's place is right after its training
    plain = todo(grid_status(two_run_plan(deferred=False), tmp_path))
    assert [j.key for j in plain][:3] == ["train c/ppo_seed0", "eval  c/ppo_seed0/eval.json",
                                          "eval  c/ppo_seed0/eval_newdyn.json"]


def test_finished_run_is_skipped_and_only_its_missing_evaluation_runs(tmp_path):
    plan = two_run_plan()
    ppo, vs = plan.runs
    d = write_run(tmp_path, ppo, checkpoints=(128, 256), final=256)
    write_eval(d / "eval.json", steps=256)
    st = grid_status(plan, tmp_path)
    assert [(rs.state, rs.steps) for rs in st.runs] == [("finished", 256), ("pending", 0)]
    assert st.runs[0].checkpoint == d / "final"
    assert [e.state for e in st.evals_of(ppo)] == ["finished", "pending"]
    jobs = {j.key: j for j in todo(st)}
    assert "train c/ppo_seed0" not in jobs and "eval  c/ppo_seed0/eval.json" not in jobs
    assert jobs["eval  c/ppo_seed0/eval_newdyn.json"].after is None  # ready: run is trained
    assert jobs["eval  c/vs_seed0/eval.json"].after == "train c/vs_seed0"
    # what a fresh clone needs: config, monitor, final/ and the finished evaluation only
    assert st.files_to_commit() == [d / "config.json", d / "monitor.csv", d / "final",
                                    d / "eval.json"]


def test_unfinished_run_resumes_from_its_newest_intact_checkpoint(tmp_path):
    plan = two_run_plan()
    ppo, vs = plan.runs
    d = write_run(tmp_path, ppo, checkpoints=(64, 128, 192))
    (d / "checkpoints" / "step_000000192" / "meta.json").write_text("{torn")  # corrupt newest
    (d / "checkpoints" / "step_000000256.tmp").mkdir()  # a torn save
    st = grid_status(plan, tmp_path)
    rs = st.runs[0]
    assert (rs.state, rs.steps) == ("unfinished", 128)
    assert rs.checkpoint == d / "checkpoints" / "step_000000128"
    job = todo(st)[0]
    assert job.key == "train c/ppo_seed0" and job.resume_steps == 128
    assert job.note == "resumes from step 128 of 256"
    # the newest intact checkpoint travels, not the older ones nor TensorBoard logs
    assert st.files_to_commit() == [d / "config.json", d / "monitor.csv",
                                    d / "checkpoints" / "step_000000128"]
    # a run folder without any checkpoint starts again, and has nothing to commit
    write_run(tmp_path, vs)
    st = grid_status(plan, tmp_path)
    assert (st.runs[1].state, st.runs[1].checkpoint) == ("unfinished", None)
    assert todo(st)[2].key == "train c/vs_seed0" and todo(st)[2].resume_steps is None


def _tear(path: Path) -> None:
    """Cut a file to half its size, as a copy or a disk that gave out leaves it."""
    with open(path, "r+b") as fh:
        fh.truncate(path.stat().st_size // 2)


def test_a_torn_final_is_not_finished_and_resumes_from_its_newest_intact_checkpoint(
        tmp_path):
    plan = two_run_plan()
    ppo = plan.runs[0]
    d = write_run(tmp_path, ppo, checkpoints=(128, 256), final=256)
    write_eval(d / "eval.json", steps=256)
    _tear(d / "final" / "model.zip")
    st = grid_status(plan, tmp_path)
    rs = st.runs[0]
    assert (rs.state, rs.steps) == ("unfinished", 256)
    assert rs.checkpoint == d / "checkpoints" / "step_000000256"
    assert "final/ does not load" in rs.detail
    # its evaluations wait for the training that rewrites final/
    jobs = {j.key: j for j in todo(st)}
    assert jobs["train c/ppo_seed0"].resume_steps == 256
    assert jobs["eval  c/ppo_seed0/eval.json"].after == "train c/ppo_seed0"
    assert d / "final" not in st.files_to_commit()


def test_a_torn_newest_checkpoint_is_not_the_one_the_grid_says_it_resumes_from(tmp_path):
    plan = two_run_plan()
    d = write_run(tmp_path, plan.runs[0], checkpoints=(128, 256))
    _tear(d / "checkpoints" / "step_000000256" / "model.zip")
    st = grid_status(plan, tmp_path)
    assert (st.runs[0].steps, st.runs[0].checkpoint.name) == (128, "step_000000128")
    assert todo(st)[0].note == "resumes from step 128 of 256"


def test_a_grown_budget_resumes_a_finished_run_and_redoes_its_evaluations(tmp_path):
    plan = two_run_plan()
    d = write_run(tmp_path, plan.runs[0], checkpoints=(256,), final=256)
    write_eval(d / "eval.json", steps=256)
    bigger = parse_plan({**_plan_dict(), "defaults": {**_plan_dict()["defaults"],
                                                      "steps": 512}})
    st = grid_status(bigger, tmp_path)
    rs = st.runs[0]
    # the full-state checkpoint at the same step is preferred over the slim final/
    assert (rs.state, rs.steps, rs.checkpoint.name) == ("unfinished", 256, "step_000000256")
    assert st.evals_of(rs.run)[0].state == "pending"
    assert "redone after training" in st.evals_of(rs.run)[0].detail
    # once the run is at 512, the evaluation of step 256 is stale
    write_checkpoint(d / "final.new", plan.runs[0].config, 512, "final")
    (d / "final").rename(d / "final.prev")
    (d / "final.new").rename(d / "final")
    st = grid_status(bigger, tmp_path)
    assert st.runs[0].state == "finished"
    e = st.evals_of(st.runs[0].run)[0]
    assert e.state == "stale" and "of step 256" in e.detail
    assert "eval  c/ppo_seed0/eval.json" in [j.key for j in todo(st)]


def _extension(tmp_path):
    """A run of budget 256 whose final is at step 320, with two evaluations of that final,
    one of an earlier checkpoint (step 256), and the plan grown to 512."""
    plan = two_run_plan()
    d = write_run(tmp_path, plan.runs[0], checkpoints=(320,), final=320)
    write_eval(d / "eval.json", steps=320)
    write_eval(d / "eval_newdyn.json", steps=320, dynamics="new")
    write_eval(d / "eval_early.json", steps=256)
    bigger = parse_plan({**_plan_dict(), "defaults": {**_plan_dict()["defaults"],
                                                      "steps": 512}})
    return d, bigger


def test_extending_a_finished_run_keeps_its_final_and_its_evaluations(tmp_path):
    """Without it a grown budget overwrote final/ and redid the evaluations over the old."""
    from davs.experiments.checkpoint import budget_label, read_checkpoint
    from davs.experiments.train import prepare_run_dir

    assert [budget_label(n) for n in (50_000, 100_000, 256)] == ["50k", "100k", "256"]
    d, bigger = _extension(tmp_path)
    st = grid_status(bigger, tmp_path)
    assert "kept as final_256/, eval*_256.json" in st.runs[0].detail
    old = {p.name: p.read_bytes() for p in d.glob("eval*.json")}
    # the trial's resume (train(resume=True) calls prepare_run_dir first)
    latest = prepare_run_dir(bigger.runs[0].config, d, resume=True, init_from=None)
    assert latest.path == d / "checkpoints" / "step_000000320"
    kept = read_checkpoint(d / "final_256")
    assert (kept.num_timesteps, kept.kind, kept.config.total_steps) == (320, "final", 256)
    assert (d / "final").is_dir()  # left where it was: the resume may still read it
    # the final's evaluations carry the budget; the earlier checkpoint's stays as it is
    assert sorted(p.name for p in d.glob("eval*.json")) == [
        "eval_256.json", "eval_early.json", "eval_newdyn_256.json"]
    assert (d / "eval_256.json").read_bytes() == old["eval.json"]
    assert (d / "eval_newdyn_256.json").read_bytes() == old["eval_newdyn.json"]
    # both evaluations are to run again, and what was kept travels with the run
    st = grid_status(bigger, tmp_path)
    assert [e.state for e in st.evals_of(st.runs[0].run)] == ["pending", "pending"]
    assert st.files_to_commit()[:6] == [d / "config.json", d / "monitor.csv",
                                        d / "checkpoints" / "step_000000320", d / "final_256",
                                        d / "eval_256.json", d / "eval_newdyn_256.json"]
    # a second call (a resumed extension) changes nothing
    before = sorted(p.name for p in d.iterdir())
    assert prepare_run_dir(bigger.runs[0].config, d, resume=True, init_from=None).path == \
        latest.path
    assert sorted(p.name for p in d.iterdir()) == before


def test_a_resume_within_the_budget_keeps_nothing(tmp_path):
    from davs.experiments.checkpoint import keep_final_before_extension

    d, bigger = _extension(tmp_path)
    assert keep_final_before_extension(d, 320) == []  # the budget the final already has
    assert keep_final_before_extension(d, 256) == []
    assert not (d / "final_256").exists() and (d / "eval.json").exists()
    assert "kept as" not in grid_status(two_run_plan(), tmp_path).runs[0].detail


@pytest.mark.parametrize("taken", ["folder", "eval"])
def test_an_extension_whose_names_are_taken_moves_nothing(tmp_path, taken):
    from davs.experiments.checkpoint import CheckpointError, keep_final_before_extension

    d, _ = _extension(tmp_path)
    if taken == "folder":
        write_checkpoint(d / "final_256", two_run_plan().runs[0].config, 128, "final")
    else:
        write_eval(d / "eval_newdyn_256.json", steps=64)
    names = sorted(p.name for p in d.iterdir())
    with pytest.raises(CheckpointError, match="final_256|eval_newdyn_256.json"):
        keep_final_before_extension(d, 512)
    assert sorted(p.name for p in d.iterdir()) == names


def _plan_dict():
    return {
        "defaults": {"env": "CubeBagClean-v2", "steps": 256, "seeds": [0], "n_envs": 1},
        "evaluations": {"seen": {"file": "eval.json", "episodes": 2},
                        "newdyn": {"dynamics": "new", "episodes": 3, "deferred": True}},
        "cell": [{"name": "c", "methods": ["ppo", "vs"], "evaluations": ["seen", "newdyn"]}],
    }


def test_conflicts_stop_the_grid_before_it_starts(tmp_path):
    plan = two_run_plan()
    ppo, vs = plan.runs
    write_run(tmp_path, ppo, config=ppo.config.replace(seed=5))
    d = write_run(tmp_path, vs, final=256)
    write_eval(d / "eval.json", steps=256, episodes=50, method="vs")  # other settings
    st = grid_status(plan, tmp_path)
    assert st.runs[0].state == "conflict" and "['seed']" in st.runs[0].detail
    assert st.evals_of(vs)[0].state == "conflict" and "episodes 50 (plan: 2)" in \
        st.evals_of(vs)[0].detail
    with pytest.raises(GridError, match="differs from the plan in \\['seed'\\]"):
        run_grid(st)
    # budget, workers and checkpoint interval may change (train(resume=True) allows it)
    write_run(tmp_path / "b", ppo, config=ppo.config.replace(n_envs=3, total_steps=9,
                                                             checkpoint_minutes=1.0))
    assert grid_status(plan, tmp_path / "b").runs[0].state == "unfinished"


def test_a_half_trained_run_resumed_under_a_newer_release_is_not_a_conflict(tmp_path):
    plan = two_run_plan()
    ppo = plan.runs[0]
    d = write_run(tmp_path, ppo, checkpoints=(128,))
    cfg = json.loads((d / "config.json").read_text())
    # as a resume under another release writes it: its own version, and which release
    # trained which steps
    cfg["version"] = "0.0.1"
    cfg["versions"] = [{"version": "0.0.1", "from_step": 0, "to_step": 64},
                       {"version": "0.3.0", "from_step": 64, "to_step": 128}]
    (d / "config.json").write_text(json.dumps(cfg))
    rs = grid_status(plan, tmp_path).runs[0]
    assert (rs.state, rs.steps) == ("unfinished", 128), rs.detail
    assert [r.state for r in scan_status(tmp_path).runs] == ["unfinished"]


def test_unreadable_evaluation_is_redone(tmp_path):
    plan = two_run_plan()
    d = write_run(tmp_path, plan.runs[0], final=256)
    (d / "eval.json").write_text('{"meta": ')
    e = grid_status(plan, tmp_path).evals[0]
    assert e.state == "pending" and "unreadable" in e.detail


def test_everything_finished_means_nothing_to_do(tmp_path):
    plan = two_run_plan()
    for run in plan.runs:
        d = write_run(tmp_path, run, final=256)
        write_eval(d / "eval.json", steps=256, method=run.config.method)
        write_eval(d / "eval_newdyn.json", steps=256, episodes=3, method=run.config.method,
                   dynamics="new")
    st = grid_status(plan, tmp_path)
    assert st.nothing_to_do and todo(st) == []
    assert run_grid(st).trained == []  # returns without importing or starting Ray


def test_scan_status_without_a_plan(tmp_path):
    plan = two_run_plan()
    d = write_run(tmp_path, plan.runs[0], final=256)
    write_eval(d / "eval.json", steps=256)
    write_run(tmp_path, plan.runs[1], checkpoints=(64,))
    st = scan_status(tmp_path)
    assert {rs.run.key: (rs.state, rs.steps) for rs in st.runs} == {
        "c/ppo_seed0": ("finished", 256), "c/vs_seed0": ("unfinished", 64)}
    assert [(e.spec.file, e.state) for e in st.evals] == [("eval.json", "finished")]
    with pytest.raises(GridError, match="is not a folder"):
        scan_status(tmp_path / "missing")


def test_thread_env_names_the_share():
    assert thread_env(3) == {"OMP_NUM_THREADS": "3", "MKL_NUM_THREADS": "3",
                             "OPENBLAS_NUM_THREADS": "3"}


def test_pin_threads_sets_torch_and_the_blas_variables(monkeypatch):
    torch = pytest.importorskip("torch")
    for k in thread_env(1):
        monkeypatch.setenv(k, "1")
    before = torch.get_num_threads()
    try:
        pin_threads(2)
        assert torch.get_num_threads() == 2
        assert [os.environ[k] for k in thread_env(1)] == ["2", "2", "2"]
    finally:
        torch.set_num_threads(before)


# ------------------------------------------------------------------------ scheduling
class FakeRay:
    """In-process stand-in for the ``ray`` calls of :func:`drive`: a task runs when its
    result is asked for, tasks end in the order they were submitted."""

    def __init__(self):
        self.tasks: dict[int, tuple] = {}
        self.cancelled: list[int] = []
        self.max_running = 0
        self._n = 0

    def remote(self, num_cpus, max_retries):
        assert max_retries == 0  # retries are the driver's

        def wrap(fn):
            fake = self

            class Remote:
                def remote(self, *args):
                    fake._n += 1
                    fake.tasks[fake._n] = (fn, args)
                    return fake._n
            return Remote()
        return wrap

    def wait(self, refs, num_returns, timeout):
        self.max_running = max(self.max_running, len(refs))
        return [min(refs)], []

    def get(self, ref):
        fn, args = self.tasks.pop(ref)
        return fn(*args)

    def cancel(self, ref, force):
        self.cancelled.append(ref)


def _drive(tmp_path, plan, train_fn, eval_fn, k=2, retries=2, stop=None):
    st = grid_status(plan, tmp_path)
    events, result, fake = [], GridResult(), FakeRay()
    drive(fake, todo(st), tmp_path, 1, k, retries, events.append, result,
          stop or _DriverStop(), 60.0, train_fn, eval_fn)
    return result, events, fake


def _ok_train(config, run_dir, cpus):
    return {"num_timesteps": config["total_steps"], "session_steps": config["total_steps"],
            "wall_seconds": 2.0, "steps_per_second": config["total_steps"] / 2.0,
            "interrupted": False}


def _ok_eval(run_dir, spec, cpus):
    return {"summary": {"success_rate": 1.0}, "num_timesteps": 256}


def test_drive_runs_every_job_at_most_k_at_once(tmp_path):
    calls = []

    def train_fn(config, run_dir, cpus):
        calls.append(("train", Path(run_dir).name))
        return _ok_train(config, run_dir, cpus)

    def eval_fn(run_dir, spec, cpus):
        calls.append(("eval", Path(run_dir).name, spec["file"]))
        return _ok_eval(run_dir, spec, cpus)

    result, events, fake = _drive(tmp_path, two_run_plan(), train_fn, eval_fn, k=2)
    assert result.ok and result.trained == ["train c/ppo_seed0", "train c/vs_seed0"]
    assert len(result.evaluated) == 4 and result.retries == 0
    assert fake.max_running == 2
    assert calls[:2] == [("train", "ppo_seed0"), ("train", "vs_seed0")]
    assert result.steps_per_second_summed == pytest.approx(256.0)
    starts = [e.job for e in events if e.kind == "start"]
    finishes = [e.job for e in events if e.kind == "finish"]
    assert sorted(starts) == sorted(finishes) and len(starts) == 6
    assert [e.done for e in events if e.kind == "finish"] == [1, 2, 3, 4, 5, 6]
    # with one slot, strictly in the order of work
    calls.clear()
    _drive(tmp_path, two_run_plan(), train_fn, eval_fn, k=1)
    assert calls == [("train", "ppo_seed0"), ("eval", "ppo_seed0", "eval.json"),
                     ("train", "vs_seed0"), ("eval", "vs_seed0", "eval.json"),
                     ("eval", "ppo_seed0", "eval_newdyn.json"),
                     ("eval", "vs_seed0", "eval_newdyn.json")]


def test_a_failing_trial_is_retried_then_succeeds(tmp_path):
    fails = {"n": 0}

    def train_fn(config, run_dir, cpus):
        if config["method"] == "ppo" and fails["n"] < 2:
            fails["n"] += 1
            raise OSError(f"disk hiccup {fails['n']}\nsecond line")
        return _ok_train(config, run_dir, cpus)

    result, events, _ = _drive(tmp_path, two_run_plan(), train_fn, _ok_eval, retries=2)
    assert result.ok and result.retries == 2 and len(result.trained) == 2
    retry = [e for e in events if e.kind == "retry"]
    assert [(e.attempt, e.attempts, e.message) for e in retry] == [
        (1, 3, "OSError: disk hiccup 1"), (2, 3, "OSError: disk hiccup 2")]
    assert [e.message for e in events if e.kind == "start" and "ppo" in e.job
            and e.job.startswith("train")] == [
        "new run, 256 steps", "attempt 2 of 3, starts again: no checkpoint yet",
        "attempt 3 of 3, starts again: no checkpoint yet"]
    log = (tmp_path / "c" / "ppo_seed0" / ERROR_LOG).read_text()
    assert "attempt 1" in log and "attempt 2" in log and "second line" in log


def test_a_trial_that_keeps_failing_is_reported_and_the_others_go_on(tmp_path):
    def train_fn(config, run_dir, cpus):
        if config["method"] == "ppo":
            raise ValueError("bad luck")
        return _ok_train(config, run_dir, cpus)

    result, events, _ = _drive(tmp_path, two_run_plan(), train_fn, _ok_eval, retries=1)
    assert result.failed == [("train c/ppo_seed0", "ValueError: bad luck")]
    assert sorted(result.not_run) == ["eval  c/ppo_seed0/eval.json",
                                      "eval  c/ppo_seed0/eval_newdyn.json"]
    assert result.trained == ["train c/vs_seed0"] and len(result.evaluated) == 2
    assert not result.ok and result.retries == 1
    failed = [e for e in events if e.kind == "failed"]
    assert len(failed) == 1 and failed[0].attempt == 2 and ERROR_LOG in failed[0].message
    assert max(e.done for e in events) == 6  # every job ended: 3 ran, 1 failed, 2 not run


def test_training_that_returns_interrupted_unasked_is_a_failure(tmp_path):
    seen = []

    def train_fn(config, run_dir, cpus):
        seen.append(config["method"])
        res = _ok_train(config, run_dir, cpus)
        res["interrupted"] = seen.count(config["method"]) == 1  # a broken worker, once
        res["num_timesteps"] = 64 if res["interrupted"] else res["num_timesteps"]
        return res

    result, events, _ = _drive(tmp_path, two_run_plan(), train_fn, _ok_eval)
    assert result.ok and result.retries == 2
    assert all("stopped early at step 64" in e.message for e in events if e.kind == "retry")


def test_a_stop_cancels_the_running_trials_and_starts_nothing_more(tmp_path):
    stop = _DriverStop()

    def train_fn(config, run_dir, cpus):
        if config["method"] == "ppo":
            stop.requested = 1  # a SIGTERM arrives while ppo finishes
            return _ok_train(config, run_dir, cpus)
        return {**_ok_train(config, run_dir, cpus), "interrupted": True, "num_timesteps": 128}

    result, events, fake = _drive(tmp_path, two_run_plan(), train_fn, _ok_eval, stop=stop)
    assert result.trained == ["train c/ppo_seed0"] and result.evaluated == []
    assert result.stopped == ["train c/vs_seed0"] and fake.cancelled == [2]
    assert [e.message for e in events if e.kind == "stopped"] == [
        "saved a checkpoint at step 128"]


def test_the_steps_of_trials_a_stop_ended_are_counted(tmp_path):
    stop = _DriverStop()

    def train_fn(config, run_dir, cpus):
        if config["method"] == "ppo":
            stop.requested = 1  # a SIGTERM while ppo finishes and vs trains
            return _ok_train(config, run_dir, cpus)
        return {**_ok_train(config, run_dir, cpus), "interrupted": True,
                "num_timesteps": 192, "session_steps": 192}

    result, _, _ = _drive(tmp_path, two_run_plan(), train_fn, _ok_eval, stop=stop)
    assert result.trained == ["train c/ppo_seed0"] and result.stopped == ["train c/vs_seed0"]
    assert result.env_steps == 256 + 192


def test_the_summary_after_a_stop_counts_the_stopped_trials_steps(tmp_path, capsys,
                                                                  monkeypatch):
    import davs.experiments.grid as grid

    def stopped_grid(st, **kw):
        return GridResult(stopped=["train smoke/ppo_seed0"], stopped_results=[
            {"session_steps": 47104, "num_timesteps": 47104, "interrupted": True}])

    monkeypatch.setattr(grid, "run_grid", stopped_grid)
    rc, out, _ = _run(["grid", "--plan", str(SMOKE), "--out", str(tmp_path), "--no-progress"],
                      capsys)
    assert rc == 130 and "grid: 0 run(s) trained (47104 env steps" in out


# ------------------------------------------------------------------------ one holder per run
HOST = socket.gethostname()


@pytest.fixture
def other_holder():
    """A live process of this host, standing in for another grid's trial or a davs train:
    ``hold(run_dir)`` writes its lock into a run folder."""
    p = subprocess.Popen(["sleep", "60"])

    def hold(run_dir: Path) -> str:
        run_dir.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"host": HOST, "pid": p.pid, "start": _start_time(p.pid),
                           "started_at": "2026-01-02T03:04:05", "what": "davs grid (training)",
                           "token": "theirs"})
        (run_dir / LOCK_FILE).write_text(text)
        return text

    hold.pid = p.pid
    yield hold
    p.kill()
    p.wait()


def _fake_learning(monkeypatch, seen):
    """The real trial functions, with train and evaluate replaced by stand-ins that record
    who held the run folder while they ran."""
    import davs.experiments.evaluate as ev
    import davs.experiments.grid as grid
    import davs.experiments.train as tr
    from davs.experiments.runlock import read_holder

    def train(cfg, d, resume):
        seen.append(("train", d.name, read_holder(d).what, read_holder(d).pid, resume))
        return SimpleNamespace(num_timesteps=cfg.total_steps, session_steps=cfg.total_steps,
                               wall_seconds=1.0, steps_per_second=cfg.total_steps,
                               interrupted=False)

    def evaluate(run_dir, **kw):
        seen.append(("eval", Path(run_dir).name, read_holder(run_dir).what))
        return {"meta": {"num_timesteps": 256}, "summary": {"success_rate": 1.0}}

    monkeypatch.setattr(grid, "pin_threads", lambda cpus: None)
    monkeypatch.setattr(tr, "train", train)
    monkeypatch.setattr(ev, "evaluate", evaluate)


def test_a_run_held_by_another_process_is_refused_and_the_others_go_on(tmp_path, monkeypatch,
                                                                         other_holder):
    from davs.experiments.grid import eval_trial, train_trial

    seen = []
    _fake_learning(monkeypatch, seen)
    plan = two_run_plan()
    held = plan.runs[0].run_dir(tmp_path)
    text = other_holder(held)
    result, events, _ = _drive(tmp_path, plan, train_trial, eval_trial)
    msg = (f"{held} is in use by PID {other_holder.pid} on {HOST} (davs grid (training), "
           "since 2026-01-02T03:04:05): wait for it to end, or stop it")
    assert result.refused == [("train c/ppo_seed0", msg)]
    # not retried; its evaluations not run; the other run trained and evaluated
    assert result.retries == 0 and result.failed == [] and not result.ok
    assert sorted(result.not_run) == ["eval  c/ppo_seed0/eval.json",
                                      "eval  c/ppo_seed0/eval_newdyn.json"]
    assert result.trained == ["train c/vs_seed0"] and len(result.evaluated) == 2
    assert [e.job for e in events if e.kind == "start"
            and "ppo" in e.job] == []  # refused before a task was started for it
    assert [e.message for e in events if e.kind == "not_run"] == [
        "its run folder is in use by another process"] * 2
    # the trials held their folder while they ran, and let it go
    assert seen[0] == ("train", "vs_seed0", "davs grid (training)", os.getpid(), False)
    assert {x[2] for x in seen[1:]} == {"davs grid (evaluation)"}
    assert not (plan.runs[1].run_dir(tmp_path) / LOCK_FILE).exists()
    assert (held / LOCK_FILE).read_text() == text and sorted(os.listdir(held)) == [LOCK_FILE]
    # the grid's evaluation file says it is the plan's
    vs_eval = json.loads((plan.runs[1].run_dir(tmp_path) / "eval_newdyn.json").read_text())
    assert vs_eval["meta"]["grid"] == {"evaluation": "newdyn", "file": "eval_newdyn.json"}


def test_a_folder_taken_after_the_drivers_check_is_refused_by_the_trial(tmp_path, monkeypatch,
                                                                         other_holder):
    from davs.experiments.grid import eval_trial, train_trial

    seen = []
    _fake_learning(monkeypatch, seen)

    def late_train(config, run_dir, cpus):
        if config["method"] == "ppo":
            other_holder(Path(run_dir))  # another grid got there first
        return train_trial(config, run_dir, cpus)

    result, events, _ = _drive(tmp_path, two_run_plan(), late_train, eval_trial)
    assert [k for k, _ in result.refused] == ["train c/ppo_seed0"]
    assert f"PID {other_holder.pid} on {HOST}" in result.refused[0][1]
    assert result.retries == 0 and result.trained == ["train c/vs_seed0"]
    assert not (tmp_path / "c" / "ppo_seed0" / ERROR_LOG).exists()


def _dying_holder(run_dir: Path, seconds: float) -> subprocess.Popen:
    """A process of this host that holds ``run_dir`` for ``seconds`` and exits: a crashed
    trial's worker still on its way out when the driver retries."""
    p = subprocess.Popen([sys.executable, "-c", f"import time; time.sleep({seconds})"])
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / LOCK_FILE).write_text(json.dumps(
        {"host": HOST, "pid": p.pid, "start": _start_time(p.pid),
         "started_at": "2026-01-02T03:04:05", "what": "davs grid (training)",
         "token": "crashed"}))
    return p


@pytest.mark.parametrize("wait_s,refused", [(30.0, False), (0.2, True)])
def test_a_retry_waits_for_its_crashed_attempt_to_let_the_folder_go(tmp_path, monkeypatch,
                                                                    wait_s, refused):
    import davs.experiments.grid as grid
    from davs.experiments.grid import eval_trial, train_trial

    _fake_learning(monkeypatch, [])
    monkeypatch.setattr(grid, "RETRY_LOCK_WAIT_S", wait_s)
    dying = []

    def crashing_train(config, run_dir, cpus):
        if config["method"] == "ppo" and not dying:
            # the worker dies while it holds the folder; Ray reports it before it is gone
            dying.append(_dying_holder(Path(run_dir), 1.5))
            raise RuntimeError("WorkerCrashedError: The worker died unexpectedly")
        return train_trial(config, run_dir, cpus)

    result, events, _ = _drive(tmp_path, two_run_plan(), crashing_train, eval_trial)
    dying[0].wait()
    assert result.retries == 1 and result.failed == []
    if refused:  # a holder that outlives the wait is refused, as before
        assert [k for k, _ in result.refused] == ["train c/ppo_seed0"]
        assert f"PID {dying[0].pid} on {HOST}" in result.refused[0][1]
        assert result.trained == ["train c/vs_seed0"]
    else:
        assert result.refused == [] and result.ok
        assert sorted(result.trained) == ["train c/ppo_seed0", "train c/vs_seed0"]
        assert len(result.evaluated) == 4


def test_a_refusal_wrapped_by_ray_is_still_a_refusal_in_one_line():
    from davs.experiments.grid import _locked
    from davs.experiments.runlock import RunLocked

    exc = RunLocked("x is in use by PID 1 on h")
    assert _locked(SimpleNamespace(cause=exc)) is exc and _locked(exc) is exc
    assert _locked(ValueError("no")) is None
    ray_exceptions = pytest.importorskip("ray.exceptions")
    # what ray.get raises: an instance of the cause's class, whose text is a traceback
    wrapped = ray_exceptions.RayTaskError("train_trial", "Traceback ...\nRunLocked: x", exc,
                                          pid=1, ip="127.0.0.1").as_instanceof_cause()
    assert isinstance(wrapped, RunLocked) and "\n" in str(wrapped)
    assert str(_locked(wrapped)) == "x is in use by PID 1 on h"


def test_a_gone_holders_lock_is_taken_over_and_the_finish_line_says_so(tmp_path, monkeypatch,
                                                                        capsys):
    from davs.cli.grid_cmds import _Printer
    from davs.experiments.grid import eval_trial, train_trial

    _fake_learning(monkeypatch, [])
    plan = two_run_plan()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    d = plan.runs[0].run_dir(tmp_path)
    d.mkdir(parents=True)
    (d / LOCK_FILE).write_text(json.dumps({
        "host": HOST, "pid": dead.pid, "start": "12345", "started_at": "2026-01-02T03:04:05",
        "what": "davs grid (training)", "token": "killed"}))
    result, events, _ = _drive(tmp_path, plan, train_trial, eval_trial)
    assert result.ok and not (d / LOCK_FILE).exists()
    fin = next(e for e in events if e.kind == "finish" and e.job == "train c/ppo_seed0")
    assert fin.result["took_over"] == (f"PID {dead.pid} on {HOST} (davs grid (training), "
                                       "since 2026-01-02T03:04:05)")
    _Printer(1, progress=False)(fin)
    assert (f"took over the lock of PID {dead.pid} on {HOST} (davs grid (training), since "
            "2026-01-02T03:04:05), which is gone\n") in capsys.readouterr().out


def test_jobs_of_one_run_folder_never_run_at_once(tmp_path):
    jobs = todo(grid_status(two_run_plan(deferred=False), tmp_path))
    t0, e0, d0, t1, e1, d1 = jobs
    waiting = [e0, d0, t1, e1, d1]
    # run 0 trained: its evaluations are ready, but one runs while the other waits
    assert pick_next(waiting, {t0.key}) is e0
    assert pick_next([d0, t1, e1, d1], {t0.key}, busy={"c/ppo_seed0"}) is t1
    assert pick_next([d0, e1, d1], {t0.key, t1.key}, busy={"c/ppo_seed0", "c/vs_seed0"}) \
        is None
    running = []

    class Tracking(FakeRay):
        def wait(self, refs, num_returns, timeout):
            # a training's arguments are (config, run_dir, cpus), an evaluation's
            # (run_dir, spec, cpus)
            dirs = [a[1] if isinstance(a[0], dict) else a[0]
                    for a in (self.tasks[r][1] for r in refs)]
            running.append(dirs)
            return super().wait(refs, num_returns, timeout)

    st = grid_status(two_run_plan(deferred=False), tmp_path)
    result = GridResult()
    drive(Tracking(), todo(st), tmp_path, 1, 4, 0, lambda e: None, result, _DriverStop(),
          60.0, lambda c, d, n: _ok_train(c, d, n), lambda d, s, n: _ok_eval(d, s, n))
    assert result.ok and len(result.evaluated) == 4
    assert all(len(r) == len(set(r)) for r in running)  # never one folder twice at once


def test_status_names_a_folders_holder_and_never_lists_its_lock(tmp_path, capsys,
                                                                 other_holder):
    plan = load_plan(SMOKE)
    ppo, davs = plan.runs
    out = tmp_path / "o"
    d0 = write_run(out, ppo, checkpoints=(192, 512), final=512)
    write_eval(d0 / "eval.json", steps=512, env_id=ppo.config.env_id)
    other_holder(d0)
    d1 = davs.run_dir(out)
    other_holder(d1)  # a run that another grid is just starting: nothing but its lock
    st = grid_status(plan, out)
    assert [(rs.state, rs.holder is not None) for rs in st.runs] == [("finished", True),
                                                                    ("pending", True)]
    assert all(LOCK_FILE not in str(p) for p in st.files_to_commit())
    rc, text, _ = _run(["grid", "--status", "--plan", str(SMOKE), "--out", str(out)], capsys)
    assert rc == 0 and LOCK_FILE not in text
    assert (f"[in use by PID {other_holder.pid} on {HOST} (davs grid (training), since "
            "2026-01-02T03:04:05)]") in text
    # the lock, and the guard beside it while a stale one is taken over, are git-ignored
    for name in (LOCK_FILE, ".lock.takeover"):
        p = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "--no-index", "-q",
                            f"results/v4/smoke/ppo_seed0/{name}"])
        assert p.returncode == 0, name


@pytest.mark.parametrize("failed,code", [([], 2), ([("train smoke/davs_seed0", "E: x")], 1)])
def test_a_grid_with_refused_runs_exits_2_in_one_line_naming_the_holder(
        tmp_path, capsys, monkeypatch, failed, code):
    import davs.experiments.grid as grid

    msg = f"runs/x is in use by PID 4242 on {HOST} (davs grid (training), since now): wait"
    monkeypatch.setattr(grid, "run_grid", lambda st, **kw: GridResult(
        trained=["train smoke/davs_seed0"] if not failed else [], failed=failed,
        refused=[("train smoke/ppo_seed0", msg)], not_run=["eval  smoke/ppo_seed0/eval.json"]))
    rc, out, err = _run(["grid", "--plan", str(SMOKE), "--out", str(tmp_path),
                         "--no-progress"], capsys)
    assert rc == code and "1 refused" in out
    if code == 2:
        assert err == f"davs grid: error: train smoke/ppo_seed0 refused: {msg}\n"


# ------------------------------------------------------------------------ addresses
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_address_where_nothing_listens_exits_2_at_once_before_ray(tmp_path, capsys,
                                                                     monkeypatch):
    import time

    import davs.experiments.grid as grid

    def no_ray(local):
        raise AssertionError("Ray was started")

    monkeypatch.setattr(grid, "_import_ray", no_ray)
    for addr in (f"127.0.0.1:{_free_port()}", f"ray://127.0.0.1:{_free_port()}"):
        t0 = time.monotonic()
        rc, _, err = _run(["grid", "--plan", str(SMOKE), "--out", str(tmp_path / "o"),
                           "--address", addr, "--no-progress"], capsys)
        assert rc == 2 and time.monotonic() - t0 < 30
        assert err.splitlines() == [f"davs grid: error: no Ray cluster at {addr}: "
                                    "Connection refused"]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("addr,loop", [("127.0.0.1:6379", True), ("localhost:1", True),
                                       ("[::1]:6379", True), ("ray://127.0.0.2:10001", True),
                                       ("10.1.2.3:6379", False), ("head:6379", False),
                                       ("auto", False)])
def test_loopback_addresses(addr, loop):
    from davs.experiments.grid import is_loopback

    assert is_loopback(addr) is loop


_CANONICAL = """
import socket, sys
import davs.experiments.grid as grid
from davs.experiments.plan import load_plan
s = socket.socket(); s.bind(("127.0.0.1", 0)); s.listen(1)  # an address that answers
addr = "127.0.0.1:%d" % s.getsockname()[1]
def init(address, **kw):  # what Ray would connect to, then stop there
    from ray._private.services import canonicalize_bootstrap_address
    print("CONNECT", canonicalize_bootstrap_address(address), "WANT", addr)
    raise SystemExit(0)
inner = grid._import_ray
def import_ray(local):  # Ray imported where the grid imports it
    ray = inner(local)
    ray.init = init
    return ray
grid._import_ray = import_ray
st = grid.grid_status(load_plan(sys.argv[1]), sys.argv[2])
grid.run_grid(st, address=addr)
"""


def test_a_loopback_cluster_address_stays_on_the_loopback(tmp_path):
    pytest.importorskip("ray")
    # a fresh process: Ray reads the setting when it is imported
    env = {k: v for k, v in os.environ.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    p = subprocess.run([sys.executable, "-c", _CANONICAL, str(SMOKE), str(tmp_path)],
                       capture_output=True, text=True, timeout=120, env=env)
    line = next(x for x in p.stdout.splitlines() if x.startswith("CONNECT"))
    _, got, _, want = line.split()
    assert got == want  # not the host's external address


# ------------------------------------------------------------------------ leftovers
_HOLD = "import sys, time; f = open(sys.argv[1], 'a'); print('ready', flush=True); time.sleep(120)"


def _holder(path: Path) -> subprocess.Popen:
    """A process with a log file of a Ray session open, as Ray's processes have."""
    path.parent.mkdir(parents=True, exist_ok=True)
    p = subprocess.Popen([sys.executable, "-c", _HOLD, str(path)], stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def test_the_processes_of_a_dead_grids_ray_are_ended_and_no_others(tmp_path):
    from davs.experiments.grid import DRIVER_FILE, _start_time, end_orphans, orphans

    dead = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.5)"])
    dead_tag = {"pid": dead.pid, "start": _start_time(dead.pid)}
    dead.wait()
    ray_tmp = tmp_path / "ray"
    sessions = {"dead": ray_tmp / "session_1_dead", "live": ray_tmp / "session_2_live",
                "other": ray_tmp / "session_3_other"}
    procs = {k: _holder(d / "logs" / "dashboard_agent.log") for k, d in sessions.items()}
    (sessions["dead"] / DRIVER_FILE).write_text(json.dumps(dead_tag))
    (sessions["live"] / DRIVER_FILE).write_text(json.dumps(
        {"pid": os.getpid(), "start": _start_time(os.getpid())}))
    try:
        assert procs["dead"].pid in orphans()
        assert procs["live"].pid not in orphans() and procs["other"].pid not in orphans()
        assert procs["dead"].pid in end_orphans(grace_s=2.0)
        assert procs["dead"].wait(timeout=10) is not None
        assert procs["live"].poll() is None and procs["other"].poll() is None
        assert procs["dead"].pid not in orphans()
    finally:
        for p in procs.values():
            p.kill()
            p.wait()


_RAYLET = """
import subprocess, sys, time
agent = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
print(agent.pid, flush=True)
time.sleep(120)
"""


class _StartingRay:
    """A ``ray`` whose ``init`` starts a process that starts another (the raylet and an
    agent) and then is interrupted (a Ctrl-C or a SIGTERM while Ray starts) or comes up with
    no CPU (a failure after the start); its ``shutdown`` ends nothing, as Ray leaves its
    agents."""

    def __init__(self, interrupt: str | None) -> None:
        self.interrupt, self.procs, self.pids = interrupt, [], []

    def init(self, **kwargs):
        import time

        p = subprocess.Popen([sys.executable, "-c", _RAYLET], stdout=subprocess.PIPE,
                             text=True)
        self.procs.append(p)
        self.pids = [p.pid, int(p.stdout.readline())]
        if self.interrupt == "ctrl-c":
            raise KeyboardInterrupt
        if self.interrupt == "sigterm":
            if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
                # (not sent: it would end the test run) the driver would die on the spot
                raise AssertionError("a SIGTERM now ends the driver and leaves Ray's processes")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(10)  # what the handler interrupts

    def cluster_resources(self):
        return {"CPU": 0}

    def shutdown(self):
        pass


@pytest.mark.parametrize("interrupt", ["ctrl-c", "sigterm", None])
def test_every_exit_of_the_grid_ends_the_ray_processes_it_started(tmp_path, monkeypatch,
                                                                  interrupt):
    import time

    import davs.experiments.grid as grid

    fake = _StartingRay(interrupt)
    term = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(grid, "_import_ray", lambda local: fake)
    monkeypatch.setattr(grid, "end_orphans", lambda: [])
    st = grid_status(two_run_plan(), tmp_path)
    try:
        with pytest.raises(KeyboardInterrupt if interrupt else GridError):
            run_grid(st)
        assert signal.getsignal(signal.SIGTERM) == term  # as before the grid
        assert len(fake.pids) == 2
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not all(_zombie(p) for p in fake.pids):
            time.sleep(0.05)
        assert all(_zombie(p) for p in fake.pids), "Ray's processes outlived the grid"
    finally:
        for pid in fake.pids:
            try:
                os.kill(pid, 9)
            except OSError:
                pass
        for p in fake.procs:
            p.wait()


def test_grid_and_status_end_a_dead_grids_leftovers(tmp_path, capsys, monkeypatch):
    import davs.experiments.grid as grid

    calls = []
    monkeypatch.setattr(grid, "end_orphans", lambda: calls.append(1) or [4242, 4343])
    rc, out, _ = _run(["grid", "--status", "--out", str(tmp_path)], capsys)
    assert rc == 0 and calls
    assert out.splitlines()[0] == ("ended 2 process(es) that a killed davs grid left behind "
                                   "(pids 4242, 4343)")


# ------------------------------------------------------------------------ CLI
def _run(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = int(exc.code)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("argv,needle", [
    (["grid"], "give --plan PLAN.toml (or --status)"),
    (["grid", "--plan", "missing.toml"], "cannot read it"),
    (["grid", "--plan", str(SMOKE), "--address", "nonsense"], "is not 'auto', HOST:PORT"),
    (["grid", "--plan", str(SMOKE), "--address", "host:99999"], "is not 'auto', HOST:PORT"),
    (["grid", "--plan", str(SMOKE), "--cpus-per-trial", "0"], "must be >= 1, got 0"),
    (["grid", "--plan", str(SMOKE), "--max-concurrent", "-1"], "must be >= 1, got -1"),
    (["grid", "--status", "--address", "auto"],
     "--status takes --plan, --out and --only, not --address"),
    (["grid", "--status", "--out", "/nonexistent/grid"], "is not a folder"),
])
def test_cli_errors_are_one_line_exit_2(argv, needle, capsys):
    rc, out, err = _run(argv, capsys)
    assert rc == 2 and needle in err and "Traceback" not in err
    # one error line (argparse puts its usage lines before it)
    errors = [x for x in err.splitlines() if "error:" in x]
    assert len(errors) == 1 and needle in errors[0]


@pytest.mark.parametrize("text", ["auto", "10.1.2.3:6379", "head-node:6379",
                                  "ray://head:10001", "[::1]:6379"])
def test_addresses_that_parse(text):
    from davs.cli.grid_cmds import address

    assert address(text) == text  # checked, never connected to


def test_cli_bad_plan_and_out_and_conflict(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMOKE.read_text().replace("steps = 512", "stepz = 512"))
    rc, _, err = _run(["grid", "--plan", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and err.count("\n") == 1 and "[defaults]: unknown key 'stepz'" in err
    a_file = tmp_path / "file"
    a_file.write_text("x")
    rc, _, err = _run(["grid", "--plan", str(SMOKE), "--out", str(a_file)], capsys)
    assert rc == 2 and "is a file; --out takes a folder" in err
    plan = load_plan(SMOKE)
    write_run(tmp_path / "o", plan.runs[0], config=plan.runs[0].config.replace(method="static"))
    rc, out, err = _run(["grid", "--plan", str(SMOKE), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and err.count("\n") == 1
    assert "smoke/ppo_seed0 holds a run whose config differs from the plan in ['method']" in err
    assert "Ray:" not in out


def test_cli_status_lists_runs_and_the_files_to_commit(tmp_path, capsys):
    plan = load_plan(SMOKE)
    ppo, davs = plan.runs
    out = tmp_path / "o"
    d0 = write_run(out, ppo, checkpoints=(192, 512), final=512)
    write_eval(d0 / "eval.json", steps=512, env_id=ppo.config.env_id)
    d1 = write_run(out, davs, checkpoints=(64, 128))
    rc, text, err = _run(["grid", "--status", "--plan", str(SMOKE), "--out", str(out)], capsys)
    assert rc == 0 and err == ""
    lines = text.splitlines()
    assert "runs: 1 finished, 1 unfinished, 0 not started, 0 conflict(s)" in lines
    assert "evaluations: 1 finished, 0 stale, 1 to run, 0 conflict(s)" in lines
    assert any(x.split()[:3] == ["finished", "smoke/ppo_seed0", "512/512"] for x in lines)
    assert any(x.split()[:3] == ["unfinished", "smoke/davs_seed0", "128/512"] for x in lines)
    files = lines[lines.index(next(x for x in lines if x.startswith("files to commit"))) + 1:]
    assert files == [f"{d0}/config.json", f"{d0}/monitor.csv", f"{d0}/final/",
                     f"{d0}/eval.json", f"{d1}/config.json", f"{d1}/monitor.csv",
                     f"{d1}/checkpoints/step_000000128/"]
    # without a plan: the runs found under --out
    rc, text, _ = _run(["grid", "--status", "--out", str(out)], capsys)
    assert rc == 0 and "runs: 1 finished, 1 unfinished" in text


def test_cli_status_and_nothing_to_do_import_neither_torch_nor_ray(tmp_path, fresh_python):
    plan = load_plan(SMOKE)
    for run in plan.runs:
        d = write_run(tmp_path, run, final=512)
        write_eval(d / "eval.json", steps=512, method=run.config.method,
                   env_id=run.config.env_id)
    # the davs run's evaluation needs its omega
    meta = json.loads((tmp_path / "smoke/davs_seed0/eval.json").read_text())
    meta["meta"]["omega"] = 1.0
    (tmp_path / "smoke/davs_seed0/eval.json").write_text(json.dumps(meta))
    args = f"'--plan', {str(SMOKE)!r}, '--out', {str(tmp_path)!r}"
    out = fresh_python("import sys; from davs.cli import main; "
                       f"rc1 = main(['grid', '--status', {args}]); rc2 = main(['grid', {args}]); "
                       "print('RESULT', rc1, rc2, 'torch' in sys.modules, 'ray' in sys.modules, "
                       "'pybullet' in sys.modules)")
    assert "skipping 2 finished run(s) and 2 finished evaluation(s)" in out
    assert "nothing left to do" in out
    assert out.strip().splitlines()[-1] == "RESULT 0 0 False False False"


def test_cli_status_of_the_paper_plan_on_an_empty_folder(tmp_path, capsys):
    rc, text, _ = _run(["grid", "--status", "--plan", str(ROOT / "plans" / "paper.toml"),
                        "--out", str(tmp_path)], capsys)
    assert rc == 0
    assert "runs: 0 finished, 0 unfinished, 42 not started, 0 conflict(s)" in text
    assert "evaluations: 0 finished, 0 stale, 90 to run, 0 conflict(s)" in text
    assert text.count("not started  ") == 42 and "files to commit: none yet" in text


def test_a_run_with_a_torn_final_is_retrained_from_its_checkpoint_and_then_evaluates(
        tmp_path):
    """The trial functions on a real (tiny) run: a torn final/ is rewritten from the intact
    checkpoint at the budget, and its evaluation then loads it."""
    pytest.importorskip("torch")
    from davs.experiments.checkpoint import read_checkpoint
    from davs.experiments.grid import eval_trial, train_trial

    plan = parse_plan({
        "defaults": {"env": "CubeBagClean-v2", "steps": 32, "seeds": [0], "n_envs": 1,
                     "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1},
                     "env_options": {"image_size": 36, "max_steps": 30}},
        "evaluations": {"seen": {"file": "eval.json", "episodes": 1}},
        "cell": [{"name": "c", "methods": ["ppo"], "evaluations": ["seen"]}],
    })
    run = plan.runs[0]
    d = run.run_dir(tmp_path)
    train_trial(run.config.to_dict(), str(d), 1)
    _tear(d / "final" / "model.zip")
    assert grid_status(plan, tmp_path).runs[0].state == "unfinished"
    res = train_trial(run.config.to_dict(), str(d), 1)
    assert res["session_steps"] == 0 and not res["interrupted"]  # nothing left to train
    assert read_checkpoint(d / "final").num_timesteps == 32
    assert grid_status(plan, tmp_path).runs[0].state == "finished"
    ev = eval_trial(str(d), run.evaluations[0].to_dict(), 1)
    assert ev["num_timesteps"] == 32


# ------------------------------------------------------------------------ --only
PAPER = ROOT / "plans" / "paper.toml"


def test_cli_status_only_lists_one_cell_with_its_evaluations(tmp_path, capsys):
    rc, text, err = _run(["grid", "--status", "--plan", str(PAPER), "--out", str(tmp_path),
                          "--only", "clean_fixcam_fixee"], capsys)
    assert rc == 0 and err == ""
    lines = text.splitlines()
    assert lines[0].endswith("(--only clean_fixcam_fixee)")
    assert "runs: 0 finished, 0 unfinished, 6 not started, 0 conflict(s)" in lines
    assert "evaluations: 0 finished, 0 stale, 18 to run, 0 conflict(s)" in lines
    listed = [x.split()[2] for x in lines if x.startswith("  not started")]
    assert listed == [f"clean_fixcam_fixee/{m}_seed{k}" for m in ("ppo", "davs")
                      for k in (0, 1, 2)]
    # repeatable, in the plan's order
    rc, text, _ = _run(["grid", "--status", "--plan", str(PAPER), "--out", str(tmp_path),
                        "--only", "obst_randcam_randee/ppo_seed0", "--only",
                        "clean_fixcam_fixee/davs_seed2"], capsys)
    assert rc == 0
    assert [x.split()[2] for x in text.splitlines() if x.startswith("  not started")] == [
        "clean_fixcam_fixee/davs_seed2", "obst_randcam_randee/ppo_seed0"]
    assert "evaluations: 0 finished, 0 stale, 4 to run" in text


def test_cli_status_only_without_a_plan_selects_the_runs_found(tmp_path, capsys):
    plan = load_plan(SMOKE)
    for run in plan.runs:
        write_run(tmp_path, run, checkpoints=(64,))
    rc, text, _ = _run(["grid", "--status", "--out", str(tmp_path), "--only",
                        "smoke/davs"], capsys)
    assert rc == 0 and "runs: 0 finished, 1 unfinished" in text
    assert "smoke/davs_seed0" in text and "smoke/ppo_seed0" not in text
    assert "smoke/ppo_seed0/" not in text  # nor among the files to commit
    rc, _, err = _run(["grid", "--status", "--out", str(tmp_path), "--only", "smok/"], capsys)
    assert rc == 2 and err == (f"davs grid: error: --only: 'smok/' matches no run of folder "
                               f"{tmp_path}; its cells: smoke\n")


@pytest.mark.parametrize("status", [True, False])
def test_cli_only_a_key_that_matches_nothing_exits_2_naming_it(tmp_path, capsys, status):
    argv = ["grid", "--plan", str(PAPER), "--out", str(tmp_path), "--only",
            "clean_fixcam_fixee", "--only", "clean_fixcam_fixe/ppo_seed0"]
    rc, out, err = _run(argv + (["--status"] if status else []), capsys)
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("davs grid: error: --only: 'clean_fixcam_fixe/ppo_seed0' matches "
                          f"no run of plan {PAPER}; its cells: clean_fixcam_fixee, "
                          "clean_randcam_fixee, ")
    assert not any(tmp_path.iterdir())


def test_cli_grid_only_runs_the_selected_trainings_and_their_evaluations(tmp_path, capsys,
                                                                          monkeypatch):
    import davs.experiments.grid as grid

    plan = load_plan(PAPER)
    # another cell's run is unfinished and one of its evaluations missing: not this grid's
    other = plan.runs[6]
    assert other.cell == "clean_randcam_fixee"
    write_run(tmp_path, other, checkpoints=(2048,))
    given = []

    def fake_grid(st, **kw):
        given.append([j.key for j in todo(st)])
        return GridResult(trained=["train x"])

    monkeypatch.setattr(grid, "run_grid", fake_grid)
    rc, out, _ = _run(["grid", "--plan", str(PAPER), "--out", str(tmp_path), "--no-progress",
                       "--only", "obst_randcam_randee/ppo_seed0", "--only",
                       "clean_fixcam_fixee/davs_seed1"], capsys)
    assert rc == 0
    assert out.splitlines()[0] == (
        f"plan {PAPER} (--only obst_randcam_randee/ppo_seed0, clean_fixcam_fixee/davs_seed1): "
        f"2 runs, 4 evaluations -> {tmp_path}")
    assert "resuming 0 unfinished run(s)" in out and "starting 2 run(s)" in out
    d = "clean_fixcam_fixee/davs_seed1"
    assert given == [[f"train {d}", f"eval  {d}/eval.json", f"eval  {d}/eval_newdyn.json",
                      f"eval  {d}/eval_unseen.json", "train obst_randcam_randee/ppo_seed0",
                      "eval  obst_randcam_randee/ppo_seed0/eval.json"]]


def test_cli_grid_only_a_finished_selection_is_nothing_to_do(tmp_path, capsys):
    plan = load_plan(SMOKE)
    ppo = plan.runs[0]
    d = write_run(tmp_path, ppo, final=512)
    write_eval(d / "eval.json", steps=512, env_id=ppo.config.env_id)
    rc, out, _ = _run(["grid", "--plan", str(SMOKE), "--out", str(tmp_path), "--only",
                       "smoke/ppo_seed0"], capsys)  # davs_seed0 is not started: not asked
    assert rc == 0 and "Ray" not in out
    assert out.splitlines()[-1] == ("nothing left to do: every run and evaluation of the "
                                    "selected runs is finished")
