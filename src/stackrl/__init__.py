"""stackrl: Stackelberg deterministic actor-critic (DDPG, TD3 and their Stackelberg variants)."""

__version__ = "0.1.0"
