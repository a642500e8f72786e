"""Measure a bag task's structure: T1-T6 of task v1, L1-L4 of task v3 and L5 (``davs probe-task``).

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
  ``seed`` (fixed births) are replayed blind on the scenes (zero actions once the recording
  ends) in each of the four birth cells of :data:`T6_CELLS` (``fixcam_fixee``,
  ``randcam_fixee``, ``fixcam_randee``, ``randcam_randee``, the experiment grid's names);
  the success rate per cell (``t6_blind_replay_success_by_cell``, issue 29) and, as task v1
  defined T6, the random camera / random EE cell's (``t6_blind_replay_success``). With
  random EE birth, the oracle's EE opens each bag and the grid pose with the most cube
  pixels is that scene's best pose; ``t6_best_pose_spread_deg`` is the RMS geodesic
  distance of those poses from their mean direction.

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

* **L5, no trap at the EE box's edge** (issue 29; reported, no bound): per scene, for each of
  the 8 corners of the EE box (``scene.ee_low .. ee_high``), one reset; the EE is driven from
  its rest pose to the corner in 5 equal legs, then from the corner towards the oracle's
  opening target (``ee_rest_world + open_offset``, clipped to the box) in 5 equal legs, and
  held :data:`L5_HOLD_ACTIONS` actions at each of these 10 points, where the highest Phi
  over the grid is taken (:func:`davs.ladder.corner_walks`). ``l5_max_corner_drop`` is the
  largest fall of that Phi below its value at the corner on the 5 points after it, over
  corners and scenes (0 if it never falls); ``l5_worst_corner`` where it happens
  (``{"scene", "offset"}``, the corner minus ``ee_rest_world``; None with no fall). A walk
  with a simulation failure or an ended episode is left out (``l5_end``).

Each property is its own function with its own result (summary numbers, per-scene lists,
simulation failures), runnable alone on an env with fixed births: :func:`probe_t1_l1`,
:func:`probe_t2`, :func:`probe_l4_moves`, :func:`probe_t3_t4`, :func:`probe_l3`,
:func:`probe_t5_l2`, :func:`l4_verdicts` (no simulation: T1's rest Phi, L4's moves and T5's
oracle episodes), :func:`probe_t6` and :func:`probe_l5`. :func:`probe_task` composes them;
its ``properties`` picks some (:func:`resolve_properties`: L4 brings T1, L1, T5 and L2; L1
comes with T1 and L2 with T5, which the same runs measure), the others' keys None.

``per_scene`` holds each property's values per scene (None where a scene is left out),
the traces and rises of L2 and L3, L4's per-direction Phi, opening directions and margins,
T6's per-cell successes, L5's 10 values per corner, and ``phase_seconds``, the wall time of
each part.

Where a property has no scene to measure (no successful oracle episode, every L3 scene
left out) its numbers are None (JSON null).

The probe never prints; it logs, and the CLI prints.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

import davs  # noqa: F401 - registers the envs
from davs.envs.config import BIRTH_CELLS, CubeBagConfig
from davs.envs.reward import Visibility, potential
from davs.experiments.evaluate import Agent, run_episode
from davs.geometry import sphere
from davs.ladder import (
    L5_LEGS,
    CornerWalks,
    Ladder,
    corner_walks,
    direction_verdict,
    ladder,
    ladder_delta,
)
from davs.methods.scripted import OraclePolicy, RandomPolicy, make_scripted

__all__ = ["HOLD_ACTIONS", "L4_DISTANCE", "L5_HOLD_ACTIONS", "PROPERTIES", "T2_DISTANCE",
           "T6_CELLS", "L3Result", "L4MovesResult", "L4Result", "L5Result", "ProbeResult",
           "StabilityResult", "T1L1Result", "T2Result", "T3T4Result", "T5L2Result", "T6Result",
           "camera_grid", "l4_verdicts", "opening_direction", "phi_from_info", "phi_from_view",
           "probe_directions", "probe_l3", "probe_l4_moves", "probe_l5", "probe_t1_l1",
           "probe_t2", "probe_t3_t4", "probe_t5_l2", "probe_t6", "probe_task",
           "resolve_properties", "stability_check"]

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
    """What :func:`probe_task` measured; :meth:`summary` holds the JSON keys of the CLI.

    A property not measured (``properties``) has None in each of its keys.
    """

    env_id: str
    episodes: int
    seed: int
    #: the properties measured (:data:`PROPERTIES`' names)
    properties: list[str]
    threshold_pixels: float
    camera_max_step_deg: float
    t1_max_cube_over_threshold: float | None
    t2_max_cube_over_threshold: float | None
    t2_min_actions: int | None
    t3_median_best_over_threshold: float | None
    t4_min_camera_actions: int | None
    t5_camera_only_success: float | None
    t5_actor_only_success: float | None
    t5_oracle_success: float | None
    t5_random_success: float | None
    t6_blind_replay_success: float | None
    t6_best_pose_spread_deg: float | None
    t6_blind_replay_success_by_cell: dict[str, float] | None
    ladder_delta: float
    l1_birth_ring_over_threshold: float | None
    l1_max_ring_at_rest_over_threshold: float | None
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
    l5_max_corner_drop: float | None
    l5_worst_corner: dict[str, Any] | None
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


def _drive(env, target_world: np.ndarray, hold: int) -> tuple[int, str | None, str | None]:
    """Drive the EE at full speed to ``target_world`` (3,), camera still, then hold ``hold``
    actions. Returns ``(actions until arrival, sim_failure, end)``, ``end`` ``"success"``
    or ``"truncated"`` if the episode ended first, else None."""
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
            return k + 1, info["sim_failure"], None
        if term or trunc:
            return (arrived if arrived is not None else _MAX_MOVE_ACTIONS), None, \
                "success" if term else "truncated"
    return (arrived if arrived is not None else _MAX_MOVE_ACTIONS), None, None


def _drive_ee(env, target_world: np.ndarray, hold: int = HOLD_ACTIONS) -> tuple[int, str | None]:
    """Drive the EE at full speed to ``target_world`` (3,), camera still, then hold.

    Returns ``(actions until arrival, sim_failure)``; success ends the episode, and the grid
    is measured where it stands.
    """
    n, fail, _ = _drive(env, target_world, hold)
    return n, fail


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


#: the properties :func:`probe_task` can measure, in its order of work's naming
PROPERTIES = ("t1", "t2", "t3", "t4", "t5", "t6", "l1", "l2", "l3", "l4", "l5")
#: the measuring parts; a property is measured by the part named with it
_PART_OF = {"t1": "t1_l1", "l1": "t1_l1", "t2": "t2", "l4": "l4", "t3": "t3_t4",
            "t4": "t3_t4", "l3": "l3", "t5": "t5_l2", "l2": "t5_l2", "t6": "t6", "l5": "l5"}
#: what a part needs from others: L4's verdicts take T1's rest Phi, its own moves and
#: T5's oracle episodes (the opening direction)
_NEEDS = {"l4": ("t1_l1", "l4_moves", "t5_l2")}
#: the parts in their order of work (today's order, so that a whole probe repeats v4's)
_PART_ORDER = ("t1_l1", "t2", "l4_moves", "t3_t4", "l3", "t5_l2", "l4", "t6", "l5")
#: T6's birth cells, named as the experiment grid names them: (camera_birth, ee_birth)
T6_CELLS = BIRTH_CELLS
#: L5: actions the EE is held at each point of a walk before the grid is measured
L5_HOLD_ACTIONS = 10


def resolve_properties(properties: str | Sequence[str] | None) -> tuple[str, ...]:
    """The properties to measure, with those they need, in :data:`PROPERTIES`' order.

    Args:
        properties: names of :data:`PROPERTIES` (a sequence, or one comma-separated
            string; case and spaces ignored), or None for all.

    Raises:
        ValueError: an unknown name, or none.
    """
    if properties is None:
        return PROPERTIES
    names = properties.split(",") if isinstance(properties, str) else list(properties)
    want = {str(n).strip().lower() for n in names} - {""}
    bad = sorted(want - set(PROPERTIES))
    if bad:
        raise ValueError(f"unknown properties {', '.join(bad)} (known: {', '.join(PROPERTIES)})")
    if not want:
        raise ValueError(f"no property named (known: {', '.join(PROPERTIES)})")
    parts = _parts_for(want)
    return tuple(p for p in PROPERTIES if _PART_OF[p] in parts)


def _parts_for(props: set[str]) -> set[str]:
    parts = {_PART_OF[p] for p in props}
    for p in list(parts):
        parts.update(_NEEDS.get(p, ()))
    return parts


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def _oracle(cfg: CubeBagConfig) -> OraclePolicy:
    return make_scripted("oracle", obstacle=cfg.obstacle, task_version=cfg.task_version)


def _threshold(cfg: CubeBagConfig) -> float:
    return cfg.success_cube_fraction * cfg.image_size ** 2


def _grid_of(env, grid: list[tuple[float, float]] | None) -> list[tuple[float, float]]:
    return camera_grid(env.unwrapped.config) if grid is None else grid


def _check_fixed(env, what: str) -> None:
    cfg = env.unwrapped.config
    if cfg.camera_birth != "fixed" or cfg.ee_birth != "fixed":
        raise ValueError(f"{what} needs an env with fixed births, got camera_birth="
                         f"{cfg.camera_birth!r}, ee_birth={cfg.ee_birth!r}")


@dataclass(frozen=True)
class _Part:
    """A property's result: its summary numbers (the :class:`ProbeResult` keys in
    ``SUMMARY``), its per-scene lists (``per_scene``, :class:`ProbeResult`'s keys) and its
    simulation failures."""

    SUMMARY: ClassVar[tuple[str, ...]] = ()

    def summary(self) -> dict[str, Any]:
        """The :class:`ProbeResult` summary keys this part measures."""
        return {k: getattr(self, k) for k in self.SUMMARY}

    def message(self) -> str:
        """One line for the progress report."""
        raise NotImplementedError


@dataclass(frozen=True)
class T1L1Result(_Part):
    """T1 and L1 (and L4's rest-pose Phi), from the same resets (:func:`probe_t1_l1`)."""

    SUMMARY: ClassVar[tuple[str, ...]] = (
        "t1_max_cube_over_threshold", "l1_birth_ring_over_threshold",
        "l1_max_ring_at_rest_over_threshold")
    t1_max_cube_over_threshold: float
    l1_birth_ring_over_threshold: float
    l1_max_ring_at_rest_over_threshold: float
    #: per scene, the highest Phi over the grid at rest (L4's rest pose)
    rest_phi: list[float]
    threshold_pixels: float
    ring_threshold: float
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        p = self.per_scene
        return (f"T1: most cube pixels at rest {max(p['t1_max_cube_pixels'])} (threshold "
                f"{self.threshold_pixels:.0f}); L1: rim fraction at birth up to "
                f"{max(p['l1_birth_ring_fraction']):.2f}, over the grid up to "
                f"{max(p['l1_max_ring_fraction_at_rest']):.2f} (threshold "
                f"{self.ring_threshold:.2f})")


def probe_t1_l1(env, scenes: Sequence[int], grid: list[tuple[float, float]] | None = None
                ) -> T1L1Result:
    """T1 and L1 (module docstring) on ``scenes``; ``env`` has fixed births."""
    _check_fixed(env, "T1/L1")
    cfg = env.unwrapped.config
    grid = _grid_of(env, grid)
    t1, l1_birth, l1_grid, rest = [], [], [], []
    for s in scenes:
        _, info = env.reset(seed=s)
        views = _grid(env, grid)
        t1.append(max(v["cube_pixels"] for v in views))
        l1_birth.append(float(info["ring_fraction"]))
        l1_grid.append(max(float(v["ring_fraction"]) for v in views))
        rest.append(max(_views_phi(env, views)))
    thr = _threshold(cfg)
    ring = cfg.success_ring_fraction
    return T1L1Result(
        t1_max_cube_over_threshold=float(max(t1) / thr),
        l1_birth_ring_over_threshold=float(max(l1_birth) / ring),
        l1_max_ring_at_rest_over_threshold=float(max(l1_grid) / ring),
        rest_phi=rest, threshold_pixels=float(thr), ring_threshold=float(ring),
        per_scene={"t1_max_cube_pixels": t1, "l1_birth_ring_fraction": l1_birth,
                   "l1_max_ring_fraction_at_rest": l1_grid, "l4_rest_phi": rest})


@dataclass(frozen=True)
class T2Result(_Part):
    """T2 (:func:`probe_t2`)."""

    SUMMARY: ClassVar[tuple[str, ...]] = ("t2_max_cube_over_threshold", "t2_min_actions")
    t2_max_cube_over_threshold: float
    t2_min_actions: int
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        return (f"T2: most cube pixels after {T2_DISTANCE}-unit moves "
                f"{max(self.per_scene['t2_max_cube_pixels'])}")


def probe_t2(env, scenes: Sequence[int], grid: list[tuple[float, float]] | None = None
             ) -> T2Result:
    """T2 (module docstring) on ``scenes``; ``env`` has fixed births."""
    _check_fixed(env, "T2")
    u = env.unwrapped
    grid = _grid_of(env, grid)
    t2, t2_actions, failures = [], [], 0
    for s in scenes:
        best = 0
        for d in probe_directions():
            _, info = env.reset(seed=s)
            rest = info["ee_rest_world"] + np.asarray(u.config.ee_fixed_offset)
            target = np.clip(rest + T2_DISTANCE * d, u.scene.ee_low, u.scene.ee_high)
            n, fail = _drive_ee(env, target)
            if fail:
                failures += 1
                continue
            t2_actions.append(n)
            best = max(best, max(v["cube_pixels"] for v in _grid(env, grid)))
        t2.append(best)
    return T2Result(float(max(t2, default=0) / _threshold(u.config)),
                    int(min(t2_actions, default=0)), {"t2_max_cube_pixels": t2}, failures)


@dataclass(frozen=True)
class L4MovesResult(_Part):
    """L4's moves (:func:`probe_l4_moves`); no summary of their own (see :class:`L4Result`)."""

    #: per scene, the highest Phi over the grid in each of the 14 directions (None: a
    #: simulation failure in a direction)
    best_phi: list[list[float] | None]
    #: per scene, the moves' origin (the EE's fixed birth), world frame
    origins: list[np.ndarray]
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        return f"L4 moves: {sum(v is not None for v in self.best_phi)} scenes"


def probe_l4_moves(env, scenes: Sequence[int], grid: list[tuple[float, float]] | None = None
                   ) -> L4MovesResult:
    """L4's moves (module docstring) on ``scenes``; ``env`` has fixed births."""
    _check_fixed(env, "L4")
    u = env.unwrapped
    grid = _grid_of(env, grid)
    best: list[list[float] | None] = []
    origins: list[np.ndarray] = []
    failures = 0
    for s in scenes:
        # one reset per direction as in T2 (a shared reset would change T2's path)
        vals: list[float] | None = []
        for d in probe_directions():
            _, info = env.reset(seed=s)
            rest = info["ee_rest_world"] + np.asarray(u.config.ee_fixed_offset)
            target = np.clip(rest + L4_DISTANCE * d, u.scene.ee_low, u.scene.ee_high)
            _, fail = _drive_ee(env, target)
            if fail:  # the scene fails L4: a missing direction could be the best one
                failures += 1
                vals = None
                break
            vals.append(max(_views_phi(env, _grid(env, grid))))
        best.append(vals)
        origins.append(rest)
    return L4MovesResult(best, origins, {"l4_best_phi": best}, failures)


@dataclass(frozen=True)
class T3T4Result(_Part):
    """T3 and T4, on the same opened bags (:func:`probe_t3_t4`)."""

    SUMMARY: ClassVar[tuple[str, ...]] = ("t3_median_best_over_threshold",
                                          "t4_min_camera_actions")
    t3_median_best_over_threshold: float
    t4_min_camera_actions: int
    threshold_pixels: float
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        return (f"T3: median best cube pixels when open "
                f"{self.t3_median_best_over_threshold * self.threshold_pixels:.0f}; "
                f"T4: nearest success {self.t4_min_camera_actions} actions")


def probe_t3_t4(env, scenes: Sequence[int], grid: list[tuple[float, float]] | None = None
                ) -> T3T4Result:
    """T3 and T4 (module docstring) on ``scenes``; ``env`` has fixed births."""
    _check_fixed(env, "T3/T4")
    cfg = env.unwrapped.config
    grid = _grid_of(env, grid)
    birth = sphere.unit_from_pitch_yaw(*np.radians(cfg.camera_fixed_deg))
    step_rad = math.radians(cfg.camera_max_step_deg)
    t3, t4, failures = [], [], 0
    for s in scenes:
        if _open_with_oracle(env, _oracle(cfg), s):
            failures += 1
            continue
        views = _grid(env, grid)
        ring_ok = [v for v in views if v["ring_fraction"] >= cfg.success_ring_fraction]
        t3.append(max((v["cube_pixels"] for v in ring_ok), default=0))
        dists = [sphere.distance(birth, sphere.unit_from_pitch_yaw(
            math.radians(v["pitch_deg"]), math.radians(v["yaw_deg"]))) for v in views
            if v["success"]]
        t4.append(math.ceil(min(dists) / step_rad - 1e-9) if dists else -1)
    thr = _threshold(cfg)
    return T3T4Result(float(np.median(t3) / thr) if t3 else 0.0,
                      int(min((x for x in t4 if x >= 0), default=-1)), float(thr),
                      {"t3_best_cube_pixels": t3, "t4_camera_actions": t4}, failures)


def _ladder_message(name: str, n: int, what: str, sums: tuple) -> str:
    return (f"{name}: {n} {what}; longest plateau median {_fmt(sums[0], '')}, max "
            f"{_fmt(sums[1], '')}; first rise max {_fmt(sums[2], '')}; drawdown max "
            f"{_fmt(sums[3])}")


@dataclass(frozen=True)
class L3Result(_Part):
    """L3 (:func:`probe_l3`); None where no scene is measured."""

    SUMMARY: ClassVar[tuple[str, ...]] = ("l3_median_longest_plateau", "l3_max_longest_plateau",
                                          "l3_max_first_rise", "l3_max_drawdown")
    l3_median_longest_plateau: float | None
    l3_max_longest_plateau: int | None
    l3_max_first_rise: int | None
    l3_max_drawdown: float | None
    scenes_measured: int
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        return _ladder_message("L3", self.scenes_measured, "scenes",
                               tuple(self.summary().values()))


def probe_l3(env, scenes: Sequence[int]) -> L3Result:
    """L3 (module docstring) on ``scenes``; ``env`` has fixed births."""
    _check_fixed(env, "L3")
    cfg = env.unwrapped.config
    traces, ends, flights = [], [], []
    for s in scenes:
        trace, end, flight = _actor_ladder(env, _oracle(cfg), s)
        traces.append(trace)
        ends.append(end)
        flights.append(flight)
    per: dict[str, list[Any]] = {"l3_end": ends, "l3_camera_actions": flights}
    lads = _ladder_per_scene(per, "l3", traces, ladder_delta(cfg.shaping_rigid, cfg.shaping_ring))
    return L3Result(*_ladder_summary(lads), len(lads), per,
                    sum(e == "sim_failure" for e in ends))


@dataclass(frozen=True)
class T5L2Result(_Part):
    """T5, with L2 on its oracle episodes (:func:`probe_t5_l2`)."""

    SUMMARY: ClassVar[tuple[str, ...]] = (
        "t5_camera_only_success", "t5_actor_only_success", "t5_oracle_success",
        "t5_random_success", "l2_median_longest_plateau", "l2_max_longest_plateau",
        "l2_max_first_rise", "l2_max_drawdown")
    t5_camera_only_success: float
    t5_actor_only_success: float
    t5_oracle_success: float
    t5_random_success: float
    l2_median_longest_plateau: float | None
    l2_max_longest_plateau: int | None
    l2_max_first_rise: int | None
    l2_max_drawdown: float | None
    #: per scene, the oracle's episode (:func:`_run`'s dict: success, EE at the end, rest)
    oracle_runs: list[dict[str, Any]]
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        rates = ", ".join(f"{k} {getattr(self, f't5_{k}_success'):.2f}"
                          for k in ("camera_only", "actor_only", "oracle", "random"))
        n = sum(x is not None for x in self.per_scene["l2_phi"])
        return (f"T5: success {rates}\n"
                + _ladder_message("L2", n, "episodes", tuple(self.summary().values())[4:]))


def probe_t5_l2(env, scenes: Sequence[int], seed: int = 0,
                grid: list[tuple[float, float]] | None = None) -> T5L2Result:
    """T5 and L2 (module docstring) on ``scenes``; ``env`` has fixed births; ``seed`` seeds
    the random policy; ``grid`` is the camera-only policy's serpentine (7 yaws a row)."""
    _check_fixed(env, "T5/L2")
    cfg = env.unwrapped.config
    grid = _grid_of(env, grid)
    n_yaw = len({y for _, y in grid})
    policies: dict[str, Callable[[], Any]] = {
        "camera_only": lambda: _CameraSweep(grid, n_yaw),
        "actor_only": lambda: dataclasses.replace(_oracle(cfg), move_camera=False),
        "oracle": lambda: _oracle(cfg),
        "random": lambda: RandomPolicy(seed=seed),
    }
    rates, per, failures = {}, {}, 0
    traces: list[list[float] | None] = []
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
                # L2: the successful episodes, before success (the success state is the
                # trace's end event, kept as its last value).
                traces.append(phi[:r["length"] + 1] if r["success"] else None)
        failures += sum(r["sim_failure"] is not None for r in runs)
        rates[name] = float(np.mean([r["success"] for r in runs]))
        per[f"t5_{name}_lengths"] = [r["length"] for r in runs]
    lads = _ladder_per_scene(per, "l2", traces, ladder_delta(cfg.shaping_rigid, cfg.shaping_ring))
    return T5L2Result(rates["camera_only"], rates["actor_only"], rates["oracle"],
                      rates["random"], *_ladder_summary(lads), oracle_runs, per, failures)


@dataclass(frozen=True)
class L4Result(_Part):
    """L4's verdicts (:func:`l4_verdicts`)."""

    SUMMARY: ClassVar[tuple[str, ...]] = ("l4_fraction_towards_opening", "l4_median_margin")
    l4_fraction_towards_opening: float | None
    l4_median_margin: float | None
    delta: float
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        return (f"L4: towards opening in {_fmt(self.l4_fraction_towards_opening)} of the "
                f"scenes; median margin {_fmt(self.l4_median_margin)} (2 delta = "
                f"{2 * self.delta:.2f})")


def l4_verdicts(config: CubeBagConfig, rest: T1L1Result, moves: L4MovesResult,
                t5: T5L2Result) -> L4Result:
    """L4's verdicts (module docstring): no simulation, from T1's rest Phi, L4's moves and
    T5's oracle episodes (the opening direction), all on the same scenes.

    Raises:
        ValueError: the three measured different numbers of scenes.
    """
    if not len(rest.rest_phi) == len(moves.best_phi) == len(t5.oracle_runs):
        raise ValueError("T1, L4's moves and T5 must cover the same scenes")
    orc = _oracle(config)
    delta = ladder_delta(config.shaping_rigid, config.shaping_ring)
    dirs = probe_directions()
    keys = ("l4_opening_direction", "l4_opening_from", "l4_best_direction",
            "l4_best_angle_deg", "l4_margin", "l4_towards_opening")
    per: dict[str, list[Any]] = {k: [] for k in keys}
    verdicts = []
    for vals, rest_phi, origin, r in zip(moves.best_phi, rest.rest_phi, moves.origins,
                                         t5.oracle_runs, strict=True):
        ok = r["success"]
        o = opening_direction(orc, origin, r["ee_rest_world"], r["ee_world"] if ok else None)
        per["l4_opening_direction"].append([float(x) for x in o])
        per["l4_opening_from"].append("success" if ok else "target")
        v = None if vals is None else direction_verdict(vals, rest_phi, dirs, o, delta)
        verdicts.append(v)
        per["l4_best_direction"].append(None if v is None else v.best_index)
        per["l4_best_angle_deg"].append(None if v is None else v.best_angle_deg)
        per["l4_margin"].append(None if v is None else v.margin)
        per["l4_towards_opening"].append(False if v is None else v.towards_opening)
    margins = [v.margin for v in verdicts if v is not None]
    frac = float(np.mean(per["l4_towards_opening"])) if verdicts else None
    return L4Result(frac, float(np.median(margins)) if margins else None, float(delta), per)


@dataclass(frozen=True)
class T6Result(_Part):
    """T6 in the four birth cells, and the best-pose spread (:func:`probe_t6`)."""

    SUMMARY: ClassVar[tuple[str, ...]] = ("t6_blind_replay_success", "t6_best_pose_spread_deg",
                                          "t6_blind_replay_success_by_cell")
    #: the random camera / random EE cell's rate (T6 as task v1 defined it)
    t6_blind_replay_success: float
    t6_best_pose_spread_deg: float
    #: per cell of :data:`T6_CELLS`, the blind replay's success rate
    t6_blind_replay_success_by_cell: dict[str, float]
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        cells = ", ".join(f"{k} {v:.2f}" for k, v in self.t6_blind_replay_success_by_cell.items())
        return (f"T6: blind replay success {cells}; best-pose spread "
                f"{self.t6_best_pose_spread_deg:.1f} deg")


def probe_t6(env, scenes: Sequence[int], seed: int = 0,
             grid: list[tuple[float, float]] | None = None,
             env_kwargs: dict[str, Any] | None = None) -> T6Result:
    """T6 (module docstring): the oracle's actions on scene ``seed`` of ``env`` (fixed
    births) replayed blind on ``scenes`` in each cell of :data:`T6_CELLS`.

    Args:
        env: an env with fixed births (the recording, and the fixed/fixed cell).
        scenes: the replay's scenes.
        seed: the recording's scene.
        grid: the camera grid of the best-pose spread.
        env_kwargs: the ``gym.make`` keywords ``env`` was made with but its births; the
            other cells' envs are made with them.
    """
    _check_fixed(env, "T6")
    u = env.unwrapped
    cfg = u.config
    grid = _grid_of(env, grid)
    kwargs = {k: v for k, v in (env_kwargs or {}).items()
              if k not in ("camera_birth", "ee_birth")}
    actions: list[np.ndarray] = []
    _run(env, _oracle(cfg), seed, record=actions)
    by_cell: dict[str, float] = {}
    per: dict[str, list[Any]] = {}
    failures = 0
    spread = 0.0
    for cell, (cam, ee) in T6_CELLS.items():
        e = env if cam == ee == "fixed" else gym.make(u.ENV_ID, camera_birth=cam, ee_birth=ee,
                                                      **kwargs)
        try:
            runs = [_run(e, _Replay(actions), s) for s in scenes]
            failures += sum(r["sim_failure"] is not None for r in runs)
            by_cell[cell] = float(np.mean([r["success"] for r in runs]))
            per[f"t6_{cell}_success"] = [bool(r["success"]) for r in runs]
            if cell == "randcam_randee":
                spread, count, fails = _best_pose_spread(e, scenes, grid)
                failures += fails
                per["t6_best_pose_count"] = [count]
        finally:
            if e is not env:
                e.close()
    return T6Result(by_cell["randcam_randee"], spread, by_cell, per, failures)


def _best_pose_spread(env, scenes: Sequence[int], grid: list[tuple[float, float]]
                      ) -> tuple[float, int, int]:
    """T6's spread on ``env`` (random EE births): ``(spread_deg, poses, sim failures)``."""
    best_dirs, failures = [], 0
    for s in scenes:
        if _open_with_oracle(env, _oracle(env.unwrapped.config), s):
            failures += 1
            continue
        v = max(_grid(env, grid), key=lambda v: v["cube_pixels"])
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
    return float(spread), len(best_dirs), failures


@dataclass(frozen=True)
class L5Result(_Part):
    """L5 (:func:`probe_l5`)."""

    SUMMARY: ClassVar[tuple[str, ...]] = ("l5_max_corner_drop", "l5_worst_corner")
    #: the largest fall of the best Phi below the corner's on the way to the target, over
    #: corners and scenes (0: it never falls; None: no walk measured)
    l5_max_corner_drop: float | None
    #: where that fall happens: ``{"scene": seed, "offset": [x, y, z]}`` (the corner minus
    #: the rest pose ``ee_rest_world``); None when the drop is 0 or None
    l5_worst_corner: dict[str, Any] | None
    per_scene: dict[str, list[Any]]
    sim_failures: int = 0

    def message(self) -> str:
        w = self.l5_worst_corner
        where = "" if w is None else (
            f" at corner ({', '.join(f'{x:+.2f}' for x in w['offset'])}) of scene {w['scene']}")
        return f"L5: largest fall from a corner {_fmt(self.l5_max_corner_drop)}{where}"


def probe_l5(env, scenes: Sequence[int], grid: list[tuple[float, float]] | None = None,
             hold: int = L5_HOLD_ACTIONS, corners: Sequence[int] | None = None) -> L5Result:
    """L5 (module docstring) on ``scenes``: :func:`davs.ladder.corner_walks` with the best
    Phi over ``grid`` after driving the EE to each point (camera still) and holding it
    ``hold`` actions; one reset per corner.

    A walk is left out (its values None) on a simulation failure or when the episode ends
    (success; or truncation, so ``env``'s ``max_steps`` should allow
    ``2 * L5_LEGS * (120 + hold)`` actions: :func:`probe_task` makes it so).

    Args:
        env: an env with fixed births.
        scenes: the scenes.
        grid: the camera grid (default :func:`camera_grid`).
        hold: actions held at each point.
        corners: the corners to walk (:func:`davs.ladder.box_corners`' indices; default
            all 8; for quick tests).

    Raises:
        ValueError: births not fixed, or an oracle without an opening target (task v0).
    """
    _check_fixed(env, "L5")
    u = env.unwrapped
    cfg = u.config
    grid = _grid_of(env, grid)
    orc = _oracle(cfg)
    if orc.open_offset is None:
        raise ValueError("L5 needs an oracle with an opening target (task v1 on)")
    keys = ("l5_phi", "l5_drop", "l5_end", "l5_corner_offsets", "l5_target_offset")
    per: dict[str, list[Any]] = {k: [] for k in keys}
    best = (None, None, None)  # (drop, scene, offset)
    failures = 0
    for s in scenes:
        w, ends, rest = _l5_scene(env, s, grid, hold, corners)
        failures += ends.count("sim_failure")
        walked = list(range(8)) if corners is None else list(corners)
        end_of = dict(zip(walked, ends, strict=True))
        per["l5_phi"].append([None if v is None else [round(x, 5) for x in v]
                              for v in w.values])
        per["l5_drop"].append(list(w.drops))
        per["l5_end"].append([end_of.get(i) for i in range(8)])
        per["l5_corner_offsets"].append([_offset(c, rest) for c in w.corners])
        per["l5_target_offset"].append(_offset(w.target, rest))
        if w.max_drop is not None and (best[0] is None or w.max_drop > best[0]):
            off = None if w.worst is None else _offset(w.corners[w.worst], rest)
            best = (w.max_drop, s, off)
    drop, scene, off = best
    worst = None if off is None else {"scene": int(scene), "offset": off}
    return L5Result(None if drop is None else float(drop), worst, per, failures)


def _offset(point: np.ndarray, rest: np.ndarray) -> list[float]:
    # rounded: the world box minus the rest pose reads 0.30000000000000004 for the config's 0.3
    return [round(float(x), 6) for x in np.asarray(point) - rest]


def _l5_scene(env, seed: int, grid: list[tuple[float, float]], hold: int,
              corners: Sequence[int] | None) -> tuple[CornerWalks, list[str], np.ndarray]:
    """L5's walks on scene ``seed``: ``(walks, end of each walked corner, ee_rest_world)``;
    an end is ``"done"``, ``"sim_failure"``, ``"success"`` or ``"truncated"``."""
    u = env.unwrapped
    cfg = u.config
    _, info = env.reset(seed=seed)
    rest = np.asarray(info["ee_rest_world"], dtype=float)
    start = rest + np.asarray(cfg.ee_fixed_offset)
    fresh = [True]  # the reset above serves the first corner
    ends: list[str] = []

    def on_corner(i: int, corner: np.ndarray) -> None:
        if not fresh[0]:
            env.reset(seed=seed)
        fresh[0] = False
        ends.append("done")

    def best_phi_at(point: np.ndarray) -> float | None:
        _, fail, end = _drive(env, point, hold)
        if fail or end:
            ends[-1] = "sim_failure" if fail else end
            return None
        return max(_views_phi(env, _grid(env, grid)))

    w = corner_walks(start, u.scene.ee_low, u.scene.ee_high,
                     rest + np.asarray(_oracle(cfg).open_offset), best_phi_at,
                     on_corner=on_corner, corners=corners)
    return w, ends, rest


def probe_task(env_id: str, episodes: int = 20, seed: int = 0,
               env_kwargs: dict[str, Any] | None = None,
               on_progress: Callable[[str], None] | None = None,
               properties: str | Sequence[str] | None = None,
               grid_shape: tuple[int, int] = (12, 7),
               l5_hold: int = L5_HOLD_ACTIONS) -> ProbeResult:
    """Measure T1-T6 and L1-L5 (module docstring), or some of them, on ``env_id``.

    Args:
        env_id: a registered env id.
        episodes: scenes per property (seeds ``seed ..``).
        seed: the first scene seed.
        env_kwargs: ``gym.make`` keywords (e.g. ``dynamics="new"``); births are set by the
            probe.
        on_progress: called with a short message after each property.
        properties: names of :data:`PROPERTIES` to measure (a sequence or a comma list);
            None for all. Those they need come too (:func:`resolve_properties`); the
            summary keys of the others are None.
        grid_shape: ``(pitches, yaws)`` of the camera grid (:func:`camera_grid`; quick
            tests only).
        l5_hold: L5's hold at each point (quick tests only).

    Raises:
        ValueError: bad arguments (unknown env id or property, episodes < 1, seed < 0, bad
            kwargs).
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    props = resolve_properties(properties)
    parts = _parts_for(set(props))
    kwargs = {k: v for k, v in (env_kwargs or {}).items()
              if k not in ("camera_birth", "ee_birth")}
    cfg = CubeBagConfig.for_env(env_id, **kwargs)  # ValueError on bad ids/kwargs
    t_start = time.perf_counter()
    scenes = list(range(seed, seed + episodes))
    grid = camera_grid(cfg, *grid_shape)
    results: dict[str, _Part] = {}
    phases: list[list[Any]] = []
    names = {"t1_l1": "T1, L1", "t2": "T2", "l4_moves": "L4 moves", "t3_t4": "T3, T4",
             "l3": "L3", "t5_l2": "T5, L2", "l4": "L4", "t6": "T6", "l5": "L5"}
    measure: dict[str, Callable[[Any], _Part]] = {
        "t1_l1": lambda e: probe_t1_l1(e, scenes, grid),
        "t2": lambda e: probe_t2(e, scenes, grid),
        "l4_moves": lambda e: probe_l4_moves(e, scenes, grid),
        "t3_t4": lambda e: probe_t3_t4(e, scenes, grid),
        "l3": lambda e: probe_l3(e, scenes),
        "t5_l2": lambda e: probe_t5_l2(e, scenes, seed, grid),
        "l4": lambda e: l4_verdicts(cfg, results["t1_l1"], results["l4_moves"],
                                    results["t5_l2"]),
        "t6": lambda e: probe_t6(e, scenes, seed, grid, kwargs),
        "l5": lambda e: probe_l5(e, scenes, grid, hold=l5_hold),
    }
    env = None
    try:
        for part in (p for p in _PART_ORDER if p in parts):
            t0 = time.perf_counter()
            if part == "l5":
                # a walk takes up to 10 moves and holds, longer than an episode's max_steps
                if env is not None:
                    env.close()
                env = gym.make(env_id, camera_birth="fixed", ee_birth="fixed",
                               **{**kwargs, "max_steps": 2 * L5_LEGS * (
                                   _MAX_MOVE_ACTIONS + l5_hold + 1)})
            elif env is None:
                env = gym.make(env_id, camera_birth="fixed", ee_birth="fixed", **kwargs)
            r = results[part] = measure[part](env)
            phases.append([names[part], round(time.perf_counter() - t0, 1)])
            for line in r.message().splitlines():
                log.info(line)
                if on_progress is not None:
                    on_progress(line)
    finally:
        if env is not None:
            env.close()

    per: dict[str, list[Any]] = {}
    values: dict[str, Any] = {}
    for r in results.values():
        per.update(r.per_scene)
        values.update(r.summary())
    per["phase_seconds"] = phases
    keys = [f.name for f in dataclasses.fields(ProbeResult)]
    return ProbeResult(
        env_id=env_id, episodes=episodes, seed=seed, properties=list(props),
        threshold_pixels=float(_threshold(cfg)),
        camera_max_step_deg=float(cfg.camera_max_step_deg),
        ladder_delta=float(ladder_delta(cfg.shaping_rigid, cfg.shaping_ring)),
        sim_failures=int(sum(r.sim_failures for r in results.values())),
        seconds=float(time.perf_counter() - t_start), per_scene=per,
        **{k: values.get(k) for k in keys if k.startswith(("t1_", "t2_", "t3_", "t4_", "t5_",
                                                            "t6_", "l1_", "l2_", "l3_", "l4_",
                                                            "l5_"))})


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
