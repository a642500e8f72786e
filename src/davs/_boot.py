"""The ``davs`` command's hold on Ctrl-C and SIGTERM from the package's first line.

``import davs`` takes a third of a second or more (numpy and Gymnasium, for the env
registration) before :func:`davs.cli.main` runs, and a Ctrl-C then was a
``KeyboardInterrupt`` traceback from inside an import. When this process was started as
the command (the ``davs`` script, ``python -m davs``), :func:`hold_if_command` installs a
hold that records the signal, and the command takes it over (:func:`take`): the stop flag
that :func:`davs.cli.main` installs, with any signal the hold caught. A program that imports
the package is left alone.

The hold imports nothing: it uses only modules the interpreter loads before any program
runs (``sys``, ``_signal``, the C module under :mod:`signal`, and ``os``, which ``site``
imports). Even
:mod:`davs.stop` (``logging``, ``signal``) takes some 50 ms to import on a
loaded machine, a window in which a Ctrl-C was still a traceback; it is imported by
:func:`take`, while the hold catches.
"""

import _signal  # loaded at the interpreter's start, where signal is not
import os
import sys

__all__ = ["hold_if_command", "take"]

#: ``python -m NAME`` that runs the command
_MODULES = ("davs", "davs.__main__", "davs.cli", "davs.cli.__main__")


class _Hold:
    """Records the first SIGINT or SIGTERM while installed; ``old``: the handlers it
    replaced."""

    def __init__(self):
        self.signal = None
        self.old = {}

    def handler(self, signum, frame):
        if self.signal is None:
            self.signal = signum


_held = None


def _started_as_command():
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


def hold_if_command():
    """Install the hold now if this process is the ``davs`` command (nothing is imported)."""
    global _held
    if _held is None and _started_as_command():
        hold = _Hold()
        for s in (_signal.SIGTERM, _signal.SIGINT):
            hold.old[s] = _signal.signal(s, hold.handler)
        _held = hold


def take():
    """The command's stop flag in place of the hold, requested if the hold caught a signal.

    Returns:
        A :class:`davs.stop.StopFlag` (``escalate=False, announce=False``)
        whose ``uninstall`` restores the handlers from before the hold; None: there was no
        hold, or it was taken already.
    """
    global _held
    hold, _held = _held, None
    if hold is None:
        return None
    from davs.stop import StopFlag  # the hold still catches while this imports

    flag = StopFlag(escalate=False, announce=False).install()
    for s, h in hold.old.items():  # installed over the hold: restore what it replaced
        if s in flag._old:
            flag._old[s] = h
    if hold.signal is not None and not flag.requested:
        flag.requested, flag.signal = True, hold.signal
    return flag
