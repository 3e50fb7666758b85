"""Typed configuration, algorithm presets and hyper-parameter presets (docs/method.md, docs/cli.md).

A run's configuration is resolved in layers: field defaults, then the hyper-parameter
preset (``paper`` or ``standard``, with the algorithm family's own values for it), then the
algorithm preset (which only sets the fields that define the algorithm), then the user's
overrides. Every preset is configuration of its family's learner; none has code of its own.

The fields shared by every family are here; a family's own fields are a dataclass in its
module (:mod:`stackrl.algos.base`), which :class:`Config` inherits. Adding a family is its
module plus its entry in :data:`FAMILIES` and its fields in :class:`Config`'s bases.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from typing import Any

from stackrl.algos import deterministic, sac
from stackrl.algos.base import (
    AlgoPreset,
    ConfigError,
    Family,
    check_float,
    check_int,
)
from stackrl.algos.deterministic import DeterministicFields
from stackrl.algos.sac import SACFields
from stackrl.core.stackelberg import CURVATURES, SOLVERS

__all__ = ["ALGOS", "HYPER_PRESETS", "AlgoPreset", "Config", "ConfigError", "resolve"]

FOLLOWERS = ("paper", "td", "actor")
# Precisions of the actor's direction (Config.direction_dtype).
DIRECTION_DTYPES = ("float32", "float64")


@dataclass
class RunFields:
    """What every run has: which algorithm on which environment, networks, step sizes and the
    replay schedule."""

    algo: str = "td3"
    """Algorithm preset (see `stackrl list`)."""
    preset: str = "standard"
    """Hyper-parameter preset: `paper` (16x16, Tables 4-5) or `standard` (256x256)."""
    env: str = "InvertedPendulum-v5"
    """Gymnasium environment id, or `module:ClassOrFactory`, with a bounded Box action space."""
    env_kwargs: str = "{}"
    """Keyword arguments of the environment, a JSON object (e.g. '{"ctrl_cost_weight": 0.05}')."""
    seed: int = 0
    """Seed for parameters, exploration, replay sampling and environments."""
    steps: int = 100_000
    """Total environment steps."""

    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the actor."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of each critic."""
    actor_lr: float = 3e-4
    """Adam step size of the actor."""
    critic_lr: float = 3e-4
    """Adam step size of the critic(s)."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target networks."""
    batch_size: int = 256
    """Transitions per gradient step."""
    buffer_size: int = 1_000_000
    """Replay buffer capacity."""
    start_steps: int = 10_000
    """Steps of uniformly random actions before the policy acts."""
    update_after: int = 1_000
    """Environment steps before the first update."""
    update_every: int = 1
    """Environment steps between update bursts; each burst makes this many gradient steps."""
    critic_updates: int = 1
    """Critic updates per gradient step (DDPG-TTSU: 10), each on its own batch."""
    policy_delay: int = 2
    """Actor updates every this many gradient steps (TD3: 2), with the targets' for the
    deterministic family (SAC's target critics follow at every step)."""
    twin_critics: bool = True
    """Clipped double-Q with two critics (TD3, SAC)."""
    normalize_obs: bool = False
    """Standardise observations by their running mean and std (off in both presets)."""


@dataclass
class StackelbergFields:
    """The Stackelberg correction of the core, shared by every family."""

    curvature: str = "none"
    """Stackelberg correction: `none` (the plain actor gradient: DPG, or SAC's reparameterised
    one), `hessian` (S*), `gauss-newton` (FS*)."""
    solver: str = "block"
    """How (K2 + damping I)^-1 dJ/dw is formed: `exact`, `block`, `cg`."""
    block_size: int = 1
    """Block size o of the block-diagonal solver (1 = diagonal)."""
    cg_iters: int = 5
    """Conjugate-gradient iterations of the `cg` solver."""
    damping: float = 1e-5
    """Damping added to K2 before solving."""
    direction_dtype: str = "float32"
    """Precision of the actor's direction (∇θJ, curvature, solve): `float32`, or `float64`
    (stored parameters, critic steps and Adam stay float32; x64 is on in the burst only)."""
    follower: str = "paper"
    """Stackelberg follower: `paper` (the critic regressed at the policy's actions against
    fixed targets, Eq. 7), `td` (the critic's own TD loss, the actor entering through the live
    actor in the backup), or `actor` (the critic leads and the actor follows, maximising J).
    With --curvature none there is no correction and the follower changes nothing."""
    simultaneous: bool = False
    """Take the actor's direction at the critic before this gradient step's critic update (both
    players' gradients at the same parameters, as Zheng et al.'s code), not after it."""
    damping_decay: float = 0.0
    """Damping schedule: damping * exp(-g / damping_decay) after g gradient steps; 0 keeps it
    fixed. Only with --solver cg (a decayed damping makes the exact and block solves singular)."""


@dataclass
class LoopFields:
    """How the loop evaluates, logs, checkpoints and recovers."""

    eval_every: int = 5_000
    """Environment steps between evaluations (a row of progress.csv each)."""
    eval_episodes: int = 10
    """Deterministic evaluation episodes per evaluation."""
    log_every: int = 1_000
    """Environment steps between rows of diagnostics.csv."""
    checkpoint_every: int = 0
    """Environment steps between checkpoints; 0 means at every evaluation."""
    tensorboard: bool = True
    """Write TensorBoard events beside the CSV files."""
    progress: bool = True
    """Show a progress bar."""
    track: bool = False
    """Also log to Weights & Biases (needs `pip install 'stackrl[track]'`)."""
    wandb_project: str = "stackrl"
    """Weights & Biases project of --track."""
    on_divergence: str = "stop"
    """On a NaN/Inf loss, direction or parameter: `stop` (keep the last good checkpoint) or
    `rollback` (reload it, halve the corrected player's step size, raise the damping 10x, go
    on)."""
    max_rollbacks: int = 3
    """Rollbacks allowed before a divergence stops the run."""
    out: str | None = None
    """Run directory; defaults to runs/ENV/ALGO/seed-SEED."""
    resume: bool = False
    """Continue the run in --out from its checkpoint."""


@dataclass
class Config(LoopFields, SACFields, DeterministicFields, StackelbergFields, RunFields):
    """Everything a training run needs. Each field can be overridden from the CLI."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown config fields {unknown}")
        data = dict(data)
        for key in ("actor_hidden", "critic_hidden"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data)

    @property
    def is_stackelberg(self) -> bool:
        return self.curvature != "none"

    @property
    def family(self) -> Family:
        """The algorithm family of ``algo`` (ConfigError for an unknown algorithm)."""
        if self.algo not in FAMILY_OF:
            valid = ", ".join(ALGOS)
            raise ConfigError(f"unknown algorithm {self.algo!r}; valid algorithms: {valid}")
        return FAMILY_OF[self.algo]


# The registry: every family, and every algorithm preset with its family.
FAMILIES: tuple[Family, ...] = (deterministic.FAMILY, sac.FAMILY)
ALGOS: dict[str, AlgoPreset] = {p.name: p for f in FAMILIES for p in f.presets}
FAMILY_OF: dict[str, Family] = {p.name: f for f in FAMILIES for p in f.presets}

HYPER_PRESETS: dict[str, dict[str, Any]] = {
    # Tables 4-5 of the paper plus Spinning Up's defaults.
    "paper": dict(
        actor_hidden=(16, 16),
        critic_hidden=(16, 16),
        actor_lr=1e-3,
        critic_lr=1e-3,
        tau=5e-3,
        batch_size=100,
        gamma=0.99,
        buffer_size=1_000_000,
        start_steps=10_000,
        update_after=1_000,
        update_every=50,
    ),
}
# 256x256 networks with the step sizes CleanRL and SB3 use for TD3: the Config defaults, read
# from them (one source of truth), for the fields the paper preset sets. A family's own values
# for a preset are its Family.hyper_presets.
HYPER_PRESETS["standard"] = {name: getattr(Config(), name) for name in HYPER_PRESETS["paper"]}


def hyper_preset(algo: str, preset: str) -> dict[str, Any]:
    """The values the hyper-parameter preset ``preset`` gives algorithm ``algo``."""
    return {**HYPER_PRESETS[preset], **FAMILY_OF[algo].hyper_presets.get(preset, {})}


# Names that Stable-Baselines3, SBX or CleanRL give a setting that stackrl names otherwise,
# for the message that refuses them.
FOREIGN_NAMES: dict[str, str] = {
    "ent_coef": "alpha (a fixed ent_coef=0.2 is alpha 0.2 with autotune off; 'auto_0.2' is "
    "alpha 0.2 with autotune on, the default)",
    "target_entropy": "target_entropy_per_dim (per action dimension; -1 is SB3's -dim(A))",
    "learning_rate": "actor_lr and critic_lr (and alpha_lr in the SAC family)",
    "policy_lr": "actor_lr",
    "q_lr": "critic_lr",
    "policy_noise": "target_noise (in units of the action half-range)",
    "target_policy_noise": "target_noise (in units of the action half-range)",
    "target_noise_clip": "noise_clip (in units of the action half-range)",
    "exploration_noise": "expl_noise (in units of the action half-range)",
    "action_noise": "expl_noise (Gaussian, in units of the action half-range)",
    "learning_starts": "start_steps (random actions) and update_after (the first update)",
    "train_freq": "update_every (each burst makes update_every gradient steps)",
    "gradient_steps": "update_every (each burst makes update_every gradient steps)",
    "policy_frequency": "policy_delay",
    "total_timesteps": "steps",
    "net_arch": "actor_hidden and critic_hidden",
    "policy_kwargs": "actor_hidden and critic_hidden",
}


def foreign_hint(names: list[str]) -> str:
    """``"; ent_coef is stackrl's alpha (...)"`` for the names of :data:`FOREIGN_NAMES` among
    ``names``, or ``""``."""
    return "".join(f"; {n} is stackrl's {FOREIGN_NAMES[n]}" for n in names if n in FOREIGN_NAMES)


def resolve(algo: str, preset: str = "standard", **overrides: Any) -> Config:
    """Defaults, then the hyper-parameter preset, the algorithm preset, then overrides."""
    if algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {algo!r}; valid algorithms: {', '.join(ALGOS)}")
    if preset not in HYPER_PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; valid presets: {', '.join(HYPER_PRESETS)}")
    names = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(
            f"unknown config fields {unknown}{foreign_hint(unknown)}; valid fields: {sorted(names)}"
        )
    data = {**hyper_preset(algo, preset), **ALGOS[algo].settings, **overrides}
    cfg = Config(
        algo=algo, preset=preset, **{k: v for k, v in data.items() if k not in ("algo", "preset")}
    )
    refuse_other_families_fields(cfg, overrides)
    validate(cfg)
    return cfg


def flag_fields(args: list[str]) -> set[str]:
    """The config fields that command-line ``args`` set (``--FLAG VALUE``, ``--FLAG=VALUE``,
    ``--no-FLAG``), whether or not they are fields."""
    names = {f.name for f in dataclasses.fields(Config)}
    given = {a[2:].split("=")[0].replace("-", "_") for a in args if a.startswith("--")}
    return given | {n[3:] for n in given if n.startswith("no_") and n[3:] in names}


def _other_families_fields(cfg: Config):
    """``(family, field, flag)`` for every field of a family other than ``cfg.algo``'s."""
    for family in FAMILIES:
        if family is not cfg.family:
            for f in dataclasses.fields(family.fields):
                yield family, f, f"--{f.name.replace('_', '-')}"


def _not_its_family(cfg: Config, family: Family, flag: str, said: str, instead: str):
    return ConfigError(
        f"{said} is a field of the {family.name} family; --algo={cfg.algo} is of the "
        f"{cfg.family.name} family, which has no {flag} ({instead})"
    )


def refuse_other_families_fields(cfg: Config, given: set[str] | dict[str, Any]) -> None:
    """ConfigError if a field named in ``given`` (the overrides or flags a user set, even to
    its default; a dict gives their values for the message) belongs to another family than
    ``cfg.algo``'s: it would mean nothing."""
    for family, f, flag in _other_families_fields(cfg):
        if f.name in given:
            said = f"{flag}={given[f.name]!r}" if isinstance(given, dict) else flag
            raise _not_its_family(cfg, family, flag, said, "leave it out")


# Fields a spec may not set: they say which run it is, or how it is driven, not what it is.
_NOT_IN_SPECS = ("algo", "preset", "env", "seed", "steps", "out", "resume", "progress")


def parse_algo_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"fsddpg+block_size=4+damping=1e-3"`` -> ``("fsddpg", {"block_size": 4, ...})``.

    An algorithm preset with overrides, as one name (sweeps use it as the run folder name).
    Values take the type of the field's default (int, float, bool, str); a ``+`` inside a
    value (``sign=+1``, ``1e+3``) is part of the value."""
    algo, *pairs = re.split(r"\+(?=[A-Za-z_][\w-]*=)", spec.strip())
    if algo not in ALGOS:
        raise ConfigError(
            f"unknown algorithm {algo!r} in {spec!r}; valid algorithms: {', '.join(ALGOS)}"
        )
    defaults = {f.name: f.default for f in dataclasses.fields(Config)}
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.replace("-", "_")
        if not sep or key not in defaults:
            raise ConfigError(
                f"{spec!r}: {pair!r} is not FIELD=VALUE with a config field; write e.g. "
                "fsddpg+block_size=4 (fields: stackrl train --help)"
            )
        kind = type(defaults[key])
        if key in _NOT_IN_SPECS or kind not in (bool, int, float, str):
            raise ConfigError(
                f"{spec!r}: {key} cannot be set in an algorithm spec (not allowed: "
                f"{', '.join(_NOT_IN_SPECS)} and non-scalar fields)"
            )
        try:
            if kind is bool:
                if text.lower() not in ("true", "false"):
                    raise ValueError
                value: Any = text.lower() == "true"
            else:
                value = kind(text)
        except ValueError:
            raise ConfigError(f"{spec!r}: {key}={text!r} is not a {kind.__name__}") from None
        out[key] = value
    return algo, out


def validate(cfg: Config) -> None:
    """Check every field and combination; raise :class:`ConfigError` naming the field."""
    if cfg.algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {cfg.algo!r}; valid algorithms: {', '.join(ALGOS)}")
    if cfg.preset not in HYPER_PRESETS:
        raise ConfigError(
            f"unknown preset {cfg.preset!r}; valid presets: {', '.join(HYPER_PRESETS)}"
        )
    if not isinstance(cfg.env, str) or not cfg.env:
        raise ConfigError("--env: must be a non-empty environment id")
    try:
        kwargs = json.loads(cfg.env_kwargs)
    except (TypeError, json.JSONDecodeError):
        kwargs = None
    if not isinstance(kwargs, dict):
        raise ConfigError(
            f"--env-kwargs={cfg.env_kwargs!r}: must be a JSON object like '{{\"key\": 1}}'"
        )
    check_int(cfg, "seed", 0)
    if cfg.seed >= 2**32:
        raise ConfigError(f"--seed={cfg.seed}: must be an integer in [0, 2**32)")
    for name in ("steps", "batch_size", "buffer_size", "update_every", "critic_updates"):
        check_int(cfg, name, 1)
    check_int(cfg, "policy_delay", 1)
    for name in ("start_steps", "checkpoint_every"):
        check_int(cfg, name, 0)
    check_int(cfg, "update_after", 1)  # the first batch needs one stored transition
    for name in ("eval_every", "eval_episodes", "log_every"):
        check_int(cfg, name, 1)
    for name in ("actor_hidden", "critic_hidden"):
        value = getattr(cfg, name)
        if not isinstance(value, tuple) or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value
        ):
            raise ConfigError(
                f"--{name.replace('_', '-')}={value!r}: must be layer sizes, integers >= 1"
            )
    inf = math.inf
    check_float(cfg, "actor_lr", 0.0, inf, True, True)
    check_float(cfg, "critic_lr", 0.0, inf, True, True)
    check_float(cfg, "gamma", 0.0, 1.0, False, False)
    check_float(cfg, "tau", 0.0, 1.0, True, False)
    check_float(cfg, "damping", 0.0, inf, False, True)
    if cfg.curvature not in CURVATURES:
        raise ConfigError(f"--curvature={cfg.curvature!r}: choose one of {', '.join(CURVATURES)}")
    if cfg.solver not in SOLVERS:
        raise ConfigError(f"--solver={cfg.solver!r}: choose one of {', '.join(SOLVERS)}")
    if cfg.direction_dtype not in DIRECTION_DTYPES:
        choices = ", ".join(DIRECTION_DTYPES)
        raise ConfigError(f"--direction-dtype={cfg.direction_dtype!r}: choose one of {choices}")
    if cfg.on_divergence not in ("stop", "rollback"):
        raise ConfigError(f"--on-divergence={cfg.on_divergence!r}: choose one of stop, rollback")
    check_int(cfg, "max_rollbacks", 0)
    if cfg.curvature != "none" and cfg.solver in ("exact", "block") and cfg.damping <= 0:
        raise ConfigError(
            f"--damping={cfg.damping!r}: must be > 0 with --solver={cfg.solver} (a follower "
            "parameter with zero gradient makes the undamped system singular)"
        )
    check_int(cfg, "block_size", 1)
    check_int(cfg, "cg_iters", 1)
    check_float(cfg, "damping_decay", 0.0, inf, False, True)
    if cfg.follower not in FOLLOWERS:
        raise ConfigError(f"--follower={cfg.follower!r}: choose one of {', '.join(FOLLOWERS)}")
    if cfg.damping_decay > 0 and (cfg.curvature == "none" or cfg.solver != "cg"):
        raise ConfigError(
            f"--damping-decay={cfg.damping_decay:g} needs --solver=cg and a Stackelberg "
            f"--curvature (got --curvature={cfg.curvature} --solver={cfg.solver}): the decayed "
            "damping tends to 0, which makes the exact and block solves singular"
        )
    if cfg.simultaneous and cfg.critic_updates != 1:
        raise ConfigError(
            f"--simultaneous with --critic-updates={cfg.critic_updates}: both players' gradients "
            "at the same parameters need one critic update per gradient step"
        )
    if cfg.batch_size > cfg.buffer_size:
        raise ConfigError(
            f"--batch-size={cfg.batch_size} is larger than --buffer-size={cfg.buffer_size}"
        )
    for family, f, flag in _other_families_fields(cfg):  # not this algorithm's fields
        value = getattr(cfg, f.name)
        if value != f.default:
            said, instead = f"{flag}={value!r}", f"leave it at its default, {f.default!r}"
            raise _not_its_family(cfg, family, flag, said, instead)
    cfg.family.validate(cfg)
