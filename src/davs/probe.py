"""Measure a bag task's structure: T1-T6 of task v1 and L1-L4 of task v3 (``davs probe-task``).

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

The properties L1-L4 of task v3 (issue 19) measure whether Eq. 6's shaping is a ladder.
``Phi`` is the potential whose differences the shaping pays
(:func:`davs.envs.reward.potential`, read here by :func:`phi_from_info` and
:func:`phi_from_view`); rises, plateaus, first rise and drawdown are those of
:mod:`davs.ladder`, with ``delta = 1 %`` of ``shaping_rigid + shaping_ring``
(``ladder_delta``). A trace holds Phi at its start, then after each action, and ends
*before* its end event (success, opened), which closes the last plateau as a rise would;
the end event's state only confirms a rise on the action before it (:mod:`davs.ladder`).
``per_scene``'s ``l2_phi`` and ``l3_phi`` keep that state as their last value.

* **L1, the ring condition is not met at birth:** from T1's resets (EE at its fixed birth,
  the rest pose), the rim fraction seen from the fixed camera birth over
  ``success_ring_fraction``, most over the scenes (``l1_birth_ring_over_threshold``; v3
  asks <= 0.5), and the most rim fraction over the grid, over the same threshold
  (``l1_max_ring_at_rest_over_threshold``).
* **L2, a ladder for both arms together:** Phi along T5's oracle episodes (fixed births),
  the successful ones, from the reset to the action before success (the success step is
  out: its state is the end event). The median and max over episodes of the longest
  plateau (``l2_median_longest_plateau``, ``l2_max_longest_plateau``; v3: <= 8, <= 15),
  the latest first rise (``l2_max_first_rise``; <= 5) and the largest drawdown
  (``l2_max_drawdown``; <= 0.5).
* **L3, a ladder for the actor alone:** per scene, the camera flies at full step to the
  oracle's look pose (``look_pitch_yaw_deg``, camera-only actions, the EE held at rest),
  then the oracle's EE opens the bag with the camera held there; Phi is read at that pose
  (``info``) from the camera's arrival to the action before the oracle counts the bag as
  opened (``OraclePolicy.opened``), or before success if that comes first. Scenes that do
  neither within :data:`_MAX_MOVE_ACTIONS` actions are left out. The same four numbers with
  the prefix ``l3_``.
* **L4, no gradient away from opening:** the EE driven to :data:`L4_DISTANCE` units from
  its rest pose in each of T2's 14 directions and held :data:`HOLD_ACTIONS` actions (as
  T2, one reset per direction); per direction the highest Phi over the grid; the rest
  pose's from T1's grid right after the reset (the laid-cube reset of v2 on starts at
  rest, so it gets no hold). The *opening direction* runs from the rest pose to the oracle's EE
  at success in that scene's T5 episode, or, where that episode fails, to the oracle's
  opening target (``ee_rest_world + open_offset``). The scene passes when the best
  direction lies within 60 deg of it and beats the rest pose and every direction outside
  that cone by ``>= 2 delta`` (:func:`davs.ladder.direction_verdict`; a tie fails); a scene
  with a simulation failure in any direction fails. The fraction of scenes that pass
  (``l4_fraction_towards_opening``; v3: >= 0.8) and the median margin, the best Phi
  inside the cone minus the highest of the rest pose's and those outside
  (``l4_median_margin``, over the scenes without a simulation failure).

``per_scene`` holds each property's values per scene (None where a scene is left out),
the traces and rises of L2 and L3, L4's per-direction Phi, opening directions and margins,
and ``phase_seconds``, the wall time of each part.

Where a property has no scene to measure (no successful oracle episode, every L3 scene
left out) its numbers are None (JSON null).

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
from davs.envs.reward import Visibility, potential
from davs.experiments.evaluate import Agent, run_episode
from davs.geometry import sphere
from davs.ladder import Ladder, direction_verdict, ladder, ladder_delta
from davs.methods.scripted import OraclePolicy, RandomPolicy, make_scripted

__all__ = ["HOLD_ACTIONS", "L4_DISTANCE", "ProbeResult", "StabilityResult", "T2_DISTANCE",
           "camera_grid", "opening_direction", "phi_from_info", "phi_from_view",
           "probe_directions", "probe_task", "stability_check"]

log = logging.getLogger(__name__)

#: T2: how far the EE is moved from its rest pose (units)
T2_DISTANCE = 0.45
#: T2 and T3: actions the EE is held at its target before the grid is measured. The cloth
#: takes 20-60 actions to settle once the flap is lifted (measured: on CubeBagClean-v1 the
#: grid poses that succeed grew from 0 to 6-8 between 5 and 60 actions of hold), so a short
#: hold would measure a bag in motion.
HOLD_ACTIONS = 40
#: L4: how far the EE is moved from its rest pose (units)
L4_DISTANCE = 0.3
#: the largest number of actions a T2/T3/L4 move may take before it counts as arrived (also
#: L3's limit for the camera's flight and for the opening)
_MAX_MOVE_ACTIONS = 120


def _phi(config: CubeBagConfig, cube_fraction: float, ring_visible: int, ring_total: int,
         camera_world: np.ndarray, cube_world: np.ndarray) -> float:
    d = float(np.linalg.norm(np.asarray(camera_world) - np.asarray(cube_world)))
    vis = Visibility(float(cube_fraction), int(ring_visible), int(ring_total), d)
    return potential(vis, radius=config.sphere_radius,
                     cube_threshold=config.success_cube_fraction,
                     shaping_rigid=config.shaping_rigid, shaping_ring=config.shaping_ring)


def phi_from_info(info: dict[str, Any], config: CubeBagConfig) -> float:
    """Phi (:func:`davs.envs.reward.potential`) of an env ``info`` dict (after a reset or a
    step): the potential whose difference the step's ``rigid + ring`` terms paid.

    Args:
        info: the env's ``info`` (``cube_fraction``, ``ring_visible``,
            ``ring_visible_mask``, ``camera_world``, ``cube_world``).
        config: the env's config (radius, success threshold, shaping scales).
    """
    return _phi(config, info["cube_fraction"], info["ring_visible"],
                len(info["ring_visible_mask"]), info["camera_world"], info["cube_world"])


def phi_from_view(view: dict[str, Any], cube_world: np.ndarray, ring_total: int,
                  config: CubeBagConfig) -> float:
    """Phi of a :meth:`~davs.envs.cube_bag.CubeBagEnv.view_from` dict.

    Args:
        view: ``view_from``'s dict (``cube_fraction``, ``ring_visible``, ``camera_world``).
        cube_world: ``(3,)`` the cube's centre at that state (``env.unwrapped.scene
            .cube_world()``), for the camera-cube distance.
        ring_total: the rim's vertex count ``N`` (``len(env.unwrapped.scene.mesh.rim)``).
        config: the env's config.
    """
    return _phi(config, view["cube_fraction"], view["ring_visible"], ring_total,
                view["camera_world"], cube_world)


def _views_phi(env, views: list[dict[str, Any]]) -> list[float]:
    """Phi of each of ``views``, taken at the env's current state."""
    u = env.unwrapped
    cube, n = u.scene.cube_world(), len(u.scene.mesh.rim)
    return [phi_from_view(v, cube, n, u.config) for v in views]


def opening_direction(oracle: OraclePolicy, rest_world: np.ndarray, ee_rest_world: np.ndarray,
                      ee_at_success: np.ndarray | None) -> np.ndarray:
    """L4's opening direction (not normalised): from the rest pose ``rest_world`` (the
    origin of the 14 directions) to the oracle's EE at success, or, without success
    (``ee_at_success`` None), to its opening target ``ee_rest_world + open_offset``. A v0
    oracle has no target: its constant opening velocity's direction."""
    if ee_at_success is not None:
        return np.asarray(ee_at_success, dtype=float) - np.asarray(rest_world, dtype=float)
    if oracle.open_offset is None:
        return np.asarray(oracle.open_velocity, dtype=float)
    target = np.asarray(ee_rest_world, dtype=float) + np.asarray(oracle.open_offset)
    return target - np.asarray(rest_world, dtype=float)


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
    ladder_delta: float
    l1_birth_ring_over_threshold: float
    l1_max_ring_at_rest_over_threshold: float
    l2_median_longest_plateau: float | None
    l2_max_longest_plateau: int | None
    l2_max_first_rise: int | None
    l2_max_drawdown: float | None
    l3_median_longest_plateau: float | None
    l3_max_longest_plateau: int | None
    l3_max_first_rise: int | None
    l3_max_drawdown: float | None
    l4_fraction_towards_opening: float | None
    l4_median_margin: float | None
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


def _run(env, policy: Any, seed: int, record: list | None = None,
         phi: list | None = None) -> dict[str, Any]:
    """One episode through the package's episode runner
    (:func:`davs.experiments.evaluate.run_episode`); ``record`` collects the actions,
    ``phi`` Phi after the reset and after each action. The result's ``ee_world`` and
    ``ee_rest_world`` are the last ``info``'s."""
    cfg = env.unwrapped.config
    agent = Agent(type(policy).__name__, env.unwrapped.ENV_ID, cfg, None, policy, policy.reset)
    last: dict[str, Any] = {}

    def on_step(obs: dict, info: dict, action: np.ndarray | None) -> None:
        if record is not None and action is not None:
            record.append(np.array(action, dtype=np.float32))
        if phi is not None:
            phi.append(phi_from_info(info, cfg))
        last["info"] = info

    ep = run_episode(agent, env, seed, on_step=on_step)
    return {"success": ep.success, "length": ep.length, "sim_failure": ep.sim_failure,
            "ee_world": np.array(last["info"]["ee_world"], dtype=float),
            "ee_rest_world": np.array(last["info"]["ee_rest_world"], dtype=float)}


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


def _actor_ladder(env, oracle: OraclePolicy, seed: int) -> tuple[list[float] | None, str, int]:
    """L3 on scene ``seed``: fly the camera to the oracle's look pose (camera-only actions,
    the EE held), then run the oracle's EE with the camera held there.

    Returns:
        ``(trace, end, flight)``: Phi from the camera's arrival to the end event's state
        (the last value; None when the scene is left out); the end, ``"opened"`` (the oracle
        counts the bag as opened), ``"success"`` (success first), or why the scene is left
        out (``"sim_failure"``, ``"not_arrived"``, ``"ended"``, ``"not_opened"``); and the
        flight's camera actions.
    """
    cfg = env.unwrapped.config
    obs, info = env.reset(seed=seed)
    fly = _CameraSweep([tuple(float(x) for x in oracle.look_pitch_yaw_deg)], 1)
    flight = 0
    while True:
        a = fly(obs, info)
        if fly._k >= 1:  # within half a step of the look pose
            break
        if flight >= _MAX_MOVE_ACTIONS:
            return None, "not_arrived", flight
        obs, _, term, trunc, info = env.step(a)
        flight += 1
        if info.get("sim_failure"):
            return None, "sim_failure", flight
        if term or trunc:
            return None, "ended", flight
    actor = dataclasses.replace(oracle, move_camera=False)
    actor.reset(info)
    trace = [phi_from_info(info, cfg)]
    for _ in range(_MAX_MOVE_ACTIONS):
        a = actor(obs, info)  # reads the last state: `opened` now describes it
        if actor.opened:
            # L3: "until the oracle counts the bag as opened": that state is the end event.
            return (trace if len(trace) > 1 else None), "opened", flight
        obs, _, term, trunc, info = env.step(a)
        if info.get("sim_failure"):
            return None, "sim_failure", flight
        trace.append(phi_from_info(info, cfg))
        if term:  # success before the oracle counts the bag as opened: it ends the trace
            return trace, "success", flight
        if trunc:
            return None, "ended", flight
    return None, "not_opened", flight


def _ladder_summary(ladders: list[Ladder]) -> tuple[float | None, int | None, int | None,
                                                    float | None]:
    """``(median longest plateau, max longest plateau, max first rise, max drawdown)``."""
    if not ladders:
        return None, None, None, None
    longest = [lad.longest_plateau for lad in ladders]
    return (float(np.median(longest)), int(max(longest)),
            int(max(lad.first_rise for lad in ladders)),
            float(max(lad.drawdown for lad in ladders)))


def _ladder_per_scene(per: dict[str, list[Any]], prefix: str,
                      traces: list[list[float] | None], delta: float) -> list[Ladder]:
    """Fill ``per`` with each scene's trace and measures (None where left out). Each trace
    ends with the end event's state, which only confirms a rise at the action before it
    (:func:`davs.ladder.ladder`'s ``after``)."""
    lads = [ladder(t[:-1], delta, after=t[-1]) if t and len(t) > 1 else None
            for t in traces]
    per[f"{prefix}_phi"] = [None if t is None else [round(float(x), 5) for x in t]
                            for t in traces]
    per[f"{prefix}_rises"] = [None if lad is None else list(lad.rises) for lad in lads]
    per[f"{prefix}_longest_plateau"] = [None if lad is None else lad.longest_plateau
                                        for lad in lads]
    per[f"{prefix}_first_rise"] = [None if lad is None else lad.first_rise for lad in lads]
    per[f"{prefix}_drawdown"] = [None if lad is None else lad.drawdown for lad in lads]
    return [lad for lad in lads if lad is not None]


def probe_task(env_id: str, episodes: int = 20, seed: int = 0,
               env_kwargs: dict[str, Any] | None = None,
               on_progress: Callable[[str], None] | None = None) -> ProbeResult:
    """Measure T1-T6 and L1-L4 (module docstring) on ``env_id``.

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

    delta = ladder_delta(cfg.shaping_rigid, cfg.shaping_ring)
    dirs = probe_directions()
    phases: list[list[Any]] = []
    t_phase = [time.perf_counter()]

    def phase(name: str) -> None:
        now = time.perf_counter()
        phases.append([name, round(now - t_phase[0], 1)])
        t_phase[0] = now

    env = gym.make(env_id, camera_birth="fixed", ee_birth="fixed", **kwargs)
    try:
        u = env.unwrapped
        # T1, with L1 and L4's rest pose on the same resets (the EE at its fixed birth).
        t1, l1_birth, l1_grid, l4_rest = [], [], [], []
        for s in scenes:
            _, info = env.reset(seed=s)
            views = _grid(env, grid)
            t1.append(max(v["cube_pixels"] for v in views))
            l1_birth.append(float(info["ring_fraction"]))
            l1_grid.append(max(float(v["ring_fraction"]) for v in views))
            l4_rest.append(max(_views_phi(env, views)))
        per["t1_max_cube_pixels"] = t1
        per["l1_birth_ring_fraction"] = l1_birth
        per["l1_max_ring_fraction_at_rest"] = l1_grid
        per["l4_rest_phi"] = l4_rest
        phase("T1, L1")
        progress(f"T1: most cube pixels at rest {max(t1)} (threshold {thr:.0f}); "
                 f"L1: rim fraction at birth up to {max(l1_birth):.2f}, over the grid up to "
                 f"{max(l1_grid):.2f} (threshold {cfg.success_ring_fraction:.2f})")

        # T2
        t2, t2_actions = [], []
        for s in scenes:
            best = 0
            for d in dirs:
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
        phase("T2")
        progress(f"T2: most cube pixels after {T2_DISTANCE}-unit moves {max(t2)}")

        # L4: T2's moves to L4_DISTANCE, one reset per direction as in T2 (a shared reset
        # would change T2's path); the highest Phi over the grid per direction.
        l4_best: list[list[float] | None] = []
        l4_origin: list[np.ndarray] = []
        for s in scenes:
            vals: list[float] | None = []
            for d in dirs:
                _, info = env.reset(seed=s)
                rest = info["ee_rest_world"] + np.asarray(cfg.ee_fixed_offset)
                target = np.clip(rest + L4_DISTANCE * d, u.scene.ee_low, u.scene.ee_high)
                _, fail = _drive_ee(env, target)
                if fail:  # the scene fails L4: a missing direction could be the best one
                    failures += 1
                    vals = None
                    break
                vals.append(max(_views_phi(env, _grid(env, grid))))
            l4_best.append(vals)
            l4_origin.append(rest)
        per["l4_best_phi"] = l4_best
        phase("L4 moves")
        top = [max(v) - r for v, r in zip(l4_best, l4_rest, strict=True) if v is not None]
        progress(f"L4: best direction minus rest, median {np.median(top) if top else 0:.2f}")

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
        phase("T3, T4")
        progress(f"T3: median best cube pixels when open {np.median(t3) if t3 else 0:.0f}; "
                 f"T4: nearest success {min((x for x in t4 if x >= 0), default=-1)} actions")

        # L3
        l3_traces, l3_end, l3_flight = [], [], []
        for s in scenes:
            trace, end, flight = _actor_ladder(env, oracle(), s)
            failures += end == "sim_failure"
            l3_traces.append(trace)
            l3_end.append(end)
            l3_flight.append(flight)
        per["l3_end"] = l3_end
        per["l3_camera_actions"] = l3_flight
        l3 = _ladder_per_scene(per, "l3", l3_traces, delta)
        l3_sum = _ladder_summary(l3)
        phase("L3")
        progress(f"L3: {len(l3)} scenes; longest plateau median {l3_sum[0]}, max {l3_sum[1]}; "
                 f"first rise max {l3_sum[2]}; drawdown max "
                 f"{'-' if l3_sum[3] is None else f'{l3_sum[3]:.2f}'}")

        # T5, with L2 on the oracle's episodes
        n_yaw = 7
        rates = {}
        policies: dict[str, Callable[[], Any]] = {
            "camera_only": lambda: _CameraSweep(grid, n_yaw),
            "actor_only": lambda: dataclasses.replace(oracle(), move_camera=False),
            "oracle": oracle,
            "random": lambda: RandomPolicy(seed=seed),
        }
        l2_traces: list[list[float] | None] = []
        oracle_runs: list[dict[str, Any]] = []
        for name, make in policies.items():
            pol = make()
            runs = []
            for s in scenes:
                phi: list[float] | None = [] if name == "oracle" else None
                r = _run(env, pol, s, phi=phi)
                runs.append(r)
                if name == "oracle":
                    oracle_runs.append(r)
                    # L2: the successful episodes, before success (the success state is
                    # the trace's end event, kept as its last value).
                    l2_traces.append(phi[:r["length"] + 1] if r["success"] else None)
            failures += sum(r["sim_failure"] is not None for r in runs)
            rates[name] = float(np.mean([r["success"] for r in runs]))
            per[f"t5_{name}_lengths"] = [r["length"] for r in runs]
        l2 = _ladder_per_scene(per, "l2", l2_traces, delta)
        l2_sum = _ladder_summary(l2)
        phase("T5, L2")
        progress("T5: success " + ", ".join(f"{k} {v:.2f}" for k, v in rates.items()))
        progress(f"L2: {len(l2)} episodes; longest plateau median {l2_sum[0]}, max "
                 f"{l2_sum[1]}; first rise max {l2_sum[2]}; drawdown max "
                 f"{'-' if l2_sum[3] is None else f'{l2_sum[3]:.2f}'}")

        # L4's verdicts: the opening direction from each scene's T5 oracle episode.
        orc = oracle()
        verdicts = []
        per.update({k: [] for k in ("l4_opening_direction", "l4_opening_from",
                                    "l4_best_direction", "l4_best_angle_deg", "l4_margin",
                                    "l4_towards_opening")})
        for vals, rest_phi, origin, r in zip(l4_best, l4_rest, l4_origin, oracle_runs,
                                             strict=True):
            ok = r["success"]
            o = opening_direction(orc, origin, r["ee_rest_world"],
                                  r["ee_world"] if ok else None)
            per["l4_opening_direction"].append([float(x) for x in o])
            per["l4_opening_from"].append("success" if ok else "target")
            v = None if vals is None else direction_verdict(vals, rest_phi, dirs, o, delta)
            verdicts.append(v)
            per["l4_best_direction"].append(None if v is None else v.best_index)
            per["l4_best_angle_deg"].append(None if v is None else v.best_angle_deg)
            per["l4_margin"].append(None if v is None else v.margin)
            per["l4_towards_opening"].append(False if v is None else v.towards_opening)
        margins = [v.margin for v in verdicts if v is not None]
        l4_frac = float(np.mean(per["l4_towards_opening"])) if verdicts else None
        l4_margin = float(np.median(margins)) if margins else None
        progress(f"L4: towards opening in {l4_frac:.2f} of the scenes; median margin "
                 f"{'-' if l4_margin is None else f'{l4_margin:.2f}'} (2 delta = "
                 f"{2 * delta:.2f})")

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
            dirs_ = np.array(best_dirs)
            mean = dirs_.mean(axis=0)
            mean /= np.linalg.norm(mean)
            spread = math.degrees(math.sqrt(np.mean([sphere.distance(mean, d) ** 2
                                                     for d in dirs_])))
        per["t6_best_pose_count"] = [len(best_dirs)]
        phase("T6")
        progress(f"T6: blind replay success {t6:.2f}; best-pose spread {spread:.1f} deg")
    finally:
        rand_env.close()
    per["phase_seconds"] = phases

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
        ladder_delta=float(delta),
        l1_birth_ring_over_threshold=float(max(l1_birth) / cfg.success_ring_fraction),
        l1_max_ring_at_rest_over_threshold=float(max(l1_grid) / cfg.success_ring_fraction),
        l2_median_longest_plateau=l2_sum[0],
        l2_max_longest_plateau=l2_sum[1],
        l2_max_first_rise=l2_sum[2],
        l2_max_drawdown=l2_sum[3],
        l3_median_longest_plateau=l3_sum[0],
        l3_max_longest_plateau=l3_sum[1],
        l3_max_first_rise=l3_sum[2],
        l3_max_drawdown=l3_sum[3],
        l4_fraction_towards_opening=l4_frac,
        l4_median_margin=l4_margin,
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
    #: largest edge stretch ratio over every random action (any edge of the cloth)
    max_stretch_random: float = 0.0
    #: largest stretch ratio of the edges at the EE-held handle over every random action
    max_handle_stretch_random: float = 0.0
    #: the same two over the oracle's episodes from fixed births on the same scenes
    max_stretch_oracle: float = 0.0
    max_handle_stretch_oracle: float = 0.0
    #: the oracle's successes on those scenes (a stretch read from failed openings says less)
    oracle_successes: int = 0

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
    most ``actions`` actions. Then the scripted oracle runs once per scene from fixed births.
    Both phases record the largest cloth edge stretch and the largest stretch of the edges
    at the EE-held handle (task v3's speed rule: a faster physics must not stretch the
    handle more under the oracle than v2's does).
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    kwargs = {k: v for k, v in (env_kwargs or {}).items()
              if k not in ("camera_birth", "ee_birth", "max_steps")}
    cfg = CubeBagConfig.for_env(env_id, **kwargs)  # ValueError on bad ids/kwargs
    rng = np.random.default_rng(seed)
    fails: dict[str, int] = {}
    why: list[str] = []
    steps = 0
    stretch = {"random": [0.0, 0.0], "oracle": [0.0, 0.0]}  # [any edge, handle edges]

    def measure(env, phase: str) -> None:
        sc = env.unwrapped.scene
        nodes = sc.bag_nodes_world()
        m = stretch[phase]
        m[0] = max(m[0], sc.max_stretch(nodes))
        m[1] = max(m[1], sc.handle_stretch(nodes))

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
                        else:
                            measure(env, "random")
                        if term or trunc:
                            break
            finally:
                env.close()
            fails[f"{cam}_camera_{ee}_ee"] = n
    env = gym.make(env_id, camera_birth="fixed", ee_birth="fixed", **kwargs)
    successes = 0
    try:
        for s in range(seed, seed + episodes):
            oracle = make_scripted("oracle", obstacle=cfg.obstacle,
                                   task_version=cfg.task_version)
            agent = Agent("oracle", env_id, cfg, None, oracle, oracle.reset)
            ep = run_episode(agent, env, s,
                             on_step=lambda obs, info, action: measure(env, "oracle")
                             if not info.get("sim_failure") else None)
            if ep.sim_failure:
                fails["oracle_fixed_births"] = fails.get("oracle_fixed_births", 0) + 1
                why.append(f"oracle seed {s}: {ep.sim_failure}")
            successes += bool(ep.success)
    finally:
        env.close()
    return StabilityResult(env_id, episodes, seed, actions, fails, why, steps,
                           time.perf_counter() - t0,
                           max_stretch_random=stretch["random"][0],
                           max_handle_stretch_random=stretch["random"][1],
                           max_stretch_oracle=stretch["oracle"][0],
                           max_handle_stretch_oracle=stretch["oracle"][1],
                           oracle_successes=successes)
