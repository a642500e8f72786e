"""Checkpoints of a training run: layout, atomic saving, finding and loading.

Layout of a run directory ``OUT``::

    OUT/config.json                       the TrainConfig (everything needed to rerun)
    OUT/monitor.csv                       one row per finished training episode
    OUT/tb/                               TensorBoard logs
    OUT/checkpoints/step_000123456/       periodic checkpoints (the newest few are kept)
    OUT/final/                            the checkpoint at the end of the budget
    OUT/final_50k/, OUT/eval*_50k.json    an extended run's earlier final and its
                                          evaluations (:func:`keep_final_before_extension`)

Each checkpoint directory is self-contained (it can be copied elsewhere and evaluated):

* ``model.zip``: the Stable-Baselines3 PPO (policy, value function, optimizer state; the
  ``final`` checkpoint without Adam's moments, see :func:`slim_model_zip`);
* ``vecnormalize.pkl``: the ``VecNormalize`` statistics (observation and return running
  mean/std), without the wrapped env;
* ``meta.json``: ``num_timesteps``, ``kind`` (``periodic``, ``final`` or ``interrupt``),
  ``wall_seconds`` (training wall time so far, over all sessions), ``saved_at`` and the run's
  ``config``. It is written last, so a directory without it is incomplete and ignored.

A checkpoint whose ``model.zip`` or ``vecnormalize.pkl`` is torn (cut short or corrupt:
:func:`check_files`) is not a checkpoint either: :func:`read_checkpoint` refuses it, and
:func:`list_checkpoints` skips it.

A checkpoint is written to a temporary sibling directory and renamed into place, so an
interruption while saving never leaves a half-written checkpoint under the final name.

**Extending a finished run** (``davs train --resume`` or a grid plan with a larger budget)
would overwrite ``final/`` and leave its evaluations stale, to be redone. Before it trains on,
:func:`keep_final_before_extension` copies ``final/`` to ``final_<budget>/`` (the budget it
was trained for: ``final_50k/``) and renames each evaluation of it, ``eval*.json`` of its
step count, to ``eval*_<budget>.json``; ``davs report`` lists those beside the new final's
as evaluations of another checkpoint (``runs.md``, *not final*), never in the tables.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from davs.experiments.config import TrainConfig
from davs.files import writing

__all__ = [
    "CheckpointError",
    "CheckpointInfo",
    "budget_label",
    "check_compatible",
    "check_files",
    "clean_torn",
    "extension_label",
    "find_latest",
    "keep_final_before_extension",
    "kept_before_extension",
    "kept_finals",
    "list_checkpoints",
    "load_ppo",
    "load_vecnormalize",
    "read_checkpoint",
    "resolve_checkpoint",
    "save_checkpoint",
    "spaces_summary",
]

log = logging.getLogger(__name__)

MODEL_FILE = "model.zip"
VECNORM_FILE = "vecnormalize.pkl"
META_FILE = "meta.json"


class CheckpointError(Exception):
    """A checkpoint is missing, corrupt or does not match the requested env/method."""


@dataclass(frozen=True)
class CheckpointInfo:
    """A complete checkpoint directory and its metadata."""

    path: Path
    num_timesteps: int
    kind: str
    wall_seconds: float
    config: TrainConfig

    @property
    def model_path(self) -> Path:
        return self.path / MODEL_FILE

    @property
    def vecnormalize_path(self) -> Path:
        return self.path / VECNORM_FILE


def slim_model_zip(path: str | Path) -> int:
    """Drop Adam's moment estimates from an SB3 ``model.zip`` in place (about 2/3 of it).

    The optimizer's ``param_groups`` (learning rate etc.) stay, so the file still loads with
    ``PPO.load``; training from it restarts Adam's moments. Final checkpoints are slimmed
    so that a trained policy is a few MB to commit; the rotating checkpoints that
    ``--resume`` uses keep the full state.

    Returns:
        The new file size in bytes.
    """
    import io
    import zipfile

    import torch

    path = Path(path)
    tmp = path.with_name(path.name + ".slim")
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "policy.optimizer.pth":
                state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
                state = {"state": {}, "param_groups": state["param_groups"]}
                buf = io.BytesIO()
                torch.save(state, buf)
                data = buf.getvalue()
            dst.writestr(item, data)
    os.replace(tmp, path)
    return path.stat().st_size


def save_checkpoint(
    model: Any,
    vecnorm: Any,
    directory: str | Path,
    *,
    config: TrainConfig,
    kind: str,
    wall_seconds: float,
) -> Path:
    """Save ``model`` (SB3 PPO) and ``vecnorm`` (``VecNormalize`` or None) to ``directory``.

    The directory is replaced atomically (temporary sibling, then rename).

    Raises:
        davs.files.OutputError: a file could not be written (a full disk): the message names
            the checkpoint, and the temporary sibling is removed, so that no torn
            ``step_*.tmp/`` is left.
    """
    directory = Path(directory)
    tmp = directory.with_name(directory.name + ".tmp")
    meta = {
        "num_timesteps": int(model.num_timesteps),
        "kind": kind,
        "wall_seconds": float(wall_seconds),
        "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "config": config.to_dict(),
    }
    old = directory.with_name(directory.name + ".old")
    with writing(directory):
        directory.parent.mkdir(parents=True, exist_ok=True)
        if tmp.exists():
            shutil.rmtree(tmp)
        try:
            tmp.mkdir()
            model.save(tmp / MODEL_FILE)
            if kind == "final":
                slim_model_zip(tmp / MODEL_FILE)
            if vecnorm is not None:
                vecnorm.save(str(tmp / VECNORM_FILE))
            with open(tmp / META_FILE, "w") as fh:
                json.dump(meta, fh, indent=1)
            if directory.exists():
                if old.exists():
                    shutil.rmtree(old)
                os.replace(directory, old)
            os.replace(tmp, directory)
        except BaseException:
            # A full disk or a second signal mid-save: nothing half-written stays behind,
            # and the checkpoint this one was to replace stays under its name.
            shutil.rmtree(tmp, ignore_errors=True)
            if old.exists() and not directory.exists():
                os.replace(old, directory)
            raise
        if old.exists():
            shutil.rmtree(old)
    log.info("saved %s checkpoint at %d steps to %s", kind, model.num_timesteps, directory)
    return directory


def check_files(directory: str | Path) -> None:
    """Check that a checkpoint's files are whole, without torch or SB3: ``model.zip`` is a
    zip archive whose members all pass their CRC, and ``vecnormalize.pkl`` (if present) is a
    pickle stream that reaches its end (its opcodes are read, nothing is unpickled).

    A file cut short (a copy or a disk that gave out, a kill during an outside tool's write)
    fails here, so that a run's status and its resume take the newest checkpoint that loads,
    not one whose ``meta.json`` alone is intact. It takes a few ms per checkpoint.

    Raises:
        CheckpointError: a torn or corrupt file (the message names it).
    """
    import pickletools
    import zipfile

    d = Path(directory)
    model = d / MODEL_FILE
    try:
        with zipfile.ZipFile(model) as z:
            bad = z.testzip()
    except Exception as exc:  # noqa: BLE001 - BadZipFile, zlib and OS errors all mean torn
        raise CheckpointError(f"cannot load the model {model}: not a complete zip archive "
                              f"({type(exc).__name__}: {exc})") from None
    if bad is not None:
        raise CheckpointError(f"cannot load the model {model}: its member {bad} fails its "
                              f"CRC check")
    stats = d / VECNORM_FILE
    if stats.exists():
        try:
            with open(stats, "rb") as fh:
                for _ in pickletools.genops(fh):
                    pass
        except Exception as exc:  # noqa: BLE001 - a cut or garbled stream, or an OS error
            raise CheckpointError(f"cannot load the normalisation statistics {stats}: not a "
                                  f"complete pickle ({exc})") from None


def read_checkpoint(directory: str | Path) -> CheckpointInfo:
    """Read a checkpoint directory's metadata, then :func:`check_files`.

    Raises:
        CheckpointError: missing, torn or corrupt files, or unreadable/invalid metadata.
    """
    d = Path(directory)
    if not d.is_dir():
        raise CheckpointError(f"checkpoint directory {d} does not exist")
    meta_path = d / META_FILE
    if not meta_path.is_file():
        raise CheckpointError(f"{d} is not a complete checkpoint: {META_FILE} is missing")
    if not (d / MODEL_FILE).is_file():
        raise CheckpointError(f"{d} is not a complete checkpoint: {MODEL_FILE} is missing")
    try:
        with open(meta_path) as fh:
            meta = json.load(fh)
        cfg = TrainConfig.from_dict(meta["config"])
        info = CheckpointInfo(
            path=d,
            num_timesteps=int(meta["num_timesteps"]),
            kind=str(meta.get("kind", "periodic")),
            wall_seconds=float(meta.get("wall_seconds", 0.0)),
            config=cfg,
        )
    except (OSError, ValueError, KeyError, TypeError, OverflowError) as exc:
        # OverflowError: a JSON number such as 1e999 reads as inf, and int(inf) overflows.
        raise CheckpointError(f"corrupt checkpoint metadata {meta_path}: {exc}") from exc
    check_files(d)
    return info


def _candidates(run_dir: Path) -> list[Path]:
    out = []
    ck = run_dir / "checkpoints"
    if ck.is_dir():
        out += [p for p in ck.iterdir() if p.is_dir() and not p.name.endswith((".tmp", ".old"))]
    if (run_dir / "final").is_dir():
        out.append(run_dir / "final")
    return out


def list_checkpoints(run_dir: str | Path) -> list[CheckpointInfo]:
    """The complete checkpoints of ``run_dir``, best first: most timesteps, and at equal
    timesteps a full-state checkpoint (with Adam's moments, under ``checkpoints/``) before
    the slim ``final/``. Incomplete or corrupt ones are skipped with a warning."""
    found = []
    for p in _candidates(Path(run_dir)):
        try:
            found.append(read_checkpoint(p))
        except CheckpointError as exc:
            log.warning("skipping checkpoint %s: %s", p, exc)
    return sorted(found, key=lambda c: (c.num_timesteps, c.kind != "final"), reverse=True)


def find_latest(run_dir: str | Path) -> CheckpointInfo | None:
    """The first of :func:`list_checkpoints` (None if there is none)."""
    found = list_checkpoints(run_dir)
    return found[0] if found else None


def clean_torn(run_dir: str | Path) -> list[Path]:
    """Delete the ``*.tmp`` / ``*.old`` folders an interrupted save leaves behind; returns
    them."""
    run_dir = Path(run_dir)
    torn = [p for folder in (run_dir, run_dir / "checkpoints") if folder.is_dir()
            for p in folder.iterdir() if p.is_dir() and p.name.endswith((".tmp", ".old"))]
    for p in torn:
        shutil.rmtree(p, ignore_errors=True)
        log.warning("removed a torn checkpoint folder %s", p)
    return torn


def budget_label(steps: int) -> str:
    """``50000`` -> ``"50k"``; a budget that is no whole thousand keeps its digits."""
    return f"{steps // 1000}k" if steps % 1000 == 0 else str(steps)


def extension_label(final: CheckpointInfo, total_steps: int) -> str | None:
    """The suffix under which :func:`keep_final_before_extension` keeps ``final`` before
    its run trains on to ``total_steps`` (``"50k"``); None when training to
    ``total_steps`` is no extension of it (its budget or step count is not below)."""
    budget = final.config.total_steps
    if budget >= total_steps or final.num_timesteps >= total_steps:
        return None
    return budget_label(budget)


def keep_final_before_extension(run_dir: str | Path, total_steps: int) -> list[Path]:
    """Keep a finished run's ``final/`` and its evaluations before it trains on to
    ``total_steps`` (module docstring, "Extending a finished run").

    Nothing happens unless ``final/`` is a whole checkpoint trained for a budget below
    ``total_steps``. It is safe to call again (a resume of an extension): an existing copy of
    the same step is kept as it is, and an evaluation is renamed only while it is of the
    final's step count and does not already carry the suffix.

    Args:
        run_dir: the run directory.
        total_steps: the budget the run is about to train to.

    Returns:
        The paths written (the copy of ``final/`` first, then the renamed evaluations).

    Raises:
        CheckpointError: ``final_<budget>/`` exists and holds another step count, or an
            evaluation's new name is taken by another file: nothing is moved.
    """
    run_dir = Path(run_dir)
    try:
        final = read_checkpoint(run_dir / "final")
    except CheckpointError:
        return []
    label = extension_label(final, total_steps)
    if label is None:
        return []
    kept = run_dir / f"final_{label}"
    renames = []
    for p in sorted(run_dir.glob("eval*.json")):
        if p.stem.endswith(f"_{label}") or _eval_steps(p) != final.num_timesteps:
            continue
        target = p.with_name(f"{p.stem}_{label}.json")
        if target.exists():
            raise CheckpointError(f"cannot keep {p} as {target}: that name is taken; move "
                                  "one of them before extending the run")
        renames.append((p, target))
    if kept.exists():
        try:
            same = read_checkpoint(kept).num_timesteps == final.num_timesteps
        except CheckpointError:
            same = False
        if not same:
            raise CheckpointError(f"cannot keep {final.path} as {kept}: that folder holds "
                                  "something else; move it before extending the run")
        written = []
    else:
        tmp = kept.with_name(kept.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(final.path, tmp)
        os.replace(tmp, kept)
        written = [kept]
    for p, target in renames:
        os.replace(p, target)
        written.append(target)
    log.info("extending %s from %d to %d steps: kept %s", run_dir, final.num_timesteps,
             total_steps, ", ".join(x.name for x in written) or "what was kept before")
    return written


def kept_finals(run_dir: str | Path) -> list[Path]:
    """The ``final_<budget>/`` folders :func:`keep_final_before_extension` left in
    ``run_dir``, in name order (none for a run never extended)."""
    return [p for p in sorted(Path(run_dir).glob("final_*"))
            if p.is_dir() and not p.name.endswith((".tmp", ".old"))]


def kept_before_extension(run_dir: str | Path) -> list[Path]:
    """Everything :func:`keep_final_before_extension` kept in ``run_dir``: each
    ``final_<budget>/`` followed by the ``eval*_<budget>.json`` beside it."""
    out: list[Path] = []
    for kept in kept_finals(run_dir):
        label = kept.name.removeprefix("final_")
        out += [kept, *sorted(Path(run_dir).glob(f"eval*_{label}.json"))]
    return out


def _eval_steps(path: Path) -> int | None:
    """``meta.num_timesteps`` of an evaluation JSON (None: not one, or unreadable)."""
    try:
        with open(path) as fh:
            n = json.load(fh)["meta"]["num_timesteps"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return None
    return n if isinstance(n, int) and not isinstance(n, bool) else None


def resolve_checkpoint(path: str | Path) -> CheckpointInfo:
    """A checkpoint from a run directory (its ``final``, else its latest checkpoint), a
    checkpoint directory, or a checkpoint's ``model.zip``.

    Raises:
        CheckpointError: nothing usable at ``path``.
    """
    p = Path(path)
    if not p.exists():
        raise CheckpointError(f"checkpoint {p} does not exist")
    if p.is_file():
        if p.name != MODEL_FILE:
            raise CheckpointError(
                f"{p} is not a checkpoint: give a run directory, a checkpoint directory or "
                f"its {MODEL_FILE}"
            )
        return read_checkpoint(p.parent)
    if (p / META_FILE).exists() or (p / MODEL_FILE).exists():
        return read_checkpoint(p)
    if (p / "final").is_dir():
        return read_checkpoint(p / "final")
    latest = find_latest(p)
    if latest is None:
        raise CheckpointError(
            f"no checkpoint found in {p} (expected {p}/final or {p}/checkpoints/step_*)"
        )
    return latest


def prune_checkpoints(run_dir: str | Path, keep: int) -> None:
    """Delete all but the ``keep`` newest periodic checkpoints of ``run_dir``."""
    ck = Path(run_dir) / "checkpoints"
    if not ck.is_dir():
        return
    dirs = sorted(p for p in ck.iterdir() if p.is_dir() and p.name.startswith("step_")
                  and not p.name.endswith((".tmp", ".old")))
    for p in dirs[:-keep] if keep > 0 else dirs:
        shutil.rmtree(p, ignore_errors=True)


# ---------------------------------------------------------------- loading models
def spaces_summary(space) -> dict[str, Any]:
    """JSON-ready shapes of a (Dict) space, to compare a checkpoint with an env."""
    from gymnasium import spaces

    if isinstance(space, spaces.Dict):
        return {k: list(s.shape) for k, s in space.spaces.items()}
    return {"shape": list(space.shape)}


def check_compatible(model, observation_space, action_space, what: str) -> None:
    """Raise :class:`CheckpointError` if a model's spaces differ from an env's."""
    a, b = spaces_summary(model.observation_space), spaces_summary(observation_space)
    if a != b:
        raise CheckpointError(
            f"{what}: the checkpoint's observation space {a} does not match the env's {b} "
            "(a different method, omega-less method, or image size?)"
        )
    if tuple(model.action_space.shape) != tuple(action_space.shape):
        raise CheckpointError(
            f"{what}: the checkpoint's action shape {model.action_space.shape} does not match "
            f"the env's {action_space.shape} (a different method?)"
        )


def load_ppo(path: str | Path, env=None):
    """``PPO.load`` with a clear :class:`CheckpointError` on a corrupt file."""
    from stable_baselines3 import PPO

    try:
        return PPO.load(str(path), env=env, device="cpu")
    except CheckpointError:
        raise
    except Exception as exc:  # noqa: BLE001 - zip/pickle/torch errors all mean "corrupt"
        raise CheckpointError(f"cannot load the model {path}: {type(exc).__name__}: {exc}") \
            from exc


def load_vecnormalize(path: str | Path, venv=None):
    """Unpickle ``VecNormalize`` statistics (optionally attached to ``venv``).

    Raises:
        CheckpointError: the file cannot be unpickled, holds something other than SB3's
            ``VecNormalize`` (a whole pickle of another object passes :func:`check_files`),
            or its statistics do not fit ``venv``'s observations.
    """
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with open(path, "rb") as fh:
            vn = pickle.load(fh)
    except Exception as exc:  # noqa: BLE001
        raise CheckpointError(f"cannot load the normalisation statistics {path}: {exc}") from exc
    if not isinstance(vn, VecNormalize):
        raise CheckpointError(f"cannot load the normalisation statistics {path}: it holds a "
                              f"{type(vn).__module__}.{type(vn).__qualname__}, not SB3's "
                              f"VecNormalize")
    if venv is not None:
        try:
            vn.set_venv(venv)
        except Exception as exc:  # noqa: BLE001 - SB3 raises ValueError/KeyError/AssertionError
            raise CheckpointError(f"the normalisation statistics {path} do not fit this env's "
                                  f"observations ({type(exc).__name__}: {exc})") from exc
    return vn
