"""Tests of the monitor CSV reader: a damaged file is one ValueError naming the file and line
(``davs report`` and ``davs train --resume`` then exit 2 with one line); a torn last line,
as after a hard kill, is skipped."""

from __future__ import annotations

import csv
import logging
import re

import pytest

from davs.cli import main
from davs.experiments.monitor_csv import MONITOR_COLUMNS, read_monitor, truncate_monitor


def _rows(n: int, start: int = 0) -> list[str]:
    return [f"{(i + 1) * 200},{i},0,{i}.5,{i}.25,200,{i % 2},,0,{i}.0"
            for i in range(start, start + n)]


def _write(path, lines: list[str], end: str = "\r\n"):
    """A monitor CSV of ``lines`` after the header, each ended by ``end`` (the csv
    writer's terminator), the last one too."""
    path.write_text("\r\n".join([",".join(MONITOR_COLUMNS), *lines]) + end, newline="")
    return path


def test_a_whole_monitor_reads_as_written(tmp_path):
    p = tmp_path / "monitor.csv"
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MONITOR_COLUMNS)
        # a sim-failure text with a comma and a quote is quoted by the writer
        w.writerow([200, 0, 1, "1.5", "0.5", 200, 0, 'nan_state, "x"', 3, "1.25"])
        w.writerow([400, 1, 0, "nan", "inf", 20, 1, "", 0, "2.0"])
    r = read_monitor(p)
    assert [x["timesteps"] for x in r] == [200, 400]
    assert r[0]["sim_failure"] == 'nan_state, "x"' and r[0]["davs_fallback"] == 3
    assert r[1]["success"] is True and r[1]["sim_failure"] is None
    (tmp_path / "empty.csv").write_text("")
    assert read_monitor(tmp_path / "empty.csv") == []
    assert read_monitor(_write(tmp_path / "header.csv", [], end="")) == []


def test_an_older_monitor_without_the_later_columns_still_reads(tmp_path):
    p = tmp_path / "monitor.csv"
    p.write_text(",".join(MONITOR_COLUMNS[:7]) + "\n200,0,0,1,1,200,0\n")
    r = read_monitor(p)
    assert r[0]["davs_fallback"] == 0 and r[0]["sim_failure"] is None
    assert r[0]["wall_seconds"] != r[0]["wall_seconds"]  # NaN: not recorded


@pytest.mark.parametrize("tail", ["400,1,0,1.", '400,1,0,1.5,1.0,200,0,"nan_st', "\x00" * 50,
                                  "400,1,0,1.5,0.5,200,1,,0,1"],
                         ids=["cut-in-a-number", "cut-in-a-quoted-field", "nul-filled",
                              "cut-but-parseable"])
def test_a_torn_last_line_is_skipped(tmp_path, caplog, tail):
    p = _write(tmp_path / "monitor.csv", _rows(3) + [tail], end="")
    with caplog.at_level(logging.INFO, logger="davs.experiments.monitor_csv"):
        assert len(read_monitor(p)) == 3
    assert "torn last line 5" in caplog.text


def test_a_stray_quote_is_an_error_naming_the_file_and_line(tmp_path):
    # Without strict parsing the quote swallowed every later row, silently (small file), or
    # raised csv.Error "field larger than field limit" (large file).
    small = _write(tmp_path / "small.csv", _rows(3) + ['800,5,0,"-0.69,x,200,0,,0,17.38']
                   + _rows(4, start=10))
    with pytest.raises(ValueError, match=r"small\.csv, line 5: unexpected end of data"):
        read_monitor(small)
    large = _write(tmp_path / "large.csv", _rows(99) + ['400,5,0,"-0.69,x,200,0,,0,17.38']
                   + _rows(5000, start=100))
    with pytest.raises(ValueError, match=r"large\.csv, line 101: field larger than field "
                                         r"limit \(131072\) \(an unbalanced quote\?\)"):
        read_monitor(large)


@pytest.mark.parametrize("bad,message", [
    ("400,1,0,x,1.0,200,0,,0,1.0", "line 3: return 'x' is not a number"),
    ("400,1.5,0,1,1.0,200,0,,0,1.0", "line 3: episode '1.5' is not an integer"),
    ("400,1,0", "line 3: no 'return' field (the row is short)"),
])
def test_a_bad_row_before_the_last_is_an_error(tmp_path, bad, message):
    # Before, such a row was dropped without a word, wherever it was.
    p = _write(tmp_path / "monitor.csv", _rows(1) + [bad] + _rows(2, start=5))
    with pytest.raises(ValueError, match=re.escape(f"monitor CSV {p}, {message}")):
        read_monitor(p)
    # also as the last line when that line is whole (ends in a line break): not a torn write
    p = _write(tmp_path / "last.csv", _rows(1) + [bad])
    with pytest.raises(ValueError, match=re.escape(message)):
        read_monitor(p)


def test_a_bad_header_or_binary_file_is_an_error(tmp_path):
    p = tmp_path / "monitor.csv"
    p.write_text("step,episode\n200,0\n")
    with pytest.raises(ValueError, match=r"monitor\.csv, line 1: the header lacks timesteps, "
                                         r"env, return"):
        read_monitor(p)
    p.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(ValueError, match=re.escape(f"monitor CSV {p}: not text")):
        read_monitor(p)


def test_truncate_keeps_every_row_up_to_the_step_as_it_was(tmp_path):
    # rows end at steps 200, 400, ..., 1000; return and discounted return differ in each
    p = _write(tmp_path / "monitor.csv", _rows(5))
    rows = read_monitor(p)
    assert truncate_monitor(p, 600) == 3  # the episode that ended at step 600 is kept
    assert read_monitor(p) == rows[:3]
    assert [r["return"] for r in rows[:3]] == [0.5, 1.5, 2.5]
    assert [r["discounted_return"] for r in rows[:3]] == [0.25, 1.25, 2.25]


def test_truncate_refuses_a_damaged_monitor_and_leaves_it_alone(tmp_path):
    lines = _rows(2) + ['600,2,0,"1,1,200,0,,0,1'] + _rows(2, start=5)
    p = _write(tmp_path / "monitor.csv", lines)
    before = p.read_bytes()
    with pytest.raises(ValueError, match=r"monitor\.csv, line 4: "):
        truncate_monitor(p, 10**9)
    assert p.read_bytes() == before and not list(tmp_path.glob("*.tmp"))


def test_train_resume_on_a_damaged_monitor_exits_2_with_one_line(tmp_path, capsys,
                                                                 monkeypatch):
    """``--resume`` truncates the monitor to the checkpoint (train.py ``_load_or_build`` ->
    :func:`truncate_monitor`) before training: stand in for the session with that call,
    so that no env or checkpoint is needed."""
    import davs.experiments.train as tr
    from davs.envs.config import CubeBagConfig
    from davs.experiments.config import TrainConfig

    run = tmp_path / "run"
    run.mkdir()
    tr.write_config(run, TrainConfig(env_id="CubeBagClean-v3", method="ppo", omega=None,
                                     env=CubeBagConfig.for_env("CubeBagClean-v3")))
    mon = _write(run / "monitor.csv", _rows(2) + ['600,2,0,"1,1,200,0,,0,1'] + _rows(1))

    def session(cfg, out, **kw):
        assert kw["resume"]
        truncate_monitor(mon, 10**9)
        raise AssertionError("truncate_monitor accepted a damaged monitor")

    monkeypatch.setattr(tr, "train", session)
    assert main(["train", "--resume", "--out", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"davs train: error: monitor CSV {mon}, line 4: unexpected end of "
                          f"data")
