"""`stackrl time`: seconds per episode of each algorithm, as in the paper's Fig. 4, Tables 2-3.

    stackrl time --algos fsddpg,fsddpg-cg,sddpg-cg,sddpg-bd --envs HalfCheetah-v5 --episodes 3

An episode is 1000 environment steps and the updates the loop makes during them (with the
`paper` preset: 50 gradient steps every 50 environment steps), after a warm-up of 2000 steps
(1000 random, then updating: compiled, buffer filling); no evaluation is timed. Printed per
environment: seconds per episode per algorithm (median over episodes, each timed on its own)
and the ratio to the reference algorithm (FSDDPG by default), all measured in this process one
after another. Optionally written as CSV. A run that diverges before or during its timed
episodes is reported as diverged (NaN) and the others are still timed.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

from stackrl.algos.config import ConfigError, parse_algo_spec
from stackrl.train.agent import TrainingDiverged
from stackrl.train.files import atomic_write_bytes

EPISODE_STEPS = 1000


def seconds_per_episode(
    algo: str, env: str, episodes: int, preset: str = "paper", seed: int = 0, **overrides
) -> list[float]:
    """Wall seconds of each of ``episodes`` timed episodes (1000 steps with their updates)."""
    import stackrl

    protocol = dict(
        start_steps=1000,
        update_after=1000,
        eval_every=10**9,
        log_every=10**9,
        progress=False,
        tensorboard=False,
    )
    agent = stackrl.make(algo, env=env, seed=seed, preset=preset, **{**protocol, **overrides})
    try:
        agent.learn(2 * EPISODE_STEPS, evaluate_at_end=False)
        times = []
        for _ in range(episodes):
            t0 = time.perf_counter()
            agent.learn(EPISODE_STEPS, evaluate_at_end=False)
            times.append(time.perf_counter() - t0)
    finally:
        agent.close()
    return times


def cmd_time(args: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="stackrl time", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--algos", required=True, help="comma-separated; ALGO+field=value sets a field"
    )
    parser.add_argument("--envs", required=True, help="comma-separated environment ids")
    parser.add_argument("--episodes", type=int, default=3, help="timed episodes per algorithm")
    parser.add_argument(
        "--preset",
        default="paper",
        choices=["paper", "standard"],
        help="hyper-parameter preset (default: paper; `stackrl train` defaults to standard)",
    )
    parser.add_argument("--reference", default="fsddpg", help="ratios are to this algorithm")
    parser.add_argument("--out", default=None, help="also write the numbers as CSV here")
    ns = parser.parse_args(args)
    algos = [a for a in ns.algos.split(",") if a]
    if not algos:
        raise ConfigError("--algos: give at least one algorithm (stackrl list)")
    specs = {a: parse_algo_spec(a) for a in [*algos, ns.reference]}
    envs = [e for e in ns.envs.split(",") if e]
    if not envs:
        raise ConfigError("--envs: give at least one environment id")
    if ns.episodes < 1:
        raise ConfigError(f"--episodes={ns.episodes}: must be an integer >= 1")
    if ns.reference not in algos:
        algos = [ns.reference, *algos]
    rows = []
    width = max([24, *(len(a) for a in algos)])  # algorithm specs can be long
    print(f"{'environment':<28} {'algo':<{width}} {'s/episode':>10} {'/ ' + ns.reference:>12}")
    for env in envs:
        per_algo = {}
        for algo in algos:
            name, overrides = specs[algo]
            try:
                times = seconds_per_episode(name, env, ns.episodes, ns.preset, **overrides)
            except TrainingDiverged as exc:  # no time for it; the others still count
                print(f"{env:<28} {algo:<{width}} {'diverged':>10}  ({exc})", flush=True)
                times = [math.nan]
            per_algo[algo] = statistics.median(times)
        ref = per_algo[ns.reference]
        for algo in algos:
            sec = per_algo[algo]
            print(f"{env:<28} {algo:<{width}} {sec:>10.3f} {sec / ref:>12.2f}", flush=True)
            rows.append(f"{env},{algo},{sec!r},{sec / ref!r}")
    if ns.out is not None:
        text = f"env,algo,seconds_per_episode,ratio_to_{ns.reference}\n" + "\n".join(rows) + "\n"
        atomic_write_bytes(Path(ns.out), text.encode())
    return 0
