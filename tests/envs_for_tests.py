"""Environments given to stackrl as `module:Class` in tests (no registration, no time limit)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class PointEnv(gym.Env):
    """A point on a line; the action moves it; the reward is -(x - target)^2."""

    def __init__(self, target: float = 0.0):
        self.target = float(target)
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-2, 2))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x = float(np.clip(self.x + 0.1 * float(action[0]), -10, 10))
        reward = -((self.x - self.target) ** 2)
        return np.array([self.x], np.float32), reward, False, False, {}


def make_point(target: float = 0.0) -> PointEnv:
    return PointEnv(target=target)


class NotAnEnv:
    pass
