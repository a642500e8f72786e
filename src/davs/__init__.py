"""davs: interactive perception with deformable objects (Dynamic Active Vision Space).

Importing the package registers the Gymnasium environments ``CubeBagClean-v5`` and
``CubeBagObst-v5``, and the deprecated v4, v3, v2, v1 and v0 of both (:mod:`davs.env_specs`).
"""

# The first statement (no ``from __future__`` import before it, which imports a module):
# before numpy and Gymnasium import, a Ctrl-C while they do is the command's to handle.
from davs import _boot

_boot.hold_if_command()

from gymnasium.envs.registration import register, registry  # noqa: E402

from davs.env_specs import ALL_ENV_IDS, ENV_IDS, SPECS  # noqa: E402

__version__ = "0.3.0"

# No TimeLimit: the env truncates at its own max_steps, which gym.make(id, max_steps=N) may
# set above or below 200; its spec says that horizon (CubeBagEnv.spec).
for _spec in SPECS.values():
    if _spec.env_id not in registry:
        register(id=_spec.env_id, entry_point=_spec.entry_point, max_episode_steps=None)

__all__ = ["ALL_ENV_IDS", "ENV_IDS", "__version__"]
