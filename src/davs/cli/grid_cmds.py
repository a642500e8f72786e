"""``davs grid``: a plan's training runs and evaluations on Ray, resumable; ``--status``.

``--only KEY`` (repeatable) keeps the runs whose key ``<cell>/<run>_seed<k>`` starts with
KEY, with their evaluations (:func:`davs.experiments.plan.select_keys`), for the grid and for
``--status`` alike.

Exit codes: 0 everything done, 1 some trials failed after their retries (the others ran),
2 bad input (plan, a KEY that selects no run, output folder, address, a conflict in the
folder, no Ray) with a one-line message, or, once the other trials ran, a run folder that
another process holds (its trials refused, one line naming that process's host and PID),
130 stopped by a signal (running trials saved a checkpoint; run the same command to
continue). A stop outranks a failure, and a failure a refusal.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time
from pathlib import Path

from davs.cli.args import add_verbose, fail, int_at_least, out_dir, setup_logging

STATE_LABEL = {"finished": "finished", "unfinished": "unfinished", "pending": "not started",
               "conflict": "CONFLICT"}


def address(text: str) -> str:
    """``auto``, ``HOST:PORT`` or ``ray://HOST:PORT`` (checked, not connected to)."""
    if text == "auto":
        return text
    m = re.fullmatch(r"(ray://)?(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9.-]+):(\d+)", text)
    if not m or not 1 <= int(m.group(3)) <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not 'auto', HOST:PORT or "
                                         "ray://HOST:PORT")
    return text


def _show(p: Path) -> str:
    """``p`` relative to the working folder when it lies under it."""
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def _only(keys) -> str:
    """How a header line names a selection: `` (--only a, b)``, or nothing."""
    return f" (--only {', '.join(keys)})" if keys else ""


def _print_status(st) -> None:
    where = f"plan {st.plan.path}, " if st.plan is not None else ""
    print(f"{where}output {_show(st.out)}{_only(st.only)}")
    print(f"runs: {st.count('finished')} finished, {st.count('unfinished')} unfinished, "
          f"{st.count('pending')} not started, {st.count('conflict')} conflict(s)")
    print(f"evaluations: {st.count('finished', True)} finished, {st.count('stale', True)} "
          f"stale, {st.count('pending', True)} to run, {st.count('conflict', True)} "
          f"conflict(s)")
    width = max([len(rs.run.key) for rs in st.runs] or [10])
    for rs in st.runs:
        evs = st.evals_of(rs.run)
        n_done = sum(e.state == "finished" for e in evs)
        line = (f"  {STATE_LABEL[rs.state]:<11}  {rs.run.key:<{width}}  "
                f"{rs.steps:>7}/{rs.budget} steps  evals {n_done}/{len(evs)}")
        if rs.state in ("unfinished", "conflict") and rs.detail:
            line += f"  ({rs.detail})"
        if rs.holder is not None:
            line += f"  [in use by {rs.holder}]"
        print(line)
        for e in evs:
            if e.state == "finished":
                s = e.summary
                print(f"      {e.spec.file}: success {100 * s['success_rate']:.1f} %, mean "
                      f"length {s['mean_length']:.1f}")
            elif e.state in ("stale", "conflict") or (e.state == "pending"
                                                      and e.detail.startswith("unreadable")):
                print(f"      {e.spec.file}: {e.state}: {e.detail}")
    if not st.runs:
        print("  (no runs)")
    files = st.files_to_commit()
    print("files to commit so that a fresh clone can resume (git add -f: checkpoints/ is "
          "git-ignored):" if files else "files to commit: none yet")
    for p in files:
        print(_show(p) + ("/" if p.is_dir() else ""))


class _Printer:
    """One line per trial start and end (stdout) under an overall progress bar (stderr)."""

    def __init__(self, total: int, progress: bool) -> None:
        from tqdm import tqdm

        self.tqdm = tqdm
        self.bar = tqdm(total=total, unit="trial", desc="grid", dynamic_ncols=True,
                        disable=not progress or os.environ.get("DAVS_NO_PROGRESS") == "1",
                        file=sys.stderr)

    def line(self, text: str) -> None:
        self.tqdm.write(f"[{time.strftime('%H:%M:%S')}] {text}", file=sys.stdout)
        sys.stdout.flush()

    def __call__(self, e) -> None:
        if e.kind == "ray":
            self.line(f"Ray: {e.message}")
        elif e.kind == "start":
            self.line(f"start   {e.job} ({e.message})")
        elif e.kind == "finish":
            r = e.result or {}
            if e.job.startswith("train"):
                sps = r.get("steps_per_second", math.nan)
                msg = (f"{r.get('session_steps', 0)} steps in {r.get('wall_seconds', 0):.1f} s "
                       f"({sps:.1f} env steps/s), now at {r.get('num_timesteps')}")
            else:
                s = r.get("summary", {})
                msg = (f"success {100 * s.get('success_rate', math.nan):.1f} %, mean length "
                       f"{s.get('mean_length', math.nan):.1f} ({s.get('episodes')} episodes, "
                       f"{r.get('wall_seconds', 0):.1f} s)")
            msg += f" on {r.get('node', '?')}"
            if r.get("took_over"):
                msg += f"; took over the lock of {r['took_over']}, which is gone"
            self.line(f"finish  {e.job}: {msg}")
        elif e.kind == "retry":
            self.line(f"retry   {e.job} (attempt {e.attempt} of {e.attempts} failed: "
                      f"{e.message})")
        elif e.kind == "failed":
            self.line(f"FAILED  {e.job} after {e.attempt} attempt(s): {e.message}")
        elif e.kind == "refused":
            self.line(f"REFUSED {e.job}: {e.message}")
        elif e.kind == "not_run":
            self.line(f"not run {e.job}: {e.message}")
        elif e.kind in ("stopping", "stopped"):
            self.line(f"{e.kind:<7} {e.job + ': ' if e.job else ''}{e.message}")
        if e.kind in ("finish", "failed", "refused", "not_run"):
            self.bar.update(1)
        self.bar.set_postfix(running=e.running, refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def _grid(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    from davs.experiments.grid import (
        GridError,
        end_orphans,
        grid_status,
        run_grid,
        scan_status,
    )
    from davs.experiments.plan import PlanError, load_plan

    try:
        plan = load_plan(args.plan) if args.plan else None
    except PlanError as exc:
        return fail(args, str(exc))
    if plan is not None and args.only:
        try:
            plan = plan.select(args.only)
        except PlanError as exc:
            return fail(args, f"--only: {exc}")
    left = end_orphans()  # a grid killed with SIGKILL leaves two Ray agents behind
    if left:
        print(f"ended {len(left)} process(es) that a killed davs grid left behind "
              f"(pids {', '.join(map(str, left))})")
    if args.status:
        given = [f for f, v in (("--address", args.address),
                                ("--cpus-per-trial", args.cpus_per_trial),
                                ("--max-concurrent", args.max_concurrent)) if v is not None]
        if given:
            return fail(args, f"--status takes --plan, --out and --only, not {given[0]}")
        try:
            st = grid_status(plan, args.out) if plan else scan_status(args.out, args.only or ())
        except GridError as exc:
            return fail(args, str(exc))
        except PlanError as exc:
            return fail(args, f"--only: {exc}")
        _print_status(st)
        return 0
    if plan is None:
        return fail(args, "give --plan PLAN.toml (or --status)")
    st = grid_status(plan, args.out)
    print(f"plan {plan.path}{_only(plan.only)}: {len(plan.runs)} runs, {plan.n_evaluations} "
          f"evaluations -> {_show(st.out)}")
    if st.conflicts:
        c = st.conflicts[0]
        return fail(args, f"{_show(c.path)} {c.detail}; move it away or change the plan"
                     + (f" ({len(st.conflicts) - 1} more: davs grid --status)"
                        if len(st.conflicts) > 1 else ""))
    resumed = [rs for rs in st.runs if rs.state == "unfinished" and rs.checkpoint is not None]
    restarted = [rs for rs in st.runs if rs.state == "unfinished" and rs.checkpoint is None]
    print(f"skipping {st.count('finished')} finished run(s) and {st.count('finished', True)} "
          f"finished evaluation(s); resuming {len(resumed)} unfinished run(s) from their last "
          f"checkpoint; starting {st.count('pending') + len(restarted)} run(s); "
          f"{st.count('pending', True) + st.count('stale', True)} evaluation(s) to run")
    for rs in resumed:
        print(f"  resume {rs.run.key} from step {rs.steps} ({_show(rs.checkpoint)})")
    for rs in st.runs:
        if rs.holder is not None:
            print(f"  in use: {rs.run.key} by {rs.holder}: refused unless it ends first")
    if st.nothing_to_do:
        print("nothing left to do: every run and evaluation of the "
              + ("selected runs" if plan.only else "plan") + " is finished")
        return 0
    if args.address is not None:
        print(f"joining the Ray cluster at {args.address}: {_show(st.out)} must be on storage "
              "that every node sees at the same path, and davs installed on every node")
    from davs.experiments.grid import todo

    printer = _Printer(len(todo(st)), progress=not args.no_progress)
    try:
        res = run_grid(st, address=args.address, cpus_per_trial=args.cpus_per_trial,
                       max_concurrent=args.max_concurrent, on_event=printer,
                       log_to_driver=args.verbose)
    except GridError as exc:
        printer.close()
        return fail(args, str(exc))
    except KeyboardInterrupt:  # a second signal before the trials started
        printer.close()
        print("stopped before the trials started; run the same command to continue")
        return 130
    printer.close()
    print(f"grid: {len(res.trained)} run(s) trained ({res.env_steps} env steps, "
          f"{res.steps_per_second_summed:.1f} env steps/s summed over trials), "
          f"{len(res.evaluated)} evaluation(s), {len(res.failed)} failed, "
          f"{len(res.refused)} refused, {len(res.not_run)} not run, {res.retries} retried; "
          f"wall time {res.wall_seconds:.1f} s")
    if res.stopped:
        print(f"stopped: {len(res.stopped)} trial(s) stopped; run the same command to continue")
        return 130
    for key, err in res.failed:
        print(f"failed: {key}: {err}")
    if res.failed:
        return 1
    if res.refused:
        key, msg = res.refused[0]
        more = len(res.refused) - 1
        return fail(args, f"{key} refused: {msg}"
                    + (f" ({more} more refused: see above)" if more else ""))
    return 1 if res.not_run else 0


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    g = sub.add_parser(
        "grid", help="run a plan's training runs and evaluations on Ray (resumable)",
        description="Run every training run of a plan and then its evaluations on Ray. The "
                    "same command continues after a crash or a kill; --status lists what is "
                    "done and the files to commit.")
    g.add_argument("--plan", help="plan file (plans/paper.toml, plans/smoke.toml)")
    g.add_argument("--out", type=out_dir, default="results",
                   help="output folder: <cell>/<run>_seed<k>/ (default results)")
    g.add_argument("--only", action="append", metavar="KEY",
                   help="only the runs whose key <cell>/<run>_seed<k> (as --status lists "
                        "them) starts with KEY, and their evaluations; a whole run key is "
                        "that run only; repeatable (clean_fixcam_fixee, "
                        "obst_randcam_randee/ppo_seed0); with --status too")
    g.add_argument("--status", action="store_true",
                   help="list finished and unfinished runs and the files to commit; starts "
                        "nothing (without --plan: the runs found under --out)")
    g.add_argument("--address", type=address, default=None,
                   help="join a Ray cluster (auto, HOST:PORT, ray://HOST:PORT); default: start "
                        "a local Ray sized to this machine")
    g.add_argument("--cpus-per-trial", type=int_at_least(1), default=None,
                   help="CPUs of each trial (default: the runs' n_envs)")
    g.add_argument("--max-concurrent", type=int_at_least(1), default=None,
                   help="trials at once (default: the cluster's CPUs // --cpus-per-trial)")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_verbose(g)
    g.set_defaults(func=_grid)
