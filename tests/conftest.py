import builtins
import errno
import os
import subprocess
import sys

import pytest

# One BLAS/torch thread per test process: the machine has 2 cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")


class _FullDisk:
    """A file on a disk that fills up after ``room`` bytes: later writes raise ENOSPC (what
    a full file system does), the bytes before stay written."""

    def __init__(self, fh, room: int) -> None:
        self._fh, self._room = fh, room

    def write(self, data):
        n = max(0, min(len(data), self._room))
        self._fh.write(data[:n])
        self._room -= n
        if n < len(data):
            self._fh.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return n

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()


@pytest.fixture
def full_disk(monkeypatch):
    """``full_disk(*names)``: files whose path contains one of ``names``, opened for writing
    by the package's writers (:mod:`davs.files`), hit a full disk after 4 KB."""

    def arm(*names: str, room: int = 4096) -> None:
        import davs.files

        real = builtins.open

        def fake_open(path, mode="r", *a, **k):
            fh = real(path, mode, *a, **k)
            if any(n in str(path) for n in names) and any(c in mode for c in "wax"):
                return _FullDisk(fh, room)
            return fh

        monkeypatch.setattr(davs.files, "open", fake_open, raising=False)

    return arm


@pytest.fixture
def fresh_python():
    """``run(code) -> stdout`` of ``python -c code`` in a new interpreter (what a module
    imports is seen only there); a non-zero exit fails the test with its stderr."""
    def run(code: str) -> str:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 0, p.stderr
        return p.stdout

    return run
