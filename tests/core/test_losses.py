"""The TD backup: TD3's target smoothing from the batch's standard normals."""

from __future__ import annotations

import numpy as np
import pytest

from stackrl.algos.learner import Batch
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
