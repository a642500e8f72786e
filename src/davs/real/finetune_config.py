"""The parameters of ``davs finetune`` (``config.json``'s ``finetune`` block).

Apart from :mod:`davs.real.finetune` because the CLI builds its parser from these defaults,
and building the parser must not import torch or Stable-Baselines3 (``davs report`` and
``davs grid --status`` run without them).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from davs import __version__
from davs.real.config import BACKENDS

__all__ = ["DEFAULT_N_STEPS", "RESETS", "FinetuneConfig"]

#: ``--reset`` choices
RESETS = ("scripted", "operator")
#: PPO steps per update on the rig (module docstring)
DEFAULT_N_STEPS = 128


@dataclass(frozen=True)
class FinetuneConfig:
    """The fine-tuning parameters (``config.json``'s ``finetune`` block).

    Attributes:
        source: the checkpoint fine-tuned (as given).
        source_num_timesteps: its step count.
        backend: ``sim`` or ``ur``.
        episodes: the episode budget (may grow on ``--resume``).
        n_steps: PPO steps per update.
        reset: ``scripted`` or ``operator``.
        scene_seed_start: seed of episode 0's reset.
        rig: the rig config (``RealConfig.to_dict()``).
        version: ``davs.__version__``.
    """

    source: str
    source_num_timesteps: int
    backend: str = "sim"
    episodes: int = 100
    n_steps: int = DEFAULT_N_STEPS
    reset: str = "scripted"
    scene_seed_start: int = 1_000_000
    rig: dict[str, Any] = dataclasses.field(default_factory=dict)
    version: str = __version__

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend={self.backend!r}; choose one of {list(BACKENDS)}")
        if self.reset not in RESETS:
            raise ValueError(f"reset={self.reset!r}; choose one of {list(RESETS)}")
        for name, low in (("episodes", 1), ("n_steps", 2), ("scene_seed_start", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FinetuneConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown finetune options {unknown}")
        return cls(**d)
