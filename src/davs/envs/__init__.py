"""Gymnasium environments of the bag task (CubeBagClean-v0, CubeBagObst-v0)."""

from davs.envs.config import ALLOWED, CubeBagConfig

__all__ = ["ALLOWED", "CubeBagConfig"]
