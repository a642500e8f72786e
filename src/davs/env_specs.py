"""The env ids of the package: the one place that says which id has the obstacle, which
task version it runs, and which ids are one task (:data:`SAME_TASK`).

Pure Python (no pybullet): ``import davs`` registers these ids with Gymnasium through it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ALL_ENV_IDS", "DEPRECATION_REASONS", "ENV_IDS", "LATEST_VERSION", "SAME_TASK",
           "EnvSpec", "SPECS", "env_id_for", "env_spec", "same_task", "task_id"]

#: the newest task version; older versions stay registered, deprecated
LATEST_VERSION = 5

#: sets of env ids that are one task: the same scenes, observations and rewards, bit for bit
#: (tests/test_task_versions.py pins every pair of a set by its episodes' fingerprints).
#: ``davs report`` pools the results of a set's ids under its newest id (:func:`task_id`).
#: A new version that leaves a task unchanged joins its set here.
SAME_TASK: tuple[tuple[str, ...], ...] = (
    ("CubeBagClean-v3", "CubeBagClean-v4", "CubeBagClean-v5"),
)

#: why each older task version is deprecated (``gym.make`` warns with it)
DEPRECATION_REASONS: dict[int, str] = {
    0: "its task can be solved without opening the bag",
    1: ("its reset takes some 28 env steps and starts the episode with the bag still "
        "swinging; v2 lays the cube in and starts at rest"),
    2: ("its reward pays nothing for the some 40 actions that open the bag: the rim is "
        "visible before anything moves and opening hides it (the ring term punishes "
        "opening); v3's lid tote pays for every step of the solution"),
    3: ("CubeBagObst-v3's disc lets the fixed camera birth reach a succeeding view in 14 "
        "camera actions in one scene (property T4 asks at least 15); v4 moves the disc "
        "0.1 units further towards the far wall. CubeBagClean-v4 is CubeBagClean-v3 "
        "unchanged: the same scenes, observations and rewards"),
    4: ("CubeBagObst-v4's reward is no ladder: with the camera at the oracle's look pose the "
        "opening pays nothing for its first 14-24 actions, and on the oracle's way Phi falls "
        "by up to 2.16 while the lid folds against the disc; v5's disc is smaller, higher "
        "and out of the lid's way. CubeBagClean-v5 is CubeBagClean-v4 unchanged: the same "
        "scenes, observations and rewards"),
}


@dataclass(frozen=True)
class EnvSpec:
    """One registered env id.

    Attributes:
        env_id: the Gymnasium id, ``<Name>-v<version>``.
        obstacle: whether the scene has the disc over the bag (CubeBagObst).
        version: the task version (see the task sheet's version history).
        entry_point: ``module:Class`` for Gymnasium.
    """

    env_id: str
    obstacle: bool
    version: int
    entry_point: str

    @property
    def deprecated(self) -> bool:
        return self.version < LATEST_VERSION


def _spec(name: str, obstacle: bool, version: int) -> EnvSpec:
    cls = f"{name}Env" if version == LATEST_VERSION else f"{name}V{version}Env"
    return EnvSpec(f"{name}-v{version}", obstacle, version, f"davs.envs.cube_bag:{cls}")


#: every registered id, newest first
SPECS: dict[str, EnvSpec] = {
    s.env_id: s
    for s in (
        _spec("CubeBagClean", False, 5),
        _spec("CubeBagObst", True, 5),
        _spec("CubeBagClean", False, 4),
        _spec("CubeBagObst", True, 4),
        _spec("CubeBagClean", False, 3),
        _spec("CubeBagObst", True, 3),
        _spec("CubeBagClean", False, 2),
        _spec("CubeBagObst", True, 2),
        _spec("CubeBagClean", False, 1),
        _spec("CubeBagObst", True, 1),
        _spec("CubeBagClean", False, 0),
        _spec("CubeBagObst", True, 0),
    )
}

#: the current ids (what the CLI offers by default)
ENV_IDS: tuple[str, ...] = tuple(k for k, s in SPECS.items() if not s.deprecated)
#: current and deprecated ids
ALL_ENV_IDS: tuple[str, ...] = tuple(SPECS)


def env_spec(env_id: str) -> EnvSpec:
    """The spec of ``env_id``; ``ValueError`` naming the known ids otherwise."""
    try:
        return SPECS[env_id]
    except (KeyError, TypeError):
        raise ValueError(f"unknown env id {env_id!r}; choose one of {list(ALL_ENV_IDS)}") from None


def env_id_for(obstacle: bool, version: int = LATEST_VERSION) -> str:
    """The id of the env with (or without) the obstacle at task ``version``."""
    for s in SPECS.values():
        if s.obstacle == bool(obstacle) and s.version == version:
            return s.env_id
    raise ValueError(f"no env with obstacle={obstacle} at task version {version}")


def same_task(env_id: str) -> tuple[str, ...]:
    """The ids that are one task with ``env_id`` (:data:`SAME_TASK`), oldest first;
    ``(env_id,)`` when it is declared equal to no other (an id this davs does not know
    included)."""
    for ids in SAME_TASK:
        if env_id in ids:
            return tuple(sorted(ids, key=lambda i: SPECS[i].version))
    return (env_id,)


def task_id(env_id: str) -> str:
    """The id that names ``env_id``'s task: the newest id of its :data:`SAME_TASK` set,
    ``env_id`` itself otherwise."""
    return same_task(env_id)[-1]
