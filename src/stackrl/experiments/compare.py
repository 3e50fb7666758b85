"""Verdicts of method against base, by fixed decision rules, from one or more sweep folders.

    stackrl compare results/mujoco results/stackelberg-td \\
        --pair std3-td:td3-live --pair std3-td:td3 [--steps 300000] [--out verdicts.md]

Each ``X:B`` pair is judged on the final return (a run's last evaluation at the budget; runs
are scored as in ``stackrl table``: a run that reached the budget, or that diverged, on its
last evaluation before it did):

* per environment where both have scored runs (two seeds or more each): X is **ahead** of B
  where the 95% percentile-bootstrap interval of the difference of mean final returns
  (seeds resampled within each algorithm) lies above 0, **behind** where it lies below 0,
  **level** otherwise;
* over those environments: X's final returns normalised per environment by B,
  ``(R - R_random) / (mean R_B - R_random)``, aggregated by the interquartile mean (rliable,
  stratified bootstrap, 95% interval). X **beats** B where the interval lies above 1, is
  **worse** where it lies below 1, and **level** otherwise;
* X **pays off** against B where it beats B with no environment behind.

The sweep folders are merged: an (environment, algorithm) must have its runs in one of them.
``R_random`` comes from the first folder whose random_returns.csv has every environment
needed, else it is computed into the first folder's (as ``stackrl table`` does).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from stackrl.algos.config import ConfigError
from stackrl.experiments.report import (
    RANDOM_FILE,
    Run,
    _iqm,
    load_random_returns,
    load_sweep,
    run_scores,
    scored_runs,
)


def parse_pair(text: str) -> tuple[str, str]:
    """``"X:B"`` -> ``(X, B)``; a one-line error says what is allowed."""
    parts = text.split(":")
    if len(parts) != 2 or not all(p.strip() for p in parts) or parts[0] == parts[1]:
        raise ConfigError(
            f"--pair={text!r}: must be METHOD:BASE, two different algorithm names "
            "(e.g. std3-td:td3-live)"
        )
    return parts[0].strip(), parts[1].strip()


def merge_sweeps(roots: Sequence[Path]) -> dict[str, dict[str, list[Run]]]:
    """``{env: {algo: runs}}`` of several sweep folders; an (env, algo) in two is refused."""
    merged: dict[str, dict[str, list[Run]]] = {}
    where: dict[tuple[str, str], Path] = {}
    for root in roots:
        if not Path(root).is_dir():
            raise ConfigError(f"{root}: not a folder (a sweep folder DIR/ENV/ALGO/seed-S)")
        for env, algos in load_sweep(Path(root)).items():
            for algo, runs in algos.items():
                if (env, algo) in where:
                    raise ConfigError(
                        f"{env}/{algo} has runs in both {where[env, algo]} and {root}: "
                        "give each (environment, algorithm) in one folder only"
                    )
                where[env, algo] = Path(root)
                merged.setdefault(env, {})[algo] = runs
    return merged


def difference_ci(
    x: np.ndarray, b: np.ndarray, reps: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of ``x`` minus mean of ``b`` and its 95% percentile-bootstrap interval, each
    sample's seeds resampled with replacement on their own."""
    x, b = np.asarray(x, float), np.asarray(b, float)
    rng = np.random.default_rng(seed)
    mx = rng.choice(x, size=(reps, x.size), replace=True).mean(axis=1)
    mb = rng.choice(b, size=(reps, b.size), replace=True).mean(axis=1)
    lo, hi = np.percentile(mx - mb, [2.5, 97.5])
    return float(x.mean() - b.mean()), float(lo), float(hi)


def side(lo: float, hi: float, at: float, above: str, below: str) -> str:
    """``above`` if the interval lies above ``at``, ``below`` if below, else ``"level"``."""
    if lo > at:
        return above
    if hi < at:
        return below
    return "level"


def _random_returns(roots: Sequence[Path], envs: list[str]) -> dict[str, float]:
    for root in roots:
        if (Path(root) / RANDOM_FILE).exists():
            known = load_random_returns(Path(root), envs, compute=False)
            if all(e in known for e in envs):
                return known
    return load_random_returns(Path(roots[0]), envs)


def compare_pair(
    complete: dict[str, dict[str, list[Run]]],
    method: str,
    base: str,
    rand: dict[str, float],
    reps: int = 2000,
) -> dict:
    """The per-environment and aggregate verdicts of ``method`` against ``base``."""
    rows, envs = [], []
    for env in sorted(complete):
        runs_x, runs_b = complete[env].get(method, []), complete[env].get(base, [])
        if not runs_x or not runs_b:
            continue
        fx = np.array([run_scores(r)[0] for r in runs_x])
        fb = np.array([run_scores(r)[0] for r in runs_b])
        row = dict(env=env, x=fx, b=fb, diff=float(fx.mean() - fb.mean()), lo=math.nan)
        row.update(hi=math.nan, verdict="n/a (needs 2 seeds each)")
        if fx.size >= 2 and fb.size >= 2:
            row["diff"], row["lo"], row["hi"] = difference_ci(fx, fb, reps)
            row["verdict"] = side(row["lo"], row["hi"], 0.0, "ahead", "behind")
            envs.append(env)
        rows.append(row)
    out = dict(method=method, base=base, rows=rows, envs=envs, iqm=math.nan)
    out.update(lo=math.nan, hi=math.nan, verdict="n/a (no environment with 2 seeds each)")
    if envs:
        n = min(len(complete[e][method]) for e in envs)  # rliable: a (runs, tasks) matrix
        cols = []
        for env in envs:
            zero = rand[env]
            unit = np.mean([run_scores(r)[0] for r in complete[env][base]]) - zero
            unit = unit if abs(unit) > 1e-9 else 1e-9
            vals = np.array([run_scores(r)[0] for r in complete[env][method][:n]])
            cols.append((vals - zero) / unit)
        point, interval = _iqm({method: np.stack(cols, axis=1)}, reps)
        out["iqm"], (out["lo"], out["hi"]) = point[method], interval[method]
        out["seeds"] = n
        out["verdict"] = side(out["lo"], out["hi"], 1.0, "beats", "worse")
    behind = [r["env"] for r in rows if r["verdict"] == "behind"]
    out["pays_off"] = out["verdict"] == "beats" and not behind
    return out


def _fmt(vals: np.ndarray) -> str:
    spread = f" ± {vals.std(ddof=1):.1f}" if vals.size > 1 else ""
    return f"{vals.mean():.1f}{spread} (n={vals.size})"


def compare_sweeps(
    roots: Sequence[Path],
    pairs: Sequence[tuple[str, str]],
    steps: int | None = None,
    reps: int = 2000,
) -> str:
    """Markdown: a summary line per pair, then each pair's per-environment table."""
    if not pairs:
        raise ConfigError("no --pair given: name at least one METHOD:BASE")
    data = merge_sweeps(roots)
    complete, incomplete, _ = scored_runs(data, steps)
    known = {a for algos in data.values() for a in algos}
    for method, base in pairs:
        for algo in (method, base):
            if algo not in known:
                have = ", ".join(sorted(known)) or "none"
                raise ConfigError(
                    f"--pair={method}:{base}: {algo} has no runs in "
                    f"{', '.join(map(str, roots))} (algorithms there: {have})"
                )
    needed = sorted(  # the environments of some aggregate: two scored seeds each
        {
            e
            for e in complete
            for m, b in pairs
            if len(complete[e].get(m, [])) >= 2 and len(complete[e].get(b, [])) >= 2
        }
    )
    rand = _random_returns(roots, needed) if needed else {}
    results = [compare_pair(complete, m, b, rand, reps) for m, b in pairs]
    budget = f"{steps} steps" if steps else "each environment's longest run"
    lines = [
        f"### Verdicts (final return at the budget: {budget}; decision rules in "
        "`stackrl compare --help`)",
        "",
        "| method | base | IQM normalised by base [95% CI] | verdict | ahead | behind | level "
        "| pays off |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for res in results:
        by = {v: [r["env"] for r in res["rows"] if r["verdict"] == v] for v in ("ahead", "behind")}
        level = [r["env"] for r in res["rows"] if r["verdict"] == "level"]
        iqm = (
            f"{res['iqm']:.3f} [{res['lo']:.3f}, {res['hi']:.3f}] over {len(res['envs'])}, "
            f"{res['seeds']} seeds"
            if res["envs"]
            else "–"
        )
        lines.append(
            f"| {res['method']} | {res['base']} | {iqm} | {res['verdict']} | "
            f"{', '.join(by['ahead']) or '–'} | {', '.join(by['behind']) or '–'} | "
            f"{', '.join(level) or '–'} | {'yes' if res['pays_off'] else 'no'} |"
        )
    for res in results:
        lines += [
            "",
            f"### {res['method']} against {res['base']}: final return per environment",
            "",
            f"| environment | {res['method']} | {res['base']} | difference [95% CI] | verdict |",
            "|---|---|---|---|---|",
        ]
        for r in res["rows"]:
            ci = f" [{r['lo']:.1f}, {r['hi']:.1f}]" if not math.isnan(r["lo"]) else ""
            lines.append(
                f"| {r['env']} | {_fmt(r['x'])} | {_fmt(r['b'])} | {r['diff']:.1f}{ci} "
                f"| {r['verdict']} |"
            )
        if not res["rows"]:
            lines.append("| (no environment has scored runs of both) | | | | |")
    mentioned = {a for p in pairs for a in p}
    left = [i for i in incomplete if i.split("/")[1] in mentioned]
    if left:
        lines += ["", "Incomplete runs (left out; last step / budget): " + ", ".join(left)]
    return "\n".join(lines) + "\n"
