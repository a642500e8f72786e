"""Gymnasium environments of the bag task (CubeBagClean-v1, CubeBagObst-v1; v0 deprecated)."""

from davs.envs.config import ALLOWED, CubeBagConfig

__all__ = ["ALLOWED", "CubeBagConfig"]
