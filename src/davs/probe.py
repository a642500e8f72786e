"""Measure a bag task's structure: the properties T1-T6 of task v1 (``davs probe-task``).

Each property is measured on scenes seeded ``seed .. seed + episodes - 1`` with the env's
fixed births unless stated. The camera *grid* is 12 pitches x 7 yaws spanning the camera
limits (:func:`camera_grid`); a grid pose is measured with
:meth:`~davs.envs.cube_bag.CubeBagEnv.view_from`, which neither steps physics nor moves the
env's camera. ``threshold`` is the success threshold in pixels
(``success_cube_fraction * image_size**2``).

* **T1, hidden when closed:** EE at its rest pose; the most cube pixels over the grid and the
  scenes, over the threshold (``t1_max_cube_over_threshold``; v1 asks <= 0.25).
* **T2, opening takes work:** the EE driven at full speed to ``0.45`` units from its rest
  pose in each of 14 directions (6 axes, 8 diagonals; the target clipped to the EE box) and
  held there :data:`HOLD_ACTIONS` actions; the most cube pixels over the grid, directions and
  scenes, over the threshold (``t2_max_cube_over_threshold``; < 1: no grid pose succeeds),
  and how many actions the shortest move took (``t2_min_actions``).
* **T3, clear success:** the oracle's EE opens the bag (camera still) and holds; per scene
  the most cube pixels over the grid poses whose rim visibility passes its threshold; the
  median over scenes, over the threshold (``t3_median_best_over_threshold``; >= 1.3).
* **T4, the camera must travel:** on the same opened bags, the geodesic distance from the
  fixed camera birth to the nearest grid pose that succeeds, in camera actions
  (``ceil(distance / camera_max_step)``), minimum over scenes (``t4_min_camera_actions``).
* **T5, neither arm alone:** success rates of whole episodes of a camera-only policy (the
  EE never moves; the camera flies a serpentine through the whole grid), an actor-only
  policy (the oracle's EE; the camera stays at its birth), the oracle, and random actions.
* **T6, perception pays under random births:** the oracle's actions recorded on scene
  ``seed`` (fixed births) are replayed blind on the scenes with random camera and random EE
  births (zero actions once the recording ends); its success rate
  (``t6_blind_replay_success``). With random EE birth, the oracle's EE opens each bag and
  the grid pose with the most cube pixels is that scene's best pose;
  ``t6_best_pose_spread_deg`` is the RMS geodesic distance of those poses from their mean
  direction.

The probe never prints; it logs, and the CLI prints.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import davs  # noqa: F401 - registers the envs
from davs.envs.config import CubeBagConfig
from davs.experiments.evaluate import Agent, run_episode
from davs.geometry import sphere
from davs.methods.scripted import OraclePolicy, RandomPolicy, make_scripted

__all__ = ["HOLD_ACTIONS", "ProbeResult", "StabilityResult", "T2_DISTANCE", "camera_grid",
           "probe_directions", "probe_task", "stability_check"]

log = logging.getLogger(__name__)

#: T2: how far the EE is moved from its rest pose (units)
T2_DISTANCE = 0.45
#: T2 and T3: actions the EE is held at its target before the grid is measured. The cloth
#: takes 20-60 actions to settle once the flap is lifted (measured: on CubeBagClean-v1 the
#: grid poses that succeed grew from 0 to 6-8 between 5 and 60 actions of hold), so a short
#: hold would measure a bag in motion.
HOLD_ACTIONS = 40
#: the largest number of actions a T2/T3 move may take before it counts as arrived
_MAX_MOVE_ACTIONS = 120


def camera_grid(config: CubeBagConfig, n_pitch: int = 12, n_yaw: int = 7
                ) -> list[tuple[float, float]]:
    """``(pitch_deg, yaw_deg)`` poses spanning the camera limits, pitch-major."""
    pitches = np.linspace(*config.pitch_limits_deg, n_pitch)
    yaws = np.linspace(*config.yaw_limits_deg, n_yaw)
    return [(float(p), float(y)) for p in pitches for y in yaws]


def probe_directions() -> np.ndarray:
    """``(14, 3)`` unit directions: the 6 axes, then the 8 diagonals (world frame)."""
    axes = [v for k in range(3) for v in (np.eye(3)[k], -np.eye(3)[k])]
    diag = [np.array([sx, sy, sz]) / math.sqrt(3.0)
            for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)]
    return np.array(axes + diag, dtype=float)


@dataclass(frozen=True)
class ProbeResult:
    """What :func:`probe_task` measured; :meth:`summary` holds the JSON keys of the CLI."""

    env_id: str
    episodes: int
    seed: int
    threshold_pixels: float
    camera_max_step_deg: float
    t1_max_cube_over_threshold: float
    t2_max_cube_over_threshold: float
    t2_min_actions: int
    t3_median_best_over_threshold: float
    t4_min_camera_actions: int
    t5_camera_only_success: float
    t5_actor_only_success: float
    t5_oracle_success: float
    t5_random_success: float
    t6_blind_replay_success: float
    t6_best_pose_spread_deg: float
    sim_failures: int
    seconds: float
    per_scene: dict[str, list[Any]] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("per_scene")
        return d


class _CameraSweep:
    """Camera-only policy: the EE never moves; the camera flies a serpentine through the
    grid (pitch rows, alternating yaw direction) at full step."""

    def __init__(self, grid: list[tuple[float, float]], n_yaw: int) -> None:
        rows = [grid[i:i + n_yaw] for i in range(0, len(grid), n_yaw)]
        self.waypoints = [p for k, r in enumerate(rows) for p in (r if k % 2 == 0 else r[::-1])]
        self._k = 0

    def reset(self, info: dict[str, Any] | None = None) -> None:
        self._k = 0

    def __call__(self, obs: dict, info: dict[str, Any]) -> np.ndarray:
        a = np.zeros(5, dtype=np.float32)
        pitch, yaw = (float(x) for x in info["camera_pitch_yaw"])
        step = float(info["camera_max_step"])
        x = sphere.unit_from_pitch_yaw(pitch, yaw)
        while self._k < len(self.waypoints):
            target = sphere.unit_from_pitch_yaw(*np.radians(self.waypoints[self._k]))
            v = sphere.log(x, target)
            dist = float(np.linalg.norm(v))
            if dist > 0.5 * step:
                up, side = sphere.tangent_frame(pitch, yaw)
                d = v / dist * min(1.0, dist / step)
                a[3], a[4] = float(d @ up), float(d @ side)
                break
            self._k += 1
        return a


class _Replay:
    """Plays a recorded action sequence, then zeros."""

    def __init__(self, actions: list[np.ndarray]) -> None:
        self.actions = actions
        self._t = 0

    def reset(self, info: dict[str, Any] | None = None) -> None:
        self._t = 0

    def __call__(self, obs: dict, info: dict[str, Any]) -> np.ndarray:
        self._t += 1
        if self._t <= len(self.actions):
            return self.actions[self._t - 1]
        return np.zeros(5, dtype=np.float32)


def _run(env, policy: Any, seed: int, record: list | None = None) -> dict[str, Any]:
    """One episode through the package's episode runner
    (:func:`davs.experiments.evaluate.run_episode`); ``record`` collects the actions."""
    cfg = env.unwrapped.config
    agent = Agent(type(policy).__name__, env.unwrapped.ENV_ID, cfg, None, policy, policy.reset)

    def on_step(obs: dict, info: dict, action: np.ndarray | None) -> None:
        if record is not None and action is not None:
            record.append(np.array(action, dtype=np.float32))

    ep = run_episode(agent, env, seed, on_step=on_step)
    return {"success": ep.success, "length": ep.length, "sim_failure": ep.sim_failure}


def _drive_ee(env, target_world: np.ndarray, hold: int = HOLD_ACTIONS) -> tuple[int, str | None]:
    """Drive the EE at full speed to ``target_world`` (3,), camera still, then hold.

    Returns ``(actions until arrival, sim_failure)``.
    """
    u = env.unwrapped
    speed = u.config.ee_max_speed * u.scene.params.time_step * u.scene.params.substeps
    arrived = None
    for k in range(_MAX_MOVE_ACTIONS + hold):
        err = target_world - u.scene.ee_world()
        if arrived is None and float(np.max(np.abs(err))) < 0.02:
            arrived = k
        if arrived is not None and k >= arrived + hold:
            break
        a = np.zeros(5, dtype=np.float32)
        a[:3] = np.clip(err / speed, -1.0, 1.0)
        _, _, term, trunc, info = env.step(a)
        if info.get("sim_failure"):
            return k + 1, info["sim_failure"]
        if term or trunc:  # success ends the episode: the grid is measured where it stands
            break
    return (arrived if arrived is not None else _MAX_MOVE_ACTIONS), None


def _grid(env, grid: list[tuple[float, float]]) -> list[dict[str, Any]]:
    return [env.unwrapped.view_from(p, y) for p, y in grid]


def _open_with_oracle(env, oracle: OraclePolicy, seed: int) -> str | None:
    """Reset scene ``seed`` and run the oracle's EE (camera still) until it has opened and
    held :data:`HOLD_ACTIONS` actions; returns a sim failure or None."""
    obs, info = env.reset(seed=seed)
    oracle.reset(info)
    held = 0
    for _ in range(_MAX_MOVE_ACTIONS + HOLD_ACTIONS):
        a = oracle(obs, info)
        a[3:] = 0.0
        obs, _, term, trunc, info = env.step(a)
        if info.get("sim_failure"):
            return info["sim_failure"]
        if oracle.opened:
            held += 1
        if held >= HOLD_ACTIONS or term or trunc:
            break
    return None


def probe_task(env_id: str, episodes: int = 20, seed: int = 0,
               env_kwargs: dict[str, Any] | None = None,
               on_progress: Callable[[str], None] | None = None) -> ProbeResult:
    """Measure T1-T6 (module docstring) on ``env_id``.

    Args:
        env_id: a registered env id.
        episodes: scenes per property (seeds ``seed ..``).
        seed: the first scene seed.
        env_kwargs: ``gym.make`` keywords (e.g. ``dynamics="new"``); births are set by the
            probe.
        on_progress: called with a short message after each property.

    Raises:
        ValueError: bad arguments (unknown env id, episodes < 1, seed < 0, bad kwargs).
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    kwargs = {k: v for k, v in (env_kwargs or {}).items()
              if k not in ("camera_birth", "ee_birth")}
    cfg = CubeBagConfig.for_env(env_id, **kwargs)  # ValueError on bad ids/kwargs
    t_start = time.perf_counter()
    scenes = list(range(seed, seed + episodes))
    grid = camera_grid(cfg)
    thr = cfg.success_cube_fraction * cfg.image_size ** 2
    step_rad = math.radians(cfg.camera_max_step_deg)
    failures = 0
    per: dict[str, list[Any]] = {}

    def progress(msg: str) -> None:
        log.info(msg)
        if on_progress is not None:
            on_progress(msg)

    def oracle() -> OraclePolicy:
        return make_scripted("oracle", obstacle=cfg.obstacle, task_version=cfg.task_version)

    env = gym.make(env_id, camera_birth="fixed", ee_birth="fixed", **kwargs)
    try:
        # T1
        t1 = []
        for s in scenes:
            env.reset(seed=s)
            t1.append(max(v["cube_pixels"] for v in _grid(env, grid)))
        per["t1_max_cube_pixels"] = t1
        progress(f"T1: most cube pixels at rest {max(t1)} (threshold {thr:.0f})")

        # T2
        t2, t2_actions = [], []
        u = env.unwrapped
        for s in scenes:
            best = 0
            for d in probe_directions():
                _, info = env.reset(seed=s)
                rest = info["ee_rest_world"] + np.asarray(cfg.ee_fixed_offset)
                target = np.clip(rest + T2_DISTANCE * d, u.scene.ee_low, u.scene.ee_high)
                n, fail = _drive_ee(env, target)
                if fail:
                    failures += 1
                    continue
                t2_actions.append(n)
                best = max(best, max(v["cube_pixels"] for v in _grid(env, grid)))
            t2.append(best)
        per["t2_max_cube_pixels"] = t2
        progress(f"T2: most cube pixels after {T2_DISTANCE}-unit moves {max(t2)}")

        # T3 and T4
        birth = sphere.unit_from_pitch_yaw(*np.radians(cfg.camera_fixed_deg))
        t3, t4 = [], []
        for s in scenes:
            fail = _open_with_oracle(env, oracle(), s)
            if fail:
                failures += 1
                continue
            views = _grid(env, grid)
            ring_ok = [v for v in views if v["ring_fraction"] >= cfg.success_ring_fraction]
            t3.append(max((v["cube_pixels"] for v in ring_ok), default=0))
            dists = [sphere.distance(birth, sphere.unit_from_pitch_yaw(
                math.radians(v["pitch_deg"]), math.radians(v["yaw_deg"]))) for v in views
                if v["success"]]
            t4.append(math.ceil(min(dists) / step_rad - 1e-9) if dists else -1)
        per["t3_best_cube_pixels"] = t3
        per["t4_camera_actions"] = t4
        progress(f"T3: median best cube pixels when open {np.median(t3) if t3 else 0:.0f}; "
                 f"T4: nearest success {min((x for x in t4 if x >= 0), default=-1)} actions")

        # T5
        n_yaw = 7
        rates = {}
        policies: dict[str, Callable[[], Any]] = {
            "camera_only": lambda: _CameraSweep(grid, n_yaw),
            "actor_only": lambda: dataclasses.replace(oracle(), move_camera=False),
            "oracle": oracle,
            "random": lambda: RandomPolicy(seed=seed),
        }
        for name, make in policies.items():
            pol = make()
            runs = [_run(env, pol, s) for s in scenes]
            failures += sum(r["sim_failure"] is not None for r in runs)
            rates[name] = float(np.mean([r["success"] for r in runs]))
            per[f"t5_{name}_lengths"] = [r["length"] for r in runs]
        progress("T5: success " + ", ".join(f"{k} {v:.2f}" for k, v in rates.items()))

        # T6: record on scene `seed` with fixed births, replay with random births.
        actions: list[np.ndarray] = []
        _run(env, oracle(), seed, record=actions)
    finally:
        env.close()

    rand_env = gym.make(env_id, camera_birth="random", ee_birth="random", **kwargs)
    try:
        replay = _Replay(actions)
        runs = [_run(rand_env, replay, s) for s in scenes]
        failures += sum(r["sim_failure"] is not None for r in runs)
        t6 = float(np.mean([r["success"] for r in runs]))
        best_dirs = []
        for s in scenes:
            if _open_with_oracle(rand_env, oracle(), s):
                failures += 1
                continue
            views = _grid(rand_env, grid)
            v = max(views, key=lambda v: v["cube_pixels"])
            if v["cube_pixels"] > 0:
                best_dirs.append(sphere.unit_from_pitch_yaw(math.radians(v["pitch_deg"]),
                                                            math.radians(v["yaw_deg"])))
        spread = 0.0
        if best_dirs:
            dirs = np.array(best_dirs)
            mean = dirs.mean(axis=0)
            mean /= np.linalg.norm(mean)
            spread = math.degrees(math.sqrt(np.mean([sphere.distance(mean, d) ** 2
                                                     for d in dirs])))
        per["t6_best_pose_count"] = [len(best_dirs)]
        progress(f"T6: blind replay success {t6:.2f}; best-pose spread {spread:.1f} deg")
    finally:
        rand_env.close()

    return ProbeResult(
        env_id=env_id,
        episodes=episodes,
        seed=seed,
        threshold_pixels=float(thr),
        camera_max_step_deg=float(cfg.camera_max_step_deg),
        t1_max_cube_over_threshold=float(max(t1) / thr),
        t2_max_cube_over_threshold=float(max(t2, default=0) / thr),
        t2_min_actions=int(min(t2_actions, default=0)),
        t3_median_best_over_threshold=float(np.median(t3) / thr) if t3 else 0.0,
        t4_min_camera_actions=int(min((x for x in t4 if x >= 0), default=-1)),
        t5_camera_only_success=rates["camera_only"],
        t5_actor_only_success=rates["actor_only"],
        t5_oracle_success=rates["oracle"],
        t5_random_success=rates["random"],
        t6_blind_replay_success=t6,
        t6_best_pose_spread_deg=float(spread),
        sim_failures=int(failures),
        seconds=float(time.perf_counter() - t_start),
        per_scene=per,
    )


@dataclass(frozen=True)
class StabilityResult:
    """What :func:`stability_check` measured."""

    env_id: str
    episodes: int
    seed: int
    actions: int
    sim_failures: dict[str, int]
    failures: list[str]
    steps: int
    seconds: float

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        d["sim_failures_total"] = sum(self.sim_failures.values())
        d["steps_per_s"] = self.steps / self.seconds if self.seconds > 0 else 0.0
        return d


def stability_check(env_id: str, episodes: int = 20, seed: int = 0, actions: int = 200,
                    env_kwargs: dict[str, Any] | None = None) -> StabilityResult:
    """Random full-speed actions (every component -1 or +1, drawn from ``seed``) on scenes
    ``seed ..`` in each of the four birth modes; counts simulation failures.

    An episode that ends early (success) is followed by the next scene; each scene gets at
    most ``actions`` actions.
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    kwargs = {k: v for k, v in (env_kwargs or {}).items()
              if k not in ("camera_birth", "ee_birth", "max_steps")}
    CubeBagConfig.for_env(env_id, **kwargs)  # ValueError on bad ids/kwargs
    rng = np.random.default_rng(seed)
    fails: dict[str, int] = {}
    why: list[str] = []
    steps = 0
    t0 = time.perf_counter()
    for cam in ("fixed", "random"):
        for ee in ("fixed", "random"):
            env = gym.make(env_id, camera_birth=cam, ee_birth=ee, max_steps=actions, **kwargs)
            n = 0
            try:
                for s in range(seed, seed + episodes):
                    env.reset(seed=s)
                    for _ in range(actions):
                        a = rng.choice([-1.0, 1.0], size=5).astype(np.float32)
                        _, _, term, trunc, info = env.step(a)
                        steps += 1
                        if info.get("sim_failure"):
                            n += 1
                            why.append(f"{cam}/{ee} seed {s}: {info['sim_failure']}")
                        if term or trunc:
                            break
            finally:
                env.close()
            fails[f"{cam}_camera_{ee}_ee"] = n
    return StabilityResult(env_id, episodes, seed, actions, fails, why, steps,
                           time.perf_counter() - t0)
