"""Benchmark (not a test): where one environment step of the training loop spends its time.

    .venv/bin/python benchmarks/loop_breakdown.py [--algo td3] [--preset paper]
        [--env HalfCheetah-v5] [--steps 10000]

Wraps the loop's parts with timers (acting, the environment step, buffer add, batch sampling,
the update burst until its results are ready, refreshing the NumPy policy) and prints each in
µs per environment step, beside the loop's total, after a warm-up past the first updates.
"""

from __future__ import annotations

import argparse
import collections
import time

import jax

import stackrl


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--algo", default="td3")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--steps", type=int, default=10_000)
    ns = parser.parse_args()
    agent = stackrl.make(
        ns.algo, env=ns.env, seed=0, preset=ns.preset, progress=False, tensorboard=False,
        eval_every=10**9, start_steps=2000, update_after=2000,
    )  # fmt: skip
    agent.learn(4000, evaluate_at_end=False)  # compiled, buffer filling
    spent: collections.Counter = collections.Counter()

    def timed(obj, name, label, block=False):
        inner = getattr(obj, name)

        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            out = inner(*args, **kwargs)
            if block:
                jax.block_until_ready(out)
            spent[label] += time.perf_counter() - t0
            return out

        setattr(obj, name, wrapper)

    timed(agent, "act", "act (policy + exploration noise)")
    timed(agent.env, "step", "environment step")
    timed(agent.buffer, "add", "buffer add")
    timed(agent.buffer, "sample", "batch sampling")
    timed(agent.learner, "burst", "update burst (until ready)", block=True)
    timed(agent, "_refresh_policy", "refresh NumPy policy")
    t0 = time.perf_counter()
    agent.learn(ns.steps, evaluate_at_end=False)
    total = time.perf_counter() - t0
    print(f"{ns.algo} --preset {ns.preset} on {ns.env}, {ns.steps} steps, jax {jax.__version__}")
    for label, seconds in spent.items():
        print(f"{label:<34} {seconds / ns.steps * 1e6:8.1f} µs/step")
    rest = total - sum(spent.values())
    print(f"{'rest of the loop':<34} {rest / ns.steps * 1e6:8.1f} µs/step")
    print(f"{'total':<34} {total / ns.steps * 1e6:8.1f} µs/step ({ns.steps / total:.0f} steps/s)")


if __name__ == "__main__":
    main()
