"""Typed configuration, algorithm presets and hyper-parameter presets (docs/method.md, docs/cli.md).

A run's configuration is resolved in layers: field defaults, then the hyper-parameter
preset (``paper`` or ``standard``), then the algorithm preset (which only sets the fields
that define the algorithm), then the user's overrides. Every preset is configuration of the
one trainer; none has code of its own.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

from stackrl.core.stackelberg import CURVATURES, ESTIMATORS, SOLVERS

# The dense |w| x |w| Hessian (hessian curvature with the exact solver) is refused above this
# many critic parameters: 4|w|² bytes (8|w|² with direction_dtype float64) and |w|
# Hessian-vector products per update. The block
# solver needs no Hessian: the learner's critic is a ReLU MLP, whose Hessian blocks inside
# each array are Gauss-Newton blocks (stackrl.core.stackelberg, `piecewise_linear_critic`).
DENSE_HESSIAN_LIMIT = 20_000


# Damping of the TD-follower presets' exact Gauss-Newton solve. The B x B kernel system
# λI + (2/B) Rw Rwᵀ of a trained critic is near-singular at λ = 1e-5: on InvertedPendulum its
# condition number is 3e8-4e9 and the float32 direction is rounding (error 1.5-1.8 relative to
# float64); at 1e-2 the error is at most 6e-3 on InvertedPendulum and HalfCheetah (tuning seed
# 100; benchmarks/td_damping.py, results/td-damping, docs/method.md §8).
TD_DAMPING = 1e-2

BACKUP_ACTORS = ("target", "live")
FOLLOWERS = ("paper", "td", "actor")

# Precisions of the actor's direction (Config.direction_dtype).
DIRECTION_DTYPES = ("float32", "float64")


def forms_dense_hessian(cfg: Config) -> bool:
    """Whether the learner forms the follower's dense Hessian: the exact solve, and for the
    actor as follower (the critic leads) also the block solve, whose blocks are cut out of the
    dense Hessian of J in θ. For a critic follower the block solve takes the Gauss-Newton
    blocks instead, because stackrl's critic is piecewise linear (``Critic.piecewise_linear``,
    ReLU); a smooth critic would form it there too."""
    if cfg.curvature != "hessian":
        return False
    return cfg.solver == "exact" or (cfg.follower == "actor" and cfg.solver == "block")


class ConfigError(ValueError):
    """A configuration value or combination is not allowed; the message says what is."""


@dataclass
class Config:
    """Everything a training run needs. Each field can be overridden from the CLI."""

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
    """Actor and target updates every this many gradient steps (TD3: 2)."""
    twin_critics: bool = True
    """Clipped double-Q with two critics (TD3)."""
    target_noise: float = 0.2
    """Target-policy smoothing noise std, in units of the action half-range (0 disables)."""
    noise_clip: float = 0.5
    """Clip of the target-policy smoothing noise, in units of the action half-range."""
    expl_noise: float = 0.1
    """Gaussian exploration noise std, in units of the action half-range."""

    normalize_obs: bool = False
    """Standardise observations by their running mean and std (off in both presets)."""

    curvature: str = "none"
    """Stackelberg correction: `none` (DPG), `hessian` (S*), `gauss-newton` (FS*)."""
    solver: str = "block"
    """How (K2 + damping I)^-1 dJ/dw is formed: `exact`, `block`, `cg`."""
    estimator: str = "per-sample"
    """Gauss-Newton estimator: `per-sample` (Prop. 1) or `batch-mean` (App. I listing)."""
    block_size: int = 1
    """Block size o of the block-diagonal solver (1 = diagonal)."""
    cg_iters: int = 5
    """Conjugate-gradient iterations of the `cg` solver."""
    damping: float = 1e-5
    """Damping added to K2 before solving."""
    sign: float = -1.0
    """Sign of the correction: -1 as Eq. 7 writes it, +1 as the App. I listing computes it."""
    direction_dtype: str = "float32"
    """Precision of the actor's direction (∇θJ, curvature, solve): `float32`, or `float64`
    (stored parameters, critic steps and Adam stay float32; x64 is on in the burst only)."""

    backup_actor: str = "target"
    """Actor in the critic's backup: `target` (the target actor, as DDPG/TD3) or `live` (the
    actor being trained, as Zheng et al.'s Stackelberg code)."""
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
    `rollback` (reload it, halve the actor step size, raise the damping 10x, go on)."""
    max_rollbacks: int = 3
    """Rollbacks allowed before a divergence stops the run."""
    out: str | None = None
    """Run directory; defaults to runs/ENV/ALGO/seed-SEED."""
    resume: bool = False
    """Continue the run in --out from its checkpoint."""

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
        expl_noise=0.1,
        buffer_size=1_000_000,
        start_steps=10_000,
        update_after=1_000,
        update_every=50,
    ),
}
# 256x256 networks with the step sizes CleanRL and SB3 use for TD3: the Config defaults, read
# from them (one source of truth), for the fields the paper preset sets.
HYPER_PRESETS["standard"] = {name: getattr(Config(), name) for name in HYPER_PRESETS["paper"]}

_DDPG = dict(twin_critics=False, policy_delay=1, target_noise=0.0, critic_updates=1)
_TD3 = dict(twin_critics=True, policy_delay=2, target_noise=0.2, noise_clip=0.5, critic_updates=1)
_NONE = dict(curvature="none")
_HESS_EXACT = dict(curvature="hessian", solver="exact", estimator="per-sample", sign=-1.0)
_HESS_CG = dict(curvature="hessian", solver="cg", cg_iters=5, estimator="per-sample", sign=-1.0)
_HESS_BD = dict(
    curvature="hessian", solver="block", block_size=1, estimator="per-sample", sign=-1.0
)
_GN_BLOCK = dict(
    curvature="gauss-newton", solver="block", block_size=1, estimator="per-sample", sign=-1.0
)
_GN_CG = dict(curvature="gauss-newton", solver="cg", cg_iters=5, estimator="per-sample", sign=-1.0)
_LIVE = dict(backup_actor="live")
# The TD follower with the exact damped Gauss-Newton response (a B x B system per update).
_TD_GN = dict(
    **_LIVE, follower="td", curvature="gauss-newton", solver="exact", estimator="per-sample"
)
# Zheng et al.'s STDDPG as their code runs it: one critic, the live actor in the backup, exact
# Hessian-vector products, 10 CG steps from zero, no regularisation (their default reg = 0,
# decayed as reg * exp(-t / 1e5)), actor and critic gradients at the same parameters.
_ZHENG = dict(
    **_LIVE,
    curvature="hessian",
    solver="cg",
    cg_iters=10,
    damping=0.0,
    damping_decay=1e5,
    simultaneous=True,
)
_LISTING = dict(
    curvature="gauss-newton",
    solver="block",
    block_size=1,
    estimator="batch-mean",
    sign=1.0,
    damping=1e-5,
)


@dataclass(frozen=True)
class AlgoPreset:
    name: str
    summary: str
    settings: dict[str, Any] = field(default_factory=dict)


ALGOS: dict[str, AlgoPreset] = {
    p.name: p
    for p in [
        AlgoPreset(
            "ddpg", "DDPG (Spinning Up): one critic, no target smoothing", {**_DDPG, **_NONE}
        ),
        AlgoPreset(
            "td3", "TD3 (Fujimoto et al.): twin critics, smoothing, delay 2", {**_TD3, **_NONE}
        ),
        AlgoPreset(
            "ddpg-ttsu",
            "DDPG, two time scales: 10 critic updates per actor update",
            {**_DDPG, **_NONE, "critic_updates": 10},
        ),
        AlgoPreset(
            "sddpg", "Stackelberg DDPG: exact Hessian, dense solve", {**_DDPG, **_HESS_EXACT}
        ),
        AlgoPreset("std3", "Stackelberg TD3: exact Hessian, dense solve", {**_TD3, **_HESS_EXACT}),
        AlgoPreset("sddpg-cg", "SDDPG with 5 CG iterations on the Hessian", {**_DDPG, **_HESS_CG}),
        AlgoPreset("std3-cg", "STD3 with 5 CG iterations on the Hessian", {**_TD3, **_HESS_CG}),
        AlgoPreset("sddpg-bd", "SDDPG with the Hessian's diagonal (o=1)", {**_DDPG, **_HESS_BD}),
        AlgoPreset(
            "fsddpg",
            "Fast SDDPG (Eq. 7): Gauss-Newton, per-sample, diagonal",
            {**_DDPG, **_GN_BLOCK},
        ),
        AlgoPreset(
            "fstd3", "Fast STD3 (Eq. 7): Gauss-Newton, per-sample, diagonal", {**_TD3, **_GN_BLOCK}
        ),
        AlgoPreset("fsddpg-cg", "FSDDPG with 5 CG iterations", {**_DDPG, **_GN_CG}),
        AlgoPreset("fstd3-cg", "FSTD3 with 5 CG iterations", {**_TD3, **_GN_CG}),
        AlgoPreset(
            "fsddpg-listing",
            "FSDDPG as the App. I listing runs it: batch-mean, sign +1",
            {**_DDPG, **_LISTING},
        ),
        AlgoPreset(
            "fstd3-listing",
            "FSTD3 as the App. I listing runs it: batch-mean, sign +1",
            {**_TD3, **_LISTING},
        ),
        AlgoPreset(
            "ddpg-live",
            "DDPG with the live actor in the backup (the TD-follower ablation)",
            {**_DDPG, **_NONE, **_LIVE},
        ),
        AlgoPreset(
            "td3-live",
            "TD3 with the live actor in the backup (the TD-follower ablation)",
            {**_TD3, **_NONE, **_LIVE},
        ),
        AlgoPreset(
            "sddpg-td",
            "Stackelberg DDPG, TD follower: exact damped Gauss-Newton response",
            {**_DDPG, **_TD_GN, "damping": TD_DAMPING},
        ),
        AlgoPreset(
            "std3-td",
            "Stackelberg TD3, TD follower (Q1): exact damped Gauss-Newton response",
            {**_TD3, **_TD_GN, "damping": TD_DAMPING},
        ),
        AlgoPreset(
            "stddpg-zheng-actor-leads",
            "Zheng et al.'s STDDPG, actor leads: TD follower, Hessian, 10 CG steps",
            {**_DDPG, **_ZHENG, "follower": "td"},
        ),
        AlgoPreset(
            "stddpg-zheng-critic-leads",
            "Zheng et al.'s STDDPG, critic leads (their default): actor follows, 10 CG steps",
            {**_DDPG, **_ZHENG, "follower": "actor"},
        ),
    ]
}


def resolve(algo: str, preset: str = "standard", **overrides: Any) -> Config:
    """Defaults, then the hyper-parameter preset, the algorithm preset, then overrides."""
    if algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {algo!r}; valid algorithms: {', '.join(ALGOS)}")
    if preset not in HYPER_PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; valid presets: {', '.join(HYPER_PRESETS)}")
    names = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"unknown config fields {unknown}; valid fields: {sorted(names)}")
    data = {**HYPER_PRESETS[preset], **ALGOS[algo].settings, **overrides}
    cfg = Config(
        algo=algo, preset=preset, **{k: v for k, v in data.items() if k not in ("algo", "preset")}
    )
    validate(cfg)
    return cfg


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


def _int(cfg: Config, name: str, minimum: int) -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"--{name.replace('_', '-')}={value!r}: must be an integer >= {minimum}")


def _float(cfg: Config, name: str, lo: float, hi: float, lo_open: bool, hi_open: bool) -> None:
    value = getattr(cfg, name)
    bad = isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value)
    if not bad:
        bad = (value <= lo if lo_open else value < lo) or (value >= hi if hi_open else value > hi)
    if bad:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise ConfigError(
            f"--{name.replace('_', '-')}={value!r}: must be a number in {left}{lo}, {hi}{right}"
        )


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
    _int(cfg, "seed", 0)
    if cfg.seed >= 2**32:
        raise ConfigError(f"--seed={cfg.seed}: must be an integer in [0, 2**32)")
    for name in ("steps", "batch_size", "buffer_size", "update_every", "critic_updates"):
        _int(cfg, name, 1)
    _int(cfg, "policy_delay", 1)
    for name in ("start_steps", "checkpoint_every"):
        _int(cfg, name, 0)
    _int(cfg, "update_after", 1)  # the first batch needs one stored transition
    for name in ("eval_every", "eval_episodes", "log_every"):
        _int(cfg, name, 1)
    for name in ("actor_hidden", "critic_hidden"):
        value = getattr(cfg, name)
        if not isinstance(value, tuple) or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value
        ):
            raise ConfigError(
                f"--{name.replace('_', '-')}={value!r}: must be layer sizes, integers >= 1"
            )
    inf = math.inf
    _float(cfg, "actor_lr", 0.0, inf, True, True)
    _float(cfg, "critic_lr", 0.0, inf, True, True)
    _float(cfg, "gamma", 0.0, 1.0, False, False)
    _float(cfg, "tau", 0.0, 1.0, True, False)
    _float(cfg, "target_noise", 0.0, inf, False, True)
    _float(cfg, "noise_clip", 0.0, inf, False, True)
    _float(cfg, "expl_noise", 0.0, inf, False, True)
    _float(cfg, "damping", 0.0, inf, False, True)
    _float(cfg, "sign", -inf, inf, True, True)
    if cfg.curvature not in CURVATURES:
        raise ConfigError(f"--curvature={cfg.curvature!r}: choose one of {', '.join(CURVATURES)}")
    if cfg.solver not in SOLVERS:
        raise ConfigError(f"--solver={cfg.solver!r}: choose one of {', '.join(SOLVERS)}")
    if cfg.estimator not in ESTIMATORS:
        raise ConfigError(f"--estimator={cfg.estimator!r}: choose one of {', '.join(ESTIMATORS)}")
    if cfg.estimator == "batch-mean" and cfg.curvature != "gauss-newton":
        raise ConfigError(
            "--estimator=batch-mean is only defined with --curvature=gauss-newton "
            f"(got --curvature={cfg.curvature})"
        )
    if cfg.direction_dtype not in DIRECTION_DTYPES:
        choices = ", ".join(DIRECTION_DTYPES)
        raise ConfigError(f"--direction-dtype={cfg.direction_dtype!r}: choose one of {choices}")
    if cfg.on_divergence not in ("stop", "rollback"):
        raise ConfigError(f"--on-divergence={cfg.on_divergence!r}: choose one of stop, rollback")
    _int(cfg, "max_rollbacks", 0)
    if cfg.curvature != "none" and cfg.solver in ("exact", "block") and cfg.damping <= 0:
        raise ConfigError(
            f"--damping={cfg.damping!r}: must be > 0 with --solver={cfg.solver} (a follower "
            "parameter with zero gradient makes the undamped system singular)"
        )
    _int(cfg, "block_size", 1)
    _int(cfg, "cg_iters", 1)
    _float(cfg, "damping_decay", 0.0, inf, False, True)
    if cfg.backup_actor not in BACKUP_ACTORS:
        choices = ", ".join(BACKUP_ACTORS)
        raise ConfigError(f"--backup-actor={cfg.backup_actor!r}: choose one of {choices}")
    if cfg.follower not in FOLLOWERS:
        raise ConfigError(f"--follower={cfg.follower!r}: choose one of {', '.join(FOLLOWERS)}")
    if cfg.follower != "paper" and cfg.curvature != "none":
        if cfg.backup_actor != "live":
            vanishes = {
                "td": "the cross term K1 is 0 and the actor's correction vanishes",
                "actor": "the TD loss's gradient in θ is 0 and the critic's correction vanishes",
            }[cfg.follower]
            raise ConfigError(
                f"--follower={cfg.follower} with --backup-actor=target: the actor does not enter "
                f"the critic's TD loss, so {vanishes}; use --backup-actor=live (or "
                "--follower=paper, the seed paper's follower)"
            )
        if cfg.estimator != "per-sample" or cfg.sign != -1.0:
            raise ConfigError(
                f"--estimator={cfg.estimator} --sign={cfg.sign:g}: the batch-mean estimator and "
                f"sign +1 are the seed paper's listing, not defined for --follower={cfg.follower};"
                " use --estimator=per-sample --sign=-1"
            )
    if cfg.follower == "actor" and cfg.curvature == "gauss-newton":
        raise ConfigError(
            "--follower=actor --curvature=gauss-newton: the actor's loss -J is not a sum of "
            "squares, so it has no Gauss-Newton form; use --curvature=hessian"
        )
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
