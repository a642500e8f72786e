"""``davs finetune``: PPO fine-tuning of a sim checkpoint on the rig (issue 13, part 2).

The paper fine-tunes its sim policy for about 5 000 episodes before the arms cooperate
reliably, and leaves open whether in simulation or on hardware; both are supported: the
``sim`` backend (:class:`~davs.real.sim.SimLab`, the checkpoint's own sim world behind the
rig's interfaces) and the ``ur`` backend (two UR arms, through the same
:class:`~davs.real.safety.SafetyLayer` and :func:`davs.real.deploy.open_rig` as
``davs deploy``).

**One training loop.** The session is :func:`davs.experiments.train.run_session`, the body
of ``davs train``: the same run directory (``config.json``, ``monitor.csv``, ``tb/``,
``checkpoints/step_N``, ``final/``, ``throughput.jsonl``), the same full-state checkpoints,
the same ``--resume`` from the newest intact checkpoint, the same initialisation from
another run (``init_from``: the source's policy weights and ``VecNormalize`` statistics
into a new PPO with the fine-tuning hyperparameters, so Adam starts afresh). Hardware is
not vectorised: one :class:`~davs.real.env.RealCubeBagEnv` in-process (``DummyVecEnv``,
``n_envs = 1``), wrapped for the checkpoint's method by :func:`davs.methods.wrappers.make_env`.
The checkpoints' ``config`` is the source's :class:`~davs.experiments.config.TrainConfig`
(its sim env id and env config) with the fine-tuning PPO settings, so ``davs evaluate
--checkpoint OUT`` runs the fine-tuned policy in the sim env, ``davs deploy --checkpoint
OUT`` on the rig, and ``davs report`` reads the run. ``config.json`` has a ``finetune``
block besides (:class:`FinetuneConfig`: the source checkpoint, backend, reset, budget,
rig config).

**Hyperparameters**: the source's, except ``n_envs = 1`` and ``n_steps``
(:data:`DEFAULT_N_STEPS` = 128 steps per PPO update; ``batch_size = min(source's,
n_steps)``). The sim runs use 256 steps x 2 workers; on the rig a step is a blocking move
plus sensing (0.2-1 s), so 128 steps are one to two minutes of robot time per update,
several episodes of a policy that solves the task in about 10 steps and well under one
200-step timeout, while keeping the update's minibatch large enough (128) to be stable.

**Normalisation statistics are frozen** (``VecNormalize.training = False``; the
source's observation and return statistics are used as they are). The observations the
statistics normalise (the EE in its box, the camera's pitch/yaw, the DAVS features) are the
same quantities on the rig as in sim, so the sim estimate over ~10^5 steps is the right
one, while a running update over a few hundred real steps from the same births would
narrow it and shift every input of the policy and every value target at once. Frozen
statistics also make the model between two PPO updates exactly that boundary's state, so
an immediate stop mid-rollout (below) saves a checkpoint that resumes exactly.

**Budget** ``episodes = N``: at each rollout boundary (every ``n_steps`` env steps, after
the PPO update), the run ends if it has finished at least N episodes (``monitor.csv`` rows,
over all sessions); so it ends at the first boundary at or after the N-th episode's end,
with N or more episodes and the start of one more, and every collected step trained on.
An episode cut by an interrupt is not counted (its steps were trained on; ``--resume``
starts a fresh episode on the same scene). The step budget of the session
(``total_steps`` in ``config.json``) is only a cap that the episode budget always reaches
first: the run's steps at the start plus ``(N - done + 1) * max_steps``, rounded up to a
whole rollout. A resume of a run that has already finished N episodes does nothing: the
budget is checked before the rig is opened, so nothing moves (``nothing_to_do``).

**Scenes / resets** (``reset``): episode ``k`` of the run (its ``monitor.csv`` index) is
reset with seed ``scene_seed_start + k`` (default 1 000 000, far from the 0-19 evaluation
scenes), on resume too. ``scripted``: the backend's own reset: the sim lab builds scene
``seed`` (its shape, dynamics and cube drop); on ``ur`` the arms return to their births
through the safety layer and the episode starts with the bag as the actor's return left it
(the handle stays in the gripper). ``operator``: after the arms reach their births,
``confirm`` is polled until the operator has reset the bag (the CLI prints "reset the bag,
then press Enter" and reads a line from stdin); on ``sim`` the lab still rebuilds the scene
first. The default is ``scripted`` on ``sim`` and ``operator`` on ``ur``.

**Resume** continues from the run's newest intact checkpoint. Fine-tuning never starts from
fresh weights: a run with no checkpoint of its own (killed during its first rollout, or its
first start failed after writing ``config.json``) starts again from the source named in its
``config.json``, whose files must load (a ``CheckpointError`` otherwise: ``davs finetune``
exits 2 with one line, nothing moved).

**Stops.** Until the first reset nothing moves: a SIGINT/SIGTERM during the set-up (the
source, the run folder, opening the rig) ends it before the rig opens, or once it is open
(:class:`~davs.real.safety.Interrupted`, nothing saved, nothing moved); one while the model
is built ends the session at its first reset, before it moves, with the model saved as a
checkpoint of the run (``kind = interrupt``), as does a safety stop in the first reset (an
operator's input that closed, a refused reset). SIGINT/SIGTERM while the rig is moving or
sensing (a rollout, or the reset before the first): both arms are stopped at once
(:class:`~davs.real.safety.Interrupted` through :meth:`SafetyLayer.execute`, then
:meth:`SafetyLayer.stop_all`, deploy's stop path), the rollout under way is dropped, and a
checkpoint of the last boundary's state is saved (``kind = interrupt``). During a PPO update
or a checkpoint save, the update finishes and the checkpoint is saved at the next boundary
before any further move (a second signal stops at once). A safety stop (protective/emergency
stop, a refused reset) also saves the last boundary's checkpoint and stops both arms.
``--resume`` continues from it. The arms' RTDE watchdogs are kicked between the env steps,
and during updates before each minibatch step (a minibatch must take less than the
watchdog's period).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback

from davs import __version__
from davs.real.config import SOI_SOURCES, RealConfig, load_config
from davs.real.finetune_config import DEFAULT_N_STEPS, RESETS, FinetuneConfig
from davs.stop import StopFlag

__all__ = ["DEFAULT_N_STEPS", "RESETS", "EpisodeSeeds", "FinetuneConfig", "FinetuneResult",
           "OperatorAfterLab", "RigStopFlag", "ScriptedRigReset", "finetune"]

log = logging.getLogger(__name__)

@dataclass
class FinetuneResult:
    """What a fine-tuning session did.

    Attributes:
        train: the session's :class:`~davs.experiments.train.TrainResult`.
        config: the fine-tuning parameters.
        stopped: None (the budget was reached), ``"signal"`` (SIGINT/SIGTERM) or
            ``"safety"`` (a safety stop; :attr:`reason` says which).
        reason: the stop's message.
        nothing_to_do: the run had already finished its episode budget: nothing was
            trained, the rig was not opened and nothing moved (``train`` says where the run
            stands).
        method: the fine-tuned policy's method (None when nothing was done).
        davs_steps: over this session's finished episodes, the DAVS wrapper's per-episode
            counts summed (method ``davs``; 0 otherwise; :mod:`davs.methods.wrappers`,
            "Fallback when the DAVS is undefined"): ``fallback`` (steps without a DAVS),
            ``held`` (no SOI perceived, the DAVS built from the episode's last perceived SOI)
            and ``prior`` (from the env's prior SOI, before any was perceived).
    """

    train: Any
    config: FinetuneConfig
    stopped: str | None = None
    reason: str | None = None
    nothing_to_do: bool = False
    method: str | None = None
    davs_steps: dict[str, int] = dataclasses.field(
        default_factory=lambda: {"fallback": 0, "held": 0, "prior": 0})

    @property
    def episodes(self) -> int:
        """Finished episodes of the run (all sessions) up to its last checkpoint: after a
        stop mid-rollout, the episodes the dropped part finished do not count (``--resume``
        drops their ``monitor.csv`` rows)."""
        return _episodes_done(self.train.run_dir, self.train.num_timesteps)


class EpisodeSeeds(gym.Wrapper):
    """Reset episode ``k`` with seed ``start + k`` (``k`` counts from ``first_index``),
    whatever seed the vector env passes; with ``stop``, a reset after a stop request raises
    :class:`~davs.real.safety.Interrupted` instead of moving."""

    def __init__(self, env: gym.Env, start: int, first_index: int = 0,
                 stop: StopFlag | None = None) -> None:
        super().__init__(env)
        self.start, self.index = int(start), int(first_index)
        self.seeds: list[int] = []
        self.stop = stop

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if self.stop is not None and self.stop.requested:
            # A signal held while nothing moved (the model being built): no reset, no move.
            _check_stop(self.stop, "before the first reset")
        s = self.start + self.index
        self.index += 1
        self.seeds.append(s)
        return self.env.reset(seed=s, options=options)


class ScriptedRigReset:
    """The ``ur`` backend's scripted reset: the arms' return to their births is all."""

    def before_birth(self, seed: int | None) -> None:
        return None

    def after_birth(self, seed: int | None, poll: Callable[[], None]) -> None:
        poll()


class OperatorAfterLab:
    """``operator`` reset on the sim backend: the lab builds the scene, then the operator
    confirms (as on hardware)."""

    def __init__(self, inner: Any, confirm: Callable[[float], bool]) -> None:
        from davs.real.env import OperatorSceneReset

        self.inner, self.operator = inner, OperatorSceneReset(confirm)

    def before_birth(self, seed: int | None):
        return self.inner.before_birth(seed)

    def after_birth(self, seed: int | None, poll: Callable[[], None]) -> None:
        self.inner.after_birth(seed, poll)
        self.operator.after_birth(seed, poll)


class RigStopFlag(StopFlag):
    """SIGINT/SIGTERM on the rig: while :attr:`moving` (a rollout, a reset) raise
    :class:`~davs.real.safety.Interrupted` at once (the safety layer stops both arms);
    otherwise (a PPO update, a checkpoint save) stop at the next rollout boundary, as
    ``davs train`` does; a second signal raises at once."""

    def __init__(self) -> None:
        super().__init__()
        self.moving = True

    def _handler(self, signum: int, frame: Any) -> None:
        import signal

        from davs.real.safety import Interrupted

        first = not self.requested
        self.requested = True
        if first:
            self.signal = signum
        if self.moving or not first:
            raise Interrupted(f"{signal.Signals(signum).name} received: both arms stopped")
        log.warning("signal %d received while the rig is still: stopping before the next "
                    "move", signum)


class _RigCallback(BaseCallback):
    """Last in the callback list: marks the rig as moving from each rollout's start (after
    the checkpoint callback's saves) to its end, remembers that boundary's step count,
    kicks the watchdogs, and reports finished episodes."""

    def __init__(self, stop: RigStopFlag, kick: Callable[[], None],
                 on_episode: Callable[[int, dict[str, Any]], None] | None,
                 first_episode: int) -> None:
        super().__init__()
        self.stop, self.kick, self.on_episode = stop, kick, on_episode
        self.boundary = 0
        self.collecting = True
        self.episode = int(first_episode)
        #: the DAVS wrapper's counts summed over the session's finished episodes
        self.davs_steps = {"fallback": 0, "held": 0, "prior": 0}

    def _on_rollout_start(self) -> None:
        self.boundary = int(self.model.num_timesteps)
        self.kick()
        self.collecting = True
        self.stop.moving = True

    def _on_rollout_end(self) -> None:
        self.stop.moving = False
        self.collecting = False
        self.kick()

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            st = info.get("episode_stats")
            if st is not None:
                for k in self.davs_steps:
                    self.davs_steps[k] += int(st.get(f"davs_{k}", 0))
                if self.on_episode is not None:
                    self.on_episode(self.episode, st)
                self.episode += 1
        return True


def _episodes_done(run_dir: Path, steps: int) -> int:
    from davs.experiments.monitor import read_monitor

    p = run_dir / "monitor.csv"
    if not p.exists():
        return 0
    return sum(1 for r in read_monitor(p) if r["timesteps"] <= steps)


def _step_cap(start_steps: int, episodes_left: int, max_steps: int, n_steps: int) -> int:
    """A step budget the episode budget always reaches first (module docstring)."""
    need = (max(episodes_left, 0) + 1) * max_steps
    return start_steps + n_steps * (math.ceil(need / n_steps) + 1)


def _rig_dict(cfg: RealConfig) -> dict[str, Any]:
    d = json.loads(json.dumps(cfg.to_dict(), default=list))
    d.pop("source", None)
    if d["perception"].get("prior_soi_world_m") is None:
        # Not given (the default prior): left out, as in the runs written before the key
        # existed, so that their --resume still finds the same rig.
        d["perception"].pop("prior_soi_world_m", None)
    return d


def finetune(
    checkpoint: str | Path | None,
    out: str | Path,
    *,
    backend: str | None = None,
    config: RealConfig | str | Path | None = None,
    episodes: int = 100,
    n_steps: int | None = None,
    reset: str | None = None,
    resume: bool = False,
    seed: int | None = None,
    soi_source: str | None = None,
    confirm: Callable[[float], bool] | None = None,
    operator_check: Callable[[], None] | None = None,
    ur_modules: Any = None,
    cameras: Callable[[RealConfig, Any], tuple[Any, Any]] | None = None,
    on_episode: Callable[[int, dict[str, Any]], None] | None = None,
) -> FinetuneResult:
    """Fine-tune ``checkpoint`` into the run directory ``out`` (module docstring).

    Args:
        checkpoint: run dir, checkpoint dir or ``model.zip`` (with ``resume``: None or the
            run's own source).
        backend: ``sim`` or ``ur`` (None: ``sim``, or the run's on resume).
        config: the rig config (a :class:`RealConfig` or a TOML path; None: the shipped
            example); on resume it must equal the run's.
        episodes: the episode budget (>= 1).
        n_steps: PPO steps per update (None: :data:`DEFAULT_N_STEPS`, or the run's).
        reset: ``scripted`` or ``operator`` (None: ``scripted`` on sim, ``operator`` on ur,
            or the run's).
        resume: continue the run in ``out`` from its newest checkpoint.
        seed: training seed (torch, PPO; None: the source's).
        soi_source: override the rig config's ``soi_source``.
        confirm: the operator's confirmation, polled with a timeout (s) until True
            (``operator`` reset).
        operator_check: ``ur`` only: called once the arms are connected, before anything
            moves (raises if no operator can confirm).
        ur_modules: stand-ins for ur-rtde (:func:`davs.real.fake_ur.fake_modules`).
        cameras: ``ur`` only: ``(config, perceiver) -> (camera, overhead or None)``
            (default: the D435s).
        on_episode: ``(run episode index, episode_stats)`` after each finished episode.

    Raises:
        ValueError, ConfigError, CheckpointError: bad arguments, or a source that does not
            load (nothing moved).
        davs.real.interfaces.DeviceUnavailable: no robot at a configured address.
        davs.real.safety.Interrupted: SIGINT/SIGTERM before the rig was opened and the run
            folder written (nothing moved; from then on a signal is a ``stopped`` result).
        davs.real.safety.SafetyStop: the rig refused to open (both arms stopped).
    """
    run_dir = Path(out)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    # Installed first, over the CLI's import-time flag (whose signal it takes over): until
    # the first reset nothing moves, so a signal is held (moving=False) and the set-up
    # stops at its next check, or the session at its first reset, without a move.
    stop = RigStopFlag()
    stop.moving = False
    stop.install()
    try:
        return _finetune(checkpoint, run_dir, stop, backend=backend, config=config,
                         episodes=episodes, n_steps=n_steps, reset=reset, resume=resume,
                         seed=seed, soi_source=soi_source, confirm=confirm,
                         operator_check=operator_check, ur_modules=ur_modules,
                         cameras=cameras, on_episode=on_episode)
    finally:
        stop.uninstall()


def _check_stop(stop: RigStopFlag, when: str) -> None:
    """Raise :class:`~davs.real.safety.Interrupted` if a signal came (nothing moved)."""
    import signal

    from davs.real.safety import Interrupted

    if stop.requested:
        raise Interrupted(f"{signal.Signals(stop.signal).name} received {when}; nothing "
                          f"moved")


def _finetune(checkpoint, run_dir: Path, stop: RigStopFlag, *, backend, config, episodes,
              n_steps, reset, resume, seed, soi_source, confirm, operator_check, ur_modules,
              cameras, on_episode) -> FinetuneResult:
    """The body of :func:`finetune`, with its stop flag installed."""
    import torch
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv

    from davs.experiments.checkpoint import clean_torn, find_latest, resolve_checkpoint
    from davs.experiments.train import (
        SessionHooks,
        prepare_run_dir,
        read_config,
        run_session,
        write_run_config,
    )
    from davs.methods.wrappers import make_env
    from davs.real.deploy import open_rig
    from davs.real.env import ENV_ID
    from davs.real.interfaces import DeviceUnavailable
    from davs.real.safety import Interrupted, SafetyStop

    rcfg = config if isinstance(config, RealConfig) else load_config(config)
    if soi_source is not None:
        if soi_source not in SOI_SOURCES:
            raise ValueError(f"soi_source={soi_source!r}; choose one of {list(SOI_SOURCES)}")
        rcfg = rcfg.replace(soi_source=soi_source)
    saved = None
    if resume and (run_dir / "config.json").exists():
        with open(run_dir / "config.json") as fh:
            raw = json.load(fh)
        if "finetune" not in raw:
            raise ValueError(f"{run_dir} is not a fine-tuning run (no 'finetune' in its "
                             f"config.json); use davs train --resume")
        saved = FinetuneConfig.from_dict(raw["finetune"])
    if saved is not None:
        given = {"backend": backend, "n_steps": n_steps, "reset": reset}
        diff = sorted(k for k, v in given.items() if v is not None and v != getattr(saved, k))
        if checkpoint is not None and str(checkpoint) != saved.source:
            diff.append("checkpoint")
        if _rig_dict(rcfg) != saved.rig:
            diff.append("config")
        if diff:
            raise ValueError(f"--resume: {diff} differ from {run_dir}/config.json; resume "
                             f"with the run's settings")
        ft = dataclasses.replace(saved, episodes=episodes)
        tc = read_config(run_dir)
        clean_torn(run_dir)
        own = find_latest(run_dir) is not None
        # Fine-tuning never starts from fresh weights: a run without a checkpoint of its
        # own (stopped or killed before its first) starts again from its source, which
        # must load (a CheckpointError otherwise: exit 2, nothing moved).
        source = None if own else resolve_checkpoint(saved.source)
    else:
        if checkpoint is None:
            raise ValueError("give the checkpoint to fine-tune")
        own = False
        source = resolve_checkpoint(checkpoint)
        backend = backend or "sim"
        ft = FinetuneConfig(
            source=str(checkpoint), source_num_timesteps=source.num_timesteps,
            backend=backend, episodes=episodes,
            n_steps=DEFAULT_N_STEPS if n_steps is None else n_steps,
            reset=reset or ("scripted" if backend == "sim" else "operator"),
            rig=_rig_dict(rcfg))
        sc = source.config
        ppo = dataclasses.replace(sc.ppo, n_steps=ft.n_steps,
                                  batch_size=min(sc.ppo.batch_size, ft.n_steps))
        tc = sc.replace(n_envs=1, ppo=ppo, seed=sc.seed if seed is None else seed,
                        version=__version__)
    if ft.reset == "operator" and confirm is None:
        raise ValueError("the operator reset needs a confirmation (confirm=...)")
    _check_stop(stop, "before fine-tuning started")
    if saved is not None and not own:
        log.warning("%s holds no intact checkpoint of its own: fine-tuning starts again from "
                    "its source %s", run_dir, source.path)
        # Its episodes were never in a checkpoint: the new start records them again.
        (run_dir / "monitor.csv").unlink(missing_ok=True)
    init_from = None if own else source.path
    latest = prepare_run_dir(tc, run_dir, own, init_from)
    start = latest.num_timesteps if latest is not None else 0
    done = _episodes_done(run_dir, start) if latest is not None else 0
    if latest is not None and done >= ft.episodes:
        # Checked before the rig opens: a met budget must not move the arms (a reset, the
        # operator's prompt) only to stop at the first rollout boundary.
        from davs.experiments.train import TrainResult

        log.info("%s has finished %d episodes of its budget of %d: nothing to do", run_dir,
                 done, ft.episodes)
        return FinetuneResult(TrainResult(run_dir, start, 0, 0.0, math.nan, 0.0, 0.0,
                                          final_checkpoint=latest.path, total_episodes=done),
                              ft, nothing_to_do=True)
    tc = tc.replace(total_steps=_step_cap(start, ft.episodes - done, tc.env.max_steps,
                                          tc.ppo.n_steps))
    torch.set_num_threads(1)
    set_random_seed(tc.seed)

    from davs.sim.scene import SimFailure

    scene_reset = ScriptedRigReset() if ft.backend == "ur" and ft.reset == "scripted" else None
    rig, scene_reset, lab = open_rig(rcfg, ft.backend, tc.env_id, tc.env,
                                     confirm=confirm, ur_modules=ur_modules,
                                     operator_check=(operator_check if ft.reset == "operator"
                                                     else None), cameras=cameras,
                                     scene_reset=scene_reset)
    if lab is not None and ft.reset == "operator":
        scene_reset = OperatorAfterLab(scene_reset, confirm)
    try:
        env = make_env(ENV_ID, {"rig": rig, "config": rcfg, "env_config": tc.env,
                                "scene_reset": scene_reset,
                                "step_failures": (SimFailure,) if lab is not None else ()},
                       tc.method, tc.omega, tc.ppo.gamma)
        env = EpisodeSeeds(env, ft.scene_seed_start, done, stop=stop)
        _check_stop(stop, "while the rig was opened")
    except BaseException:
        rig.close()
        raise
    base = env.unwrapped
    tc = write_run_config(run_dir, tc, init_from, latest, {"finetune": ft.to_dict()})
    rig_cb = _RigCallback(stop, base.safety.kick, on_episode, done)

    def prepare(model, vn) -> None:
        rig_cb.boundary = int(model.num_timesteps)
        # The checkpoint actually loaded (a corrupt newest one falls back to an older one)
        # and its truncated monitor.csv set the next episode's index.
        env.index = rig_cb.episode = _episodes_done(run_dir, model.num_timesteps)
        opt = model.policy.optimizer
        inner = opt.step

        def step(*a, **k):  # keep the RTDE watchdogs alive through the update
            base.safety.kick()
            return inner(*a, **k)

        opt.step = step
        # The first reset moves the arms: from here a signal stops them at once (one held
        # while the model was built stops the session at that reset, before it moves).
        stop.moving = True

    def rewind(exc: BaseException) -> int | None:
        base.safety.stop_all()  # deploy's stop path, whatever raised
        return rig_cb.boundary if rig_cb.collecting else None

    venv = DummyVecEnv([lambda: env])
    hooks = SessionHooks(
        episode_budget=ft.episodes,
        late_callbacks=(rig_cb,),
        prepare=prepare,
        normalization_training=False,
        interrupts=(SafetyStop, TimeoutError, DeviceUnavailable),
        stop_raises=True,
        rewind=rewind,
    )
    # Any exception below stops both arms (deploy's guard); the signals are the stop
    # flag's, installed since the start and uninstalled by run_session.
    with base.safety.guard(signals=False):
        res = run_session(tc, run_dir, venv, latest=latest, init_from=init_from,
                          stop=stop, hooks=hooks)
    out_res = FinetuneResult(res, ft, method=tc.method, davs_steps=dict(rig_cb.davs_steps))
    if isinstance(res.error, Interrupted) or (res.interrupted and res.error is None) or \
            isinstance(res.error, KeyboardInterrupt):
        out_res.stopped = "signal"
        out_res.reason = str(res.error) if res.error else "stop requested"
    elif res.error is not None:
        out_res.stopped = "safety"
        out_res.reason = f"{type(res.error).__name__}: {res.error}"
    log.info("fine-tuning %s: %d episodes, %d steps, stopped=%s", run_dir,
             out_res.episodes, res.num_timesteps, out_res.stopped)
    return out_res
