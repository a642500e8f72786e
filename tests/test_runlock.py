"""The run folder's lock (``davs.experiments.runlock``): taken atomically, refused to a
second live holder in one line naming its host and PID, taken over from a holder that is
gone (a dead PID, a reused PID, a zombie), released on every exit path."""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import pickle
import socket
import subprocess
import sys
import time

import pytest

from davs.experiments.runlock import (
    LOCK_FILE,
    LockHolder,
    RunLock,
    RunLocked,
    check_free,
    live_holder,
    process_start_time,
    read_holder,
)

HOST = socket.gethostname()


def _lock_for(d, pid, start="auto", host=HOST, what="davs grid (training)"):
    """Write the lock file of a holder that is not this process."""
    d.mkdir(parents=True, exist_ok=True)
    if start == "auto":
        start = process_start_time(pid)
    text = json.dumps({"host": host, "pid": pid, "start": start,
                       "started_at": "2026-01-02T03:04:05", "what": what, "token": "theirs"})
    (d / LOCK_FILE).write_text(text)
    return text


@pytest.fixture
def sleeper():
    """A live process of this host that is not this one."""
    p = subprocess.Popen(["sleep", "60"])
    yield p
    p.kill()
    p.wait()


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_the_lock_names_its_holder_and_goes_on_every_exit_path(tmp_path):
    d = tmp_path / "run"
    with RunLock(d, "davs train") as lock:
        h = read_holder(d)
        assert (h.host, h.pid, h.what) == (HOST, os.getpid(), "davs train")
        assert h.start == process_start_time(os.getpid()) is not None
        assert time.strptime(h.started_at, "%Y-%m-%dT%H:%M:%S")
        assert lock.took_over is None
        assert live_holder(d) is None  # this process's own lock is no other holder's
    assert not (d / LOCK_FILE).exists()
    for exc in (ValueError("bad config"), KeyboardInterrupt()):
        with pytest.raises(type(exc)), RunLock(d, "davs train"):
            assert (d / LOCK_FILE).exists()
            raise exc
        assert not (d / LOCK_FILE).exists()
    assert sorted(p.name for p in d.iterdir()) == []


def test_a_live_holder_is_refused_in_one_line_naming_its_host_and_pid(tmp_path, sleeper):
    d = tmp_path / "run"
    text = _lock_for(d, sleeper.pid)
    with pytest.raises(RunLocked) as exc:
        RunLock(d, "davs train").acquire()
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{d} is in use by PID {sleeper.pid} on {HOST} "
                                              "(davs grid (training), since 2026-01-02T")
    assert exc.value.holder.pid == sleeper.pid
    assert (d / LOCK_FILE).read_text() == text  # untouched
    assert live_holder(d).pid == sleeper.pid
    with pytest.raises(RunLocked, match=f"PID {sleeper.pid} on {HOST}"):
        check_free(d)
    # Ray hands a trial's exception to the driver pickled
    back = pickle.loads(pickle.dumps(exc.value))
    assert str(back) == msg and back.holder == exc.value.holder


def test_another_hosts_lock_is_refused_it_cannot_be_judged_from_here(tmp_path):
    d = tmp_path / "run"
    _lock_for(d, 1, start="123", host="node-b")
    with pytest.raises(RunLocked) as exc:
        RunLock(d, "davs train").acquire()
    assert "in use by PID 1 on node-b" in str(exc.value)
    assert f"if that process is gone on node-b, delete {d / LOCK_FILE}" in str(exc.value)


@pytest.mark.parametrize("how", ["dead", "reused", "zombie"])
def test_a_gone_holder_of_this_host_is_taken_over_with_one_line(tmp_path, caplog, how):
    d = tmp_path / "run"
    zombie = None
    if how == "dead":
        pid, start = _dead_pid(), "12345"
    elif how == "reused":  # a live process, but not the one that took the lock
        pid, start = os.getpid(), "1"
    else:  # killed, not yet reaped by its parent
        zombie = subprocess.Popen(["sleep", "60"])
        pid, start = zombie.pid, process_start_time(zombie.pid)
        zombie.kill()
        for _ in range(100):
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().rpartition(")")[2].split()[0] == "Z":
                    break
            time.sleep(0.02)
    try:
        _lock_for(d, pid, start=start)
        with caplog.at_level(logging.INFO, logger="davs.experiments.runlock"), \
                RunLock(d, "davs train") as lock:
            assert read_holder(d).pid == os.getpid() and read_holder(d).token != "theirs"
            assert lock.took_over.startswith(f"PID {pid} on {HOST}")
        lines = [r.getMessage() for r in caplog.records]
        assert lines == [f"{d}: took over the lock of PID {pid} on {HOST} (davs grid "
                         "(training), since 2026-01-02T03:04:05), which is gone"]
        assert caplog.records[0].levelno == logging.WARNING
        assert list(d.iterdir()) == []  # released, and nothing left aside
    finally:
        if zombie is not None:
            zombie.wait()


def test_an_unreadable_lock_is_refused_while_young_and_taken_over_once_old(tmp_path, caplog):
    d = tmp_path / "run"
    d.mkdir()
    (d / LOCK_FILE).write_text("")  # its creator is writing it, or died doing so
    with pytest.raises(RunLocked, match="is being taken by another process"):
        RunLock(d, "davs train").acquire()
    old = time.time() - 60
    os.utime(d / LOCK_FILE, (old, old))
    with caplog.at_level(logging.WARNING, logger="davs.experiments.runlock"), \
            RunLock(d, "davs train"):
        pass
    assert "took over the lock of an unreadable lock file (60 s old)" in caplog.text


def test_a_takeover_guard_left_by_a_taker_that_died_is_cleared(tmp_path):
    from davs.experiments.runlock import TAKEOVER_FILE

    d = tmp_path / "run"
    _lock_for(d, _dead_pid(), start="12345")
    (d / TAKEOVER_FILE).write_text("")
    old = time.time() - 60
    os.utime(d / TAKEOVER_FILE, (old, old))
    with RunLock(d, "davs train") as lock:
        assert lock.took_over is not None
    assert list(d.iterdir()) == []


def test_a_nested_hold_of_ones_own_folder_is_a_no_op(tmp_path):
    d = tmp_path / "run"
    with RunLock(d, "davs grid (training)"):
        token = read_holder(d).token
        with RunLock(d / ".", "training"):  # the same folder, named otherwise
            assert read_holder(d).token == token
        assert read_holder(d).token == token  # the inner block does not release it
    assert not (d / LOCK_FILE).exists()


def test_a_lock_that_is_no_longer_ours_is_left_at_release(tmp_path, sleeper, caplog):
    d = tmp_path / "run"
    with caplog.at_level(logging.WARNING, logger="davs.experiments.runlock"), \
            RunLock(d, "davs train"):
        text = _lock_for(d, sleeper.pid)  # someone deleted ours and took it
    assert (d / LOCK_FILE).read_text() == text
    assert "no longer this process's" in caplog.text


def _race(d, barrier, results):
    barrier.wait()
    try:
        with RunLock(d, "racer"):
            results.put("got")
            time.sleep(1.0)  # hold it while the others try
    except RunLocked:
        results.put("refused")


@pytest.mark.parametrize("stale", [False, True], ids=["free", "stale"])
def test_of_processes_racing_for_a_lock_exactly_one_gets_it(tmp_path, stale):
    d = tmp_path / "run"
    d.mkdir()
    if stale:  # every racer finds a dead holder's lock and tries to take it over
        _lock_for(d, _dead_pid(), start="12345")
    ctx = multiprocessing.get_context("fork")
    n = 6
    barrier, results = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=_race, args=(d, barrier, results)) for _ in range(n)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
    got = sorted(results.get(timeout=5) for _ in range(n))
    assert got == ["got"] + ["refused"] * (n - 1)
    assert list(d.iterdir()) == []


def test_a_holder_round_trips_through_its_file(tmp_path):
    h = LockHolder(HOST, 42, "7", "2026-01-02T03:04:05", "davs train", "t")
    assert LockHolder.from_json(json.dumps(h.__dict__)) == h
    assert h.describe() == f"PID 42 on {HOST} (davs train, since 2026-01-02T03:04:05)"


# ---------------------------------------------------------------------------- davs train
def _no_training(*a, **k):
    raise AssertionError("training started in a run folder held by another process")


def test_davs_train_on_a_folder_in_use_is_refused_in_one_line_writing_nothing(
        tmp_path, sleeper, capsys, monkeypatch):
    import davs.experiments.train as tr
    from davs.cli import main

    monkeypatch.setattr(tr, "make_vec_env", _no_training)
    d = tmp_path / "run"
    text = _lock_for(d, sleeper.pid)
    base = ["train", "--method", "ppo", "--steps", "64", "--n-envs", "1", "--no-progress",
            "--out", str(d)]
    for argv in (base, [*base, "--resume"]):
        rc = main(argv)
        out, err = capsys.readouterr()
        assert rc == 2 and "training" not in out
        assert err == (f"davs train: error: {d} is in use by PID {sleeper.pid} on {HOST} "
                       "(davs grid (training), since 2026-01-02T03:04:05): wait for it to "
                       "end, or stop it\n")
        assert sorted(p.name for p in d.iterdir()) == [LOCK_FILE]
        assert (d / LOCK_FILE).read_text() == text


def test_train_holds_the_folder_while_it_trains_and_lets_go_however_it_ends(tmp_path,
                                                                            monkeypatch):
    import davs.experiments.train as tr
    from davs.experiments.config import TrainConfig

    seen = []

    def session(cfg, run_dir, venv, **kw):
        h = read_holder(run_dir)
        seen.append((h.pid, h.what, (run_dir / "config.json").exists()))
        if len(seen) == 2:
            raise KeyboardInterrupt  # a second signal in the middle of training
        return "trained"

    monkeypatch.setattr(tr, "make_vec_env", lambda cfg: object())
    monkeypatch.setattr(tr, "run_session", session)
    cfg = TrainConfig(total_steps=64, n_envs=1)
    d = tmp_path / "run"
    assert tr.train(cfg, d) == "trained"
    assert not (d / LOCK_FILE).exists()
    with pytest.raises(KeyboardInterrupt):
        tr.train(cfg, d, resume=True)
    assert not (d / LOCK_FILE).exists()
    assert seen == [(os.getpid(), "training", True)] * 2
    # a refused train() writes nothing at all
    e = tmp_path / "held"
    with subprocess.Popen(["sleep", "60"]) as p:
        try:
            _lock_for(e, p.pid)
            with pytest.raises(RunLocked, match=f"PID {p.pid} on {HOST}"):
                tr.train(cfg, e)
            assert sorted(x.name for x in e.iterdir()) == [LOCK_FILE]
        finally:
            p.kill()
