"""Run scripted episodes in a bag env and write what a person would look at.

:func:`run_demo` rolls out a scripted policy (``oracle`` or ``random``) on seeds
``seed .. seed + episodes - 1``, records the first episode as a video and a filmstrip PNG,
both showing the annotated third-person view beside (in the filmstrip: over) the
perceiver's camera view (:mod:`davs.viz.scene_view`), and returns per-episode results. It
never prints; the CLI does.

The third-person view is rendered from the env's fixed framing and cropped, once for the
episode, to what the episode used (:func:`~davs.viz.scene_view.crop_to_content`). The
video (``episode0_camera.mp4``; a GIF if no ffmpeg backend works) is H.264 with
``VIDEO_PX`` px views, 12 frames per second, each step shown for a quarter of a second and
the last one held for two.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import davs  # noqa: F401 - registers the envs
from davs.env_specs import ENV_IDS
from davs.experiments.evaluate import Agent, EvalEpisode, run_episode, summarize
from davs.files import write_json_atomic
from davs.methods.scripted import make_scripted
from davs.viz.media import LazyFrames, legend_handles, video_frame, write_video
from davs.viz.scene_view import (
    LegendEntry,
    ViewPicture,
    camera_view,
    crop_to_content,
    scene_legend,
    third_person_view,
)

__all__ = ["VIDEO_PX", "DemoResult", "run_demo"]

#: side (px) of each view in the video and the filmstrip
VIDEO_PX = 480
#: side (px) the third-person view is rendered at before its crop to the episode's content
_RENDER_PX = 720
#: video frames per step, and video frames the last step is held
_REPEAT, _HOLD = 3, 24

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoResult:
    """The demo's episodes (:class:`~davs.experiments.evaluate.EvalEpisode`) and written files."""

    episodes: list[EvalEpisode]
    files: dict[str, str] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return summarize(self.episodes)


def _write_filmstrip(frames: list[tuple[np.ndarray, np.ndarray, int, bool]],
                     legend: list[LegendEntry], title: str, out_dir: str, n: int = 6) -> str:
    """The third-person view over the camera view at ``n`` steps, with the step count, a
    success marker, a title and the scene's legend (the layout of ``davs record``'s
    filmstrip)."""
    # A bare Figure (no pyplot): library code must not switch the global backend.
    from matplotlib.figure import Figure

    idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
    fig = Figure(figsize=(2.6 * len(idx), 6.3))
    axes = fig.subplots(2, len(idx), squeeze=False)
    for j, i in enumerate(idx):
        third, cam, t, success = frames[i]
        axes[0, j].imshow(third)
        axes[1, j].imshow(cam)
        axes[0, j].set_title(f"t = {t}" + ("  ✓ success" if success else ""), fontsize=10,
                             color="green" if success else "black")
        for ax in axes[:, j]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_ylabel("third person", fontsize=10)
    axes[1, 0].set_ylabel("perceiver's camera", fontsize=10)
    fig.suptitle(title, fontsize=11)
    fig.legend(handles=legend_handles(legend), loc="lower center", ncol=min(len(legend), 4),
               fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.09, 1, 1), h_pad=0.4, w_pad=0.4)
    path = os.path.join(out_dir, "episode0_filmstrip.png")
    fig.savefig(path, dpi=100)
    return path


def run_demo(
    env_id: str = ENV_IDS[0],
    policy: str = "oracle",
    episodes: int = 20,
    seed: int = 0,
    out_dir: str | None = "runs/demo",
    video: bool = True,
    env_kwargs: dict[str, Any] | None = None,
    fps: int = 12,
    on_episode: Callable[[EvalEpisode], None] | None = None,
) -> DemoResult:
    """Roll out ``policy`` for ``episodes`` episodes; see the module docstring.

    Args:
        env_id: a registered env id.
        policy: ``"oracle"`` or ``"random"``.
        episodes: number of episodes (seeds ``seed .. seed + episodes - 1``).
        seed: first scene seed (the random policy's own generator is seeded with it too).
        out_dir: where to write ``episodes.json`` and media (None: write nothing).
        video: record episode 0 (video and filmstrip).
        env_kwargs: passed to ``gym.make``.
        fps: the video's frame rate (each step is shown for 3 frames, the last for 27).
        on_episode: called with each episode as it ends.

    Episodes run through :func:`davs.experiments.evaluate.run_episode` and are summarised by
    :func:`davs.experiments.evaluate.summarize`, as in ``davs evaluate``: an episode ended by a
    simulation failure counts as a failure of length ``max_steps``.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    make_scripted(policy)  # validate the name before building a world
    env = gym.make(env_id, **(env_kwargs or {})).unwrapped
    results: list[EvalEpisode] = []
    thirds: list[ViewPicture] = []
    cams: list[np.ndarray] = []
    stamps: list[tuple[int, bool]] = []
    legend: list[LegendEntry] = []
    try:
        pol = make_scripted(policy, seed=seed, obstacle=bool(env.config.obstacle),
                            task_version=env.config.task_version)
        agent = Agent(policy, env_id, env.config, None, pol, pol.reset)
        for k in range(episodes):
            record = video and out_dir is not None and k == 0

            def on_step(obs: dict, info: dict, action: np.ndarray | None,
                        record: bool = record) -> None:
                if record:
                    t, ok = int(info["t"]), bool(info["success"])
                    if not legend:
                        legend.extend(scene_legend(env))
                    thirds.append(third_person_view(env, _RENDER_PX))
                    cams.append(camera_view(env, VIDEO_PX))
                    stamps.append((t, ok))

            ep = run_episode(agent, env, seed + k, on_step=on_step)
            results.append(ep)
            log.info("episode %d: success=%s length=%d reward=%.1f", k, ep.success, ep.length,
                     ep.reward)
            if on_episode is not None:
                on_episode(ep)
    finally:
        env.close()
    files: dict[str, str] = {}
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
        if thirds:
            # One crop for the episode: the view keeps still and holds all that happened.
            crops, _ = crop_to_content(thirds, VIDEO_PX)
            strip = [(th, c, t, ok) for th, c, (t, ok) in zip(crops, cams, stamps, strict=True)]
            first = results[0]
            scene = f"{policy} on {env_id}, scene {first.seed}"
            video_frames = LazyFrames(len(strip), lambda i: video_frame(
                [("third person", strip[i][0]), ("perceiver's camera", strip[i][1])],
                strip[i][2], strip[i][3], legend, caption=scene))
            files["video"] = str(write_video(video_frames,
                                             os.path.join(out_dir, "episode0_camera.mp4"),
                                             fps, repeat=_REPEAT, hold=_HOLD))
            title = f"{scene}: " + ("success" if first.success else "no success") + \
                f" in {first.length} steps"
            files["filmstrip"] = _write_filmstrip(strip, legend, title, out_dir)
        path = os.path.join(out_dir, "episodes.json")
        old = _described(path)
        write_json_atomic(path, {
            "env": env_id,
            "policy": policy,
            "env_kwargs": env_kwargs or {},
            "summary": summarize(results),
            "episodes": [asdict(e) for e in results],
        })
        if old is not None:
            # A second demo into one folder replaces the first one's results (and media).
            log.warning("replaced %s, which held %s, by this demo of %d episode(s) of %s on "
                        "%s", path, old, len(results), policy, env_id)
        files["episodes"] = path
    return DemoResult(results, files)


def _described(path: str) -> str | None:
    """What the ``episodes.json`` at ``path`` holds, for the warning that replaces it (None:
    no file there)."""
    if not os.path.exists(path):
        return None
    try:
        with open(path) as fh:
            d = json.load(fh)
        return f"{len(d['episodes'])} episode(s) of {d['policy']} on {d['env']}"
    except (OSError, ValueError, RecursionError, KeyError, TypeError):
        return "a file that is not a demo's results"
