"""Benchmark (not a test): microseconds per full gradient step of every preset.

    .venv/bin/python benchmarks/update_cost.py [--sizes paper,standard] [--algos td3,fstd3]

A gradient step is what one update of the loop costs: the critic update(s), the actor update
(every `policy_delay` steps, averaged in), and the target updates, inside one jitted burst of
`--burst` steps, HalfCheetah-v5 dimensions (17-dim observations, 6-dim actions). The median
over repeats is printed, with the ratio to `td3` at the same size measured in the same run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import numpy as np

from stackrl.algos.config import ALGOS, DENSE_HESSIAN_LIMIT, forms_dense_hessian, resolve
from stackrl.algos.learner import Batch, Learner

OBS_DIM, ACT_DIM = 17, 6


def n_params(tree) -> int:
    return sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(tree))


def time_preset(
    algo: str, size: str, burst: int, repeats: int, batch_size: int | None, hidden=None
):
    overrides = {} if batch_size is None else {"batch_size": batch_size}
    if hidden is not None:
        overrides.update(actor_hidden=hidden, critic_hidden=hidden)
    cfg = resolve(algo, size, **overrides)
    learner = Learner(cfg, OBS_DIM, -np.ones(ACT_DIM), np.ones(ACT_DIM))
    state = learner.init(jax.random.PRNGKey(0))
    n_w = n_params(state.critic) // learner.n_critics
    if forms_dense_hessian(cfg) and n_w > DENSE_HESSIAN_LIMIT:
        return None, n_w
    rng = np.random.default_rng(0)
    shape = (burst, cfg.critic_updates, cfg.batch_size)
    batches = Batch(
        rng.normal(size=(*shape, OBS_DIM)).astype(np.float32),
        rng.uniform(-1, 1, size=(*shape, ACT_DIM)).astype(np.float32),
        rng.normal(size=shape).astype(np.float32),
        rng.normal(size=(*shape, OBS_DIM)).astype(np.float32),
        np.zeros(shape, np.float32),
    )
    state, m = learner.burst(state, batches)  # compile
    jax.block_until_ready(m)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, m = learner.burst(state, batches)
        jax.block_until_ready(m)
        times.append((time.perf_counter() - t0) / burst * 1e6)
    return statistics.median(times), n_w


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", default="paper,standard")
    parser.add_argument("--algos", default=",".join(ALGOS))
    parser.add_argument("--batch-size", type=int, default=None, help="default: the preset's")
    parser.add_argument("--burst", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--hidden", default=None, help="override both networks, e.g. 64x64")
    ns = parser.parse_args()
    algos = ["td3", *[a for a in ns.algos.split(",") if a != "td3"]]  # the baseline first
    print(f"{'size':<9} {'algo':<16} {'|w|':>7} {'us/step':>10} {'/ td3':>8}")
    for size in ns.sizes.split(","):
        base = None
        for algo in algos:
            hidden = tuple(int(h) for h in ns.hidden.split("x")) if ns.hidden else None
            us, n_w = time_preset(algo, size, ns.burst, ns.repeats, ns.batch_size, hidden)
            if algo == "td3":
                base = us
            if us is None:
                print(f"{size:<9} {algo:<16} {n_w:>7} {'infeasible':>10} {'-':>8}  (dense Hessian)")
            else:
                print(f"{size:<9} {algo:<16} {n_w:>7} {us:>10.1f} {us / base:>8.2f}")


if __name__ == "__main__":
    main()
