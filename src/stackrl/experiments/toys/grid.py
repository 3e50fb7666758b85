"""The (A, B, λ) grid sweep over both toys and both target modes, and its summary tables."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from stackrl.experiments.toys.model import EXAMPLES, METHODS, TOYS, simulate_many
from stackrl.experiments.toys.verdicts import claim_verdicts, trajectory_metrics

SWEEP_LRS = (0.01, 0.05, 0.1, 0.2)
SWEEP_CRITIC_LRS = (0.001, 0.01, 0.05, 0.1, 0.2)
SWEEP_DAMPINGS = (1e-5, 1e-3, 1e-1)


TARGET_MODES = {
    # mode: (sddpg differentiates L through its target, fsddpg does)
    "stop-gradient": (False, False),
    "through": (True, True),
    "appendix-d": (True, False),  # App. D's algebra: SDDPG's K1 through y, FSDDPG's k1 plain
}


def sweep(
    examples: Sequence[int] = EXAMPLES,
    lrs: Sequence[float] = SWEEP_LRS,
    critic_lrs: Sequence[float] = SWEEP_CRITIC_LRS,
    dampings: Sequence[float] = SWEEP_DAMPINGS,
    steps: int = 2000,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every method on the grid ``A × B × λ``: ``(runs, claims)`` rows for two CSV files.

    ``runs``: :func:`trajectory_metrics` of each (example, method, target, A, B, λ).
    ``claims``: :func:`claim_verdicts` of each (example, mode, A, B, λ), for the modes of
    ``TARGET_MODES`` (DDPG has no ``L`` in its direction: the same run in every mode).
    """
    pairs = [(a, b) for a in lrs for b in critic_lrs]
    a_list, b_list = [p[0] for p in pairs], [p[1] for p in pairs]
    runs: list[dict[str, Any]] = []
    claims: list[dict[str, Any]] = []
    for example in examples:
        toy = TOYS[example]
        ddpg = simulate_many(toy, "ddpg", steps, a_list, b_list, 0.0)
        for lam in dampings:
            trajs = {("ddpg", tt): ddpg for tt in (False, True)}
            for method in ("sddpg", "fsddpg"):
                for tt in (False, True):
                    trajs[method, tt] = simulate_many(toy, method, steps, a_list, b_list, lam, tt)
            for i, (a, b) in enumerate(pairs):
                base = {"example": example, "lr": a, "critic_lr": b, "damping": lam}
                per = {key: trajectory_metrics(toy, traj[i]) for key, traj in trajs.items()}
                for (method, tt), m in per.items():
                    if method == "ddpg" and tt:
                        continue
                    target = "through" if tt else "stop-gradient"
                    runs.append({**base, "steps": steps, "method": method, "target": target, **m})
                for mode, (s_tt, f_tt) in TARGET_MODES.items():
                    chosen = {
                        "ddpg": per["ddpg", False],
                        "sddpg": per["sddpg", s_tt],
                        "fsddpg": per["fsddpg", f_tt],
                    }
                    verdicts = claim_verdicts(example, chosen)
                    claims.append(
                        {**base, "target": mode, **{k: int(v) for k, v in verdicts.items()}}
                    )
    return runs, claims


def write_rows_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    """Rows of dicts to CSV (union of keys, in first-seen order; ``None`` as empty)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row.get(k)) for k in keys})
    return path


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


CLAIM_COLUMNS = (("T1", 1), ("T2", 1), ("T3", 2), ("T4", 2), ("T5", 1), ("T5", 2))


def summarize_sweep(runs: list[dict[str, Any]], claims: list[dict[str, Any]]) -> str:
    """Markdown tables of a :func:`sweep`: where each claim holds, and each method's runs."""
    lams = sorted({r["damping"] for r in claims})
    lines = [
        "### Where each claim holds: (A, B) cells out of the grid, per target mode and λ",
        "",
        "| claim | mode | " + " | ".join(f"λ = {lam:g}" for lam in lams) + " |",
        "|---|---|" + "---|" * len(lams),
    ]
    present = {r["example"] for r in claims}
    for key, example in CLAIM_COLUMNS:
        if example not in present:
            continue
        for mode in TARGET_MODES:
            cells = []
            for lam in lams:
                sel = [
                    r
                    for r in claims
                    if r["target"] == mode and r["example"] == example and r["damping"] == lam
                ]
                hold = [f"({r['lr']:g}, {r['critic_lr']:g})" for r in sel if r.get(key)]
                text = f"{len(hold)}/{len(sel)}"
                if 0 < len(hold) <= 6:
                    text += ": " + " ".join(hold)
                cells.append(text)
            lines.append(f"| {key} (toy {example}) | {mode} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "### Each method over the grid: converged runs, median steps to converge, median final "
        "distance, diverged runs",
        "",
        "| toy | target | method | λ | converged | median t | median final distance | diverged |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for example in sorted(present):
        for target in ("stop-gradient", "through"):
            for method in METHODS:
                if method == "ddpg" and target == "through":
                    continue
                for lam in lams:
                    sel = [
                        r
                        for r in runs
                        if r["example"] == example
                        and r["target"] == target
                        and r["method"] == method
                        and r["damping"] == lam
                    ]
                    conv = [r["t_converged"] for r in sel if r["t_converged"] is not None]
                    med_t = f"{float(np.median(conv)):g}" if conv else "–"
                    med_d = float(np.median([r["final_distance"] for r in sel]))
                    div = sum(bool(r["diverged"]) for r in sel)
                    lam_text = "any" if method == "ddpg" else f"{lam:g}"
                    lines.append(
                        f"| {example} | {target} | {method} | {lam_text} | {len(conv)}/{len(sel)} "
                        f"| {med_t} | {med_d:.3g} | {div} |"
                    )
                    if method == "ddpg":
                        break
    return "\n".join(lines) + "\n"
