"""Random tiny actor/critic problems as plain pytrees (not Flax), float64 or float32."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


def mlp_params(key, sizes, dtype):
    params = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
        key, k1, k2 = jax.random.split(key, 3)
        params.append(
            {
                "w": jax.random.normal(k1, (fan_in, fan_out), dtype) / jnp.sqrt(fan_in),
                "b": 0.1 * jax.random.normal(k2, (fan_out,), dtype),
            }
        )
    return params


def mlp(params, x, activation=jnp.tanh):
    for layer in params[:-1]:
        x = activation(x @ layer["w"] + layer["b"])
    return x @ params[-1]["w"] + params[-1]["b"]


def pi_fn(theta, obs):
    return jnp.tanh(mlp(theta, obs))


def q_fn(w, obs, act):
    return mlp(w, jnp.concatenate([obs, act], axis=-1))[:, 0]


def q_fn_relu(w, obs, act):
    """:func:`q_fn` with ReLU hidden units: piecewise linear in every pre-activation."""
    return mlp(w, jnp.concatenate([obs, act], axis=-1), activation=jax.nn.relu)[:, 0]


def q_taps(w, obs, act, activation=jnp.tanh):
    """:func:`q_fn` with its per-sample gradient factors (the fast Gauss-Newton path)."""
    from stackrl.core.stackelberg import LeafFactor, Taps, mlp_taps

    layers = [(layer["w"], layer["b"]) for layer in w]
    x = jnp.concatenate([obs, act], axis=-1)
    q, dx, inputs, deltas = mlp_taps(layers, x, activation=activation)
    ones = jnp.ones((obs.shape[0], 1), obs.dtype)
    factors = [
        {"w": LeafFactor(a, d), "b": LeafFactor(ones, d)}
        for a, d in zip(inputs, deltas, strict=True)
    ]
    return Taps(q, dx[:, obs.shape[1] :], factors)


def q_taps_relu(w, obs, act):
    """:func:`q_fn_relu` with its per-sample gradient factors."""
    return q_taps(w, obs, act, activation=jax.nn.relu)


def make_problem(seed, obs_dim=3, act_dim=2, hidden=(4,), batch=8, dtype=jnp.float64):
    """θ, w, obs, targets for a random problem; targets are noisy so residuals are nonzero."""
    key = jax.random.PRNGKey(seed)
    kt, kw, ko, ky = jax.random.split(key, 4)
    theta = mlp_params(kt, (obs_dim, *hidden, act_dim), dtype)
    w = mlp_params(kw, (obs_dim + act_dim, *hidden, 1), dtype)
    obs = jax.random.normal(ko, (batch, obs_dim), dtype)
    targets = jax.random.normal(ky, (batch,), dtype)
    return theta, w, obs, targets


def n_params(tree):
    return sum(x.size for x in jax.tree_util.tree_leaves(tree))


def q_hessian_relu(w, obs, act, targets):
    """``∂²/∂w² mean (q_fn_relu - targets)^2`` from the layer formula, in ``w``'s flat order
    (each layer's ``b`` before its ``w``, as ``ravel_pytree`` orders the keys)."""
    from jax.flatten_util import ravel_pytree

    from stackrl.core.stackelberg import layer_order_indices, relu_mlp_loss_hessian

    layers = [(layer["w"], layer["b"]) for layer in w]
    x = jnp.concatenate([obs, act], axis=-1)
    hessian = relu_mlp_loss_hessian(layers, x, targets)
    perm = ravel_pytree([{"w": k, "b": b} for k, b in layer_order_indices(layers)])[0]
    return hessian[perm][:, perm]


def equations(jaxpr):
    """Every equation of a jaxpr, those of its sub-jaxprs (jit, scan, cond...) included."""
    for eqn in jaxpr.eqns:
        yield eqn
        for param in eqn.params.values():
            for sub in param if isinstance(param, tuple | list) else [param]:
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield from equations(inner)


class TDProblem(NamedTuple):
    """A TD-follower problem: actor θ, critic w, target critic, and a batch of transitions."""

    theta: Any
    w: Any
    w_target: Any
    obs: jax.Array
    act: jax.Array
    rew: jax.Array
    next_obs: jax.Array
    done: jax.Array


GAMMA = 0.9


def make_td_problem(seed, obs_dim=3, act_dim=2, hidden=(4,), batch=8, dtype=jnp.float64):
    """Random θ, w, w̄ and transitions (a fifth of them terminal)."""
    theta, w, obs, _ = make_problem(seed, obs_dim, act_dim, hidden, batch, dtype)
    keys = jax.random.split(jax.random.PRNGKey(1000 + seed), 5)
    w_target = mlp_params(keys[0], (obs_dim + act_dim, *hidden, 1), dtype)
    act = jnp.tanh(jax.random.normal(keys[1], (batch, act_dim), dtype))
    rew = jax.random.normal(keys[2], (batch,), dtype)
    next_obs = jax.random.normal(keys[3], (batch, obs_dim), dtype)
    done = (jax.random.uniform(keys[4], (batch,)) < 0.2).astype(dtype)
    return TDProblem(theta, w, w_target, obs, act, rew, next_obs, done)


def td_functions(p: TDProblem, q=q_fn):
    """``objective(θ, w) = mean Q_w(s, π_θ(s))`` and the TD follower's residuals
    ``r_i(θ, w) = Q_w(s_i, a_i) - (rew_i + γ(1 - d_i) Q_w̄(s'_i, π_θ(s'_i)))``; also the
    backup ``y(θ)``."""

    def backup(theta):
        return p.rew + GAMMA * (1 - p.done) * q(p.w_target, p.next_obs, pi_fn(theta, p.next_obs))

    def objective(theta, w):
        return jnp.mean(q(w, p.obs, pi_fn(theta, p.obs)))

    def residual(theta, w):
        return q(w, p.obs, p.act) - backup(theta)

    return objective, residual, backup


def paper_functions(theta, w, obs, targets, q=q_fn):
    """The seed paper's follower as an instance: ``r_i = Q_w(s_i, π_θ(s_i)) - y_i``."""

    def objective(theta, w):
        return jnp.mean(q(w, obs, pi_fn(theta, obs)))

    def residual(theta, w):
        return q(w, obs, pi_fn(theta, obs)) - targets

    return objective, residual


def mode_id(mode):
    return "-".join(str(v) for v in mode.values())


def by_batch(modes, at_40):
    """pytest params: every mode at B = 8 < |w| (|w| = 29 in these problems), and at B = 40 > |w|
    the modes ``at_40``. The one branch on the batch in the core is the exact Gauss-Newton
    solve's choice between the B x B and the |w| x |w| system; blocks, CG, the Hessian and the
    batch-mean estimator's single row run the same code at any B, and B = 8 checks them."""
    import pytest

    return [pytest.param(m, 8, id=f"8-{mode_id(m)}") for m in modes] + [
        pytest.param(m, 40, id=f"40-{mode_id(m)}") for m in at_40
    ]
