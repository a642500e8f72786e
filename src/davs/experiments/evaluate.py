"""Evaluate a trained checkpoint or a scripted policy on fixed scenes (paper Tables 1-2).

:func:`evaluate` runs ``episodes`` episodes on scenes seeded ``seed_start ..
seed_start + episodes - 1`` (the same scenes for every method) in a single in-process env:

* learned methods: the checkpoint's method wrapper (:func:`davs.methods.wrappers.make_env`),
  observations normalised with the checkpoint's ``VecNormalize`` statistics (frozen: no
  update, no reward normalisation), deterministic actions (the Gaussian's mean);
* scripted policies (``oracle``, ``random``): the raw env, ``policy(obs, info)``.

Per episode: ``seed``, ``success``, ``length``, ``reward`` (the undiscounted return, as in the
paper's tables), ``discounted_return``, ``sim_failure``, ``davs_fallback`` and
``shape_index`` (the unseen shape of the scene, 0-35; None on the training shape; absent
from evaluations written before it was recorded). An episode ended by a simulation failure
counts as a failure of length ``max_steps`` (200).

Summary: ``success_rate`` with a 95 % Wilson score interval, ``mean_length`` and
``mean_reward`` with 95 % Student-t intervals (``mean +- t_{0.975, n-1} s / sqrt(n)``), plus
counts. The output JSON also records everything the report needs to place it: env id,
births, dynamics, shape, method, omega, training seed, checkpoint and its step count.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from davs import __version__
from davs.env_specs import ENV_IDS, env_spec
from davs.envs.config import OPTION_DEFAULTS, CubeBagConfig
from davs.experiments.checkpoint import CheckpointError, CheckpointInfo, resolve_checkpoint
from davs.experiments.config import MAX_EPISODES, SCRIPTED_POLICIES, TrainConfig
from davs.experiments.trace import TraceRecorder, summarize_behaviour, write_trace
from davs.files import OutputError, write_json_atomic
from davs.ladder import ladder_delta

__all__ = [
    "Agent",
    "EvalEpisode",
    "evaluate",
    "load_agent",
    "mean_ci",
    "run_episode",
    "same_file",
    "summarize",
    "wilson_interval",
]

log = logging.getLogger(__name__)

#: env options that evaluation may change from the training config
OVERRIDABLE = ("camera_birth", "ee_birth", "dynamics", "shape", "bag_mesh")


@dataclass(frozen=True)
class EvalEpisode:
    """One evaluation episode (a row of the JSON's ``episodes``).

    Attributes:
        seed: the scene seed.
        success: whether it ended in success (a simulation failure never does).
        length: actions (``max_steps`` for a simulation failure).
        reward: the undiscounted return (the paper's tables).
        discounted_return: ``sum_t gamma^t r_t``.
        sim_failure: the failure's text, or None.
        davs_fallback: DAVS fallback steps.
        shape_index: the scene's unseen shape, 0-35 (:func:`davs.sim.bag_mesh.unseen_shapes`),
            None on the training shape or a mesh file. Optional in the JSON: an evaluation
            written before it was recorded still reads.
    """

    seed: int
    success: bool
    length: int
    reward: float
    discounted_return: float
    sim_failure: str | None
    davs_fallback: int
    shape_index: int | None = None


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether paths ``a`` and ``b`` name one file (the same path once resolved, or one
    file under two names: a link)."""
    pa, pb = Path(a), Path(b)
    if pa.resolve() == pb.resolve():
        return True
    try:
        return pa.exists() and pb.exists() and os.path.samefile(pa, pb)
    except OSError:
        return False


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (``(0, 1)`` if ``n == 0``)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if successes <= 0 else max(0.0, centre - half)
    hi = 1.0 if successes >= n else min(1.0, centre + half)
    return lo, hi


def mean_ci(x: list[float] | np.ndarray, level: float = 0.95) -> tuple[float, float | None,
                                                                          float | None]:
    """``(mean, low, high)`` with a Student-t interval (``None`` bounds when ``n < 2``)."""
    # stdtrit is what scipy.stats.t.ppf computes, without importing scipy.stats (some 1 s)
    from scipy.special import stdtrit

    a = np.asarray(x, dtype=float)
    n = len(a)
    if n == 0:
        return math.nan, None, None
    m = float(a.mean())
    if n < 2:
        return m, None, None
    s = float(a.std(ddof=1))
    h = float(stdtrit(n - 1, 0.5 + level / 2)) * s / math.sqrt(n)
    return m, m - h, m + h


def summarize(episodes: list[EvalEpisode]) -> dict[str, Any]:
    """The summary of the module docstring."""
    n = len(episodes)
    k = sum(e.success for e in episodes)
    lo, hi = wilson_interval(k, n)
    ml, ml_lo, ml_hi = mean_ci([e.length for e in episodes])
    mr, mr_lo, mr_hi = mean_ci([e.reward for e in episodes])
    return {
        "episodes": n,
        "successes": int(k),
        "success_rate": k / n if n else math.nan,
        "success_rate_ci95": [lo, hi],
        "mean_length": ml,
        "mean_length_ci95": [ml_lo, ml_hi],
        "mean_reward": mr,
        "mean_reward_ci95": [mr_lo, mr_hi],
        "sim_failures": int(sum(e.sim_failure is not None for e in episodes)),
        "davs_fallback_steps": int(sum(e.davs_fallback for e in episodes)),
        "ci_method": "Wilson score (success rate), Student t (means), 95 %",
    }


@dataclass
class Agent:
    """A policy with the env it acts in.

    Attributes:
        name: method (``ppo``, ``davs``, ``vs``, ``static``) or scripted policy name.
        env_id: env id.
        env_config: the env configuration used.
        omega: DAVS omega (None for other methods).
        act: ``(obs, info) -> action`` for the env of :meth:`make_env`.
        reset: called with the reset ``info`` at the start of each episode.
        checkpoint: the checkpoint (None for scripted policies).
    """

    name: str
    env_id: str
    env_config: CubeBagConfig
    omega: float | None
    act: Callable[[dict, dict], np.ndarray]
    reset: Callable[[dict], None]
    checkpoint: CheckpointInfo | None = None
    gamma: float = 0.99

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return self.env_config.gym_kwargs()

    def make_env(self):
        from davs.methods.wrappers import make_env

        method = "ppo" if self.checkpoint is None else self.checkpoint.config.method
        return make_env(self.env_id, self.env_kwargs, method, self.omega, self.gamma,
                        stats=False)


def _env_config(base: CubeBagConfig, env_id: str, overrides: dict[str, Any]) -> CubeBagConfig:
    """The config of the evaluation env ``env_id``: ``base`` (a checkpoint's training env)
    with ``overrides`` (:data:`OVERRIDABLE`; None values ignored) on top. On another task
    version than ``base``'s, the task fields are ``env_id``'s defaults and the episode
    options (:data:`davs.envs.config.OPTION_DEFAULTS`: births, dynamics, shape, mesh, image
    size) stay ``base``'s, so that a v4 checkpoint trained with random births is evaluated
    with them on v5.

    Raises:
        ValueError: an override outside :data:`OVERRIDABLE`.
    """
    ov = {k: v for k, v in (overrides or {}).items() if v is not None}
    bad = sorted(set(ov) - set(OVERRIDABLE))
    if bad:
        raise ValueError(f"cannot override {bad}; allowed: {list(OVERRIDABLE)}")
    spec = env_spec(env_id)
    if spec.version != base.task_version:
        # Another task version: its own task fields, the checkpoint's episode options
        # (births, dynamics, shape, mesh, image size) on top, then the overrides.
        base = CubeBagConfig.for_env(env_id, **{k: getattr(base, k) for k in OPTION_DEFAULTS})
    return base.replace(obstacle=spec.obstacle, **ov)


def load_agent(
    checkpoint: str | Path | None = None,
    policy: str | None = None,
    env_id: str | None = None,
    overrides: dict[str, Any] | None = None,
    seed: int = 0,
) -> Agent:
    """A learned agent from ``checkpoint`` or a scripted ``policy`` (exactly one).

    Args:
        checkpoint: run directory, checkpoint directory or ``model.zip``.
        policy: ``oracle`` or ``random``.
        env_id: env id (scripted: default the newest clean id, ``ENV_IDS[0]``; learned: default the
            training env).
        overrides: env options from :data:`OVERRIDABLE` (None values are ignored).
        seed: the random policy's generator seed.

    Raises:
        CheckpointError: missing, corrupt or mismatched checkpoint.
        ValueError: bad arguments.
    """
    if (checkpoint is None) == (policy is None):
        raise ValueError("give exactly one of checkpoint or policy")
    if policy is not None:
        from davs.methods.scripted import make_scripted

        if policy not in SCRIPTED_POLICIES:
            raise ValueError(f"unknown policy {policy!r}; choose one of {list(SCRIPTED_POLICIES)}")
        env_id = env_id or ENV_IDS[0]
        cfg = _env_config(CubeBagConfig.for_env(env_id), env_id, overrides or {})
        pol = make_scripted(policy, seed=seed, obstacle=bool(cfg.obstacle),
                            task_version=cfg.task_version)
        return Agent(policy, env_id, cfg, None, pol, pol.reset)

    from davs.experiments.checkpoint import check_compatible, load_ppo, load_vecnormalize

    info = resolve_checkpoint(checkpoint)
    tc: TrainConfig = info.config
    env_id = env_id or tc.env_id
    cfg = _env_config(tc.env, env_id, overrides or {})
    model = load_ppo(info.model_path)
    vn = None
    if info.vecnormalize_path.exists():
        vn = load_vecnormalize(info.vecnormalize_path)
        vn.training = False
        vn.norm_reward = False
    elif tc.ppo.norm_obs:
        raise CheckpointError(f"{info.path}: vecnormalize.pkl is missing")
    agent = Agent(tc.method, env_id, cfg, tc.omega, lambda o, i: None, lambda i: None, info,
                  tc.ppo.gamma)
    env = agent.make_env()
    try:
        check_compatible(model, env.observation_space, env.action_space, str(info.path))
    finally:
        env.close()
    if vn is not None and isinstance(vn.obs_rms, dict):
        want = {k for k in env.observation_space.spaces if k != "image"}
        if set(vn.obs_rms) != want:
            raise CheckpointError(
                f"{info.path}: normalisation keys {sorted(vn.obs_rms)} do not match the "
                f"env's vector keys {sorted(want)}"
            )

    def act(obs: dict[str, np.ndarray], _info: dict[str, Any]) -> np.ndarray:
        o = vn.normalize_obs(obs) if vn is not None else obs
        action, _ = model.predict(o, deterministic=True)
        return np.asarray(action, dtype=np.float32)

    agent.act = act
    return agent


def run_episode(agent: Agent, env, seed: int,
                on_step: Callable[[dict, dict, np.ndarray | None], None] | None = None
                ) -> EvalEpisode:
    """One episode on scene ``seed``; ``on_step(obs, info, action)`` is called after the
    reset (action None) and after every step (with the action that led there)."""
    obs, info = env.reset(seed=int(seed))
    agent.reset(info)
    shape = info.get("shape")
    shape_index = shape.get("shape_index") if isinstance(shape, dict) else None
    if not isinstance(shape_index, int) or shape_index < 0:  # -1: the training shape
        shape_index = None
    if on_step is not None:
        on_step(obs, info, None)
    max_steps = agent.env_config.max_steps
    total, disc, length, gamma = 0.0, 0.0, 0, agent.gamma
    while True:
        action = agent.act(obs, info)
        obs, r, term, trunc, info = env.step(action)
        total += float(r)
        disc += gamma ** length * float(r)
        length += 1
        if on_step is not None:
            on_step(obs, info, action)
        if term or trunc:
            break
    failure = info.get("sim_failure")
    success = bool(term) and failure is None
    if failure is not None:
        length = max_steps
    return EvalEpisode(int(seed), success, int(length), total, disc, failure,
                       int(info.get("davs_fallback", 0)), shape_index)


def evaluate(
    checkpoint: str | Path | None = None,
    *,
    policy: str | None = None,
    env_id: str | None = None,
    episodes: int = 100,
    seed_start: int = 0,
    overrides: dict[str, Any] | None = None,
    out: str | Path | None = None,
    on_episode: Callable[[EvalEpisode], None] | None = None,
    trace: str | Path | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Evaluate; returns (and writes to ``out`` if given) ``{"meta", "summary",
    "episodes"}``. See the module docstring.

    With ``trace``, every step's camera pose, EE offset and visibilities are also written
    there (:mod:`davs.experiments.trace`), and the result gains ``"behaviour"``
    (:func:`davs.experiments.trace.summarize_behaviour`). A trace that cannot be written
    leaves the old file whole, and ``out`` is still written (without ``meta["trace"]``)
    before the trace's error is raised.

    Args:
        on_result: called with the result once the episodes are done, before anything is
            written (the CLI prints the summary from it, so that a full disk does not lose
            it).

    Raises:
        CheckpointError: unusable checkpoint.
        ValueError: bad arguments (``out`` and ``trace`` the same file among them; more
            than :data:`~davs.experiments.config.MAX_EPISODES` episodes), before any episode.
        davs.files.OutputError: ``trace`` or ``out`` could not be written (the message
            names it).
    """
    if not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"episodes must be in [1, {MAX_EPISODES}], got {episodes}")
    if seed_start < 0:
        raise ValueError(f"seed_start must be >= 0, got {seed_start}")
    if out is not None and trace is not None and same_file(out, trace):
        raise ValueError(f"out and trace are the same file {out}: the JSON would overwrite "
                         "the trace")
    agent = load_agent(checkpoint, policy, env_id, overrides, seed=seed_start)
    env = agent.make_env()
    recorder = TraceRecorder(agent.env_config.max_steps) if trace is not None else None
    t0 = time.perf_counter()
    rows: list[EvalEpisode] = []
    try:
        for k in range(episodes):
            ep = run_episode(agent, env, seed_start + k,
                             on_step=recorder.on_step if recorder is not None else None)
            if recorder is not None:
                recorder.end_episode(ep.seed, ep.length, ep.success)
            rows.append(ep)
            log.info("seed %d: success=%s length=%d reward=%.1f", ep.seed, ep.success,
                     ep.length, ep.reward)
            if on_episode is not None:
                on_episode(ep)
    finally:
        env.close()
    ck = agent.checkpoint
    cfg = agent.env_config
    meta = {
        "env_id": agent.env_id,
        "camera_birth": cfg.camera_birth,
        "ee_birth": cfg.ee_birth,
        "dynamics": cfg.dynamics,
        "shape": cfg.shape,
        "method": agent.name,
        "omega": agent.omega,
        "train_seed": ck.config.seed if ck else None,
        "train_env_id": ck.config.env_id if ck else None,
        "train_env": ck.config.env.to_dict() if ck else None,
        "checkpoint": str(ck.path) if ck else None,
        "num_timesteps": ck.num_timesteps if ck else None,
        "episodes": episodes,
        "seed_start": seed_start,
        "deterministic": True,
        "env": cfg.to_dict(),
        "version": __version__,
        "wall_seconds": round(time.perf_counter() - t0, 2),
    }
    result = {"meta": meta, "summary": summarize(rows), "episodes": [asdict(e) for e in rows]}
    arrays = None
    if recorder is not None:
        arrays = recorder.arrays()
        result["behaviour"] = summarize_behaviour(
            arrays, delta=ladder_delta(cfg.shaping_rigid, cfg.shaping_ring))
    if on_result is not None:
        on_result(result)
    trace_error: OutputError | None = None
    if arrays is not None:
        try:
            write_trace(trace, arrays)
            meta["trace"] = str(trace)
        except OutputError as exc:
            # The episodes' results are not lost with the trace: the JSON is still written.
            trace_error = exc
    if out is not None:
        try:
            _write_result(out, result)
        except OutputError:
            if trace_error is not None:  # raised below otherwise; said here, not lost
                log.error("%s", trace_error)
            raise
    if trace_error is not None:
        raise trace_error
    return result


def _episodes_in(p: Path) -> int | None:
    """Episodes of the evaluation JSON ``p`` (None if it is not a readable one)."""
    try:
        with open(p) as fh:
            n = json.load(fh)["summary"]["episodes"]
    except (OSError, ValueError, RecursionError, KeyError, TypeError):
        return None
    return n if isinstance(n, int) and not isinstance(n, bool) else None


def _write_result(out: str | Path, result: dict[str, Any]) -> None:
    """Write ``result`` to ``out`` as JSON through a temporary file beside it and a rename:
    a stop or a full disk leaves the old file or the new one, never a torn one.

    An existing ``out`` is replaced (``davs evaluate --out`` documents it); the replacement
    is logged, as a warning when the old file held more episodes than the new one (a quick
    re-check over a full evaluation).
    """
    p = Path(out)
    existed = p.exists()
    old = _episodes_in(p) if existed else None
    new = result["summary"]["episodes"]
    write_json_atomic(p, result)
    if old is not None:
        log.log(logging.WARNING if old > new else logging.INFO,
                "replaced %s, which held %d episode(s), by this evaluation of %d", p, old,
                new)
    elif existed:
        log.warning("replaced %s, which was not an evaluation JSON", p)
