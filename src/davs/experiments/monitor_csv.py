"""The training monitor's CSV: its columns, reader and truncation (no torch, no SB3).

``davs report`` reads monitors through this module, so that it runs where neither torch nor
Stable-Baselines3 is importable. The columns are documented in :mod:`davs.experiments.monitor`.
"""

from __future__ import annotations

import csv
import io
import logging
from pathlib import Path
from typing import Any

from davs.files import write_text_atomic

__all__ = ["MONITOR_COLUMNS", "read_monitor", "truncate_monitor"]

log = logging.getLogger(__name__)

MONITOR_COLUMNS = (
    "timesteps",
    "episode",
    "env",
    "return",
    "discounted_return",
    "length",
    "success",
    "sim_failure",
    "davs_fallback",
    "wall_seconds",
)


#: columns every monitor has; the later ones were added since and default when absent
_REQUIRED_COLUMNS = MONITOR_COLUMNS[:7]


def _parse_row(r: dict[str, str]) -> dict[str, Any]:
    """One monitor row as numbers; ValueError naming the column that does not parse."""
    def num(col: str, kind: type, value: str | None) -> Any:
        if value is None:
            raise ValueError(f"no {col!r} field (the row is short)")
        try:
            return kind(value)
        except ValueError:
            raise ValueError(f"{col} {value[:40]!r} is not "
                             f"{'an integer' if kind is int else 'a number'}") from None

    return {
        "timesteps": num("timesteps", int, r.get("timesteps")),
        "episode": num("episode", int, r.get("episode")),
        "env": num("env", int, r.get("env")),
        "return": num("return", float, r.get("return")),
        "discounted_return": num("discounted_return", float, r.get("discounted_return")),
        "length": num("length", int, r.get("length")),
        "success": bool(num("success", int, r.get("success"))),
        "sim_failure": r.get("sim_failure") or None,
        "davs_fallback": num("davs_fallback", int, r.get("davs_fallback") or "0"),
        "wall_seconds": num("wall_seconds", float, r.get("wall_seconds") or "nan"),
    }


def read_monitor(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a monitor CSV as dicts (numbers parsed; ``sim_failure`` as str or None).

    The last line is skipped when it is torn: unterminated (no line break; the writer ends
    every row with one), as after a hard kill mid-write or while training still appends. An
    empty file has no rows.

    Raises:
        ValueError: the file is not text, its header lacks a column, or a record
            other than a torn last line does not parse (a stray quote, a field over the
            csv module's size limit, a non-numeric number); the message names the file
            and line.
        OSError: the file cannot be read.
    """
    p = Path(path)
    try:
        with open(p, newline="") as fh:
            text = fh.read()
    except UnicodeDecodeError as exc:
        raise ValueError(f"monitor CSV {p}: not text ({exc.reason} at byte {exc.start})") \
            from None
    # Lines as the csv reader counts them (it splits on \r, \n and \r\n), to tell a torn
    # last line from damage further up.
    lines = io.StringIO(text, newline="").readlines()
    torn_tail = bool(lines) and not lines[-1].endswith(("\n", "\r"))
    # strict: an unbalanced quote is an error, not a field that silently swallows the rows
    # after it.
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    header: list[str] | None = None
    rows = []
    while True:
        start = reader.line_num + 1
        try:
            fields = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            if torn_tail and start == len(lines):
                log.info("monitor CSV %s: skipped the torn last line %d", p, start)
                break
            # In strict mode the csv module fails on quoting (or a field over its size limit,
            # which a stray quote makes of the rest of the file).
            raise ValueError(f"monitor CSV {p}, line {start}: {exc} (an unbalanced "
                             f"quote?)") from None
        if not fields:
            continue  # a blank line
        last = torn_tail and reader.line_num == len(lines)
        if header is None:
            missing = [c for c in _REQUIRED_COLUMNS if c not in fields]
            if missing and last:
                break  # the header itself torn: nothing recorded yet
            if missing:
                raise ValueError(f"monitor CSV {p}, line {start}: the header lacks "
                                 f"{', '.join(missing)}")
            header = fields
            continue
        if last:
            # The writer ends every row with a line break, so an unterminated last row is
            # torn even when it parses: cut inside its last fields (wall_seconds "14.52" cut
            # to "1"), it would read as wrong numbers, and a resume would write them back.
            log.info("monitor CSV %s: skipped the torn last line %d", p, start)
            break
        try:
            rows.append(_parse_row(dict(zip(header, fields, strict=False))))
        except ValueError as exc:
            raise ValueError(f"monitor CSV {p}, line {start}: {exc}") from None
    return rows


def truncate_monitor(path: str | Path, max_timesteps: int) -> int:
    """Drop rows recorded after ``max_timesteps`` (episodes of a segment lost by an
    interruption, redone after ``--resume``); returns the number of rows kept."""
    p = Path(path)
    if not p.exists():
        return 0
    rows = read_monitor(p)
    keep = [r for r in rows if r["timesteps"] <= max_timesteps]
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(MONITOR_COLUMNS)
    for r in keep:
        w.writerow([r["timesteps"], r["episode"], r["env"], f"{r['return']:.6g}",
                    f"{r['discounted_return']:.6g}", r["length"], int(r["success"]),
                    r["sim_failure"] or "", r["davs_fallback"], f"{r['wall_seconds']:.2f}"])
    write_text_atomic(p, buf.getvalue(), newline="")
    if len(keep) < len(rows):
        log.info("monitor: dropped %d episodes recorded after step %d", len(rows) - len(keep),
                 max_timesteps)
    return len(keep)
