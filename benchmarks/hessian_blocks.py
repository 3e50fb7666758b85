"""Benchmark (not a test): SDDPG-BD's actor direction with and without forming the Hessian.

    .venv/bin/python benchmarks/hessian_blocks.py [--sizes 16,32,64] [--repeats 7]

For the learner's ReLU critic the blocks of the exact Hessian inside each parameter array are
Gauss-Newton blocks (``stackrl.core.stackelberg``, ``piecewise_linear_critic``), so
``curvature="hessian", solver="block"`` can skip the ``|w| x |w|`` Hessian. This times one
jitted actor direction at HalfCheetah-v5's dimensions (17-dim observations, 6-dim actions,
batch 100) three ways, in alternation within each round: the Hessian formed and cut into
blocks (what ``sddpg-bd`` did before), the blocks from the per-layer factors (what it does
now), and FSDDPG's per-sample Gauss-Newton (``fsddpg``, the baseline). It prints the median
milliseconds, the median per-round ratios, and the relative difference ``|d1 - d2| / |d1|``
(2-norm) between the first two directions.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from stackrl.core.networks import Actor, Critic, critic_taps
from stackrl.core.stackelberg import actor_direction

OBS_DIM, ACT_DIM, BATCH = 17, 6, 100


def problem(hidden: int):
    rng = np.random.default_rng(0)
    obs = jnp.asarray(rng.normal(size=(BATCH, OBS_DIM)), jnp.float32)
    act = jnp.asarray(rng.uniform(-1, 1, size=(BATCH, ACT_DIM)), jnp.float32)
    actor = Actor((hidden, hidden), ACT_DIM, (0.0,) * ACT_DIM, (1.0,) * ACT_DIM)
    critic = Critic((hidden, hidden))
    theta = actor.init(jax.random.PRNGKey(0), obs)
    w = critic.init(jax.random.PRNGKey(1), obs, act)
    y = jnp.asarray(rng.normal(size=BATCH), jnp.float32)
    return actor, critic, theta, w, obs, y


def compiled(actor, critic, block_size, mode):
    # "dense" and "factored": SDDPG-BD without and with the declaration; "fsddpg" ignores it.
    curvature = "gauss-newton" if mode == "fsddpg" else "hessian"
    return jax.jit(
        lambda *a: actor_direction(
            critic.apply,
            actor.apply,
            *a,
            curvature=curvature,
            solver="block",
            block_size=block_size,
            q_taps=critic_taps,
            piecewise_linear_critic=mode == "factored",
        )
    )


def time_once(fn, args, calls: int) -> float:
    jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(calls):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / calls * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="16,32,64", help="hidden widths (two layers each)")
    parser.add_argument("--block-sizes", default="1,4")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--calls", type=int, default=5, help="calls per timing")
    args = parser.parse_args()
    modes = ("dense", "factored", "fsddpg")
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}, float32")
    print(
        f"{'hidden':>6} {'|w|':>6} {'o':>2} {'dense ms':>9} {'factored ms':>12} "
        f"{'fsddpg ms':>10} {'dense/fact':>11} {'fact/fsddpg':>12} {'rel diff':>13}"
    )
    for hidden in [int(h) for h in args.sizes.split(",")]:
        actor, critic, theta, w, obs, y = problem(hidden)
        n_w = ravel_pytree(w)[0].size
        for o in [int(b) for b in args.block_sizes.split(",")]:
            fns = {m: compiled(actor, critic, o, m) for m in modes}
            call = (theta, w, obs, y)
            d_dense = ravel_pytree(fns["dense"](*call))[0]
            d_fact = ravel_pytree(fns["factored"](*call))[0]
            diff = float(jnp.linalg.norm(d_dense - d_fact) / jnp.linalg.norm(d_dense))
            ms = {m: [] for m in modes}
            for _ in range(args.repeats):
                for m in modes:
                    ms[m].append(time_once(fns[m], call, args.calls))
            med = {m: statistics.median(v) for m, v in ms.items()}
            r1 = statistics.median(np.divide(ms["dense"], ms["factored"]))
            r2 = statistics.median(np.divide(ms["factored"], ms["fsddpg"]))
            print(
                f"{hidden:>6} {n_w:>6} {o:>2} {med['dense']:>9.2f} {med['factored']:>12.2f} "
                f"{med['fsddpg']:>10.2f} {r1:>11.1f} {r2:>12.2f} {diff:>13.2e}",
                flush=True,
            )


if __name__ == "__main__":
    main()
