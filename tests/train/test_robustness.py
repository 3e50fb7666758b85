"""Divergence guards: a NaN stops the run with a message, or rolls back."""

from __future__ import annotations

import numpy as np
import pytest

import stackrl
from stackrl.train.agent import TrainingDiverged
from tests.train.helpers import fast_agent


def poison_next_bursts(agent, count):
    """Test hook: the next ``count`` update bursts draw batches with NaN rewards (the buffer
    object survives a rollback, so the hook does too)."""
    real = agent.buffer.sample
    left = [count]

    def sample(rng, shape):
        batch = real(rng, shape)
        if left[0] > 0:
            left[0] -= 1
            batch = batch._replace(rew=np.full_like(batch.rew, np.nan))
        return batch

    agent.buffer.sample = sample


def test_nan_stops_with_step_and_quantity_and_keeps_last_checkpoint(tmp_path):
    agent = fast_agent(seed=0)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    good = agent.act(np.zeros(agent.obs_dim, np.float32))
    poison_next_bursts(agent, 1)
    with pytest.raises(TrainingDiverged, match=r"step 2050: .*(NaN|nan)"):
        agent.learn(1000)
    loaded = stackrl.load(tmp_path / "run")
    np.testing.assert_array_equal(loaded.act(np.zeros(agent.obs_dim, np.float32)), good)


def test_rollback_restores_checkpoint_lowers_step_size_and_goes_on(tmp_path):
    agent = fast_agent("fstd3", seed=0, on_divergence="rollback", steps=3000)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    lr, damping = agent.cfg.actor_lr, agent.cfg.damping
    poison_next_bursts(agent, 1)
    agent.learn()
    assert agent.step == 3000 and agent.rollbacks == 1
    assert agent.cfg.actor_lr == lr / 2 and agent.cfg.damping == damping * 10
    log = (tmp_path / "run" / "divergence.log").read_text()
    assert "rolled back to step 2000" in log and "actor_lr" in log
    # The rolled-back values stay in force when the run is resumed later.
    again = fast_agent("fstd3", seed=0, on_divergence="rollback", steps=4000)
    again.attach(tmp_path / "run", resume=True)
    assert again.cfg.actor_lr == lr / 2
    again.learn()
    assert again.step == 4000


def test_rollbacks_are_bounded(tmp_path):
    agent = fast_agent(seed=0, on_divergence="rollback", max_rollbacks=2)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    poison_next_bursts(agent, 100)
    with pytest.raises(TrainingDiverged):
        agent.learn(2000)
    assert agent.rollbacks == 2
