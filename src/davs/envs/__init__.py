"""Gymnasium environments of the bag task: CubeBagClean-v3, CubeBagObst-v3 (v0-v2 deprecated)."""

from davs.envs.config import ALLOWED, CubeBagConfig

__all__ = ["ALLOWED", "CubeBagConfig"]
