"""The training monitor's CSV: its columns, reader and truncation (no torch, no SB3).

``davs report`` reads monitors through this module, so that it runs where neither torch nor
Stable-Baselines3 is importable. The columns are documented in :mod:`davs.experiments.monitor`.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from pathlib import Path
from typing import Any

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


def read_monitor(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a monitor CSV as dicts (numbers parsed; ``sim_failure`` as str or None)."""
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            try:
                rows.append({
                    "timesteps": int(r["timesteps"]),
                    "episode": int(r["episode"]),
                    "env": int(r["env"]),
                    "return": float(r["return"]),
                    "discounted_return": float(r["discounted_return"]),
                    "length": int(r["length"]),
                    "success": bool(int(r["success"])),
                    "sim_failure": r.get("sim_failure") or None,
                    "davs_fallback": int(r.get("davs_fallback") or 0),
                    "wall_seconds": float(r.get("wall_seconds") or math.nan),
                })
            except (KeyError, TypeError, ValueError):
                continue  # a torn last line after a hard kill
    return rows


def truncate_monitor(path: str | Path, max_timesteps: int) -> int:
    """Drop rows recorded after ``max_timesteps`` (episodes of a segment lost by an
    interruption, redone after ``--resume``); returns the number of rows kept."""
    p = Path(path)
    if not p.exists():
        return 0
    rows = read_monitor(p)
    keep = [r for r in rows if r["timesteps"] <= max_timesteps]
    tmp = p.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MONITOR_COLUMNS)
        for r in keep:
            w.writerow([r["timesteps"], r["episode"], r["env"], f"{r['return']:.6g}",
                        f"{r['discounted_return']:.6g}", r["length"], int(r["success"]),
                        r["sim_failure"] or "", r["davs_fallback"], f"{r['wall_seconds']:.2f}"])
    os.replace(tmp, p)
    if len(keep) < len(rows):
        log.info("monitor: dropped %d episodes recorded after step %d", len(rows) - len(keep),
                 max_timesteps)
    return len(keep)
