"""Critic backups and losses (docs/method.md §1, §8)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp


def td_backup(
    target_pi: Callable[[jax.Array], jax.Array],
    target_q_all: Callable[[jax.Array, jax.Array], jax.Array],
    batch,
    *,
    gamma: float,
    target_noise: float,
    noise_clip: float,
    low: jax.Array,
    high: jax.Array,
    differentiable: bool = False,
) -> jax.Array:
    """``y = r + γ (1 - terminated) min_k Q̄_k(s', ã)``, held fixed (stop-gradient) unless
    ``differentiable``: the TD follower differentiates it in the actor that ``target_pi``
    closes over (the live actor in the backup).

    ``ã = π̄(s')`` for DDPG; with ``target_noise > 0`` (TD3) ``ã = clip(π̄(s') + ε, low, high)``,
    ``ε = clip(target_noise · z, ±noise_clip)`` in units of the action half-range, where ``z =
    batch.noise`` are standard normals drawn with the batch (on the host: a threefry draw inside
    the update cost 40% of a TD3 step on CPU). With one critic the minimum is that critic. A
    truncated episode is not terminated: it bootstraps.
    """
    next_act = target_pi(batch.next_obs)
    if target_noise > 0:
        if batch.noise.shape != next_act.shape:
            raise ValueError(
                f"target_noise > 0 needs batch.noise of the actions' shape {next_act.shape}, "
                f"got {batch.noise.shape} (sample the batch with noise_dim=act_dim)"
            )
        half = (high - low) / 2
        eps = batch.noise.astype(next_act.dtype) * target_noise
        eps = jnp.clip(eps, -noise_clip, noise_clip) * half
        next_act = jnp.clip(next_act + eps, low, high)
    q_next = jnp.min(target_q_all(batch.next_obs, next_act), axis=0)
    y = batch.rew + gamma * (1.0 - batch.term) * q_next
    return y if differentiable else jax.lax.stop_gradient(y)


def critic_loss(q_values: jax.Array, targets: jax.Array) -> jax.Array:
    """``Σ_k mean_i (Q_k(s_i, a_i) - y_i)^2`` over the critic ensemble (``q_values``: (K, B))."""
    return jnp.sum(jnp.mean((q_values - targets[None, :]) ** 2, axis=1))
