from __future__ import annotations

import numpy as np

import stackrl

# Small, fast settings: the paper preset (16x16, update bursts of 50), short warm-up.
FAST = dict(
    preset="paper",
    progress=False,
    tensorboard=False,
    start_steps=500,
    update_after=500,
    eval_every=1000,
    eval_episodes=2,
    log_every=500,
)


def fast_agent(algo="td3", seed=0, **overrides):
    return stackrl.make(algo, env="InvertedPendulum-v5", seed=seed, **{**FAST, **overrides})


def leaves(tree):
    import jax

    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def assert_same_state(agent_a, agent_b):
    """The same learner state (networks, optimizers, keys), bit for bit."""
    for a, b in zip(leaves(agent_a.state), leaves(agent_b.state), strict=True):
        np.testing.assert_array_equal(a, b)


def read_rows(path):
    with open(path) as f:
        lines = f.read().strip().split("\n")
    header = lines[0].split(",")
    return [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]


def stop_when(agent, ready):
    """Ask ``agent`` to stop (``request_stop("a test")``) during the first step whose
    transition ``ready(agent, terminated)`` accepts, called as it enters the buffer, before the
    step count moves on. Returns a list that then holds the step the stop comes at."""
    real_add, asked = agent.buffer.add, []

    def add(*args):
        real_add(*args)
        if not asked and ready(agent, args[4]):
            asked.append(agent.step + 1)
            agent.request_stop("a test")

    agent.buffer.add = add
    return asked
