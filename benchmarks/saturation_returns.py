"""Each evaluation's return beside how saturated the actor was just before it.

    .venv/bin/python benchmarks/saturation_returns.py results/mujoco \
        --env InvertedPendulum-v5 --algo sddpg

For every seed of one (env, algo) in a sweep folder, pairs each evaluation (progress.csv) with
the mean `action_saturation` of the diagnostics rows in the `--window` steps ending at it, and
prints per seed and pooled: how many evaluations followed a stretch above `--high` and what
they scored; how many followed one below `--low`, and how many of those beat a random policy
(DIR/random_returns.csv, or `--random`); how many beat it in all, and how saturated the actor
was before those; and the correlation of saturation with return.
Reads the CSVs only; exit 2 with a message on bad input.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

from stackrl.algos.config import ConfigError
from stackrl.experiments.report import load_random_returns, load_sweep


def pairs(run, window: int) -> list[tuple[float, float]]:
    """(mean saturation over the window ending at the evaluation, its return), per evaluation."""
    sat = {
        int(r["step"]): r["action_saturation"]
        for r in run.diagnostics
        if math.isfinite(r.get("action_saturation", math.nan))
    }
    if not sat:
        raise ConfigError(
            f"{run.env}/{run.algo}/seed-{run.seed}: its diagnostics.csv has no action_saturation "
            "values (runs before commit 8f88324 did not log them)"
        )
    out = []
    for row in run.progress:
        step = int(row["step"])
        inside = [v for s, v in sat.items() if step - window < s <= step]
        if inside:
            out.append((statistics.fmean(inside), row["eval_return_mean"]))
    return out


def describe(
    name: str, got: list[tuple[float, float]], high: float, low: float, random: float
) -> str:
    after_high = [r for a, r in got if a > high]
    after_low = [r for a, r in got if a < low]
    above = [a for a, r in got if r > random]
    parts = [f"{name:<8} {len(got):>5} evaluations"]
    parts.append(
        f"after > {high:.0%} saturated: {len(after_high)}"
        + (f" (return {min(after_high):.1f} to {max(after_high):.1f})" if after_high else "")
    )
    parts.append(
        f"after < {low:.0%} saturated: {len(after_low)} "
        f"({sum(r > random for r in after_low)} above random)"
    )
    parts.append(
        f"above random ({random:.1f}): {len(above)}"
        + (
            f" (saturation before them: median {statistics.median(above):.1%}, "
            f"max {max(above):.1%})"
            if above
            else ""
        )
    )
    sats, rets = [a for a, _ in got], [r for _, r in got]
    if len(got) > 1 and len(set(sats)) > 1 and len(set(rets)) > 1:
        parts.append(f"corr(saturation, return) {statistics.correlation(sats, rets):+.2f}")
    return "; ".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="a sweep folder (DIR/ENV/ALGO/seed-S)")
    parser.add_argument("--env", required=True)
    parser.add_argument("--algo", required=True)
    parser.add_argument("--window", type=int, default=5000, help="steps before each evaluation")
    parser.add_argument("--high", type=float, default=0.9, help="a saturated stretch, 0 to 1")
    parser.add_argument("--low", type=float, default=0.1, help="an unsaturated one, 0 to 1")
    parser.add_argument(
        "--random", type=float, help="a random policy's return (default: DIR/random_returns.csv)"
    )
    args = parser.parse_args(argv)
    try:
        if args.window < 1:
            raise ConfigError(f"--window={args.window}: give a positive number of steps")
        for flag, value in (("--high", args.high), ("--low", args.low)):
            if not 0 <= value <= 1:
                raise ConfigError(f"{flag}={value}: give a fraction from 0 to 1")
        algos = load_sweep(args.sweep, [args.env])[args.env]
        runs = algos.get(args.algo)
        if not runs:
            have = ", ".join(sorted(algos))
            raise ConfigError(f"--algo={args.algo}: no runs of it on {args.env}; there are {have}")
        random = args.random
        if random is None:
            random = load_random_returns(args.sweep, [args.env], compute=False).get(args.env)
            if random is None:
                raise ConfigError(
                    f"{args.sweep}/random_returns.csv has no {args.env}: give --random"
                )
        print(f"{args.env} {args.algo}: {len(runs)} seeds, window {args.window} steps")
        pooled = []
        for run in runs:
            got = pairs(run, args.window)
            pooled += got
            print(describe(f"seed {run.seed}", got, args.high, args.low, random))
        print(describe("pooled", pooled, args.high, args.low, random))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
