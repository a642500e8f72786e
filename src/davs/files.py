"""Whole-or-nothing file writes: the one place for the temporary-file-and-rename rule.

Every result file the package writes (``eval.json``, ``config.json``, deploy summaries,
grid evaluations, evaluation traces, the hand-eye rig config, ``monitor.csv`` rewrites) goes
through here, so that a stop, a full disk or a crash while it is written leaves the old file
or the new one, never a torn one that a resume or ``davs report`` cannot read. Standard
library only: hand-written because it is a few lines and every layer (experiments, real,
CLI) needs it.

A write that fails raises :class:`OutputError`, which names the file (the operating
system's own error names the temporary file, or nothing at all for a full disk); the
``davs`` command turns it into one line and exit code 4.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = ["OutputError", "atomic_file", "output_error", "write_json_atomic",
           "write_text_atomic", "writing"]


class OutputError(OSError):
    """An output file or folder could not be written (a full disk, a read-only folder).

    An :class:`OSError` whose ``filename`` is the output the package meant to write (not a
    temporary file beside it) and whose message says so in one line.
    """

    def __str__(self) -> str:
        return f"could not write {self.filename}: {self.strerror or 'error'}"


def output_error(path: str | os.PathLike, exc: OSError) -> OutputError:
    """``exc`` as an :class:`OutputError` naming ``path`` (an ``OutputError`` as it is)."""
    if isinstance(exc, OutputError):
        return exc
    return OutputError(exc.errno, exc.strerror or str(exc), os.fspath(path))


@contextmanager
def writing(path: str | os.PathLike) -> Iterator[None]:
    """Turn an :class:`OSError` raised inside the block into an :class:`OutputError` naming
    ``path``: for writes that are not whole-file replacements (an appended CSV row, a
    checkpoint folder)."""
    try:
        yield
    except OSError as exc:
        raise output_error(path, exc) from exc


@contextmanager
def atomic_file(path: str | Path, mode: str = "w", newline: str | None = None) -> Iterator[IO]:
    """An open file whose content replaces ``path`` whole when the block ends, or not at all.

    The content goes to ``<path>.tmp`` beside it, which is then renamed over ``path``
    (``os.replace``, atomic on one file system). On any error, in the block or in the write
    itself, the temporary file is removed and ``path`` is left as it was; an
    :class:`OSError` comes out as an :class:`OutputError` naming ``path``. Parent folders are
    created.

    Args:
        path: the file to write.
        mode: ``"w"`` (text) or ``"wb"`` (bytes).
        newline: passed to ``open`` (``""`` for CSV text that carries its own line ends).
    """
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with writing(p):
        p.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(tmp, mode, newline=newline) as fh:
                yield fh
            os.replace(tmp, p)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise


def write_text_atomic(path: str | Path, text: str, newline: str | None = None) -> Path:
    """Write ``text`` to ``path`` whole or not at all (:func:`atomic_file`).

    Args:
        path: the file to write.
        text: its whole content.
        newline: passed to ``open`` (``""`` for CSV text that carries its own line ends).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        OutputError: the file could not be written (the old one is left as it was).
    """
    with atomic_file(path, "w", newline=newline) as fh:
        fh.write(text)
    return Path(path)


def write_json_atomic(path: str | Path, obj: Any, indent: int | None = 1) -> Path:
    """Write ``obj`` as JSON to ``path`` whole or not at all (:func:`write_text_atomic`).

    The object is serialised before anything is written, so an object that is not JSON
    (``TypeError``, ``ValueError``) leaves no temporary file and the old ``path`` intact.
    """
    return write_text_atomic(path, json.dumps(obj, indent=indent))
