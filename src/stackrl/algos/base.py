"""The algorithm interface: what a family of algorithms gives the one training loop.

A *family* (DDPG/TD3 and their Stackelberg versions in :mod:`stackrl.algos.deterministic`, SAC
and STSAC in :mod:`stackrl.algos.sac`) is one module. It owns

* its configuration fields (a dataclass that :class:`stackrl.algos.config.Config` inherits),
  its per-preset hyper-parameters and its algorithm presets (configuration only);
* a check of its fields (:attr:`Family.validate`, raising :class:`ConfigError`);
* a :class:`Learner`: state initialisation, the jitted update burst, the policy exported for
  acting, its metric names and their averaging, and the step size a rollback halves.

The loop, logs, checkpoints, sweeps, the CLI and the generated docs see only this interface.
A learner's state is any pytree of arrays (NamedTuples allowed); checkpoints store it as a
plain state dict (:func:`flax.serialization.to_state_dict`) and restore it into the learner's
freshly initialised state, so a family's state classes never reach a file.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from stackrl.algos.config import Config

PyTree = Any

# The dense Hessian of a follower (hessian curvature with the exact solver) is refused above
# this many parameters: 4|w|² bytes (8|w|² with direction_dtype float64) and |w|
# Hessian-vector products per update. The block solver needs no Hessian: stackrl's critic is a
# ReLU MLP, whose Hessian blocks inside each array are Gauss-Newton blocks
# (stackrl.core.stackelberg, `piecewise_linear_critic`).
DENSE_HESSIAN_LIMIT = 20_000


class ConfigError(ValueError):
    """A configuration value or combination is not allowed; the message says what is."""


class Batch(NamedTuple):
    """Transitions; leading axes are whatever the caller stacks (``(B,)`` for one batch)."""

    obs: jax.Array
    act: jax.Array
    rew: jax.Array
    next_obs: jax.Array
    term: jax.Array  # 1.0 where the episode terminated (not where it was truncated)
    # Standard normals drawn with each transition on the host (``Learner.noise_dim`` of them):
    # TD3's target smoothing, SAC's reparameterised samples; (..., 0) where unused.
    noise: jax.Array


# ``policy(obs, rng)``: actions for a batch of observations ``(N, obs_dim)`` in NumPy float32;
# ``rng=None`` acts deterministically (evaluation), a Generator explores.
Policy = Callable[[np.ndarray, "np.random.Generator | None"], np.ndarray]


class Learner(Protocol):
    """What the loop needs of a family's learner (built by :attr:`Family.learner`)."""

    cfg: Config
    act_dim: int
    low: np.ndarray
    high: np.ndarray
    noise_dim: int  # standard normals per sampled transition (Batch.noise)
    metrics: tuple[str, ...]  # the means it reports, in column order
    checked_metrics: tuple[str, ...]  # non-finite values of these stop or roll back the run

    def init(self, key: jax.Array) -> PyTree: ...

    def burst(self, state: PyTree, batches: Batch) -> tuple[PyTree, dict[str, jax.Array]]:
        """``update_every`` gradient steps on batches ``(G, C, B, ...)``; the metrics hold
        ``params_finite`` and one value per gradient step of each name in ``metrics``."""

    def summarize(self, metrics: dict[str, np.ndarray]) -> dict[str, tuple[float, int]]:
        """Each metric's mean over a burst and its weight (how many updates it averages)."""

    def policy(self, state: PyTree) -> Policy: ...


class LearnerBase:
    """What every family's learner shares (subclasses set ``cfg`` and ``_burst_jit``): the
    burst under the direction's precision, the damping schedule, and the casts to and from
    ``direction_dtype``."""

    cfg: Config
    _burst_jit: Callable
    critic: Any  # the critic module (Flax); its parameters carry a leading ensemble axis

    def _setup(self, cfg: Config, obs_dim: int, low: np.ndarray, high: np.ndarray) -> None:
        """The configuration, the spaces and the action box every learner keeps."""
        self.cfg = cfg
        self.obs_dim = obs_dim
        self.low = np.asarray(low, np.float32)
        self.high = np.asarray(high, np.float32)
        self.center = (self.high + self.low) / 2
        self.half_range = (self.high - self.low) / 2
        self.act_dim = int(self.low.shape[0])
        self.n_critics = 2 if cfg.twin_critics else 1

    def q_all(self, critic: PyTree, obs: jax.Array, act: jax.Array) -> jax.Array:
        """Every critic of the ensemble, shape ``(n_critics, B)``."""
        return jax.vmap(self.critic.apply, in_axes=(0, None, None))(critic, obs, act)

    def saturated_fraction(self, actions: jax.Array) -> jax.Array:
        """Fraction of the components of ``actions`` within ``1 - SATURATION_LEVEL`` of the half
        range from ``low`` or ``high`` (where tanh's gradient is below 0.02)."""
        unit = (actions - self.center) / self.half_range
        return jnp.mean((jnp.abs(unit) >= SATURATION_LEVEL).astype(jnp.float32))

    def burst(self, state: PyTree, batches: Batch):
        """The jitted burst, under JAX's x64 mode where the direction is float64
        (``direction_dtype``): x64 is a tracing-time switch, so every call must be inside it."""
        float64 = self.cfg.direction_dtype == "float64"
        with jax.enable_x64(True) if float64 else contextlib.nullcontext():
            return self._burst_jit(state, batches)

    def direction_options(self, damping=None) -> dict[str, Any]:
        """The core's curvature x solver options from the config (``damping`` instead of the
        config's where given), for :func:`stackrl.core.stackelberg.stackelberg_direction`."""
        cfg = self.cfg
        return dict(
            curvature=cfg.curvature,
            solver=cfg.solver,
            block_size=cfg.block_size,
            cg_iters=cfg.cg_iters,
            damping=cfg.damping if damping is None else damping,
        )

    def damping(self, grad_steps: jax.Array):
        """``damping``, or its schedule ``damping * exp(-g / damping_decay)`` after ``g``
        gradient steps (``g = 0`` at the first; the critic leader's and the actor's corrections
        of one gradient step see the same ``g``)."""
        cfg = self.cfg
        if cfg.damping_decay == 0:
            return cfg.damping
        decay = jnp.exp(-grad_steps.astype(jnp.float32) / cfg.damping_decay)
        return cfg.damping * decay

    def _wide(self, tree):
        """``tree`` in ``direction_dtype`` (float64 needs x64 mode while tracing)."""
        if self.cfg.direction_dtype != "float64":
            return tree
        if jax.dtypes.canonicalize_dtype(jnp.float64) != jnp.float64:
            raise RuntimeError(
                "direction_dtype='float64' needs JAX's x64 mode while tracing: call "
                "Learner.burst (which switches it on), or trace inside jax.enable_x64(True)"
            )
        return jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), tree)

    def _narrow(self, tree):
        if self.cfg.direction_dtype != "float64":
            return tree
        return jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), tree)


@dataclass(frozen=True)
class AlgoPreset:
    name: str
    summary: str
    settings: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Family:
    """One algorithm family behind the interface."""

    name: str
    fields: type  # a dataclass of the family's own Config fields
    presets: tuple[AlgoPreset, ...]
    validate: Callable[[Config], None]
    learner: Callable[[Config, int, np.ndarray, np.ndarray], Learner]
    rollback_lr: Callable[[Config], str]  # the Config field a rollback halves
    # Per hyper-parameter preset ("paper", "standard"), the values of the family's own.
    hyper_presets: dict[str, dict[str, Any]] = field(default_factory=dict)


# -- checks shared by the families' validate() -------------------------------------------------
def check_int(cfg: Config, name: str, minimum: int) -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"--{name.replace('_', '-')}={value!r}: must be an integer >= {minimum}")


def check_float(cfg: Config, name: str, lo: float, hi: float, lo_open: bool, hi_open: bool):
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


def check_choice(cfg: Config, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(cfg, name)
    if value not in choices:
        raise ConfigError(
            f"--{name.replace('_', '-')}={value!r}: choose one of {', '.join(choices)}"
        )


# -- metrics shared by the families ------------------------------------------------------------
def flat_vector(tree) -> jax.Array:
    return jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(tree)])


def norm(v):
    """Euclidean norm scaled by max abs(v) first, so that tiny vectors do not square to 0
    (XLA on CPU flushes float32 subnormals: the plain norm of 1e-20s is 0)."""
    finite = jnp.isfinite(v)
    scale = jnp.max(jnp.abs(jnp.where(finite, v, 0.0)))
    safe = jnp.where(scale > 0, scale, 1.0)
    plain = jnp.where(scale > 0, safe * jnp.linalg.norm(v / safe), 0.0)
    # NaN or Inf entries give NaN or Inf, as the plain norm does, for the divergence check.
    # They are found apart from the max: XLA's max over a long vector (1e5 entries on CPU)
    # skips NaN and returns -inf for an all-NaN one, and a norm must not read -inf.
    bad = jnp.where(jnp.any(jnp.isnan(v)), jnp.nan, jnp.inf)
    return jnp.where(jnp.all(finite), plain, bad).astype(plain.dtype)


def cosine(d, g, d_norm, g_norm):
    """cos(d, g), NaN where either vector is zero (the angle is undefined there).

    Each vector is scaled to unit length before the dot product: the product of two tiny
    norms underflows in float32 (a saturated actor's DPG gradient can be 1e-20), and the
    old ``vdot(d, g) / max(|d| |g|, 1e-30)`` then read 0, which dragged the logged means of
    DDPG's cos(D, ∇θJ), where D = ∇θJ exactly, down to 0.6."""
    defined = (d_norm > 0) & (g_norm > 0)
    unit_d = d / jnp.where(defined, d_norm, 1.0)
    unit_g = g / jnp.where(defined, g_norm, 1.0)
    return jnp.where(defined, jnp.clip(jnp.vdot(unit_d, unit_g), -1.0, 1.0), jnp.nan)


def direction_metrics(direction: PyTree, plain: PyTree) -> dict[str, jax.Array]:
    """``d_norm``, ``dpg_norm``, ``cos_d_dpg`` of a corrected direction against the plain
    gradient it corrects."""
    d, g = flat_vector(direction), flat_vector(plain)
    d_norm, g_norm = norm(d), norm(g)
    return dict(d_norm=d_norm, dpg_norm=g_norm, cos_d_dpg=cosine(d, g, d_norm, g_norm))


# The per-gradient-step metrics every actor-critic family reports (a family may add its own):
# the critic's loss, whether the actor updated, its objective, its direction's diagnostics
# (|D|, |∇θJ|, cos(D, ∇θJ), the critic residual, the CG residual) and the fraction of the
# batch's actions at the bounds.
METRICS = (
    "critic_loss",
    "actor_updated",
    "actor_objective",
    "d_norm",
    "dpg_norm",
    "cos_d_dpg",
    "critic_residual",
    "cg_residual",
    "action_saturation",
)
# |pi(s) - center| at or above this fraction of the half range counts as saturated.
SATURATION_LEVEL = 0.99

# Metrics that may be NaN in a single update by definition (not by divergence): averaged
# over the updates where they are defined, and weighted by their count.
UNDEFINED_ALLOWED = ("cos_d_dpg",)


def summarize_burst(
    metrics: dict[str, np.ndarray], per_step: tuple[str, ...], per_actor: tuple[str, ...]
) -> dict[str, tuple[float, int]]:
    """``{name: (mean, weight)}``: the ``per_step`` metrics over every gradient step, the
    ``per_actor`` ones over the actor updates only (``actor_updated``; NaN where the burst had
    none), and ``cos(D, ∇θJ)`` over the updates where it is defined. ``actor_updates`` is the
    burst's count of actor updates (its value 1)."""
    updated = np.asarray(metrics["actor_updated"], bool)
    steps = int(updated.size)
    out = {name: (float(np.mean(metrics[name])), steps) for name in per_step}
    out["actor_updates"] = (1.0, int(updated.sum()))
    for name in per_actor:
        values = np.asarray(metrics[name])[updated]
        if name in UNDEFINED_ALLOWED:
            values = values[~np.isnan(values)]
        out[name] = (float(np.mean(values)) if values.size else float("nan"), int(values.size))
    return out
