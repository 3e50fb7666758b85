"""Shared fixtures: tiny environments registered for tests, quiet warnings."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest


class UnboundedActionEnv(gym.Env):
    """A 1-d environment whose action space is unbounded (must be refused)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}


if "StackrlUnbounded-v0" not in gym.registry:
    gym.register("StackrlUnbounded-v0", entry_point=UnboundedActionEnv, max_episode_steps=10)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        yield
