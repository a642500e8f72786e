"""Gymnasium environments of the bag task: CubeBagClean-v4, CubeBagObst-v4 (v0-v3 deprecated)."""

from davs.envs.config import ALLOWED, CubeBagConfig

__all__ = ["ALLOWED", "CubeBagConfig"]
