"""CLI commands of the learning agents: ``davs train``, ``evaluate``, ``report``, ``record``.

Exit codes: 0 success, 1 (``report``) no evaluation found under ``--runs`` (one line says
where it looked; nothing is written), 2 bad arguments, an unusable checkpoint or
(``train``) a run folder in use by another process (with a one-line message on stderr, no
traceback), 4 an output that
could not be written (a full disk: one line names the file; ``evaluate`` prints its summary
first), 130 training interrupted (a checkpoint was saved; ``--resume``) or, for ``train``,
stopped by a signal before training started (nothing was written); for the other commands
Ctrl-C (:func:`davs.cli.main`).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from davs.cli.args import (
    WRITE_FAILED,
    add_bag_mesh,
    add_verbose,
    fail,
    int_at_least,
    int_between,
    out_dir,
    out_file,
    setup_logging,
    summary_first,
    write_failure,
)
from davs.env_specs import ALL_ENV_IDS, ENV_IDS
from davs.envs.config import ALLOWED


def _print_throughput(res) -> None:
    print(f"steps this session : {res.session_steps} (model now at {res.num_timesteps})")
    print(f"wall time          : {res.wall_seconds:.1f} s")
    print(f"throughput         : {res.steps_per_second:.1f} env steps/s (PPO updates included)")
    if res.session_steps:
        tot = res.rollout_seconds + res.update_seconds
        print(f"learner split      : rollouts {res.rollout_seconds:.1f} s, PPO updates "
              f"{res.update_seconds:.1f} s ({100 * res.update_seconds / max(tot, 1e-9):.0f} %)")
    ts = res.time_split()
    if "step" in ts:
        print(
            "per env step (ms, per worker): "
            f"step {ts['step']:.2f} [physics {ts['physics']:.2f}, render {ts['render']:.2f}, "
            f"perception {ts['perception']:.2f}, DAVS {ts['davs']:.2f}], "
            f"reset (amortised) {ts['reset']:.2f}"
        )
        print("  (physics/render/perception include the resets' settling; DAVS includes the "
              "action mapping)")


#: the run's settings that ``davs train --resume`` may not change: flag, where the run keeps
#: it (the budget, the workers and the checkpoint interval may change, as the grid's
#: extensions do)
_RUN_FLAGS = {
    "--env": lambda c: c.env_id,
    "--camera-birth": lambda c: c.env.camera_birth,
    "--ee-birth": lambda c: c.env.ee_birth,
    "--dynamics": lambda c: c.env.dynamics,
    "--shape": lambda c: c.env.shape,
    "--image-size": lambda c: c.env.image_size,
    "--bag-mesh": lambda c: c.env.bag_mesh,
    "--method": lambda c: c.method,
    "--omega": lambda c: c.omega,
    "--seed": lambda c: c.seed,
    "--n-steps": lambda c: c.ppo.n_steps,
}


def _given(args: argparse.Namespace, flag: str):
    """The value of ``flag`` on the command line (None: not given; every run setting of
    ``davs train`` defaults to None so that a resume can tell)."""
    return getattr(args, flag[2:].replace("-", "_"))


def _saved_run(out: str):
    """The config of the run in ``out``: its ``config.json``, else its newest checkpoint's
    (``meta.json`` holds the config it trained with); None without either."""
    from davs.experiments.checkpoint import find_latest
    from davs.experiments.train import read_config

    if os.path.exists(os.path.join(out, "config.json")):
        return read_config(out), os.path.join(out, "config.json")
    latest = find_latest(out) if os.path.isdir(out) else None
    if latest is None:
        return None, None
    return latest.config, str(latest.path / "meta.json")


def _resumed_config(args: argparse.Namespace, saved, source: str):
    """The saved run's config with the budget, workers and interval given again; a run
    setting given with another value than the run's is refused (ValueError)."""
    from math import isclose

    diff = []
    for flag, get in _RUN_FLAGS.items():
        v, have = _given(args, flag), get(saved)
        if v is None or (flag == "--omega" and saved.method != "davs"):
            continue  # omega means nothing to the other methods, as on a new run
        same = (isclose(float(v), float(have)) if flag == "--omega" else
                os.path.realpath(v) == os.path.realpath(have) if flag == "--bag-mesh" and have
                else v == have)
        if not same:
            diff.append(f"{flag} {v} (the run's: {have})")
    if diff:
        raise ValueError(f"--resume: {', '.join(diff)} differ from {source}; a resume may "
                         f"change --steps, --n-envs and --checkpoint-minutes only")
    given = {"n_envs": args.n_envs, "checkpoint_minutes": args.checkpoint_minutes,
             "total_steps": args.steps}
    return saved.replace(**{k: v for k, v in given.items() if v is not None})


def _new_config(args: argparse.Namespace):
    """A new run's config from the command line and the defaults."""
    from davs.envs.config import CubeBagConfig
    from davs.experiments.config import PPOConfig, TrainConfig

    d, env_id = CubeBagConfig(), args.env or ENV_IDS[0]
    env_kwargs = {k: getattr(args, k) if getattr(args, k) is not None else getattr(d, k)
                  for k in ("camera_birth", "ee_birth", "dynamics", "shape", "image_size",
                            "bag_mesh")}
    given = {"total_steps": args.steps, "n_envs": args.n_envs,
             "checkpoint_minutes": args.checkpoint_minutes}
    given = {k: v for k, v in given.items() if v is not None}
    ppo = PPOConfig()
    if args.n_steps:
        n_envs = given.get("n_envs", TrainConfig().n_envs)
        ppo = PPOConfig(n_steps=args.n_steps,
                        batch_size=min(ppo.batch_size, args.n_steps * n_envs))
    return TrainConfig(
        env_id=env_id,
        env=CubeBagConfig.for_env(env_id, **env_kwargs),
        method=args.method or TrainConfig().method,
        omega=args.omega if args.omega is not None else TrainConfig().omega,
        seed=args.seed if args.seed is not None else 0,
        ppo=ppo,
        **given,
    )


def _train(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    # Held since the CLI's first line (davs.cli.main): a SIGTERM or Ctrl-C while torch and
    # SB3 import (the first seconds) stops the command here, before any work.
    early = args.early_stop
    import torch

    torch.set_num_threads(1)
    from davs.experiments.checkpoint import CheckpointError, find_latest
    from davs.experiments.runlock import RunLock, RunLocked
    from davs.experiments.train import _refuse_finetune_run, check_init_from, train

    try:
        if args.resume:  # before the line that says training starts, as finetune refuses
            _refuse_finetune_run(Path(args.out))
        saved, source = _saved_run(args.out) if args.resume else (None, None)
        cfg = _new_config(args) if saved is None else _resumed_config(args, saved, source)
        if args.init_from is not None:  # before the run folder and the workers
            check_init_from(cfg, args.init_from)
        if early.requested:
            print(f"davs train: stopped by signal {early.signal} before training started; "
                  "nothing was written", file=sys.stderr)
            return 130
        if source is not None and source.endswith("meta.json"):
            print(f"{args.out} has no config.json: resuming with the settings of {source}")
        # Held here already (train() holds it again): a run folder in use is refused before
        # the line that says training starts.
        with RunLock(args.out, "davs train"):
            if args.resume:
                # A resume with the budget met trains nothing; left to train(), it would
                # still rewrite final/ and add a checkpoint and a 0-step release entry.
                latest = find_latest(args.out)
                if latest is not None and latest.num_timesteps >= cfg.total_steps:
                    print(f"nothing to do: {args.out} has trained {latest.num_timesteps} "
                          f"steps of its budget of {cfg.total_steps} ({latest.path.name}); "
                          "a larger --steps continues it")
                    return 0
            print(f"training {cfg.method}" + (f" (omega={cfg.omega:g})"
                                              if cfg.omega is not None else "")
                  + f" on {cfg.env_id} [{cfg.env.camera_birth} camera, {cfg.env.ee_birth} "
                  f"EE, {cfg.env.dynamics} dynamics, {cfg.env.shape} shape] seed {cfg.seed} "
                  f"for {cfg.total_steps} steps with {cfg.n_envs} worker(s) -> {args.out}")
            res = train(cfg, args.out, resume=args.resume, init_from=args.init_from,
                        progress=not args.no_progress)
    except (ValueError, CheckpointError, RunLocked) as exc:
        return fail(args, str(exc))
    _print_throughput(res)
    print(f"checkpoint: {res.final_checkpoint}")
    print(f"TensorBoard: tensorboard --logdir {os.path.join(args.out, 'tb')}")
    if res.interrupted:
        print("interrupted: continue with --resume")
        return 130
    return 0


def _policy_prelude(args: argparse.Namespace) -> dict | None:
    """Shared start of ``evaluate`` and ``record``: logging, one torch thread for a
    checkpoint's policy, the env overrides; None if the policy source is ambiguous."""
    setup_logging(args.verbose)
    if (args.checkpoint is None) == (args.policy is None):
        return None
    if args.checkpoint is not None:  # a scripted policy needs no torch (some 2 s to import)
        import torch

        torch.set_num_threads(1)
    return {"camera_birth": args.camera_birth, "ee_birth": args.ee_birth,
            "dynamics": args.dynamics, "shape": args.shape, "bag_mesh": args.bag_mesh}


def _evaluate(args: argparse.Namespace) -> int:
    from davs.experiments.checkpoint import CheckpointError
    from davs.experiments.evaluate import evaluate, same_file

    if args.out and args.trace and same_file(args.out, args.trace):
        return fail(args, f"--out and --trace name the same file {args.out}: the JSON would "
                          "overwrite the trace")
    overrides = _policy_prelude(args)
    if overrides is None:
        return fail(args, "give exactly one of --checkpoint or --policy")

    def show(ep) -> None:
        if args.verbose:
            print(f"seed {ep.seed:5d}  success {int(ep.success)}  length {ep.length:3d}  "
                  f"reward {ep.reward:9.1f}" + (f"  failure: {ep.sim_failure}"
                                                if ep.sim_failure else ""))

    def show_result(res: dict) -> None:  # before the writes: a full disk loses no summary
        m, s = res["meta"], res["summary"]
        lo, hi = s["success_rate_ci95"]
        print(f"{m['method']} on {m['env_id']} [{m['camera_birth']} camera, {m['ee_birth']} "
              f"EE, {m['dynamics']} dynamics, {m['shape']} shape], seeds {m['seed_start']}.."
              f"{m['seed_start'] + m['episodes'] - 1}")
        print(f"  success rate {100 * s['success_rate']:.1f} % (95 % CI {100 * lo:.1f}-"
              f"{100 * hi:.1f}), mean length {s['mean_length']:.1f}, mean reward "
              f"{s['mean_reward']:.1f}, sim failures {s['sim_failures']}")
        if "behaviour" in res:
            b = res["behaviour"]
            print("  behaviour (mean ± std over episodes): " + "; ".join(
                f"{k} {v['mean']:.3g} ± {v['std']:.2g}" if isinstance(v, dict) else f"{k} {v}"
                for k, v in b.items() if k != "episodes"))

    try:
        res, write_error = summary_first(lambda on_result: evaluate(
            args.checkpoint, policy=args.policy, env_id=args.env, episodes=args.episodes,
            seed_start=args.seed_start, overrides=overrides, out=args.out, on_episode=show,
            trace=args.trace, on_result=on_result), show_result)
    except (ValueError, CheckpointError) as exc:
        return fail(args, str(exc))
    # The trace failed alone when its error names it: the JSON was written after it.
    if args.trace and "trace" in res["meta"]:
        print(f"wrote {args.trace}")
    if args.out and (write_error is None or Path(write_error.filename) != Path(args.out)):
        print(f"wrote {args.out}")
    print(json.dumps(res["summary"]))
    if write_error is not None:
        return fail(args, str(write_error), WRITE_FAILED)
    return 0


def _report(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    from davs.experiments.report import NoEvaluations, build_report

    try:
        res = build_report(args.runs, args.out, smooth=args.smooth,
                           finished_only=args.finished_only, probes=args.probe,
                           compare=args.compare)
    except NoEvaluations as exc:  # found nothing to report: nothing written
        return fail(args, str(exc), 1)
    except (ValueError, OSError) as exc:
        # ValueError: a malformed input file, named in the message; OSError: one that cannot
        # be read (2), or --out that cannot be written (the old report is then left whole;
        # a full or read-only disk is the command line's "could not write", 4).
        line = write_failure(exc)
        return fail(args, line or str(exc), 2 if line is None else WRITE_FAILED)
    for kind, path in res.items():
        print(f"wrote {kind}: {path}")
    return 0


def _record(args: argparse.Namespace) -> int:
    from davs.experiments.checkpoint import CheckpointError
    from davs.experiments.record import record_episode

    overrides = _policy_prelude(args)
    if overrides is None:
        return fail(args, "give exactly one of --checkpoint or --policy")
    try:
        res = record_episode(args.checkpoint, policy=args.policy, env_id=args.env,
                             seed=args.seed, out_dir=args.out, overrides=overrides,
                             davs_view=args.davs_view, frames=args.frames, size=args.size)
    except (ValueError, CheckpointError) as exc:
        return fail(args, str(exc))
    ep = res["episode"]
    print(f"seed {ep['seed']}: success {int(ep['success'])}, length {ep['length']}, "
          f"reward {ep['reward']:.1f}")
    for kind, path in res["files"].items():
        print(f"wrote {kind}: {path}")
    return 0


def _add_env_options(p: argparse.ArgumentParser, default_help: bool = False) -> None:
    """The env's string options (default None: the checkpoint's, or for ``train`` the
    run's on a resume and ``CubeBagConfig``'s otherwise, said in the help); choices from
    ``CubeBagConfig``."""
    from davs.envs.config import CubeBagConfig

    defaults = CubeBagConfig()
    for key in ("camera_birth", "ee_birth", "dynamics", "shape"):
        p.add_argument("--" + key.replace("_", "-"), choices=ALLOWED[key], default=None,
                       help=(f"default {getattr(defaults, key)} (with --resume: the run's)"
                             if default_help else None))
    add_bag_mesh(p)


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    from davs.envs.config import CubeBagConfig
    from davs.experiments.config import (
        MAX_EPISODES,
        MAX_N_ENVS,
        MAX_SEED,
        METHODS,
        SCRIPTED_POLICIES,
        PPOConfig,
        TrainConfig,
    )

    # The run's settings default to None, so that --resume refuses only those given with
    # another value than the run's (davs.cli.rl_cmds._resumed_config).
    t = sub.add_parser("train", help="train a method with PPO (checkpoints, TensorBoard, CSV)")
    t.add_argument("--env", default=None, choices=ALL_ENV_IDS,
                   help=f"default {ENV_IDS[0]} (with --resume: the run's)")
    _add_env_options(t, default_help=True)
    t.add_argument("--method", default=None, choices=METHODS,
                   help=f"default {TrainConfig().method} (with --resume: the run's)")
    t.add_argument("--omega", type=float, default=None,
                   help=f"DAVS sector parameter in [0, 1] (default {TrainConfig().omega:g}; "
                        f"with --resume: the run's)")
    t.add_argument("--steps", type=int_at_least(1), default=None,
                   help=f"total env-step budget (default {TrainConfig().total_steps}; with "
                        f"--resume: the saved one)")
    t.add_argument("--seed", type=int_between(0, MAX_SEED), default=None,
                   help="training seed (default 0; with --resume: the run's)")
    t.add_argument("--out", type=out_dir, required=True, help="run folder")
    t.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    t.add_argument("--init-from", help="checkpoint whose policy initialises this run")
    t.add_argument("--n-envs", type=int_between(1, MAX_N_ENVS), default=None,
                   help=f"env worker processes (default {TrainConfig().n_envs}; with --resume: "
                        f"the saved number)")
    t.add_argument("--checkpoint-minutes", type=float, default=None,
                   help=f"minutes between checkpoints (default "
                        f"{TrainConfig().checkpoint_minutes:g}; with --resume: the saved value)")
    t.add_argument("--image-size", type=int, default=None,
                   help=f"side of the square images (px; default {CubeBagConfig().image_size}; "
                        f"with --resume: the run's)")
    t.add_argument("--n-steps", type=int_at_least(1), default=None,
                   help=f"PPO rollout length per worker (default {PPOConfig().n_steps}; with "
                        f"--resume: the run's)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_verbose(t)
    t.set_defaults(func=_train, holds_early_stop=True)

    e = sub.add_parser("evaluate", help="evaluate a checkpoint or scripted policy on fixed "
                                        "scenes")
    e.add_argument("--checkpoint", help="run dir, checkpoint dir or model.zip")
    e.add_argument("--policy", choices=SCRIPTED_POLICIES, help="scripted policy instead")
    e.add_argument("--env", choices=ALL_ENV_IDS, default=None,
                   help=f"env id (default: the checkpoint's; {ENV_IDS[0]} for --policy)")
    e.add_argument("--episodes", type=int_between(1, MAX_EPISODES), default=100)
    e.add_argument("--seed-start", "--seed", dest="seed_start", type=int_at_least(0), default=0,
                   help="first scene seed")
    _add_env_options(e)
    e.add_argument("--out", type=out_file, help="JSON file for per-episode rows and summary")
    e.add_argument("--trace", type=out_file, metavar="FILE.npz",
                   help="also write every step's camera pose, EE offset and visibilities "
                        "(numpy .npz) and print a behaviour summary")
    add_verbose(e)
    e.set_defaults(func=_evaluate)

    r = sub.add_parser("report", help="Markdown tables and learning curves from runs")
    r.add_argument("--runs", required=True, help="directory searched for eval JSONs and runs")
    r.add_argument("--out", type=out_dir, required=True, help="output folder")
    r.add_argument("--smooth", type=int_at_least(1), default=50,
                   help="episodes in the smoothing window")
    r.add_argument("--finished-only", action="store_true",
                   help="leave out the runs still training (a partial grid's curves)")
    r.add_argument("--probe", action="append", default=[], metavar="FILE",
                   help="a probe JSON (davs probe-task --out) with T6 by birth cell, shown "
                        "beside each cell of its env's task; repeatable, one per task")
    r.add_argument("--compare", metavar="DIR", default=None,
                   help="a second runs folder (another budget): compare.md sets the groups "
                        "found in both side by side")
    add_verbose(r)
    r.set_defaults(func=_report)

    c = sub.add_parser("record", help="video and filmstrip of one episode")
    c.add_argument("--checkpoint", help="run dir, checkpoint dir or model.zip")
    c.add_argument("--policy", choices=SCRIPTED_POLICIES, help="scripted policy instead")
    c.add_argument("--env", choices=ALL_ENV_IDS, default=None)
    c.add_argument("--seed", type=int_at_least(0), default=0, help="scene seed")
    _add_env_options(c)
    c.add_argument("--out", type=out_dir, required=True, help="output folder")
    c.add_argument("--davs-view", action="store_true", help="add the DAVS 3-D view per frame")
    c.add_argument("--frames", type=int_at_least(1), default=6, help="filmstrip frames")
    c.add_argument("--size", type=int_at_least(16), default=480,
                   help="side of each view in the video and filmstrip (px)")
    add_verbose(c)
    c.set_defaults(func=_record)


logging.getLogger("davs").addHandler(logging.NullHandler())
