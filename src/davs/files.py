"""Whole-or-nothing file writes: the one place for the temporary-file-and-rename rule.

Every result file the package writes (``eval.json``, ``config.json``, deploy summaries,
grid evaluations, the hand-eye rig config, ``monitor.csv`` rewrites) goes through here, so
that a stop, a full disk or a crash while it is written leaves the old file or the new
one, never a torn one that a resume or ``davs report`` cannot read. Standard library only:
hand-written because it is six lines and every layer (experiments, real, CLI) needs it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["write_json_atomic", "write_text_atomic"]


def write_text_atomic(path: str | Path, text: str, newline: str | None = None) -> Path:
    """Write ``text`` to ``path`` whole or not at all.

    The text goes to ``<path>.tmp`` beside it, which is then renamed over ``path``
    (``os.replace``, atomic on one file system). On any error the temporary file is
    removed and ``path`` is left as it was. Parent folders are created.

    Args:
        path: the file to write.
        text: its whole content.
        newline: passed to ``open`` (``""`` for CSV text that carries its own line ends).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    try:
        with open(tmp, "w", newline=newline) as fh:
            fh.write(text)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p


def write_json_atomic(path: str | Path, obj: Any, indent: int | None = 1) -> Path:
    """Write ``obj`` as JSON to ``path`` whole or not at all (:func:`write_text_atomic`).

    The object is serialised before anything is written, so an object that is not JSON
    (``TypeError``, ``ValueError``) leaves no temporary file and the old ``path`` intact.
    """
    return write_text_atomic(path, json.dumps(obj, indent=indent))
