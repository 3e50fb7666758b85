"""The SAC family: soft actor-critic and its Stackelberg version with the TD follower (STSAC).

One module behind the algorithm interface (:mod:`stackrl.algos.base`).

SAC (Haarnoja et al. 2018, with the automatic temperature of the second paper): a
tanh-squashed Gaussian actor with bounded log std, twin critics, the clipped double-Q soft
backup ``y = r + γ(1 - d)(min_k Q̄_k(s', ã') - α log π(ã'|s'))``, ``ã' ~ π_θ(·|s')``, and the
temperature ``α`` tuned towards the target entropy ``-|A|``. It explores by sampling the
policy and is evaluated with its mean action.

STSAC: the actor leads, the critics follow by minimising their own TD loss ``Σ_k mean_i
(Q_k(s_i, a_i) - y_i(θ))²``, where the soft backup ``y(θ)`` goes through the live actor's
reparameterised sample, entropy term included. The leader objective is ``J = mean_i [min_k
Q_k(s_i, ã_i) - α log π(ã_i|s_i)]`` and its direction is the core's
:func:`stackrl.core.stackelberg.stackelberg_direction_and_info`, with every curvature x solver
of the core. The sample's noise is held fixed inside one direction: the standard normals
``ξ`` (for ``ã``) and ``ξ'`` (for ``ã'``) are drawn on the host with the batch
(``Batch.noise``, ``2 |A|`` per transition), so ∇θJ, the residuals and every Hessian- or
Jacobian-vector product of one direction see the same sample, as in Zheng et al.'s code (one
draw per update). ``α`` is held fixed inside a gradient step (it is not a player).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from stackrl.algos import base
from stackrl.algos.base import (
    DENSE_HESSIAN_LIMIT,
    AlgoPreset,
    Batch,
    ConfigError,
    Family,
    LearnerBase,
    check_float,
    direction_metrics,
    summarize_burst,
)
from stackrl.core.losses import critic_loss
from stackrl.core.networks import (
    Critic,
    GaussianActor,
    critic_taps,
    numpy_gaussian_actor,
    squashed_gaussian,
)
from stackrl.core.stackelberg import (
    GroupedLeafFactor,
    LeafFactor,
    stackelberg_direction_and_info,
)

if TYPE_CHECKING:
    from stackrl.algos.config import Config

PyTree = Any

# The TD follower's damping, as for the deterministic family (docs/method.md §8): per critic,
# the follower's system is the same λI + (2/B) Rw Rwᵀ.
TD_DAMPING = 1e-2


@dataclass
class SACFields:
    """The SAC family's own configuration (Config inherits these)."""

    alpha: float = 1.0
    """SAC's entropy temperature α: its initial value, or its value throughout with
    --no-autotune (SB3's fixed ent_coef=0.2 is --alpha 0.2 --no-autotune; its 'auto_0.2' is
    --alpha 0.2)."""
    autotune: bool = True
    """Tune α so that the policy's entropy tends to the target (SAC's automatic temperature)."""
    alpha_lr: float = 1e-3
    """Adam step size of log α."""
    target_entropy_per_dim: float = -1.0
    """Target entropy of the automatic temperature per action dimension (-1: SAC's -|A|)."""
    log_std_min: float = -20.0
    """Lower bound (a clip) of the Gaussian actor's log std."""
    log_std_max: float = 2.0
    """Upper bound (a clip) of the Gaussian actor's log std."""


def validate(cfg: Config) -> None:
    """The SAC family's fields and combinations."""
    inf = math.inf
    check_float(cfg, "alpha", 0.0, inf, True, True)
    check_float(cfg, "alpha_lr", 0.0, inf, True, True)
    check_float(cfg, "target_entropy_per_dim", -inf, inf, True, True)
    check_float(cfg, "log_std_min", -inf, inf, True, True)
    check_float(cfg, "log_std_max", -inf, inf, True, True)
    if cfg.log_std_min >= cfg.log_std_max:
        raise ConfigError(
            f"--log-std-min={cfg.log_std_min:g} --log-std-max={cfg.log_std_max:g}: the lower "
            "bound must be below the upper"
        )
    if cfg.is_stackelberg and cfg.follower != "td":
        raise ConfigError(
            f"--algo={cfg.algo} --follower={cfg.follower}: the SAC family's Stackelberg update "
            "takes the critics' TD loss as the follower; use --follower=td (or --curvature=none)"
        )


def rollback_lr(cfg: Config) -> str:
    """A rollback halves the actor's step size (the actor leads)."""
    return "actor_lr"


class SACState(NamedTuple):
    actor: PyTree
    critic: PyTree  # leading axis: the critic ensemble
    critic_target: PyTree
    log_alpha: jax.Array
    actor_opt: PyTree
    critic_opt: PyTree
    alpha_opt: PyTree
    grad_steps: jax.Array


METRICS = (*base.METRICS, "alpha", "entropy")


class Learner(LearnerBase):
    """SAC's networks, optimizers and jitted update burst (STSAC with a curvature)."""

    metrics = METRICS[:1] + METRICS[2:]
    checked_metrics = ("critic_loss", "actor_objective", "d_norm", "dpg_norm", "alpha")

    def __init__(self, cfg: Config, obs_dim: int, low: np.ndarray, high: np.ndarray):
        self._setup(cfg, obs_dim, low, high)
        self.actor = GaussianActor(tuple(cfg.actor_hidden), self.act_dim)
        self.critic = Critic(tuple(cfg.critic_hidden))
        self.noise_dim = 2 * self.act_dim  # ξ for π(·|s), ξ' for π(·|s')
        self.target_entropy = cfg.target_entropy_per_dim * self.act_dim
        self.actor_tx = optax.adam(cfg.actor_lr)
        self.critic_tx = optax.adam(cfg.critic_lr)
        self.alpha_tx = optax.adam(cfg.alpha_lr)
        self._burst_jit = jax.jit(self._burst, donate_argnums=(0,))
        self._check_dense_hessian()

    # -- the interface -------------------------------------------------------------------------
    def init(self, key: jax.Array) -> SACState:
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_dim), jnp.float32)
        act = jnp.zeros((1, self.act_dim), jnp.float32)
        actor = self.actor.init(k_actor, obs)
        critic = jax.vmap(lambda k: self.critic.init(k, obs, act))(
            jax.random.split(k_critic, self.n_critics)
        )
        log_alpha = jnp.asarray(math.log(self.cfg.alpha), jnp.float32)
        return SACState(
            actor=actor,
            critic=critic,
            critic_target=jax.tree_util.tree_map(jnp.copy, critic),
            log_alpha=log_alpha,
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
            alpha_opt=self.alpha_tx.init(log_alpha),
            grad_steps=jnp.zeros((), jnp.int32),
        )

    def summarize(self, metrics: dict[str, np.ndarray]) -> dict[str, tuple[float, int]]:
        """The critic loss over gradient steps, the rest over actor updates."""
        return summarize_burst(metrics, METRICS[:1], METRICS[2:])

    def policy(self, state: SACState):
        """The Gaussian actor in NumPy: a squashed sample when exploring, the mean otherwise."""
        cfg = self.cfg
        return numpy_gaussian_actor(
            jax.device_get(state.actor),
            self.center,
            self.half_range,
            cfg.log_std_min,
            cfg.log_std_max,
        )

    def _check_dense_hessian(self) -> None:
        cfg = self.cfg
        if not (cfg.curvature == "hessian" and cfg.solver == "exact"):
            return
        shapes = jax.eval_shape(self.init, jax.random.PRNGKey(0))
        n_w = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(shapes.critic))
        if n_w > DENSE_HESSIAN_LIMIT:
            raise ConfigError(
                f"--curvature=hessian --solver=exact forms the dense Hessian of the critics' "
                f"{n_w} parameters; allowed up to {DENSE_HESSIAN_LIMIT}: use --solver=cg, "
                "--solver=block, or smaller --critic-hidden"
            )

    # -- pure pieces -----------------------------------------------------------------------------
    def sample(self, theta: PyTree, obs: jax.Array, xi: jax.Array):
        """``(action in the env's box, log π(action|obs))`` of the reparameterised sample."""
        cfg = self.cfg
        mean, log_std = self.actor.apply(theta, obs)
        unit, logp = squashed_gaussian(mean, log_std, xi, cfg.log_std_min, cfg.log_std_max)
        center = jnp.asarray(self.center, unit.dtype)
        half = jnp.asarray(self.half_range, unit.dtype)
        return center + half * unit, logp

    def mean_action(self, theta: PyTree, obs: jax.Array) -> jax.Array:
        mean, _ = self.actor.apply(theta, obs)
        center = jnp.asarray(self.center, mean.dtype)
        return center + jnp.asarray(self.half_range, mean.dtype) * jnp.tanh(mean)

    def _xi(self, batch: Batch):
        a = self.act_dim
        return batch.noise[..., :a], batch.noise[..., a:]

    def backup(self, theta, critic_target, alpha, batch: Batch, differentiable=False):
        """The soft backup through the live actor ``theta``'s sample at ``s'`` (with ``ξ'``);
        a function of ``theta`` if ``differentiable`` (the TD follower), else held fixed."""
        _, xi_next = self._xi(batch)
        next_act, next_logp = self.sample(theta, batch.next_obs, xi_next.astype(batch.obs.dtype))
        q_next = jnp.min(self.q_all(critic_target, batch.next_obs, next_act), axis=0)
        y = batch.rew + self.cfg.gamma * (1.0 - batch.term) * (q_next - alpha * next_logp)
        return y if differentiable else jax.lax.stop_gradient(y)

    def objective(self, theta, critic, alpha, batch: Batch):
        """``J = mean_i [min_k Q_k(s_i, ã_i) - α log π(ã_i|s_i)]`` and ``(log π, min Q)``."""
        xi, _ = self._xi(batch)
        act, logp = self.sample(theta, batch.obs, xi.astype(batch.obs.dtype))
        q = jnp.min(self.q_all(critic, batch.obs, act), axis=0)
        return jnp.mean(q - alpha * logp), (logp, q)

    def direction(self, theta, critic, critic_target, alpha, batch: Batch, damping=None):
        """The actor's ascent direction, ``∇θJ`` without a curvature, else against the TD
        follower (every critic of the ensemble). Returns ``(D, ∇θJ, CG residual, (log π, min
        Q))`` in float32."""
        theta, critic, critic_target, alpha, b = self._wide(
            (theta, critic, critic_target, alpha, batch)
        )
        # The follower's loss Σ_k mean_i r_ki² as the core's mean over n_critics·B rows of
        # (√n_critics r)²: the same loss, so the damping means the same per critic.
        root = jnp.sqrt(jnp.asarray(self.n_critics, b.obs.dtype))

        def residual(th, w):
            y = self.backup(th, critic_target, alpha, b, differentiable=True)
            return root * (self.q_all(w, b.obs, b.act) - y[None, :]).reshape(-1)

        def factors(w):  # Rw from the critics' per-layer factors, never formed
            return ensemble_factors(w, b.obs, b.act, root)

        direction, info = stackelberg_direction_and_info(
            lambda th, w: self.objective(th, w, alpha, b),
            residual,
            theta,
            critic,
            **self.direction_options(damping),
            has_aux=True,
            residual_factors=factors,
            piecewise_linear=Critic.piecewise_linear,
        )
        return self._narrow((direction, info.grad_leader_j, info.cg_residual, info.aux))

    def saturation(self, theta: PyTree, obs: jax.Array) -> jax.Array:
        """Fraction of the mean action's components within 1% of the half range of a bound."""
        return self.saturated_fraction(self.mean_action(theta, obs))

    # -- the update --------------------------------------------------------------------------------
    def _critic_step(self, state: SACState, batch: Batch):
        alpha = jnp.exp(state.log_alpha)
        y = self.backup(state.actor, state.critic_target, alpha, batch)
        loss, grads = jax.value_and_grad(
            lambda c: critic_loss(self.q_all(c, batch.obs, batch.act), y)
        )(state.critic)
        updates, critic_opt = self.critic_tx.update(grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, updates)
        return state._replace(critic=critic, critic_opt=critic_opt), (loss / self.n_critics, y)

    def _actor_step(self, state: SACState, batch: Batch, y: jax.Array, critic: PyTree):
        """The actor's update against ``critic``, then the temperature's; ``y`` is the critic
        step's backup (the TD follower's ``y(θ)`` at this θ: the same actor, target critics,
        α and noise)."""
        cfg = self.cfg
        alpha = jax.lax.stop_gradient(jnp.exp(state.log_alpha))
        damping = self.damping(state.grad_steps - 1)
        direction, grad_theta_j, cg_residual, (logp, q) = self.direction(
            state.actor, critic, state.critic_target, alpha, batch, damping
        )
        # The TD residual of the critics the direction saw, mean over both.
        residual = jnp.mean((self.q_all(critic, batch.obs, batch.act) - y[None, :]) ** 2)
        neg = jax.tree_util.tree_map(jnp.negative, direction)
        updates, actor_opt = self.actor_tx.update(neg, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, updates)
        log_alpha, alpha_opt = state.log_alpha, state.alpha_opt
        if cfg.autotune:  # SB3's loss: -log α (log π + target entropy), log π held fixed
            gap = jax.lax.stop_gradient(jnp.mean(logp) + self.target_entropy)
            grad = -gap
            updates, alpha_opt = self.alpha_tx.update(grad, alpha_opt, log_alpha)
            log_alpha = optax.apply_updates(log_alpha, updates)
        metrics = dict(
            actor_objective=jnp.mean(q - alpha * logp),
            **direction_metrics(direction, grad_theta_j),
            critic_residual=residual,
            cg_residual=cg_residual.astype(jnp.float32),
            action_saturation=self.saturation(state.actor, batch.obs),
            alpha=alpha,
            entropy=-jnp.mean(logp),
        )
        state = state._replace(
            actor=actor, actor_opt=actor_opt, log_alpha=log_alpha, alpha_opt=alpha_opt
        )
        return state, metrics

    def _grad_step(self, state: SACState, batches: Batch):
        """``critic_updates`` critic steps (one batch each), maybe the actor and temperature
        step (every ``policy_delay``), then the target critics' Polyak step."""
        cfg = self.cfg
        before = state.critic
        state, (losses, ys) = jax.lax.scan(self._critic_step, state, batches)
        batch = jax.tree_util.tree_map(lambda x: x[-1], batches)
        y = ys[-1]
        critic_seen = before if cfg.simultaneous else state.critic
        grad_steps = state.grad_steps + 1
        state = state._replace(grad_steps=grad_steps)
        blank = {k: jnp.float32(0) for k in METRICS[2:]}

        if cfg.policy_delay == 1:
            state, metrics = self._actor_step(state, batch, y, critic_seen)
            updated = jnp.float32(1)
        else:
            do_actor = grad_steps % cfg.policy_delay == 0
            state, metrics = jax.lax.cond(
                do_actor,
                lambda s: self._actor_step(s, batch, y, critic_seen),
                lambda s: (s, blank),
                state,
            )
            updated = do_actor.astype(jnp.float32)
        target = optax.incremental_update(state.critic, state.critic_target, cfg.tau)
        state = state._replace(critic_target=target)
        metrics = {k: v.astype(jnp.float32) for k, v in metrics.items()}
        return state, dict(critic_loss=jnp.mean(losses), actor_updated=updated, **metrics)

    def _burst(self, state: SACState, batches: Batch):
        state, metrics = jax.lax.scan(self._grad_step, state, batches)
        leaves = jax.tree_util.tree_leaves((state.actor, state.critic, state.log_alpha))
        metrics["params_finite"] = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
        return state, metrics


def ensemble_factors(critic: PyTree, obs: jax.Array, act: jax.Array, scale) -> PyTree:
    """The residuals' w-Jacobian of a critic ensemble, as one :class:`GroupedLeafFactor` per
    array.

    The residuals are ``scale · (Q_k(s_i, a_i) - y_i)`` stacked critic by critic (``K·B``
    rows). Critic ``k``'s rows are zero outside its own slice of each ensemble array
    ``(K, m, n)``: row ``(k, i)`` is the outer product of ``a_ki`` and ``scale · d_ki``, each
    critic's own factors (:func:`stackrl.core.networks.critic_taps`), in slice ``k``. So the
    kernel ``Rw Rwᵀ`` is block diagonal over critics, and the exact Gauss-Newton response
    costs ``K`` Grams of per-layer products and ``K`` systems of ``B`` rows, never the
    ``K·B x |w|`` Jacobian."""
    taps = jax.vmap(lambda w: critic_taps(w, obs, act))(critic)

    def group(f: LeafFactor) -> GroupedLeafFactor:
        return GroupedLeafFactor(f.a, scale * f.d)

    return jax.tree_util.tree_map(group, taps.factors, is_leaf=lambda x: isinstance(x, LeafFactor))


_SAC = dict(twin_critics=True, policy_delay=1, critic_updates=1)
# STSAC: the TD follower (both critics) with the exact damped Gauss-Newton response.
_TD_GN = dict(follower="td", curvature="gauss-newton", solver="exact", damping=TD_DAMPING)
# Zheng et al.'s STSAC as their code runs it (stsac/stsac.py, qleader=False in its __main__):
# the actor leads; fixed α = 0.2; both critics follow through min(Q1, Q2); exact
# Hessian-vector products, 10 CG steps from zero, reg 0 (decayed as reg * exp(-t / 1e5));
# both players' gradients at the same parameters; log std clamped to [-20, 2].
_ZHENG = dict(
    follower="td",
    curvature="hessian",
    solver="cg",
    cg_iters=10,
    damping=0.0,
    damping_decay=1e5,
    simultaneous=True,
    autotune=False,
    alpha=0.2,
    log_std_min=-20.0,
    log_std_max=2.0,
)

PRESETS = (
    AlgoPreset(
        "sac",
        "SAC (Haarnoja et al.): squashed Gaussian, twin critics, automatic temperature",
        {**_SAC, "curvature": "none"},
    ),
    AlgoPreset(
        "stsac",
        "Stackelberg SAC, TD follower (both critics): exact damped Gauss-Newton response",
        {**_SAC, **_TD_GN},
    ),
    AlgoPreset(
        "stsac-zheng",
        "Zheng et al.'s STSAC, actor leads: fixed alpha 0.2, Hessian, 10 CG steps",
        {**_SAC, **_ZHENG},
    ),
)

FAMILY = Family(
    name="sac",
    fields=SACFields,
    presets=PRESETS,
    validate=validate,
    learner=Learner,
    rollback_lr=rollback_lr,
    hyper_presets={
        # The paper's schedule for TD3 (16x16, lr 1e-3, batch 100, 10k random steps, bursts of
        # 50), with the temperature at the critics' step size.
        "paper": dict(alpha_lr=1e-3),
        # CleanRL's sac_continuous_action.py: 256x256, policy lr 3e-4, q lr 1e-3 (and α's),
        # batch 256, τ 0.005, γ 0.99, 5000 random steps before the first update, then one
        # gradient step per environment step.
        "standard": dict(
            actor_lr=3e-4,
            critic_lr=1e-3,
            alpha_lr=1e-3,
            batch_size=256,
            tau=0.005,
            gamma=0.99,
            start_steps=5_000,
            update_after=5_000,
            update_every=1,
        ),
    },
)
