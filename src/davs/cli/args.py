"""Argument types shared by the ``davs`` subcommands.

Each is an ``argparse`` ``type=``: a bad value becomes argparse's one-line ``error:`` and
exit code 2 before any work starts. Output paths are checked, not created: a folder must not
be an existing file, a file must not be an existing folder, and the nearest existing parent
must be a writable folder.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from davs.files import OutputError

__all__ = ["WRITE_FAILED", "add_bag_mesh", "add_verbose", "fail", "int_at_least", "int_between",
           "out_dir", "out_file", "setup_logging", "summary_first", "write_failure"]

#: exit code of a command whose output could not be written (a full disk, a folder that
#: became read-only): one line names the file (docs/layout.md, "The command line")
WRITE_FAILED = 4
#: errors of a write that failed for want of room or permission, not for a bug
_WRITE_ERRNOS = frozenset(getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EROFS", "EFBIG")
                          if hasattr(errno, n))


def write_failure(exc: BaseException) -> str | None:
    """The one line for ``exc`` if it is an output that could not be written (None: it is
    not): a :class:`davs.files.OutputError`, or an :class:`OSError` of a full or read-only
    disk raised by a write the package did not name (a library's own file)."""
    from davs.files import OutputError

    if isinstance(exc, OutputError):
        return str(exc)
    if isinstance(exc, OSError) and exc.errno in _WRITE_ERRNOS:
        return f"could not write {exc.filename or 'the output'}: {exc.strerror or exc}"
    return None


def summary_first(run: Callable[[Callable[[dict], None]], dict],
                  show: Callable[[dict], None]) -> tuple[dict, OutputError | None]:
    """Run ``run(on_result)`` so that ``show`` prints its summary before its files are
    written: a full disk then loses no summary (``evaluate``, ``deploy``).

    Args:
        run: the command's work; it hands its result dict to ``on_result`` before it writes
            its outputs (a stand-in that never calls it is shown its return value instead).
        show: prints the result's summary.

    Returns:
        The result and the :class:`davs.files.OutputError` of a write that failed after
        the result was shown (None: every write succeeded). A write that failed before it
        is raised.
    """
    from davs.files import OutputError  # noqa: F811  (the CLI imports it only when used)

    shown: dict = {}

    def on_result(res: dict) -> None:
        shown["result"] = res
        show(res)

    try:
        res = run(on_result)
    except OutputError as exc:
        if "result" not in shown:
            raise
        return shown["result"], exc
    if "result" not in shown:  # a stand-in that does not call on_result
        show(res)
    return res, None


def int_at_least(low: int) -> Callable[[str], int]:
    """An int ``>= low``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {v}")
        return v

    parse.__name__ = f"int>={low}"
    return parse


def int_between(low: int, high: int) -> Callable[[str], int]:
    """An int in ``[low, high]``."""

    def parse(text: str) -> int:
        v = int_at_least(low)(text)
        if v > high:
            raise argparse.ArgumentTypeError(f"must be <= {high}, got {v}")
        return v

    parse.__name__ = f"int in [{low}, {high}]"
    return parse


def _check_writable_folder(folder: Path, what: Path) -> None:
    # Create and delete a file there: os.access says yes to root even where writing fails
    # (read-only mounts, /proc).
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{what}: cannot write in {folder} "
                                         f"({exc.strerror or exc})") from None


def _writable_parent(p: Path) -> None:
    parent = p.parent if str(p.parent) else Path(".")
    while not parent.exists():
        if parent == parent.parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{p}: {parent} is not a folder")
    _check_writable_folder(parent, p)


def out_dir(text: str) -> str:
    """An output folder (created by the command)."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is a file; --out takes a folder")
    if p.is_dir():
        _check_writable_folder(p, p)
    else:
        _writable_parent(p)
    return text


def out_file(text: str) -> str:
    """An output file (overwritten if it exists)."""
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
    if p.exists() and not os.access(p, os.W_OK):
        raise argparse.ArgumentTypeError(f"{text} is not writable")
    _writable_parent(p)
    return text


def fail(args: argparse.Namespace, msg: str, code: int = 2) -> int:
    """Print ``davs <subcommand>: error: msg`` on stderr and return ``code``.

    The prefix is the one argparse gives its own errors (``args.prog``, set for every
    subcommand by :func:`davs.cli.build_parser`), so a bad flag and a bad file named on the
    command line read alike. ``code`` is 2 for bad input; a run failure passes its own
    documented code (1, or :data:`WRITE_FAILED` for an output that could not be written).
    """
    print(f"{getattr(args, 'prog', 'davs')}: error: {msg}", file=sys.stderr)
    return code


def add_verbose(parser: argparse.ArgumentParser) -> None:
    """``-v/--verbose``: the same flag, with the same meaning, on every subcommand."""
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log progress (INFO) to stderr")


def setup_logging(verbose: bool) -> None:
    """INFO with ``-v``, WARNING otherwise (the library only logs; the CLI configures)."""
    import logging

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def add_bag_mesh(parser: argparse.ArgumentParser) -> None:
    """``--bag-mesh``: an OBJ tote used instead of the generated one, on every command that
    builds an env (the config's ``bag_mesh``)."""
    parser.add_argument("--bag-mesh", default=None, metavar="OBJ",
                        help="OBJ tote to use instead of the generated one")
