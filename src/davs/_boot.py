"""The ``davs`` command's hold on Ctrl-C and SIGTERM from the package's first line.

``import davs`` takes a third of a second or more (numpy and Gymnasium, for the env
registration) before :func:`davs.cli.main` runs, and a Ctrl-C then was a
``KeyboardInterrupt`` traceback from inside an import. When this process was started as
the command (the ``davs`` script, ``python -m davs``), :func:`hold_if_command` installs the
same stop flag that :func:`davs.cli.main` installs first, and the command takes it over
(:func:`take`), with any signal it has caught. A program that imports the package is left
alone. Standard library only.
"""

from __future__ import annotations

import os
import sys
from typing import Any

__all__ = ["hold_if_command", "take"]

_held: Any = None
#: ``python -m NAME`` that runs the command
_MODULES = ("davs", "davs.__main__", "davs.cli", "davs.cli.__main__")


def _started_as_command() -> bool:
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None) or ""
    if os.path.basename(path) in ("davs", "davs-script.py"):  # the installed script
        return True
    argv = list(getattr(sys, "orig_argv", ()))
    i = 1
    while i < len(argv):
        a = argv[i]
        if a == "-m":
            return i + 1 < len(argv) and argv[i + 1] in _MODULES
        if a.startswith("-m"):
            return a[2:] in _MODULES
        if a in ("-X", "-W"):  # an option with its value
            i += 2
            continue
        if not a.startswith("-") or a == "-" or a.startswith("-c"):  # a script, stdin, code
            return False
        i += 1
    return False


def hold_if_command() -> None:
    """Install the command's stop flag now if this process is the ``davs`` command."""
    global _held
    if _held is None and _started_as_command():
        from davs.experiments.stop import StopFlag  # standard library only

        _held = StopFlag(escalate=False, announce=False).install()


def take() -> Any:
    """The flag :func:`hold_if_command` installed (None: none, or taken already)."""
    global _held
    flag, _held = _held, None
    return flag
