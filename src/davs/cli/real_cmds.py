"""CLI command of the real robot: ``davs deploy``.

Exit codes: 0 done, 2 bad arguments, an unusable config or checkpoint, or no robot at a
configured address (one line on stderr naming it), 1 halted by a safety stop (both arms
stopped; the JSON so far is written), 4 the JSON could not be written (a full disk; the
summary is printed first, one line names the file; over a halt's 1 or 130, whose line is
printed too), 130 interrupted by SIGINT/SIGTERM (both arms stopped).
"""

from __future__ import annotations

import argparse
import json
import sys

from davs.cli.args import (
    WRITE_FAILED,
    add_verbose,
    fail,
    int_at_least,
    out_file,
    setup_logging,
    summary_first,
)


def _confirm_from_terminal() -> object:
    """The operator's scene confirmation: Enter on the terminal (polled, so that the arms'
    watchdogs are kicked while waiting)."""
    import select

    asked = {"shown": False}

    def confirm(timeout_s: float) -> bool:
        if not asked["shown"]:
            print("set up the bag (cube inside, handle in the actor's gripper) and press Enter",
                  flush=True)
            asked["shown"] = True
        ready, _, _ = select.select([sys.stdin], [], [], timeout_s)
        if ready:
            if not sys.stdin.readline():  # end of input: nobody is there to confirm
                from davs.real.safety import SafetyStop

                raise SafetyStop("the terminal closed while waiting for the operator")
            asked["shown"] = False
            return True
        return False

    return confirm


def _need_terminal() -> None:
    if not sys.stdin.isatty():
        raise ValueError("the ur backend needs an operator at a terminal to confirm each scene "
                         "(stdin is not a terminal); --dry-run tries it without the robot")


def _fmt(pose) -> str:
    return "-" if pose is None else "[" + ", ".join(f"{v:+.4f}" for v in pose) + "]"


def _deploy(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    from davs.real.config import ConfigError, example_text, load_config

    if args.print_config:
        if args.checkpoint or args.out:
            return fail(args, "--print-config takes no other option but --config")
        try:
            load_config(args.config)
        except ConfigError as exc:
            return fail(args, str(exc))
        from pathlib import Path

        print(Path(args.config).read_text() if args.config else example_text(), end="")
        return 0
    if not args.checkpoint or not args.out:
        return fail(args, "give --checkpoint and --out (or --print-config alone)")
    import torch

    torch.set_num_threads(1)
    from davs.experiments.checkpoint import CheckpointError
    from davs.real.deploy import deploy
    from davs.real.interfaces import DeviceUnavailable

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        return fail(args, str(exc))

    def show(seed: int, info: dict) -> None:
        if args.dry_run and info["t"] > 0:
            c = info["commands"]
            print(f"seed {seed} t {info['t']:3d}  perceiver {_fmt(c['perceiver'])}  actor "
                  f"{_fmt(c['actor'])}" + (f"  safety: {'; '.join(info['safety'])}"
                                           if info["safety"] else ""))

    def show_result(res: dict) -> None:  # before the write: a full disk loses no summary
        m, s = res["meta"], res["summary"]
        if s.get("episodes"):
            line = (f"{m['method']} ({m['env_id']}) on backend {m['backend']}"
                    f"{' (dry run)' if m['dry_run'] else ''}, SOI from {m['soi_source']}: "
                    f"success {100 * s['success_rate']:.1f} % over {s['episodes']} episodes, "
                    f"mean length {s['mean_length']:.1f}")
            if s["gt_success_rate"] is not None:
                line += f"; true success {100 * s['gt_success_rate']:.1f} %, "
                # No SOI error when no step perceived the rim (e.g. HSV thresholds that
                # match nothing): the run itself went well, so this is not an error.
                line += ("SOI never perceived" if s["soi_error_mean"] is None else
                         f"SOI error mean {s['soi_error_mean']:.4f} max "
                         f"{s['soi_error_max']:.4f} units")
            if m["method"] == "davs":
                line += (f"; DAVS steps: fallback {s.get('davs_fallback_steps', 0)}, held "
                         f"{s.get('davs_held_steps', 0)}, prior {s.get('davs_prior_steps', 0)}")
            print(line)

    try:
        res, write_error = summary_first(lambda on_result: deploy(
            args.checkpoint, backend=args.backend, config=cfg, episodes=args.episodes,
            seed_start=args.seed_start, out=args.out, dry_run=args.dry_run,
            soi_source=args.soi_source, on_step=show,
            confirm=None if args.dry_run or args.backend == "sim" else _confirm_from_terminal(),
            operator_check=_need_terminal, on_result=on_result), show_result)
    except DeviceUnavailable as exc:  # no robot or camera at a configured address
        return fail(args, str(exc))
    except (ValueError, CheckpointError) as exc:
        return fail(args, str(exc))
    m, s = res["meta"], res["summary"]
    if write_error is None:
        print(f"wrote {args.out}")
    print(json.dumps({k: v for k, v in s.items() if not isinstance(v, str)}))
    if m["halted"]:
        print(f"halted: {m['halted']['reason']}", file=sys.stderr)
    if write_error is not None:  # the results are lost: said over a halt's own code
        return fail(args, str(write_error), WRITE_FAILED)
    if m["halted"]:
        return 130 if m["halted"]["kind"] == "interrupted" else 1
    return 0


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    from davs.real.config import BACKENDS, EXAMPLE_CONFIG, SOI_SOURCES

    d = sub.add_parser("deploy", help="run a sim-trained checkpoint on the real rig (or its "
                                      "sim backend)")
    d.add_argument("--checkpoint", help="run dir, checkpoint dir or model.zip")
    d.add_argument("--backend", choices=BACKENDS, default="sim")
    d.add_argument("--config", default=None, metavar="FILE.toml",
                   help=f"rig config (default: the shipped {EXAMPLE_CONFIG.name})")
    d.add_argument("--episodes", type=int_at_least(1), default=20)
    d.add_argument("--seed-start", "--seed", dest="seed_start", type=int_at_least(0),
                   default=0, help="first scene seed")
    d.add_argument("--soi-source", choices=SOI_SOURCES, default=None,
                   help="where the SOI is seen (default: the config's soi_source)")
    d.add_argument("--out", type=out_file, help="JSON file for per-episode rows and summary")
    d.add_argument("--dry-run", action="store_true",
                   help="connect nothing: sense and move through the sim backend, print the "
                        "commands each real arm would get")
    d.add_argument("--print-config", action="store_true",
                   help="print the (default: shipped example) config and exit")
    add_verbose(d)
    d.set_defaults(func=_deploy)
