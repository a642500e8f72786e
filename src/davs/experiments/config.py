"""Configuration of the learning agents: frozen, JSON-serialisable dataclasses.

:class:`PPOConfig` holds every PPO hyperparameter (one place, logged with every run) and
:class:`TrainConfig` everything else a run needs to be repeated: the env id and its full
:class:`~davs.envs.config.CubeBagConfig`, the method, omega, seed, step budget, workers and
the package version. ``TrainConfig.from_dict(json.load(f))`` rebuilds what
``config.to_dict()`` wrote to ``config.json``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from davs import __version__
from davs.env_specs import ALL_ENV_IDS, ENV_IDS, env_spec
from davs.envs.config import CubeBagConfig, finite_number
from davs.methods.rules import METHODS, check_method, check_omega

__all__ = [
    "MAX_EPISODES",
    "MAX_N_ENVS",
    "MAX_SEED",
    "METHODS",
    "SCRIPTED_POLICIES",
    "PPOConfig",
    "TrainConfig",
    "check_method",
    "check_omega",
    "method_label",
]

#: scripted policies of :mod:`davs.methods.scripted`, evaluated through the same command
SCRIPTED_POLICIES: tuple[str, ...] = ("oracle", "random")

#: the widest layer a config may ask for (``net_arch``, ``features_dim``): two hidden layers
#: of 65_536 units are 4.3e9 weights (17 GB of float32) per head, beyond any machine that
#: trains these 64 px policies, so a wider one is a typo (an exponent), not a network
MAX_LAYER_WIDTH = 65_536
#: the largest ``|log_std_init|``: the Gaussian policy's float32 variance exp(2 x) is a
#: normal float32 (1.2e-38 .. 3.4e38) only for |x| < 43.6. Measured with SB3's PPO on a small
#: task: 45, 60 and 90 and -45, -60 and -110 raise in the first updates. Values inside can
#: still make training diverge (-25 and -40 did there, -30 and 38 did not): that is a poor
#: hyperparameter, which depends on the data, not an input that cannot work.
MAX_ABS_LOG_STD = 40.0
#: the largest training seed: SB3 seeds numpy's legacy generator with it
#: (``np.random.seed``), which takes no more than 2**32 - 1
MAX_SEED = 2**32 - 1
#: the most env workers of a run: each is a process with a PyBullet world; more than 64 is
#: a typo, not a machine these runs train on
MAX_N_ENVS = 64
#: the most episodes of one evaluation (``davs evaluate``, a plan's evaluations): 100 000
#: scenes are days of simulation at the env's some 100 steps/s; more is a typo (an
#: exponent), not an evaluation
MAX_EPISODES = 100_000


def _layer_width(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_LAYER_WIDTH


def method_label(method: str, omega: float | None) -> str:
    """Row label in the paper's tables: ``w/o DAVS``, ``DAVS (w=1)``, ``VS``, ``static``."""
    if method == "ppo":
        return "w/o DAVS"
    if method == "davs":
        w = 1.0 if omega is None else float(omega)
        return f"DAVS (ω={w:g})"
    if method == "vs":
        return "VS"
    if method == "static":
        return "static"
    return method


@dataclass(frozen=True)
class PPOConfig:
    """Stable-Baselines3 PPO hyperparameters (all methods use the same).

    Attributes:
        n_steps: rollout length per env worker (a rollout has ``n_steps * n_envs`` samples).
        batch_size: minibatch size of the PPO update.
        n_epochs: passes over each rollout.
        learning_rate: Adam step size (constant).
        gamma: discount factor; also used for the monitor's discounted return.
        gae_lambda: GAE lambda.
        clip_range: PPO ratio clip.
        ent_coef: entropy bonus.
        vf_coef: value-loss weight.
        max_grad_norm: gradient clipping.
        features_dim: output size of the Nature CNN on the image (Mnih et al. 2015), at most
            :data:`MAX_LAYER_WIDTH`.
        net_arch: widths of the hidden layers of the policy and value heads after the
            features (a list or tuple of ints in [1, :data:`MAX_LAYER_WIDTH`]).
        log_std_init: initial log standard deviation of the Gaussian policy, in
            [-:data:`MAX_ABS_LOG_STD`, :data:`MAX_ABS_LOG_STD`].
        norm_obs: normalise the vector observation keys with ``VecNormalize`` (never the
            image: the CNN divides the uint8 image by 255 itself).
        norm_reward: normalise rewards by the running std of the discounted return (rewards
            are ~100 (200 - t) on success, ~0-10 otherwise).
        clip_obs, clip_reward: ``VecNormalize`` clipping of normalised values.
    """

    n_steps: int = 256
    batch_size: int = 128
    n_epochs: int = 4
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    features_dim: int = 512
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0
    norm_obs: bool = True
    norm_reward: bool = True
    clip_obs: float = 10.0
    clip_reward: float = 10.0

    def __post_init__(self) -> None:
        for name in ("n_steps", "batch_size", "n_epochs"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if not _layer_width(self.features_dim):
            raise ValueError(f"features_dim must be an int in [1, {MAX_LAYER_WIDTH:_}], got "
                             f"{self.features_dim!r}")
        arch = self.net_arch
        # A list or tuple only: a string such as "64" would iterate as the layers (6, 4).
        if not isinstance(arch, list | tuple) or not all(_layer_width(x) for x in arch):
            raise ValueError(f"net_arch must be a list of ints in [1, {MAX_LAYER_WIDTH:_}] (the "
                             f"hidden layers' widths), got {arch!r}")
        object.__setattr__(self, "net_arch", tuple(arch))
        for name in ("learning_rate", "clip_range", "max_grad_norm", "clip_obs", "clip_reward"):
            v = getattr(self, name)
            if not (finite_number(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        for name in ("gamma", "gae_lambda"):
            v = getattr(self, name)
            if not (finite_number(v) and 0.0 < v <= 1.0):
                raise ValueError(f"{name} must be in (0, 1], got {v!r}")
        for name in ("ent_coef", "vf_coef"):
            v = getattr(self, name)
            if not (finite_number(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {v!r}")
        v = self.log_std_init
        if not (finite_number(v) and abs(v) <= MAX_ABS_LOG_STD):
            raise ValueError(f"log_std_init must be a number in [-{MAX_ABS_LOG_STD:g}, "
                             f"{MAX_ABS_LOG_STD:g}] (the policy's float32 variance exp(2 x) "
                             f"must stay a finite, non-zero number), got {v!r}")
        for name in ("norm_obs", "norm_reward"):
            v = getattr(self, name)
            if not isinstance(v, bool):
                raise ValueError(f"{name} must be true or false, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["net_arch"] = list(self.net_arch)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PPOConfig:
        _check_keys(cls, d)
        return cls(**d)


@dataclass(frozen=True)
class TrainConfig:
    """One training run (``config.json``).

    Attributes:
        env_id: a registered env id (:data:`davs.env_specs.ALL_ENV_IDS`).
        env: the env's full configuration; its ``task_version`` must be ``env_id``'s, and
            ``obstacle`` is set from ``env_id``.
        method: one of :data:`METHODS`.
        omega: DAVS sector parameter in [0, 1] (used by ``davs`` only; None otherwise).
        seed: training seed (torch, PPO and the workers' first scene seeds), in
            [0, :data:`MAX_SEED`].
        total_steps: env-step budget of the run (``--steps``); by default the paper
            plan's (``plans/paper.toml``), so that one run of ``davs train`` is one of
            its runs.
        n_envs: ``SubprocVecEnv`` workers (1: a ``DummyVecEnv`` in-process), at most
            :data:`MAX_N_ENVS`.
        checkpoint_minutes: wall minutes between checkpoints.
        keep_checkpoints: how many periodic checkpoints to keep (the newest).
        ppo: the PPO hyperparameters.
        version: ``davs.__version__`` that wrote the config last (a resume under a newer
            release writes its own); ``config.json``'s ``versions`` says which release
            trained which steps (:func:`davs.experiments.train.release_history`).
    """

    env_id: str = ENV_IDS[0]
    env: CubeBagConfig = field(default_factory=CubeBagConfig)
    method: str = "davs"
    omega: float | None = 1.0
    seed: int = 0
    total_steps: int = 50_000
    n_envs: int = 2
    checkpoint_minutes: float = 3.0
    keep_checkpoints: int = 3
    ppo: PPOConfig = field(default_factory=PPOConfig)
    version: str = __version__

    def __post_init__(self) -> None:
        if self.env_id not in ALL_ENV_IDS:
            raise ValueError(
                f"unknown env id {self.env_id!r}; choose one of {list(ALL_ENV_IDS)}"
            )
        spec = env_spec(self.env_id)
        check_method(self.method)
        if isinstance(self.env, dict):
            object.__setattr__(self, "env", CubeBagConfig.from_dict(self.env))
        if isinstance(self.ppo, dict):
            object.__setattr__(self, "ppo", PPOConfig.from_dict(self.ppo))
        if self.env.task_version != spec.version:
            raise ValueError(
                f"env config is task v{self.env.task_version} but {self.env_id} is task "
                f"v{spec.version}; build it with CubeBagConfig.for_env({self.env_id!r}, ...)"
            )
        if self.env.obstacle != spec.obstacle:
            object.__setattr__(self, "env", self.env.replace(obstacle=spec.obstacle))
        if self.method == "davs":
            object.__setattr__(self, "omega", check_omega(1.0 if self.omega is None else
                                                          self.omega))
        else:
            object.__setattr__(self, "omega", None)
        for name in ("seed", "total_steps", "n_envs", "keep_checkpoints"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool):
                raise ValueError(f"{name} must be an int, got {v!r}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"seed must be in [0, {MAX_SEED}], got {self.seed}")
        if not 1 <= self.n_envs <= MAX_N_ENVS:
            raise ValueError(f"n_envs must be in [1, {MAX_N_ENVS}], got {self.n_envs}")
        if self.total_steps < 1 or self.keep_checkpoints < 1:
            raise ValueError("total_steps and keep_checkpoints must be >= 1")
        m = self.checkpoint_minutes
        if not (finite_number(m) and m > 0):
            raise ValueError(f"checkpoint_minutes must be positive, got {m!r}")

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``gym.make(env_id, ...)`` (the id sets the rest)."""
        return self.env.gym_kwargs()

    def to_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "env": self.env.to_dict(),
            # Derived, for the reader: which task the run trained on.
            "env_version": self.env.task_version,
            "task_hash": self.env.task_hash(),
            "method": self.method,
            "omega": self.omega,
            "seed": self.seed,
            "total_steps": self.total_steps,
            "n_envs": self.n_envs,
            "checkpoint_minutes": self.checkpoint_minutes,
            "keep_checkpoints": self.keep_checkpoints,
            "ppo": self.ppo.to_dict(),
            "version": self.version,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = {k: v for k, v in d.items() if k not in _DERIVED_KEYS} if isinstance(d, dict) else d
        _check_keys(cls, d)
        d = dict(d)
        if "env" in d:
            d["env"] = CubeBagConfig.from_dict(d["env"])
        if "ppo" in d:
            d["ppo"] = PPOConfig.from_dict(d["ppo"])
        return cls(**d)

    def replace(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)


#: keys that :meth:`TrainConfig.to_dict` writes for readers and ``from_dict`` ignores
_DERIVED_KEYS = ("env_version", "task_hash")


def _check_keys(cls: type, d: dict[str, Any]) -> None:
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__} needs a dict, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} options: {unknown}; known: {sorted(names)}")
