"""One jitted update burst for every algorithm: critic, actor (Stackelberg or not), targets.

DDPG is TD3 with its tricks switched off (one critic, no smoothing, no delay). Every
Stackelberg preset only changes configuration: the seed paper's follower goes through
:func:`stackrl.core.stackelberg.actor_direction_and_info`, the TD follower (the critic's own
TD loss, the live actor in the backup) through
:func:`stackrl.core.stackelberg.stackelberg_direction_and_info`, and the critic as leader
through :func:`stackrl.core.stackelberg.total_derivative_and_info`.
"""

from __future__ import annotations

import contextlib
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from stackrl.algos.config import Config
from stackrl.core.losses import critic_loss, td_backup
from stackrl.core.networks import Actor, Critic, critic_loss_hessian, critic_taps
from stackrl.core.stackelberg import (
    actor_direction_and_info,
    stackelberg_direction_and_info,
    total_derivative_and_info,
)

PyTree = Any


class Batch(NamedTuple):
    """Transitions; leading axes are whatever the caller stacks (``(B,)`` for one batch)."""

    obs: jax.Array
    act: jax.Array
    rew: jax.Array
    next_obs: jax.Array
    term: jax.Array  # 1.0 where the episode terminated (not where it was truncated)
    # Standard normals (..., act_dim) for TD3's target smoothing, or (..., 0) where unused.
    noise: jax.Array


class TrainState(NamedTuple):
    actor: PyTree
    critic: PyTree  # leading axis: the critic ensemble (1 for DDPG, 2 for TD3)
    actor_target: PyTree
    critic_target: PyTree
    actor_opt: PyTree
    critic_opt: PyTree
    grad_steps: jax.Array  # gradient steps taken so far (for the policy delay)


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


class Learner:
    """Networks, optimizers and the jitted update burst of one configuration."""

    def __init__(self, cfg: Config, obs_dim: int, low: np.ndarray, high: np.ndarray):
        self.cfg = cfg
        self.obs_dim = obs_dim
        self.low = np.asarray(low, np.float32)
        self.high = np.asarray(high, np.float32)
        self.center = (self.high + self.low) / 2
        self.half_range = (self.high - self.low) / 2
        self.act_dim = int(self.low.shape[0])
        self.actor = Actor(
            tuple(cfg.actor_hidden), self.act_dim, tuple(self.center), tuple(self.half_range)
        )
        self.critic = Critic(tuple(cfg.critic_hidden))
        self.n_critics = 2 if cfg.twin_critics else 1
        # Standard normals each sampled transition carries (Batch.noise): TD3's smoothing.
        self.noise_dim = self.act_dim if cfg.target_noise > 0 else 0
        self.actor_tx = optax.adam(cfg.actor_lr)
        self.critic_tx = optax.adam(cfg.critic_lr)
        self._burst_jit = jax.jit(self._burst, donate_argnums=(0,))

    def burst(self, state: TrainState, batches: Batch):
        """The jitted :meth:`_burst`, under JAX's x64 mode where the direction is float64
        (``direction_dtype``): x64 is a tracing-time switch, so every call must be inside it."""
        float64 = self.cfg.direction_dtype == "float64"
        with jax.enable_x64(True) if float64 else contextlib.nullcontext():
            return self._burst_jit(state, batches)

    # -- state ---------------------------------------------------------------------------
    def init(self, key: jax.Array) -> TrainState:
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_dim), jnp.float32)
        act = jnp.zeros((1, self.act_dim), jnp.float32)
        actor = self.actor.init(k_actor, obs)
        critic = jax.vmap(lambda k: self.critic.init(k, obs, act))(
            jax.random.split(k_critic, self.n_critics)
        )
        return TrainState(
            actor=actor,
            critic=critic,
            # Separate buffers: the burst donates its input state.
            actor_target=jax.tree_util.tree_map(jnp.copy, actor),
            critic_target=jax.tree_util.tree_map(jnp.copy, critic),
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
            grad_steps=jnp.zeros((), jnp.int32),
        )

    # -- pure pieces -----------------------------------------------------------------------
    def pi(self, theta: PyTree, obs: jax.Array) -> jax.Array:
        return self.actor.apply(theta, obs)

    def saturation(self, theta: PyTree, obs: jax.Array) -> jax.Array:
        """Fraction of the action components of ``pi_theta(obs)`` at the bounds: within
        ``1 - SATURATION_LEVEL`` of the half range from ``low`` or ``high`` (where tanh's
        gradient is below 0.02, so the DPG gradient through the actor all but vanishes)."""
        unit = (self.pi(theta, obs) - self.center) / self.half_range
        return jnp.mean((jnp.abs(unit) >= SATURATION_LEVEL).astype(jnp.float32))

    def q(self, w: PyTree, obs: jax.Array, act: jax.Array) -> jax.Array:
        """One critic ``Q_w(s, a)``, shape ``(B,)``."""
        return self.critic.apply(w, obs, act)

    def q_all(self, critic: PyTree, obs: jax.Array, act: jax.Array) -> jax.Array:
        """Every critic of the ensemble, shape ``(n_critics, B)``."""
        return jax.vmap(self.q, in_axes=(0, None, None))(critic, obs, act)

    def backup(self, theta: PyTree, critic_target: PyTree, batch: Batch, differentiable=False):
        """The critic's backup ``y`` through actor ``theta`` (target or live, ``backup_actor``);
        ``differentiable``: not stopped, a function of ``theta`` (the TD follower)."""
        cfg = self.cfg
        return td_backup(
            lambda obs: self.pi(theta, obs),
            lambda obs, act: self.q_all(critic_target, obs, act),
            batch,
            gamma=cfg.gamma,
            target_noise=cfg.target_noise,
            noise_clip=cfg.noise_clip,
            low=jnp.asarray(self.low, batch.obs.dtype),
            high=jnp.asarray(self.high, batch.obs.dtype),
            differentiable=differentiable,
        )

    def backup_actor(self, state: TrainState) -> PyTree:
        return state.actor if self.cfg.backup_actor == "live" else state.actor_target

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

    def _critic_step(self, state: TrainState, batch: Batch):
        cfg = self.cfg
        y = self.backup(self.backup_actor(state), state.critic_target, batch)
        leader = {}
        if cfg.follower == "actor" and cfg.is_stackelberg:
            loss, grads, leader = self._critic_leader_gradient(state, batch)
        else:
            loss, grads = jax.value_and_grad(
                lambda c: critic_loss(self.q_all(c, batch.obs, batch.act), y)
            )(state.critic)
        updates, critic_opt = self.critic_tx.update(grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, updates)
        state = state._replace(critic=critic, critic_opt=critic_opt)
        return state, (loss / self.n_critics, y, leader)

    def _critic_leader_gradient(self, state: TrainState, batch: Batch):
        """The critic's TD-loss gradient as a leader's total derivative, the actor following
        (best-responding) by ascending ``J`` (:func:`total_derivative_and_info`)."""
        cfg = self.cfg
        critic, actor, critic_target, b = self._wide(
            (state.critic, state.actor, state.critic_target, batch)
        )

        def leader_objective(c, theta):  # -L_q(w, θ): the live actor in the backup
            y = self.backup(theta, critic_target, b, differentiable=True)
            loss = critic_loss(self.q_all(c, b.obs, b.act), y)
            return -loss, loss

        def follower_loss(c, theta):  # -J(θ, w), J on Q1
            q1 = jax.tree_util.tree_map(lambda x: x[0], c)
            return -jnp.mean(self.q(q1, b.obs, self.pi(theta, b.obs)))

        direction, info = total_derivative_and_info(
            leader_objective,
            follower_loss,
            critic,
            actor,
            solver=cfg.solver,
            block_size=cfg.block_size,
            cg_iters=cfg.cg_iters,
            damping=self.damping(state.grad_steps),
            has_aux=True,
        )
        direction, plain, residual, loss = self._narrow(
            (direction, info.grad_leader_j, info.cg_residual, info.aux)
        )
        leader = dict(direction_metrics(direction, plain), cg_residual=residual.astype(jnp.float32))
        return loss, jax.tree_util.tree_map(jnp.negative, direction), leader

    def direction(
        self, theta: PyTree, w: PyTree, obs: jax.Array, y: jax.Array, damping=None, curvature=None
    ):
        """The actor's direction against the seed paper's follower and its
        :class:`DirectionInfo` for critic ``w``, computed in ``direction_dtype`` and returned in
        float32 (the parameters' dtype). ``damping``, ``curvature``: instead of the config's."""
        cfg = self.cfg
        theta, w, obs, y = self._wide((theta, w, obs, y))
        direction, info = actor_direction_and_info(
            self.q,
            self.pi,
            theta,
            w,
            obs,
            y,
            curvature=cfg.curvature if curvature is None else curvature,
            solver=cfg.solver,
            block_size=cfg.block_size,
            cg_iters=cfg.cg_iters,
            damping=cfg.damping if damping is None else damping,
            estimator=cfg.estimator,
            sign=cfg.sign,
            q_taps=critic_taps,
            piecewise_linear_critic=Critic.piecewise_linear,
            loss_hessian=critic_loss_hessian if Critic.piecewise_linear else None,
        )
        return self._narrow((direction, info))

    def td_direction(self, theta, w, critic_target, batch: Batch, damping=None):
        """The actor's direction against the TD follower: Q1 minimising its TD loss
        ``mean_i (Q1_w(s_i, a_i) - y_i(θ))²`` with the live actor in the backup ``y_i(θ)``.
        Returns ``(D, ∇θJ, CG residual, Q1(s, π(s)), mean r²)`` in float32."""
        cfg = self.cfg
        theta, w, critic_target, b = self._wide((theta, w, critic_target, batch))

        def objective(th, w_):
            q = self.q(w_, b.obs, self.pi(th, b.obs))
            return jnp.mean(q), q

        def residual(th, w_):
            return self.q(w_, b.obs, b.act) - self.backup(th, critic_target, b, True)

        def loss_hessian(th, w_):
            return critic_loss_hessian(w_, b.obs, b.act, self.backup(th, critic_target, b, True))

        direction, info = stackelberg_direction_and_info(
            objective,
            residual,
            theta,
            w,
            curvature=cfg.curvature,
            solver=cfg.solver,
            block_size=cfg.block_size,
            cg_iters=cfg.cg_iters,
            damping=cfg.damping if damping is None else damping,
            has_aux=True,
            residual_factors=lambda w_: critic_taps(w_, b.obs, b.act).factors,
            loss_hessian=loss_hessian if Critic.piecewise_linear else None,
            piecewise_linear=Critic.piecewise_linear,
        )
        r = residual(theta, w)
        return self._narrow(
            (direction, info.grad_leader_j, info.cg_residual, info.aux, jnp.mean(r * r))
        )

    def _actor_step(self, state: TrainState, batch: Batch, y: jax.Array, critic: PyTree):
        """The actor's update against ``critic`` (the critic after this gradient step's update,
        or before it with ``simultaneous``); ``y`` is the critic step's backup."""
        cfg = self.cfg
        w = jax.tree_util.tree_map(lambda x: x[0], critic)  # Q1 is the follower
        obs = batch.obs
        damping = self.damping(state.grad_steps - 1)  # counted before this gradient step
        if cfg.follower == "td" and cfg.is_stackelberg:
            direction, grad_theta_j, cg_residual, q_pi, residual = self.td_direction(
                state.actor, w, state.critic_target, batch, damping
            )
        else:
            # The critic leads (follower "actor"): the actor takes the plain DPG step.
            curvature = "none" if cfg.follower == "actor" else None
            direction, info = self.direction(state.actor, w, obs, y, damping, curvature)
            grad_theta_j, cg_residual, q_pi = info.grad_theta_j, info.cg_residual, info.q
            residual = jnp.mean((q_pi - y) ** 2)
        neg = jax.tree_util.tree_map(jnp.negative, direction)
        updates, actor_opt = self.actor_tx.update(neg, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, updates)

        metrics = dict(
            actor_objective=jnp.mean(q_pi),
            **direction_metrics(direction, grad_theta_j),
            critic_residual=residual,
            cg_residual=cg_residual.astype(jnp.float32),
            action_saturation=self.saturation(state.actor, obs),
        )
        tau = cfg.tau
        state = state._replace(
            actor=actor,
            actor_opt=actor_opt,
            actor_target=optax.incremental_update(actor, state.actor_target, tau),
            critic_target=optax.incremental_update(state.critic, state.critic_target, tau),
        )
        return state, metrics

    def _grad_step(self, state: TrainState, batches: Batch):
        """``critic_updates`` critic steps (one batch each), then maybe the actor step."""
        before = state.critic
        state, (losses, ys, leader) = jax.lax.scan(self._critic_step, state, batches)
        batch = jax.tree_util.tree_map(lambda x: x[-1], batches)
        y = ys[-1]
        critic_seen = before if self.cfg.simultaneous else state.critic
        grad_steps = state.grad_steps + 1
        state = state._replace(grad_steps=grad_steps)
        blank = dict(
            actor_objective=jnp.float32(0),
            d_norm=jnp.float32(0),
            dpg_norm=jnp.float32(0),
            cos_d_dpg=jnp.float32(0),
            critic_residual=jnp.float32(0),
            cg_residual=jnp.float32(0),
            action_saturation=jnp.float32(0),
        )

        def skip(s):
            return s, blank

        if self.cfg.policy_delay == 1:
            state, metrics = self._actor_step(state, batch, y, critic_seen)
            updated = jnp.float32(1)
        else:
            do_actor = grad_steps % self.cfg.policy_delay == 0
            state, metrics = jax.lax.cond(
                do_actor, lambda s: self._actor_step(s, batch, y, critic_seen), skip, state
            )
            updated = do_actor.astype(jnp.float32)
        # The critic leads: the diagnostics are its direction's (last critic update's).
        metrics.update({k: v[-1] for k, v in leader.items()})
        metrics = {k: v.astype(jnp.float32) for k, v in metrics.items()}
        return state, dict(critic_loss=jnp.mean(losses), actor_updated=updated, **metrics)

    def _burst(self, state: TrainState, batches: Batch):
        """Scan :meth:`_grad_step` over the leading axis of ``batches`` ``(G, C, B, ...)``.

        ``metrics["params_finite"]`` says whether every actor and critic parameter is finite
        after the burst."""
        state, metrics = jax.lax.scan(self._grad_step, state, batches)
        leaves = jax.tree_util.tree_leaves((state.actor, state.critic))
        metrics["params_finite"] = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
        return state, metrics


def flat_vector(tree) -> jax.Array:
    return jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(tree)])


def direction_metrics(direction: PyTree, plain: PyTree) -> dict[str, jax.Array]:
    """``d_norm``, ``dpg_norm``, ``cos_d_dpg`` of a corrected direction against the plain
    gradient it corrects."""
    d, g = flat_vector(direction), flat_vector(plain)
    d_norm, g_norm = norm(d), norm(g)
    return dict(d_norm=d_norm, dpg_norm=g_norm, cos_d_dpg=cosine(d, g, d_norm, g_norm))


def norm(v):
    """Euclidean norm scaled by max abs(v) first, so that tiny vectors do not square to 0
    (XLA on CPU flushes float32 subnormals: the plain norm of 1e-20s is 0)."""
    scale = jnp.max(jnp.abs(v))
    ok = (scale > 0) & jnp.isfinite(scale)
    safe = jnp.where(ok, scale, 1.0)
    # NaN or Inf entries give NaN or Inf, as the plain norm does, for the divergence check.
    return jnp.where(ok, safe * jnp.linalg.norm(v / safe), jnp.where(scale == 0, 0.0, scale))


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


# Metrics that may be NaN in a single update by definition (not by divergence): averaged
# over the updates where they are defined, and weighted by their count (``NAME_updates``).
UNDEFINED_ALLOWED = ("cos_d_dpg",)


def summarize(metrics: dict[str, np.ndarray]) -> dict[str, float]:
    """Means of a burst's metrics: critic loss over gradient steps, the rest over actor
    updates only (NaN where the burst had none; cos(D, ∇θJ) over the updates where it is
    defined, with their count as ``cos_d_dpg_updates``)."""
    updated = np.asarray(metrics["actor_updated"], bool)
    out = {"critic_loss": float(np.mean(metrics["critic_loss"]))}
    out["actor_updates"] = int(updated.sum())
    for name in METRICS[2:]:
        values = np.asarray(metrics[name])[updated]
        if name in UNDEFINED_ALLOWED:
            values = values[~np.isnan(values)]
            out[f"{name}_updates"] = int(values.size)  # its weight in the interval means
        out[name] = float(np.mean(values)) if values.size else float("nan")
    return out
