"""davs: interactive perception with deformable objects (Dynamic Active Vision Space).

Importing the package registers the Gymnasium environments ``CubeBagClean-v0`` and
``CubeBagObst-v0``.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_IDS = ("CubeBagClean-v0", "CubeBagObst-v0")

for _id, _cls in zip(ENV_IDS, ("CubeBagCleanEnv", "CubeBagObstEnv"), strict=True):
    if _id not in registry:
        register(id=_id, entry_point=f"davs.envs.cube_bag:{_cls}", max_episode_steps=None)

__all__ = ["ENV_IDS", "__version__"]
