"""Tables and learning curves in the paper's format from evaluation JSONs and run directories.

:func:`build_report` searches a directory tree for

* evaluation JSONs written by :func:`davs.experiments.evaluate.evaluate` (``meta`` + ``summary``
  + ``episodes``), grouped by (env, camera birth, EE birth, dynamics, shape, variant,
  method, omega); each cell averages the per-seed summaries over the training seeds found,
  one evaluation per seed (the one with the most episodes: a shorter extra evaluation of the
  same checkpoint, e.g. a ``--trace`` run, never counts as a second seed);
* run directories (``config.json`` + ``monitor.csv``), whose training episodes give the
  learning curves (paper Fig. 4): success rate, episode length and total discounted reward
  against env steps, each run smoothed by a moving average over episodes, then mean +- std
  over seeds.

The *variant* of a run is every env option it trained with that differs from its env id's
defaults, other than the birth modes, dynamics and shape (which have their own columns), e.g.
``camera_max_step_deg=5``. Runs of different variants are never averaged together, and the
paper's two table layouts hold the default variant only; the others appear in the list of
every group and in curves of their own.

Outputs in ``out``: ``tables.md`` (Table 1 layout: rows dynamics x method, columns birth
modes, CubeBagClean; Table 2 layout: methods x envs; and a list of every evaluation group),
``summary.json`` (the aggregated numbers) and ``curves_*.png``.

Cells read ``Episode Length / Reward / Success %`` (the paper's ``↓ / ↑ / ↑``), with the number
of training seeds averaged in brackets. Table 2's birth mode is not stated in the paper; here
it is random camera + random end-effector, seen dynamics, training shape.
"""

from __future__ import annotations

import json
import logging
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from davs.env_specs import ALL_ENV_IDS, LATEST_VERSION, env_id_for, env_spec
from davs.envs.config import CubeBagConfig
from davs.experiments.config import method_label

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "build_report", "find_evals", "find_runs",
           "variant"]

log = logging.getLogger(__name__)

BIRTHS = (("fixed", "fixed"), ("random", "fixed"), ("fixed", "random"), ("random", "random"))
BIRTH_LABELS = ("Fix Cam, Fix EE", "Rand Cam, Fix EE", "Fix Cam, Rand EE", "Rand Cam, Rand EE")
CONDITIONS = (("Seen", "seen", "train"), ("New Dynamics", "new", "train"),
              ("New Shapes", "seen", "unseen"))
METHOD_ORDER = ("ppo", "davs", "vs", "static")

#: the paper's Table 1 (CubeBagClean): condition -> method -> 4 births (length, reward, %)
PAPER_TABLE1: dict[str, dict[str, list[tuple[float, float, float]]]] = {
    "Seen": {
        "ppo": [(200.0, 0.3, 0.0), (104.4, 9561.8, 66.0), (164.7, 3537.0, 23.0),
                (110.5, 8958.9, 49.0)],
        "davs": [(39.0, 16107.1, 100.0), (64.0, 13600.7, 84.0), (35.24, 16483.2, 95.0),
                 (90.1, 10998.6, 61.0)],
    },
    "New Dynamics": {
        "ppo": [(200.0, 0.2, 0.0), (116.4, 8359.0, 59.0), (152.0, 4796.1, 30.0),
                (114.5, 8557.1, 46.0)],
        "davs": [(54.4, 14565.6, 91.0), (84.6, 11541.6, 73.0), (39.7, 16035.9, 94.0),
                 (80.7, 11943.3, 66.0)],
    },
    "New Shapes": {
        "ppo": [(188.8, 1125.0, 11.9), (122.5, 7750.1, 50.5), (95.6, 10439.2, 70.5),
                (101.5, 9859.9, 58.8)],
        "davs": [(97.9, 10213.0, 66.4), (98.2, 10184.4, 63.1), (38.7, 16141.4, 93.4),
                 (72.7, 12734.3, 80.6)],
    },
}
#: the paper's Table 2: row -> (Clean (L, R, %), Obst (L, R, %), total %)
PAPER_TABLE2: dict[str, tuple[tuple[float, float, float], tuple[float, float, float], float]] = {
    "w/o DAVS": ((137.6, 6248.0, 36.0), (87.2, 11539.5, 65.0), 50.5),
    "DAVS (ω=0)": ((32.0, 16824.8, 99.0), (143.8, 5739.8, 36.0), 67.5),
    "DAVS (ω=0.5)": ((59.6, 13950.7, 82.0), (90.4, 10760.6, 59.0), 71.5),
    "DAVS (ω=1)": ((62.7, 13740.9, 78.0), (68.3, 13536.2, 75.0), 76.5),
    "VS": ((35.4, 16107.7, 96.0), (137.5, 5348.4, 34.0), 65.0),
}


# ---------------------------------------------------------------------------- discovery
_KNOWN_IDS = frozenset(ALL_ENV_IDS)


def _is_eval(d: Any) -> bool:
    return (isinstance(d, dict) and isinstance(d.get("meta"), dict)
            and isinstance(d.get("summary"), dict) and "env_id" in d["meta"]
            and "method" in d["meta"])


def find_evals(root: str | Path) -> list[dict[str, Any]]:
    """Every evaluation JSON under ``root`` (others are skipped), with ``_path`` added."""
    out = []
    for p in sorted(Path(root).rglob("*.json")):
        if p.name in ("config.json", "meta.json", "summary.json"):
            continue
        try:
            with open(p) as fh:
                d = json.load(fh)
        except (OSError, ValueError):
            continue
        if _is_eval(d):
            d["_path"] = str(p)
            out.append(d)
    return out


def find_runs(root: str | Path) -> list[tuple[dict[str, Any], Path]]:
    """``(config dict, monitor.csv path)`` of every run directory under ``root``."""
    out = []
    for cfg_path in sorted(Path(root).rglob("config.json")):
        mon = cfg_path.parent / "monitor.csv"
        if not mon.exists():
            continue
        try:
            with open(cfg_path) as fh:
                cfg = json.load(fh)
            cfg["env"]["camera_birth"]  # noqa: B018 - validates the layout
        except (OSError, ValueError, KeyError, TypeError):
            continue
        out.append((cfg, mon))
    return out


# ---------------------------------------------------------------------------- aggregation
#: env options with a column of their own, so never part of the variant
_FACTOR_FIELDS = frozenset({"camera_birth", "ee_birth", "dynamics", "shape", "obstacle",
                            "task_version"})


def _canon(v: Any) -> Any:
    return [_canon(x) for x in v] if isinstance(v, list | tuple) else v


def variant(env_id: str, env: dict[str, Any] | None) -> str:
    """The env options of ``env`` (a :meth:`CubeBagConfig.to_dict`) that differ from
    ``env_id``'s defaults, as ``"name=value, ..."`` sorted by name; ``""`` for none.

    Options unknown to this version of davs count as differences, so that a run is never
    silently averaged with runs of another task.
    """
    if not env or env_id not in _KNOWN_IDS:
        return ""
    defaults = CubeBagConfig.for_env(env_id).to_dict()
    diff = []
    for k in sorted(env):
        if k in _FACTOR_FIELDS:
            continue
        v = _canon(env[k])
        if k not in defaults or v != _canon(defaults[k]):
            diff.append(f"{k}={_fmt_value(v)}")
    return ", ".join(diff)


def _fmt_value(v: Any) -> str:
    if isinstance(v, list):
        return "(" + ",".join(_fmt_value(x) for x in v) + ")"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _key(meta: dict[str, Any]) -> tuple:
    omega = meta.get("omega")
    # The variant of the training env: a policy trained at another camera tempo is another
    # cell, even when evaluated on the same env id.
    env = meta.get("train_env") or meta.get("env")
    return (meta["env_id"], meta.get("camera_birth"), meta.get("ee_birth"),
            meta.get("dynamics", "seen"), meta.get("shape", "train"),
            variant(meta.get("train_env_id", meta["env_id"]), env), meta["method"],
            None if omega is None else float(omega))


def _one_per_seed(es: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One evaluation per training seed: the one with the most episodes (then the first
    path), so that an extra, shorter evaluation of a checkpoint never counts as a seed.
    Scripted policies have no training seed: each of their evaluations counts."""
    def n(e: dict[str, Any]) -> int:
        return int(e["summary"].get("episodes", 0))

    best: dict[Any, dict[str, Any]] = {}
    for e in es:
        s = e["meta"].get("train_seed")
        if s is not None and (s not in best or n(e) > n(best[s])):
            best[s] = e
    kept = [e for e in es if e["meta"].get("train_seed") is None] + list(best.values())
    for e in es:
        if e not in kept:
            log.info("report: skipped %s (seed %s is %s)", e["_path"],
                     e["meta"]["train_seed"], best[e["meta"]["train_seed"]]["_path"])
    return kept


def aggregate(evals: list[dict[str, Any]]) -> dict[tuple, dict[str, Any]]:
    """Group evaluations and average their summaries over training seeds (one evaluation
    per seed: :func:`_one_per_seed`)."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for e in evals:
        groups[_key(e["meta"])].append(e)
    out = {}
    for k, es in groups.items():
        es = _one_per_seed(es)
        sr = [float(e["summary"]["success_rate"]) for e in es]
        ml = [float(e["summary"]["mean_length"]) for e in es]
        mr = [float(e["summary"]["mean_reward"]) for e in es]
        out[k] = {
            "env_id": k[0], "camera_birth": k[1], "ee_birth": k[2], "dynamics": k[3],
            "shape": k[4], "variant": k[5], "method": k[6], "omega": k[7],
            "n_seeds": len(es),
            "train_seeds": sorted({e["meta"].get("train_seed") for e in es},
                                  key=lambda s: (s is None, s)),
            "episodes": int(sum(int(e["summary"].get("episodes", 0)) for e in es)),
            "success_rate": float(np.mean(sr)),
            "success_rate_std": float(np.std(sr)),
            "mean_length": float(np.mean(ml)),
            "mean_reward": float(np.mean(mr)),
            "files": [e["_path"] for e in es],
        }
    return out


def _cell(a: dict[str, Any] | None) -> str:
    if a is None:
        return "–"
    return (f"{a['mean_length']:.1f} / {a['mean_reward']:.1f} / "
            f"{100 * a['success_rate']:.1f} [{a['n_seeds']}]")


def _paper_cell(t: tuple[float, float, float]) -> str:
    return f"{t[0]:g} / {t[1]:g} / {t[2]:g}"


def _methods_present(agg: dict[tuple, dict], pred) -> list[tuple[str, float | None]]:
    ms = {(a["method"], a["omega"]) for a in agg.values() if pred(a)}
    return sorted(ms, key=lambda m: (METHOD_ORDER.index(m[0]) if m[0] in METHOD_ORDER
                                     else 99, m[0], -1.0 if m[1] is None else m[1]))


def table1(agg: dict[tuple, dict], version: int = LATEST_VERSION) -> str:
    """Table 1 layout (CubeBagClean at task ``version``): rows dynamics x method, columns
    birth modes."""
    env = env_id_for(False, version)
    methods = _methods_present(agg, lambda a: a["env_id"] == env and not a["variant"])
    lines = [
        f"**Table 1 layout: {env}.** Episode Length ↓ / Reward ↑ / Success % ↑ "
        "[training seeds averaged]; evaluation scenes as recorded in each JSON.",
        "",
        "| Dynamics | Method | " + " | ".join(BIRTH_LABELS) + " |",
        "|---|---|" + "---|" * len(BIRTHS),
    ]
    any_row = False
    for label, dyn, shape in CONDITIONS:
        for m, w in methods:
            cells = [_cell(agg.get((env, cam, ee, dyn, shape, "", m, w)))
                     for cam, ee in BIRTHS]
            if all(c == "–" for c in cells):
                continue
            any_row = True
            lines.append(f"| {label} | {method_label(m, w)} | " + " | ".join(cells) + " |")
    if not any_row:
        lines.append("| – | – | " + " | ".join("–" for _ in BIRTHS) + " |")
    lines += ["", "Paper (Table 1), for comparison:", "",
              "| Dynamics | Method | " + " | ".join(BIRTH_LABELS) + " |",
              "|---|---|" + "---|" * len(BIRTHS)]
    for label, _, _ in CONDITIONS:
        for m in ("ppo", "davs"):
            row = PAPER_TABLE1[label][m]
            lines.append(f"| {label} | {method_label(m, 1.0)} | "
                         + " | ".join(_paper_cell(t) for t in row) + " |")
    return "\n".join(lines)


def table2(agg: dict[tuple, dict], version: int = LATEST_VERSION) -> str:
    """Table 2 layout: methods x envs (task ``version``), random camera + random EE, seen
    dynamics, train shape."""
    envs = (env_id_for(False, version), env_id_for(True, version))

    def pred(a):
        return a["env_id"] in envs and not a["variant"] and (
            a["camera_birth"], a["ee_birth"], a["dynamics"], a["shape"]
        ) == ("random", "random", "seen", "train")

    methods = _methods_present(agg, pred)
    lines = [
        f"**Table 2 layout: {envs[0]}, {envs[1]}.** Episode Length ↓ / Reward ↑ / "
        "Success % ↑ [training seeds averaged]. The paper does not state Table 2's birth "
        "mode: these cells use a **random camera and a random end-effector** birth (seen "
        "dynamics, training shape). Total is the mean of the two success rates.",
        "",
        "| Method | CubeBagClean | CubeBagObst | Total (%) ↑ |",
        "|---|---|---|---|",
    ]
    if not methods:
        lines.append("| – | – | – | – |")
    for m, w in methods:
        cells = [agg.get((e, "random", "random", "seen", "train", "", m, w)) for e in envs]
        total = ("–" if any(c is None for c in cells)
                 else f"{100 * np.mean([c['success_rate'] for c in cells]):.1f}")
        lines.append(f"| {method_label(m, w)} | {_cell(cells[0])} | {_cell(cells[1])} | "
                     f"{total} |")
    lines += ["", "Paper (Table 2), for comparison:", "",
              "| Method | CubeBagClean | CubeBagObst | Total (%) ↑ |", "|---|---|---|---|"]
    for label, (c, o, t) in PAPER_TABLE2.items():
        lines.append(f"| {label} | {_paper_cell(c)} | {_paper_cell(o)} | {t:g} |")
    return "\n".join(lines)


def all_groups_table(agg: dict[tuple, dict]) -> str:
    lines = ["**All evaluation groups found.**", "",
             "| Env | Camera | EE | Dynamics | Shape | Variant | Method | Seeds | Episodes | "
             "Length ↓ | Reward ↑ | Success % ↑ |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for k in sorted(agg, key=lambda k: tuple(str(x) for x in k)):
        a = agg[k]
        seeds = ",".join(str(s) for s in a["train_seeds"])
        lines.append(
            f"| {a['env_id']} | {a['camera_birth']} | {a['ee_birth']} | {a['dynamics']} | "
            f"{a['shape']} | {a['variant'] or 'default'} | "
            f"{method_label(a['method'], a['omega'])} | {seeds} | "
            f"{a['episodes']} | {a['mean_length']:.1f} | {a['mean_reward']:.1f} | "
            f"{100 * a['success_rate']:.1f} ± {100 * a['success_rate_std']:.1f} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- curves
#: monitor.csv columns of the three curve panels, left to right
CURVE_COLUMNS = ("success", "length", "discounted_return")


def _slug(text: str) -> str:
    """``"camera_max_step_deg=5, x=(1,2)"`` -> ``"camera_max_step_deg-5_x-1-2"``."""
    out = "".join(c if c.isalnum() or c in "_." else "-" for c in text.replace(", ", "_"))
    return "-".join(p for p in out.split("-") if p).replace("_-", "_")


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) == 0:
        return x
    w = max(1, min(int(window), len(x)))
    c = np.cumsum(np.insert(x, 0, 0.0))
    out = np.empty(len(x))
    for i in range(len(x)):  # trailing window (shorter at the start)
        lo = max(0, i + 1 - w)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def learning_curves(runs: list[tuple[dict, Path]], out_dir: Path, smooth: int) -> list[Path]:
    """One PNG per (env, births, dynamics, shape, variant): success rate, episode length and
    total discounted reward against env steps."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from davs.experiments.monitor_csv import read_monitor

    groups: dict[tuple, dict[tuple, list[list[dict]]]] = defaultdict(lambda: defaultdict(list))
    for cfg, mon in runs:
        rows = read_monitor(mon)
        if len(rows) < 2:
            continue
        e = cfg["env"]
        gk = (cfg["env_id"], e["camera_birth"], e["ee_birth"], e.get("dynamics", "seen"),
              e.get("shape", "train"), variant(cfg["env_id"], e))
        groups[gk][(cfg["method"], cfg.get("omega"))].append(rows)
    paths = []
    for gk, methods in sorted(groups.items(), key=lambda kv: str(kv[0])):
        fig = Figure(figsize=(14, 3.8))
        FigureCanvasAgg(fig)
        axes = fig.subplots(1, 3)
        for (m, w), seeds in sorted(methods.items(), key=lambda kv: str(kv[0])):
            t_max = min(r[-1]["timesteps"] for r in seeds)
            t_min = max(r[0]["timesteps"] for r in seeds)
            grid = np.linspace(t_min, max(t_max, t_min), 200)
            for ax, col in zip(axes, CURVE_COLUMNS, strict=True):
                curves = []
                for rows in seeds:
                    t = np.array([r["timesteps"] for r in rows], dtype=float)
                    y = _smooth(np.array([r[col] for r in rows], dtype=float), smooth)
                    curves.append(np.interp(grid, t, y))
                c = np.array(curves)
                mu = c.mean(axis=0)
                sd = c.std(axis=0) if len(c) > 1 else np.zeros_like(mu)
                label = f"{method_label(m, w)} (n={len(seeds)})"
                line, = ax.plot(grid, mu, label=label)
                ax.fill_between(grid, mu - sd, mu + sd, alpha=0.2, color=line.get_color())
        axes[0].set_ylabel("success rate ↑")
        axes[0].set_ylim(-0.03, 1.03)
        axes[1].set_ylabel("episode length ↓")
        axes[2].set_ylabel("total discounted reward ↑")
        for ax in axes:
            ax.set_xlabel("env steps")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        env, cam, ee, dyn, shape, var = gk
        fig.suptitle(f"{env}{f' [{var}]' if var else ''}: {cam} camera, {ee} EE, {dyn} "
                     f"dynamics, {shape} shape "
                     f"(moving average over {smooth} episodes, mean ± std over seeds)",
                     fontsize=9)
        fig.tight_layout()
        name = f"curves_{env}_{cam}cam_{ee}ee"
        if (dyn, shape) != ("seen", "train"):
            name += f"_{dyn}_{shape}"
        if var:
            name += "_" + _slug(var)
        p = out_dir / f"{name}.png"
        fig.savefig(p, dpi=110)
        paths.append(p)
    return paths


def build_report(runs_dir: str | Path, out_dir: str | Path, smooth: int = 50) -> dict[str, str]:
    """Write ``tables.md``, ``summary.json`` and learning-curve PNGs; returns their paths.

    Raises:
        ValueError: ``runs_dir`` does not exist or holds neither evaluations nor runs.
    """
    root = Path(runs_dir)
    if not root.is_dir():
        raise ValueError(f"--runs {root} is not a directory")
    if smooth < 1:
        raise ValueError(f"smooth must be >= 1, got {smooth}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    evals = find_evals(root)
    runs = find_runs(root)
    if not evals and not runs:
        raise ValueError(f"no evaluation JSONs or run directories (config.json + monitor.csv) "
                         f"under {root}")
    agg = aggregate(evals)
    files: dict[str, str] = {}
    # One pair of tables per task version found (newest first; the latest if none).
    versions = sorted({env_spec(a["env_id"]).version for a in agg.values()
                       if a["env_id"] in _KNOWN_IDS} or {LATEST_VERSION}, reverse=True)
    md = ["# DAVS reproduction: results", "",
          f"Built from {len(evals)} evaluation file(s) and {len(runs)} run(s) under `{root}`.",
          ""]
    for v in versions:
        md += [table1(agg, v), "", table2(agg, v), ""]
    md += [all_groups_table(agg), ""]
    p = out / "tables.md"
    p.write_text("\n".join(md))
    files["tables"] = str(p)
    s = out / "summary.json"
    def _clean(x):  # NaN (e.g. a CI of one seed) is not JSON: write null
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: _clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [_clean(v) for v in x]
        return x

    with open(s, "w") as fh:
        json.dump([_clean(dict(a)) for a in agg.values()], fh, indent=1, allow_nan=False,
                  default=str)
    files["summary"] = str(s)
    for i, c in enumerate(learning_curves(runs, out, smooth)):
        files[f"curves{i}"] = str(c)
    return files
