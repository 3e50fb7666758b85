"""Benchmark (not a test): the Hessian modes' actor direction with and without AD's Hessian.

    .venv/bin/python benchmarks/hessian_blocks.py [--solver block|exact] [--sizes 16,32,64]

For the learner's ReLU critic the Hessian of the critic loss has a closed form
(``stackrl.core.stackelberg``): its blocks inside each parameter array are Gauss-Newton blocks
(``piecewise_linear_critic``), and the whole matrix is Gauss-Newton plus residual terms between
layers (``relu_mlp_loss_hessian``). This times one jitted actor direction at HalfCheetah-v5's
dimensions (17-dim observations, 6-dim actions, batch 100) three ways, in alternation within
each round:

* ``--solver block`` (SDDPG-BD): the Hessian formed by ``jax.hessian`` and cut into blocks
  (what ``sddpg-bd`` did before), the blocks from the per-layer factors (what it does now);
* ``--solver exact`` (SDDPG): the Hessian by ``jax.hessian`` (before), by the closed form
  (now), both then solved densely;

and FSDDPG's per-sample Gauss-Newton with diagonal blocks (``fsddpg``, the baseline). It
prints the median milliseconds, the median per-round ratios, ``rel diff``: the relative
difference (2-norm) between the first two (the directions for ``block``; the Hessians for
``exact``, whose direction is rounding-dominated in float32), and ``f32 err``: how far the
second mode's float32 direction is from its float64 direction (same inputs).
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from stackrl.core.networks import Actor, Critic, critic_loss_hessian, critic_taps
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


def compiled(actor, critic, solver, block_size, mode):
    # "dense": jax.hessian; "factored": the closed forms; "fsddpg": Gauss-Newton, blocks.
    fsddpg = mode == "fsddpg"
    factored = mode == "factored"
    return jax.jit(
        lambda *a: actor_direction(
            critic.apply,
            actor.apply,
            *a,
            curvature="gauss-newton" if fsddpg else "hessian",
            solver="block" if fsddpg else solver,
            block_size=block_size,
            q_taps=critic_taps,
            piecewise_linear_critic=factored,
            loss_hessian=critic_loss_hessian if factored else None,
        )
    )


def flat(tree) -> jax.Array:
    return ravel_pytree(tree)[0]


def rel(a, b) -> float:
    return float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b))


def hessian_diff(actor, critic, theta, w, obs, y) -> float:
    """The closed-form Hessian of the critic loss against ``jax.hessian``'s."""
    act = actor.apply(theta, obs)
    w_flat, unravel = ravel_pytree(w)

    def loss(v):
        return jnp.mean((critic.apply(unravel(v), obs, act) - y) ** 2)

    return rel(jax.jit(critic_loss_hessian)(w, obs, act, y), jax.jit(jax.hessian(loss))(w_flat))


def float32_error(fn, args, d32: jax.Array) -> float:
    """``|d32 - d64| / |d64|``, with ``d64`` from the same inputs in float64."""
    with jax.enable_x64(True):
        wide = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), args)
        return rel(jnp.asarray(d32, jnp.float64), flat(fn(*wide)))


def time_once(fn, args, calls: int) -> float:
    jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(calls):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / calls * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver", default="block", choices=("block", "exact"))
    parser.add_argument("--sizes", default="16,32,64", help="hidden widths (two layers each)")
    parser.add_argument("--block-sizes", default="1,4")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--calls", type=int, default=5, help="calls per timing")
    args = parser.parse_args()
    modes = ("dense", "factored", "fsddpg")
    print(
        f"jax {jax.__version__} on {jax.devices()[0].device_kind}, float32, --solver {args.solver}"
    )
    print(
        f"{'hidden':>6} {'|w|':>6} {'o':>2} {'dense ms':>9} {'factored ms':>12} "
        f"{'fsddpg ms':>10} {'dense/fact':>11} {'fact/fsddpg':>12} {'rel diff':>9} {'f32 err':>9}"
    )
    for hidden in [int(h) for h in args.sizes.split(",")]:
        actor, critic, theta, w, obs, y = problem(hidden)
        n_w = ravel_pytree(w)[0].size
        blocks = args.block_sizes if args.solver == "block" else "1"
        for o in [int(b) for b in blocks.split(",")]:
            fns = {m: compiled(actor, critic, args.solver, o, m) for m in modes}
            call = (theta, w, obs, y)
            d_fact = flat(fns["factored"](*call))
            if args.solver == "block":
                diff = rel(d_fact, flat(fns["dense"](*call)))
            else:
                diff = hessian_diff(actor, critic, theta, w, obs, y)
            err = float32_error(fns["factored"], call, d_fact)
            ms = {m: [] for m in modes}
            for _ in range(args.repeats):
                for m in modes:
                    ms[m].append(time_once(fns[m], call, args.calls))
            med = {m: statistics.median(v) for m, v in ms.items()}
            r1 = statistics.median(np.divide(ms["dense"], ms["factored"]))
            r2 = statistics.median(np.divide(ms["factored"], ms["fsddpg"]))
            print(
                f"{hidden:>6} {n_w:>6} {o:>2} {med['dense']:>9.2f} {med['factored']:>12.2f} "
                f"{med['fsddpg']:>10.2f} {r1:>11.1f} {r2:>12.2f} {diff:>9.1e} {err:>9.1e}",
                flush=True,
            )


if __name__ == "__main__":
    main()
