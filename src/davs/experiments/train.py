"""Train a method with Stable-Baselines3 PPO (paper Alg. 1 for ``davs``; "Baseline Methods").

:func:`train` runs one run directory (layout in :mod:`davs.experiments.checkpoint`):

* envs: ``n_envs`` workers (``SubprocVecEnv``, each with one torch and one BLAS thread and
  pinned to a core, round robin; ``n_envs = 1`` runs in-process with ``DummyVecEnv``), each
  :func:`davs.methods.wrappers.make_env` for the method;
  the workers' first scenes are seeded ``seed + i`` (PPO's seeding), later ones follow each
  env's own generator;
* ``VecNormalize`` on the vector observation keys only (the image goes raw to the CNN) and on
  the reward (``gamma`` of the PPO config);
* policy: ``MultiInputPolicy``: SB3's ``CombinedExtractor`` runs the Nature CNN (Mnih et al.
  2015) on the ``(2, H, W)`` uint8 depth+heatmap image and concatenates the vector keys, then
  separate ``net_arch`` MLP heads for policy and value;
* callbacks: monitor CSV + TensorBoard, periodic checkpoints, timing, the learner's torch
  threads (one while the workers step, :func:`update_threads` during the PPO update, when the
  workers wait), optional progress bar, a stop flag for SIGTERM/SIGINT (a checkpoint is
  saved before returning).

:func:`train` holds the run folder while it runs (``RUN/.lock``,
:mod:`davs.experiments.runlock`): a second ``davs train`` or grid trial on it is refused.

``resume=True`` continues from the newest checkpoint (``reset_num_timesteps=False``, the
monitor CSV truncated to that step and appended to). ``init_from`` starts a new run from
another run's policy weights (and its normalisation statistics) for fine-tuning under another
env configuration (the paper's transfer step).

:func:`run_session` is the part after the run directory and the envs are set up; ``davs
finetune`` (:mod:`davs.real.finetune`) runs it on the rig's single env with
:class:`SessionHooks` (an episode budget, frozen statistics, an immediate stop).

Workers start with the ``forkserver`` method, so a script calling :func:`train` with
``n_envs > 1`` needs the usual ``if __name__ == "__main__":`` guard (the ``davs`` CLI has it).
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from davs import __version__
from davs.experiments.checkpoint import (
    CheckpointError,
    CheckpointInfo,
    check_compatible,
    clean_torn,
    find_latest,
    keep_final_before_extension,
    list_checkpoints,
    load_ppo,
    load_vecnormalize,
    prune_checkpoints,
    resolve_checkpoint,
    save_checkpoint,
)
from davs.experiments.config import TrainConfig
from davs.experiments.monitor import (
    BudgetReached,
    CheckpointCallback,
    EpisodeBudgetCallback,
    LearnerThreadsCallback,
    MonitorCallback,
    ProgressCallback,
    StopFlag,
    StopTraining,
    TimingCallback,
    read_monitor,
    truncate_monitor,
)
from davs.experiments.runlock import RunLock
from davs.files import write_json_atomic, writing

__all__ = ["SessionHooks", "TrainResult", "build_model", "check_init_from", "make_vec_env",
           "prepare_run_dir", "read_config", "release_history", "run_session", "train",
           "write_run_config"]

#: keys of ``config.json`` besides the :class:`TrainConfig`'s: what a run was started from,
#: and the releases that trained it (:func:`release_history`)
EXTRA_CONFIG_KEYS = ("init_from", "finetune", "versions")

log = logging.getLogger(__name__)


@dataclass
class TrainResult:
    """What a training session did.

    Attributes:
        run_dir: the run directory.
        num_timesteps: the model's step count at the end (over all sessions).
        session_steps: env steps collected in this session.
        wall_seconds: wall time of this session's ``learn`` (rollouts + updates).
        steps_per_second: ``session_steps / wall_seconds`` (PPO updates included).
        rollout_seconds, update_seconds: learner-side split of ``wall_seconds``.
        env_timing: per-worker cumulative seconds by part (physics, render, perception,
            reward, davs, step, reset) and counts.
        final_checkpoint: path of the checkpoint saved at the end.
        interrupted: the session was stopped (signal) before the budget.
        episodes: training episodes finished in this session.
        total_episodes: training episodes of the run (all sessions, from the monitor).
        error: the exception that interrupted ``learn`` (None: a budget or a stop request
            ended it).
    """

    run_dir: Path
    num_timesteps: int
    session_steps: int
    wall_seconds: float
    steps_per_second: float
    rollout_seconds: float
    update_seconds: float
    env_timing: list[dict[str, float]] = field(default_factory=list)
    final_checkpoint: Path | None = None
    interrupted: bool = False
    episodes: int = 0
    total_episodes: int = 0
    error: BaseException | None = None

    def time_split(self) -> dict[str, float]:
        """Milliseconds per env step (averaged over workers) by part, and learner split.

        Keys: ``physics``, ``render``, ``perception``, ``davs``, ``step`` (the whole env
        step, wrappers included), ``reset`` (amortised per step), per worker; and
        ``learner_rollout``, ``learner_update`` of the learner per env step (all workers).
        """
        out: dict[str, float] = {}
        if self.env_timing:
            keys = ("physics", "render", "perception", "davs", "step", "reset")
            tot = {k: sum(t.get(k, 0.0) for t in self.env_timing) for k in keys}
            n = sum(t.get("n_steps", 0.0) for t in self.env_timing)
            if n > 0:
                for k in ("physics", "render", "perception", "davs"):
                    out[k] = 1e3 * tot[k] / n
                # physics/render/perception of resets are counted in the env's totals too.
                out["step"] = 1e3 * tot["step"] / n
                out["reset"] = 1e3 * tot["reset"] / n
        if self.session_steps > 0:
            out["learner_rollout"] = 1e3 * self.rollout_seconds / self.session_steps
            out["learner_update"] = 1e3 * self.update_seconds / self.session_steps
        return out


def _worker_env(env_id: str, env_kwargs: dict[str, Any], method: str, omega: float | None,
                gamma: float, in_subprocess: bool, index: int = 0):
    """Env factory run inside each worker: one torch and one BLAS thread, pinned to a core
    (worker ``index`` to the ``index``-th usable core, round robin); Ctrl-C and SIGTERM are
    left to the learner, which stops the run at a rollout boundary and then closes the
    workers."""
    if in_subprocess:
        import signal

        import torch
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(1)
        # numpy's OpenBLAS starts a thread per core whose spin-waits after each call take
        # CPU from the other worker (2 % of a single env's profile); one worker, one thread.
        threadpool_limits(1, user_api="blas")
        _pin_to_core(index)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from davs.methods.wrappers import make_env

    return make_env(env_id, env_kwargs, method, omega, gamma)


def _usable_cores() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux: no affinity API
        return list(range(os.cpu_count() or 1))


def _pin_to_core(index: int) -> None:
    """Pin this process to one usable core (round robin by ``index``).

    Measured on the 2-core machine: two env processes left to the scheduler ran at 96.8 and
    83.3 steps/s side by side, pinned to one core each at 94.8 and 96.9 (README,
    Benchmarks). No-op where the affinity API is missing.
    """
    cores = _usable_cores()
    if hasattr(os, "sched_setaffinity") and len(cores) > 1:
        os.sched_setaffinity(0, {cores[index % len(cores)]})


def update_threads() -> int:
    """Torch threads of the PPO update: the cores this process may use, at most 2."""
    return max(1, min(2, len(_usable_cores())))


def make_vec_env(cfg: TrainConfig, n_envs: int | None = None):
    """``SubprocVecEnv`` (``n_envs > 1``) or ``DummyVecEnv`` of the method's env."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    n = cfg.n_envs if n_envs is None else n_envs
    sub = n > 1
    fns = [functools.partial(_worker_env, cfg.env_id, cfg.env_kwargs, cfg.method, cfg.omega,
                             cfg.ppo.gamma, sub, i) for i in range(n)]
    if sub:
        return SubprocVecEnv(fns, start_method="forkserver")
    return DummyVecEnv(fns)


def _wrap_vecnormalize(venv, cfg: TrainConfig):
    from stable_baselines3.common.vec_env import VecNormalize

    from davs.methods.wrappers import vector_keys

    p = cfg.ppo
    return VecNormalize(
        venv,
        training=True,
        norm_obs=p.norm_obs,
        norm_reward=p.norm_reward,
        norm_obs_keys=vector_keys(venv.observation_space) if p.norm_obs else None,
        clip_obs=p.clip_obs,
        clip_reward=p.clip_reward,
        gamma=p.gamma,
    )


def build_model(cfg: TrainConfig, env, tensorboard_log: str | None = None):
    """A fresh SB3 PPO ``MultiInputPolicy`` with the config's hyperparameters."""
    from stable_baselines3 import PPO

    p = cfg.ppo
    policy_kwargs = {
        "features_extractor_kwargs": {"cnn_output_dim": p.features_dim},
        "net_arch": {"pi": list(p.net_arch), "vf": list(p.net_arch)},
        "log_std_init": p.log_std_init,
    }
    return PPO(
        "MultiInputPolicy",
        env,
        n_steps=p.n_steps,
        batch_size=p.batch_size,
        n_epochs=p.n_epochs,
        learning_rate=p.learning_rate,
        gamma=p.gamma,
        gae_lambda=p.gae_lambda,
        clip_range=p.clip_range,
        ent_coef=p.ent_coef,
        vf_coef=p.vf_coef,
        max_grad_norm=p.max_grad_norm,
        policy_kwargs=policy_kwargs,
        tensorboard_log=tensorboard_log,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
    )


def _copy_stats(dst, src) -> None:
    """Copy ``VecNormalize`` running statistics (init-from); keys must match."""
    import copy

    if isinstance(dst.obs_rms, dict) and isinstance(src.obs_rms, dict):
        if set(dst.obs_rms) != set(src.obs_rms):
            raise CheckpointError(
                f"init-from: normalised keys differ: {sorted(src.obs_rms)} vs {sorted(dst.obs_rms)}"
            )
    dst.obs_rms = copy.deepcopy(src.obs_rms)
    dst.ret_rms = copy.deepcopy(src.ret_rms)


def write_config(run_dir: Path, cfg: TrainConfig, extra: dict[str, Any] | None = None) -> None:
    """Write ``run_dir/config.json`` atomically: a stop while it is written (a second signal
    raises at once) leaves the old file or the new one, never a torn one that a resume
    cannot read."""
    d = cfg.to_dict()
    if extra:
        d = {**d, **extra}
    write_json_atomic(run_dir / "config.json", d)


def read_config(run_dir: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` of ``run_dir/config.json`` (the extra keys
    :data:`EXTRA_CONFIG_KEYS` are ignored)."""
    p = Path(run_dir) / "config.json"
    try:
        with open(p) as fh:
            d = json.load(fh)
        d = {k: v for k, v in d.items() if k not in EXTRA_CONFIG_KEYS}
        return TrainConfig.from_dict(d)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"cannot read the run config {p}: {exc}") from exc


def train(
    cfg: TrainConfig,
    run_dir: str | Path,
    *,
    resume: bool = False,
    init_from: str | Path | None = None,
    progress: bool = False,
) -> TrainResult:
    """Train (or continue) the run in ``run_dir``; see the module docstring.

    The run folder is held (:class:`~davs.experiments.runlock.RunLock`, ``RUN/.lock``) from
    before anything is written until the session ends, however it ends: a second process
    is refused.

    Args:
        cfg: the run config. With ``resume`` it must equal the saved one except for
            ``total_steps`` / ``n_envs`` / ``checkpoint_minutes`` (the budget may grow).
        run_dir: the run directory (created).
        resume: continue from the newest checkpoint in ``run_dir``; with none, start again
            from the run's saved ``init_from`` if it has one, fresh otherwise.
        init_from: a checkpoint (run dir, checkpoint dir or ``model.zip``) whose policy
            weights and normalisation statistics initialise a new run.
        progress: show a progress bar (stderr).

    Raises:
        RunLocked: another live process holds ``run_dir`` (one line naming its host and
            PID); nothing is written.
        ValueError: ``run_dir`` already holds a run and neither ``resume`` is set, the
            config differs from the saved one on resume, or ``run_dir`` is a fine-tuning
            run (``davs finetune --resume`` continues those).
        CheckpointError: ``init_from`` is unusable or incompatible.
        davs.files.OutputError: a file of the run could not be written (a full disk).
    """
    with RunLock(run_dir, "training"):
        return _train_held(cfg, Path(run_dir), resume=resume, init_from=init_from,
                           progress=progress)


def _train_held(cfg: TrainConfig, run_dir: Path, *, resume: bool,
                init_from: str | Path | None, progress: bool) -> TrainResult:
    """:func:`train` once the run folder is held."""
    import torch
    from stable_baselines3.common.utils import set_random_seed

    run_dir = Path(run_dir)
    if resume:
        _refuse_finetune_run(run_dir)
    latest = prepare_run_dir(cfg, run_dir, resume, init_from)
    if resume and latest is None:
        # A run started with init_from and stopped before its first checkpoint: it restarts
        # from its source, not from fresh weights (as ``davs finetune --resume`` does).
        init_from = saved_init_from(run_dir)
        if init_from is not None:
            log.warning("no checkpoint in %s: restarting from its --init-from %s", run_dir,
                        init_from)
        else:
            log.warning("no checkpoint in %s: starting from scratch", run_dir)
    if init_from is not None and latest is None:
        check_init_from(cfg, init_from)  # before config.json names it and the workers start
    torch.set_num_threads(1)
    set_random_seed(cfg.seed)
    cfg = write_run_config(run_dir, cfg, init_from, latest)
    # Installed before the workers start: a signal during set-up stops the run cleanly at
    # its first rollout boundary (exit 130) instead of killing it half-built.
    stop = StopFlag().install()
    try:
        venv = make_vec_env(cfg)
    except BaseException:
        stop.uninstall()
        raise
    return run_session(cfg, run_dir, venv, latest=latest, init_from=init_from, stop=stop,
                       progress=progress)


@dataclass(frozen=True)
class SessionHooks:
    """What a caller of :func:`run_session` other than :func:`train` changes (fine-tuning
    on the rig, :mod:`davs.real.finetune`); the defaults are :func:`train`'s behaviour.

    Attributes:
        episode_budget: end the run as finished at the first rollout boundary with at
            least this many finished episodes (over all sessions;
            :class:`~davs.experiments.monitor.EpisodeBudgetCallback`); None: the step
            budget alone.
        callbacks: extra SB3 callbacks, called after the monitor (and the budget), before
            the checkpoints.
        late_callbacks: extra callbacks called last (after the checkpoint callback).
        prepare: ``(model, vecnormalize)`` once the model is built or loaded.
        normalization_training: update the ``VecNormalize`` statistics while training.
        interrupts: further exceptions that end ``learn`` as interrupted (a safety stop).
        stop_raises: on a stop request, end at the rollout boundary without the extra
            (discarded) env step (a robot must not move after a stop request).
        rewind: called with the exception that interrupted ``learn``; returns the step
            count of the last rollout boundary if the model (and its frozen statistics) is
            still exactly that boundary's state, so the checkpoint saved there is labelled
            with it (None: save the model where it stands, as :func:`train` does).
    """

    episode_budget: int | None = None
    callbacks: tuple = ()
    late_callbacks: tuple = ()
    prepare: Any = None
    normalization_training: bool = True
    interrupts: tuple[type[BaseException], ...] = ()
    stop_raises: bool = False
    rewind: Any = None


def run_session(cfg: TrainConfig, run_dir: Path, venv, *, latest: CheckpointInfo | None,
                init_from: str | Path | None, stop: StopFlag, progress: bool = False,
                hooks: SessionHooks | None = None) -> TrainResult:
    """One training session of ``run_dir`` on ``venv`` (closed at the end, and ``stop``
    uninstalled): load or build the model, learn to the budget or a stop, save the end
    checkpoint, append the throughput. :func:`train` is this with the default hooks after
    :func:`prepare_run_dir`, :func:`write_run_config` and :func:`make_vec_env`."""
    hooks = hooks or SessionHooks()
    try:
        model, vn, wall_offset, episode_offset = _load_or_build(cfg, venv, run_dir, latest,
                                                                init_from)
        vn.training = hooks.normalization_training
        if hooks.prepare is not None:
            hooks.prepare(model, vn)
        session = _learn(cfg, model, run_dir, wall_offset, episode_offset, progress,
                         resumed=latest is not None, stop=stop, hooks=hooks)
        final = _save_end_checkpoint(model, vn, run_dir, cfg, session)
        _record_trained_to(run_dir, session.end_timesteps)
        env_timing = [] if session.interrupted else _env_timing(venv)
    finally:
        stop.uninstall()
        try:
            venv.close()
        except Exception:  # noqa: BLE001 - workers may already be gone after a signal
            pass
    wall = session.wall_seconds
    sps = session.steps / wall if wall > 0 else math.nan
    res = TrainResult(
        run_dir=run_dir,
        num_timesteps=int(session.end_timesteps),
        session_steps=int(session.steps),
        wall_seconds=wall,
        steps_per_second=sps,
        rollout_seconds=session.timing.rollout_seconds,
        update_seconds=session.timing.update_seconds,
        env_timing=env_timing,
        final_checkpoint=final,
        interrupted=session.interrupted,
        episodes=session.monitor.episode - episode_offset,
        total_episodes=session.monitor.episode,
        error=session.error,
    )
    _append_throughput(run_dir, cfg, res)
    return res


def prepare_run_dir(cfg: TrainConfig, run_dir: Path, resume: bool,
                     init_from: str | Path | None) -> CheckpointInfo | None:
    """Create ``run_dir`` and check that the request fits what it holds; returns the
    checkpoint to resume from (None: a new run)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    if resume and init_from is not None:
        raise ValueError("use either resume or init_from, not both")
    if not resume:
        if find_latest(run_dir) is not None or (run_dir / "monitor.csv").exists():
            raise ValueError(f"{run_dir} already holds a run; use --resume or another --out")
        return None
    if (run_dir / "config.json").exists():
        saved, source = read_config(run_dir), run_dir / "config.json"
    else:
        # Without config.json the newest checkpoint's meta.json says what the run is.
        newest = find_latest(run_dir)
        saved, source = (None, None) if newest is None else (newest.config, newest.path)
    if saved is not None:
        keep = {"total_steps", "n_envs", "checkpoint_minutes", "keep_checkpoints", "version"}
        a = {k: v for k, v in saved.to_dict().items() if k not in keep}
        b = {k: v for k, v in cfg.to_dict().items() if k not in keep}
        if a != b:
            diff = sorted(k for k in a if a[k] != b.get(k))
            raise ValueError(f"--resume: the config differs from {source} in {diff}; resume "
                             f"with the saved settings")
    clean_torn(run_dir)
    # A finished run trained on to a larger budget keeps its final and its evaluations.
    keep_final_before_extension(run_dir, cfg.total_steps)
    return find_latest(run_dir)


def _saved_raw(run_dir: Path) -> dict[str, Any] | None:
    """``run_dir/config.json`` as a dict (None: missing or not a JSON object)."""
    try:
        with open(run_dir / "config.json") as fh:
            d = json.load(fh)
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def _refuse_finetune_run(run_dir: Path) -> None:
    """A fine-tuning run trains on the rig's env with its own budget: resumed as a plain
    run it would train in the sim env and lose its ``finetune`` block."""
    raw = _saved_raw(run_dir)
    if raw is not None and "finetune" in raw:
        raise ValueError(f"{run_dir} is a fine-tuning run ('finetune' in its config.json); "
                         f"use davs finetune --resume")


def check_init_from(cfg: TrainConfig, init_from: str | Path) -> CheckpointInfo:
    """Check that ``init_from`` can initialise a run of ``cfg``, before anything is written.

    Its statistics are unpickled and type-checked (a run whose saved ``init_from`` cannot
    load could never be resumed either), and the spaces of its method and image size must
    be the run's, from the configs alone (no env is built):
    :func:`davs.methods.wrappers.method_spaces`. Loading the weights checks the model's own
    spaces again (:func:`check_compatible`).

    Returns:
        The source checkpoint.

    Raises:
        CheckpointError: the source is unusable or does not fit the run.
    """
    from types import SimpleNamespace

    from davs.methods.wrappers import method_spaces

    src = resolve_checkpoint(init_from)
    if src.vecnormalize_path.exists():
        load_vecnormalize(src.vecnormalize_path)
    have = method_spaces(src.config.method, src.config.env.image_size)
    want = method_spaces(cfg.method, cfg.env.image_size)
    check_compatible(SimpleNamespace(observation_space=have[0], action_space=have[1]), *want,
                     f"--init-from {init_from} (a {src.config.method} checkpoint, "
                     f"{src.config.env.image_size} px; this run: {cfg.method}, "
                     f"{cfg.env.image_size} px)")
    return src


def release_history(saved: dict[str, Any] | None, latest: CheckpointInfo | None,
                    start: int) -> list[dict[str, Any]]:
    """The ``versions`` of ``config.json`` for a session that starts at step ``start``: which
    release trained which steps, ``[{"version", "from_step", "to_step"}, ...]``.

    The saved history is cut at ``start`` (a resume from an older checkpoint drops the
    steps after it) and its last entry reaches ``start`` (a session killed before it could
    record its end trained up to there); then the running release's entry continues, or
    starts at ``start``. A run from before the history was kept gets one entry for its past,
    under the ``version`` its ``config.json`` (or checkpoint) names. The session's end step
    is recorded when it ends (:func:`run_session`).
    """
    old = (saved or {}).get("versions")
    if not _valid_history(old):
        if old is not None:
            log.warning("config.json: ignoring a malformed 'versions' list %r", old)
        old = []
        if start > 0:
            past = (saved or {}).get("version") or (latest.config.version if latest else None)
            old = [{"version": str(past or "unknown"), "from_step": 0, "to_step": start}]
    kept = [{**e, "to_step": min(e["to_step"], start)} for e in old if e["from_step"] < start]
    if kept:
        kept[-1]["to_step"] = start
    if not kept or kept[-1]["version"] != __version__:
        kept.append({"version": __version__, "from_step": start, "to_step": start})
    return kept


def _valid_history(v: Any) -> bool:
    def step(x: Any) -> bool:
        return isinstance(x, int) and not isinstance(x, bool) and x >= 0

    return isinstance(v, list) and all(
        isinstance(e, dict) and isinstance(e.get("version"), str) and step(e.get("from_step"))
        and step(e.get("to_step")) for e in v)


def _record_trained_to(run_dir: Path, steps: int) -> None:
    """End the running release's ``versions`` entry at the session's end step."""
    d = _saved_raw(run_dir)
    if d is None or not _valid_history(d.get("versions")) or not d["versions"]:
        return
    d["versions"][-1]["to_step"] = int(steps)
    write_json_atomic(run_dir / "config.json", d)


def saved_init_from(run_dir: Path) -> str | None:
    """The ``init_from`` that ``run_dir/config.json`` records, if any."""
    v = (_saved_raw(run_dir) or {}).get("init_from")
    return str(v) if v else None


def write_run_config(run_dir: Path, cfg: TrainConfig, init_from: str | Path | None,
                     latest: CheckpointInfo | None,
                     extra: dict[str, Any] | None = None) -> TrainConfig:
    """Write ``config.json`` with ``extra`` keys (of :data:`EXTRA_CONFIG_KEYS`), keeping a
    resumed run's ``init_from``, and the releases that trained it (:func:`release_history`).

    Returns:
        ``cfg`` with ``version`` the running release's (the one that writes the config now;
        ``versions`` says which trained what), as written.
    """
    extra = dict(extra or {})
    saved = _saved_raw(run_dir)
    if init_from is not None:
        extra["init_from"] = str(init_from)
    if latest is not None:
        prev = saved_init_from(run_dir)
        if prev is not None:
            extra["init_from"] = prev
    extra["versions"] = release_history(saved, latest,
                                        latest.num_timesteps if latest is not None else 0)
    cfg = cfg.replace(version=__version__)
    write_config(run_dir, cfg, extra)
    return cfg


def _load_or_build(cfg: TrainConfig, venv, run_dir: Path, latest: CheckpointInfo | None,
                   init_from: str | Path | None):
    """The model and its ``VecNormalize``: loaded from ``latest``, or new (optionally
    initialised from ``init_from``). Returns ``(model, vn, wall_offset, episode_offset)``."""
    tb = str(run_dir / "tb")
    monitor_path = run_dir / "monitor.csv"
    if latest is not None:
        model = vn = None
        # The newest checkpoint first; a corrupt one falls back to the previous intact one.
        for ck in [latest] + [c for c in list_checkpoints(run_dir) if c.path != latest.path]:
            try:
                vn = load_vecnormalize(ck.vecnormalize_path, venv) \
                    if ck.vecnormalize_path.exists() else _wrap_vecnormalize(venv, cfg)
                model = load_ppo(ck.model_path, env=vn)
            except CheckpointError as exc:
                log.warning("cannot resume from %s (%s); trying the previous checkpoint",
                            ck.path, exc)
                continue
            latest = ck
            break
        if model is None:
            raise CheckpointError(f"--resume: no checkpoint in {run_dir} can be loaded")
        if latest.kind == "final":
            log.warning("resuming from the slim %s: it holds no Adam moments, so the "
                        "optimiser restarts", latest.path)
        vn.training = True
        model.tensorboard_log = tb
        n_rows = truncate_monitor(monitor_path, latest.num_timesteps)
        rows = read_monitor(monitor_path) if monitor_path.exists() else []
        episode_offset = (rows[-1]["episode"] + 1) if rows else n_rows
        log.info("resuming %s from %s at %d steps", run_dir, latest.path,
                 latest.num_timesteps)
        return model, vn, latest.wall_seconds, episode_offset
    vn = _wrap_vecnormalize(venv, cfg)
    model = build_model(cfg, vn, tensorboard_log=tb)
    if monitor_path.exists():
        monitor_path.unlink()  # resume without a checkpoint: nothing to keep
    if init_from is not None:
        src = resolve_checkpoint(init_from)
        src_model = load_ppo(src.model_path)
        check_compatible(src_model, vn.observation_space, vn.action_space,
                         f"--init-from {init_from}")
        model.policy.load_state_dict(src_model.policy.state_dict())
        if src.vecnormalize_path.exists():
            _copy_stats(vn, load_vecnormalize(src.vecnormalize_path))
        log.info("initialised policy from %s (%d steps)", src.path, src.num_timesteps)
    return model, vn, 0.0, 0


@dataclass
class _Session:
    """What one call of ``model.learn`` did."""

    monitor: MonitorCallback
    timing: TimingCallback
    steps: int
    wall_seconds: float
    total_wall_seconds: float
    interrupted: bool
    #: the checkpoint saved at the rollout boundary after a stop request
    stop_checkpoint: Path | None = None
    #: the model's step count at the end (that of ``stop_checkpoint`` if there is one)
    end_timesteps: int = 0
    #: the exception that interrupted ``learn`` (None: budget, stop request or finished)
    error: BaseException | None = None
    #: the step count the end checkpoint is labelled with when it differs from the model's
    #: (a rewind to the last rollout boundary, :attr:`SessionHooks.rewind`)
    rewound_to: int | None = None


def _learn(cfg: TrainConfig, model, run_dir: Path, wall_offset: float, episode_offset: int,
           progress: bool, resumed: bool, stop: StopFlag, hooks: SessionHooks) -> _Session:
    """Run PPO to the step budget with the monitor, checkpoint, timing (and progress)
    callbacks; a signal (``stop``) or a broken worker ends it as interrupted; an episode
    budget (:class:`BudgetReached`) ends it as finished."""
    monitor = MonitorCallback(run_dir / "monitor.csv", episode_offset, wall_offset)
    ckpt = CheckpointCallback(run_dir, cfg, cfg.checkpoint_minutes, cfg.keep_checkpoints,
                              lambda: monitor.wall_seconds, stop, stop_raises=hooks.stop_raises)
    timing = TimingCallback()
    budget = ([] if hooks.episode_budget is None
              else [EpisodeBudgetCallback(monitor, hooks.episode_budget)])
    threads = LearnerThreadsCallback(update_threads())
    callbacks = [monitor, *budget, *hooks.callbacks, ckpt, timing, threads,
                 *hooks.late_callbacks]
    if progress:
        callbacks.append(ProgressCallback(cfg.total_steps, monitor))
    remaining = cfg.total_steps - model.num_timesteps
    start_steps = model.num_timesteps
    t0 = time.perf_counter()
    interrupted = False
    error: BaseException | None = None
    rewound: int | None = None
    if remaining > 0:
        try:
            model.learn(total_timesteps=remaining, callback=callbacks,
                        reset_num_timesteps=not resumed, tb_log_name="PPO",
                        progress_bar=False)
        except (BudgetReached, StopTraining):
            # Raised at a rollout start, before any env step: the model is that boundary's.
            monitor.close()
            timing.finish()
        except (KeyboardInterrupt, EOFError, BrokenPipeError, ConnectionError,
                *hooks.interrupts) as exc:
            log.warning("training interrupted (%s: %s)", type(exc).__name__, exc)
            interrupted, error = True, exc
            # SB3 skips its end-of-training hooks when learn() raises.
            monitor.close()
            # learn() resets the envs before it gives the callbacks their model: a stop in
            # that first reset (a signal, a refused reset on the rig) leaves nothing to time.
            if getattr(timing, "model", None) is not None:
                timing.finish()
            if hooks.rewind is not None and ckpt.stop_checkpoint is None:
                rewound = hooks.rewind(exc)
    wall = time.perf_counter() - t0
    # After an exact stop the model has taken one more (discarded) step than it saved.
    end_steps = ckpt.stop_timesteps if ckpt.stop_timesteps is not None else model.num_timesteps
    if rewound is not None:
        end_steps = rewound
    return _Session(monitor, timing, end_steps - start_steps, wall, wall_offset + wall,
                    interrupted or stop.requested, ckpt.stop_checkpoint, end_steps, error,
                    rewound)


def _save_end_checkpoint(model, vn, run_dir: Path, cfg: TrainConfig,
                         session: _Session) -> Path:
    """``final/`` after a finished run; after an interrupt, the checkpoint saved at the
    rollout boundary (exact resume) or, if training ended before one (a second signal, a
    broken worker), one saved where it stands."""
    if session.stop_checkpoint is not None:
        return session.stop_checkpoint
    if session.interrupted:
        if session.rewound_to is not None:
            # The model is the last boundary's (no update since, statistics frozen): label
            # it so, and resume continues from there exactly.
            model.num_timesteps = session.rewound_to
        return save_checkpoint(model, vn, run_dir / "checkpoints" /
                               f"step_{model.num_timesteps:09d}", config=cfg,
                               kind="interrupt", wall_seconds=session.total_wall_seconds)
    # The full state (Adam's moments included) for extending the run with --resume, beside
    # the slim final/ that is small enough to commit.
    save_checkpoint(model, vn, run_dir / "checkpoints" / f"step_{model.num_timesteps:09d}",
                    config=cfg, kind="periodic", wall_seconds=session.total_wall_seconds)
    prune_checkpoints(run_dir, cfg.keep_checkpoints)
    return save_checkpoint(model, vn, run_dir / "final", config=cfg, kind="final",
                           wall_seconds=session.total_wall_seconds)


def _env_timing(venv) -> list[dict[str, float]]:
    try:
        return list(venv.env_method("timing"))
    except Exception as exc:  # noqa: BLE001 - timing is best effort
        log.warning("could not read env timing: %s", exc)
        return []


def _append_throughput(run_dir: Path, cfg: TrainConfig, res: TrainResult) -> None:
    p = run_dir / "throughput.jsonl"
    with writing(p), open(p, "a") as fh:
        fh.write(json.dumps({
            "num_timesteps": res.num_timesteps, "session_steps": res.session_steps,
            "wall_seconds": round(res.wall_seconds, 3),
            "steps_per_second": round(res.steps_per_second, 2),
            "n_envs": cfg.n_envs, "method": cfg.method,
            "ms_per_step": {k: round(v, 3) for k, v in res.time_split().items()},
        }) + "\n")
