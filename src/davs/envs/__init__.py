"""Gymnasium environments of the bag task (CubeBagClean-v2, CubeBagObst-v2; v1, v0 deprecated)."""

from davs.envs.config import ALLOWED, CubeBagConfig

__all__ = ["ALLOWED", "CubeBagConfig"]
