"""The Flax critic's per-sample gradient factors against vmapped per-sample gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from stackrl.core.networks import Critic, critic_taps
from stackrl.core.stackelberg import LeafFactor


def test_critic_taps_give_q_action_gradient_and_per_sample_rows():
    with jax.enable_x64(True):
        critic = Critic((5, 3))
        rng = np.random.default_rng(0)
        obs = jnp.asarray(rng.normal(size=(7, 4)))
        act = jnp.asarray(rng.uniform(-1, 1, size=(7, 2)))
        w = jax.tree_util.tree_map(
            lambda x: x.astype(jnp.float64), critic.init(jax.random.PRNGKey(1), obs, act)
        )
        taps = critic_taps(w, obs, act)
        np.testing.assert_allclose(taps.q, critic.apply(w, obs, act), rtol=1e-12)

        def q_one(w_, o, a):
            return critic.apply(w_, o[None], a[None])[0]

        dq_da = jax.vmap(jax.grad(q_one, argnums=2), in_axes=(None, 0, 0))(w, obs, act)
        np.testing.assert_allclose(taps.dq_da, dq_da, rtol=1e-12)
        rows = jax.vmap(lambda o, a: ravel_pytree(jax.grad(q_one)(w, o, a))[0])(obs, act)
        leaves = jax.tree_util.tree_leaves(
            taps.factors, is_leaf=lambda x: isinstance(x, LeafFactor)
        )
        assert len(leaves) == len(jax.tree_util.tree_leaves(w)) == 6
        got = jnp.concatenate([f.rows() for f in leaves], axis=1)
        np.testing.assert_allclose(got, rows, rtol=1e-12, atol=1e-14)
        # The factored diagonal, gram and products agree with the rows they stand for.
        r = jnp.asarray(rng.normal(size=7))
        offset = 0
        for f in leaves:
            g = f.rows()
            v = jnp.asarray(rng.normal(size=g.shape[1]))
            np.testing.assert_allclose(f.diag(), jnp.sum(g * g, 0), rtol=1e-12)
            np.testing.assert_allclose(f.gram(), g @ g.T, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(f.times(v), g @ v, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(f.t_times(r), g.T @ r, rtol=1e-12, atol=1e-14)
            offset += g.shape[1]
        assert offset == rows.shape[1]
