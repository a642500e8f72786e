"""Per-step trajectories of evaluated episodes, and a summary of what the policy did.

``davs evaluate --trace FILE.npz`` records, through :func:`davs.experiments.evaluate.run_episode`'s
``on_step`` hook, what a reader needs to see *how* a policy behaves rather than only whether it
succeeds (the v0 analysis read the EE and camera trajectories by hand):

=========================  ===========  ==============================================
key in the ``.npz``        shape        meaning
=========================  ===========  ==============================================
``seed``                   (E,)         scene seed of each episode
``length``                 (E,)         the evaluation's length (rows ``0 .. length``)
``success``                (E,)         the episode's success
``camera_pitch_yaw_deg``   (E, T+1, 2)  camera pose on the viewing sphere, degrees
``ee_offset_world``        (E, T+1, 3)  EE position minus its rest position, world frame
                                        (z up), units
``cube_fraction``          (E, T+1)     visible cube pixels / image pixels
``ring_fraction``          (E, T+1)     visible rim vertices / rim vertices
``reward``                 (E, T+1)     reward of the step that led to the row (0 at reset)
``reward_rigid``,          (E, T+1)     its three terms (Eq. 6; 0 at reset): they sum to
``reward_ring``,                        ``reward``
``reward_final``
``potential``              (E, T+1)     Eq. 6's potential Phi at the row's state and pose:
                                        the shaping terms are its differences
``mouth_area``             (E, T+1)     how far the bag is opened: the area the rim
                                        encloses, units^2 (``info["mouth_area"]``)
=========================  ===========  ==============================================

Row 0 is the state after ``reset``; row ``t`` the state after action ``t``. ``T`` is the env's
``max_steps``; rows after an episode's end are NaN (``reward``: 0), so that arrays of every
episode stack. An episode ended by a simulation failure has ``length`` ``T`` (the evaluation's
rule) but holds rows only up to the failed step, which repeats the last valid state.

:func:`summarize_behaviour` reduces a trace to the per-episode quantities the README reads:
the highest EE lift above rest, the largest EE displacement, the final camera pose, the
camera's path, the largest cube and ring fractions seen, how far the bag was opened
(``mouth_area``), and how Eq. 6's potential climbed (``potential`` read as a ladder,
:mod:`davs.ladder`), each as mean, std, min and max over episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from davs.files import atomic_file
from davs.geometry import sphere
from davs.ladder import ladder

__all__ = ["TraceRecorder", "summarize_behaviour", "write_trace"]


@dataclass
class _Episode:
    camera: list[np.ndarray] = field(default_factory=list)
    ee: list[np.ndarray] = field(default_factory=list)
    cube: list[float] = field(default_factory=list)
    ring: list[float] = field(default_factory=list)
    reward: list[float] = field(default_factory=list)
    terms: list[tuple[float, float, float]] = field(default_factory=list)
    potential: list[float] = field(default_factory=list)
    mouth: list[float] = field(default_factory=list)


_TERMS = ("rigid", "ring", "final")


class TraceRecorder:
    """Collects the trace of successive episodes from ``on_step(obs, info, action)`` calls.

    Args:
        max_steps: the env's ``max_steps`` (``T``): every episode is padded to ``T + 1`` rows.
    """

    def __init__(self, max_steps: int) -> None:
        self.max_steps = int(max_steps)
        self._episodes: list[_Episode] = []
        self._meta: list[tuple[int, int, bool]] = []

    def on_step(self, obs: dict, info: dict, action: np.ndarray | None) -> None:
        """The hook of :func:`run_episode`: ``action is None`` marks a reset."""
        if action is None:
            self._episodes.append(_Episode())
        ep = self._episodes[-1]
        ep.camera.append(np.degrees(np.asarray(info["camera_pitch_yaw"], dtype=float)))
        ep.ee.append(np.asarray(info["ee_world"], dtype=float)
                     - np.asarray(info["ee_rest_world"], dtype=float))
        ep.cube.append(float(info["cube_fraction"]))
        ep.ring.append(float(info["ring_fraction"]))
        ep.reward.append(0.0 if action is None else float(sum(info["reward_terms"].values())))
        terms = info.get("reward_terms") if action is not None else None
        ep.terms.append(tuple(float(terms[k]) for k in _TERMS) if terms else (0.0, 0.0, 0.0))
        ep.potential.append(float(info.get("potential", np.nan)))
        ep.mouth.append(float(info.get("mouth_area", np.nan)))

    def end_episode(self, seed: int, length: int, success: bool) -> None:
        """Label the episode just run (call once per episode, after it ended)."""
        if len(self._meta) != len(self._episodes) - 1:
            raise RuntimeError("end_episode called without a new episode")
        self._meta.append((int(seed), int(length), bool(success)))

    def arrays(self) -> dict[str, np.ndarray]:
        """The trace as stacked arrays (see the module docstring)."""
        n, rows = len(self._meta), self.max_steps + 1
        out = {
            "seed": np.array([m[0] for m in self._meta], dtype=np.int64),
            "length": np.array([m[1] for m in self._meta], dtype=np.int64),
            "success": np.array([m[2] for m in self._meta], dtype=bool),
            "camera_pitch_yaw_deg": np.full((n, rows, 2), np.nan),
            "ee_offset_world": np.full((n, rows, 3), np.nan),
            "cube_fraction": np.full((n, rows), np.nan),
            "ring_fraction": np.full((n, rows), np.nan),
            "reward": np.zeros((n, rows)),
            **{f"reward_{k}": np.zeros((n, rows)) for k in _TERMS},
            "potential": np.full((n, rows), np.nan),
            "mouth_area": np.full((n, rows), np.nan),
        }
        for i, ep in enumerate(self._episodes[:n]):
            k = min(len(ep.cube), rows)
            out["camera_pitch_yaw_deg"][i, :k] = np.array(ep.camera[:k])
            out["ee_offset_world"][i, :k] = np.array(ep.ee[:k])
            out["cube_fraction"][i, :k] = ep.cube[:k]
            out["ring_fraction"][i, :k] = ep.ring[:k]
            out["reward"][i, :k] = ep.reward[:k]
            terms = np.array(ep.terms[:k])
            for j, name in enumerate(_TERMS):
                out[f"reward_{name}"][i, :k] = terms[:, j]
            out["potential"][i, :k] = ep.potential[:k]
            out["mouth_area"][i, :k] = ep.mouth[:k]
        return out


def _stats(x: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(x)), "std": float(np.std(x)), "min": float(np.min(x)),
            "max": float(np.max(x))}


def _last_valid(a: np.ndarray) -> np.ndarray:
    """(E, T+1, k) -> (E, k): the last non-NaN row of each episode."""
    valid = ~np.isnan(a[..., 0])
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    return a[np.arange(len(a)), last]


def _camera_path_deg(cam_deg: np.ndarray) -> np.ndarray:
    """(E, T+1, 2) pitch/yaw in degrees -> (E,) the geodesic length of each episode's camera
    path on the viewing sphere, degrees (NaN rows are past the episode's end)."""
    u = sphere.unit_from_pitch_yaw(*np.radians(np.moveaxis(cam_deg, -1, 0)))  # (E, T+1, 3)
    steps = np.degrees(sphere.distance(u[:, :-1], u[:, 1:]))  # NaN where a row is padding
    return np.nansum(steps, axis=1)


def _first_step(x: np.ndarray) -> np.ndarray:
    """(E, T+1) -> (E,) the first row with a value above 0, NaN if none."""
    hit = np.nan_to_num(x, nan=0.0) > 0
    return np.where(hit.any(axis=1), np.argmax(hit, axis=1), np.nan).astype(float)


def _potential_ladder(trace: dict[str, np.ndarray], delta: float) -> dict[str, np.ndarray]:
    """Each episode's potential as a ladder (:func:`davs.ladder.ladder`): the trace runs
    from the reset to the action before the episode's end, the end's own value only
    confirming a rise at the last action; as the probe's L2 reads the oracle's."""
    keys = ("longest_plateau", "first_rise", "last_rise", "drawdown")
    out = {k: np.full(len(trace["seed"]), np.nan) for k in keys}
    for i, (n, phi) in enumerate(zip(trace["length"], trace["potential"], strict=True)):
        rows = phi[~np.isnan(phi)]
        n = min(int(n), len(rows) - 1)  # a sim failure holds fewer rows than its length
        if n < 1:
            continue
        lad = ladder(rows[:n], delta, after=float(rows[n]))
        out["longest_plateau"][i] = lad.longest_plateau
        out["first_rise"][i] = lad.first_rise
        out["last_rise"][i] = lad.rises[-1] if lad.rises else 0
        out["drawdown"][i] = lad.drawdown
    return out


def summarize_behaviour(trace: dict[str, np.ndarray], delta: float = 0.1) -> dict[str, Any]:
    """Per-episode behaviour figures of a trace, as ``{name: {mean, std, min, max}}``.

    * ``ee_max_lift``: highest EE z above its rest position (units);
    * ``ee_max_displacement``: largest EE distance from rest (units);
    * ``ee_final_offset_x/y/z``: EE offset from rest at the episode's end (units);
    * ``camera_final_pitch_deg`` / ``camera_final_yaw_deg``: camera pose at the end;
    * ``camera_path_deg``: the camera's geodesic path length on the sphere (degrees);
    * ``max_cube_fraction`` / ``max_ring_fraction``: the best view of the episode;
    * ``first_cube_pixel_step``: the first row with a cube pixel in view, over the
      episodes that have one (``episodes_with_cube_pixel`` counts them; the key is absent
      when none does);
    * ``mouth_area_birth`` / ``_max`` / ``_final``: how far the bag is opened (the area
      its rim encloses, units^2) at the reset, at most, and at the end;
    * ``potential_birth`` / ``_max`` / ``_final``: Eq. 6's potential Phi;
    * ``potential_longest_plateau``, ``potential_first_rise``, ``potential_last_rise``,
      ``potential_drawdown``: Phi read as a ladder with ``delta`` (the probe's L2
      measures; ``last_rise`` is the action after which Phi stopped climbing, 0 without a
      rise). Traces written before ``potential`` and ``mouth_area`` existed lack these.

    Args:
        trace: :meth:`TraceRecorder.arrays`, or a loaded ``.npz``.
        delta: the ladder's ``delta`` (:func:`davs.ladder.ladder_delta` of the env's
            shaping scales; 0.1 with Eq. 6's).

    Raises:
        ValueError: an empty trace.
    """
    if len(trace["seed"]) == 0:
        raise ValueError("the trace holds no episode")
    ee = trace["ee_offset_world"]
    cam_end = _last_valid(trace["camera_pitch_yaw_deg"])
    ee_end = _last_valid(ee)
    extra: dict[str, Any] = {
        "camera_path_deg": _stats(_camera_path_deg(trace["camera_pitch_yaw_deg"])),
    }
    first = _first_step(trace["cube_fraction"])
    extra["episodes_with_cube_pixel"] = int(np.sum(~np.isnan(first)))
    if extra["episodes_with_cube_pixel"]:
        extra["first_cube_pixel_step"] = _stats(first[~np.isnan(first)])
    for key in ("mouth_area", "potential"):
        x = trace.get(key)
        if x is None or np.isnan(x[:, 0]).all():
            continue
        extra[f"{key}_birth"] = _stats(x[:, 0])
        extra[f"{key}_max"] = _stats(np.nanmax(x, axis=1))
        extra[f"{key}_final"] = _stats(_last_valid(x[..., None])[:, 0])
    if "potential_birth" in extra:
        for k, v in _potential_ladder(trace, delta).items():
            if not np.isnan(v).all():
                extra[f"potential_{k}"] = _stats(v[~np.isnan(v)])
    return {
        "episodes": int(len(trace["seed"])),
        "ee_max_lift": _stats(np.nanmax(ee[..., 2], axis=1)),
        "ee_max_displacement": _stats(np.nanmax(np.linalg.norm(ee, axis=-1), axis=1)),
        "ee_final_offset_x": _stats(ee_end[:, 0]),
        "ee_final_offset_y": _stats(ee_end[:, 1]),
        "ee_final_offset_z": _stats(ee_end[:, 2]),
        "camera_final_pitch_deg": _stats(cam_end[:, 0]),
        "camera_final_yaw_deg": _stats(cam_end[:, 1]),
        "max_cube_fraction": _stats(np.nanmax(trace["cube_fraction"], axis=1)),
        "max_ring_fraction": _stats(np.nanmax(trace["ring_fraction"], axis=1)),
        **extra,
    }


def write_trace(path: str | Path, trace: dict[str, np.ndarray]) -> Path:
    """Write ``trace`` as a compressed ``.npz`` (``np.load(path)`` reads it back), whole or
    not at all (:func:`davs.files.atomic_file`): a full disk leaves the old trace.

    Raises:
        davs.files.OutputError: the file could not be written.
    """
    # A file object: savez would append ".npz" to other names.
    with atomic_file(path, "wb") as fh:
        np.savez_compressed(fh, **trace)
    return Path(path)
