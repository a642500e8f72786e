"""Training callbacks: episode monitor CSV, checkpoints, progress bar, timing, stop signal.

Monitor CSV (``OUT/monitor.csv``), one row per finished training episode, columns
:data:`MONITOR_COLUMNS`:

* ``timesteps``: the learner's env-step count when the episode ended (continues over
  ``--resume``);
* ``episode``: running episode index of the run; ``env``: worker index;
* ``return``: undiscounted episode return; ``discounted_return``: ``sum_t gamma^t r_t`` with
  the PPO config's gamma (the paper's "total discounted reward", Fig. 4);
* ``length``: steps; ``success``: 0/1; ``sim_failure``: empty or the failure text;
* ``davs_fallback``: DAVS fallback steps in the episode (always 0 for other methods);
* ``wall_seconds``: training wall time of the run when the episode ended.
"""

from __future__ import annotations

import csv
import logging
import os
import time
from collections import deque
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from davs.experiments.checkpoint import prune_checkpoints, save_checkpoint
from davs.experiments.config import TrainConfig
from davs.experiments.monitor_csv import MONITOR_COLUMNS, read_monitor, truncate_monitor
from davs.files import writing
from davs.stop import StopFlag

__all__ = [
    "MONITOR_COLUMNS",
    "BudgetReached",
    "CheckpointCallback",
    "EpisodeBudgetCallback",
    "MonitorCallback",
    "ProgressCallback",
    "StopFlag",
    "StopTraining",
    "TimingCallback",
    "read_monitor",
    "truncate_monitor",
]

log = logging.getLogger(__name__)


class StopTraining(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised at a rollout start (before any env step) to end ``learn`` after a stop
    request's checkpoint (``CheckpointCallback(stop_raises=True)``)."""


class BudgetReached(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised at a rollout start (before any env step) when an episode budget is reached;
    the run ends as finished."""


class MonitorCallback(BaseCallback):
    """Append a CSV row per finished episode and log episode statistics to TensorBoard.

    Args:
        path: CSV file (created with a header, or appended to).
        episode_offset: index of the first episode written by this session.
        wall_offset: training wall seconds of earlier sessions (for ``wall_seconds``).
    """

    def __init__(self, path: str | Path, episode_offset: int = 0, wall_offset: float = 0.0):
        super().__init__()
        self.path = Path(path)
        self.episode = int(episode_offset)
        self.wall_offset = float(wall_offset)
        self._t0 = time.perf_counter()
        self._fh = None
        self._writer = None
        self.success = deque(maxlen=100)
        self.disc = deque(maxlen=100)
        self.failures = 0
        self.fallback_steps = 0

    @property
    def wall_seconds(self) -> float:
        return self.wall_offset + time.perf_counter() - self._t0

    def _on_training_start(self) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        # A full disk is an OutputError naming the CSV (the OS's error names no file).
        with writing(self.path):
            self._fh = open(self.path, "a", newline="")  # noqa: SIM115 - closed at the end
            self._writer = csv.writer(self._fh)
            if new:
                self._writer.writerow(MONITOR_COLUMNS)
                self._fh.flush()
        self._t0 = time.perf_counter()

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", ())
        for i, info in enumerate(infos):
            st = info.get("episode_stats")
            if st is None:
                continue
            fail = st.get("sim_failure") or ""
            with writing(self.path):
                self._writer.writerow([
                    self.num_timesteps, self.episode, i, f"{st['return']:.6g}",
                    f"{st['discounted_return']:.6g}", st["length"], int(st["success"]),
                    fail.replace("\n", " "), st.get("davs_fallback", 0),
                    f"{self.wall_seconds:.2f}",
                ])
            self.episode += 1
            self.success.append(float(st["success"]))
            self.disc.append(float(st["discounted_return"]))
            self.failures += int(bool(fail))
            self.fallback_steps += int(st.get("davs_fallback", 0))
        if infos and any("episode_stats" in x for x in infos):
            with writing(self.path):
                self._fh.flush()
        return True

    def _on_rollout_end(self) -> None:
        if self.success:
            self.logger.record("rollout/success_rate", float(np.mean(self.success)))
            self.logger.record("rollout/ep_disc_return_mean", float(np.mean(self.disc)))
        self.logger.record("rollout/sim_failures", self.failures)
        self.logger.record("rollout/davs_fallback_steps", self.fallback_steps)

    def close(self) -> None:
        """Close the CSV (idempotent); also called when training ends or is interrupted."""
        if self._fh is not None:
            fh, self._fh = self._fh, None
            with writing(self.path):
                fh.close()

    def _on_training_end(self) -> None:
        self.close()


class CheckpointCallback(BaseCallback):
    """Save a checkpoint every ``minutes`` of wall time, at the start of a rollout (so the
    saved policy has been updated with every sample counted in ``num_timesteps``), and stop
    training when ``stop`` is set.

    A stop is exact: the rollout under way is finished and trained on, then the checkpoint
    is saved at the next rollout's start (:attr:`stop_checkpoint`), and training stops at
    that rollout's first step. Resuming from it continues the same sequence of rollouts as
    an uninterrupted run: no collected step is dropped or counted twice.

    Args:
        run_dir: the run directory (checkpoints go to ``run_dir/checkpoints/step_N``).
        config: the run's config (stored in each checkpoint's ``meta.json``).
        minutes: interval.
        keep: periodic checkpoints kept.
        wall_seconds: callable returning the run's training wall time so far.
        stop: a :class:`StopFlag` (or None).
        stop_raises: after the stop checkpoint raise :class:`StopTraining` at once, so that
            the env takes no further step (a robot); otherwise SB3 takes one step, which is
            discarded, and stops there.
    """

    def __init__(self, run_dir: str | Path, config: TrainConfig, minutes: float, keep: int,
                 wall_seconds, stop: StopFlag | None = None, stop_raises: bool = False):
        super().__init__()
        self.run_dir = Path(run_dir)
        self.config = config
        self.interval = 60.0 * float(minutes)
        self.keep = int(keep)
        self.wall_seconds = wall_seconds
        self.stop = stop
        self.stop_raises = bool(stop_raises)
        self._last = time.perf_counter()
        self.saved: list[Path] = []
        #: the checkpoint saved at the rollout boundary after a stop request (None: none)
        self.stop_checkpoint: Path | None = None
        #: ``num_timesteps`` of :attr:`stop_checkpoint`
        self.stop_timesteps: int | None = None

    def save(self, kind: str = "periodic") -> Path:
        d = self.run_dir / "checkpoints" / f"step_{self.model.num_timesteps:09d}"
        path = save_checkpoint(self.model, self.model.get_vec_normalize_env(), d,
                               config=self.config, kind=kind, wall_seconds=self.wall_seconds())
        prune_checkpoints(self.run_dir, self.keep)
        self.saved.append(path)
        self._last = time.perf_counter()
        return path

    def _on_training_start(self) -> None:
        self._last = time.perf_counter()

    def _on_rollout_start(self) -> None:
        if self.stop is not None and self.stop.requested:
            if self.stop_checkpoint is None:
                self.stop_timesteps = int(self.model.num_timesteps)
                self.stop_checkpoint = self.save(kind="interrupt")
            if self.stop_raises:
                raise StopTraining
            return
        if time.perf_counter() - self._last >= self.interval and self.model.num_timesteps > 0:
            self.save()

    def _on_step(self) -> bool:
        # Go on to the rollout boundary; stop at the first step after the boundary save.
        return self.stop_checkpoint is None


class EpisodeBudgetCallback(BaseCallback):
    """End training at the first rollout boundary at which the run has finished at least
    ``episodes`` episodes (counted by ``monitor``, over all sessions): raises
    :class:`BudgetReached` at that rollout's start, before any env step."""

    def __init__(self, monitor: MonitorCallback, episodes: int) -> None:
        super().__init__()
        self.monitor = monitor
        self.episodes = int(episodes)

    def _on_rollout_start(self) -> None:
        if self.monitor.episode >= self.episodes:
            log.info("episode budget reached: %d episodes at %d steps", self.monitor.episode,
                     self.model.num_timesteps)
            raise BudgetReached

    def _on_step(self) -> bool:
        return True


class TimingCallback(BaseCallback):
    """Learner-side wall time: collecting rollouts (env steps incl. policy inference and IPC)
    versus the PPO update (``train()``, measured between a rollout's end and the next one's
    start, and from the last rollout's end to the end of training)."""

    def __init__(self) -> None:
        super().__init__()
        self.rollout_seconds = 0.0
        self.update_seconds = 0.0
        self.steps = 0
        self._t_start: float | None = None
        self._t_end: float | None = None
        self._t0 = 0.0

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()
        self._steps0 = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        now = time.perf_counter()
        if self._t_end is not None:
            self.update_seconds += now - self._t_end
            self._t_end = None
        self._t_start = now

    def _on_rollout_end(self) -> None:
        now = time.perf_counter()
        if self._t_start is not None:
            self.rollout_seconds += now - self._t_start
        self._t_start = None
        self._t_end = now
        steps = self.model.num_timesteps - self._steps0
        elapsed = now - self._t0
        if elapsed > 0:
            self.logger.record("time/env_steps_per_s_session", steps / elapsed)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.finish()

    def finish(self) -> None:
        """Book the open rollout or update phase (idempotent); also called when training is
        interrupted, when SB3 does not run its end-of-training hooks."""
        now = time.perf_counter()
        if self._t_end is not None:
            self.update_seconds += now - self._t_end
            self._t_end = None
        if self._t_start is not None:
            self.rollout_seconds += now - self._t_start
            self._t_start = None
        self.steps = self.model.num_timesteps - self._steps0


class LearnerThreadsCallback(BaseCallback):
    """Torch threads of the learner: one while the workers collect a rollout, ``update``
    during the PPO update.

    In synchronous PPO the workers wait for actions while the learner updates, so their
    cores are free then; while they step, a second learner thread would only take a core
    from a worker.
    """

    def __init__(self, update: int) -> None:
        super().__init__()
        self.update = max(1, int(update))

    def _set(self, n: int) -> None:
        import torch

        torch.set_num_threads(n)

    def _on_rollout_start(self) -> None:
        self._set(1)

    def _on_rollout_end(self) -> None:
        self._set(self.update)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self._set(1)


class ProgressCallback(BaseCallback):
    """A tqdm progress bar over the run's step budget with steps/s and the recent success
    rate (to stderr; only when the caller asks, i.e. the CLI)."""

    def __init__(self, total_steps: int, monitor: MonitorCallback | None = None) -> None:
        super().__init__()
        self.total = int(total_steps)
        self.monitor = monitor
        self.pbar = None
        self._n = 0

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.pbar = tqdm(total=self.total, initial=self.model.num_timesteps, unit="step",
                         dynamic_ncols=True, smoothing=0.05, mininterval=1.0,
                         disable=os.environ.get("DAVS_NO_PROGRESS") == "1")

    def _on_step(self) -> bool:
        self.pbar.update(self.training_env.num_envs)
        self._n += 1
        if self.monitor is not None and self._n % 50 == 0 and self.monitor.success:
            self.pbar.set_postfix(success=f"{np.mean(self.monitor.success):.2f}",
                                  episodes=self.monitor.episode, refresh=False)
        return True

    def _on_training_end(self) -> None:
        if self.pbar is not None:
            self.pbar.close()
