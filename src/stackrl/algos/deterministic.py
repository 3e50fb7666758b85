"""The deterministic actor-critic family: DDPG, TD3 and every Stackelberg version of them.

One module behind the algorithm interface (:mod:`stackrl.algos.base`): its own config fields,
its presets (configuration only), its checks, and one jitted update burst for every preset:
critic, actor (Stackelberg or not), targets. DDPG is TD3 with its tricks switched off (one
critic, no smoothing, no delay). The seed paper's follower goes through
:func:`stackrl.core.stackelberg.actor_direction_and_info`, the TD follower (the critic's own TD
loss, the live actor in the backup) through
:func:`stackrl.core.stackelberg.stackelberg_direction_and_info`, and the critic as leader
through :func:`stackrl.core.stackelberg.total_derivative_and_info`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from stackrl.algos.base import (
    DENSE_HESSIAN_LIMIT,
    METRICS,
    AlgoPreset,
    Batch,
    ConfigError,
    Family,
    LearnerBase,
    check_choice,
    check_float,
    direction_metrics,
    summarize_burst,
)
from stackrl.core.losses import critic_loss, td_backup
from stackrl.core.networks import Actor, Critic, critic_loss_hessian, critic_taps, numpy_actor
from stackrl.core.stackelberg import (
    ESTIMATORS,
    actor_direction_and_info,
    stackelberg_direction_and_info,
    total_derivative_and_info,
)

if TYPE_CHECKING:
    from stackrl.algos.config import Config

PyTree = Any

# Damping of the TD-follower presets' exact Gauss-Newton solve. The B x B kernel system
# λI + (2/B) Rw Rwᵀ of a trained critic is near-singular at λ = 1e-5: on InvertedPendulum its
# condition number is 3e8-4e9 and the float32 direction is rounding (error 1.5-1.8 relative to
# float64); at 1e-2 the error is at most 6e-3 on InvertedPendulum and HalfCheetah (tuning seed
# 100; benchmarks/td_damping.py, results/td-damping, docs/method.md §8).
TD_DAMPING = 1e-2

BACKUP_ACTORS = ("target", "live")


@dataclass
class DeterministicFields:
    """The deterministic family's own configuration (Config inherits these)."""

    target_noise: float = 0.2
    """Target-policy smoothing noise std, in units of the action half-range (0 disables)."""
    noise_clip: float = 0.5
    """Clip of the target-policy smoothing noise, in units of the action half-range."""
    expl_noise: float = 0.1
    """Gaussian exploration noise std, in units of the action half-range."""
    estimator: str = "per-sample"
    """Gauss-Newton estimator: `per-sample` (Prop. 1) or `batch-mean` (App. I listing)."""
    sign: float = -1.0
    """Sign of the correction: -1 as Eq. 7 writes it, +1 as the App. I listing computes it."""
    backup_actor: str = "target"
    """Actor in the critic's backup: `target` (the target actor, as DDPG/TD3) or `live` (the
    actor being trained, as Zheng et al.'s Stackelberg code)."""


def forms_dense_hessian(cfg: Config) -> bool:
    """Whether the learner forms the follower's dense Hessian: the exact solve, and for the
    actor as follower (the critic leads) also the block solve, whose blocks are cut out of the
    dense Hessian of J in θ. For a critic follower the block solve takes the Gauss-Newton
    blocks instead, because stackrl's critic is piecewise linear (``Critic.piecewise_linear``,
    ReLU); a smooth critic would form it there too."""
    if cfg.curvature != "hessian":
        return False
    return cfg.solver == "exact" or (cfg.follower == "actor" and cfg.solver == "block")


def rollback_lr(cfg: Config) -> str:
    """The step size a rollback halves: the corrected player's, the critic's where it leads
    (``follower="actor"``), else the actor's."""
    return "critic_lr" if cfg.follower == "actor" and cfg.is_stackelberg else "actor_lr"


def validate(cfg: Config) -> None:
    """The deterministic family's fields and combinations."""
    inf = float("inf")
    check_float(cfg, "target_noise", 0.0, inf, False, True)
    check_float(cfg, "noise_clip", 0.0, inf, False, True)
    check_float(cfg, "expl_noise", 0.0, inf, False, True)
    check_float(cfg, "sign", -inf, inf, True, True)
    check_choice(cfg, "estimator", ESTIMATORS)
    check_choice(cfg, "backup_actor", BACKUP_ACTORS)
    if cfg.estimator == "batch-mean" and cfg.curvature != "gauss-newton":
        raise ConfigError(
            "--estimator=batch-mean is only defined with --curvature=gauss-newton "
            f"(got --curvature={cfg.curvature})"
        )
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

PRESETS = (
    AlgoPreset("ddpg", "DDPG (Spinning Up): one critic, no target smoothing", {**_DDPG, **_NONE}),
    AlgoPreset("td3", "TD3 (Fujimoto et al.): twin critics, smoothing, delay 2", {**_TD3, **_NONE}),
    AlgoPreset(
        "ddpg-ttsu",
        "DDPG, two time scales: 10 critic updates per actor update",
        {**_DDPG, **_NONE, "critic_updates": 10},
    ),
    AlgoPreset(
        "sddpg",
        "Stackelberg DDPG: exact Hessian, dense solve (small critics: --preset paper)",
        {**_DDPG, **_HESS_EXACT},
    ),
    AlgoPreset(
        "std3",
        "Stackelberg TD3: exact Hessian, dense solve (small critics: --preset paper)",
        {**_TD3, **_HESS_EXACT},
    ),
    AlgoPreset("sddpg-cg", "SDDPG with 5 CG iterations on the Hessian", {**_DDPG, **_HESS_CG}),
    AlgoPreset("std3-cg", "STD3 with 5 CG iterations on the Hessian", {**_TD3, **_HESS_CG}),
    AlgoPreset("sddpg-bd", "SDDPG with the Hessian's diagonal (o=1)", {**_DDPG, **_HESS_BD}),
    AlgoPreset(
        "fsddpg", "Fast SDDPG (Eq. 7): Gauss-Newton, per-sample, diagonal", {**_DDPG, **_GN_BLOCK}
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
)


class TrainState(NamedTuple):
    actor: PyTree
    critic: PyTree  # leading axis: the critic ensemble (1 for DDPG, 2 for TD3)
    actor_target: PyTree
    critic_target: PyTree
    actor_opt: PyTree
    critic_opt: PyTree
    grad_steps: jax.Array  # gradient steps taken so far (for the policy delay)


class Learner(LearnerBase):
    """Networks, optimizers and the jitted update burst of one configuration."""

    def __init__(self, cfg: Config, obs_dim: int, low: np.ndarray, high: np.ndarray):
        self._setup(cfg, obs_dim, low, high)
        self.actor = Actor(
            tuple(cfg.actor_hidden), self.act_dim, tuple(self.center), tuple(self.half_range)
        )
        self.critic = Critic(tuple(cfg.critic_hidden))
        # Standard normals each sampled transition carries (Batch.noise): TD3's smoothing.
        self.noise_dim = self.act_dim if cfg.target_noise > 0 else 0
        self.actor_tx = optax.adam(cfg.actor_lr)
        self.critic_tx = optax.adam(cfg.critic_lr)
        self._burst_jit = jax.jit(self._burst, donate_argnums=(0,))
        self._check_dense_hessian()

    # -- the interface (stackrl.algos.base.Learner) ------------------------------------------
    metrics = METRICS[:1] + METRICS[2:]  # actor_updated is a flag, not a mean
    checked_metrics = ("critic_loss", "actor_objective", "d_norm", "dpg_norm")

    def summarize(self, metrics: dict[str, np.ndarray]) -> dict[str, tuple[float, int]]:
        """The critic loss over gradient steps, the rest over actor updates."""
        return summarize_burst(metrics, METRICS[:1], METRICS[2:])

    def policy(self, state: TrainState):
        """The actor in NumPy; exploration adds Gaussian noise of ``expl_noise`` half-ranges."""
        act = numpy_actor(jax.device_get(state.actor), self.center, self.half_range)
        std, low, high, half = self.cfg.expl_noise, self.low, self.high, self.half_range

        def policy(obs: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
            a = act(obs)
            if rng is None:
                return a
            return np.clip(a + rng.normal(0.0, std, a.shape) * half, low, high)

        return policy

    def _check_dense_hessian(self) -> None:
        """Refuse a dense follower Hessian above DENSE_HESSIAN_LIMIT parameters."""
        cfg = self.cfg
        if not forms_dense_hessian(cfg):
            return
        shapes = jax.eval_shape(self.init, jax.random.PRNGKey(0))
        follower = "actor" if cfg.follower == "actor" else "critic"
        tree = shapes.actor if follower == "actor" else shapes.critic
        n_w = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(tree))
        if follower == "critic":
            n_w //= self.n_critics
        if n_w <= DENSE_HESSIAN_LIMIT:
            return
        nbytes = np.dtype(cfg.direction_dtype).itemsize
        instead = (
            "use --solver=cg, or smaller --actor-hidden"
            if follower == "actor"
            else "use --solver=cg, or --solver=block (the block diagonal: SDDPG-BD, another "
            "method), or smaller --critic-hidden"
        )
        raise ConfigError(
            f"--curvature=hessian --solver={cfg.solver} forms the dense Hessian of the "
            f"{follower}'s {n_w} parameters ({nbytes * n_w**2 / 1e9:.1f} GB); allowed up to "
            f"{DENSE_HESSIAN_LIMIT} parameters: {instead}"
        )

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
        return self.saturated_fraction(self.pi(theta, obs))

    def q(self, w: PyTree, obs: jax.Array, act: jax.Array) -> jax.Array:
        """One critic ``Q_w(s, a)``, shape ``(B,)``."""
        return self.critic.apply(w, obs, act)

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
            **self.direction_options(damping),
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


FAMILY = Family(
    name="deterministic",
    fields=DeterministicFields,
    presets=PRESETS,
    validate=validate,
    learner=Learner,
    rollback_lr=rollback_lr,
    hyper_presets={"paper": dict(expl_noise=0.1), "standard": dict(expl_noise=0.1)},
)
