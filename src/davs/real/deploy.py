"""``davs deploy``: run a sim-trained checkpoint on the rig and score it.

The checkpoint is loaded by :func:`davs.experiments.evaluate.load_agent` (model,
VecNormalize statistics, method, omega, and the env id and config it was trained on); the
rig's env :class:`~davs.real.env.RealCubeBagEnv` is wrapped for the method by
:func:`davs.methods.wrappers.make_env`; each episode is
:func:`davs.experiments.evaluate.run_episode` on scene ``seed_start + k``, and the summary
is :func:`davs.experiments.evaluate.summarize` plus the perception scores.

Backends: ``sim`` (:class:`~davs.real.sim.SimLab`: the checkpoint's own sim world as
hardware) and ``ur`` (two UR arms connected first, then the D435s). ``dry_run`` senses and
moves through the sim backend whatever the backend, and reports each step's commands, in
each real arm's base frame, after the safety layer.

Per episode, besides ``davs evaluate``'s fields (``success`` is the *perceived* success
that ended the episode): where the backend knows the truth (sim) ``gt_success`` (the sim's
own success test at the episode's last state), ``gt_first_success_step`` (the first step at
which it held: where ``davs evaluate`` would have stopped), and the SOI error: for each
perceived SOI point its distance (sim units) to the true rim loop (a polyline through the
rim vertices), averaged (``soi_error_mean``) and maximised (``soi_error_max``) over the
episode's steps; ``soi_coverage_mean`` is the mean fraction of true rim vertices within
:data:`COVERAGE_UNITS` of a perceived SOI point. What that does to the DAVS: at each step
the DAVS is built twice, from the perceived SOI and from the true rim, at the same camera
pose; ``davs_centroid_error_deg`` is the angle between their centroids O0 (seen from V0)
and ``davs_direction_error_deg`` the angle between their ``v0`` directions at the camera
(steps where either build fails are left out). The scorer reads the truth from the lab;
the policy's path never sees it. ``safety_event_counts`` counts the safety layer's events by
kind (:func:`event_counts`), per episode and in the summary.

Where the policy's DAVS came from (method ``davs``; see
:mod:`davs.methods.wrappers`, "Fallback when the DAVS is undefined"): per episode
``davs_fallback`` (steps without a DAVS), ``davs_held`` (steps with no SOI perceived whose
DAVS was built from the episode's last perceived SOI) and ``davs_prior`` (built from the
env's prior SOI, before any was perceived); in the summary their totals
``davs_fallback_steps``, ``davs_held_steps`` and ``davs_prior_steps``. As
``davs_fallback``, they count the reset's observation too. 0 for other methods.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from davs import __version__
from davs.files import write_json_atomic
from davs.real.config import BACKENDS, SOI_SOURCES, RealConfig, load_config

__all__ = ["COVERAGE_UNITS", "deploy", "event_counts", "open_rig", "polyline_distance"]

log = logging.getLogger(__name__)

#: a true rim vertex counts as covered when a perceived SOI point is this close (units)
COVERAGE_UNITS = 0.15
#: a number inside a safety event's text (replaced by ``#`` to give the event's kind)
_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")


def polyline_distance(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """``(M,)`` distance of each of ``points`` ``(M, 3)`` to the closed polyline ``loop``
    ``(N, 3)``."""
    a = np.asarray(loop, dtype=float)
    b = np.roll(a, -1, axis=0)
    ab = b - a
    p = np.asarray(points, dtype=float)[:, None, :]
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=1), 1e-18),
                0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.sqrt(np.min(np.sum((closest - p) ** 2, axis=2), axis=1))


def event_counts(events: list[str]) -> dict[str, int]:
    """How often each kind of safety event occurred: an event's kind is its text with the
    numbers in it replaced by ``#`` (so that ``"actor: step 21.3 mm cut to 15.0 mm"`` and
    ``"actor: step 17.9 mm cut to 15.0 mm"`` count as one kind)."""
    return dict(sorted(Counter(_NUMBER.sub("#", ev) for ev in events).items()))


class _Scorer:
    """Per-step scores of one episode against the lab's ground truth."""

    def __init__(self, lab: Any) -> None:
        self.lab = lab
        self.errors: list[float] = []
        self.coverage: list[float] = []
        self.points: list[int] = []
        self.events: list[str] = []
        self.gt_first: int | None = None
        self.gt_last: dict[str, Any] | None = None
        self.centroid_deg: list[float] = []
        self.direction_deg: list[float] = []
        self.held = 0
        self.prior = 0

    def _davs(self, soi: np.ndarray, rim: np.ndarray, info: dict[str, Any]) -> None:
        from davs.geometry import sphere
        from davs.geometry.davs import build_davs

        args = (info["camera_world"], info["focus_world"], info["sphere_radius"])
        try:
            a, b = build_davs(soi, *args), build_davs(rim, *args)
        except ValueError:
            return
        v0 = np.asarray(info["focus_world"])
        self.centroid_deg.append(math.degrees(float(sphere.angle_between(a.centroid - v0,
                                                                         b.centroid - v0))))
        self.direction_deg.append(math.degrees(float(sphere.angle_between(a.forward,
                                                                          b.forward))))

    def __call__(self, info: dict[str, Any]) -> None:
        soi = np.asarray(info["soi_world"], dtype=float).reshape(-1, 3)
        self.points.append(len(soi))
        self.events += list(info.get("safety", []))
        self.held = int(info.get("davs_held", 0))  # the episode's counts so far
        self.prior = int(info.get("davs_prior", 0))
        if self.lab is None:
            return
        gt = self.lab.ground_truth()
        self.gt_last = gt
        if gt["success"] and self.gt_first is None and info["t"] > 0:
            self.gt_first = int(info["t"])
        rim = gt["rim_world"]
        if len(soi):
            self.errors += polyline_distance(soi, rim).tolist()
            d = np.linalg.norm(rim[:, None, :] - soi[None, :, :], axis=2).min(axis=1)
            self.coverage.append(float(np.mean(d <= COVERAGE_UNITS)))
            self._davs(soi, rim, info)
        else:
            self.coverage.append(0.0)

    def row(self) -> dict[str, Any]:
        e = self.errors
        return {
            "gt_success": None if self.gt_last is None else bool(self.gt_last["success"]),
            "gt_first_success_step": self.gt_first,
            "soi_error_mean": float(np.mean(e)) if e else None,
            "soi_error_max": float(np.max(e)) if e else None,
            "soi_coverage_mean": float(np.mean(self.coverage)) if self.coverage else None,
            "soi_points_mean": float(np.mean(self.points)) if self.points else 0.0,
            "davs_centroid_error_deg": (float(np.mean(self.centroid_deg))
                                        if self.centroid_deg else None),
            "davs_direction_error_deg": (float(np.mean(self.direction_deg))
                                         if self.direction_deg else None),
            "steps_without_soi": int(sum(k == 0 for k in self.points)),
            "davs_held": self.held,
            "davs_prior": self.prior,
            "safety_events": len(self.events),
            "safety_event_counts": event_counts(self.events),
        }


def _mean_of(rows: list[dict[str, Any]], key: str) -> float | None:
    v = [r[key] for r in rows if r.get(key) is not None]
    return float(np.mean(v)) if v else None


def open_rig(cfg: RealConfig, backend: str, env_id: str, env_config: Any, *,
             dry_run: bool = False, confirm: Callable[[float], bool] | None = None,
             ur_modules: Any = None, operator_check: Callable[[], None] | None = None,
             cameras: Callable[[RealConfig, Any], tuple[Any, Any]] | None = None,
             scene_reset: Any = None) -> tuple[Any, Any, Any]:
    """The rig of ``backend`` and its scene reset: ``(rig, scene_reset, lab)``.

    ``sim`` (or ``dry_run``): a :class:`~davs.real.sim.SimLab` of ``env_id`` /
    ``env_config`` (``lab``) and its :class:`~davs.real.sim.SimSceneReset`. ``ur``: the two
    arms connected first (:func:`davs.real.ur.connect_arms`), ``operator_check`` run before
    anything else, then the cameras (``cameras(cfg, perceiver)`` returning ``(camera,
    overhead or None)``; default: the D435s); the reset waits for ``confirm``
    (:class:`~davs.real.env.OperatorSceneReset`) unless ``scene_reset`` is given. Whatever
    fails after a connection closes what was opened.

    Raises:
        ValueError: ``ur`` without ``confirm`` or ``scene_reset``.
        davs.real.ur.RobotUnreachable: no robot at a configured address.
    """
    from davs.real.env import OperatorSceneReset
    from davs.real.interfaces import Rig

    if backend == "sim" or dry_run:
        from davs.real.sim import SimLab, SimSceneReset

        lab = SimLab(cfg, env_id, env_config)
        return lab.rig(cfg.soi_source), SimSceneReset(lab), lab
    from davs.real.ur import connect_arms

    if confirm is None and scene_reset is None:
        raise ValueError("the ur backend needs an operator confirmation (confirm=...)")
    perceiver, actor = connect_arms(cfg, ur_modules)  # the arms before the cameras
    try:
        if operator_check is not None:
            operator_check()
        if cameras is None:
            from davs.real.realsense import RealSenseCamera

            def cameras(c, _perceiver):
                cam = RealSenseCamera(c.camera, "camera")
                try:
                    over = (RealSenseCamera(c.overhead, "overhead")
                            if c.soi_source == "overhead" else None)
                except BaseException:
                    cam.close()
                    raise
                return cam, over
        camera, overhead = cameras(cfg, perceiver)
        rig = Rig(perceiver, actor, camera, overhead)
    except BaseException:
        perceiver.close()
        actor.close()
        raise
    return rig, scene_reset or OperatorSceneReset(confirm), None


def deploy(
    checkpoint: str | Path,
    *,
    backend: str = "sim",
    config: RealConfig | str | Path | None = None,
    episodes: int = 20,
    seed_start: int = 0,
    out: str | Path | None = None,
    dry_run: bool = False,
    soi_source: str | None = None,
    on_step: Callable[[int, dict[str, Any]], None] | None = None,
    confirm: Callable[[float], bool] | None = None,
    ur_modules: Any = None,
    operator_check: Callable[[], None] | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Deploy ``checkpoint`` (module docstring); returns ``{"meta", "summary",
    "episodes"}`` and writes it to ``out``.

    Args:
        backend: ``sim`` or ``ur``.
        config: a :class:`RealConfig` or a TOML path (None: the shipped example).
        soi_source: override the config's ``soi_source``.
        on_step: ``(seed, info)`` after each reset and step (the dry run prints from it).
        confirm: the operator's scene confirmation (``ur`` only; see
            :class:`~davs.real.env.OperatorSceneReset`).
        ur_modules: stand-ins for ur-rtde (:func:`davs.real.fake_ur.fake_modules`).
        operator_check: called once the arms are connected, before anything moves (``ur``
            only); raises if no operator can confirm the scenes.
        on_result: called with the result before it is written to ``out`` (the CLI prints
            the summary from it, so that a full disk does not lose it).

    Raises:
        ValueError, ConfigError, CheckpointError: bad arguments (nothing moved).
        davs.real.ur.RobotUnreachable: no robot at a configured address.
        davs.files.OutputError: ``out`` could not be written (the arms are stopped by then).
    """
    from davs.experiments.checkpoint import CheckpointError, spaces_summary
    from davs.experiments.evaluate import EvalEpisode, load_agent, run_episode, summarize
    from davs.methods.wrappers import make_env
    from davs.real.env import ENV_ID
    from davs.real.safety import Interrupted, SafetyStop
    from davs.sim.scene import SimFailure

    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}; choose one of {list(BACKENDS)}")
    if episodes < 1 or seed_start < 0:
        raise ValueError(f"need episodes >= 1 and seed_start >= 0, got {episodes}, "
                         f"{seed_start}")
    cfg = config if isinstance(config, RealConfig) else load_config(config)
    if soi_source is not None:
        if soi_source not in SOI_SOURCES:
            raise ValueError(f"soi_source={soi_source!r}; choose one of {list(SOI_SOURCES)}")
        cfg = cfg.replace(soi_source=soi_source)
    agent = load_agent(checkpoint)
    ec = agent.env_config
    t0 = time.perf_counter()
    rig, scene_reset, lab = open_rig(cfg, backend, agent.env_id, ec, dry_run=dry_run,
                                     confirm=confirm, ur_modules=ur_modules,
                                     operator_check=operator_check)
    try:
        env = make_env(ENV_ID, {"rig": rig, "config": cfg, "env_config": ec,
                                "scene_reset": scene_reset},
                       agent.checkpoint.config.method, agent.omega, agent.gamma, stats=False)
    except BaseException:
        rig.close()
        raise
    sim_env = agent.make_env()
    try:
        want = spaces_summary(sim_env.observation_space), sim_env.action_space.shape
    finally:
        sim_env.close()
    if (spaces_summary(env.observation_space), env.action_space.shape) != want:
        env.close()
        raise CheckpointError(f"the rig env's spaces differ from the checkpoint's env: {want}")
    base = env.unwrapped
    rows: list[dict[str, Any]] = []
    eps: list[EvalEpisode] = []
    halted = None
    try:
        with base.safety.guard():
            for k in range(episodes):
                seed = seed_start + k
                scorer = _Scorer(lab)

                def step_hook(obs, info, action, _seed=seed, _scorer=scorer):
                    _scorer(info)
                    if on_step is not None:
                        on_step(_seed, info)

                try:
                    ep = run_episode(agent, env, seed, on_step=step_hook)
                except SimFailure as exc:  # the sim lab's cloth blew up: a failed episode
                    log.warning("seed %d: simulation failure %s", seed, exc)
                    ep = EvalEpisode(seed, False, ec.max_steps, 0.0, 0.0, str(exc), 0)
                eps.append(ep)
                rows.append({**asdict(ep), **scorer.row()})
                log.info("seed %d: success=%s gt=%s length=%d soi_error=%s", seed, ep.success,
                         rows[-1]["gt_success"], ep.length, rows[-1]["soi_error_mean"])
    except SafetyStop as exc:
        halted = {"kind": "interrupted" if isinstance(exc, Interrupted) else "safety",
                  "reason": str(exc)}
        log.error("deploy halted: %s", exc)
    finally:
        env.close()
    summary = summarize(eps) if eps else {"episodes": 0}
    errs = [e for r in rows for e in ([r["soi_error_mean"]] if r["soi_error_mean"] is not None
                                      else [])]
    gts = [r["gt_success"] for r in rows if r["gt_success"] is not None]
    summary.update({
        "soi_error_mean": float(np.mean(errs)) if errs else None,
        "soi_error_max": max((r["soi_error_max"] for r in rows
                              if r["soi_error_max"] is not None), default=None),
        "soi_coverage_mean": (float(np.mean([r["soi_coverage_mean"] for r in rows]))
                              if rows and lab is not None else None),
        "davs_centroid_error_deg": _mean_of(rows, "davs_centroid_error_deg"),
        "davs_direction_error_deg": _mean_of(rows, "davs_direction_error_deg"),
        "davs_held_steps": int(sum(r["davs_held"] for r in rows)),
        "davs_prior_steps": int(sum(r["davs_prior"] for r in rows)),
        "gt_success_rate": float(np.mean(gts)) if gts else None,
        "gt_success_reached_rate": (float(np.mean([r["gt_first_success_step"] is not None
                                                   for r in rows])) if gts else None),
        "safety_events": int(sum(r["safety_events"] for r in rows)),
        "safety_event_counts": dict(sorted(sum((Counter(r["safety_event_counts"])
                                                for r in rows), Counter()).items())),
        "soi_error_units": "sim units (the bag is 2 units wide); per episode the mean over "
                           "its steps' SOI points, then the mean over episodes",
    })
    ck = agent.checkpoint
    meta = {
        "checkpoint": str(ck.path),
        "num_timesteps": ck.num_timesteps,
        "method": agent.name,
        "omega": agent.omega,
        "env_id": agent.env_id,
        "task_version": ec.task_version,
        "env": ec.to_dict(),
        "backend": backend,
        "dry_run": bool(dry_run),
        "soi_source": cfg.soi_source,
        "config_source": cfg.source,
        "config": cfg.to_dict(),
        "episodes": episodes,
        "seed_start": seed_start,
        "deterministic": True,
        "halted": halted,
        "version": __version__,
        "wall_seconds": round(time.perf_counter() - t0, 2),
    }
    if lab is not None:
        meta["sim_lab"] = {"placement": "the sim's focus V0 on the config's sphere centre",
                           "rest_world_m": "measured per scene (the handle's rest)"}
    result = {"meta": meta, "summary": summary, "episodes": rows}
    if on_result is not None:
        on_result(result)
    if out is not None:
        write_json_atomic(out, result)
    return result
