"""Run a plan's training runs and evaluations on Ray, resumably (``davs grid``).

**Ray core tasks, not Tune trials.** The grid is a fixed list of jobs with one dependency
(a run's evaluations wait for its training); it has no search space, scheduler or early
stopping, which is what Tune adds. Its resume state is the run folders themselves (exact
resume of :func:`davs.experiments.train.train`, checkpoints that travel by git). Tune keeps
a second record of the experiment (``Tuner.restore``) on one machine's storage: a fresh clone
would not have it, and it could disagree with the run folders. With core tasks this driver
decides from the files alone what is left, starts each job as one task, lets a run's
evaluations start as soon as it is trained while other runs still train, and retries by
re-submitting (a retried training resumes from its newest checkpoint). Core tasks also run
in the worker's main thread, where ``train()`` installs its SIGTERM/SIGINT handler: a
``ray.cancel`` then stops a run at a rollout boundary with a checkpoint (a Tune function
trainable runs in a thread, where no signal handler can be installed). And it starts faster.

**Layout** (what ``davs report`` reads): ``DIR/<cell>/<run>_seed<k>/`` with ``config.json``,
``monitor.csv``, ``checkpoints/``, ``final/``, ``eval*.json`` (see
:mod:`davs.experiments.checkpoint`), plus ``grid_errors.log`` with the full error of each
failed attempt. A plan whose budget grew past a finished run's extends it: the run trains
on from its newest checkpoint, and its earlier ``final/`` and evaluations are kept as
``final_<budget>/`` and ``eval*_<budget>.json`` (``final_50k/``, ``eval_50k.json``) before
it does, so the new evaluations never overwrite them.

**What is finished** (:func:`grid_status`, from the files only, nothing is changed):

* a run is *finished* when ``final/`` is a complete checkpoint (its files whole:
  :func:`davs.experiments.checkpoint.check_files`) with at least the plan's step budget;
  *unfinished* when its folder holds anything else, a torn ``final/`` included (it resumes
  from its newest intact checkpoint, or starts again if there is none); *pending* when it
  has no folder or an empty one; a *conflict* when its ``config.json`` differs from the plan
  in more than the budget, workers or checkpoint interval (``train(resume=True)`` would
  refuse it): the grid then stops before it starts, and moves or deletes nothing;
* an evaluation is *finished* when its file is an evaluation JSON with the plan's settings
  (env, births, dynamics, shape, episodes, first seed, method, omega, training seed) of the
  run's final checkpoint's step count; *stale* when it is of another step count (the budget
  grew: it is redone); *pending* when missing or unreadable; a *conflict* when it holds an
  evaluation with other settings.

**Order of work.** Jobs start in the plan's order, greedily, up to ``max_concurrent`` at a
time: run i's training, then its undeferred evaluations, before run i + 1; deferred
evaluations start only when no other job is ready. Two jobs of one run folder never run at
once (each holds the folder: below).

**One holder per run folder.** Every trial holds its run folder while it runs
(``RUN/.lock``, :mod:`davs.experiments.runlock`), as ``davs train`` does: two grids on one
output folder never write one run folder at once, while they may work on different runs
side by side. A job whose folder another live process holds (another grid, a ``davs
train``) is *refused*: checked before its task is started and again, atomically, by the
trial; it is not retried, its evaluations are not run, and the other jobs go on
(:attr:`GridResult.refused`; ``davs grid`` exits 2 naming the holder). A lock left by a
process of this host that is gone (a SIGKILL) is taken over, and the trial's finish line
says so. :func:`run_status` names a folder's live holder.

**Retries and failures.** A failed job (an exception, or its worker process dying) is
submitted again up to ``plan.retries`` times (default 2: three attempts); a training resumes
from its newest checkpoint. A job that keeps failing is reported, its evaluations are not
run, and the others go on.

**Threads.** Every task reserves ``cpus_per_trial`` CPUs; its process starts with
``OMP_NUM_THREADS``, ``MKL_NUM_THREADS`` and ``OPENBLAS_NUM_THREADS`` set to that number (the
job's runtime environment) and calls ``torch.set_num_threads`` with it. ``train()`` then
keeps the learner and each env worker at one torch thread (the workers are the share).
PyBullet envs are built inside the task (``train``'s vec env, ``evaluate``'s env); the driver
never imports pybullet or torch.

**Clusters.** Without ``address`` a local Ray is started, sized to this machine's CPUs, on
the loopback address, without usage statistics or dashboard web UI (Ray 2.x still starts
its API server process and two agents per node, ``ray::DashboardAgent`` and
``ray::RuntimeEnvAgent``; its API server binds to the loopback). With ``address``
(``auto``, ``HOST:PORT``, ``ray://HOST:PORT``) the grid joins that cluster; then ``out``
must be a folder every node sees at the same path (shared storage), and ``davs`` must be
installed on every node. A ``HOST:PORT`` must accept a connection within
:data:`CONNECT_TIMEOUT_S` (:func:`check_address`), and a loopback one stays on the loopback
(Ray would otherwise connect to the host's external address instead).

**Every exit ends what the grid started.** Whatever ends the grid (done, a failure, a
signal while Ray starts or runs; a SIGTERM while Ray starts is a Ctrl-C), Ray is shut down
and the processes the driver started that are still there (Ray's two agents after an
interrupted start) are ended.

**A killed driver.** A SIGKILL of the grid's driver takes its trials with it, but Ray's two
agents outlive it. The grid marks its Ray session with its driver (:data:`DRIVER_FILE`),
so the next ``davs grid`` (or ``--status``) ends them (:func:`end_orphans`).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import os
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from davs.experiments.checkpoint import (
    CheckpointError,
    extension_label,
    find_latest,
    kept_before_extension,
    read_checkpoint,
)
from davs.experiments.config import TrainConfig
from davs.experiments.plan import EvalSpec, Plan, RunSpec, select_keys
from davs.experiments.runlock import (
    LOCK_FILE,
    RunLock,
    RunLocked,
    is_gone,
    live_holder,
    wait_free,
)
from davs.experiments.runlock import process_start_time as _start_time
from davs.files import write_json_atomic

__all__ = [
    "EvalStatus",
    "GridError",
    "GridEvent",
    "GridResult",
    "GridStatus",
    "Job",
    "RunStatus",
    "check_address",
    "drive",
    "end_orphans",
    "eval_status",
    "grid_status",
    "orphans",
    "pick_next",
    "pin_threads",
    "run_grid",
    "run_status",
    "scan_status",
    "thread_env",
    "todo",
]

log = logging.getLogger(__name__)

#: config keys a resumed run may change (as ``train(resume=True)`` allows; ``version`` and
#: ``versions`` name the releases that trained it, which a resume under a newer one adds to)
RESUMABLE_CHANGES = frozenset({"total_steps", "n_envs", "checkpoint_minutes",
                               "keep_checkpoints", "version", "versions"})
#: BLAS / OpenMP thread counts set to a trial's CPU share
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
ERROR_LOG = "grid_errors.log"
#: seconds a retried trial waits for its crashed attempt's worker to let its run folder go
RETRY_LOCK_WAIT_S = 60.0
#: written into a local Ray's session folder: the grid driver's pid and start time, by which
#: a later grid tells the leftovers of a driver that died (:func:`orphans`)
DRIVER_FILE = "davs_grid_driver.json"
#: seconds to wait for a cluster address to accept a connection before ray.init
CONNECT_TIMEOUT_S = 5.0


class GridError(Exception):
    """The grid cannot start: a conflict in the output folder, no Ray, a bad cluster."""


# ------------------------------------------------------------------------ status
@dataclass(frozen=True)
class RunStatus:
    """What a run's folder holds.

    Attributes:
        run: the plan's run.
        path: its folder.
        state: ``finished``, ``unfinished``, ``pending`` or ``conflict``.
        steps: step count of ``final/`` (finished) or of the newest intact checkpoint
            (unfinished; 0 without one).
        checkpoint: that checkpoint's folder (None: none).
        detail: why (for a conflict: the keys that differ).
        holder: the live process that holds the folder (``RUN/.lock``), described; None
            when none does.
    """

    run: RunSpec
    path: Path
    state: str
    steps: int = 0
    checkpoint: Path | None = None
    detail: str = ""
    holder: str | None = None

    @property
    def budget(self) -> int:
        return self.run.config.total_steps


@dataclass(frozen=True)
class EvalStatus:
    """What an evaluation's file holds.

    Attributes:
        run: the plan's run.
        spec: the evaluation.
        path: its file.
        state: ``finished``, ``stale``, ``pending`` or ``conflict``.
        detail: why.
        summary: the file's summary (finished and stale files).
    """

    run: RunSpec
    spec: EvalSpec
    path: Path
    state: str
    detail: str = ""
    summary: dict[str, Any] | None = None


@dataclass
class GridStatus:
    """The state of every run and evaluation of a plan (or of a folder) under ``out``.

    Attributes:
        out: the output folder.
        plan: the plan (None: the runs found under ``out``).
        runs: each run's state, in the plan's order.
        evals: each evaluation's state, run by run.
        only: the KEYs that selected these runs (:func:`davs.experiments.plan.select_keys`);
            empty: every run of the plan or folder.
    """

    out: Path
    plan: Plan | None
    runs: list[RunStatus]
    evals: list[EvalStatus]
    only: tuple[str, ...] = ()

    def count(self, state: str, evals: bool = False) -> int:
        return sum(s.state == state for s in (self.evals if evals else self.runs))

    @property
    def conflicts(self) -> list[RunStatus | EvalStatus]:
        return [s for s in [*self.runs, *self.evals] if s.state == "conflict"]

    @property
    def nothing_to_do(self) -> bool:
        return (all(s.state == "finished" for s in self.runs)
                and all(s.state == "finished" for s in self.evals))

    def evals_of(self, run: RunSpec) -> list[EvalStatus]:
        return [e for e in self.evals if e.run.rel_dir == run.rel_dir]

    def files_to_commit(self) -> list[Path]:
        """What a fresh clone needs to go on where this folder stands: per finished run its
        ``config.json``, ``monitor.csv``, ``throughput.jsonl``, ``final/`` and finished
        evaluations; per unfinished run the same files and its newest checkpoint folder
        (git-ignored under ``checkpoints/``: add it with ``git add -f``)."""
        out: list[Path] = []
        for rs in self.runs:
            if rs.state not in ("finished", "unfinished") or rs.checkpoint is None:
                continue
            for name in ("config.json", "monitor.csv", "throughput.jsonl"):
                if (rs.path / name).is_file():
                    out.append(rs.path / name)
            out.append(rs.checkpoint)
            out += kept_before_extension(rs.path)
            if rs.state == "finished":
                out += [e.path for e in self.evals_of(rs.run) if e.state == "finished"]
        return out


def _saved_config(run_dir: Path) -> dict[str, Any] | None:
    """The run's ``config.json`` as :meth:`TrainConfig.to_dict` writes it (None: absent).
    Read here, not with ``train.read_config``, so that status imports neither torch nor
    SB3."""
    p = run_dir / "config.json"
    if not p.is_file():
        return None
    with open(p) as fh:
        d = json.load(fh)
    # What a run was started from and which releases trained it: not the plan's to set.
    d = {k: v for k, v in d.items() if k not in ("init_from", "versions")}
    return TrainConfig.from_dict(d).to_dict()


def _config_diff(saved: dict[str, Any], want: TrainConfig) -> list[str]:
    b = want.to_dict()
    return sorted(k for k in set(saved) | set(b)
                  if k not in RESUMABLE_CHANGES and saved.get(k) != b.get(k))


def run_status(run: RunSpec, out: str | Path) -> RunStatus:
    """The state of ``run`` under ``out`` (see the module docstring), with the live holder
    of its folder if another process holds it."""
    rs = _run_state(run, Path(out))
    h = live_holder(rs.path) if rs.path.is_dir() else None
    return rs if h is None else replace(rs, holder=h.describe())


def _run_state(run: RunSpec, out: Path) -> RunStatus:
    d = run.run_dir(out)
    # A folder holding nothing but its lock is a run that another process is starting.
    if not d.is_dir() or not any(p.name != LOCK_FILE for p in d.iterdir()):
        return RunStatus(run, d, "pending", detail="not started")
    try:
        saved = _saved_config(d)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return RunStatus(run, d, "conflict", detail=f"unreadable config.json ({exc})")
    latest = find_latest(d)
    if saved is None and latest is not None:
        saved = latest.config.to_dict()
    if saved is not None:
        diff = _config_diff(saved, run.config)
        if diff:
            return RunStatus(run, d, "conflict",
                             detail=f"holds a run whose config differs from the plan in {diff}")
    torn = ""
    try:
        # Its files are checked too (check_files): a final/ cut short is not finished.
        final = read_checkpoint(d / "final") if (d / "final").is_dir() else None
    except CheckpointError:
        final, torn = None, "; final/ does not load"
    if final is not None and final.num_timesteps >= run.config.total_steps:
        return RunStatus(run, d, "finished", final.num_timesteps, final.path)
    if latest is None:
        return RunStatus(run, d, "unfinished", 0, None,
                         "no intact checkpoint: starts again" + torn)
    label = None if final is None else extension_label(final, run.config.total_steps)
    extend = ("" if label is None else
              f"; extends a finished run: its final/ and evaluations are kept as "
              f"final_{label}/, eval*_{label}.json")
    return RunStatus(run, d, "unfinished", latest.num_timesteps, latest.path,
                     f"resumes from {latest.path.relative_to(d)}" + extend + torn)


def expected_eval_meta(run: RunSpec, spec: EvalSpec) -> dict[str, Any]:
    """The ``meta`` fields an evaluation file of ``spec`` on ``run`` must have."""
    env = run.config.env.to_dict()
    env.update(dict(spec.overrides))
    return {"env_id": run.config.env_id, "camera_birth": env["camera_birth"],
            "ee_birth": env["ee_birth"], "dynamics": env["dynamics"], "shape": env["shape"],
            "method": run.config.method, "omega": run.config.omega,
            "train_seed": run.config.seed, "episodes": spec.episodes,
            "seed_start": spec.seed_start}


def eval_status(run: RunSpec, spec: EvalSpec, out: str | Path,
                final_steps: int | None) -> EvalStatus:
    """The state of evaluation ``spec`` of ``run`` (``final_steps``: the step count of the
    run's final checkpoint, None while the run is not finished)."""
    p = run.run_dir(out) / spec.file
    if not p.is_file():
        return EvalStatus(run, spec, p, "pending", "not run")
    try:
        with open(p) as fh:
            d = json.load(fh)
        meta, summary = d["meta"], d["summary"]
        float(summary["success_rate"])
        steps = meta["num_timesteps"]
    except (OSError, ValueError, KeyError, TypeError):
        return EvalStatus(run, spec, p, "pending", "unreadable: it is redone")
    want = expected_eval_meta(run, spec)
    diff = [f"{k} {meta.get(k)!r} (plan: {v!r})" for k, v in want.items() if meta.get(k) != v]
    if diff:
        return EvalStatus(run, spec, p, "conflict",
                          "holds an evaluation with other settings: " + ", ".join(diff))
    if final_steps is None:
        return EvalStatus(run, spec, p, "pending", f"of step {steps}; redone after training",
                          summary)
    if steps != final_steps:
        return EvalStatus(run, spec, p, "stale",
                          f"of step {steps}, the final checkpoint is at {final_steps}", summary)
    return EvalStatus(run, spec, p, "finished", "", summary)


def grid_status(plan: Plan, out: str | Path) -> GridStatus:
    """The state of every run and evaluation of ``plan`` under ``out`` (of a plan's part:
    :meth:`Plan.select <davs.experiments.plan.Plan.select>`)."""
    out = Path(out)
    runs = [run_status(r, out) for r in plan.runs]
    evals = [eval_status(rs.run, spec, out, rs.steps if rs.state == "finished" else None)
             for rs in runs for spec in rs.run.evaluations]
    return GridStatus(out, plan, runs, evals, plan.only)


def scan_status(out: str | Path, only: Sequence[str] = ()) -> GridStatus:
    """The state of every run folder (``config.json``) under ``out``, without a plan: each
    run's own config is its plan, and its ``eval*.json`` files are its evaluations.

    Args:
        out: the output folder.
        only: KEYs that select some of the runs by their keys (``<cell>/<run>_seed<k>``),
            as :meth:`Plan.select <davs.experiments.plan.Plan.select>` does; empty: all.

    Raises:
        GridError: ``out`` is not a folder.
        PlanError: a KEY of ``only`` selects none of its runs.
    """
    out = Path(out)
    if not out.is_dir():
        raise GridError(f"{out} is not a folder")
    runs, evals = [], []
    for cfg_path in sorted(out.rglob("config.json")):
        d = cfg_path.parent
        try:
            cfg = TrainConfig.from_dict(_saved_config(d))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("skipping %s: %s", cfg_path, exc)
            continue
        specs = []
        for p in sorted(d.glob("eval*.json")):
            try:
                with open(p) as fh:
                    meta = json.load(fh)["meta"]
                ov = {k: meta[k] for k in ("camera_birth", "ee_birth", "dynamics", "shape")
                      if meta.get(k) != getattr(cfg.env, k)}
                specs.append(EvalSpec(p.stem, p.name, int(meta["episodes"]),
                                      int(meta["seed_start"]), tuple(sorted(ov.items()))))
            except (OSError, ValueError, KeyError, TypeError):
                specs.append(EvalSpec(p.stem, p.name))
        rel = d.relative_to(out)
        runs.append(RunSpec(str(rel.parent), d.name, cfg, tuple(specs), str(rel)))
    if only:
        runs = [runs[i] for i in select_keys([r.key for r in runs], only, f"folder {out}")]
    states = [run_status(run, out) for run in runs]
    evals = [eval_status(rs.run, s, out, rs.steps if rs.state == "finished" else None)
             for rs in states for s in rs.run.evaluations]
    return GridStatus(out, None, states, evals, tuple(only))


# ------------------------------------------------------------------------ jobs
@dataclass
class Job:
    """One task of the grid: a training run or one evaluation.

    Attributes:
        kind: ``train`` or ``eval``.
        run: the run.
        spec: the evaluation (eval jobs).
        order: position in the order of work (smaller first).
        after: key of the training job it waits for (None: ready).
        resume_steps: a training's checkpoint step it resumes from (None: a new run).
        note: what the start line says about it.
        attempts: how often it was submitted.
    """

    kind: str
    run: RunSpec
    spec: EvalSpec | None
    order: tuple[int, int, int]
    after: str | None = None
    resume_steps: int | None = None
    note: str = ""
    attempts: int = 0

    @property
    def key(self) -> str:
        if self.kind == "train":
            return f"train {self.run.key}"
        return f"eval  {self.run.key}/{self.spec.file}"


def todo(status: GridStatus) -> list[Job]:
    """The jobs left, in the order of work (see the module docstring)."""
    jobs: list[Job] = []
    index = {rs.run.rel_dir: i for i, rs in enumerate(status.runs)}
    train_key: dict[str, str] = {}
    for i, rs in enumerate(status.runs):
        if rs.state not in ("pending", "unfinished"):
            continue
        resume = rs.steps if rs.checkpoint is not None else None
        note = (f"resumes from step {rs.steps} of {rs.budget}" if resume is not None
                else f"new run, {rs.budget} steps")
        job = Job("train", rs.run, None, (0, i, 0), resume_steps=resume, note=note)
        jobs.append(job)
        train_key[rs.run.rel_dir] = job.key
    for es in status.evals:
        if es.state not in ("pending", "stale"):
            continue
        i = index[es.run.rel_dir]
        j = es.run.evaluations.index(es.spec) if es.spec in es.run.evaluations else 0
        order = (1, i, j) if es.spec.deferred else (0, i, 1 + j)
        note = f"{es.spec.episodes} episodes" + (f"; redone: {es.detail}"
                                                  if es.state == "stale" else "")
        jobs.append(Job("eval", es.run, es.spec, order, after=train_key.get(es.run.rel_dir),
                        note=note))
    return sorted(jobs, key=lambda j: j.order)


def pick_next(waiting: list[Job], done: set[str],
              busy: frozenset[str] | set[str] = frozenset()) -> Job | None:
    """The first job of ``waiting`` (in the order of work) whose training is done and
    whose run folder no running job holds (``busy``: their ``rel_dir``)."""
    ready = [j for j in waiting if (j.after is None or j.after in done)
             and j.run.rel_dir not in busy]
    return min(ready, key=lambda j: j.order) if ready else None


# ------------------------------------------------------------------------ trials
def thread_env(cpus: int) -> dict[str, str]:
    """The BLAS / OpenMP thread variables for a CPU share of ``cpus``."""
    return {k: str(int(cpus)) for k in THREAD_ENV_VARS}


def pin_threads(cpus: int) -> None:
    """Pin this process (and the processes it starts) to ``cpus`` threads: the BLAS /
    OpenMP variables (read by libraries loaded from now on and by child processes) and
    torch's intra-op threads."""
    os.environ.update(thread_env(cpus))
    import torch

    torch.set_num_threads(int(cpus))


def _node() -> str:
    try:
        import ray

        return ray.util.get_node_ip_address()
    except Exception:  # noqa: BLE001 - only for the finish line
        return "?"


def train_trial(config: dict[str, Any], run_dir: str, cpus: int) -> dict[str, Any]:
    """One training run, inside a Ray worker: :func:`davs.experiments.train.train`, resumed
    from the run folder's newest checkpoint when it has one. The folder is held
    (``RUN/.lock``) from before that choice to the end.

    Raises:
        RunLocked: another live process holds the run folder.
    """
    pin_threads(cpus)
    from davs.experiments.train import train

    cfg = TrainConfig.from_dict(config)
    d = Path(run_dir)
    with RunLock(d, "davs grid (training)") as lock:
        resume = (d / "monitor.csv").exists() or find_latest(d) is not None
        res = train(cfg, d, resume=resume)
    return {"num_timesteps": res.num_timesteps, "session_steps": res.session_steps,
            "wall_seconds": res.wall_seconds, "steps_per_second": res.steps_per_second,
            "interrupted": res.interrupted, "node": _node(), "pid": os.getpid(),
            "took_over": lock.took_over}


def eval_trial(run_dir: str, spec: dict[str, Any], cpus: int) -> dict[str, Any]:
    """One evaluation, inside a Ray worker: :func:`davs.experiments.evaluate.evaluate` of
    the run's final checkpoint, written atomically to the run folder, which it holds
    (``RUN/.lock``) meanwhile. The file records the plan's name for it (``meta.grid``),
    by which ``davs report`` knows the plan's evaluation of a setting.

    Raises:
        RunLocked: another live process holds the run folder.
    """
    pin_threads(cpus)
    from davs.experiments.evaluate import evaluate

    s = EvalSpec.from_dict(spec)
    t0 = time.perf_counter()
    with RunLock(run_dir, "davs grid (evaluation)") as lock:
        res = evaluate(run_dir, episodes=s.episodes, seed_start=s.seed_start,
                       overrides=dict(s.overrides))
        res["meta"]["grid"] = {"evaluation": s.name, "file": s.file}
        write_json_atomic(Path(run_dir) / s.file, res)
    return {"summary": res["summary"], "num_timesteps": res["meta"]["num_timesteps"],
            "wall_seconds": time.perf_counter() - t0, "node": _node(), "pid": os.getpid(),
            "took_over": lock.took_over}


# ------------------------------------------------------------------------ driver
@dataclass(frozen=True)
class GridEvent:
    """Something the driver did or saw, for the caller to show.

    Attributes:
        kind: ``ray`` (the cluster is up), ``start``, ``finish``, ``retry``, ``failed``,
            ``refused`` (another process holds its run folder), ``not_run`` (its training
            failed or was refused), ``stopping`` (a signal), ``stopped``.
        job: the job's key ("" for ``ray`` and ``stopping``).
        message: the details.
        attempt: the job's attempt (1 = first).
        attempts: attempts allowed.
        done, total: jobs ended so far (finished, failed or not run) and jobs in all.
        running: jobs running now.
        result: a finished trial's return value.
    """

    kind: str
    job: str
    message: str = ""
    attempt: int = 0
    attempts: int = 0
    done: int = 0
    total: int = 0
    running: int = 0
    result: dict[str, Any] | None = None


@dataclass
class GridResult:
    """What a ``run_grid`` call did.

    Attributes:
        trained, evaluated: keys of the jobs that finished.
        failed: ``(key, error)`` of the jobs that kept failing.
        refused: ``(key, message)`` of the jobs whose run folder another process holds
            (not retried; the message names the holder's host and PID).
        not_run: keys of evaluations whose training failed or was refused.
        stopped: keys of the jobs stopped by a signal (resumable).
        retries: re-submissions made.
        wall_seconds: driver wall time from Ray's start to the end.
        address, cpus, cpus_per_trial, max_concurrent: the cluster used.
        train_results: the finished trainings' return values (steps, wall time, steps/s).
        stopped_results: the return values of the trainings a stop ended at a checkpoint.
    """

    trained: list[str] = field(default_factory=list)
    evaluated: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    refused: list[tuple[str, str]] = field(default_factory=list)
    not_run: list[str] = field(default_factory=list)
    stopped: list[str] = field(default_factory=list)
    retries: int = 0
    wall_seconds: float = 0.0
    address: str = "local"
    cpus: int = 0
    cpus_per_trial: int = 0
    max_concurrent: int = 0
    train_results: list[dict[str, Any]] = field(default_factory=list)
    stopped_results: list[dict[str, Any]] = field(default_factory=list)

    @property
    def env_steps(self) -> int:
        """Env steps trained in this call: by the finished trainings and by those a stop
        ended at a checkpoint (a trial killed without saving has none to count)."""
        return int(sum(r["session_steps"] for r in [*self.train_results,
                                                     *self.stopped_results]))

    @property
    def ok(self) -> bool:
        return not self.failed and not self.refused and not self.not_run and not self.stopped

    @property
    def steps_per_second_summed(self) -> float:
        """Sum over the finished trainings of each one's env steps/s (PPO included)."""
        return float(sum(r["steps_per_second"] for r in self.train_results
                         if math.isfinite(r["steps_per_second"])))


class _DriverStop:
    """SIGINT/SIGTERM in the driver: the first asks every running trial to stop at a
    checkpoint; a second one gives up waiting."""

    def __init__(self) -> None:
        self.requested = 0
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        self.requested += 1
        if self.requested > 1:
            raise KeyboardInterrupt

    def install(self) -> _DriverStop:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def uninstall(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()


def _locked(exc: BaseException) -> RunLocked | None:
    """The :class:`RunLocked` a trial raised, else None. Ray hands it over wrapped in a
    ``RayTaskError`` that is also an instance of it; its ``cause`` comes first, being the
    one whose text is the refusal's one line."""
    cause = getattr(exc, "cause", None)
    for e in (cause, exc):
        if isinstance(e, RunLocked):
            return e
    return None


def _one_line(exc: BaseException) -> str:
    cause = getattr(exc, "cause", None)  # ray.exceptions.RayTaskError wraps the task's error
    e = cause if isinstance(cause, BaseException) else exc
    lines = [x for x in str(e).strip().splitlines() if x.strip()]
    return f"{type(e).__name__}: {lines[0] if lines else ''}".strip()[:300]


def _log_error(run_dir: Path, job: Job, exc: BaseException) -> Path:
    p = run_dir / ERROR_LOG
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with open(p, "a") as fh:
            fh.write(f"--- {time.strftime('%Y-%m-%dT%H:%M:%S')} {job.key} attempt "
                     f"{job.attempts}\n{exc}\n")
            if not getattr(exc, "cause", None):
                fh.write("".join(traceback.format_exception(exc)))
    except OSError as err:
        log.warning("cannot write %s: %s", p, err)
    return p


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``HOST:PORT`` or ``ray://HOST:PORT`` (None for ``auto``)."""
    if address == "auto":
        return None
    host, _, port = address.removeprefix("ray://").rpartition(":")
    return host.strip("[]"), int(port)


def is_loopback(address: str | None) -> bool:
    """Whether ``address`` names this machine's loopback (``localhost``, ``127.x``, ``::1``)."""
    hp = _host_port(address) if address else None
    if hp is None:
        return False
    if hp[0] == "localhost":
        return True
    try:
        return ipaddress.ip_address(hp[0]).is_loopback
    except ValueError:
        return False


def check_address(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Check that something accepts a connection at a cluster address before ``ray.init``
    is given it: with nothing there Ray retries for minutes (``davs grid --address
    127.0.0.1:1``). ``auto`` is left to Ray (it looks up a local cluster and fails at once
    without one).

    Raises:
        GridError: nothing accepts a connection at ``address`` within ``timeout_s``.
    """
    hp = _host_port(address)
    if hp is None:
        return
    try:
        socket.create_connection(hp, timeout=timeout_s).close()
    except OSError as exc:
        why = (f"no answer within {timeout_s:g} s" if isinstance(exc, TimeoutError)
               else exc.strerror or str(exc))
        raise GridError(f"no Ray cluster at {address}: {why}") from None


def _driver_alive(session: Path, cache: dict[Path, bool]) -> bool:
    """Whether the grid driver that started Ray's ``session`` folder lives (True for a
    session without :data:`DRIVER_FILE`: not a grid's, not ours to judge)."""
    if session not in cache:
        try:
            d = json.loads((session / DRIVER_FILE).read_text())
            cache[session] = _start_time(int(d["pid"])) == d["start"]
        except FileNotFoundError:
            cache[session] = True
        except (OSError, ValueError, KeyError, TypeError):
            cache[session] = True  # unreadable: leave it alone
    return cache[session]


def orphans() -> list[int]:
    """PIDs of the processes a local Ray of ``davs grid`` left when its driver died (a
    SIGKILL of the driver leaves ``ray::DashboardAgent`` and ``ray::RuntimeEnvAgent``).

    Every Ray process keeps its log files open in its session folder
    (``/tmp/ray/session_*/logs``), where the grid wrote :data:`DRIVER_FILE` (its driver's
    pid and start time); a process with a file open in the session of a driver that is gone
    is a leftover. Other sessions, a running grid's and other users' processes (unreadable)
    are not. Nothing is found without ``/proc``.
    """
    found, alive = [], {}
    me = os.getpid()
    try:
        entries = os.listdir("/proc")
    except OSError:
        return found
    for name in entries:
        if not name.isdigit() or int(name) == me:
            continue
        try:
            fds = os.listdir(f"/proc/{name}/fd")
        except OSError:  # gone, or another user's
            continue
        sessions = set()
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{name}/fd/{fd}")
            except OSError:
                continue
            head, sep, tail = target.partition("/session_")
            if sep and head:
                sessions.add(Path(head) / ("session_" + tail.split("/", 1)[0]))
        if any(not _driver_alive(sd, alive) for sd in sessions):
            found.append(int(name))
    return sorted(found)


def end_orphans(grace_s: float = 3.0) -> list[int]:
    """End the processes of dead grids (:func:`orphans`): SIGTERM, then SIGKILL for those
    still there after ``grace_s`` (Ray's agents log that their raylet is dead and that they
    exit, then hang). Returns their PIDs."""
    found = {pid: _start_time(pid) for pid in orphans()}
    _end_processes(found, grace_s)
    if found:
        log.info("ended %d process(es) left by a davs grid whose driver died: %s",
                 len(found), sorted(found))
    return sorted(found)


def _end_processes(found: dict[int, str | None], grace_s: float = 3.0) -> list[int]:
    """SIGTERM the processes ``found`` (pid to start time) that still run, then SIGKILL
    those still there after ``grace_s``; returns the pids that were running."""

    def alive() -> list[int]:  # the same processes (a reused pid has another start time)
        return [p for p, t in found.items() if t is not None and not is_gone(p, t)]

    running = alive()
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in alive():
            try:
                os.kill(pid, sig)
            except OSError:  # gone meanwhile
                pass
        deadline = time.monotonic() + grace_s
        while alive() and time.monotonic() < deadline:
            time.sleep(0.1)
    return sorted(running)


def _mark_session(ray) -> None:
    """Write :data:`DRIVER_FILE` into the local Ray's session folder: should this driver
    die without shutting Ray down (SIGKILL), the next grid ends what it left
    (:func:`end_orphans`)."""
    try:
        # Private in Ray 2.x; without it only the leftovers' cleanup is lost.
        session = Path(ray._private.worker._global_node.get_session_dir_path())
        (session / DRIVER_FILE).write_text(json.dumps(
            {"pid": os.getpid(), "start": _start_time(os.getpid())}))
    except Exception as exc:  # noqa: BLE001 - the grid runs on without the mark
        log.warning("cannot mark the Ray session with this driver (%s): a SIGKILL of the "
                    "grid would leave Ray's agents running", exc)


def _import_ray(local: bool):
    if local:
        # Read when ray is imported: the node's address is the loopback one (not found by
        # asking the network), and no usage statistics are sent. For a cluster on the
        # loopback it also keeps Ray from rewriting 127.0.0.1 to the host's external
        # address, so that nothing leaves the loopback.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise GridError("davs grid needs Ray: pip install 'davs[grid]' (in a clone: "
                        "pip install -e '.[grid]')") from None
    return ray


def local_cpus() -> int:
    """CPUs this process may use (what a local Ray is sized to)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def run_grid(
    status: GridStatus,
    *,
    address: str | None = None,
    cpus_per_trial: int | None = None,
    max_concurrent: int | None = None,
    on_event: Callable[[GridEvent], None] | None = None,
    log_to_driver: bool = False,
    stop_grace_seconds: float = 300.0,
) -> GridResult:
    """Run what ``status`` (of a plan) has left, on Ray; see the module docstring.

    Args:
        status: :func:`grid_status` of the plan and output folder.
        address: None (start a local Ray), ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``.
        cpus_per_trial: CPUs of each task (default: the largest ``n_envs`` of the runs left,
            at least 1).
        max_concurrent: tasks at once (default: the cluster's CPUs // ``cpus_per_trial``).
        on_event: called with each :class:`GridEvent`.
        log_to_driver: show the workers' output (logs) in this process's stderr.
        stop_grace_seconds: after a signal, how long to wait for trials to save.

    Raises:
        GridError: conflicts in the output folder, Ray missing or unreachable, or a trial
            share larger than the cluster.
    """
    if status.plan is None:
        raise GridError("run_grid needs the status of a plan")
    if status.conflicts:
        c = status.conflicts[0]
        more = len(status.conflicts) - 1
        raise GridError(f"{c.path} {c.detail}; move it away or change the plan"
                        + (f" ({more} more conflict(s): see davs grid --status)" if more else ""))
    emit = on_event or (lambda e: None)
    result = GridResult()
    jobs = todo(status)
    if not jobs:
        return result
    retries = status.plan.retries
    train_jobs = [j for j in jobs if j.kind == "train"]
    cpus = int(cpus_per_trial or max([j.run.config.n_envs for j in train_jobs] or [1]))
    local = address is None
    if not local:
        check_address(address)
    ray = _import_ray(local or is_loopback(address))
    t0 = time.perf_counter()
    # include_dashboard=False leaves out the dashboard's web UI and modules; Ray 2.x still
    # starts its API server and, per node, ray::DashboardAgent and ray::RuntimeEnvAgent
    # (no option of ray.init omits them): bound to the loopback here.
    init: dict[str, Any] = {"include_dashboard": False, "log_to_driver": log_to_driver,
                            "logging_level": logging.WARNING,
                            "runtime_env": {"env_vars": thread_env(cpus)}}
    before = _descendants()
    # A SIGTERM while Ray starts interrupts the start as Ctrl-C does: its default action
    # would end the driver at once and leave what Ray started so far.
    old_term = _term_interrupts()
    try:
        if local:
            end_orphans()
            ray.init(address="local", num_cpus=local_cpus(), dashboard_host="127.0.0.1",
                     object_store_memory=256 * 2**20, **init)
            _mark_session(ray)
        else:
            ray.init(address=address, **init)
    except BaseException as exc:
        # A failed or interrupted start (Ctrl-C or SIGTERM while Ray starts) leaves what it
        # started.
        _restore_term(old_term)
        _shutdown(ray, before)
        if not isinstance(exc, Exception):
            raise
        # connection, version and config errors alike
        raise GridError(f"cannot start Ray ({address or 'local'}): {_one_line(exc)}") from None
    _restore_term(old_term)
    stop = _DriverStop().install()
    try:
        total_cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus > total_cpus:
            raise GridError(f"--cpus-per-trial {cpus} is more than the cluster's "
                            f"{total_cpus} CPUs")
        k = int(max_concurrent or max(1, total_cpus // cpus))
        result.address, result.cpus = address or "local", total_cpus
        result.cpus_per_trial, result.max_concurrent = cpus, k
        emit(GridEvent("ray", "", f"{result.address}, {total_cpus} CPUs, {cpus} per trial, "
                       f"at most {k} at once, {retries} retries per trial", total=len(jobs)))
        drive(ray, jobs, status.out, cpus, k, retries, emit, result, stop, stop_grace_seconds)
    finally:
        stop.uninstall()
        result.wall_seconds = time.perf_counter() - t0
        _shutdown(ray, before)
    return result


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _term_interrupts() -> Any:
    """Make SIGTERM raise ``KeyboardInterrupt`` (in the main thread); returns the handler it
    replaced (None: none replaced) for :func:`_restore_term`."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _interrupt)


def _restore_term(old: Any) -> None:
    if old is not None:
        signal.signal(signal.SIGTERM, old)


def _shutdown(ray, before: dict[int, str | None]) -> None:
    """Shut Ray down, then end the processes this driver started since ``before``
    (:func:`_descendants`) that outlive it: Ray's two agents stay after a start that a
    signal interrupted, and no later grid would know them as a dead driver's
    (:func:`end_orphans` needs the session's :data:`DRIVER_FILE`)."""
    # Listed before the shutdown: the agents are the raylet's children until it ends.
    started = {p: t for p, t in _descendants().items() if before.get(p) != t}
    try:
        ray.shutdown()
    except Exception as exc:  # noqa: BLE001 - the processes are ended below all the same
        log.warning("ray.shutdown failed: %s", _one_line(exc))
    left = _end_processes(started)
    if left:
        log.info("ended %d process(es) that Ray left: %s", len(left), left)


def _descendants(root: int | None = None) -> dict[int, str | None]:
    """The processes below ``root`` (default: this one), pid to start time (``/proc``;
    nothing without it)."""
    root = os.getpid() if root is None else root
    kids: dict[int, list[int]] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return {}
    for name in entries:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                ppid = int(fh.read().rpartition(")")[2].split()[1])
        except (OSError, IndexError, ValueError):  # gone meanwhile
            continue
        kids.setdefault(ppid, []).append(int(name))
    out: dict[int, str | None] = {}
    todo_ = list(kids.get(root, []))
    while todo_:
        pid = todo_.pop()
        if pid not in out:
            out[pid] = _start_time(pid)
            todo_ += kids.get(pid, [])
    return out


def drive(ray, jobs: list[Job], out: Path, cpus: int, k: int, retries: int,
          emit: Callable[[GridEvent], None], result: GridResult, stop: _DriverStop,
          grace: float, train_fn: Callable = train_trial, eval_fn: Callable = eval_trial
          ) -> None:
    """The scheduling loop: submit ready jobs up to ``k`` at a time, collect results,
    retry, report (into ``result`` and through ``emit``).

    Args:
        ray: the ``ray`` module (or a stand-in with ``remote``, ``wait``, ``get``,
            ``cancel``).
        jobs: :func:`todo`'s jobs.
        out: the output folder.
        cpus: CPUs of each task.
        k: tasks at once.
        retries: re-submissions of a failed job.
        emit: called with each :class:`GridEvent`.
        result: filled in.
        stop: the driver's signal flag.
        grace: seconds to wait for trials to save after a stop.
        train_fn, eval_fn: the task functions (:func:`train_trial`, :func:`eval_trial`).
    """
    _Scheduler(ray, jobs, out, cpus, k, retries, emit, result, stop, grace, train_fn,
               eval_fn).run()


class _Scheduler:
    """The state of :func:`drive`: jobs waiting, running (by Ray object ref) and done."""

    def __init__(self, ray, jobs, out, cpus, k, retries, emit, result, stop, grace,
                 train_fn, eval_fn) -> None:
        self.ray, self.out, self.cpus, self.k = ray, out, cpus, k
        self.attempts = 1 + retries
        self.emit, self.result, self.stop, self.grace = emit, result, stop, grace
        self.train_remote = ray.remote(num_cpus=cpus, max_retries=0)(train_fn)
        self.eval_remote = ray.remote(num_cpus=cpus, max_retries=0)(eval_fn)
        self.total = len(jobs)
        self.waiting = list(jobs)
        self.running: dict[Any, Job] = {}
        self.done: set[str] = set()
        self.ended = 0
        self.cancel_deadline: float | None = None

    def event(self, kind: str, job: Job | None, message: str = "", res=None) -> None:
        self.emit(GridEvent(kind, job.key if job else "", message, job.attempts if job else 0,
                            self.attempts, self.ended, self.total, len(self.running), res))

    def run(self) -> None:
        try:
            while self.waiting or self.running:
                if self.stop.requested and self.cancel_deadline is None:
                    self.cancel_all()
                while self.cancel_deadline is None and len(self.running) < self.k:
                    # One job per run folder at a time: each trial holds its folder.
                    busy = {j.run.rel_dir for j in self.running.values()}
                    job = pick_next(self.waiting, self.done, busy)
                    if job is None:
                        break
                    self.waiting.remove(job)
                    self.submit(job)
                if not self.running:
                    break  # what is left waits for trainings that failed (reported)
                ready, _ = self.ray.wait(list(self.running), num_returns=1, timeout=0.5)
                for ref in ready:
                    self.collect(ref, self.running.pop(ref))
                if (self.cancel_deadline is not None and self.running
                        and time.monotonic() > self.cancel_deadline):
                    self.kill_all()
        except KeyboardInterrupt:  # a second signal: stop waiting for the trials to save
            for job in self.running.values():
                self.result.stopped.append(job.key)
                self.event("stopped", job, "not saved: gave up waiting")
            self.running.clear()

    def submit(self, job: Job) -> None:
        job.attempts += 1
        try:
            # Asked here as well as in the trial: a folder in use is refused without
            # starting a task for it. A retry first gives its own crashed attempt time to
            # end (runlock.wait_free; with no wait it is check_free).
            wait_free(job.run.run_dir(self.out),
                      RETRY_LOCK_WAIT_S if job.attempts > 1 else 0.0)
        except RunLocked as exc:
            self.refuse(job, exc)
            return
        d = str(job.run.run_dir(self.out).resolve())
        if job.kind == "train":
            ref = self.train_remote.remote(job.run.config.to_dict(), d, self.cpus)
        else:
            ref = self.eval_remote.remote(d, job.spec.to_dict(), self.cpus)
        self.running[ref] = job
        what = job.note
        if job.attempts > 1:
            what = f"attempt {job.attempts} of {self.attempts}"
            if job.kind == "train":
                rs = run_status(job.run, self.out)
                what += (f", resumes from step {rs.steps}" if rs.checkpoint is not None
                         else ", starts again: no checkpoint yet")
        self.event("start", job, what)

    def collect(self, ref, job: Job) -> None:
        """A task ended: book its result, or retry it, or report it failed."""
        stopping = self.cancel_deadline is not None
        try:
            res = self.ray.get(ref)
            if job.kind == "train" and res.get("interrupted") and not stopping:
                raise RuntimeError(f"training stopped early at step {res['num_timesteps']} "
                                   "(an env worker broke?)")
        except Exception as exc:  # noqa: BLE001 - any failure of the trial is retried
            locked = _locked(exc)
            if stopping:
                self.result.stopped.append(job.key)
                self.event("stopped", job, "stopped")
            elif locked is not None:
                self.refuse(job, locked)
            else:
                self.failure(job, exc)
            return
        if stopping and job.kind == "train" and res.get("interrupted"):
            self.result.stopped.append(job.key)
            self.result.stopped_results.append(res)
            self.event("stopped", job, f"saved a checkpoint at step {res['num_timesteps']}",
                       res)
            return
        self.ended += 1
        self.done.add(job.key)
        if job.kind == "train":
            self.result.trained.append(job.key)
            self.result.train_results.append(res)
        else:
            self.result.evaluated.append(job.key)
        self.event("finish", job, "", res)

    def refuse(self, job: Job, exc: RunLocked) -> None:
        """Its run folder is another process's: not retried (that process may run for
        hours); the job's evaluations are not run; the other jobs go on."""
        self.ended += 1
        self.result.refused.append((job.key, str(exc)))
        self.event("refused", job, str(exc))
        if job.kind == "train":
            self.drop_after(job, "its run folder is in use by another process")

    def drop_after(self, job: Job, why: str) -> None:
        for j in [j for j in self.waiting if j.after == job.key]:
            self.waiting.remove(j)
            self.ended += 1
            self.result.not_run.append(j.key)
            self.event("not_run", j, why)

    def failure(self, job: Job, exc: BaseException) -> None:
        path = _log_error(job.run.run_dir(self.out), job, exc)
        if job.attempts < self.attempts:
            self.result.retries += 1
            self.waiting.append(job)
            self.event("retry", job, _one_line(exc))
            return
        self.ended += 1
        self.result.failed.append((job.key, _one_line(exc)))
        self.event("failed", job, f"{_one_line(exc)}; details in {path}")
        if job.kind == "train":
            self.drop_after(job, "its training failed")

    def cancel_all(self) -> None:
        """After a signal: start nothing more; ask the running trials to stop (a SIGINT in
        the worker, on which ``train()`` saves at the next rollout boundary and returns)."""
        self.cancel_deadline = time.monotonic() + self.grace
        self.event("stopping", None, f"{len(self.running)} running trial(s) stop at their "
                                     f"next checkpoint (waiting up to {self.grace:.0f} s)")
        self.waiting.clear()
        for ref in self.running:
            self.ray.cancel(ref, force=False)

    def kill_all(self) -> None:
        for ref, job in self.running.items():
            self.ray.cancel(ref, force=True)
            self.result.stopped.append(job.key)
            self.event("stopped", job, "killed after the grace period; it resumes from its "
                                       "last periodic checkpoint")
        self.running.clear()
