"""Whole-or-nothing writes (``davs.files``): the old file survives every failure."""

from __future__ import annotations

import errno
import json
import os

import pytest

from davs.files import write_json_atomic, write_text_atomic


def test_writes_and_replaces_whole(tmp_path):
    p = tmp_path / "a" / "b.json"
    assert write_json_atomic(p, {"x": [1, 2]}) == p
    assert json.loads(p.read_text()) == {"x": [1, 2]}
    write_json_atomic(p, {"y": 3})
    assert json.loads(p.read_text()) == {"y": 3}
    assert sorted(x.name for x in p.parent.iterdir()) == ["b.json"]


def test_an_object_that_is_not_json_leaves_the_old_file(tmp_path):
    p = tmp_path / "r.json"
    p.write_text('{"old": 1}')
    with pytest.raises(TypeError):
        write_json_atomic(p, {"bad": object()})
    with pytest.raises(ValueError, match="Circular"):
        write_json_atomic(p, _cycle())
    assert p.read_text() == '{"old": 1}'
    assert [x.name for x in tmp_path.iterdir()] == ["r.json"]


def _cycle():
    d: dict = {}
    d["d"] = d
    return d


def test_a_failed_rename_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "r.txt"
    p.write_text("old")

    def boom(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="No space"):
        write_text_atomic(p, "new")
    assert p.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["r.txt"]


def test_newline_empty_keeps_the_texts_own_line_ends(tmp_path):
    p = tmp_path / "m.csv"
    write_text_atomic(p, "a,b\r\n1,2\r\n", newline="")
    assert p.read_bytes() == b"a,b\r\n1,2\r\n"


def test_a_full_disk_names_the_file_and_leaves_the_old_one_whole(tmp_path, full_disk):
    from davs.files import OutputError, atomic_file

    p = tmp_path / "t.npz"
    p.write_bytes(b"old")
    full_disk("t.npz.tmp")
    with pytest.raises(OutputError) as exc, atomic_file(p, "wb") as fh:
        fh.write(bytes(10_000))  # 4 KB fit, then the disk is full
    assert exc.value.filename == str(p) and exc.value.errno == errno.ENOSPC
    assert str(exc.value) == f"could not write {p}: No space left on device"
    assert p.read_bytes() == b"old"
    assert [x.name for x in tmp_path.iterdir()] == ["t.npz"]
    # a folder that cannot be made: named too
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match=f"could not write {f / 'sub' / 'a.json'}"):
        write_json_atomic(f / "sub" / "a.json", {})
