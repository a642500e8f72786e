"""The stop flag of a run (training, fine-tuning): SIGTERM or SIGINT asks the run to stop.

Standard library only, so that ``davs train`` can install a flag on its first line, before
torch and SB3 import (a few seconds): a signal then is a clean stop, not a kill (exit 143)
in the middle of an import. :func:`davs.experiments.train.train` installs its own flag over
it; a flag installed over one that has already caught a signal starts as requested, so a
signal between the two is not lost.
"""

from __future__ import annotations

import logging
import signal
from typing import Any

__all__ = ["StopFlag"]

log = logging.getLogger(__name__)


class StopFlag:
    """Set by SIGTERM/SIGINT while installed; training stops at the next rollout boundary.

    Args:
        escalate: a second signal raises ``KeyboardInterrupt`` (give up at once). Off for a
            flag that only guards imports, where there is nothing to give up.
        announce: log a warning when the signal arrives (the caller says it otherwise).
    """

    def __init__(self, *, escalate: bool = True, announce: bool = True) -> None:
        self.requested = False
        self.signal: int | None = None
        self.escalate = escalate
        self.announce = announce
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.requested:
            if self.escalate:  # a second signal: give up immediately
                raise KeyboardInterrupt
            return
        self.requested = True
        self.signal = signum
        if self.announce:
            log.warning("signal %d received: stopping at the next rollout boundary and saving "
                        "a checkpoint there", signum)

    def install(self) -> StopFlag:
        for s in (signal.SIGTERM, signal.SIGINT):
            try:
                old = signal.signal(s, self._handler)
            except ValueError:  # not in the main thread
                continue
            self._old[s] = old
            owner = getattr(old, "__self__", None)
            if isinstance(owner, StopFlag) and owner.requested and not self.requested:
                self.requested, self.signal = True, owner.signal
        return self

    def uninstall(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()
