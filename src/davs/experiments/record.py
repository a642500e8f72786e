"""Record one episode of a policy: video and the paper's Fig. 5 filmstrip.

:func:`record_episode` runs the policy deterministically on scene ``seed`` and writes to
``out_dir``:

* ``<policy>_episode_seed<S>.mp4`` (GIF if no ffmpeg backend works): the camera's colour
  view beside the third-person view (both annotated, :mod:`davs.viz.scene_view`; the
  third-person view cropped once for the episode to what it used), each step shown for a
  quarter of a second at 12 frames per second, with the step count, a success marker and
  the scene's legend (:func:`davs.viz.media.video_frame`);
* ``<policy>_filmstrip_seed<S>.png``: ``frames`` intermediate frames (camera view above a
  third-person view) with an arrow under each showing how the camera moves next, drawn in the
  camera's own image frame (up = the sphere's local ``up`` tangent = image up, right = the
  ``side`` tangent = image right; length relative to one maximal camera step), like the arrows
  of the paper's Fig. 5; with ``davs_view`` a row of 3-D DAVS pictures
  (:func:`davs.viz.davs_plot.plot_davs`) of the same frames;
* ``<policy>_episode_seed<S>.json``: the episode's result and per-step camera pose.

``<policy>`` (:func:`policy_label`) names what was recorded - ``davs_seed0`` for a checkpoint
of method ``davs`` trained with seed 0, ``davs_w0.5_seed1`` at another omega, ``oracle`` for a
scripted policy - so that several policies recorded into one folder keep their files.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from davs.experiments.evaluate import load_agent, run_episode
from davs.viz.media import LazyFrames, legend_handles, video_frame, write_video
from davs.viz.scene_view import (
    LegendEntry,
    ViewPicture,
    camera_view,
    crop_to_content,
    scene_legend,
    third_person_view,
)

__all__ = ["policy_label", "record_episode"]

log = logging.getLogger(__name__)


def _moves(poses: np.ndarray, max_step: float) -> np.ndarray:
    """``(T, 2)`` camera moves ``(up, side)`` from step k to k+1 in units of one max step.

    ``up`` is the elevation change (``-d pitch``) and ``side`` the yaw change times
    ``cos(elevation)``, i.e. the tangent displacement in the local frame (small steps).
    """
    out = np.zeros((len(poses), 2))
    for k in range(len(poses) - 1):
        p0, y0 = poses[k]
        p1, y1 = poses[k + 1]
        out[k] = (-(p1 - p0) / max_step, (y1 - y0) * math.cos(-p0) / max_step)
    return out


def _filmstrip(cams, thirds, moves, idx, davs_list, soi_list, omega, path: Path,
               title: str, legend: list[LegendEntry]) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(idx)
    rows = 3 + (1 if davs_list is not None else 0)
    ratios = [1.0, 1.0, 0.6] + ([1.1] if davs_list is not None else [])
    fig = Figure(figsize=(2.1 * n, 2.1 * sum(ratios)))
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(rows, n, height_ratios=ratios, hspace=0.08, wspace=0.05)
    for j, k in enumerate(idx):
        ax = fig.add_subplot(gs[0, j])
        ax.imshow(cams[k])
        ax.set_title(f"t = {k}", fontsize=9)
        ax2 = fig.add_subplot(gs[1, j])
        ax2.imshow(thirds[k])
        ax3 = fig.add_subplot(gs[2, j])
        du, ds = moves[k]
        ax3.set_xlim(-1.1, 1.1)
        ax3.set_ylim(-1.1, 1.1)
        ax3.set_aspect("equal")
        n = math.hypot(du, ds)
        if n > 1e-3:
            # direction exact; length = step / max_step, drawn at least 0.35 to stay visible
            s = max(n, 0.35) / n
            ax3.annotate("", xy=(s * ds, s * du), xytext=(-0.0, 0.0),
                         arrowprops={"arrowstyle": "-|>,head_width=0.4,head_length=0.6",
                                     "lw": 2.5, "color": "tab:blue"})
        else:
            ax3.plot([0], [0], "o", color="tab:blue", ms=4)
        for a in (ax, ax2, ax3):
            a.set_xticks([])
            a.set_yticks([])
        for s in ax3.spines.values():
            s.set_visible(False)
        if davs_list is not None:
            ax4 = fig.add_subplot(gs[3, j], projection="3d")
            d = davs_list[k]
            if d is None:
                ax4.set_axis_off()
                ax4.set_title("DAVS undefined", fontsize=7)
            else:
                from davs.viz.davs_plot import plot_davs

                plot_davs(d, soi_list[k], ax=ax4, omega=omega, title="", legend=False)
                ax4.set_xticks([])
                ax4.set_yticks([])
                ax4.set_zticks([])
                ax4.set_xlabel("")
                ax4.set_ylabel("")
                ax4.set_zlabel("")
    for r, lab in enumerate(["camera view", "third person", "camera move"]):
        fig.axes[r].set_ylabel(lab, fontsize=8)
    if davs_list is not None:
        from davs.viz.davs_plot import davs_legend_handles

        # The DAVS row's own legend, beside it: every element its pictures draw.
        fig.legend(handles=davs_legend_handles(omega, True), loc="center left", fontsize=6,
                   frameon=False, bbox_to_anchor=(0.91, 0.14))
    fig.suptitle(title, fontsize=9)
    fig.legend(handles=legend_handles(legend), loc="upper center", ncol=min(len(legend), 4),
               fontsize=8, frameon=False, bbox_to_anchor=(0.5, 0.0))
    fig.savefig(path, dpi=100, bbox_inches="tight")
    return path


def policy_label(agent: Any) -> str:
    """The file-name prefix of a recorded policy: ``<method>[_w<omega>][_seed<k>]``, omega
    only when it is not 1 (the paper's DAVS) and the training seed only for a checkpoint."""
    label = agent.name
    if agent.omega is not None and float(agent.omega) != 1.0:
        label += f"_w{float(agent.omega):g}"
    if agent.checkpoint is not None:
        label += f"_seed{agent.checkpoint.config.seed}"
    return label


def record_episode(
    checkpoint: str | Path | None = None,
    *,
    policy: str | None = None,
    env_id: str | None = None,
    seed: int = 0,
    out_dir: str | Path = "runs/record",
    overrides: dict[str, Any] | None = None,
    davs_view: bool = False,
    frames: int = 6,
    size: int = 480,
    fps: int = 12,
    repeat: int = 3,
) -> dict[str, Any]:
    """Record one episode (module docstring); returns ``{"episode", "files"}``.

    Args:
        checkpoint, policy, env_id, seed, overrides: what to run, as for
            :func:`davs.experiments.evaluate.load_agent`.
        out_dir: where to write.
        davs_view: add a row of DAVS pictures to the filmstrip.
        frames: the filmstrip's frames.
        size: each view's side in the video and filmstrip (px).
        fps: the video's frame rate.
        repeat: video frames per step (the last step is held four times as long).

    Raises:
        CheckpointError: unusable checkpoint.
        ValueError: bad arguments.
    """
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    if not (32 <= size <= 1024):
        raise ValueError(f"size must be in [32, 1024], got {size}")
    agent = load_agent(checkpoint, policy, env_id, overrides, seed=seed)
    env = agent.make_env()
    base = env.unwrapped
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cams: list[np.ndarray] = []
    thirds: list[ViewPicture] = []
    legend: list[LegendEntry] = []
    poses: list[np.ndarray] = []
    stamps: list[tuple[int, bool]] = []
    infos: list[dict[str, Any]] = []
    max_step = [math.radians(agent.env_config.camera_max_step_deg)]

    def on_step(obs, info, action) -> None:
        if not legend:
            legend.extend(scene_legend(base))
        cams.append(camera_view(base, size))
        # Rendered larger than shown: the crop to the episode's content keeps it sharp.
        thirds.append(third_person_view(base, round(1.5 * size)))
        poses.append(np.asarray(info["camera_pitch_yaw"], dtype=float).copy())
        stamps.append((int(info["t"]), bool(info["success"])))
        max_step[0] = float(info.get("camera_max_step", max_step[0]))
        if davs_view:
            infos.append({k: info[k] for k in ("soi_world", "camera_world", "focus_world",
                                               "sphere_radius")})

    try:
        ep = run_episode(agent, env, seed, on_step=on_step)
    finally:
        env.close()
    files: dict[str, str] = {}
    label, stem = policy_label(agent), f"seed{seed}"
    crops, _ = crop_to_content(thirds, size)
    name = agent.name + (f" (ω={agent.omega:g})" if agent.omega is not None else "")
    scene = f"{name} on {agent.env_id}, scene {seed}"
    # The filmstrip's order: the camera first.
    video = LazyFrames(len(cams), lambda i: video_frame(
        [("perceiver's camera", cams[i]), ("third person", crops[i])], *stamps[i], legend,
        caption=scene))
    files["video"] = str(write_video(video, out / f"{label}_episode_{stem}.mp4", fps,
                                     repeat=repeat, hold=4 * repeat))
    pose_arr = np.array(poses)
    moves = _moves(pose_arr, max_step[0])
    idx = np.unique(np.linspace(0, len(cams) - 1, min(frames, len(cams))).round().astype(int))
    davs_list = soi_list = None
    if davs_view:
        from davs.geometry.davs import build_davs

        davs_list, soi_list = [], []
        for inf in infos:
            try:
                davs_list.append(build_davs(inf["soi_world"], inf["camera_world"],
                                            inf["focus_world"], inf["sphere_radius"]))
            except ValueError:
                davs_list.append(None)
            soi_list.append(inf["soi_world"])
    title = f"{scene}: {'success' if ep.success else 'no success'} in {ep.length} steps"
    files["filmstrip"] = str(_filmstrip(cams, crops, moves, list(idx), davs_list, soi_list,
                                        agent.omega if agent.omega is not None else 1.0,
                                        out / f"{label}_filmstrip_{stem}.png", title, legend))
    js = out / f"{label}_episode_{stem}.json"
    with open(js, "w") as fh:
        json.dump({"episode": asdict(ep), "method": agent.name, "omega": agent.omega,
                   "env_id": agent.env_id, "env": agent.env_config.to_dict(),
                   "camera_pitch_yaw_deg": np.degrees(pose_arr).round(3).tolist(),
                   "filmstrip_steps": [int(i) for i in idx]}, fh, indent=1)
    files["episode"] = str(js)
    return {"episode": asdict(ep), "files": files}
