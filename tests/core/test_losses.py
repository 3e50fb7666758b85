"""The TD backup: TD3's target smoothing from the batch's standard normals."""

from __future__ import annotations

import numpy as np
import pytest

from stackrl.algos.base import Batch
from stackrl.core.losses import td_backup

B, OBS, ACT = 5, 3, 2
LOW, HIGH = np.array([-1.0, -2.0], np.float32), np.array([1.0, 2.0], np.float32)


def batch(noise):
    rng = np.random.default_rng(0)
    return Batch(
        rng.normal(size=(B, OBS)).astype(np.float32),
        rng.normal(size=(B, ACT)).astype(np.float32),
        rng.normal(size=B).astype(np.float32),
        rng.normal(size=(B, OBS)).astype(np.float32),
        np.array([0, 1, 0, 0, 1], np.float32),
        noise,
    )


def target_pi(obs):
    return np.tanh(obs[:, :ACT]) * 0.9 * HIGH


def target_q_all(obs, act):  # two critics: the backup takes their minimum
    q1 = obs.sum(1) + (act**2).sum(1)
    return np.stack([q1, q1 - act[:, 0]])


def backup(b, target_noise):
    return np.asarray(
        td_backup(
            target_pi,
            target_q_all,
            b,
            gamma=0.9,
            target_noise=target_noise,
            noise_clip=0.5,
            low=LOW,
            high=HIGH,
        )
    )


def test_noise_is_the_batch_normals_scaled_clipped_and_the_action_clipped():
    z = np.random.default_rng(1).normal(size=(B, ACT)).astype(np.float32) * 3
    b = batch(z)
    eps = np.clip(0.2 * z, -0.5, 0.5) * (HIGH - LOW) / 2
    act = np.clip(target_pi(b.next_obs) + eps, LOW, HIGH)
    want = b.rew + 0.9 * (1 - b.term) * target_q_all(b.next_obs, act).min(0)
    np.testing.assert_allclose(backup(b, 0.2), want, rtol=1e-6)
    # Some entries were clipped, so the test sees both clips.
    assert np.any(np.abs(0.2 * z) > 0.5) and np.any(np.abs(target_pi(b.next_obs) + eps) > HIGH)


def test_without_target_noise_the_batch_noise_is_ignored_and_may_be_empty():
    b = batch(np.zeros((B, 0), np.float32))
    want = b.rew + 0.9 * (1 - b.term) * target_q_all(b.next_obs, target_pi(b.next_obs)).min(0)
    np.testing.assert_allclose(backup(b, 0.0), want, rtol=1e-6)


def test_target_noise_without_matching_batch_noise_is_refused():
    with pytest.raises(ValueError, match="batch.noise of the actions' shape"):
        backup(batch(np.zeros((B, 0), np.float32)), 0.2)


def _cos(d, g):
    import jax.numpy as jnp

    from stackrl.algos.base import cosine, norm

    d, g = jnp.asarray(d, jnp.float32), jnp.asarray(g, jnp.float32)
    return float(cosine(d, g, norm(d), norm(g)))


def test_cosine_of_tiny_parallel_vectors_is_one_and_of_a_zero_vector_undefined():
    g = np.array([3e-20, -4e-20, 1e-20])  # a saturated actor's DPG gradient
    assert _cos(g, g) == pytest.approx(1.0, abs=1e-6)  # |d||g| ~ 1e-39 underflowed to 0
    assert _cos(-2 * g, g) == pytest.approx(-1.0, abs=1e-6)
    assert _cos([1.0, 0.0], [1.0, 1.0]) == pytest.approx(2**-0.5, abs=1e-6)
    from stackrl.algos.base import norm

    assert float(norm(np.float32(g))) == pytest.approx(26**0.5 * 1e-20, rel=1e-5)
    assert float(norm(np.zeros(3, np.float32))) == 0.0
    # Non-finite entries stay visible to the divergence check.
    assert np.isnan(float(norm(np.array([1.0, np.nan], np.float32))))
    assert float(norm(np.array([1.0, -np.inf], np.float32))) == np.inf
    assert np.isnan(_cos([1.0, 2.0], [0.0, 0.0]))


def test_the_norm_of_a_long_non_finite_vector_is_nan_or_inf_under_jit():
    """XLA's max over 1e5 entries on CPU skips NaN and gives -inf for an all-NaN vector: a
    diverged run's message once read "the actor direction |D| is -inf"."""
    import jax

    from stackrl.algos.base import norm

    jnorm = jax.jit(norm)
    nans = np.full(100_000, np.nan, np.float32)
    assert np.isnan(float(jnorm(nans)))
    assert np.isnan(float(jnorm(np.concatenate([np.ones(10, np.float32), nans]))))
    infs = np.ones(100_000, np.float32)
    infs[7] = -np.inf
    assert float(jnorm(infs)) == np.inf
    infs[8] = np.nan
    assert np.isnan(float(jnorm(infs)))
    big = np.full(100_000, 3e-20, np.float32)  # still scaled, still finite
    assert float(jnorm(big)) == pytest.approx(3e-20 * 100_000**0.5, rel=1e-4)


def test_summarize_averages_cos_over_the_updates_where_it_is_defined():
    import stackrl
    from stackrl.algos.deterministic import METRICS, Learner

    summarize = Learner(stackrl.resolve("ddpg", "paper"), OBS, LOW, HIGH).summarize
    n = 4
    metrics = {name: np.ones(n, np.float32) for name in METRICS}
    metrics["actor_updated"] = np.array([True, True, True, False])
    metrics["cos_d_dpg"] = np.array([1.0, np.nan, 0.5, 0.0], np.float32)
    metrics["d_norm"] = np.array([1.0, 0.0, 3.0, 9.0], np.float32)
    out = summarize(metrics)
    assert out["actor_updates"] == (1.0, 3)
    assert out["critic_loss"] == (1.0, 4)  # over every gradient step
    # (1 + 0.5) / 2: the NaN and the skip left out; its weight in the logged interval means is 2
    assert out["cos_d_dpg"][0] == pytest.approx(0.75) and out["cos_d_dpg"][1] == 2
    assert out["d_norm"][0] == pytest.approx(4 / 3)  # the other metrics still over all 3 updates
    assert out["d_norm"][1] == 3
    metrics["cos_d_dpg"][:3] = np.nan
    assert np.isnan(summarize(metrics)["cos_d_dpg"][0])


@pytest.mark.parametrize(
    "raw, expected",
    [
        ([0.0, 0.0], 0.0),  # the centre of the box
        ([10.0, -10.0], 1.0),  # both components pinned at a bound, one at each side
        ([10.0, 0.0], 0.5),  # one of two
        ([2.0, -2.0], 0.0),  # tanh(2) = 0.964: near the bounds but not within 1% of them
        ([3.0, 0.0], 0.5),  # tanh(3) = 0.995
    ],
)
def test_action_saturation_counts_the_components_within_one_percent_of_a_bound(raw, expected):
    import jax

    import stackrl
    from stackrl.algos.deterministic import Learner

    learner = Learner(stackrl.resolve("ddpg", "paper"), OBS, LOW, HIGH)
    actor = learner.init(jax.random.PRNGKey(0)).actor
    # Zero every weight, so that the last bias alone sets pi(s) = center + half * tanh(raw).
    actor = jax.tree_util.tree_map(np.zeros_like, actor)
    actor["params"]["net"]["Dense_2"]["bias"] = np.asarray(raw, np.float32)
    obs = batch(None).obs
    got = float(learner.saturation(actor, obs))
    assert got == pytest.approx(expected)
