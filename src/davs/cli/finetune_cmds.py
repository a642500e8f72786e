"""CLI command ``davs finetune``: PPO fine-tuning of a sim checkpoint on the rig.

Exit codes (as ``davs train`` and ``davs deploy``): 0 the episode budget was reached (on
``--resume`` of a run that had reached it: nothing to do, the rig is not opened), 2 bad
arguments, an unusable config or checkpoint, or no robot at a configured address (one line
on stderr), 1 halted by a safety stop (both arms stopped, a checkpoint saved), 130
interrupted by SIGINT/SIGTERM (both arms stopped, a checkpoint saved; ``--resume``; a signal
before the rig is open saves nothing: run the same command again). Each stop is one line on
stderr, without a traceback.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
from collections.abc import Callable
from typing import IO

from davs.cli.args import add_verbose, fail, int_at_least, int_between, out_dir, setup_logging

#: what the operator is asked before each episode (``--reset operator``)
PROMPT = "reset the bag, then press Enter"


def confirm_from_stream(stream: IO[str], out: IO[str] | None = None,
                        prompt: str = PROMPT) -> Callable[[float], bool]:
    """The operator's confirmation read from ``stream``: ``prompt`` is printed to ``out``
    once per reset, then each call waits at most ``timeout_s`` for a line (with
    ``select`` where the stream is a file descriptor, so the caller can keep the arms'
    watchdogs alive meanwhile; an in-memory stream is read at once). The end of the input
    raises :class:`~davs.real.safety.SafetyStop` (nobody is there to confirm)."""
    out = sys.stdout if out is None else out
    state = {"asked": False}
    try:
        fd: int | None = stream.fileno()
    except (AttributeError, OSError, io.UnsupportedOperation):
        fd = None

    def confirm(timeout_s: float) -> bool:
        if not state["asked"]:
            print(PROMPT if prompt is None else prompt, file=out, flush=True)
            state["asked"] = True
        if fd is not None:
            import select

            ready, _, _ = select.select([stream], [], [], timeout_s)
            if not ready:
                return False
        if not stream.readline():
            from davs.real.safety import SafetyStop

            raise SafetyStop("the operator's input closed while waiting for a reset")
        state["asked"] = False
        return True

    return confirm


def _finetune(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    if not args.resume and not args.checkpoint:
        return fail(args, "give --checkpoint (or --resume an existing run)")
    if args.resume and not os.path.isfile(os.path.join(args.out, "config.json")):
        if not args.checkpoint:
            return fail(args, f"--resume: {args.out} holds no run; give --checkpoint to start one")
    # Held since the CLI's first line (davs.cli.main): a SIGINT or SIGTERM while torch and
    # SB3 import stops the command here, as one line; finetune() takes the flag over.
    early = args.early_stop
    import torch

    torch.set_num_threads(1)
    from davs.experiments.checkpoint import CheckpointError
    from davs.real.config import ConfigError, load_config
    from davs.real.finetune import finetune
    from davs.real.interfaces import DeviceUnavailable
    from davs.real.safety import Interrupted, SafetyStop

    if early.requested:
        print(f"interrupted: signal {early.signal} before fine-tuning started; nothing moved "
              "and nothing was written", file=sys.stderr)
        return 130

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        return fail(args, str(exc))

    def need_terminal() -> None:
        if not sys.stdin.isatty():
            raise ValueError("the operator reset on the ur backend needs an operator at a "
                             "terminal (stdin is not a terminal); use --reset scripted or "
                             "the sim backend")

    def show(k: int, st: dict) -> None:
        print(f"episode {k:5d}  success {int(st['success'])}  length {st['length']:3d}  "
              f"return {st['return']:9.1f}  DAVS fallback {st.get('davs_fallback', 0)} held "
              f"{st.get('davs_held', 0)} prior {st.get('davs_prior', 0)}"
              + (f"  failure: {st['sim_failure']}" if st.get("sim_failure") else ""),
              flush=True)

    try:
        res = finetune(args.checkpoint, args.out, backend=args.backend, config=cfg,
                       episodes=args.episodes, n_steps=args.n_steps, reset=args.reset,
                       resume=args.resume, seed=args.seed, soi_source=args.soi_source,
                       confirm=confirm_from_stream(sys.stdin), operator_check=need_terminal,
                       on_episode=show if args.verbose else None)
    except DeviceUnavailable as exc:
        return fail(args, str(exc))
    except (ValueError, CheckpointError) as exc:
        return fail(args, str(exc))
    except Interrupted as exc:  # a signal before the first move: the run folder is as it was
        print(f"interrupted: {exc}; run the same command to start again", file=sys.stderr)
        return 130
    except SafetyStop as exc:  # the rig refused to open; both arms were stopped
        print(f"halted: {exc}", file=sys.stderr)
        return 1
    t = res.train
    if res.nothing_to_do:
        print(f"nothing to do: {args.out} has finished {res.episodes} episode(s) of its budget "
              f"of {res.config.episodes} (give a larger --episodes to go on); the rig was not "
              f"opened")
        return 0
    print(f"fine-tuned {res.config.source} on backend {res.config.backend} "
          f"({res.config.reset} reset): {res.episodes} episodes, {t.num_timesteps} steps "
          f"({t.session_steps} this session, {t.wall_seconds:.1f} s)")
    dv = res.davs_steps
    if res.method == "davs":
        print(f"DAVS steps this session: fallback {dv['fallback']}, held {dv['held']}, "
              f"prior {dv['prior']}")
    print(f"checkpoint: {t.final_checkpoint}")
    print(f"TensorBoard: tensorboard --logdir {os.path.join(args.out, 'tb')}")
    if res.stopped is not None:
        print(f"{'interrupted' if res.stopped == 'signal' else 'halted'}: {res.reason}; "
              f"both arms were stopped and a checkpoint saved; continue with --resume",
              file=sys.stderr)
        return 130 if res.stopped == "signal" else 1
    return 0


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    from davs.experiments.config import MAX_SEED
    from davs.real.config import BACKENDS, EXAMPLE_CONFIG, SOI_SOURCES
    from davs.real.finetune_config import DEFAULT_N_STEPS, RESETS, FinetuneConfig

    d = FinetuneConfig(source="", source_num_timesteps=0)
    f = sub.add_parser("finetune", help="PPO fine-tuning of a sim checkpoint on the rig "
                                        "(or its sim backend)")
    f.add_argument("--checkpoint", help="run dir, checkpoint dir or model.zip to fine-tune")
    f.add_argument("--backend", choices=BACKENDS, default=None,
                   help=f"default {d.backend} (with --resume: the run's)")
    f.add_argument("--config", default=None, metavar="FILE.toml",
                   help=f"rig config (default: the shipped {EXAMPLE_CONFIG.name})")
    f.add_argument("--episodes", type=int_at_least(1), default=d.episodes,
                   help="episode budget: stop at the first PPO rollout boundary at which "
                        "the run has finished at least this many episodes")
    f.add_argument("--n-steps", type=int_at_least(2), default=None,
                   help=f"PPO steps per update (default {DEFAULT_N_STEPS}; with --resume: "
                        f"the run's)")
    f.add_argument("--reset", choices=RESETS, default=None,
                   help="between episodes: the backend's own reset, or the operator's "
                        "(Enter on stdin); default scripted on sim, operator on ur")
    f.add_argument("--seed", type=int_between(0, MAX_SEED), default=None,
                   help="training seed (default: the checkpoint's)")
    f.add_argument("--soi-source", choices=SOI_SOURCES, default=None,
                   help="where the SOI is seen (default: the config's soi_source)")
    f.add_argument("--out", type=out_dir, required=True, help="run folder")
    f.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    add_verbose(f)
    f.set_defaults(func=_finetune, holds_early_stop=True)
