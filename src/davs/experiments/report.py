"""Tables and learning curves in the paper's format from evaluation JSONs and run directories.

:func:`build_report` searches a directory tree for

* evaluation JSONs written by :func:`davs.experiments.evaluate.evaluate` (``meta`` + ``summary``
  + ``episodes``), grouped by (task trained on, task evaluated on, camera birth, EE birth,
  dynamics, shape, variant, method, omega) (:class:`GroupKey`); each cell averages the
  per-run summaries over the runs found, one evaluation of each run's final checkpoint
  (below: a shorter extra evaluation of the same checkpoint, e.g. a ``--trace`` run, never
  counts as a second run);
* run directories (``config.json`` + ``monitor.csv``), whose training episodes give the
  learning curves (paper Fig. 4): success rate, episode length and the undiscounted
  episode reward (the number the tables print; the paper's Fig. 4 plots the discounted
  return, which ``monitor.csv`` also holds) against env steps, each run smoothed by a
  moving average over episodes, then mean +- std over runs.

**Runs and tasks** (:func:`_place`, once for every table):

* *A run is its folder* (a ``config.json`` of a training run), not its training seed: two
  folders of seed 0 (results/v3's and a later grid's) are two runs. An evaluation in a run
  folder is of that run, and must be of its policy (method, seed, training env), or the
  report refuses it. One elsewhere (a ``trace/`` folder) is of the run folder its
  ``meta.checkpoint`` names (``RUN/final``, ``RUN/checkpoints/step_*``), matched by the
  longest shared tail of the two paths (at least the run's folder and its cell's), so that
  a checkpoint path of another clone or machine still finds its run here. One whose run is
  not found is a run of its own, named by its checkpoint's run path (or, naming none, by
  its own path); each evaluation of a scripted policy is one too, unless it repeats a
  scene of a longer one in its group (the oracle's 20-scene trace beside its 100-scene
  evaluation): then it is left out whole.
* *Cells are tasks, by training*: a run is grouped by the env id it was *trained* on (its
  ``config.json``; without a run folder ``meta.train_env_id``), mapped through
  :func:`davs.env_specs.task_id`, not by the env id it was evaluated on. Ids declared one
  task (:data:`davs.env_specs.SAME_TASK`: CubeBagClean-v3, -v4, -v5) pool, labelled with the
  newest id of their set, so that the paper's layouts of that version find them; any other
  id is another task. A policy evaluated on another task than it trained on is a group of
  its own (``on``, "evaluated on ..."), never in the paper's layouts.
* *Which evaluation* (:func:`_one_per_run`): the tables use an evaluation of the run's
  *final* checkpoint: of ``final/``'s step count (``RUN/final/meta.json`` against the
  evaluation's ``meta.num_timesteps``; without the one or the other, of a checkpoint path
  named ``final``; an evaluation naming neither is taken to be). Of several, the file the
  plan names for that setting (``eval.json`` for seen dynamics: the grid records it,
  ``meta.grid``, and it lies in its run's folder under that name), else the one with the
  most episodes. An evaluation of any other checkpoint (an earlier step, or a final/ since
  retrained) appears only in ``runs.md``, in a row of its own labelled with its step.
* *Budgets*: a cell whose runs trained different step counts (the step of each run's
  evaluated final checkpoint) is marked ``†`` in every table that shows it (Table 1,
  Table 2, the list of every group, ``runs.md``'s pooled row, ``comparison.md``'s rows,
  whose runs are both methods'), with a line naming the range ("budgets differ: 256–640
  steps"); ``summary.json`` gives each row's ``steps``, run by run, and
  ``comparison.json`` each method's (``davs_steps``, ``ppo_steps``). A run whose
  evaluation records no step count is not compared.
* The paper's two layouts are drawn for each task version that a policy was trained and
  evaluated on, each once (:func:`_layouts`); a layout's column is the task of that
  version's id (Table 1 of v3 is CubeBagClean-v5's, and is drawn once).

The *variant* of a run is every env option it trained with that differs from its env id's
defaults, other than the birth modes, dynamics and shape (which have their own columns), e.g.
``camera_max_step_deg=5``. Runs of different variants are never averaged together, and the
paper's two table layouts hold the default variant only; the others appear in the list of
every group and in curves of their own.

Outputs in ``out``: ``tables.md`` (the paper's Table 1, its per-seed table, Table 2, with
the oracle's rows and, given ``--probe``, the probe's T6 per birth cell; and a list of every
evaluation group), ``summary.json`` (the aggregated numbers, with each row's runs, training
seeds, training env ids, steps, pooled numbers and runs one by one), ``runs.md``,
``learning.md`` with ``learning.json`` (and the extension rule per cell,
:func:`extension_rule`), ``behaviour.md`` (:func:`behaviour_table`: what the traced
evaluations' policies did), ``comparison.md`` with ``comparison.json`` (does DAVS beat PPO,
:func:`davs_vs_ppo`), ``shapes.md`` with ``shapes.json`` (the unseen shapes each policy
fails on, :func:`shape_results`), given ``--compare`` ``compare.md`` with ``compare.json``
(the budget check, :func:`compare_groups`), and ``curves_*.png``. They are computed in full
before any is written, then replace the old ones together (:func:`build_report`): ``out``
never mixes two reports. A runs folder without a single evaluation is
:class:`NoEvaluations`, and nothing is written.

Inputs are checked where they are read: an evaluation JSON (:func:`find_evals`), a run's
``config.json`` (:func:`find_runs`) or a ``monitor.csv``
(:func:`davs.experiments.monitor_csv.read_monitor`) with a missing or mistyped field is a
``ValueError`` naming the file and the field (or line). A ``*.json`` that does not parse is
skipped with a warning.

``runs.md`` (:func:`runs_table`) has one table per cell (tasks, births, dynamics, shape,
variant): a row per method and run (the evaluation :func:`_one_per_run` keeps), each
naming the run (its folder) and the step count of the checkpoint it evaluated, then a
*pooled* row per method, computed over every kept evaluation's episodes together
(``episodes`` of the JSON) with :func:`davs.experiments.evaluate.summarize`: a Wilson 95 %
interval of the success rate over the pooled episodes and Student t 95 % intervals of the
mean length and mean undiscounted reward, then a row per evaluation of another checkpoint
(its step marked *not final*). An evaluation without per-episode rows shows its stored
summary, and its method's pooled row is ``–``.

``learning.md`` and ``learning.json`` (:func:`learning_stats`, one entry per run directory)
read the training episodes of ``monitor.csv``:

* ``final_steps``: the step count of the run's final checkpoint (``final/meta.json``; None
  while it has none); ``last_episode_step``: the last finished episode's ``timesteps`` (the
  steps of the episodes unfinished at the end are in the one, not the other);
* ``episodes``, ``sim_failures``: the number of episodes and of episodes ended by a
  simulation failure;
* ``first_success_step`` / ``first_success_episode``: ``timesteps`` and monitor ``episode``
  index of the first successful episode (None if none);
* ``steps_to_50`` / ``steps_to_90``: the first ``timesteps`` at which the trailing moving
  average of success over :data:`SUCCESS_WINDOW_EPISODES` episodes (the curves'
  :func:`_smooth`, whatever ``--smooth`` says) is >= 0.5 / >= 0.9, counting only episodes
  with a full window behind them (None if never);
* ``improvement`` (:func:`still_improving`): the episodes that ended in the run's last
  :data:`IMPROVEMENT_WINDOW_STEPS` env steps (``timesteps > last - W``) against those of the
  ``W`` before (``last - 2W < timesteps <= last - W``; from step 0 in a run shorter than
  ``2W``). ``success_diff`` (last minus previous success rate) has Newcombe's hybrid score
  95 % interval (his method 10, built from the two Wilson intervals); ``return_diff`` (last
  minus previous mean undiscounted return) has a Welch t 95 % interval. ``verdict`` is True
  ("still improving") when either interval lies wholly above 0, False otherwise, None (with
  ``reason``) when a window holds fewer than 2 episodes.

The paper's tables (:func:`table1`, :func:`table2`) read ``Episode Length / Reward /
Success %`` (the paper's ``↓ / ↑ / ↑``) pooled over the evaluation episodes of each
entry's runs (:func:`pool`), the number of runs in brackets, their 95 % intervals under
them (Student t for the means, Wilson for the success rate) and the paper's entry on the
row below. Table 1's rows are seen / new dynamics / new shapes x {w/o DAVS, w/ DAVS
(ω = 1)}; a per-seed table follows it. Table 2's births are not stated in the paper;
here they are random camera + random end-effector, seen dynamics, training shape (an
assumption the table states), so that its CubeBagClean w/o DAVS and ω = 1 rows are
Table 1's random/random runs; its Total is the mean of the two success rates, as the
paper's. A ``static`` row on an env with the obstacle carries
:data:`STATIC_OBSTACLE_NOTE`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import textwrap
from collections import defaultdict
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path, PurePath
from typing import Any, NamedTuple

import numpy as np

from davs.env_specs import ALL_ENV_IDS, LATEST_VERSION, env_id_for, env_spec, same_task, task_id
from davs.envs.config import BIRTH_CELLS, CubeBagConfig
from davs.experiments.config import method_label
from davs.experiments.evaluate import EvalEpisode, summarize, wilson_interval

__all__ = ["BEHAVIOUR_COLUMNS", "IMPROVEMENT_WINDOW_STEPS", "PAPER_TABLE1", "PAPER_TABLE2",
           "STATIC_OBSTACLE_NOTE", "SUCCESS_WINDOW_EPISODES", "T6_EXPLORATION", "Extension",
           "Improvement", "LearningStats", "MethodDiff", "NoEvaluations", "Pooled", "Probe",
           "SeedDiff", "ShapeResults", "behaviour_table", "build_report", "compare_groups",
           "comparison_table", "curve_figures", "davs_vs_ppo", "extension_rule", "find_evals",
           "find_runs", "kept_groups", "learning_stats", "learning_table", "pool",
           "read_probe", "read_probes", "runs_table", "shape_name", "shape_results",
           "shapes_table", "steps_label", "still_improving", "variant"]

log = logging.getLogger(__name__)

BIRTHS = (("fixed", "fixed"), ("random", "fixed"), ("fixed", "random"), ("random", "random"))
BIRTH_LABELS = ("Fix Cam, Fix EE", "Rand Cam, Fix EE", "Fix Cam, Rand EE", "Rand Cam, Rand EE")
CONDITIONS = (("Seen", "seen", "train"), ("New Dynamics", "new", "train"),
              ("New Shapes", "seen", "unseen"))
METHOD_ORDER = ("ppo", "davs", "vs", "static")

# Both windows come from issue 20 (the first learning result on task v3), which asks whether a
# run has learnt and whether it has stopped learning, so that a budget is judged on numbers.
#: env steps of each of the two windows of :func:`still_improving`
IMPROVEMENT_WINDOW_STEPS = 10_000
#: episodes of the success moving average behind ``steps_to_50`` / ``steps_to_90``; also the
#: default smoothing of the curves (``--smooth``)
SUCCESS_WINDOW_EPISODES = 50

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
class NoEvaluations(ValueError):  # noqa: N818 - "no evaluations" reads as the CLI says it
    """A report's runs folder holds no evaluation JSON at all: nothing for its tables (the
    CLI's exit 1, "the work itself failed"; a partial grid with some evaluations reports)."""


_KNOWN_IDS = frozenset(ALL_ENV_IDS)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_ci(v: Any) -> bool:
    return v is None or (isinstance(v, list) and len(v) == 2
                         and all(x is None or _is_number(x) for x in v))


def _is_figure(v: Any) -> bool:
    return v is None or (isinstance(v, dict) and "mean" in v
                         and (v["mean"] is None or _is_number(v["mean"])))


_STR = (lambda v: isinstance(v, str), "a string")
_OPT_STR = (lambda v: v is None or isinstance(v, str), "a string or null")
_NUM = (_is_number, "a number")
_OPT_NUM = (lambda v: v is None or _is_number(v), "a number or null")
_INT = (_is_int, "an integer")
_OPT_INT = (lambda v: v is None or _is_int(v), "an integer or null")
_COUNT = (lambda v: _is_int(v) and v >= 0, "an integer >= 0")
_OPT_COUNT = (lambda v: v is None or (_is_int(v) and v >= 0), "an integer >= 0 or null")
_RATE = (lambda v: _is_number(v) and 0 <= v <= 1, "a number in [0, 1]")
_BOOL = (lambda v: isinstance(v, bool), "true or false")
_OPT_OBJ = (lambda v: v is None or isinstance(v, dict), "an object or null")
_CI = (_is_ci, "a [low, high] pair of numbers or null")
_FIGURE = (_is_figure, 'an object with a "mean" number, or null')

# What the report reads of each file, as field -> (required, (check, description)). An
# optional field may be absent; when present it must pass. Each file is checked once, where
# it is read (find_evals, find_runs), so that the tables never meet a mistyped value.
#: an evaluation JSON's ``meta`` (:func:`davs.experiments.evaluate.evaluate`)
_EVAL_META = {
    "env_id": (True, _STR), "method": (True, _STR), "omega": (False, _OPT_NUM),
    "train_seed": (False, _OPT_INT), "camera_birth": (False, _OPT_STR),
    "ee_birth": (False, _OPT_STR), "dynamics": (False, _OPT_STR), "shape": (False, _OPT_STR),
    "train_env_id": (False, _OPT_STR), "env": (False, _OPT_OBJ), "train_env": (False, _OPT_OBJ),
    "checkpoint": (False, _OPT_STR), "num_timesteps": (False, _OPT_COUNT),
    "grid": (False, _OPT_OBJ),
}
#: its ``summary`` (:func:`davs.experiments.evaluate.summarize`)
_EVAL_SUMMARY = {
    "success_rate": (True, _RATE), "mean_length": (True, _NUM), "mean_reward": (True, _NUM),
    "successes": (False, _COUNT), "sim_failures": (False, _OPT_COUNT),
    "success_rate_ci95": (False, _CI), "mean_length_ci95": (False, _CI),
    "mean_reward_ci95": (False, _CI),
}
#: each row of its ``episodes`` (:class:`EvalEpisode`); a row lacking a field is not pooled
_EVAL_EPISODE = {
    "seed": (False, _INT), "success": (False, _BOOL), "length": (False, _COUNT),
    "reward": (False, _NUM), "discounted_return": (False, _NUM),
    "sim_failure": (False, _OPT_STR), "davs_fallback": (False, _INT),
    "shape_index": (False, _OPT_COUNT),
}
#: a run's ``config.json`` (:meth:`davs.experiments.config.TrainConfig.to_dict`) and its
#: ``env``
_RUN_CONFIG = {
    "env_id": (True, _STR), "method": (True, _STR), "omega": (False, _OPT_NUM),
    "seed": (False, _OPT_INT), "total_steps": (False, _COUNT),
}
_RUN_ENV = {
    "camera_birth": (True, _STR), "ee_birth": (True, _STR), "dynamics": (False, _STR),
    "shape": (False, _STR),
}


def _show(v: Any) -> str:
    """``v`` as the JSON file spells it, cut short for a one-line message."""
    t = json.dumps(v, default=str)
    return t if len(t) <= 40 else t[:37] + "..."


def _check(obj: dict[str, Any], spec: dict[str, tuple[bool, tuple[Any, str]]], where: str,
           path: Path) -> None:
    """ValueError ``"<path>: <where>.<field> must be ..., got ..."`` for the first field of
    ``obj`` that ``spec`` refuses."""
    for k, (required, (ok, what)) in spec.items():
        if k not in obj:
            if required:
                raise ValueError(f"{path}: {where} lacks {k!r}")
        elif not ok(obj[k]):
            raise ValueError(f"{path}: {where}.{k} must be {what}, got {_show(obj[k])}")


def _is_eval(d: Any) -> bool:
    """Whether a JSON is an evaluation of ``davs evaluate``: a ``meta`` object naming
    ``env_id`` and ``method``. Its fields are :func:`_check_eval`'s. A ``davs deploy``
    summary (its ``meta`` names the ``backend``) is not: its success is the real loop's
    perceived one, which must not be pooled with the sim's (it read as a cell of its own,
    "None camera, None EE", and went into the pooled rows)."""
    return (isinstance(d, dict) and isinstance(d.get("meta"), dict) and "env_id" in d["meta"]
            and "method" in d["meta"] and "backend" not in d["meta"])


def _check_eval(d: dict[str, Any], path: Path) -> bool:
    """Check what the report reads of evaluation ``d`` (of file ``path``); False for one
    without episodes, which holds nothing to report.

    Raises:
        ValueError: a missing or mistyped field, naming the file and the field.
    """
    _check(d["meta"], _EVAL_META, "meta", path)
    st = d.get("summary")
    if not isinstance(st, dict):
        raise ValueError(f"{path}: summary must be an object, got {_show(st)}")
    if "episodes" in st and not _COUNT[0](st["episodes"]):
        raise ValueError(f"{path}: summary.episodes must be {_COUNT[1]}, got "
                         f"{_show(st['episodes'])}")
    if st.get("episodes") == 0:
        return False
    _check(st, _EVAL_SUMMARY, "summary", path)
    rows = d.get("episodes")
    if rows is not None and not isinstance(rows, list):
        raise ValueError(f"{path}: episodes must be a list, got {_show(rows)}")
    for i, r in enumerate(rows or ()):
        if not isinstance(r, dict):
            raise ValueError(f"{path}: episodes[{i}] must be an object, got {_show(r)}")
        _check(r, _EVAL_EPISODE, f"episodes[{i}]", path)
    b = d.get("behaviour")
    if b is not None:
        if not isinstance(b, dict):
            raise ValueError(f"{path}: behaviour must be an object, got {_show(b)}")
        _check(b, {k: (False, _FIGURE) for _, ks, _ in BEHAVIOUR_COLUMNS for k in ks},
               "behaviour", path)
    return True


def find_evals(root: str | Path) -> list[dict[str, Any]]:
    """Every evaluation JSON under ``root`` (:func:`_is_eval`), with ``_path`` added.

    Other JSONs (records, grid files, the report's own) are skipped, and so is an
    evaluation without episodes. A file that cannot be read or parsed as JSON is skipped
    with a warning: it may be a torn evaluation, but its contents cannot tell.

    Each is also placed (:func:`_place`): the run it is of, and the task that run trained
    on.

    Raises:
        ValueError: an evaluation with a missing or mistyped field (:func:`_check_eval`), a
            run ``config.json`` with one (:func:`_read_run_config`), or an evaluation in a
            run folder that is not of that run's policy.
    """
    out = []
    for p in sorted(Path(root).rglob("*.json")):
        if p.name in ("config.json", "meta.json", "summary.json"):
            continue
        try:
            with open(p) as fh:
                d = json.load(fh)
        except (OSError, ValueError, RecursionError) as exc:
            log.warning("report: skipped %s: not readable JSON (%s)", p, exc)
            continue
        if not _is_eval(d):
            log.debug("report: %s is not an evaluation", p)
            continue
        if not _check_eval(d, p):
            log.warning("report: skipped %s: it holds no episodes", p)
            continue
        d["_path"] = str(p)
        out.append(d)
    _place(out, Path(root))
    return out


def run_finished(run_dir: str | Path, cfg: dict[str, Any]) -> bool:
    """Whether ``run_dir/final`` is a whole checkpoint at the run's step budget (the grid's
    rule for a finished run); a torn or short ``final/`` is not."""
    from davs.experiments.checkpoint import CheckpointError, read_checkpoint

    try:
        final = read_checkpoint(Path(run_dir) / "final")
    except CheckpointError:
        return False
    return final.num_timesteps >= int(cfg.get("total_steps", 0))


def find_runs(root: str | Path, finished_only: bool = False
              ) -> list[tuple[dict[str, Any], Path]]:
    """``(config dict, monitor.csv path)`` of every run directory under ``root``; with
    ``finished_only``, of the finished ones (:func:`run_finished`) only.

    A folder's ``config.json`` beside a ``monitor.csv`` that cannot be parsed, or that is
    not a training run's (no ``env.camera_birth``), is skipped with a warning.

    Raises:
        ValueError: a run's ``config.json`` with a missing or mistyped field, naming it.
    """
    out = []
    for cfg_path in sorted(Path(root).rglob("config.json")):
        mon = cfg_path.parent / "monitor.csv"
        if not mon.exists():
            continue
        cfg = _read_run_config(cfg_path, warn=True)
        if cfg is None or (finished_only and not run_finished(cfg_path.parent, cfg)):
            continue
        out.append((cfg, mon))
    return out


def _read_run_config(cfg_path: Path, warn: bool) -> dict[str, Any] | None:
    """A run's ``config.json``, checked; None for one that does not parse or is not a
    training run's (no ``env.camera_birth``), with a warning if ``warn``.

    Raises:
        ValueError: a training run's config with a missing or mistyped field, naming it.
    """
    try:
        with open(cfg_path) as fh:
            cfg = json.load(fh)
    except (OSError, ValueError, RecursionError) as exc:
        if warn:
            log.warning("report: skipped the run %s: not readable JSON (%s)", cfg_path, exc)
        return None
    if not (isinstance(cfg, dict) and isinstance(cfg.get("env"), dict)
            and "camera_birth" in cfg["env"]):
        if warn:
            log.warning("report: skipped %s: not a training run's config (no "
                        "env.camera_birth)", cfg_path)
        return None
    _check(cfg, _RUN_CONFIG, "config", cfg_path)
    _check(cfg["env"], _RUN_ENV, "env", cfg_path)
    return cfg


# ---------------------------------------------------------------------------- placing
# Which run an evaluation is of, and which task that run trained on: the rules of the module
# docstring ("Runs and tasks"), applied once here; every table reads what _place set.
#: trailing path parts a checkpoint path must share with a run folder to name it: the run's
#: folder and its cell's (``clean_fixcam_fixee/davs_seed0``)
_MIN_SHARED_PARTS = 2


def _checkpoint_run(checkpoint: str) -> PurePath:
    """The run folder a checkpoint path names (``RUN/final``, ``RUN/checkpoints/step_*``
    or either's ``model.zip``); any other path is its own."""
    p = PurePath(checkpoint)
    if p.name == "model.zip":
        p = p.parent
    if p.name == "final":
        return p.parent
    if p.parent.name == "checkpoints":
        return p.parent.parent
    return p


def _of_run(meta: dict[str, Any], cfg: dict[str, Any]) -> bool:
    """Whether an evaluation's ``meta`` can be of the run of config ``cfg``: the same
    method, and training env id and seed where the evaluation records them."""
    tid, seed = meta.get("train_env_id"), meta.get("train_seed")
    return (meta["method"] == cfg["method"] and tid in (None, cfg["env_id"])
            and seed in (None, cfg.get("seed")))


def _shared_tail(a: tuple[str, ...], b: tuple[str, ...]) -> int:
    n = 0
    while n < min(len(a), len(b)) and a[-1 - n] == b[-1 - n]:
        n += 1
    return n


def _match_run(run: PurePath, meta: dict[str, Any], folders: dict[Path, dict[str, Any]],
               path: Path) -> Path | None:
    """The run folder under the report's root that a checkpoint's run path names: the one
    of the same policy sharing the longest tail with it (at least
    :data:`_MIN_SHARED_PARTS`), so that the paths of another clone or machine still match.
    None for none, or for a tie (warned: the evaluation then counts as a run of its own)."""
    scores: dict[int, list[Path]] = defaultdict(list)
    for f, cfg in folders.items():
        k = _shared_tail(f.resolve().parts, run.parts)
        if k >= _MIN_SHARED_PARTS and _of_run(meta, cfg):
            scores[k].append(f)
    if not scores:
        return None
    best = scores[max(scores)]
    if len(best) > 1:
        log.warning("report: %s names the checkpoint of %s, which %d run folders match "
                    "equally (%s): it counts as a run of its own", path, run, len(best),
                    ", ".join(str(f) for f in best))
        return None
    return best[0]


def _rel(p: Path, root: Path) -> str:
    try:
        return p.relative_to(root).as_posix()
    except ValueError:
        return str(p)


def _place(evals: list[dict[str, Any]], root: Path) -> None:
    """Add to each evaluation what the tables read of its run (module docstring, "Runs and
    tasks" and "Which evaluation"): ``_run`` (the run's name: its folder under ``root``),
    ``_train_env_id`` (the env id its policy was trained on; None for a scripted policy),
    ``_variant``, ``_step`` (the step count of the checkpoint evaluated), ``_final``
    (whether that is the run's final checkpoint) and ``_plan`` (whether it is the file a
    plan named for its setting).

    Raises:
        ValueError: an evaluation in a run folder that is not of that run's policy.
    """
    folders = {p.parent: cfg for p in sorted(root.rglob("config.json"))
               if (cfg := _read_run_config(p, warn=False)) is not None}
    for e in evals:
        m, path = e["meta"], Path(e["_path"])
        learned = m.get("train_seed") is not None or bool(m.get("checkpoint"))
        folder = path.parent if learned and path.parent in folders else None
        if folder is not None and not _of_run(m, folders[folder]):
            cfg = folders[folder]
            raise ValueError(
                f"{path}: evaluates a {m['method']} policy (seed {m.get('train_seed')}, "
                f"trained on {m.get('train_env_id')}), but its folder holds the run of "
                f"{cfg['method']} seed {cfg.get('seed')} on {cfg['env_id']}; move it out of "
                "the run folder")
        if folder is None and learned and m.get("checkpoint"):
            folder = _match_run(_checkpoint_run(m["checkpoint"]), m, folders, path)
        e["_step"] = m.get("num_timesteps")
        grid = m.get("grid")
        # The plan's file for its setting: written by a grid into its run's folder, under
        # the name the plan gave it (not a copy elsewhere, nor a file renamed since).
        e["_plan"] = (folder is not None and path.parent == folder
                      and isinstance(grid, dict) and grid.get("file") == path.name)
        if folder is not None:
            cfg = folders[folder]
            e["_run"], e["_train_env_id"] = _rel(folder, root), cfg["env_id"]
            e["_variant"] = variant(cfg["env_id"], cfg["env"])
            e["_final"] = _of_final(m, _final_steps(folder))
            continue
        if m.get("checkpoint"):
            e["_run"] = str(_checkpoint_run(m["checkpoint"]))
        else:  # nothing names its run: the file is its own
            e["_run"] = _rel(path, root)
        e["_train_env_id"] = (m.get("train_env_id") or m["env_id"]) if learned else None
        # The variant of the training env: a policy trained at another camera tempo is
        # another cell, even when evaluated on the same env id.
        e["_variant"] = variant(m.get("train_env_id", m["env_id"]),
                                m.get("train_env") or m.get("env"))
        e["_final"] = not learned or _of_final(m, None)


def _final_steps(run_dir: Path) -> int | None:
    """The step count of ``RUN/final`` (its ``meta.json``; None without a readable one)."""
    try:
        n = json.loads((run_dir / "final" / "meta.json").read_text())["num_timesteps"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return None
    return n if _is_int(n) else None


def _of_final(meta: dict[str, Any], final_steps: int | None) -> bool:
    """Whether an evaluation is of its run's final checkpoint: of its step count when both
    are known; else of a checkpoint named ``final``; an evaluation that names neither its
    step nor its checkpoint (an old file) is taken to be."""
    step, ck = meta.get("num_timesteps"), meta.get("checkpoint")
    if final_steps is not None and step is not None:
        return step == final_steps
    if ck:
        p = PurePath(ck)
        return (p.parent if p.name == "model.zip" else p).name == "final"
    return True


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


class GroupKey(NamedTuple):
    """An evaluation group: the cell (:attr:`cell`) and the policy.

    Attributes:
        env: the task the policy was trained on, named by :func:`davs.env_specs.task_id`
            (a scripted policy's: the task it was evaluated on).
        on: the task it was evaluated on, when that is another ("" otherwise).
        camera_birth, ee_birth, dynamics, shape: the evaluation's.
        variant: :func:`variant` of the training env.
        method, omega: the policy's.
    """

    env: str
    on: str
    camera_birth: str | None
    ee_birth: str | None
    dynamics: str
    shape: str
    variant: str
    method: str
    omega: float | None

    @property
    def cell(self) -> tuple:
        """The key without the policy (method, omega)."""
        return tuple(self)[:7]


def _key(e: dict[str, Any]) -> GroupKey:
    """The group of a placed evaluation (:func:`_place`)."""
    m = e["meta"]
    env = task_id(e["_train_env_id"] or m["env_id"])
    on = task_id(m["env_id"])
    omega = m.get("omega")
    return GroupKey(env, "" if on == env else on, m.get("camera_birth"), m.get("ee_birth"),
                    m.get("dynamics", "seen"), m.get("shape", "train"), e["_variant"],
                    m["method"], None if omega is None else float(omega))


def _one_per_run(es: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One evaluation per run of a group (``_run``, :func:`_place`), of the run's final
    checkpoint: the plan's file for the setting (``_plan``), else the one with the most
    episodes (then the first path), so that an extra, shorter evaluation of a checkpoint
    never counts as another run. Two runs are two run folders, even of one training seed.
    Each evaluation of a scripted policy counts, unless it repeats a scene of one with more
    episodes (then the first path): a 20-scene trace of the oracle beside its 100-scene
    evaluation would count scenes 0-19 twice. One that shares any scene is left out whole;
    one that records no scenes (no episode seeds, no ``seed_start``) counts. Evaluations of
    other checkpoints are not kept (``runs.md`` lists them apart)."""
    def rank(e: dict[str, Any]) -> tuple[bool, int]:
        return e["_plan"], int(e["summary"].get("episodes", 0))

    best: dict[str, dict[str, Any]] = {}
    for e in es:
        r = e["_run"]
        if e["_final"] and (r not in best or rank(e) > rank(best[r])):
            best[r] = e
    for e in es:
        if not e["_final"]:
            log.info("report: %s is of step %s, not of the final checkpoint of the run %s: "
                     "runs.md only", e["_path"], e["_step"], e["_run"])
        elif best[e["_run"]] is not e:
            log.info("report: %s is not counted: %s is the evaluation of the run %s in its "
                     "group", e["_path"], best[e["_run"]]["_path"], e["_run"])
    seen: set[int] = set()
    for e in sorted((e for e in best.values() if e["_train_env_id"] is None),
                    key=lambda e: (-int(e["summary"].get("episodes", 0)), e["_path"])):
        scenes = _scene_seeds(e)
        if scenes & seen:
            log.info("report: %s is not counted: it repeats scenes of a longer evaluation of "
                     "the same scripted policy in its group", e["_path"])
            del best[e["_run"]]
        else:
            seen |= scenes
    return sorted(best.values(), key=_run_order)


def _scene_seeds(e: dict[str, Any]) -> set[int]:
    """The scene seeds of an evaluation: its episodes' ``seed``, else ``seed_start`` and
    the episode count of its meta and summary (empty when neither says)."""
    seeds = {ep["seed"] for ep in e.get("episodes") or () if isinstance(ep.get("seed"), int)}
    if seeds:
        return seeds
    start, n = e["meta"].get("seed_start"), e["summary"].get("episodes")
    return set(range(start, start + n)) if isinstance(start, int) and isinstance(n, int) else set()


def _run_order(e: dict[str, Any]) -> tuple:
    s = e["meta"].get("train_seed")
    return (s is None, s or 0, e["_run"], e["_path"])


def kept_groups(evals: list[dict[str, Any]]) -> dict[GroupKey, list[dict[str, Any]]]:
    """Placed evaluations (:func:`find_evals`) by group, one per run (:func:`_one_per_run`);
    a group whose evaluations are all of other checkpoints than the final ones is left
    out."""
    groups: dict[GroupKey, list[dict[str, Any]]] = defaultdict(list)
    for e in evals:
        groups[_key(e)].append(e)
    return {k: kept for k, es in groups.items() if (kept := _one_per_run(es))}


def aggregate(evals: list[dict[str, Any]],
              kept: dict[GroupKey, list[dict[str, Any]]] | None = None
              ) -> dict[GroupKey, dict[str, Any]]:
    """Group placed evaluations (:func:`find_evals`) and average their summaries over the
    group's runs (one evaluation per run: :func:`_one_per_run`); ``kept`` is
    :func:`kept_groups` of ``evals`` when already computed."""
    out = {}
    for k, es in (kept_groups(evals) if kept is None else kept).items():
        sr = [float(e["summary"]["success_rate"]) for e in es]
        ml = [float(e["summary"]["mean_length"]) for e in es]
        mr = [float(e["summary"]["mean_reward"]) for e in es]
        out[k] = {
            "env_id": k.env, "evaluated_on": k.on or k.env, "camera_birth": k.camera_birth,
            "ee_birth": k.ee_birth, "dynamics": k.dynamics, "shape": k.shape,
            "variant": k.variant, "method": k.method, "omega": k.omega,
            "n_seeds": len(es),
            "runs": [e["_run"] for e in es],
            "train_seeds": [e["meta"].get("train_seed") for e in es],
            "train_env_ids": sorted({e["_train_env_id"] for e in es} - {None}),
            "steps": [e["_step"] for e in es],
            "steps_differ": len(_known([e["_step"] for e in es])) > 1,
            "episodes": int(sum(int(e["summary"].get("episodes", 0)) for e in es)),
            "success_rate": float(np.mean(sr)),
            # the runs' spread (sample: n - 1, as comparison.md's seed level); None for one
            "success_rate_std": float(np.std(sr, ddof=1)) if len(sr) > 1 else None,
            "mean_length": float(np.mean(ml)),
            "mean_reward": float(np.mean(mr)),
            "files": [e["_path"] for e in es],
            "pooled": asdict(pool(es)),
            "per_run": [{"run": e["_run"], "seed": e["meta"].get("train_seed"),
                         "step": e["_step"], **_run_summary(e)} for e in es],
        }
    return out


@dataclass(frozen=True)
class Pooled:
    """A table entry: a group's final evaluations (one per run, :func:`_one_per_run`)
    pooled over their episodes (paper Tables 1-2: length ↓ / reward ↑ / success ↑).

    Attributes:
        runs: runs pooled.
        episodes: episodes pooled.
        successes: successful episodes among them.
        success_rate: ``successes / episodes``.
        success_ci95: its Wilson 95 % interval.
        mean_length, mean_reward: means over the pooled episodes (reward undiscounted).
        length_ci95, reward_ci95: their Student t 95 % intervals (None for one episode).
        from_episodes: False when an evaluation has no per-episode rows: the entry is then
            the mean of the runs' summaries, without intervals.
    """

    runs: int
    episodes: int
    successes: int | None
    success_rate: float
    success_ci95: tuple[float, float] | None
    mean_length: float
    length_ci95: tuple[float, float] | None
    mean_reward: float
    reward_ci95: tuple[float, float] | None
    from_episodes: bool


def _interval(ci: Any) -> tuple[float, float] | None:
    if isinstance(ci, list | tuple) and len(ci) == 2 and None not in ci:
        return float(ci[0]), float(ci[1])
    return None


def pool(es: list[dict[str, Any]]) -> Pooled:
    """:class:`Pooled` of a group's kept evaluations ``es`` (at least one)."""
    eps_per_run = [_episodes(e) for e in es]
    if all(eps is not None for eps in eps_per_run):
        st = summarize([ep for eps in eps_per_run for ep in eps])
        return Pooled(len(es), st["episodes"], st["successes"], st["success_rate"],
                      _interval(st["success_rate_ci95"]), st["mean_length"],
                      _interval(st["mean_length_ci95"]), st["mean_reward"],
                      _interval(st["mean_reward_ci95"]), True)
    sums = [e["summary"] for e in es]
    return Pooled(len(es), int(sum(int(x.get("episodes", 0)) for x in sums)), None,
                  float(np.mean([x["success_rate"] for x in sums])), None,
                  float(np.mean([x["mean_length"] for x in sums])), None,
                  float(np.mean([x["mean_reward"] for x in sums])), None, False)


def _run_summary(e: dict[str, Any]) -> dict[str, Any]:
    """One kept evaluation's episodes, successes, success rate, mean length and reward,
    with their 95 % intervals (from its episodes, else its stored summary: the intervals
    it stored, if any), and its file."""
    eps = _episodes(e)
    st = summarize(eps) if eps is not None else e["summary"]
    return {"episodes": int(st.get("episodes", 0)), "successes": st.get("successes"),
            "success_rate": float(st["success_rate"]),
            "success_ci95": _interval(st.get("success_rate_ci95")),
            "mean_length": float(st["mean_length"]),
            "length_ci95": _interval(st.get("mean_length_ci95")),
            "mean_reward": float(st["mean_reward"]),
            "reward_ci95": _interval(st.get("mean_reward_ci95")), "file": e["_path"]}


def _cell(a: dict[str, Any] | None) -> str:
    if a is None:
        return "–"
    return (f"{a['mean_length']:.1f} / {a['mean_reward']:.1f} / "
            f"{100 * a['success_rate']:.1f} [{a['n_seeds']}]" + (" †" if a["steps_differ"]
                                                                  else ""))


# A cell that pools runs of different lengths (a 256-step run beside a 640-step one) says
# so wherever it is shown: a dagger, and a line naming the range under the table.
def _known(steps: list[int | None]) -> list[int]:
    """The distinct step counts of a group's runs that are recorded, ascending (a run
    whose evaluation records none is not compared)."""
    return sorted({s for s in steps if s is not None})


def _span(steps: list[int | None]) -> str:
    """``512``, ``256–640`` (they differ) or ``–`` (none recorded)."""
    k = _known(steps)
    if not k:
        return "–"
    return str(k[0]) if len(k) == 1 else f"{k[0]}–{k[-1]}"


def _steps_text(steps: list[int | None]) -> str:
    """``512``, ``256–640 †`` (they differ) or ``–`` (none recorded)."""
    return _span(steps) + (" †" if len(_known(steps)) > 1 else "")


def _budget_note(steps: list[int | None]) -> str:
    k = _known(steps)
    return f"budgets differ: {k[0]}–{k[-1]} steps"


def _paper_cell(t: tuple[float, float, float]) -> str:
    return f"{t[0]:g} / {t[1]:g} / {t[2]:g}"


def _methods_present(agg: dict[GroupKey, dict], pred) -> list[tuple[str, float | None]]:
    ms = {(a["method"], a["omega"]) for a in agg.values() if pred(a)}
    return sorted(ms, key=lambda m: (METHOD_ORDER.index(m[0]) if m[0] in METHOD_ORDER
                                     else 99, m[0], -1.0 if m[1] is None else m[1]))


def _in_layout(a: dict[str, Any], env: str) -> bool:
    """Whether group ``a`` belongs in a paper layout's ``env`` column: trained and
    evaluated on that task, the default variant."""
    return a["env_id"] == env and a["evaluated_on"] == env and not a["variant"]


def _pool_note(envs: tuple[str, ...], agg: dict[GroupKey, dict]) -> str:
    """What a layout's env columns pool: the ids declared one task with each, and the ids
    its runs were trained on (empty when each column is one id)."""
    notes = []
    for env in envs:
        ids = same_task(env)
        if len(ids) < 2:
            continue
        trained = sorted({i for a in agg.values() if _in_layout(a, env)
                          for i in a["train_env_ids"]})
        notes.append(f"{env} stands for {', '.join(ids)}, one task "
                     f"(`davs.env_specs.SAME_TASK`): its cells pool the runs trained on "
                     f"any of them (here: {', '.join(trained) or 'none'}).")
    return " ".join(notes)


#: Table 1's two rows per condition: w/o DAVS (ppo) and w/ DAVS (davs, ω = 1)
TABLE1_METHODS: tuple[tuple[str, float | None], ...] = (("ppo", None), ("davs", 1.0))
#: Table 2's rows, in the paper's order (other learned methods found follow them)
TABLE2_METHODS: tuple[tuple[str, float | None], ...] = (
    ("ppo", None), ("davs", 0.0), ("davs", 0.5), ("davs", 1.0), ("vs", None))
#: Table 2's births, dynamics and shape: the paper does not state them (an assumption,
#: said under the table)
TABLE2_SETTING = ("random", "random", "seen", "train")
#: what the report says beside a ``static`` row on an env with the obstacle
STATIC_OBSTACLE_NOTE = (
    "a static camera cannot succeed on CubeBagObst: by the probe's T4 its fixed birth is "
    "at least 15 camera actions from any pose that succeeds, and by T5 the actor alone "
    "succeeds in no scene (docs/task.md); its row is the baseline that must fail")


def _static_on_obstacle(method: str, env: str) -> bool:
    """Whether a ``method`` row on task ``env`` gets :data:`STATIC_OBSTACLE_NOTE`."""
    return method == "static" and env in _KNOWN_IDS and env_spec(env).obstacle


def _table1_label(m: str, w: float | None) -> str:
    return {"ppo": "w/o DAVS", "davs": "w/ DAVS (ω=1)"}[m] if (m, w) in TABLE1_METHODS \
        else method_label(m, w)


def _ci_text(ci: Any, fmt) -> str:
    ci = _interval(ci)
    return "–" if ci is None else f"[{fmt(ci[0])}, {fmt(ci[1])}]"


def _entry(a: dict[str, Any] | None) -> str:
    """A paper-table entry of group ``a``: ``L / R / S [runs]`` pooled over its runs'
    episodes, its 95 % intervals on a second line (t, t, Wilson); ``–`` for no group."""
    if a is None:
        return "–"
    p = a["pooled"]
    top = (f"{p['mean_length']:.1f} / {p['mean_reward']:.1f} / {_pct(p['success_rate'])} "
           f"[{a['n_seeds']}]" + (" †" if a["steps_differ"] else ""))
    if not p["from_episodes"]:
        return top + "<br>(no per-episode rows: no intervals)"
    return (top + "<br>" + " / ".join((_ci_text(p["length_ci95"], lambda x: f"{x:.1f}"),
                                       _ci_text(p["reward_ci95"], lambda x: f"{x:.1f}"),
                                       _ci_text(p["success_ci95"], _pct))))


def _run_entry(r: dict[str, Any]) -> str:
    return (f"{r['mean_length']:.1f} / {r['mean_reward']:.1f} / {_pct(r['success_rate'])}")


#: the scripted policy whose row shows that a setting is solvable
ORACLE = "oracle"


def _oracle_entry(a: dict[str, Any] | None) -> str:
    """``success S % [Wilson], length L [t] (N scenes)`` of an oracle group, pooled over
    its evaluations' scenes (each scene once: :func:`_one_per_run`)."""
    if a is None:
        return "–"
    r = a["pooled"]
    length = f"{r['mean_length']:.1f}"
    if _interval(r["length_ci95"]) is not None:
        length += " " + _ci_text(r["length_ci95"], lambda x: f"{x:.1f}")
    n = r["episodes"]
    return (f"success {_pct(r['success_rate'])} % {_ci_text(r['success_ci95'], _pct)}, "
            f"length {length} ({n} scene{'' if n == 1 else 's'})")


_ORACLE_LINE = ("*oracle*: the scripted oracle (`davs evaluate --policy oracle`) on the same "
                "env, births, dynamics and shape: success and mean length with their 95 % "
                "intervals (Wilson, Student t), over its evaluations' scenes, each once; "
                "it shows that the setting is solvable (– where none was found).")


def table1(agg: dict[GroupKey, dict], version: int = LATEST_VERSION,
           probes: dict[str, Probe] | None = None) -> str:
    """The paper's Table 1 on CubeBagClean's task at task ``version`` (:func:`task_id`):
    rows seen / new dynamics / new shapes x {w/o DAVS, w/ DAVS}, columns the four birth
    cells, each entry pooled over its runs with 95 % intervals, the paper's entry on the
    row under it; a first row of the probe's T6 per cell when ``probes`` holds this task's;
    then the same entries run by run (:func:`table1_per_seed`)."""
    env = task_id(env_id_for(False, version))
    note = _pool_note((env,), agg)
    source = _probe_source(probes, (env,))
    head = ("| Condition | Method | " + " | ".join(BIRTH_LABELS) + " |",
            "|---|---|" + "---|" * len(BIRTHS))
    lines = [
        f"**Table 1: {env}** (the paper's Table 1). Each entry is Episode Length ↓ / Reward "
        "↑ / Success % ↑ over the pooled evaluation episodes of its runs, [runs] pooled; "
        "under it the 95 % intervals (Student t for the two means, Wilson for the success "
        "rate); the row under it is the paper's entry." + (f" {note}" if note else "")
        + (f" {source}" if source else ""),
        "", *head]
    if source:
        lines.append("| T6 | probe | " + " | ".join(_t6_text(_t6(probes, env, cam, ee))
                                                    for cam, ee in BIRTHS) + " |")
    notes = []
    for label, dyn, shape in CONDITIONS:
        for m, w in TABLE1_METHODS:
            groups = [agg.get(GroupKey(env, "", cam, ee, dyn, shape, "", m, w))
                      for cam, ee in BIRTHS]
            lines.append(f"| {label} | {_table1_label(m, w)} | "
                         + " | ".join(_entry(a) for a in groups) + " |")
            lines.append("| | paper | " + " | ".join(
                _paper_cell(t) for t in PAPER_TABLE1[label][m]) + " |")
            notes += [f"† {label}, {_table1_label(m, w)}, {birth}: "
                      f"{_budget_note(a['steps'])}."
                      for a, birth in zip(groups, BIRTH_LABELS, strict=True)
                      if a is not None and a["steps_differ"]]
        lines.append(f"| {label} | oracle | " + " | ".join(
            _oracle_entry(agg.get(GroupKey(env, "", cam, ee, dyn, shape, "", ORACLE, None)))
            for cam, ee in BIRTHS) + " |")
    lines += ["", _ORACLE_LINE]
    if notes:
        lines += ["", *notes]
    return "\n".join(lines + ["", table1_per_seed(agg, env)])


def table1_per_seed(agg: dict[GroupKey, dict], env: str) -> str:
    """Table 1's entries run by run: a row per condition, method and training seed (runs
    of one seed in one cell, e.g. of two clones, side by side), each entry that run's
    evaluation of its final checkpoint."""
    lines = [f"**Table 1 per seed: {env}.** Length / Reward / Success % of each run's "
             "evaluation (its final checkpoint), the runs that Table 1 pools.", "",
             "| Condition | Method | Seed | " + " | ".join(BIRTH_LABELS) + " |",
             "|---|---|---|" + "---|" * len(BIRTHS)]
    any_row = False
    for label, dyn, shape in CONDITIONS:
        for m, w in TABLE1_METHODS:
            groups = [agg.get(GroupKey(env, "", cam, ee, dyn, shape, "", m, w))
                      for cam, ee in BIRTHS]
            seeds = sorted({r["seed"] for a in groups if a is not None for r in a["per_run"]},
                           key=lambda x: (x is None, x or 0))
            for seed in seeds:
                any_row = True
                cells = ["<br>".join(_run_entry(r) for r in a["per_run"] if r["seed"] == seed)
                         or "–" if a is not None else "–" for a in groups]
                lines.append(f"| {label} | {_table1_label(m, w)} | "
                             f"{'–' if seed is None else seed} | " + " | ".join(cells) + " |")
    if not any_row:
        lines.append("| – | – | – | " + " | ".join("–" for _ in BIRTHS) + " |")
    return "\n".join(lines)


def _table2_envs(version: int) -> tuple[str, str]:
    return task_id(env_id_for(False, version)), task_id(env_id_for(True, version))


def _table2_methods(agg: dict[GroupKey, dict], envs: tuple[str, ...]
                    ) -> list[tuple[str, float | None]]:
    """Table 2's rows: the paper's five, then every other learned method found in its
    cells (``static``, ...); scripted policies are not rows."""
    from davs.experiments.config import SCRIPTED_POLICIES

    found = _methods_present(agg, lambda a: any(_in_layout(a, e) for e in envs) and (
        a["camera_birth"], a["ee_birth"], a["dynamics"], a["shape"]) == TABLE2_SETTING)
    return list(TABLE2_METHODS) + [mw for mw in found if mw not in TABLE2_METHODS
                                   and mw[0] not in SCRIPTED_POLICIES]


def table2(agg: dict[GroupKey, dict], version: int = LATEST_VERSION,
           probes: dict[str, Probe] | None = None) -> str:
    """The paper's Table 2 at task ``version``: a row per method, the CubeBagClean and
    CubeBagObst halves (:data:`TABLE2_SETTING`), the Total (the mean of the two success
    rates, as the paper's) and each half's run count; the paper's row under each; a first
    row of each half's T6 (random/random) when ``probes`` holds one."""
    envs = _table2_envs(version)
    note = _pool_note(envs, agg)
    source = _probe_source(probes, envs)
    # the paper's random/random entries of the two rows Table 2 shares with Table 1
    p1, pc = PAPER_TABLE1["Seen"]["ppo"][3], PAPER_TABLE2["w/o DAVS"][0]
    p2, pr = PAPER_TABLE1["Seen"]["davs"][3], PAPER_TABLE2["DAVS (ω=1)"][0]
    lines = [
        f"**Table 2: {envs[0]}, {envs[1]}** (the paper's Table 2). Entries as in Table 1 "
        "(pooled, [runs], 95 % intervals under them); *Total* is the mean of the two "
        "success rates, as the paper's; the row under each is the paper's."
        + (f" {note}" if note else "") + (f" {source}" if source else ""),
        "",
        f"*Assumption.* The paper does not state Table 2's births. Here both halves are "
        f"**random camera, random EE** (seen dynamics, training shape), and the "
        f"{envs[0]} w/o DAVS and DAVS (ω=1) rows are Table 1's random/random runs, the same "
        f"evaluations as its Seen row. The paper's own two tables differ there: w/o DAVS "
        f"{_paper_cell(p1)} in Table 1, {_paper_cell(pc)} in Table 2; DAVS (ω=1) "
        f"{_paper_cell(p2)} and {_paper_cell(pr)}.",
        "",
        f"| Method | {envs[0]} | {envs[1]} | Total (%) ↑ | runs ({envs[0]} / {envs[1]}) |",
        "|---|---|---|---|---|",
    ]
    if source:
        lines.append("| T6 (probe) | " + " | ".join(
            _t6_text(_t6(probes, e, *TABLE2_SETTING[:2])) for e in envs) + " | | |")
    notes = []
    static = False
    for m, w in _table2_methods(agg, envs):
        cells = [agg.get(GroupKey(e, "", *TABLE2_SETTING, "", m, w)) for e in envs]
        total = ("–" if any(c is None for c in cells) else
                 _pct(float(np.mean([c["pooled"]["success_rate"] for c in cells]))))
        mark = any(c is not None and _static_on_obstacle(m, e)
                   for c, e in zip(cells, envs, strict=True))
        static = static or mark
        runs = " / ".join("–" if c is None else str(c["n_seeds"]) for c in cells)
        lines.append(f"| {method_label(m, w)}{' §' if mark else ''} | {_entry(cells[0])} | "
                     f"{_entry(cells[1])} | {total} | {runs} |")
        paper = PAPER_TABLE2.get(method_label(m, w))
        if paper is not None:
            c, o, t = paper
            # one label column here (Table 1 has two): "paper" is the row's label
            lines.append(f"| paper | {_paper_cell(c)} | {_paper_cell(o)} | {t:g} | |")
            if abs(t - (c[2] + o[2]) / 2) > 0.05:  # the paper's Total as printed
                notes.append(f"The paper's Total for {method_label(m, w)} is {t:g} as "
                             f"printed; its two success rates give {(c[2] + o[2]) / 2:g}.")
        notes += [f"† {method_label(m, w)}, {e}: {_budget_note(a['steps'])}."
                  for a, e in zip(cells, envs, strict=True) if a is not None
                  and a["steps_differ"]]
    lines.append("| oracle | " + " | ".join(
        _oracle_entry(agg.get(GroupKey(e, "", *TABLE2_SETTING, "", ORACLE, None)))
        for e in envs) + " | | |")
    lines += ["", _ORACLE_LINE]
    if static:
        notes.append(f"§ static: {STATIC_OBSTACLE_NOTE}.")
    if notes:
        lines += ["", *notes]
    return "\n".join(lines)


def all_groups_table(agg: dict[GroupKey, dict]) -> str:
    lines = ["**All evaluation groups found.** *Env* is the task the policies were trained "
             "on (the newest id of a `davs.env_specs.SAME_TASK` set), with the task they "
             "were evaluated on after an arrow when that is another. Unlike the tables "
             "above, which pool the episodes, *Length*, *Reward* and *Success* here are "
             "means over the group's runs of each run's own mean (every run weighs the "
             "same), and ± is the standard deviation of the runs' success rates (sample, "
             "n − 1; none for one run).", "",
             "| Env | Camera | EE | Dynamics | Shape | Variant | Method | Seeds | Episodes | "
             "Length ↓ | Reward ↑ | Success % ↑ | Steps |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for k in sorted(agg, key=lambda k: tuple(str(x) for x in k)):
        a = agg[k]
        seeds = ",".join("–" if s is None else str(s) for s in a["train_seeds"])
        sd = a["success_rate_std"]
        env = a["env_id"] + ("" if a["evaluated_on"] == a["env_id"]
                             else f" → {a['evaluated_on']}")
        lines.append(
            f"| {env} | {a['camera_birth']} | {a['ee_birth']} | {a['dynamics']} | "
            f"{a['shape']} | {a['variant'] or 'default'} | "
            f"{method_label(a['method'], a['omega'])}"
            f"{' §' if _static_on_obstacle(a['method'], a['evaluated_on']) else ''} | {seeds} | "
            f"{a['episodes']} | {a['mean_length']:.1f} | {a['mean_reward']:.1f} | "
            f"{100 * a['success_rate']:.1f}{'' if sd is None else f' ± {100 * sd:.1f}'} | "
            f"{_steps_text(a['steps'])} |")
    if any(a["steps_differ"] for a in agg.values()):
        lines += ["", "† budgets differ: the row's runs trained different step counts (each "
                      "run's is in summary.json, `steps`)."]
    if any(_static_on_obstacle(a["method"], a["evaluated_on"]) for a in agg.values()):
        lines += ["", f"§ static: {STATIC_OBSTACLE_NOTE}."]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- budget check
def _overlap(a: tuple[float, float] | None, b: tuple[float, float] | None) -> bool | None:
    if a is None or b is None:
        return None
    return a[0] <= b[1] and b[0] <= a[1]


def compare_groups(agg: dict[GroupKey, dict], other: dict[GroupKey, dict]
                   ) -> list[dict[str, Any]]:
    """The groups of learned policies found in both reports (the same task, births,
    dynamics, shape, variant and method): each side's pooled success and length with
    their intervals and step counts, whether the two intervals overlap, and the success
    difference (this minus other) with Newcombe's 95 % interval."""
    from davs.experiments.config import SCRIPTED_POLICIES

    rows = []
    for k in sorted(set(agg) & set(other), key=lambda k: (_cell_order(k.cell),
                                                          _method_order((k.method, k.omega)))):
        if k.method in SCRIPTED_POLICIES:
            continue
        a, b = agg[k]["pooled"], other[k]["pooled"]
        diff = None
        if a["successes"] is not None and b["successes"] is not None:
            d, lo, hi = _newcombe_diff(a["successes"], a["episodes"], b["successes"],
                                       b["episodes"])
            diff = {"diff": d, "ci95": (lo, hi), "agree": lo <= 0 <= hi}
        rows.append({
            "key": k._asdict(), "this": {"steps": agg[k]["steps"], **a},
            "other": {"steps": other[k]["steps"], **b},
            "success_overlap": _overlap(_interval(a["success_ci95"]),
                                        _interval(b["success_ci95"])),
            "length_overlap": _overlap(_interval(a["length_ci95"]),
                                       _interval(b["length_ci95"])),
            "success_diff": diff})
    return rows


def compare_table(rows: list[dict[str, Any]], root: Path, other_root: Path) -> str:
    """``compare.md``: :func:`compare_groups` as a table (the budget check: the same cells
    trained to another budget in another runs folder)."""
    yes = {True: "yes", False: "**no**", None: "–"}
    lines = [f"# Budget check: `{root}` against `{other_root}`", "",
             f"Every group of learned policies found in both folders (the same task, births, "
             f"dynamics, shape and method), each side pooled over its runs' evaluation "
             f"episodes as in Table 1: its runs' step counts, success % with a Wilson 95 % "
             f"interval and mean length with a Student t 95 % interval. *Overlap*: whether "
             f"the two intervals overlap. *Success diff*: `{root}` minus `{other_root}` "
             f"with Newcombe's 95 % interval; *agree* when it holds 0.", ""]
    if not rows:
        lines.append("No group found in both folders.")
        return "\n".join(lines)
    lines += ["| Task | Condition | Births | Method | steps | success | length | "
              "steps (other) | success (other) | length (other) | success overlap | "
              "length overlap | success diff [95 %] | agree |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        k = GroupKey(**r["key"])
        sides = []
        for side in (r["this"], r["other"]):
            succ = _pct(side["success_rate"]) + " % " + _ci_text(side["success_ci95"], _pct)
            length = f"{side['mean_length']:.1f} " + _ci_text(side["length_ci95"],
                                                              lambda x: f"{x:.1f}")
            sides += [_steps_text(side["steps"]), succ, length]
        d = r["success_diff"]
        lines.append(
            f"| {k.env}{f' [{k.variant}]' if k.variant else ''} | "
            f"{_condition_label(k.dynamics, k.shape)} | "
            f"{_birth_label(k.camera_birth, k.ee_birth)} | {method_label(k.method, k.omega)} "
            f"| " + " | ".join(sides) + f" | {yes[r['success_overlap']]} | "
            f"{yes[r['length_overlap']]} | "
            + ("–" if d is None else f"{_pp(d['diff'])} {_pp_ci(d['ci95'])}")
            + f" | {'–' if d is None else yes[d['agree']]} |")
    if any(len(_known(side["steps"])) > 1 for r in rows for side in (r["this"], r["other"])):
        lines += ["", "† budgets differ: the side's runs trained different step counts (the "
                  "range is shown)."]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- unseen shapes
@dataclass(frozen=True)
class ShapeResults:
    """One group's evaluation episodes on the unseen shapes, shape by shape.

    Attributes:
        key: the group.
        files: the evaluations read (the oracle's: the one with the most episodes).
        episodes: their episodes; ``indexed`` of them record their shape.
        per_shape: shape index -> ``(successes, episodes)``.
        failed: the shapes with at least one failed episode, ascending.
        never: those with no success at all.
    """

    key: GroupKey
    files: tuple[str, ...]
    episodes: int
    indexed: int
    per_shape: dict[int, tuple[int, int]]
    failed: tuple[int, ...]
    never: tuple[int, ...]


def shape_name(k: int) -> str:
    """Unseen shape ``k`` by its height and depth scales of the training tote (the grid
    of :func:`davs.sim.bag_mesh.unseen_shapes`): ``"7 (h×0.64, d×0.64)"``."""
    from davs.sim.bag_mesh import training_shape, unseen_shapes

    shapes, base = unseen_shapes(), training_shape()
    if not 0 <= k < len(shapes):
        return f"{k} (not one of the {len(shapes)})"
    sh = shapes[k]
    return f"{k} (h×{sh.height / base.height:.2f}, d×{sh.depth / base.depth:.2f})"


def shape_results(kept: dict[GroupKey, list[dict[str, Any]]]) -> list[ShapeResults]:
    """:class:`ShapeResults` of every group evaluated on the unseen shapes."""
    out = []
    for k, es in kept.items():
        if k.shape != "unseen":
            continue
        if k.method == ORACLE:  # deterministic: the largest evaluation, as in the tables
            es = [min(es, key=lambda e: (-int(e["summary"].get("episodes", 0)),
                                         e["_path"]))]
        eps = [ep for e in es for ep in (_episodes(e) or ())]
        per: dict[int, list[int]] = defaultdict(lambda: [0, 0])
        for ep in eps:
            if ep.shape_index is not None:
                per[ep.shape_index][0] += int(ep.success)
                per[ep.shape_index][1] += 1
        shapes = {i: (a, n) for i, (a, n) in sorted(per.items())}
        out.append(ShapeResults(k, tuple(e["_path"] for e in es), len(eps),
                                sum(n for _, n in shapes.values()), shapes,
                                tuple(i for i, (a, n) in shapes.items() if a < n),
                                tuple(i for i, (a, _) in shapes.items() if a == 0)))
    return sorted(out, key=lambda r: (_cell_order(r.key.cell),
                                      r.key.method == ORACLE,
                                      _method_order((r.key.method, r.key.omega))))


def shapes_table(results: list[ShapeResults]) -> str:
    """``shapes.md``: per cell evaluated on the unseen shapes, a row per method (learned
    runs pooled, the oracle's largest evaluation): the shapes (of the 36) it fails on."""
    lines = ["# The unseen shapes", "",
             "Evaluations with `--shape unseen`: each scene's shape is one of the 36 held-out "
             "totes, drawn from its seed (`shape_index` of each episode; h and d are its "
             "height and depth scales of the training tote). *Failed on* lists every shape "
             "with a failed episode, successes / episodes; *never solved*, those with no "
             "success. An evaluation written before episodes recorded their shape counts in "
             "*episodes* but not in *with a shape*.", ""]
    if not results:
        lines.append("No evaluation on the unseen shapes found.")
    cells: dict[tuple, list[ShapeResults]] = defaultdict(list)
    for r in results:
        cells[r.key.cell].append(r)
    for cell, rows in cells.items():
        lines += [_cell_title(cell), "",
                  "| policy | runs | episodes | with a shape | shapes seen | failed on | "
                  "never solved |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for r in rows:
            failed = "; ".join(f"{shape_name(i)}: {r.per_shape[i][0]}/{r.per_shape[i][1]}"
                               for i in r.failed)
            lines.append(
                f"| {_method_name(r.key.method, r.key.omega)} | {len(r.files)} | "
                f"{r.episodes} | {r.indexed} | {len(r.per_shape)} | "
                f"{failed or ('none' if r.indexed else '–')} | "
                f"{', '.join(str(i) for i in r.never) or ('none' if r.indexed else '–')} |")
        lines.append("")
    return "\n".join(lines).rstrip("\n")


# ---------------------------------------------------------------------------- the probe's T6
#: T6 above this (blind replay succeeds in most scenes): the cell tests exploration, not
#: active perception
T6_EXPLORATION = 0.5
#: what the report says of such a cell
T6_NOTE = "blind replay succeeds in most scenes: the cell tests exploration, not perception"


@dataclass(frozen=True)
class Probe:
    """The T6 of a committed probe JSON (``davs probe-task --out``), by birth cell.

    Attributes:
        path: the file.
        env_id: the env id it probed (its ``summary.env_id``).
        episodes: its scenes (``summary.episodes``; None if not recorded).
        t6_by_cell: ``(camera_birth, ee_birth)`` -> the success rate of the oracle's
            actions replayed blind (``summary.t6_blind_replay_success_by_cell``, its cells
            :data:`davs.envs.config.BIRTH_CELLS`).
    """

    path: str
    env_id: str
    episodes: int | None
    t6_by_cell: dict[tuple[str, str], float]

    @property
    def task(self) -> str:
        return task_id(self.env_id)


def read_probe(path: str | Path) -> Probe:
    """The T6 by cell of probe JSON ``path``.

    Raises:
        ValueError: unreadable, or a missing or mistyped field (naming the file and it).
    """
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        raise ValueError(f"--probe {p}: not a readable JSON ({exc})") from None
    st = d.get("summary") if isinstance(d, dict) else None
    if not isinstance(st, dict):
        raise ValueError(f"--probe {p}: no summary object (not a `davs probe-task` JSON)")
    _check(st, {"env_id": (True, _STR), "episodes": (False, _OPT_COUNT)}, "summary", p)
    if st["env_id"] not in _KNOWN_IDS:
        raise ValueError(f"{p}: summary.env_id {st['env_id']!r} is not an env id of davs")
    cells = st.get("t6_blind_replay_success_by_cell")
    if not isinstance(cells, dict):
        raise ValueError(f"{p}: summary.t6_blind_replay_success_by_cell must be an object "
                         f"of the four birth cells (a probe of T6 by cell), got "
                         f"{_show(cells)}")
    _check(cells, {k: (True, _RATE) for k in BIRTH_CELLS},
           "summary.t6_blind_replay_success_by_cell", p)
    return Probe(str(p), st["env_id"], st.get("episodes"),
                 {BIRTH_CELLS[k]: float(cells[k]) for k in BIRTH_CELLS})


def read_probes(paths: list[str | Path] | tuple = ()) -> dict[str, Probe]:
    """:func:`read_probe` of each path, by task (:func:`task_id` of its env id).

    Raises:
        ValueError: a bad file, or two of one task.
    """
    out: dict[str, Probe] = {}
    for path in paths:
        pr = read_probe(path)
        if pr.task in out:
            raise ValueError(f"--probe {path} and {out[pr.task].path} are both probes of "
                             f"{pr.task}: give one")
        out[pr.task] = pr
    return out


def _t6(probes: dict[str, Probe] | None, env: str, cam: str | None, ee: str | None
        ) -> float | None:
    pr = (probes or {}).get(env)
    return None if pr is None else pr.t6_by_cell.get((cam, ee))


def _t6_text(t6: float | None) -> str:
    return "–" if t6 is None else f"{t6:.2f}" + (" ‡" if t6 > T6_EXPLORATION else "")


def _probe_source(probes: dict[str, Probe] | None, envs: tuple[str, ...]) -> str:
    """The sentence naming the probe files a table's T6 came from (``""`` for none)."""
    used = [(probes or {})[e] for e in envs if e in (probes or {})]
    if not used:
        return ""
    files = "; ".join(f"`{pr.path}` ({pr.env_id}"
                      + (f", {pr.episodes} scenes)" if pr.episodes is not None else ")")
                      for pr in used)
    return (f"*T6*: the probe's success of the oracle's actions replayed blind in the birth "
            f"cell, from {files}; ‡ marks a cell where it is above {T6_EXPLORATION:g}: "
            f"{T6_NOTE}.")


# ---------------------------------------------------------------------------- DAVS against PPO
#: the two methods :func:`davs_vs_ppo` compares: w/ DAVS (ω = 1) and w/o DAVS
VS_PAIR = (("davs", 1.0), ("ppo", None))
#: said once in ``comparison.md``: what the pooled interval leaves out, and what the seeds
#: can tell
SEED_CAVEAT = (
    "The pooled interval treats every evaluation episode as independent: it leaves out how "
    "much a policy depends on its training seed. The seed-level comparison (the per-seed "
    "success rates, Welch t over seeds) includes that, but with three seeds a method (two "
    "in Table 2) it has two to four degrees of freedom: only a weak test, which can miss "
    "a real difference and whose interval is wide.")


@dataclass(frozen=True)
class SeedDiff:
    """DAVS against PPO on one training seed (both methods' runs of that seed pooled).

    Attributes:
        seed: the training seed.
        davs, ppo: ``(successes, episodes)`` of each.
        success_diff, success_diff_ci95: DAVS minus PPO success rate, Newcombe 95 %.
        length_diff, length_diff_ci95: DAVS minus PPO mean length, Welch t 95 % (None
            with fewer than 2 episodes a side).
    """

    seed: int | None
    davs: tuple[int, int]
    ppo: tuple[int, int]
    success_diff: float
    success_diff_ci95: tuple[float, float]
    length_diff: float | None
    length_diff_ci95: tuple[float, float] | None


@dataclass(frozen=True)
class MethodDiff:
    """Does DAVS beat PPO in one cell (:func:`davs_vs_ppo`)?

    Attributes:
        cell: the cell (:attr:`GroupKey.cell`).
        davs, ppo: ``(successes, episodes)`` pooled over each method's runs.
        success_diff, success_diff_ci95: DAVS minus PPO success rate over the pooled
            episodes, Newcombe's hybrid score 95 % interval.
        length_diff, length_diff_ci95: DAVS minus PPO mean episode length, Welch t 95 %.
        per_seed: each training seed present for both methods, apart.
        davs_seed_rates, ppo_seed_rates: each method's success rate seed by seed (every
            run of the method, seed order): the seed-to-seed spread.
        seed_level_diff, seed_level_ci95: the difference of the means of those rates with
            a Welch t 95 % interval over seeds (None with fewer than 2 seeds a side).
        paper_diffs: ``(source, DAVS minus PPO success in percentage points)`` of the paper's
            tables for this cell (empty when the paper has no such cell).
        verdict: ``"DAVS ahead"`` (the pooled interval above 0), ``"PPO ahead"`` (below)
            or ``"no difference shown"``.
        t6: the probe's T6 for the cell's births (None without a probe of its task).
        davs_steps, ppo_steps: the step count of each run's evaluated checkpoint, run by
            run as in ``davs_seed_rates`` and ``ppo_seed_rates`` (None: not recorded).
    """

    cell: tuple
    davs: tuple[int, int]
    ppo: tuple[int, int]
    success_diff: float
    success_diff_ci95: tuple[float, float]
    length_diff: float | None
    length_diff_ci95: tuple[float, float] | None
    per_seed: tuple[SeedDiff, ...]
    davs_seed_rates: tuple[float, ...]
    ppo_seed_rates: tuple[float, ...]
    seed_level_diff: float | None
    seed_level_ci95: tuple[float, float] | None
    paper_diffs: tuple[tuple[str, float], ...]
    verdict: str
    t6: float | None = None
    davs_steps: tuple[int | None, ...] = ()
    ppo_steps: tuple[int | None, ...] = ()

    @property
    def budgets_differ(self) -> bool:
        """Whether the row's runs (both methods') trained different step counts."""
        return len(_known([*self.davs_steps, *self.ppo_steps])) > 1


def _pooled_eps(es: list[dict[str, Any]]) -> list[EvalEpisode] | None:
    eps = [_episodes(e) for e in es]
    return None if any(x is None for x in eps) else [ep for x in eps for ep in x]


def _diff_of(a: list[EvalEpisode], b: list[EvalEpisode]
             ) -> tuple[tuple[int, int], tuple[int, int], tuple[float, float, float],
                        tuple[float, float, float] | None]:
    """Counts, Newcombe success difference and Welch length difference of ``a - b``."""
    ka, kb = sum(e.success for e in a), sum(e.success for e in b)
    sd = _newcombe_diff(ka, len(a), kb, len(b))
    ld = (_welch_diff(np.array([e.length for e in a], dtype=float),
                      np.array([e.length for e in b], dtype=float))
          if len(a) >= 2 and len(b) >= 2 else None)
    return (ka, len(a)), (kb, len(b)), sd, ld


def _condition_label(dynamics: str, shape: str) -> str:
    for label, dyn, sh in CONDITIONS:
        if (dyn, sh) == (dynamics, shape):
            return label
    return f"{dynamics} dynamics, {shape} shape"


def _birth_label(cam: str | None, ee: str | None) -> str:
    return BIRTH_LABELS[BIRTHS.index((cam, ee))] if (cam, ee) in BIRTHS else f"{cam}/{ee}"


def _paper_diffs(cell: tuple) -> tuple[tuple[str, float], ...]:
    """The paper's DAVS (ω = 1) minus w/o DAVS success (points) for ``cell``: Table 1's
    on CubeBagClean, Table 2's for its random/random cells (both for CubeBagClean)."""
    env, on, cam, ee, dyn, shape, var = cell
    if on or var or env not in _KNOWN_IDS:
        return ()
    obstacle = env_spec(env).obstacle
    out = []
    label = _condition_label(dyn, shape)
    if not obstacle and label in PAPER_TABLE1 and (cam, ee) in BIRTHS:
        i = BIRTHS.index((cam, ee))
        out.append(("Table 1", PAPER_TABLE1[label]["davs"][i][2]
                    - PAPER_TABLE1[label]["ppo"][i][2]))
    if (cam, ee, dyn, shape) == TABLE2_SETTING:
        half = 1 if obstacle else 0
        out.append(("Table 2", PAPER_TABLE2["DAVS (ω=1)"][half][2]
                    - PAPER_TABLE2["w/o DAVS"][half][2]))
    return tuple(out)


def _by_seed(es: list[dict[str, Any]]) -> dict[int | None, list[dict[str, Any]]]:
    out: dict[int | None, list[dict[str, Any]]] = defaultdict(list)
    for e in es:
        out[e["meta"].get("train_seed")].append(e)
    return out


def davs_vs_ppo(kept: dict[GroupKey, list[dict[str, Any]]],
                probes: dict[str, Probe] | None = None) -> list[MethodDiff]:
    """Per cell holding both DAVS (ω = 1) and PPO final evaluations with per-episode rows:
    the difference in success over the pooled episodes (Newcombe) and in mean length
    (Welch), seed by seed, the seed-to-seed spread and the seed-level test."""
    cells: dict[tuple, dict[tuple, list[dict[str, Any]]]] = defaultdict(dict)
    for k, es in kept.items():
        if (k.method, k.omega) in VS_PAIR:
            cells[k.cell][(k.method, k.omega)] = es
    out = []
    for cell, pair in cells.items():
        if len(pair) < 2:
            continue
        d_es, p_es = pair[VS_PAIR[0]], pair[VS_PAIR[1]]
        d_eps, p_eps = _pooled_eps(d_es), _pooled_eps(p_es)
        if not d_eps or not p_eps:
            log.info("report: %s: an evaluation without per-episode rows, no DAVS-PPO "
                     "difference", _cell_title(cell))
            continue
        dk, pk, (sd, slo, shi), ld = _diff_of(d_eps, p_eps)
        per_seed = []
        d_seeds, p_seeds = _by_seed(d_es), _by_seed(p_es)
        for seed in sorted(set(d_seeds) & set(p_seeds), key=lambda x: (x is None, x or 0)):
            a, b = _pooled_eps(d_seeds[seed]), _pooled_eps(p_seeds[seed])
            ak, bk, (x, xlo, xhi), lx = _diff_of(a, b)
            per_seed.append(SeedDiff(seed, ak, bk, x, (xlo, xhi),
                                     None if lx is None else lx[0],
                                     None if lx is None else (lx[1], lx[2])))
        d_rates = tuple(_run_summary(e)["success_rate"] for e in d_es)
        p_rates = tuple(_run_summary(e)["success_rate"] for e in p_es)
        seed_level = (_welch_diff(np.array(d_rates), np.array(p_rates))
                      if len(d_rates) >= 2 and len(p_rates) >= 2 else None)
        verdict = ("DAVS ahead" if slo > 0 else "PPO ahead" if shi < 0
                   else "no difference shown")
        out.append(MethodDiff(
            cell, dk, pk, sd, (slo, shi), None if ld is None else ld[0],
            None if ld is None else (ld[1], ld[2]), tuple(per_seed), d_rates, p_rates,
            None if seed_level is None else seed_level[0],
            None if seed_level is None else (seed_level[1], seed_level[2]),
            _paper_diffs(cell), verdict, _t6(probes, cell[0], cell[2], cell[3]),
            tuple(e["_step"] for e in d_es), tuple(e["_step"] for e in p_es)))
    return sorted(out, key=lambda d: _cell_order(d.cell))


def _cell_order(cell: tuple) -> tuple:
    env, on, cam, ee, dyn, shape, var = cell
    cond = [(d, s) for _, d, s in CONDITIONS]
    return (env, on, var, cond.index((dyn, shape)) if (dyn, shape) in cond else 9, dyn,
            shape, BIRTHS.index((cam, ee)) if (cam, ee) in BIRTHS else 9, str(cam), str(ee))


def _pp(x: float | None) -> str:
    """A difference of rates in signed percentage points."""
    return "–" if x is None else _signed(x, 1, 100.0)


def _pp_ci(ci: tuple[float, float] | None) -> str:
    return "–" if ci is None else f"[{_pp(ci[0])}, {_pp(ci[1])}]"


def _reading(d: MethodDiff) -> str:
    """The cell's verdict in words, beside the paper's."""
    lo, hi = d.success_diff_ci95
    parts = [f"{d.verdict} ({_pp(d.success_diff)} points)"]
    for source, pd in d.paper_diffs:
        sign = (lo > 0) - (hi < 0)
        psign = (pd > 0) - (pd < 0)
        if lo <= pd / 100 <= hi:
            how = "agrees: the paper's difference lies in our interval"
        elif sign == psign != 0:
            how = "the same direction, but the paper's difference lies outside our interval"
        else:
            how = "differs from the paper"
        parts.append(f"paper ({source}) {_signed(pd, 1)} points: {how}")
    if d.t6 is not None and d.t6 > T6_EXPLORATION:
        parts.append(f"T6 {d.t6:.2f}, {T6_NOTE}")
    return "; ".join(parts)


def comparison_table(diffs: list[MethodDiff], probes: dict[str, Probe] | None = None) -> str:
    """``comparison.md``: :func:`davs_vs_ppo` cell by cell, then seed by seed, then the
    seed-to-seed spread and the seed-level test."""
    lines = ["# Does DAVS beat PPO?", "",
             "Per cell, DAVS (ω=1) against w/o DAVS (PPO) on their final checkpoints' "
             "evaluation episodes, pooled over each method's runs: the difference in success "
             "rate (DAVS minus PPO, percentage points) with Newcombe's hybrid score 95 % "
             "interval, and in mean episode length (DAVS minus PPO, actions; below 0 is "
             "DAVS faster) with a Welch t 95 % interval. *Reading*: DAVS ahead when the "
             "success interval lies above 0, PPO ahead when below; beside it the paper's "
             "difference in the same cell (Table 1; Table 2 for its random/random cells) and "
             "whether it lies in our interval.", "", SEED_CAVEAT, ""]
    source = _probe_source(probes, tuple(sorted({d.cell[0] for d in diffs})))
    if source:
        lines += [source, ""]
    if not diffs:
        lines.append("No cell holds final evaluations of both DAVS (ω=1) and PPO.")
        return "\n".join(lines)
    lines += ["| Task | Condition | Births | T6 | DAVS success | PPO success | success diff "
              "[95 %] | length diff [95 %] | reading |",
              "|---|---|---|---|---|---|---|---|---|"]
    for d in diffs:
        env, on, cam, ee, dyn, shape, var = d.cell
        task = (env + (f" [{var}]" if var else "") + (f" → {on}" if on else "")
                + _dagger(d))
        lines.append(
            f"| {task} | {_condition_label(dyn, shape)} | {_birth_label(cam, ee)} | "
            f"{_t6_text(d.t6)} | {d.davs[0]}/{d.davs[1]} | {d.ppo[0]}/{d.ppo[1]} | "
            f"{_pp(d.success_diff)} {_pp_ci(d.success_diff_ci95)} | "
            + ("–" if d.length_diff is None else
               f"{_signed(d.length_diff, 1)} [{_signed(d.length_diff_ci95[0], 1)}, "
               f"{_signed(d.length_diff_ci95[1], 1)}]")
            + f" | {_reading(d)} |")
    budgets = [f"† {d.cell[0]}{f' [{d.cell[6]}]' if d.cell[6] else ''}, "
               f"{_condition_label(d.cell[4], d.cell[5])}, "
               f"{_birth_label(d.cell[2], d.cell[3])}: "
               f"{_budget_note([*d.davs_steps, *d.ppo_steps])} (DAVS "
               f"{_span(list(d.davs_steps))}, PPO {_span(list(d.ppo_steps))})."
               for d in diffs if d.budgets_differ]
    if budgets:
        lines += [""] + budgets
    lines += ["", "**Seed by seed.** Each training seed present for both methods apart "
              "(successes / episodes; the same two intervals).", "",
              "| Task | Condition | Births | seed | DAVS | PPO | success diff [95 %] | "
              "length diff [95 %] |", "|---|---|---|---|---|---|---|---|"]
    for d in diffs:
        env, on, cam, ee, dyn, shape, var = d.cell
        for x in d.per_seed:
            lines.append(
                f"| {env}{f' [{var}]' if var else ''}{_dagger(d)} | "
                f"{_condition_label(dyn, shape)} | "
                f"{_birth_label(cam, ee)} | {'–' if x.seed is None else x.seed} | "
                f"{x.davs[0]}/{x.davs[1]} | {x.ppo[0]}/{x.ppo[1]} | {_pp(x.success_diff)} "
                f"{_pp_ci(x.success_diff_ci95)} | "
                + ("–" if x.length_diff is None else
                   f"{_signed(x.length_diff, 1)} [{_signed(x.length_diff_ci95[0], 1)}, "
                   f"{_signed(x.length_diff_ci95[1], 1)}]") + " |")
    lines += ["", "**Seed to seed.** Each method's success rate run by run (seed order), "
              "their standard deviation over seeds, and the seed-level difference of the "
              "means with a Welch t 95 % interval over seeds (– with fewer than 2 seeds a "
              "side; *no spread* where each method's seeds all agree, so that Welch's "
              "interval has no width).", "",
              "| Task | Condition | Births | DAVS per seed | SD | PPO per seed | SD | "
              "seed-level diff [95 %] |", "|---|---|---|---|---|---|---|---|"]
    for d in diffs:
        env, on, cam, ee, dyn, shape, var = d.cell
        lines.append(
            f"| {env}{f' [{var}]' if var else ''}{_dagger(d)} | "
            f"{_condition_label(dyn, shape)} | "
            f"{_birth_label(cam, ee)} | {', '.join(_pct(r) for r in d.davs_seed_rates)} | "
            f"{_seed_sd(d.davs_seed_rates)} | {', '.join(_pct(r) for r in d.ppo_seed_rates)}"
            f" | {_seed_sd(d.ppo_seed_rates)} | "
            + _seed_level_cell(d) + " |")
    return "\n".join(lines)


def _seed_level_cell(d: MethodDiff) -> str:
    """The seed-level difference with its Welch interval; when neither method's rates vary
    from seed to seed the interval has zero width, which says "no spread", not certainty."""
    if d.seed_level_diff is None:
        return "–"
    lo, hi = d.seed_level_ci95
    if lo == hi:
        return f"{_pp(d.seed_level_diff)} (no spread: every seed of each method agrees)"
    return f"{_pp(d.seed_level_diff)} {_pp_ci(d.seed_level_ci95)}"


def _dagger(d: MethodDiff) -> str:
    """`` †`` after a comparison row whose runs trained different step counts."""
    return " †" if d.budgets_differ else ""


def _seed_sd(rates: tuple[float, ...]) -> str:
    """The sample standard deviation of per-seed rates, in points (– for one seed)."""
    return "–" if len(rates) < 2 else f"{100 * float(np.std(rates, ddof=1)):.1f}"


# ---------------------------------------------------------------------------- curves
#: monitor.csv columns of the three curve panels, left to right: ``return`` is the
#: undiscounted episode reward, the number every table prints (evaluations' ``reward``)
CURVE_COLUMNS = ("success", "length", "return")
#: the panels' y labels, in :data:`CURVE_COLUMNS`' order
CURVE_LABELS = ("success rate ↑", "episode length ↓", "episode reward ↑ (undiscounted)")
#: x ticks per panel at most, so that long runs' labels never run together
CURVE_MAX_TICKS = 6


def steps_label(x: float, _pos: Any = None) -> str:
    """An env-step tick label: ``0``, ``500``, ``50k``, ``125k``, ``1.5M``."""
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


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
    undiscounted episode reward against env steps (:func:`curve_figures`), written in
    ``out_dir``."""
    pngs = _curve_pngs(runs, smooth)
    _write_files(Path(out_dir), dict(pngs))
    return [Path(out_dir) / name for name, _ in pngs]


def _few_episodes_note(methods: dict[tuple, list[tuple[Any, list[dict]]]],
                       smooth: int) -> tuple[str, bool]:
    """What a curves figure says of its runs' episode counts: ``(text, nothing drawn)``;
    ``""`` when every run has at least ``smooth`` episodes."""
    few = [(m, w, seed, len(rows)) for (m, w), seeds in methods.items()
           for seed, rows in seeds if len(rows) < smooth]
    if not few:
        return "", False
    drawable = any(len(rows) >= 2 for seeds in methods.values() for _, rows in seeds)
    runs = "; ".join(f"{_method_name(m, w)} seed {'–' if s is None else s}: {n}"
                     for m, w, s, n in sorted(few, key=lambda f: (_method_order(f[:2]),
                                                                 str(f[2]))))
    if not drawable:
        return (f"too few episodes to draw a curve (each run needs 2): {runs}", True)
    return (f"few episodes, fewer than the {smooth}-episode moving average: {runs}", False)


def curve_figures(runs: list[tuple[dict, Path]], smooth: int) -> list[tuple[str, Any]]:
    """``(file name, matplotlib Figure)`` per training cell (:func:`_train_cell`): every
    method of the cell (each ω apart) in each of the three panels (:data:`CURVE_COLUMNS`),
    mean ± std over its runs of the ``smooth``-episode moving average. A run with fewer
    than 2 episodes draws no line; a figure with a run of fewer than ``smooth`` episodes
    says so in its axes (and one with nothing to draw says why, in place of the curves)."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    from davs.experiments.monitor_csv import read_monitor

    groups: dict[tuple, dict[tuple, list[tuple[Any, list[dict]]]]] = defaultdict(
        lambda: defaultdict(list))
    for cfg, mon in runs:
        groups[_train_cell(cfg)][(cfg["method"], cfg.get("omega"))].append(
            (cfg.get("seed"), read_monitor(mon)))
    figs = []
    for gk, methods in sorted(groups.items(), key=lambda kv: str(kv[0])):
        fig = Figure(figsize=(14, 3.8))
        axes = fig.subplots(1, 3)
        for (m, w), seeds in sorted(methods.items(), key=lambda kv: _method_order(kv[0])):
            drawn = [rows for _, rows in seeds if len(rows) >= 2]
            if not drawn:
                continue
            t_max = min(r[-1]["timesteps"] for r in drawn)
            t_min = max(r[0]["timesteps"] for r in drawn)
            grid = np.linspace(t_min, max(t_max, t_min), 200)
            point = t_max <= t_min  # every episode at one step (2 workers, 1 episode each)
            for ax, col in zip(axes, CURVE_COLUMNS, strict=True):
                curves = []
                for rows in drawn:
                    t = np.array([r["timesteps"] for r in rows], dtype=float)
                    y = _smooth(np.array([r[col] for r in rows], dtype=float), smooth)
                    curves.append(np.interp(grid, t, y))
                c = np.array(curves)
                mu = c.mean(axis=0)
                sd = c.std(axis=0) if len(c) > 1 else np.zeros_like(mu)
                label = f"{method_label(m, w)} (n={len(drawn)})"
                line, = ax.plot(grid, mu, label=label, marker="o" if point else None,
                                markevery=[0] if point else None)
                ax.fill_between(grid, mu - sd, mu + sd, alpha=0.2, color=line.get_color())
        for ax, ylabel in zip(axes, CURVE_LABELS, strict=True):
            ax.set_ylabel(ylabel)
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_locator(MaxNLocator(CURVE_MAX_TICKS))
            ax.xaxis.set_major_formatter(FuncFormatter(steps_label))
            ax.grid(alpha=0.3)
        axes[0].set_ylim(-0.03, 1.03)
        if axes[0].get_legend_handles_labels()[0]:
            axes[0].legend(fontsize=8)
        note, empty = _few_episodes_note(methods, smooth)
        for ax in axes if note else ():
            ax.text(0.5, 0.5 if empty else 0.96, textwrap.fill(note, 48),
                    transform=ax.transAxes, ha="center", va="center" if empty else "top",
                    fontsize=8, color="0.2",
                    bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.6"})
        env, _, cam, ee, dyn, shape, var = gk
        fig.suptitle(f"{env}{f' [{var}]' if var else ''}: {cam} camera, {ee} EE, {dyn} "
                     f"dynamics, {shape} shape (moving average over {smooth} episodes, mean "
                     f"± std over seeds; reward undiscounted, as in the tables)", fontsize=9)
        fig.tight_layout(rect=(0, 0, 1, 0.95))
        name = f"curves_{env}_{cam}cam_{ee}ee"
        if (dyn, shape) != ("seen", "train"):
            name += f"_{dyn}_{shape}"
        if var:
            name += "_" + _slug(var)
        figs.append((f"{name}.png", fig))
    return figs


def _curve_pngs(runs: list[tuple[dict, Path]], smooth: int) -> list[tuple[str, bytes]]:
    """``(file name, PNG bytes)`` of :func:`curve_figures`, rendered in memory so that
    nothing is written before the whole report is computed."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    pngs = []
    for name, fig in curve_figures(runs, smooth):
        FigureCanvasAgg(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        pngs.append((name, buf.getvalue()))
    return pngs


# ---------------------------------------------------------------------------- per-run rows
def _train_cell(cfg: dict[str, Any]) -> tuple:
    """The cell (:attr:`GroupKey.cell`) of a run's training: its task (:func:`task_id`),
    births, dynamics, shape and variant, as its evaluations' cells name them."""
    e = cfg["env"]
    return (task_id(cfg["env_id"]), "", e["camera_birth"], e["ee_birth"],
            e.get("dynamics", "seen"), e.get("shape", "train"), variant(cfg["env_id"], e))


def _cell_title(cell: tuple) -> str:
    env, on, cam, ee, dyn, shape, var = cell
    return (f"**{env}{f' [{var}]' if var else ''}{f', evaluated on {on}' if on else ''}: "
            f"{cam} camera, {ee} EE, {dyn} dynamics, {shape} shape.**")


def _method_order(mw: tuple[str, float | None]) -> tuple:
    m, w = mw
    return (METHOD_ORDER.index(m) if m in METHOD_ORDER else 99, m, -1.0 if w is None else w)


def _method_name(m: str, w: float | None) -> str:
    """``ppo (w/o DAVS)``, ``davs (ω=1)``, ``vs``: the method as the CLI spells it, with the
    paper's label where that says more."""
    if m == "davs":
        return f"davs (ω={1.0 if w is None else float(w):g})"
    label = method_label(m, w)
    return m if label.lower() == m else f"{m} ({label})"


def _num(x: float | None, nd: int) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def _with_ci(m: float | None, ci: Any, nd: int) -> str:
    """``mean [lo, hi]``; the mean alone when the interval is missing or of zero width
    (every episode the same, e.g. 200 steps each)."""
    lo, hi = (ci if isinstance(ci, list | tuple) and len(ci) == 2 else (None, None))
    if lo is None or hi is None or (lo == hi == m):
        return _num(m, nd)
    return f"{_num(m, nd)} [{_num(lo, nd)}, {_num(hi, nd)}]"


def _pct(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "–"
    t = f"{100 * x:.1f}"
    return t[:-2] if t.endswith(".0") else t


def _success_cell(rate: float | None, ci: Any) -> str:
    if rate is None or not math.isfinite(rate):
        return "–"
    if isinstance(ci, list | tuple) and len(ci) == 2 and None not in ci:
        return f"{_pct(rate)} % [{_pct(ci[0])}, {_pct(ci[1])}]"
    return f"{_pct(rate)} %"


#: the fields of an episode row a pooled row needs; the others (``shape_index``) are optional
_EPISODE_FIELDS = tuple(f.name for f in fields(EvalEpisode) if f.default is MISSING)
_OPTIONAL_EPISODE_FIELDS = tuple(f.name for f in fields(EvalEpisode)
                                 if f.default is not MISSING)


def _episodes(e: dict[str, Any]) -> list[EvalEpisode] | None:
    """The evaluation's per-episode rows, or None when it has none (or unreadable ones);
    an optional field a row lacks (an older evaluation) takes its default."""
    rows = e.get("episodes")
    if not isinstance(rows, list) or not rows:
        return None
    try:
        return [EvalEpisode(**{k: r[k] for k in _EPISODE_FIELDS},
                            **{k: r[k] for k in _OPTIONAL_EPISODE_FIELDS if k in r})
                for r in rows]
    except (KeyError, TypeError):
        return None


def _stats_cells(st: dict[str, Any] | None) -> list[str]:
    """Episodes, length, reward, success and sim-failure cells of a summary."""
    if st is None:
        return ["–"] * 5
    sf = st.get("sim_failures")
    return [str(int(st.get("episodes", 0))),
            _with_ci(st.get("mean_length"), st.get("mean_length_ci95"), 1),
            _with_ci(st.get("mean_reward"), st.get("mean_reward_ci95"), 3),
            _success_cell(st.get("success_rate"), st.get("success_rate_ci95")),
            "–" if sf is None else str(int(sf))]


def _step(e: dict[str, Any]) -> str:
    """The step count of the checkpoint ``e`` evaluates, marked *not final* when it is not
    its run's final one (runs.md, behaviour.md)."""
    step = "–" if e["_step"] is None else str(e["_step"])
    return step if e["_final"] else f"{step} (not final)"


def runs_table(evals: list[dict[str, Any]]) -> str:
    """``runs.md``: per cell, a row per method and run (the evaluation of its final
    checkpoint that the tables use), each method's row pooled over the episodes of its
    runs, then a row per evaluation of another checkpoint (see the module docstring)."""
    groups: dict[GroupKey, list[dict[str, Any]]] = defaultdict(list)
    for e in evals:
        groups[_key(e)].append(e)
    cells: dict[tuple, dict[tuple, tuple[list, list]]] = defaultdict(dict)
    for k, es in groups.items():
        others = sorted((e for e in es if not e["_final"]), key=_run_order)
        cells[k.cell][(k.method, k.omega)] = (_one_per_run(es), others)
    lines = ["# Evaluations per run", "",
             "One row per run (its folder): the evaluation of its final checkpoint that the "
             "tables use (the plan's file for the setting, else the one with the most "
             "episodes). *step* is the step count of the checkpoint evaluated. Length ↓ and "
             "reward ↑ (undiscounted) are means with Student t 95 % intervals, success ↑ has a "
             "Wilson 95 % interval. *pooled* puts every run's evaluation episodes together. "
             "A row whose step is marked *not final* evaluates another checkpoint than its "
             "run's final one: it is listed here only, never in the tables or the pooled row.",
             ""]
    if not cells:
        lines.append("No evaluation JSONs found.")
    for cell in sorted(cells, key=lambda c: tuple(str(x) for x in c)):
        lines += [_cell_title(cell), "",
                  "| method | seed | run | step | episodes | length ↓ | reward ↑ | success ↑ | "
                  "sim failures |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        notes = []
        for mw in sorted(cells[cell], key=_method_order):
            name = _method_name(*mw)
            finals, others = cells[cell][mw]
            pooled: list[EvalEpisode] | None = []
            for e in finals:
                eps = _episodes(e)
                if eps is None or pooled is None:
                    pooled = None
                else:
                    pooled += eps
                lines.append(_run_row(name, e, _step(e)))
            if finals:
                steps = [e["_step"] for e in finals]
                lines.append(f"| {name} | pooled | {len(finals)} run(s) | {_steps_text(steps)} | "
                             + " | ".join(_stats_cells(summarize(pooled) if pooled else None))
                             + " |")
                if len(_known(steps)) > 1:
                    notes.append(f"† {name}: {_budget_note(steps)}.")
            for e in others:
                lines.append(_run_row(name, e, _step(e)))
        if any(_static_on_obstacle(m, cell[1] or cell[0]) for m, _ in cells[cell]):
            notes.append(f"static: {STATIC_OBSTACLE_NOTE}.")
        if notes:
            lines += ["", *notes]
        lines.append("")
    return "\n".join(lines).rstrip("\n")


def _run_row(name: str, e: dict[str, Any], step: str) -> str:
    """One evaluation's row of ``runs.md``; one without episodes shows its stored summary
    (and leaves nothing to pool)."""
    eps = _episodes(e)
    st = summarize(eps) if eps is not None else e["summary"]
    seed = e["meta"].get("train_seed")
    return (f"| {name} | {'–' if seed is None else seed} | {e['_run']} | {step} | "
            + " | ".join(_stats_cells(st)) + " |")


# ---------------------------------------------------------------------------- learning numbers
@dataclass(frozen=True)
class Improvement:
    """The last :data:`IMPROVEMENT_WINDOW_STEPS` env steps of a run against the ones before.

    Attributes:
        verdict: True if either difference's 95 % interval lies wholly above 0, False if
            neither does, None when a window holds fewer than 2 episodes.
        reason: why ``verdict`` is None (else None).
        last_window: ``(lo, hi]`` env steps of the last window.
        previous_window: ``(lo, hi]`` env steps of the previous window.
        last_episodes, previous_episodes: episodes that ended in each window.
        success_last, success_previous: success rates of the windows.
        success_diff: ``success_last - success_previous``.
        success_diff_ci95: Newcombe's hybrid score interval (method 10) of ``success_diff``.
        return_last, return_previous: mean undiscounted returns of the windows.
        return_diff: ``return_last - return_previous``.
        return_diff_ci95: Welch t interval of ``return_diff``.
    """

    verdict: bool | None
    reason: str | None
    last_window: tuple[int, int]
    previous_window: tuple[int, int]
    last_episodes: int
    previous_episodes: int
    success_last: float | None = None
    success_previous: float | None = None
    success_diff: float | None = None
    success_diff_ci95: tuple[float, float] | None = None
    return_last: float | None = None
    return_previous: float | None = None
    return_diff: float | None = None
    return_diff_ci95: tuple[float, float] | None = None


@dataclass(frozen=True)
class LearningStats:
    """What one run's ``monitor.csv`` says about its learning (module docstring).

    Attributes:
        final_steps: the step count of the run's final checkpoint (``final/meta.json``);
            None while the run has none (still training, or an old run without it).
        last_episode_step: ``timesteps`` of the last finished episode (0 for an empty
            monitor): below ``final_steps`` by the steps of the episodes unfinished at the
            end (a 512-step run whose episodes ended at 400 says 512 and 400).
        episodes: training episodes.
        sim_failures: episodes ended by a simulation failure.
        first_success_step: ``timesteps`` of the first successful episode (None if none).
        first_success_episode: its monitor ``episode`` index.
        steps_to_50: first ``timesteps`` where the full-window success average is >= 0.5.
        steps_to_90: the same for >= 0.9.
        success_window: episodes of that average.
        improvement: :func:`still_improving`.
    """

    final_steps: int | None
    last_episode_step: int
    episodes: int
    sim_failures: int
    first_success_step: int | None
    first_success_episode: int | None
    steps_to_50: int | None
    steps_to_90: int | None
    success_window: int
    improvement: Improvement


def _newcombe_diff(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float, float]:
    """``(p1 - p2, lo, hi)``: Newcombe's hybrid score 95 % interval (method 10 of his 1998
    paper), from the Wilson intervals of the two proportions."""
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson_interval(k1, n1)
    l2, u2 = wilson_interval(k2, n2)
    d = p1 - p2
    return (d, d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2),
            d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2))


def _welch_diff(x1: np.ndarray, x2: np.ndarray, level: float = 0.95
                ) -> tuple[float, float, float]:
    """``(mean1 - mean2, lo, hi)``: Welch's t interval (each needs >= 2 values)."""
    from scipy.special import stdtrit  # scipy.stats.t.ppf, without importing scipy.stats

    n1, n2 = len(x1), len(x2)
    v1, v2 = float(np.var(x1, ddof=1)) / n1, float(np.var(x2, ddof=1)) / n2
    d = float(np.mean(x1) - np.mean(x2))
    se = math.sqrt(v1 + v2)
    if se == 0.0:  # both windows constant: no spread, the difference is exact
        return d, d, d
    df = (v1 + v2) ** 2 / (v1 ** 2 / (n1 - 1) + v2 ** 2 / (n2 - 1))
    h = float(stdtrit(df, 0.5 + level / 2)) * se
    return d, d - h, d + h


def still_improving(rows: list[dict[str, Any]],
                    window_steps: int = IMPROVEMENT_WINDOW_STEPS) -> Improvement:
    """Compare the episodes of the last ``window_steps`` env steps of a run (monitor rows of
    :func:`davs.experiments.monitor_csv.read_monitor`) with those of the ``window_steps``
    before (module docstring)."""
    last = rows[-1]["timesteps"] if rows else 0
    lw = (last - window_steps, last)
    pw = (last - 2 * window_steps, last - window_steps)
    a = [r for r in rows if lw[0] < r["timesteps"] <= lw[1]]
    b = [r for r in rows if pw[0] < r["timesteps"] <= pw[1]]
    if len(a) < 2 or len(b) < 2:
        return Improvement(None, f"{len(a)} episode(s) in the last {window_steps} steps and "
                           f"{len(b)} in the {window_steps} before; each needs >= 2",
                           lw, pw, len(a), len(b))
    ka, kb = sum(r["success"] for r in a), sum(r["success"] for r in b)
    sd, slo, shi = _newcombe_diff(ka, len(a), kb, len(b))
    ra = np.array([r["return"] for r in a], dtype=float)
    rb = np.array([r["return"] for r in b], dtype=float)
    rd, rlo, rhi = _welch_diff(ra, rb)
    return Improvement(slo > 0 or rlo > 0, None, lw, pw, len(a), len(b),
                       ka / len(a), kb / len(b), sd, (slo, shi),
                       float(ra.mean()), float(rb.mean()), rd, (rlo, rhi))


def _steps_to(t: np.ndarray, avg: np.ndarray, level: float, window: int) -> int | None:
    # Points before the window is full average fewer episodes: a lucky first episode would
    # be "100 %" there, so they never count.
    hit = np.nonzero(avg[window - 1:] >= level)[0]
    return None if len(hit) == 0 else int(t[window - 1 + hit[0]])


def learning_stats(rows: list[dict[str, Any]], window: int = SUCCESS_WINDOW_EPISODES,
                   window_steps: int = IMPROVEMENT_WINDOW_STEPS,
                   final_steps: int | None = None) -> LearningStats:
    """The learning numbers of one run from its monitor rows (module docstring);
    ``final_steps`` is the step count of its final checkpoint (None: none yet)."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    t = np.array([r["timesteps"] for r in rows], dtype=np.int64)
    avg = _smooth(np.array([float(r["success"]) for r in rows]), window)
    first = next((r for r in rows if r["success"]), None)
    return LearningStats(
        final_steps=final_steps,
        last_episode_step=int(t[-1]) if len(t) else 0,
        episodes=len(rows),
        sim_failures=sum(r["sim_failure"] is not None for r in rows),
        first_success_step=None if first is None else int(first["timesteps"]),
        first_success_episode=None if first is None else int(first["episode"]),
        steps_to_50=_steps_to(t, avg, 0.5, window),
        steps_to_90=_steps_to(t, avg, 0.9, window),
        success_window=window,
        improvement=still_improving(rows, window_steps),
    )


def _signed(x: float, nd: int, scale: float = 1.0) -> str:
    return f"{scale * x:+.{nd}f}".replace("-", "−")


def _diff_cell(last: float | None, prev: float | None, d: float | None,
               ci: tuple[float, float] | None, nd: int, scale: float, unit: str) -> str:
    if d is None or ci is None or last is None or prev is None:
        return "–"
    return (f"{scale * last:.{nd}f}{unit} vs {scale * prev:.{nd}f}{unit} "
            f"({_signed(d, nd, scale)} [{_signed(ci[0], nd, scale)}, "
            f"{_signed(ci[1], nd, scale)}])")


@dataclass(frozen=True)
class Extension:
    """The plan's one extension rule for a training cell (docs/experiments.md): once every
    run of the cell has finished, if any run's success difference (its last
    :data:`IMPROVEMENT_WINDOW_STEPS` steps minus the ones before, :func:`still_improving`)
    has a 95 % lower bound above 0, every run of the cell continues to the extended budget.
    The return does not count.

    Attributes:
        fires: True (it fires), False (it does not), None (not decided yet).
        reason: the sentence the report prints.
        by: the runs whose lower bound is above 0.
        unfinished: the runs without a whole ``final/`` at their budget
            (:func:`run_finished`).
        undecided: the runs with fewer than 2 episodes in a window (no interval).
        extended: the runs already extended once (a kept ``final_<budget>/``,
            :func:`davs.experiments.checkpoint.keep_final_before_extension`); with any, the
            rule is spent: it never fires again, and the reason says what it would read.
    """

    fires: bool | None
    reason: str
    by: tuple[str, ...]
    unfinished: tuple[str, ...]
    undecided: tuple[str, ...]
    extended: tuple[str, ...] = ()


def _run_label(en: dict[str, Any]) -> str:
    return f"{_method_name(en['method'], en['omega'])} seed " \
           f"{'–' if en['seed'] is None else en['seed']}"


def extension_rule(entries: list[dict[str, Any]]) -> Extension:
    """:class:`Extension` of one cell's ``learning.json`` entries (each with
    ``finished``)."""
    by, undecided = [], []
    for en in entries:
        ci = en["improvement"]["success_diff_ci95"]
        if ci is None:
            undecided.append(en)
        elif ci[0] > 0:
            by.append(en)
    unfinished = [en for en in entries if not en["finished"]]
    above = "; ".join(
        f"{_run_label(en)} ({_pp(en['improvement']['success_diff'])} "
        f"{_pp_ci(en['improvement']['success_diff_ci95'])} points)" for en in by)
    if unfinished:
        fires = None
        reason = (f"not decided yet: {len(unfinished)} of {len(entries)} run(s) have not "
                  f"finished ({', '.join(_run_label(en) for en in unfinished)})"
                  + (f"; above 0 already: {above}" if by else ""))
    elif by:
        fires, reason = True, (f"fires: {above}; every run of this cell continues to the "
                               f"extended budget")
    elif undecided:
        fires = None
        reason = (f"not decided: {', '.join(_run_label(en) for en in undecided)} "
                  f"with fewer than 2 episodes in a window")
    else:
        fires, reason = False, "does not fire: no run's lower bound is above 0"
    extended = [en for en in entries if en.get("extended_from")]
    if extended:
        # One extension, by a rule fixed in advance: once it has run, the rule is spent.
        kept = sorted({k for en in extended for k in en["extended_from"]})
        now = (f"above 0 at this budget: {above}" if by
               else "no run's lower bound is above 0 at this budget")
        fires, reason = False, (
            f"spent: the cell was extended once already ({len(extended)} of {len(entries)} "
            f"run(s) keep {', '.join(kept)}/), and the rule allows no other extension ({now}"
            + (f"; {len(unfinished)} run(s) still training" if unfinished else "") + ")")
    return Extension(fires, reason, tuple(en["run"] for en in by),
                     tuple(en["run"] for en in unfinished),
                     tuple(en["run"] for en in undecided),
                     tuple(en["run"] for en in extended))


def learning_table(runs: list[tuple[dict[str, Any], Path]],
                   window: int = SUCCESS_WINDOW_EPISODES,
                   window_steps: int = IMPROVEMENT_WINDOW_STEPS
                   ) -> tuple[str, list[dict[str, Any]], list[dict[str, Any]]]:
    """``learning.md`` and the run and cell entries of ``learning.json``:
    :func:`learning_stats` of every run, one table per cell, under it the cell's
    :func:`extension_rule`."""
    from davs.experiments.checkpoint import kept_finals
    from davs.experiments.monitor_csv import read_monitor

    entries = []
    for cfg, mon in runs:
        e = cfg["env"]
        st = learning_stats(read_monitor(mon), window, window_steps,
                            final_steps=_final_steps(mon.parent))
        entries.append({
            "run": str(mon.parent), "env_id": cfg["env_id"], "task": task_id(cfg["env_id"]),
            "camera_birth": e["camera_birth"],
            "ee_birth": e["ee_birth"], "dynamics": e.get("dynamics", "seen"),
            "shape": e.get("shape", "train"), "variant": variant(cfg["env_id"], e),
            "method": cfg["method"], "omega": cfg.get("omega"), "seed": cfg.get("seed"),
            "finished": run_finished(mon.parent, cfg),
            "extended_from": [k.name for k in kept_finals(mon.parent)], **asdict(st)})
    k = window_steps / 1000
    kk = f"{k:g} k"
    lines = ["# Learning per run", "",
             f"From each run's `monitor.csv` (training episodes). *Final steps*: the step "
             f"count of the run's final checkpoint (`final/`; – while it has none); *last "
             f"episode*: the step at which its last finished episode ended. *First success*: "
             f"env step "
             f"and episode index of the first successful episode. *Steps to 50 % / 90 %*: "
             f"first env step where the success rate over the trailing {window} episodes "
             f"reaches it (only once {window} episodes are in). *Last {kk} vs previous "
             f"{kk}*: episodes that ended in the last {window_steps} env steps against the "
             f"{window_steps} before, difference last − previous with a 95 % interval "
             f"(success: Newcombe's hybrid score, percentage points; return: undiscounted, "
             f"Welch t). *Still improving*: yes if either interval lies wholly above 0; – if "
             f"a window has fewer than 2 episodes. Under each cell, the plan's *extension "
             f"rule*, which reads the success interval alone (docs/experiments.md), at each "
             f"run's last episode.", ""]
    cells: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for (cfg, _), en in zip(runs, entries, strict=True):
        cells[_train_cell(cfg)].append(en)
    if not cells:
        lines.append("No run directories (config.json + monitor.csv) found.")
    cell_entries: list[dict[str, Any]] = []
    for cell in sorted(cells, key=lambda c: tuple(str(x) for x in c)):
        lines += [_cell_title(cell), "",
                  f"| method | seed | final steps | last episode | episodes | sim failures | "
                  f"first success "
                  f"(step, episode) | steps to 50 % | steps to 90 % | success last {kk} vs "
                  f"previous {kk} (diff [CI]) | return last {kk} vs previous (diff [CI]) | "
                  f"still improving |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        rows = sorted(cells[cell], key=lambda en: (*_method_order((en["method"], en["omega"])),
                                                   str(en["seed"]), en["run"]))
        for en in rows:
            im = en["improvement"]
            first = ("–" if en["first_success_step"] is None
                     else f"{en['first_success_step']}, {en['first_success_episode']}")
            verdict = {True: "yes", False: "no", None: "–"}[im["verdict"]]
            lines.append(
                f"| {_method_name(en['method'], en['omega'])} | "
                f"{'–' if en['seed'] is None else en['seed']} | "
                f"{'–' if en['final_steps'] is None else en['final_steps']} | "
                f"{en['last_episode_step']} | {en['episodes']} | {en['sim_failures']} | {first} | "
                f"{'–' if en['steps_to_50'] is None else en['steps_to_50']} | "
                f"{'–' if en['steps_to_90'] is None else en['steps_to_90']} | "
                + _diff_cell(im["success_last"], im["success_previous"], im["success_diff"],
                             im["success_diff_ci95"], 1, 100.0, " %")
                + " | "
                + _diff_cell(im["return_last"], im["return_previous"], im["return_diff"],
                             im["return_diff_ci95"], 3, 1.0, "")
                + f" | {verdict} |")
        if any(_static_on_obstacle(en["method"], cell[0]) for en in rows):
            lines += ["", f"static: {STATIC_OBSTACLE_NOTE}."]
        ext = extension_rule(rows)
        lines += ["", f"*Extension rule* (success only: a run's success difference, last "
                      f"{kk} minus previous {kk}, with its 95 % lower bound above 0, once "
                      f"every run of the cell has finished): **{ext.reason}**. It reads the "
                      f"{len(rows)} run(s) found here: a run of the plan that has not started "
                      f"is not one of them (`davs grid --status` lists the plan's)."]
        env, _, cam, ee, dyn, shape, var = cell
        cell_entries.append({"task": env, "camera_birth": cam, "ee_birth": ee,
                             "dynamics": dyn, "shape": shape, "variant": var,
                             "runs": [en["run"] for en in rows], "extension": asdict(ext)})
        lines.append("")
    return "\n".join(lines).rstrip("\n"), entries, cell_entries


# ---------------------------------------------------------------------------- behaviour
#: (heading, behaviour keys, decimals): the columns of ``behaviour.md``; ``a → b`` cells show
#: two keys' means, one cell per row of the table
BEHAVIOUR_COLUMNS: tuple[tuple[str, tuple[str, ...], int], ...] = (
    ("opening: mouth area at birth → most (units²)", ("mouth_area_birth", "mouth_area_max"), 3),
    ("EE highest lift, final offset x (units)", ("ee_max_lift", "ee_final_offset_x"), 2),
    ("camera final pitch, yaw (°)", ("camera_final_pitch_deg", "camera_final_yaw_deg"), 1),
    ("camera path (°)", ("camera_path_deg",), 1),
    ("first cube pixel (action)", ("first_cube_pixel_step",), 1),
    ("Φ at birth → most", ("potential_birth", "potential_max"), 2),
    ("Φ longest plateau, first rise, last rise (actions)",
     ("potential_longest_plateau", "potential_first_rise", "potential_last_rise"), 1),
    ("Φ drawdown", ("potential_drawdown",), 2),
)


def behaviour_table(evals: list[dict[str, Any]]) -> str:
    """``behaviour.md``: per cell, a row per traced evaluation (``davs evaluate --trace``,
    whose JSON holds ``behaviour``, :func:`davs.experiments.trace.summarize_behaviour`):
    its checkpoint's step (*not final* when it is not the run's final one, e.g. the 50 k
    final of a run extended since), success and the means over its episodes of
    :data:`BEHAVIOUR_COLUMNS`. A figure the trace lacks (an old trace, or no episode with a
    cube pixel) shows ``–``."""
    cells: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for e in evals:
        if isinstance(e.get("behaviour"), dict):
            cells[_key(e).cell].append(e)
    lines = ["# Behaviour of the traced evaluations", "",
             "Means over each traced evaluation's episodes (`davs evaluate --trace`; "
             "`davs.experiments.trace.summarize_behaviour` defines every figure). Φ is Eq. 6's "
             "potential; its plateaus and rises are the probe's ladder measures (L2).", ""]
    if not cells:
        lines.append("No traced evaluations found.")
    for cell in sorted(cells, key=lambda c: tuple(str(x) for x in c)):
        lines += [_cell_title(cell), "",
                  "| policy | seed | step | success | "
                  + " | ".join(h for h, _, _ in BEHAVIOUR_COLUMNS) + " |",
                  "| --- | --- | --- | --- |" + " --- |" * len(BEHAVIOUR_COLUMNS)]
        rows = sorted(cells[cell], key=lambda e: (_method_order((e["meta"]["method"],
                                                                 e["meta"].get("omega"))),
                                                  e["meta"].get("train_seed") or 0,
                                                  e["_path"]))
        for e in rows:
            b, m, st = e["behaviour"], e["meta"], e["summary"]
            cols = []
            for head, keys, nd in BEHAVIOUR_COLUMNS:
                vals = [b[k]["mean"] if isinstance(b.get(k), dict) else None for k in keys]
                sep = " → " if "→" in head else ", "
                cols.append(sep.join(_num(v, nd) for v in vals))
            seed = m.get("train_seed")
            lines.append(f"| {_method_name(m['method'], m.get('omega'))} | "
                         f"{'–' if seed is None else seed} | "
                         f"{_step(e)} | "
                         f"{int(st.get('successes', 0))}/{int(st.get('episodes', 0))} | "
                         + " | ".join(cols) + " |")
        lines.append("")
    return "\n".join(lines).rstrip("\n")


def _layouts(agg: dict[GroupKey, dict], probes: dict[str, Probe] | None = None
             ) -> list[str]:
    """The paper's two layouts for each task version that a policy was trained and
    evaluated on (newest first; the latest if none), each drawn once: a version whose table
    shows the same tasks as a newer one's (CubeBagClean-v3's is -v4's) is not drawn
    again, and an older version's table holding no group is not drawn."""
    # the version of each task's newest id: CubeBagClean-v3's runs are in v5's layouts
    versions = sorted({env_spec(task_id(i)).version for a in agg.values()
                       if a["evaluated_on"] == a["env_id"]
                       for i in (a["train_env_ids"] or [a["env_id"]]) if i in _KNOWN_IDS}
                      or {LATEST_VERSION}, reverse=True)
    md: list[str] = []
    drawn: set[tuple] = set()
    shown: dict[str, set[str]] = defaultdict(set)  # table -> the tasks of its drawn columns
    for v in versions:
        for table, envs in ((table1, (task_id(env_id_for(False, v)),)),
                            (table2, _table2_envs(v))):
            # an older version's layout only where a column no newer layout shows holds a
            # group (v3's Table 2 would be an empty CubeBagObst-v3 beside v5's Clean runs)
            held = any(_in_layout(a, e) for a in agg.values()
                       for e in set(envs) - shown[table.__name__])
            if (table.__name__, envs) not in drawn and (held or v == versions[0]):
                drawn.add((table.__name__, envs))
                shown[table.__name__].update(envs)
                md += [table(agg, v, probes), ""]
    return md


def _clean(x: Any) -> Any:
    """``x`` with every non-finite float as None: NaN (e.g. a CI of one seed) is not JSON."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def _json_bytes(x: Any) -> bytes:
    return json.dumps(_clean(x), indent=1, allow_nan=False, default=str).encode()


def _write_files(out: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` (name -> contents) in folder ``out``, each through a temporary file
    beside it renamed over it (``os.replace``), the renames only once every temporary file
    is whole: a failed write leaves the old files as they were (and no temporary file)."""
    out.mkdir(parents=True, exist_ok=True)
    staged: list[tuple[Path, Path]] = []
    try:
        for name, data in files.items():
            dst = out / name
            tmp = dst.with_name(dst.name + ".tmp")
            staged.append((tmp, dst))
            tmp.write_bytes(data)
    except BaseException:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        raise
    for tmp, dst in staged:
        os.replace(tmp, dst)


def build_report(runs_dir: str | Path, out_dir: str | Path,
                 smooth: int = SUCCESS_WINDOW_EPISODES,
                 finished_only: bool = False,
                 probes: list[str | Path] | tuple = (),
                 compare: str | Path | None = None) -> dict[str, str]:
    """Write ``tables.md``, ``summary.json``, ``runs.md``, ``learning.md``,
    ``learning.json``, ``behaviour.md``, ``comparison.md``, ``comparison.json``,
    ``shapes.md``, ``shapes.json``, with ``compare`` ``compare.md`` and ``compare.json``,
    and learning-curve PNGs; returns their paths (keys ``tables``, ``summary``, ``runs``,
    ``learning``, ``learning_json``, ``behaviour``, ``comparison``, ``comparison_json``,
    ``shapes``, ``shapes_json``, ``compare``, ``compare_json``, ``curves0`` ...).

    ``smooth`` is the curves' moving-average window only: the learning numbers use
    :data:`SUCCESS_WINDOW_EPISODES`, so that they do not change with a plotting choice.
    ``finished_only`` leaves out the runs still training (their curves would cut every
    seed's mean short at the youngest run's step); evaluations are written for finished
    runs only, so it changes the curves and ``learning.*``.

    ``probes`` are committed probe JSONs (``davs probe-task --out``) of T6 by birth cell
    (:func:`read_probe`), each of the task its ``summary.env_id`` names: their T6 stands
    beside each cell of the paper's tables and of ``comparison.md``.

    ``compare`` is a second runs folder (the budget check: results/v3's cells at 150 k
    against these at 50 k): ``compare.md`` and ``compare.json`` set every group of learned
    policies found in both side by side (:func:`compare_groups`).

    ``out_dir`` holds the whole old report or the whole new one: every file is computed
    before the first is written, each is written to a temporary file, and the temporary
    files replace the old ones only once all are written (only a kill during those renames,
    a few microseconds, could mix the two). Curves of an old report that the new one does
    not draw (a group no longer found) are then deleted.

    Raises:
        NoEvaluations: ``runs_dir`` holds no evaluation at all (run folders without one
            included: a report of their training alone would read as an empty table).
        ValueError: ``runs_dir`` does not exist; an evaluation JSON, a run's
            ``config.json`` or a ``monitor.csv`` is malformed (the message names the
            file). ``out_dir`` is then unchanged.
    """
    root = Path(runs_dir)
    if not root.is_dir():
        raise ValueError(f"--runs {root} is not a directory")
    if smooth < 1:
        raise ValueError(f"smooth must be >= 1, got {smooth}")
    out = Path(out_dir)
    probes = read_probes(list(probes))  # bad input first, before the tree is searched
    other = None
    if compare is not None:
        other_root = Path(compare)
        if not other_root.is_dir():
            raise ValueError(f"--compare {other_root} is not a directory")
        other_evals = find_evals(other_root)
        if not other_evals:
            raise ValueError(f"--compare {other_root}: no evaluation there to compare with")
        other = aggregate(other_evals)
    evals = find_evals(root)
    runs = find_runs(root, finished_only=finished_only)
    if not evals:
        n_json = sum(1 for _ in root.rglob("*.json"))
        raise NoEvaluations(
            f"no evaluation under {root} (searched {n_json} *.json file(s), found "
            f"{len(runs)} run folder(s)): write one with `davs evaluate --checkpoint RUN "
            f"--out RUN/eval.json`")
    kept = kept_groups(evals)
    agg = aggregate(evals, kept)
    md = ["# DAVS reproduction: results", "",
          f"Built from {len(evals)} evaluation file(s) and {len(runs)} run(s) under `{root}`.",
          ""]
    md += _layouts(agg, probes)
    md += [all_groups_table(agg), ""]
    learning_md, learning, learning_cells = learning_table(runs)
    diffs = davs_vs_ppo(kept, probes)
    shapes = shape_results(kept)
    # key -> (file name, contents); all computed before anything is written
    contents: dict[str, tuple[str, bytes]] = {
        "tables": ("tables.md", "\n".join(md).encode()),
        "summary": ("summary.json", _json_bytes([dict(a) for a in agg.values()])),
        "runs": ("runs.md", (runs_table(evals) + "\n").encode()),
        "learning": ("learning.md", (learning_md + "\n").encode()),
        "learning_json": ("learning.json", _json_bytes({
            "improvement_window_steps": IMPROVEMENT_WINDOW_STEPS,
            "success_window_episodes": SUCCESS_WINDOW_EPISODES, "runs": learning,
            "cells": learning_cells})),
        "behaviour": ("behaviour.md", (behaviour_table(evals) + "\n").encode()),
        "comparison": ("comparison.md", (comparison_table(diffs, probes) + "\n").encode()),
        "shapes": ("shapes.md", (shapes_table(shapes) + "\n").encode()),
        "shapes_json": ("shapes.json", _json_bytes([
            {**asdict(r), "key": r.key._asdict(),
             "per_shape": {str(i): list(v) for i, v in r.per_shape.items()}}
            for r in shapes])),
        "comparison_json": ("comparison.json", _json_bytes([asdict(d) for d in diffs])),
    }
    if other is not None:
        rows = compare_groups(agg, other)
        contents["compare"] = ("compare.md", (compare_table(rows, root, Path(compare))
                                              + "\n").encode())
        contents["compare_json"] = ("compare.json", _json_bytes(rows))
    for i, (name, png) in enumerate(_curve_pngs(runs, smooth)):
        contents[f"curves{i}"] = (name, png)
    _write_files(out, dict(contents.values()))
    names = {name for name, _ in contents.values()}
    for old in sorted(out.glob("curves_*.png")):
        if old.name not in names:
            log.info("report: removed %s, a curve of the old report", old)
            old.unlink(missing_ok=True)
    return {k: str(out / name) for k, (name, _) in contents.items()}
