"""Gymnasium wrappers that turn a bag env into each method's learning problem.

* :class:`DavsActionWrapper` (method ``davs``, the paper's Algorithm 1): the camera part of the
  action is expressed in the DAVS sector.
* :class:`StaticCameraWrapper` (method ``static``): the policy acts on the end-effector only;
  the camera stays at its birth pose.
* :class:`~davs.methods.servo.VisualServoWrapper` (method ``vs``) lives in
  :mod:`davs.methods.servo`.
* :class:`EpisodeStatsWrapper` (all methods, outermost): episode return, discounted return,
  length, success and simulation failure in ``info`` at the end of each episode, plus the
  per-part timing of the whole wrapper chain.

:func:`make_env` builds the full chain for one method.

DAVS action mapping (Alg. 1, lines 5-7; Sec. "Dynamic Active Vision Space", Fig. 3)
------------------------------------------------------------------------------------
The policy's action is ``(v_x, v_y, v_z, u_direction, u_step)`` in [-1, 1]^5. The first three
go to the env unchanged. From the ``info`` of the previous ``reset``/``step`` (the state the
policy observed) the wrapper builds the DAVS (Alg. 2, :func:`davs.geometry.davs.build_davs`)
and maps

* ``u_direction`` to the unit tangent ``d = Davs.direction(u_direction, omega)`` at the
  camera P0: piecewise linear in the angle over the omega-sector
  ``[theta2 (1 - omega), theta2 + theta1 omega]`` measured from v2 (``u = 0`` is v0, towards
  the centroid O0; with ``omega = 1``, ``u = 1`` is v1 and ``u = -1`` is v2);
* ``u_step`` to the geodesic step ``s = (u_step + 1) / 2 * max_step`` in ``[0, max_step]``,
  ``max_step = info["camera_max_step"]`` (rad);

and writes the env's tangent camera action ``(a_up, a_side) = (s / max_step) *
tangent_to_up_side(d, pitch, yaw)``. Its norm is ``s / max_step <= 1``, so the env's own
norm cap clips nothing and the env moves the camera by exactly ``exp_P0(s d)`` (then clips to
the pitch/yaw limits, which lie on the upper hemisphere).

DAVS observation (key ``"davs"``, float32 ``(9,)``)
----------------------------------------------------
``[theta1 / pi, theta2 / pi, omega, v0_up, v0_side, v1_up, v1_side, v2_up, v2_side]``: the two
sector half-angles (normalised to [0, 1]), omega, and the *unit* directions of v0, v1, v2 in
the camera's local ``(up, side)`` tangent frame (:func:`davs.geometry.sphere.tangent_frame`:
``up`` towards higher elevation, ``side`` towards increasing yaw; image up is ``up``, image
right is ``side``). At the centroid, v0's direction is the reference ``up`` (``Davs.forward``).

Fallback when the DAVS is undefined
-----------------------------------
Two cases, told apart by the number of finite SOI points in ``info["soi_world"]``.

**No SOI perceived** (fewer than :data:`MIN_SOI_POINTS` = 3 points, the fewest that can form
a ring). On the rig the SOI is perceived (the overhead camera or the perceiver's own), and at
birth the closed lid hides the rim: ``soi_world`` is empty, no DAVS can be built and the
mean-direction fallback below is undefined too, so until now the camera did not move at all
(a v3 ``davs`` policy with the perceiver's own SOI failed 0/20 that way; the overhead
deploy's first step was hit too). The policy was trained on the privileged SOI (all 36 rim
vertices at every step, seen or not), for which this never happens. The wrapper then builds
the DAVS, at the camera's *current* pose P0, from the first of

1. **held**: the last perceived SOI of this episode from which it built a DAVS. The bag does not
   vanish when the camera looks away, and within a few 16 ms actions the rim barely moves.
   The SOI is held, not the :class:`~davs.geometry.davs.Davs` built from it: rebuilt at the
   current P0, the DAVS's tangent directions (v0, v1, v2, the sector) are valid where the
   camera now is, while the old object's are tangent vectors at an old P0;
2. **prior**: before any SOI was perceived in the episode, the env's prior SOI
   ``info["soi_prior_world"]`` (``(N, 3)``, world frame, units) if the env provides it.
   :class:`~davs.real.env.RealCubeBagEnv` provides the closed bag's rim at rest, which is
   what the privileged sim SOI is at birth (:mod:`davs.real.prior`), so at birth the policy
   gets the DAVS it was trained with;
3. **none**: otherwise the behaviour below for a degenerate ring, i.e. the direction
   towards the mean of the (0-2) perceived points; with none the camera does not move and
   the directions are zero.

Alternatives rejected: "the method's own camera action" does not exist for ``davs``: its
action is ``(u_direction, u_step)`` in DAVS coordinates, and read in the camera's tangent
frame it would be an action the policy never trained on. "The last DAVS object" has its
tangent directions at an old P0 (see 1).

**A degenerate ring** (enough points, but ``build_davs`` raises ``ValueError``: e.g. a
collapsed opening, V0 not below the ring). Then the wrapper uses the direction from P0
towards the mean direction of the SOI projected onto the sphere (``log_P0(mean_i unit(X_i -
V0))``, normalised) for every ``u_direction`` (the step still follows ``u_step``) and
reports ``theta1 = theta2 = 0`` and ``v0 = v1 = v2 =`` that direction in the observation. If
even that is undefined (camera at the mean, non-finite input) the camera does not move and
the directions are zero. Such a ring is neither held nor replaced by the prior.

**Counts** (in ``info`` after every reset and step; reset clears them and the held SOI):
``davs_soi_source`` is where this observation's DAVS came from, ``"perceived"`` (the
step's own SOI, also on a degenerate-ring fallback), ``"held"``, ``"prior"`` or ``"none"``;
``davs_held`` and ``davs_prior`` count the held and prior builds of the episode so far;
``davs_fallback`` counts the steps without any DAVS (mean direction or no move; a
``"none"`` step is one), and ``davs_fallback_reason`` says why. Held and prior builds are
not fallbacks. The reset's observation counts, as for ``davs_fallback``. In sim (the
privileged SOI, always the 36 rim vertices) the no-SOI rule never fires, so training
observations and actions are what they were (tested). Nothing raises, nothing is NaN.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from davs.envs.action import check_action
from davs.geometry import sphere
from davs.geometry.davs import Davs, build_davs
from davs.methods.rules import check_method, check_omega

__all__ = [
    "DAVS_OBS_DIM",
    "MIN_SOI_POINTS",
    "SOI_SOURCES",
    "DavsActionWrapper",
    "EpisodeStatsWrapper",
    "StaticCameraWrapper",
    "make_env",
    "method_spaces",
    "vector_keys",
]

log = logging.getLogger(__name__)

DAVS_OBS_DIM = 9
#: fewer finite SOI points than this is "no SOI perceived" (module docstring, "Fallback")
MIN_SOI_POINTS = 3
#: the values of ``info["davs_soi_source"]``
SOI_SOURCES = ("perceived", "held", "prior", "none")


def _unit_up_side(vec: np.ndarray, pitch: float, yaw: float) -> tuple[float, float]:
    """Unit ``(up, side)`` components of a world tangent vector (zeros if it vanishes)."""
    a_up, a_side = sphere.tangent_to_up_side(np.asarray(vec, dtype=float), pitch, yaw)
    n = math.hypot(a_up, a_side)
    if not (n > 1e-12 and math.isfinite(n)):
        return 0.0, 0.0
    return a_up / n, a_side / n


def _finite_points(soi: Any) -> np.ndarray | None:
    """The finite rows of ``soi`` as ``(M, 3)`` float (``M`` may be 0), or None if ``soi`` is
    not an ``(N, 3)`` array (or empty) at all.

    Args:
        soi: the SOI, ``(N, 3)`` points (world frame, units), or something malformed.
    """
    try:
        a = np.asarray(soi, dtype=float)
    except (TypeError, ValueError):
        return None
    if a.size == 0:
        return np.zeros((0, 3))
    if a.ndim != 2 or a.shape[1] != 3:
        return None
    return a[np.isfinite(a).all(axis=1)]


class DavsActionWrapper(gym.Wrapper):
    """Method ``davs``: the camera action lives in the DAVS sector (see module docstring).

    Action space: ``Box(-1, 1, (5,))`` = EE velocity (3) + ``(u_direction, u_step)``.
    Observation space: the env's ``Dict`` plus ``"davs"``: ``Box(-1, 1, (9,), float32)``.

    Extra ``info`` keys on every reset/step: ``davs_soi_source`` (``"perceived"``,
    ``"held"``, ``"prior"`` or ``"none"``: what this observation's DAVS was built from),
    ``davs_held`` and ``davs_prior`` (held and prior builds so far in the episode),
    ``davs_fallback`` (fallback steps so far in the episode), ``davs_fallback_reason`` (None
    or why), ``davs_ms`` (wall time of this step's DAVS build and mapping),
    ``camera_action_env`` (the ``(a_up, a_side)`` written to the env, after a step). See the
    module docstring, "Fallback when the DAVS is undefined".

    Args:
        env: a bag env (or a wrapper of one) whose ``info`` has the keys of the task sheet.
        omega: sector parameter in [0, 1] (paper: 1; Table 2 also 0 and 0.5).
    """

    def __init__(self, env: gym.Env, omega: float = 1.0) -> None:
        super().__init__(env)
        self.omega = check_omega(omega)
        base = env.observation_space
        if not isinstance(base, spaces.Dict):
            raise ValueError("DavsActionWrapper needs a Dict observation space")
        if env.action_space.shape != (5,):
            raise ValueError(f"expected a (5,) action space, got {env.action_space}")
        self.observation_space = spaces.Dict(
            {**base.spaces, "davs": spaces.Box(-1.0, 1.0, (DAVS_OBS_DIM,), dtype=np.float32)}
        )
        self.action_space = spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
        self._info: dict[str, Any] | None = None
        self._davs: Davs | None = None
        self._fallback_dir: np.ndarray | None = None  # unit world tangent or None (no move)
        self._fallback_reason: str | None = None
        self._fallbacks = 0
        self._source = "none"
        #: the last perceived SOI of the episode that gave a DAVS: ``(N, 3)`` world, units
        self._held_soi: np.ndarray | None = None
        #: the env's prior SOI of the episode: ``(N, 3)`` world, units
        self._prior_soi: np.ndarray | None = None
        self._held = 0
        self._prior = 0
        self._last_ms = 0.0
        #: cumulative wall time (s) and calls of DAVS builds + action mapping
        self.davs_seconds = 0.0
        self.davs_calls = 0
        self.fallback_total = 0
        self.held_total = 0
        self.prior_total = 0

    # ------------------------------------------------------------------ DAVS per step
    @property
    def davs(self) -> Davs | None:
        """The DAVS of the last observation (None on a fallback step)."""
        return self._davs

    @property
    def soi_source(self) -> str:
        """What the DAVS of the last observation was built from (:data:`SOI_SOURCES`)."""
        return self._source

    def _build(self, info: dict[str, Any]) -> None:
        """Alg. 1 line 3: build the DAVS (Alg. 2) from the observed SOI and camera, or, when
        no SOI was perceived, from the held or the prior SOI (module docstring)."""
        self._info = info
        self._davs = None
        self._fallback_dir = None
        self._fallback_reason = None
        if "soi_prior_world" in info:
            self._prior_soi = self._usable(info["soi_prior_world"])
        pts = _finite_points(info["soi_world"])
        if pts is not None and len(pts) < MIN_SOI_POINTS:
            self._build_unperceived(info, len(pts))
            return
        self._source = "perceived"
        try:
            self._davs = self._build_from(info["soi_world"], info)
        except ValueError as exc:
            self._fallback(info, str(exc))
            return
        self._held_soi = pts  # _finite_points made it: a copy, not the info's array

    @staticmethod
    def _usable(soi: Any) -> np.ndarray | None:
        """``soi``'s finite points ``(M, 3)`` if there are at least :data:`MIN_SOI_POINTS`."""
        pts = _finite_points(soi)
        return None if pts is None or len(pts) < MIN_SOI_POINTS else pts.copy()

    @staticmethod
    def _build_from(soi_world: np.ndarray, info: dict[str, Any]) -> Davs:
        """The DAVS of ``soi_world`` ``(N, 3)`` (world frame, units) at the camera of
        ``info``; ``ValueError`` if it is undefined."""
        return build_davs(soi_world, info["camera_world"], info["focus_world"],
                          info["sphere_radius"])

    def _build_unperceived(self, info: dict[str, Any], n: int) -> None:
        """No SOI perceived (``n < MIN_SOI_POINTS`` points): held, else prior, else none."""
        why = f"no SOI perceived ({n} point{'' if n == 1 else 's'})"
        source, soi = (("held", self._held_soi) if self._held_soi is not None
                       else ("prior", self._prior_soi))
        if soi is not None:
            try:
                self._davs = self._build_from(soi, info)
            except ValueError as exc:
                why += f"; the {source} SOI gives no DAVS either: {exc}"
            else:
                self._source = source
                if source == "held":
                    self._held += 1
                    self.held_total += 1
                else:
                    self._prior += 1
                    self.prior_total += 1
                return
        else:
            why += "; no SOI held and no prior SOI"
        self._source = "none"
        self._fallback(info, why)

    def _fallback(self, info: dict[str, Any], reason: str) -> None:
        """A step without a DAVS: the mean-direction fallback (or no move)."""
        self._fallback_reason = reason
        self._fallbacks += 1
        self.fallback_total += 1
        self._fallback_dir = self._mean_direction(info)
        log.debug("DAVS fallback: %s", reason)

    @staticmethod
    def _mean_direction(info: dict[str, Any]) -> np.ndarray | None:
        """Unit tangent at P0 towards the mean projected SOI direction, or None."""
        try:
            soi = np.asarray(info["soi_world"], dtype=float)
            v0 = np.asarray(info["focus_world"], dtype=float)
            cam = np.asarray(info["camera_world"], dtype=float)
            d = soi - v0
            n = np.linalg.norm(d, axis=1)
            ok = np.isfinite(n) & (n > 1e-12)
            if not ok.any() or not np.all(np.isfinite(cam)):
                return None
            m = (d[ok] / n[ok, None]).mean(axis=0)
            if np.linalg.norm(m) < 1e-9:
                return None
            m = m / np.linalg.norm(m)
            c = sphere.to_unit(cam, v0)
            t = sphere.log(c, m)
            nt = float(np.linalg.norm(t))
            if not (nt > 1e-9 and math.isfinite(nt)):
                return None
            return t / nt
        except (ValueError, KeyError, FloatingPointError):
            return None

    def _pitch_yaw(self) -> tuple[float, float]:
        p, y = (float(x) for x in self._info["camera_pitch_yaw"])
        return p, y

    def davs_features(self) -> np.ndarray:
        """``(9,)`` float32 observation of the current sector (module docstring)."""
        pitch, yaw = self._pitch_yaw()
        f = np.zeros(DAVS_OBS_DIM, dtype=np.float32)
        f[2] = self.omega
        d = self._davs
        if d is not None:
            f[0] = d.theta1 / math.pi
            f[1] = d.theta2 / math.pi
            f[3:5] = _unit_up_side(d.forward, pitch, yaw)
            f[5:7] = _unit_up_side(d.v1, pitch, yaw)
            f[7:9] = _unit_up_side(d.v2, pitch, yaw)
        elif self._fallback_dir is not None:
            u = _unit_up_side(self._fallback_dir, pitch, yaw)
            f[3:5] = f[5:7] = f[7:9] = u
        if not np.all(np.isfinite(f)):  # never hand NaN to the policy
            f = np.nan_to_num(f, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(f, -1.0, 1.0)

    def camera_action(self, u_direction: float, u_step: float) -> tuple[float, float]:
        """Alg. 1 lines 5-7: env camera action ``(a_up, a_side)`` for a policy output.

        Args:
            u_direction: in [-1, 1], position in the omega-sector (0 = v0).
            u_step: in [-1, 1], geodesic step ``(u_step + 1) / 2 * max_step``.

        Returns:
            ``(a_up, a_side)`` with norm ``(u_step + 1) / 2 <= 1``.
        """
        if self._info is None:
            raise RuntimeError("call reset() before step()")
        u_direction = float(np.clip(u_direction, -1.0, 1.0))
        frac = float(np.clip((u_step + 1.0) / 2.0, 0.0, 1.0))  # s / max_step
        pitch, yaw = self._pitch_yaw()
        if self._davs is not None:
            direction = self._davs.direction(u_direction, self.omega)
        elif self._fallback_dir is not None:
            direction = self._fallback_dir
        else:
            return 0.0, 0.0
        a_up, a_side = _unit_up_side(direction, pitch, yaw)
        return frac * a_up, frac * a_side

    def _augment(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict:
        obs = dict(obs)
        obs["davs"] = self.davs_features()
        info["davs_fallback"] = self._fallbacks
        info["davs_fallback_reason"] = self._fallback_reason
        info["davs_soi_source"] = self._source
        info["davs_held"] = self._held
        info["davs_prior"] = self._prior
        return obs

    # ------------------------------------------------------------------ gym API
    def reset(self, **kwargs: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._fallbacks = self._held = self._prior = 0
        self._held_soi = self._prior_soi = None
        t0 = time.perf_counter()
        self._build(info)
        obs = self._augment(obs, info)
        dt = time.perf_counter() - t0
        self.davs_seconds += dt
        self.davs_calls += 1
        info["davs_ms"] = 1e3 * dt
        return obs, info

    def step(self, action: np.ndarray):
        a = check_action(action, 5)
        t0 = time.perf_counter()
        a_up, a_side = self.camera_action(a[3], a[4])
        t_map = time.perf_counter() - t0
        env_action = np.array([a[0], a[1], a[2], a_up, a_side], dtype=np.float32)
        obs, reward, terminated, truncated, info = self.env.step(env_action)
        t1 = time.perf_counter()
        self._build(info)
        obs = self._augment(obs, info)
        dt = t_map + time.perf_counter() - t1
        self.davs_seconds += dt
        self.davs_calls += 1
        info["davs_ms"] = 1e3 * dt
        info["camera_action_env"] = (float(a_up), float(a_side))
        return obs, reward, terminated, truncated, info


class StaticCameraWrapper(gym.Wrapper):
    """Method ``static``: ``Box(-1, 1, (3,))`` EE-only actions, the camera action is 0."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if env.action_space.shape != (5,):
            raise ValueError(f"expected a (5,) action space, got {env.action_space}")
        self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)

    def step(self, action: np.ndarray):
        a = check_action(action, 3)
        return self.env.step(np.array([a[0], a[1], a[2], 0.0, 0.0], dtype=np.float32))


class EpisodeStatsWrapper(gym.Wrapper):
    """Outermost wrapper: per-episode statistics and the timing of the whole chain.

    At the last step of an episode ``info`` gets

    * ``"episode"``: ``{"r": return, "l": length, "t": seconds}`` (Stable-Baselines3's
      Monitor format, so SB3 logs ``rollout/ep_rew_mean`` and ``rollout/ep_len_mean``);
    * ``"episode_stats"``: ``return`` (undiscounted), ``discounted_return``
      (``sum_t gamma^t r_t``), ``length``, ``success``, ``sim_failure``, ``davs_fallback``,
      ``davs_held``, ``davs_prior`` (:class:`DavsActionWrapper`'s counts; 0 for other
      methods).

    Args:
        env: the (method-wrapped) env.
        gamma: discount of the discounted return (the PPO config's gamma).
    """

    def __init__(self, env: gym.Env, gamma: float = 0.99) -> None:
        super().__init__(env)
        self.gamma = float(gamma)
        self._ret = 0.0
        self._disc = 0.0
        self._len = 0
        self._t0 = time.perf_counter()
        self.step_seconds = 0.0
        self.reset_seconds = 0.0
        self.n_steps = 0
        self.n_resets = 0

    def reset(self, **kwargs: Any):
        t0 = time.perf_counter()
        obs, info = self.env.reset(**kwargs)
        self.reset_seconds += time.perf_counter() - t0
        self.n_resets += 1
        self._ret, self._disc, self._len = 0.0, 0.0, 0
        self._t0 = time.perf_counter()
        return obs, info

    def step(self, action: np.ndarray):
        t0 = time.perf_counter()
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.step_seconds += time.perf_counter() - t0
        self.n_steps += 1
        r = float(reward)
        self._disc += (self.gamma ** self._len) * r
        self._ret += r
        self._len += 1
        if terminated or truncated:
            info["episode"] = {
                "r": self._ret,
                "l": self._len,
                "t": round(time.perf_counter() - self._t0, 6),
            }
            info["episode_stats"] = {
                "return": self._ret,
                "discounted_return": self._disc,
                "length": self._len,
                "success": bool(info.get("success", False)) and bool(terminated),
                "sim_failure": info.get("sim_failure"),
                "davs_fallback": int(info.get("davs_fallback", 0)),
                "davs_held": int(info.get("davs_held", 0)),
                "davs_prior": int(info.get("davs_prior", 0)),
            }
        return obs, reward, terminated, truncated, info

    def timing(self) -> dict[str, float]:
        """Cumulative wall seconds: env parts (physics, render, perception, reward), ``davs``,
        ``step`` and ``reset`` (whole chain), and counts ``n_steps``, ``n_resets``."""
        out: dict[str, float] = {}
        base = self.env.unwrapped
        if hasattr(base, "timing"):
            out.update(base.timing())
        davs_s = 0.0
        e: gym.Env = self.env
        while isinstance(e, gym.Wrapper):
            davs_s += float(getattr(e, "davs_seconds", 0.0))
            e = e.env
        out["davs"] = davs_s
        out["step"] = self.step_seconds
        out["reset"] = self.reset_seconds
        out["n_steps"] = float(self.n_steps)
        out["n_resets"] = float(self.n_resets)
        return out


def vector_keys(observation_space: spaces.Dict) -> list[str]:
    """The non-image keys of a Dict observation space (those ``VecNormalize`` normalises)."""
    return [k for k, s in observation_space.spaces.items() if not _is_image(s)]


def _is_image(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3


def method_spaces(method: str, image_size: int) -> tuple[spaces.Dict, spaces.Box]:
    """The observation and action spaces of :func:`make_env`'s env for ``method`` at
    ``image_size``, without building it (a test pins them to the built envs'): to refuse a
    checkpoint that cannot fit a run before anything of the run is written."""
    from davs.envs.spaces import action_space, observation_space

    check_method(method)
    obs = observation_space(image_size)
    if method == "davs":
        obs = spaces.Dict({**obs.spaces, "davs": spaces.Box(-1.0, 1.0, (DAVS_OBS_DIM,),
                                                            dtype=np.float32)})
    act = action_space() if method in ("ppo", "davs") else spaces.Box(-1.0, 1.0, (3,),
                                                                      dtype=np.float32)
    return obs, act


def make_env(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    method: str = "ppo",
    omega: float | None = 1.0,
    gamma: float = 0.99,
    stats: bool = True,
) -> gym.Env:
    """Build ``env_id`` wrapped for ``method``.

    Args:
        env_id: registered bag env id.
        env_kwargs: ``gym.make`` keyword arguments (a ``CubeBagConfig`` without ``obstacle``).
        method: one of ``ppo`` (env's own action space), ``davs``, ``vs``, ``static``.
        omega: DAVS sector parameter (``davs`` only).
        gamma: discount of :class:`EpisodeStatsWrapper`'s discounted return.
        stats: add the outermost :class:`EpisodeStatsWrapper`.
    """
    import davs  # noqa: F401 - registers the envs

    check_method(method)
    env = gym.make(env_id, **(env_kwargs or {}))
    if method == "davs":
        env = DavsActionWrapper(env, omega=1.0 if omega is None else omega)
    elif method == "static":
        env = StaticCameraWrapper(env)
    elif method == "vs":
        from davs.methods.servo import VisualServoWrapper

        env = VisualServoWrapper(env)
    if stats:
        env = EpisodeStatsWrapper(env, gamma=gamma)
    return env
