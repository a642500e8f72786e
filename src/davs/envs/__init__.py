"""Gymnasium environments of the bag task: CubeBagClean-v5, CubeBagObst-v5 (v0-v4 deprecated)."""

from davs.envs.config import ALLOWED, CubeBagConfig

__all__ = ["ALLOWED", "CubeBagConfig"]
