"""The Flax critic's per-sample gradient factors against vmapped per-sample gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from stackrl.core.networks import Critic, critic_taps
from stackrl.core.stackelberg import LeafFactor


def test_critic_taps_give_q_action_gradient_and_per_sample_rows():
    # Everything is computed in one jitted call: eagerly, each small op compiled on its own
    # and took most of this test's time.
    with jax.enable_x64(True):
        critic = Critic((5, 3))
        rng = np.random.default_rng(0)
        obs = jnp.asarray(rng.normal(size=(7, 4)))
        act = jnp.asarray(rng.uniform(-1, 1, size=(7, 2)))
        w = jax.tree_util.tree_map(
            lambda x: x.astype(jnp.float64), critic.init(jax.random.PRNGKey(1), obs, act)
        )
        n_w = ravel_pytree(w)[0].shape[0]
        r = jnp.asarray(rng.normal(size=7))
        v = jnp.asarray(rng.normal(size=n_w))

        def q_one(w_, o, a):
            return critic.apply(w_, o[None], a[None])[0]

        @jax.jit
        def compute(w, obs, act, r, v):
            taps = critic_taps(w, obs, act)
            dq_da = jax.vmap(jax.grad(q_one, argnums=2), in_axes=(None, 0, 0))(w, obs, act)
            rows = jax.vmap(lambda o, a: ravel_pytree(jax.grad(q_one)(w, o, a))[0])(obs, act)
            leaves = jax.tree_util.tree_leaves(
                taps.factors, is_leaf=lambda x: isinstance(x, LeafFactor)
            )
            # Per leaf: its rows, and the factored diagonal, gram and products, with the
            # slice of v that matches the leaf's columns.
            per_leaf, offset = [], 0
            for f in leaves:
                g = f.rows()
                vl = v[offset : offset + g.shape[1]]
                offset += g.shape[1]
                per_leaf.append((g, vl, f.diag(), f.gram(), f.times(vl), f.t_times(r)))
            return taps.q, taps.dq_da, dq_da, rows, critic.apply(w, obs, act), per_leaf, offset

        q, taps_dq_da, dq_da, rows, q_direct, per_leaf, offset = compute(w, obs, act, r, v)
        np.testing.assert_allclose(q, q_direct, rtol=1e-12)
        np.testing.assert_allclose(taps_dq_da, dq_da, rtol=1e-12)
        assert len(per_leaf) == len(jax.tree_util.tree_leaves(w)) == 6
        got = jnp.concatenate([leaf[0] for leaf in per_leaf], axis=1)
        np.testing.assert_allclose(got, rows, rtol=1e-12, atol=1e-14)
        # The factored diagonal, gram and products agree with the rows they stand for.
        for g, vl, diag, gram, times, t_times in per_leaf:
            np.testing.assert_allclose(diag, jnp.sum(g * g, 0), rtol=1e-12)
            np.testing.assert_allclose(gram, g @ g.T, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(times, g @ vl, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(t_times, g.T @ r, rtol=1e-12, atol=1e-14)
        assert offset == rows.shape[1] == n_w
