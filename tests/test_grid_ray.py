"""``davs grid`` on a real local Ray (loopback only): plans/smoke.toml killed with SIGKILL,
resumed from its checkpoints to the same step count (taking over the locks its killed
trials left), then nothing left to do; a worker killed mid-run and retried, a SIGTERM that
stops the grid at a checkpoint, and two grids on one folder. All slow: the first took
200-235 s on the loaded 2-core machine, most of it in Ray's own processes."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from davs.experiments.checkpoint import find_latest, read_checkpoint
from davs.experiments.grid import grid_status
from davs.experiments.monitor_csv import read_monitor
from davs.experiments.plan import load_plan
from davs.experiments.report import NoEvaluations, build_report
from davs.experiments.runlock import LOCK_FILE

pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "plans" / "smoke.toml"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    env["DAVS_NO_PROGRESS"] = "1"
    return env


def _grid(out: Path, log: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "davs", "grid", "--plan", str(SMOKE), "--out", str(out),
           *extra]
    return subprocess.Popen(cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT, env=_env())


def _wait_for_checkpoint(p: subprocess.Popen, runs: list[Path], log: Path,
                         timeout: float = 180.0) -> None:
    """Until a run has an intact checkpoint before its budget (the grid still running)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        assert p.poll() is None, f"the grid ended early:\n{log.read_text()}"
        if any((ck := find_latest(d)) is not None and ck.num_timesteps < 512 for d in runs
               if d.is_dir()):
            return
        time.sleep(0.2)
    p.kill()
    raise AssertionError(f"no checkpoint within {timeout} s:\n{log.read_text()}")


def _trial_pids() -> list[int]:
    """PIDs of this machine's Ray workers running a davs training (``ray::train_trial``)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if (d / "cmdline").read_bytes().startswith(b"ray::train_trial"):
                    pids.append(int(d.name))
            except OSError:
                continue
    return pids


def _wait_until_no_trials(timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while _trial_pids() and time.monotonic() - t0 < timeout:
        time.sleep(0.2)


def _session_of(driver_pid: int) -> Path:
    """The Ray session folder the grid driver ``driver_pid`` marked as its own."""
    import tempfile

    for marker in Path(tempfile.gettempdir(), "ray").glob("session_*/davs_grid_driver.json"):
        if json.loads(marker.read_text())["pid"] == driver_pid:
            return marker.parent
    raise AssertionError(f"no Ray session marked by {driver_pid}")


def _alive(pid: int) -> bool:
    """``pid`` runs (a zombie does not)."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def _holders(session: Path) -> list[int]:
    """Running processes with a file of ``session`` open (every Ray process has its logs)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if (d / "stat").read_text().rpartition(")")[2].split()[0] == "Z":
                continue
            if any(os.readlink(fd).startswith(f"{session}/") for fd in (d / "fd").iterdir()):
                pids.append(int(d.name))
        except OSError:
            continue
    return pids


def _check_finished(runs: list[Path], resumed_from: dict[Path, int]) -> None:
    for d in runs:
        assert read_checkpoint(d / "final").num_timesteps == 512
        rows = read_monitor(d / "monitor.csv")
        assert [r["episode"] for r in rows] == list(range(len(rows)))
        ts = [r["timesteps"] for r in rows]
        assert ts == sorted(ts) and 0 < ts[-1] <= 512
        ev = json.loads((d / "eval.json").read_text())
        assert ev["meta"]["num_timesteps"] == 512 and ev["summary"]["episodes"] == 2
        sessions = [json.loads(x) for x in (d / "throughput.jsonl").read_text().splitlines()]
        # the resumed session trained exactly the steps after its checkpoint
        assert sessions[-1]["session_steps"] == 512 - resumed_from.get(d, 0)


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_smoke_grid_killed_then_resumed_then_nothing_left(tmp_path):
    out = tmp_path / "grid"
    plan = load_plan(SMOKE)
    runs = [r.run_dir(out) for r in plan.runs]
    log1 = tmp_path / "first.log"
    p = _grid(out, log1)
    _wait_for_checkpoint(p, runs, log1)
    p.send_signal(signal.SIGKILL)  # no chance to save: the next run uses the periodic ones
    p.wait(timeout=30)
    _wait_until_no_trials()
    # Ray's agents outlive the driver; the next davs grid (here --status) ends them
    session = _session_of(p.pid)
    left = _holders(session)
    status = subprocess.run([sys.executable, "-m", "davs", "grid", "--status", "--out",
                             str(out)], capture_output=True, text=True, env=_env(), timeout=60)
    assert status.returncode == 0, status.stderr
    if left:
        # Some of them may exit on their own between the two looks (a race, not a defect):
        # the status ends the rest, and says how many.
        m = re.search(r"ended (\d+) process\(es\) that a killed davs grid left", status.stdout)
        assert m is not None or all(not _alive(pid) for pid in left), status.stdout
        if m is not None:
            assert 1 <= int(m.group(1)) <= len(left)
    assert _holders(session) == []

    st = grid_status(plan, out)
    assert [rs.state for rs in st.runs] == ["unfinished", "unfinished"]
    assert all(rs.holder is None for rs in st.runs)  # a killed trial's lock holds nothing
    stale = [d for d in runs if (d / LOCK_FILE).exists()]
    resumed_from = {rs.path: rs.steps for rs in st.runs if rs.checkpoint is not None}
    assert resumed_from and all(0 < s < 512 for s in resumed_from.values())
    assert all(rs.checkpoint in st.files_to_commit() for rs in st.runs if rs.checkpoint)
    # davs report on the partial grid (no evaluation yet): one clear error that names what
    # it found, not an empty table
    with pytest.raises(NoEvaluations, match=r"found 2 run folder\(s\)"):
        build_report(out, tmp_path / "report")

    t0 = time.monotonic()
    second = subprocess.run([sys.executable, "-m", "davs", "grid", "--plan", str(SMOKE),
                             "--out", str(out)], capture_output=True, text=True, env=_env(),
                            timeout=400)
    text = second.stdout
    assert second.returncode == 0, text + second.stderr
    assert (f"resuming {len(resumed_from)} unfinished run(s) from their last checkpoint"
            in text)
    for d, s in resumed_from.items():
        assert f"resume smoke/{d.name} from step {s} " in text
        assert f"start   train smoke/{d.name} (resumes from step {s} of 512)" in text
    for key in ("train smoke/ppo_seed0", "train smoke/davs_seed0",
                "eval  smoke/ppo_seed0/eval.json", "eval  smoke/davs_seed0/eval.json"):
        assert text.count(f"start   {key}") == 1 and text.count(f"finish  {key}:") == 1
    assert "grid: 2 run(s) trained" in text and "2 evaluation(s), 0 failed" in text
    for d in stale:  # the killed trial's lock, taken over, with a line that says so
        line = next(x for x in text.splitlines()
                    if x.split("] ", 1)[-1].startswith(f"finish  train smoke/{d.name}:"))
        assert "took over the lock of PID " in line and line.endswith(", which is gone")
    assert not any((d / LOCK_FILE).exists() for d in runs)
    _check_finished(runs, resumed_from)
    print(f"resumed grid: {time.monotonic() - t0:.1f} s")
    # and on the finished grid: both runs, each with its final 512 steps (the smoke plan's
    # variant keeps them out of the paper's cells, so the all-groups table shows them)
    md = (Path(build_report(out, tmp_path / "report")["tables"])).read_text()
    assert "Built from 2 evaluation file(s) and 2 run(s)" in md and md.count(" | 512 |") == 2

    third = subprocess.run([sys.executable, "-m", "davs", "grid", "--plan", str(SMOKE),
                            "--out", str(out)], capture_output=True, text=True, env=_env(),
                           timeout=60)
    assert third.returncode == 0
    assert "skipping 2 finished run(s) and 2 finished evaluation(s)" in third.stdout
    assert "nothing left to do" in third.stdout and "Ray:" not in third.stdout


@pytest.mark.slow
def test_a_killed_worker_is_retried_from_its_checkpoint(tmp_path):
    out = tmp_path / "grid"
    plan = load_plan(SMOKE)
    runs = [r.run_dir(out) for r in plan.runs]
    log = tmp_path / "grid.log"
    p = _grid(out, log)
    _wait_for_checkpoint(p, runs, log)
    # the worker of a run that has a checkpoint: the one holding its monitor.csv open
    d = next(d for d in runs if d.is_dir() and find_latest(d) is not None)
    pid = next(pid for pid in _trial_pids() for fd in Path(f"/proc/{pid}/fd").iterdir()
               if os.path.realpath(fd) == str((d / "monitor.csv").resolve()))
    os.kill(pid, signal.SIGKILL)
    assert p.wait(timeout=400) == 0, log.read_text()
    text = log.read_text()
    assert text.count("retry   train smoke/") == 1
    assert f"retry   train smoke/{d.name} (attempt 1 of 2 failed: WorkerCrashedError" in text
    m = re.search(rf"start   train smoke/{d.name} \(attempt 2 of 2, resumes from step (\d+)\)",
                  text)
    assert m and "1 retried" in text, text
    step = int(m.group(1))
    assert 0 < step < 512
    sessions = [json.loads(x) for x in (d / "throughput.jsonl").read_text().splitlines()]
    assert sessions[-1]["session_steps"] == 512 - step
    for r in runs:
        assert read_checkpoint(r / "final").num_timesteps == 512
        assert (r / "eval.json").is_file()
    assert "WorkerCrashedError" in (d / "grid_errors.log").read_text()


@pytest.mark.slow
def test_sigterm_stops_the_grid_at_a_checkpoint(tmp_path):
    out = tmp_path / "grid"
    plan = load_plan(SMOKE)
    runs = [r.run_dir(out) for r in plan.runs]
    log = tmp_path / "grid.log"
    p = _grid(out, log)
    _wait_for_checkpoint(p, runs, log)
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=300) == 130, log.read_text()
    text = log.read_text()
    assert "stop at their next checkpoint" in text and "run the same command" in text
    kinds = [find_latest(d).kind for d in runs if find_latest(d) is not None]
    assert "interrupt" in kinds
    st = grid_status(plan, out)
    assert all(rs.state == "unfinished" for rs in st.runs)


@pytest.mark.slow
def test_two_grids_on_one_folder_never_train_one_run_at_once(tmp_path):
    """The same command in a second terminal while the first trains: each run folder has
    one holder; the second holder is refused in one line naming host and PID (exit 2), and
    no run trains more steps than its budget or loses monitor rows."""
    out = tmp_path / "grid"
    plan = load_plan(SMOKE)
    runs = [r.run_dir(out) for r in plan.runs]
    logs = [tmp_path / "first.log", tmp_path / "second.log"]
    first = _grid(out, logs[0], "--max-concurrent", "1")
    _wait_for_checkpoint(first, runs, logs[0])
    second = _grid(out, logs[1], "--max-concurrent", "1")
    codes = [first.wait(timeout=400), second.wait(timeout=400)]
    texts = [x.read_text() for x in logs]
    assert any("REFUSED train smoke/" in t for t in texts), texts
    for code, text in zip(codes, texts, strict=True):
        if "REFUSED" in text:
            assert code == 2, text
            err = [x for x in text.splitlines() if x.startswith("davs grid: error: ")]
            assert len(err) == 1 and re.search(r"refused: \S+ is in use by PID \d+ on \S+ "
                                               r"\(davs grid \(training\), since ", err[0])
        else:
            assert code == 0, text
    # a third run of the command does what the refusals left (their evaluations)
    third = subprocess.run([sys.executable, "-m", "davs", "grid", "--plan", str(SMOKE),
                            "--out", str(out)], capture_output=True, text=True, env=_env(),
                           timeout=400)
    assert third.returncode == 0, third.stdout + third.stderr
    for d in runs:
        assert read_checkpoint(d / "final").num_timesteps == 512
        rows = read_monitor(d / "monitor.csv")
        assert [r["episode"] for r in rows] == list(range(len(rows)))
        ts = [r["timesteps"] for r in rows]
        assert ts == sorted(ts) and 0 < ts[-1] <= 512
        sessions = [json.loads(x) for x in (d / "throughput.jsonl").read_text().splitlines()]
        assert sum(x["session_steps"] for x in sessions) == 512  # not 960 for a 512 budget
        assert json.loads((d / "eval.json").read_text())["meta"]["num_timesteps"] == 512
        assert not (d / LOCK_FILE).exists()
