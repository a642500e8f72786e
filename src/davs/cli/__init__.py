"""The ``davs`` command line: the only place in the package that prints."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    from davs import __version__
    from davs.cli import (
        env_cmds,
        finetune_cmds,
        geometry_cmds,
        grid_cmds,
        handeye_cmds,
        real_cmds,
        rl_cmds,
    )

    parser = argparse.ArgumentParser(
        prog="davs",
        description="Interactive perception with deformable objects (DAVS).",
    )
    parser.add_argument("--version", action="version", version=f"davs {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks that print timings")
    bench_sub = bench.add_subparsers(dest="bench_target", required=True)
    env_cmds.register(sub, bench_sub)
    geometry_cmds.register(sub, bench_sub)
    rl_cmds.register(sub, bench_sub)
    grid_cmds.register(sub, bench_sub)
    real_cmds.register(sub, bench_sub)
    handeye_cmds.register(sub, bench_sub)
    finetune_cmds.register(sub, bench_sub)
    # Each subcommand's own name for its error lines (davs.cli.args.fail): the prefix
    # argparse puts before its errors, "davs grid" or "davs bench env".
    for group in (sub, bench_sub):
        for name, p in group.choices.items():
            if name != "bench":
                p.set_defaults(prog=p.prog)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``davs`` command; returns its exit code.

    Handled here for every subcommand, each as one line on stderr without a traceback:
    Ctrl-C (``interrupted``, exit 130; ``train`` and ``finetune`` stop at a checkpoint
    themselves) and an output that could not be written (a full disk:
    :class:`davs.files.OutputError`, exit :data:`~davs.cli.args.WRITE_FAILED`).
    """
    import signal

    from davs import _boot
    from davs.cli.args import WRITE_FAILED, fail, write_failure
    from davs.stop import StopFlag  # standard library only

    # A SIGTERM or Ctrl-C while the command's modules import is held (since the package's
    # first line when this process is the command: davs._boot): a command that says it can
    # stop cleanly (``holds_early_stop``: ``davs train``) gets it as ``args.early_stop``;
    # any other command gets the signal's default action, as if it came now (for Ctrl-C
    # the KeyboardInterrupt handled below).
    early = _boot.take() or StopFlag(escalate=False, announce=False).install()
    args = None
    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "holds_early_stop", False):
            args.early_stop = early
        else:
            early.uninstall()
            if early.requested:
                signal.raise_signal(early.signal)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        # A full or read-only disk is one line (write_failure); any other OSError is a bug,
        # shown whole.
        line = write_failure(exc)
        if line is None:
            raise
        return fail(args, line, WRITE_FAILED)
    finally:
        early.uninstall()


if __name__ == "__main__":
    sys.exit(main())
