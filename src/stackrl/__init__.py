"""stackrl: Stackelberg actor-critic (DDPG, TD3, SAC and their Stackelberg variants).

import stackrl
agent = stackrl.make("fstd3", env="InvertedPendulum-v5", seed=0, preset="paper")
agent.learn(20_000)
agent.save("fstd3.npz")
agent = stackrl.load("fstd3.npz")
"""

from stackrl.algos.config import ALGOS, HYPER_PRESETS, Config, ConfigError, resolve
from stackrl.train.agent import (
    Agent,
    CheckpointWriteError,
    TrainingDiverged,
    TrainingInterrupted,
    load,
    make,
)

__version__ = "0.1.0"
__all__ = [
    "ALGOS",
    "HYPER_PRESETS",
    "Agent",
    "CheckpointWriteError",
    "Config",
    "ConfigError",
    "TrainingDiverged",
    "TrainingInterrupted",
    "load",
    "make",
    "resolve",
]
