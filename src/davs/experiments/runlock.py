"""One holder per run folder: the lock that ``davs train`` and every ``davs grid`` trial
take before they write into a run folder.

Two processes writing one run folder corrupt it without a word: both resume from the same
checkpoint, one's ``monitor.csv`` rows are lost, the steps add up beyond the budget, and
``final/`` and the evaluations come from whichever ends last. So a process holds the folder
while it writes there.

The lock is the file ``RUN/.lock`` (:data:`LOCK_FILE`, git-ignored), a JSON object naming
its holder (:class:`LockHolder`): ``host``, ``pid``, ``start`` (the process's start time in
clock ticks since boot, which with the pid names the process even once its pid is reused),
``started_at``, ``what`` (``davs train``, ``davs grid (training)`` ...) and a random
``token``.

* **Taken** with an atomic create (``O_CREAT | O_EXCL``): of two processes that try at
  once, one creates the file and the other finds it.
* **Refused** (:class:`RunLocked`, a one-line message naming the holder's host and PID)
  when the file names a live process: a process of this host with that pid and start time
  (a zombie is gone), or any process of another host, whose life cannot be judged from
  here.
* **Taken over**, with one warning that says so, when it names a process of this host that
  is gone (a SIGKILL, the OOM killer, a reboot). The stale file is removed by the one
  process that holds the takeover guard (:data:`TAKEOVER_FILE`, another atomic create),
  and only if it is still the very file judged stale; the lock is then taken as above. A
  file that cannot be read (its creator died between creating and writing it) is stale
  once it is :data:`UNREADABLE_GRACE_S` old, and refused before.
* **Released** when the ``with`` block ends, on every path (a return, an exception, a stop
  signal that ends the run at a checkpoint); removed only while it is still this holder's
  (its token). A SIGKILL leaves it, for the next holder to take over.
* **Re-entrant within a process**: a ``with`` of a folder this process already holds is a
  no-op (a grid trial holds the folder while it decides whether to resume, then
  :func:`davs.experiments.train.train` takes it again).

Standard library only: ``davs grid --status`` reads locks without torch.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

__all__ = ["LOCK_FILE", "LockHolder", "RunLock", "RunLocked", "check_free", "is_gone",
           "live_holder", "process_start_time", "read_holder", "wait_free"]

log = logging.getLogger(__name__)

#: the lock's file name in a run folder
LOCK_FILE = ".lock"
#: seconds after which a lock file that cannot be read counts as stale
UNREADABLE_GRACE_S = 10.0
#: beside the lock while a process removes a stale one (see :meth:`RunLock.acquire`)
TAKEOVER_FILE = ".lock.takeover"
#: seconds to keep trying for a lock that keeps changing hands under us
_PATIENCE_S = 2.0

# lock path -> [token, depth] of the locks this process holds (re-entrance)
_HELD: dict[str, list[Any]] = {}


class RunLocked(Exception):
    """A run folder is held by another process; ``str()`` is one line naming it."""

    def __init__(self, message: str, holder: LockHolder | None = None) -> None:
        # Both in args: Ray pickles a trial's exception to the driver by its args.
        super().__init__(message, holder)
        self.holder = holder

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class LockHolder:
    """Who holds a run folder (the lock file's fields).

    Attributes:
        host: the holder's host name (``socket.gethostname()``).
        pid: its process id on that host.
        start: its start time in clock ticks since boot (None where ``/proc`` is missing).
        started_at: when it took the lock (local time, ISO 8601).
        what: what it runs (``davs train``, ``davs grid (training)`` ...).
        token: random, to tell this taking of the lock from any other.
    """

    host: str
    pid: int
    start: str | None
    started_at: str
    what: str
    token: str

    def describe(self) -> str:
        """``PID 4242 on host (davs train, since 2026-05-01T12:00:00)``."""
        return f"PID {self.pid} on {self.host} ({self.what}, since {self.started_at})"

    @classmethod
    def from_json(cls, text: str) -> LockHolder:
        d = json.loads(text)
        return cls(str(d["host"]), int(d["pid"]), None if d.get("start") is None
                   else str(d["start"]), str(d["started_at"]), str(d["what"]),
                   str(d["token"]))


def process_start_time(pid: int) -> str | None:
    """A process's start time (clock ticks since boot; None: no such process, or no
    ``/proc``), which with its pid names it even after the pid is reused."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rpartition(")")[2].split()[19]
    except (OSError, IndexError):
        return None


def _zombie(pid: int) -> bool:
    """Whether ``pid`` has exited and waits for its parent to reap it."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rpartition(")")[2].split()[0] == "Z"
    except (OSError, IndexError):
        return False


def is_gone(pid: int, start: str | None) -> bool:
    """Whether the process ``pid`` of this host that started at ``start`` has ended: no such
    pid, a zombie, or a pid reused by a process with another start time. Without ``/proc``
    (or without a recorded start) only the pid is asked about."""
    if start is not None and os.path.isdir("/proc"):
        return process_start_time(pid) != start or _zombie(pid)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # another user's: alive
        return False
    return False


def _path(run_dir: str | Path) -> Path:
    return Path(run_dir) / LOCK_FILE


def read_holder(run_dir: str | Path) -> LockHolder | None:
    """The holder the lock file of ``run_dir`` names (None: no lock file, or one that
    cannot be read)."""
    try:
        return LockHolder.from_json(_path(run_dir).read_text())
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _alive(h: LockHolder) -> bool:
    if h.host != socket.gethostname():
        return True  # another host's process: nothing here can tell that it ended
    return not is_gone(h.pid, h.start)


def _mine(h: LockHolder) -> bool:
    return any(token == h.token for token, _ in _HELD.values())


def _path_key(p: Path) -> str:
    return str(p.resolve())


def live_holder(run_dir: str | Path) -> LockHolder | None:
    """The live holder of ``run_dir`` other than this process (None: free, stale, or held
    by this process)."""
    h = read_holder(run_dir)
    if h is None or _mine(h) or not _alive(h):
        return None
    return h


def _refusal(run_dir: Path, h: LockHolder) -> RunLocked:
    if h.host == socket.gethostname():
        hint = "wait for it to end, or stop it"
    else:
        hint = (f"wait for it to end; if that process is gone on {h.host}, delete "
                f"{_path(run_dir)}")
    return RunLocked(f"{run_dir} is in use by {h.describe()}: {hint}", h)


def check_free(run_dir: str | Path) -> None:
    """Raise :class:`RunLocked` if another live process holds ``run_dir`` (what
    :class:`RunLock` would refuse), without taking it."""
    h = live_holder(run_dir)
    if h is not None:
        raise _refusal(Path(run_dir), h)


def wait_free(run_dir: str | Path, timeout_s: float, poll_s: float = 0.2) -> None:
    """:func:`check_free`, after waiting up to ``timeout_s`` for a live holder to end.

    For a retried grid trial: Ray reports a worker dead (``WorkerCrashedError``) as soon
    as it stops answering, and the process may still be on its way out, holding the
    folder, when the retry is submitted (seen after a worker was paused with SIGSTOP and
    then killed by the raylet). Without the wait the retry was refused by its own first
    attempt, and the run and its evaluations were dropped.
    """
    deadline = time.monotonic() + timeout_s
    while live_holder(run_dir) is not None and time.monotonic() < deadline:
        time.sleep(poll_s)
    check_free(run_dir)


def _create(path: Path, data: bytes) -> bool:
    """Create ``path`` holding ``data``, atomically (False: it exists)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        return False
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    return True


def _clear_old(guard: Path) -> None:
    """Remove a takeover guard whose taker died while it held it (it holds it for
    microseconds)."""
    try:
        if time.time() - guard.stat().st_mtime > UNREADABLE_GRACE_S:
            guard.unlink(missing_ok=True)
    except FileNotFoundError:
        pass


class RunLock:
    """The lock of one run folder, held by a ``with`` block (see the module docstring).

    Args:
        run_dir: the run folder (created if missing: the lock lives in it).
        what: what this process runs there, for the refusal of a second holder.

    Attributes:
        took_over: the description of the gone holder whose stale lock this one replaced
            (None: the lock was free).
    """

    def __init__(self, run_dir: str | Path, what: str) -> None:
        self.run_dir = Path(run_dir)
        self.path = _path(self.run_dir)
        self.what = what
        self.took_over: str | None = None
        self._key: str | None = None  # set while this object holds the lock

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def acquire(self) -> None:
        """Take the lock.

        Raises:
            RunLocked: another live process holds it.
            OSError: the lock file cannot be written (the folder is then not held).
        """
        if self._key is not None:
            return
        self.run_dir.mkdir(parents=True, exist_ok=True)
        key = _path_key(self.path)
        if key in _HELD:  # this process holds it already: nested
            _HELD[key][1] += 1
            self._key = key
            return
        deadline = time.monotonic() + _PATIENCE_S
        while True:
            mine = LockHolder(socket.gethostname(), os.getpid(),
                              process_start_time(os.getpid()),
                              time.strftime("%Y-%m-%dT%H:%M:%S"), self.what, uuid.uuid4().hex)
            if _create(self.path, json.dumps(asdict(mine)).encode()):
                _HELD[key] = [mine.token, 1]
                self._key = key
                if self.took_over is not None:
                    log.warning("%s: took over the lock of %s, which is gone", self.run_dir,
                                self.took_over)
                return
            self._judge()
            if time.monotonic() > deadline:
                raise RunLocked(f"{self.run_dir}: cannot take {self.path}, other processes "
                                "keep taking it; try again")

    def _judge(self) -> None:
        """The lock file exists: refuse its live holder, or remove a stale one."""
        try:
            data = self.path.read_bytes()
            age = time.time() - self.path.stat().st_mtime
        except FileNotFoundError:
            return  # released meanwhile: try again
        try:
            h: LockHolder | None = LockHolder.from_json(data.decode())
        except (ValueError, KeyError, TypeError):
            h = None
        if h is None:
            if age < UNREADABLE_GRACE_S:
                # Its creator is writing it (microseconds), or died doing so.
                raise RunLocked(f"{self.run_dir} is being taken by another process "
                                f"({self.path} is not written yet); try again")
            stale = f"an unreadable lock file ({age:.0f} s old)"
        elif _alive(h):
            raise _refusal(self.run_dir, h)
        else:
            stale = h.describe()
        # Only the holder of the takeover guard removes a stale lock, and only the very
        # file it judged: of several processes that judge it stale at once, one removes it
        # and the others then find the new holder's lock (or none, and race to create it).
        guard = self.path.with_name(TAKEOVER_FILE)
        if not _create(guard, b""):
            _clear_old(guard)
            time.sleep(0.01)
            return
        try:
            try:
                now = self.path.read_bytes()
            except FileNotFoundError:
                return
            if now == data:
                self.path.unlink()
                self.took_over = stale
        finally:
            guard.unlink(missing_ok=True)

    def release(self) -> None:
        """Let the lock go (the outermost ``with`` removes the file, if still ours)."""
        key, self._key = self._key, None
        if key is None or key not in _HELD:
            return
        entry = _HELD[key]
        entry[1] -= 1
        if entry[1] > 0:
            return
        del _HELD[key]
        h = read_holder(self.run_dir)
        if h is not None and h.token == entry[0]:
            self.path.unlink(missing_ok=True)
        else:
            log.warning("%s: the lock was no longer this process's at release", self.run_dir)
