"""Summarise what the actor direction did during training runs (docs/method.md, "Measured").

    python -m stackrl.experiments.direction runs/direction --results results/direction

For every run under ROOT/ENV/ALGO/seed-S it copies progress.csv and diagnostics.csv to the
results folder and writes summary.csv: per run the median over logged rows of
cos(D, ∇θJ), of |D| / |∇θJ|, of the on-policy critic residual, and the final and best
evaluation return.
"""

from __future__ import annotations

import argparse
import math
import shutil
import statistics
from pathlib import Path

from stackrl.train.files import read_csv

COLUMNS = [
    "env",
    "algo",
    "seed",
    "steps",
    "rows",
    "cos_median",
    "cos_min",
    "cos_max",
    "norm_ratio_median",
    "critic_residual_median",
    "eval_final",
    "eval_best",
]


def summarize_run(run: Path) -> dict[str, float]:
    diag = [r for r in read_csv(run / "diagnostics.csv") if not math.isnan(r["cos_d_dpg"])]
    prog = read_csv(run / "progress.csv")
    cos = [r["cos_d_dpg"] for r in diag]
    ratio = [r["d_norm"] / r["dpg_norm"] for r in diag if r["dpg_norm"] > 0]
    return {
        "steps": int(prog[-1]["step"]) if prog else 0,
        "rows": len(diag),
        "cos_median": statistics.median(cos) if cos else math.nan,
        "cos_min": min(cos) if cos else math.nan,
        "cos_max": max(cos) if cos else math.nan,
        "norm_ratio_median": statistics.median(ratio) if ratio else math.nan,
        "critic_residual_median": statistics.median(r["critic_residual"] for r in diag)
        if diag
        else math.nan,
        "eval_final": prog[-1]["eval_return_mean"] if prog else math.nan,
        "eval_best": max(r["eval_return_mean"] for r in prog) if prog else math.nan,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("root", type=Path)
    parser.add_argument("--results", type=Path, default=Path("results/direction"))
    ns = parser.parse_args(argv)
    rows = []
    for run in sorted(ns.root.glob("*/*/seed-*")):
        if not (run / "diagnostics.csv").exists():
            continue
        env, algo, seed = run.parts[-3], run.parts[-2], run.parts[-1].removeprefix("seed-")
        dest = ns.results / env / algo / f"seed-{seed}"
        dest.mkdir(parents=True, exist_ok=True)
        for name in ("progress.csv", "diagnostics.csv", "config.json"):
            shutil.copyfile(run / name, dest / name)
        rows.append({"env": env, "algo": algo, "seed": seed, **summarize_run(run)})
    ns.results.mkdir(parents=True, exist_ok=True)
    with open(ns.results / "summary.csv", "w") as f:
        f.write(",".join(COLUMNS) + "\n")
        for r in rows:
            f.write(",".join(str(r[c]) for c in COLUMNS) + "\n")
    print("| env | algo | cos(D, ∇θJ) median [min, max] | median |D|/|∇θJ| | eval final / best |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['env']} | {r['algo']} | {r['cos_median']:.3f} [{r['cos_min']:.3f}, "
            f"{r['cos_max']:.3f}] | {r['norm_ratio_median']:.3g} | "
            f"{r['eval_final']:.1f} / {r['eval_best']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
