"""Experiment plans: the TOML file that names every training run and evaluation of a grid.

A plan (``plans/paper.toml``, ``plans/smoke.toml``) is read and checked whole by
:func:`load_plan` before anything starts; any error is one :class:`PlanError` line that names
the place (``cell 'x', method 'davs'``) and the key. Its tables::

    [grid]                      # optional
    description = "..."
    retries = 2                 # re-runs of a failed trial (default 2: 3 attempts in all)

    [defaults]                  # run settings for every run (a cell or a method overrides)
    steps = 50_000              # env-step budget of each run (TrainConfig.total_steps, <= 10^9)
    seeds = [0, 1]              # training seeds: one run per seed (0 .. 4294967295)
    n_envs = 2                  # env workers of a run (1 .. 64)
    checkpoint_minutes = 3.0
    keep_checkpoints = 3
    ppo = { n_steps = 256 }     # PPOConfig fields
    env_options = { image_size = 64 }   # CubeBagConfig fields (not births, obstacle, version)
    env = "CubeBagClean-v2"     # the env id (default for cells)
    evaluations = ["seen"]      # evaluation names (default for cells)

    [evaluations.seen]          # one table per evaluation kind
    file = "eval.json"          # written in the run folder; eval*.json (default eval_<name>.json)
    episodes = 100              # scenes seed_start .. seed_start + episodes - 1 (<= 100 000)
    seed_start = 0
    dynamics = "new"            # env overrides of davs.experiments.evaluate.OVERRIDABLE
    deferred = true             # start only when no training or undeferred evaluation is ready

    [[cell]]                    # one table per cell: DIR/<name>/<run>_seed<k>/
    name = "clean_fixcam_fixee"
    env = "CubeBagClean-v2"
    camera_birth = "fixed"
    ee_birth = "fixed"
    methods = [{ method = "ppo" }, { method = "davs", omega = 0.5, name = "davs_w0.5" }]
    evaluations = ["seen", "newdyn"]

A method entry is a method name or a table with ``method``, ``omega`` (``davs`` only),
``name`` (the run folder's prefix; default the method, or ``davs_w<omega>`` for a DAVS
omega other than 1), ``evaluations`` and any run setting. Run settings merge defaults <
cell < method (``ppo`` and ``env_options`` key by key). The plan's order is the order of
work (see :mod:`davs.experiments.grid`): cell by cell, method by method, seed by seed. A
cell may appear in several ``[[cell]]`` tables (to order its runs among other cells'), all
with the same env and births; its runs must still have distinct folders.

**A part of a plan** (``davs grid --only KEY``): :meth:`Plan.select` keeps the runs that
some KEYs select, with their evaluations, in the plan's order; :func:`select_keys` is the
rule, by the run keys ``<cell>/<run>_seed<k>`` that ``davs grid --status`` prints.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from davs.env_specs import env_spec
from davs.envs.config import ALLOWED, CubeBagConfig, finite_number
from davs.experiments.config import (
    MAX_EPISODES,
    MAX_N_ENVS,
    MAX_SEED,
    PPOConfig,
    TrainConfig,
    check_method,
    check_omega,
)

__all__ = ["EvalSpec", "Plan", "PlanError", "RunSpec", "load_plan", "parse_plan",
           "select_keys"]

#: run settings, allowed in [defaults], a [[cell]] and a method entry
RUN_KEYS = ("steps", "seeds", "n_envs", "checkpoint_minutes", "keep_checkpoints", "ppo",
            "env_options")
TOP_KEYS = ("grid", "defaults", "evaluations", "cell")
GRID_KEYS = ("description", "retries")
DEFAULT_KEYS = RUN_KEYS + ("env", "evaluations")
CELL_KEYS = RUN_KEYS + ("name", "env", "camera_birth", "ee_birth", "methods", "evaluations")
METHOD_KEYS = RUN_KEYS + ("method", "omega", "name", "evaluations")
#: env overrides an evaluation may set (those of davs.experiments.evaluate.OVERRIDABLE)
EVAL_OVERRIDES = ("camera_birth", "ee_birth", "dynamics", "shape", "bag_mesh")
EVAL_KEYS = ("file", "episodes", "seed_start", "deferred") + EVAL_OVERRIDES
#: CubeBagConfig fields a plan may not set in env_options (the id or the cell sets them)
_ENV_RESERVED = ("obstacle", "task_version", "camera_birth", "ee_birth")
DEFAULT_RETRIES = 2
#: the largest step budget of a run: 10^9 env steps are months of training at the tens of env
#: steps per second a run makes here, so a larger number is a typo (an exponent), not a plan
MAX_STEPS = 10**9

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_EVAL_FILE = re.compile(r"^eval[A-Za-z0-9._-]*\.json$")


class PlanError(ValueError):
    """A plan that cannot run: unreadable, not TOML, or a bad key or value."""


@dataclass(frozen=True)
class EvalSpec:
    """One evaluation of a trained run (``davs evaluate`` on its ``final`` checkpoint).

    Attributes:
        name: the evaluation's name in the plan (``seen``, ``newdyn``, ...).
        file: output JSON in the run folder (``eval*.json``, the files ``davs report`` reads).
        episodes: number of scenes; seeds ``seed_start .. seed_start + episodes - 1``.
        seed_start: first scene seed.
        overrides: env options changed from the training config, as sorted ``(key, value)``
            pairs (keys from :data:`EVAL_OVERRIDES`).
        deferred: start only when no training and no undeferred evaluation is ready to start.
    """

    name: str
    file: str
    episodes: int = 100
    seed_start: int = 0
    overrides: tuple[tuple[str, Any], ...] = ()
    deferred: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "file": self.file, "episodes": self.episodes,
                "seed_start": self.seed_start, "overrides": dict(self.overrides),
                "deferred": self.deferred}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvalSpec:
        d = dict(d)
        d["overrides"] = tuple(sorted(dict(d.get("overrides", {})).items()))
        return cls(**d)


@dataclass(frozen=True)
class RunSpec:
    """One training run of a plan and the evaluations it gets.

    Attributes:
        cell: the cell's name (a folder of the output directory).
        name: the run's name without the seed (``ppo``, ``davs``, ``davs_w0.5``).
        config: the full training config.
        evaluations: the evaluations of its final checkpoint, in the plan's order.
        rel_dir: the run folder relative to the output directory,
            ``<cell>/<name>_seed<seed>``.
    """

    cell: str
    name: str
    config: TrainConfig
    evaluations: tuple[EvalSpec, ...]
    rel_dir: str

    @property
    def key(self) -> str:
        """``<cell>/<name>_seed<k>``: how lines and errors name the run."""
        return self.rel_dir

    def run_dir(self, out: str | Path) -> Path:
        return Path(out) / self.rel_dir


@dataclass(frozen=True)
class Plan:
    """A checked plan: its runs in the order of work.

    Attributes:
        path: the file it was read from ("" if parsed from a dict).
        description: free text.
        retries: re-runs of a failed trial before it counts as failed.
        runs: the training runs, in the plan's order.
        only: the KEYs that selected ``runs`` from the file's (:meth:`select`); empty: all
            of them.
    """

    path: str
    description: str
    retries: int
    runs: tuple[RunSpec, ...]
    only: tuple[str, ...] = ()

    @property
    def n_evaluations(self) -> int:
        return sum(len(r.evaluations) for r in self.runs)

    def select(self, only: Sequence[str]) -> Plan:
        """The plan with only the runs that the KEYs ``only`` select (:func:`select_keys`),
        each with all its evaluations, in the plan's order.

        Raises:
            PlanError: a KEY that selects no run (one line naming it; see
                :func:`select_keys`).
        """
        where = f"plan {self.path}" if self.path else "the plan"
        keep = select_keys([r.key for r in self.runs], only, where)
        return dataclasses.replace(self, runs=tuple(self.runs[i] for i in keep),
                                   only=tuple(only))


def select_keys(keys: Sequence[str], only: Sequence[str], where: str) -> list[int]:
    """Which run keys ``<cell>/<run>_seed<k>`` the KEYs ``only`` select: the rule of
    ``davs grid --only``.

    A KEY selects every key that starts with it: ``clean_fixcam_fixee`` that cell's runs,
    ``clean`` every cell whose name starts with ``clean``, ``clean_randcam_randee/davs_seed``
    the runs named ``davs`` (``.../davs`` also ``davs_w0`` and ``davs_w0.5``). A KEY that is
    a whole key selects that run only: ``c/ppo_seed1`` is not also ``c/ppo_seed10``.

    Args:
        keys: the run keys, in the plan's order.
        only: the KEYs (any run they select counts once).
        where: what holds the keys, for the error (``plan plans/paper.toml``).

    Returns:
        The indices of the selected keys, ascending: the order of ``keys``.

    Raises:
        PlanError: an empty KEY, or a KEY that selects nothing: one line naming it and the
            cells, or, when the KEY's part before a ``/`` names a cell, that cell's runs.
    """
    chosen: set[int] = set()
    for key in only:
        if not key:
            raise PlanError("an empty KEY; give a cell, a run key <cell>/<run>_seed<k> or a "
                            "prefix of one")
        hit = ([keys.index(key)] if key in keys else
               [i for i, k in enumerate(keys) if k.startswith(key)])
        if not hit:
            raise PlanError(f"{key!r} matches no run of {where}; {_suggest(keys, key)}")
        chosen.update(hit)
    return sorted(chosen)


def _suggest(keys: Sequence[str], key: str) -> str:
    """What a KEY that selects nothing could have been: its cell's runs, or the cells."""
    cells = list(dict.fromkeys(k.split("/", 1)[0] for k in keys))
    if not cells:
        return "it has no runs"
    cell = key.split("/", 1)[0]
    if "/" in key and cell in cells:
        runs = [k.split("/", 1)[1] for k in keys if k.startswith(cell + "/")]
        return f"cell {cell}'s runs: {', '.join(runs)}"
    return f"its cells: {', '.join(cells)}"


def load_plan(path: str | Path) -> Plan:
    """Read and check a plan file.

    Raises:
        PlanError: unreadable file, invalid TOML, or any bad key or value (one line).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanError(f"plan {p}: cannot read it ({getattr(exc, 'strerror', None) or exc})") \
            from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"plan {p}: not valid TOML: {exc}") from None
    return parse_plan(data, str(p))


def parse_plan(data: dict[str, Any], path: str = "") -> Plan:
    """Check a plan given as the dict ``tomllib`` makes of it; see :func:`load_plan`."""
    where = f"plan {path}" if path else "plan"
    try:
        plan = _parse(data)
    except PlanError as exc:
        raise PlanError(f"{where}: {exc}") from None
    return dataclasses.replace(plan, path=path)


# ------------------------------------------------------------------------ checking
def _keys(d: Any, allowed: tuple[str, ...], where: str) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise PlanError(f"{where} must be a table, got {_show(d)}")
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise PlanError(f"{where}: unknown key {unknown[0]!r}; known: {sorted(allowed)}")
    return d


def _show(v: Any) -> str:
    return f"{type(v).__name__} {v!r}" if not isinstance(v, dict | list) else type(v).__name__


def _int(v: Any, low: int, what: str, high: int | None = None) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < low:
        raise PlanError(f"{what} must be an integer >= {low}, got {v!r}")
    if high is not None and v > high:
        raise PlanError(f"{what} must be at most {high:_}, got {v:_}")
    return v


def _name(v: Any, what: str) -> str:
    if not isinstance(v, str) or not _NAME.match(v):
        raise PlanError(f"{what} must be a folder name of letters, digits, '.', '_' or '-', "
                        f"got {v!r}")
    return v


def _parse(data: dict[str, Any]) -> Plan:
    _keys(data, TOP_KEYS, "the top level")
    grid = _keys(data.get("grid", {}), GRID_KEYS, "[grid]")
    retries = _int(grid.get("retries", DEFAULT_RETRIES), 0, "[grid] retries")
    description = grid.get("description", "")
    if not isinstance(description, str):
        raise PlanError(f"[grid] description must be a string, got {_show(description)}")
    defaults = _keys(data.get("defaults", {}), DEFAULT_KEYS, "[defaults]")
    evals = _parse_evaluations(data.get("evaluations", {}))
    cells = data.get("cell")
    if not isinstance(cells, list) or not cells:
        raise PlanError("no [[cell]]: a plan needs at least one cell")
    runs: list[RunSpec] = []
    # A cell may be split over several [[cell]] tables, to order its runs among other cells'
    # (the paper plan runs Table 1's runs of a cell before Table 2's); every part must then
    # train the same task with the same births, since they share one folder.
    task_of_cell: dict[str, tuple[Any, ...]] = {}
    for i, cell in enumerate(cells):
        where = f"[[cell]] #{i + 1}"
        if not isinstance(cell, dict):
            raise PlanError(f"{where} must be a table, got {_show(cell)}")
        name = _name(cell.get("name"), f"{where} name")
        where = f"cell {name!r}"
        _keys(cell, CELL_KEYS, where)
        part = _parse_cell(cell, name, where, defaults, evals)
        for r in part:
            e = r.config.env
            task = (r.config.env_id, e.camera_birth, e.ee_birth)
            if task_of_cell.setdefault(name, task) != task:
                raise PlanError(f"{where} appears twice with another env or births "
                                f"({task_of_cell[name]} and {task}): its parts share a "
                                f"folder")
        runs += part
    dirs: set[str] = set()
    for r in runs:
        if r.rel_dir in dirs:
            raise PlanError(f"two runs write to {r.rel_dir}: give the methods distinct names")
        dirs.add(r.rel_dir)
    return Plan(path="", description=description, retries=retries, runs=tuple(runs))


def _parse_evaluations(table: Any) -> dict[str, EvalSpec]:
    if not isinstance(table, dict):
        raise PlanError(f"[evaluations] must be a table of tables, got {_show(table)}")
    out: dict[str, EvalSpec] = {}
    for name, t in table.items():
        where = f"[evaluations.{name}]"
        _name(name, f"evaluation name {name!r}")
        _keys(t, EVAL_KEYS, where)
        file = t.get("file", f"eval_{name}.json")
        if not isinstance(file, str) or not _EVAL_FILE.match(file):
            raise PlanError(f"{where} file must be a file name eval*.json, got {file!r}")
        episodes = _int(t.get("episodes", 100), 1, f"{where} episodes", MAX_EPISODES)
        seed_start = _int(t.get("seed_start", 0), 0, f"{where} seed_start")
        deferred = t.get("deferred", False)
        if not isinstance(deferred, bool):
            raise PlanError(f"{where} deferred must be true or false, got {deferred!r}")
        overrides = {}
        for key in EVAL_OVERRIDES:
            if key not in t:
                continue
            v = t[key]
            if key == "bag_mesh":
                _check_mesh_file(v, where)
            elif v not in ALLOWED[key]:
                raise PlanError(f"{where} {key}={v!r} is not allowed; choose one of "
                                f"{list(ALLOWED[key])}")
            overrides[key] = v
        out[name] = EvalSpec(name, file, episodes, seed_start, tuple(sorted(overrides.items())),
                             deferred)
    files = [e.file for e in out.values()]
    dup = sorted({f for f in files if files.count(f) > 1})
    if dup:
        raise PlanError(f"[evaluations]: two evaluations write {dup[0]}")
    return out


def _check_mesh_file(v: Any, where: str) -> None:
    """Refuse a ``bag_mesh`` that is not the path of a file, before any trial starts.

    Only that the file exists: loading it is the env's check (at ``gym.make``), which would
    otherwise fail in every trial of the run, each retried, after Ray has started. A relative
    path is taken from the folder the grid runs in, as the env takes it.
    """
    if not isinstance(v, str) or not v:  # Path("") would be the current folder
        raise PlanError(f"{where} bag_mesh must be a path, got {_show(v)}")
    f = Path(v)
    if not f.is_file():
        why = ("is a folder, not a mesh file" if f.is_dir() else
               "does not exist" if not f.exists() else "is not a regular file")
        raise PlanError(f"{where} bag_mesh {v!r} {why}")


def _merge(*tables: tuple[str, dict[str, Any]]) -> dict[str, Any]:
    """Run settings of later tables override earlier ones; ``ppo`` and ``env_options``
    merge key by key.

    Args:
        tables: ``(where, table)`` pairs, the earliest first; ``where`` names the table in
            an error.

    Raises:
        PlanError: a ``ppo`` or ``env_options`` that is not a table (there is nothing to
            merge a later table's keys into).
    """
    out: dict[str, Any] = {}
    for where, t in tables:
        for k, v in t.items():
            if k in ("ppo", "env_options"):
                if not isinstance(v, dict):
                    raise PlanError(f"{where}: {k} must be a table, got {_show(v)}")
                out[k] = {**out.get(k, {}), **v}
            else:
                out[k] = v
    return out


def _parse_cell(cell: dict[str, Any], name: str, where: str, defaults: dict[str, Any],
                evals: dict[str, EvalSpec]) -> list[RunSpec]:
    env_id = cell.get("env", defaults.get("env"))
    if env_id is None:
        raise PlanError(f"{where}: no env (set env in the cell or in [defaults])")
    try:
        env_spec(env_id)
    except ValueError as exc:
        raise PlanError(f"{where}: {exc}") from None
    births = {}
    for key in ("camera_birth", "ee_birth"):
        v = cell.get(key, getattr(CubeBagConfig(), key))
        if v not in ALLOWED[key]:
            raise PlanError(f"{where}: {key}={v!r} is not allowed; choose one of "
                            f"{list(ALLOWED[key])}")
        births[key] = v
    methods = cell.get("methods")
    if not isinstance(methods, list) or not methods:
        raise PlanError(f"{where}: methods must be a non-empty list of methods")
    base = _merge(("[defaults]", {k: v for k, v in defaults.items() if k in RUN_KEYS}),
                  (where, {k: v for k, v in cell.items() if k in RUN_KEYS}))
    cell_evals = cell.get("evaluations", defaults.get("evaluations", []))
    runs: list[RunSpec] = []
    for entry in methods:
        if isinstance(entry, str):
            entry = {"method": entry}
        if not isinstance(entry, dict):
            raise PlanError(f"{where}: a method must be a name or a table, got {_show(entry)}")
        m = entry.get("method")
        try:
            check_method(m)
        except ValueError as exc:
            raise PlanError(f"{where}: {exc}") from None
        _keys(entry, METHOD_KEYS, f"{where}, method {m!r}")
        omega = entry.get("omega")
        if omega is not None:
            if m != "davs":
                raise PlanError(f"{where}, method {m!r}: omega is for davs only")
            if not finite_number(omega):  # not a bool, and not a string such as "0.5"
                raise PlanError(f"{where}, method 'davs': omega must be a number in [0, 1], "
                                f"got {omega!r}")
            try:
                omega = check_omega(omega)
            except ValueError as exc:
                raise PlanError(f"{where}, method 'davs': {exc}") from None
        elif m == "davs":
            omega = 1.0
        run_name = entry.get("name", m if m != "davs" or omega == 1.0 else f"davs_w{omega:g}")
        mwhere = f"{where}, method {run_name!r}"
        _name(run_name, f"{mwhere} name")
        settings = _merge((where, base), (mwhere, {k: v for k, v in entry.items()
                                                  if k in RUN_KEYS}))
        names = entry.get("evaluations", cell_evals)
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise PlanError(f"{mwhere}: evaluations must be a list of evaluation names")
        missing = [n for n in names if n not in evals]
        if missing:
            raise PlanError(f"{mwhere}: unknown evaluation {missing[0]!r}; the plan defines "
                            f"{sorted(evals)}")
        if len(set(names)) != len(names):
            raise PlanError(f"{mwhere}: an evaluation is listed twice")
        run_evals = tuple(evals[n] for n in names)
        seeds = settings.get("seeds", [0])
        if not isinstance(seeds, list) or not seeds:
            raise PlanError(f"{mwhere}: seeds must be a non-empty list of integers")
        for s in seeds:
            _int(s, 0, f"{mwhere}: a seed", MAX_SEED)
        if len(set(seeds)) != len(seeds):
            raise PlanError(f"{mwhere}: a seed is listed twice")
        for s in seeds:
            cfg = _train_config(settings, env_id, births, m, omega, s, mwhere)
            runs.append(RunSpec(name, run_name, cfg, run_evals, f"{name}/{run_name}_seed{s}"))
    return runs


def _train_config(settings: dict[str, Any], env_id: str, births: dict[str, str], method: str,
                  omega: float | None, seed: int, where: str) -> TrainConfig:
    steps = _int(settings.get("steps", TrainConfig().total_steps), 1, f"{where}: steps",
                 MAX_STEPS)
    env_options = settings.get("env_options", {})  # tables: _merge checked them
    ppo = settings.get("ppo", {})
    reserved = sorted(set(env_options) & set(_ENV_RESERVED))
    if reserved:
        raise PlanError(f"{where}: env_options may not set {reserved[0]!r} (the env id or the "
                        "cell sets it)")
    for key in ("checkpoint_minutes",):
        v = settings.get(key)
        if v is not None and not (finite_number(v) and v > 0):
            raise PlanError(f"{where}: {key} must be a positive number, got {v!r}")
    given = {}
    for key, high in (("n_envs", MAX_N_ENVS), ("keep_checkpoints", None)):
        if key in settings:
            given[key] = _int(settings[key], 1, f"{where}: {key}", high)
    if "checkpoint_minutes" in settings:
        given["checkpoint_minutes"] = float(settings["checkpoint_minutes"])
    try:
        env = CubeBagConfig.for_env(env_id, **births, **env_options)
        ppo_cfg = PPOConfig.from_dict(ppo)
        cfg = TrainConfig(env_id=env_id, env=env, method=method, omega=omega, seed=seed,
                          total_steps=steps, ppo=ppo_cfg, **given)
    except (ValueError, TypeError, OverflowError) as exc:
        # OverflowError: the configs check their numbers, but a plan's promise is one line
        # whatever a value does (TOML reads inf, nan and integers of any size).
        raise PlanError(f"{where}: {exc}") from None
    if cfg.env.bag_mesh is not None:
        _check_mesh_file(cfg.env.bag_mesh, f"{where}: env_options")
    return cfg
