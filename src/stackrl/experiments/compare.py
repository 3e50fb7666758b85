"""Verdicts of method against base, by fixed decision rules, from one or more sweep folders.

    stackrl compare results/mujoco results/stackelberg-td \\
        --pair std3-td:td3-live --pair std3-td:td3 [--steps 300000] [--out verdicts.md]

Each ``X:B`` pair is judged on the final return (a run's last evaluation at the budget; runs
are scored as in ``stackrl table``: a run that reached the budget, or that diverged, on its
last evaluation before it did):

* per environment where either has runs: X is **ahead** of B where the 95%
  percentile-bootstrap interval of the difference of mean final returns (seeds resampled
  within each algorithm) lies above 0, **behind** where it lies below 0, **level** otherwise;
  a run that diverged before its first evaluation has no return of its own: it scores the
  random policy's return ``R_random`` on both counts (``--unscored random``, the default: it
  learned nothing that could be evaluated) or is left out (``--unscored drop``); an
  environment with fewer than two scored seeds of either is **not judged**, and says why;
* over the environments, only when every one is judged (``--envs`` picks them): X's final
  returns normalised per environment by B, ``(R - R_random) / (mean R_B - R_random)``,
  aggregated by the interquartile mean (rliable, stratified bootstrap, 95% interval) of X's
  lowest seeds up to the fewest it has on any of them. X **beats** B where the interval lies
  above 1, is **worse** where it lies below 1, and **level** otherwise. An environment where B
  is not above random cannot be normalised: it is left out of the IQM, and the verdict says so;
* X **pays off** against B where it beats B with no environment behind.

``--no-aggregate`` draws the per-environment verdicts only (a budget with too few
environments for an IQM to mean anything): the summary then says the aggregate and "pays
off" are not drawn.

With two or three seeds a side the bootstrap interval is narrow for what it knows (a sample
of two has three resampled means): read such verdicts with that in mind. A non-finite final
return is refused. The sweep folders are merged: an (environment, algorithm) must have its
runs in one of them. ``R_random`` of an environment comes from the first folder whose
random_returns.csv has it; one that none has is computed into the file of the first folder
with its runs (as ``stackrl table`` does).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from stackrl.algos.config import ConfigError
from stackrl.experiments.report import (
    UNSCORED,
    Run,
    _iqm,
    merge_sweeps,
    random_returns_of,
    run_scores,
    scored_runs,
    with_stand_ins,
)


def parse_pair(text: str) -> tuple[str, str]:
    """``"X:B"`` -> ``(X, B)``; a one-line error says what is allowed."""
    parts = [p.strip() for p in text.split(":")]
    if len(parts) != 2 or not all(parts) or parts[0] == parts[1]:
        raise ConfigError(
            f"--pair={text!r}: must be METHOD:BASE, two different algorithm names "
            "(e.g. std3-td:td3-live)"
        )
    return parts[0], parts[1]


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


def _finals(runs: list[Run]) -> np.ndarray:
    vals = np.array([run_scores(r)[0] for r in runs])
    for r, v in zip(runs, vals, strict=True):
        if not np.isfinite(v):
            raise ConfigError(
                f"{r.env}/{r.algo}/seed-{r.seed}: its final evaluation return is {v}; "
                "a return must be finite to be compared"
            )
    return vals


def compare_pair(
    data: dict[str, dict[str, list[Run]]],
    complete: dict[str, dict[str, list[Run]]],
    unscored: dict[tuple[str, str], list[Run]],
    method: str,
    base: str,
    random_of: Callable[[], dict[str, float]],
    reps: int = 2000,
    unscored_as: str = "random",
    aggregate: bool = True,
) -> dict:
    """The per-environment and aggregate verdicts of ``method`` against ``base``: one row per
    environment where either has runs; the aggregate only when ``aggregate`` asks for it and
    every such environment is judged. ``random_of()`` gives the random policy's returns,
    asked for an aggregate. The runs that diverged before their first evaluation,
    ``unscored``, are already in ``complete`` as stand-ins with ``unscored_as="random"``
    (:func:`with_stand_ins`); with ``"drop"`` they are left out, and counted where that
    leaves too few seeds."""

    def finals(env: str, algo: str) -> np.ndarray | None:
        """The final returns of ``algo`` on ``env`` in seed order, None if it has none."""
        runs = complete.get(env, {}).get(algo, [])
        return _finals(runs) if runs else None

    rows, judged = [], []
    for env in sorted(e for e in data if method in data[e] or base in data[e]):
        row = dict(env=env, diff=math.nan, lo=math.nan, hi=math.nan)
        row["x"], row["b"] = finals(env, method), finals(env, base)
        missing = []
        for algo, vals in ((method, row["x"]), (base, row["b"])):
            lost = len(unscored.get((env, algo), [])) if unscored_as == "drop" else 0
            n = 0 if vals is None else vals.size
            if n < 2:
                why = f"{algo}: {n} scored seed{'s' if n != 1 else ''}"
                missing.append(why + (f", {lost} diverged before evaluating" if lost else ""))
        if missing:
            row["verdict"] = "not judged (" + "; ".join(missing) + ")"
        else:
            row["diff"], row["lo"], row["hi"] = difference_ci(row["x"], row["b"], reps)
            row["verdict"] = side(row["lo"], row["hi"], 0.0, "ahead", "behind")
            judged.append(env)
        rows.append(row)
    out = dict(method=method, base=base, rows=rows, envs=[], iqm=math.nan, lo=math.nan)
    out.update(hi=math.nan, left_out=[])
    not_judged = [r["env"] for r in rows if r["env"] not in judged]
    if not rows:
        out["verdict"] = "n/a (no environment has runs of either)"
    elif not aggregate:
        out["verdict"] = "not drawn (per environment only)"
    elif not_judged:
        out["verdict"] = "n/a (not judged: " + ", ".join(not_judged) + ")"
    else:
        # (R - R_random) / (mean R_B - R_random) is a score only where B is above random.
        rand = random_of()
        by_env = {r["env"]: r for r in rows}
        units = {e: float(np.mean(by_env[e]["b"]) - rand[e]) for e in judged}
        out["left_out"] = [e for e in judged if not units[e] > 1e-9]
        out["envs"] = envs = [e for e in judged if e not in out["left_out"]]
        if not envs:
            out["verdict"] = "n/a (the base is not above random on any environment)"
        else:
            # rliable takes a (runs, tasks) matrix: X's lowest seeds up to its fewest.
            n = min(by_env[e]["x"].size for e in envs)
            cols = [(by_env[e]["x"][:n] - rand[e]) / units[e] for e in envs]
            point, interval = _iqm({method: np.stack(cols, axis=1)}, reps)
            out["iqm"], (out["lo"], out["hi"]) = point[method], interval[method]
            out["seeds"] = n
            out["verdict"] = side(out["lo"], out["hi"], 1.0, "beats", "worse")
    behind = [r["env"] for r in rows if r["verdict"] == "behind"]
    # None: not drawn (``aggregate`` off), as the aggregate it rests on
    out["pays_off"] = out["verdict"] == "beats" and not behind if aggregate else None
    return out


def _fmt(vals: np.ndarray | None) -> str:
    if vals is None:
        return "–"
    spread = f" ± {vals.std(ddof=1):.1f}" if vals.size > 1 else ""
    return f"{vals.mean():.1f}{spread} (n={vals.size})"


def compare_sweeps(
    roots: Sequence[Path],
    pairs: Sequence[tuple[str, str]],
    steps: int | None = None,
    reps: int = 2000,
    envs: Sequence[str] | None = None,
    unscored_as: str = "random",
    aggregate: bool = True,
) -> str:
    """Markdown: a summary line per pair, then each pair's per-environment table. Only the
    environments ``envs`` if given. A run that diverged before its first evaluation scores
    ``R_random`` (``unscored_as="random"``) or is left out (``"drop"``). With ``aggregate``
    False, the per-environment verdicts only."""
    if unscored_as not in UNSCORED:
        raise ConfigError(f"--unscored={unscored_as!r}: must be one of {', '.join(UNSCORED)}")
    if not pairs:
        raise ConfigError("no --pair given: name at least one METHOD:BASE")
    seen = set()
    for pair in pairs:
        if pair in seen:
            raise ConfigError(f"--pair={pair[0]}:{pair[1]} is given twice: give each pair once")
        seen.add(pair)
    data = merge_sweeps(roots, envs)
    complete, incomplete, unscored = scored_runs(data, steps)
    known = {a for algos in data.values() for a in algos}
    for method, base in pairs:
        for algo in (method, base):
            if algo not in known:
                have = ", ".join(sorted(known)) or "none"
                raise ConfigError(
                    f"--pair={method}:{base}: {algo} has no runs in "
                    f"{', '.join(map(str, roots))} (algorithms there: {have})"
                )

    table: dict[str, float] = {}

    def random_of() -> dict[str, float]:
        """R_random, read (or computed) when first needed, for every environment at once, so
        that a stand-in for an unscored run and an aggregate use the same table."""
        if not table:
            table.update(random_returns_of(roots, sorted(data)))
        return table

    mentioned = {a for p in pairs for a in p}
    unevaluated = {k: runs for k, runs in unscored.items() if k[1] in mentioned}
    if unevaluated and unscored_as == "random":
        complete = with_stand_ins(complete, unevaluated, random_of())
    results = [
        compare_pair(data, complete, unscored, m, b, random_of, reps, unscored_as, aggregate)
        for m, b in pairs
    ]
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
        iqm = "–"
        if res["envs"]:
            iqm = (
                f"{res['iqm']:.3f} [{res['lo']:.3f}, {res['hi']:.3f}] over "
                f"{len(res['envs'])} environments, {res['seeds']} seeds"
            )
            if res["left_out"]:
                iqm += f" (left out, the base not above random: {', '.join(res['left_out'])})"
        paid = {True: "yes", False: "no", None: "not drawn"}[res["pays_off"]]
        lines.append(
            f"| {res['method']} | {res['base']} | {iqm} | {res['verdict']} | "
            f"{', '.join(by['ahead']) or '–'} | {', '.join(by['behind']) or '–'} | "
            f"{', '.join(level) or '–'} | {paid} |"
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
            diff = "–" if math.isnan(r["lo"]) else f"{r['diff']:.1f} [{r['lo']:.1f}, {r['hi']:.1f}]"
            lines.append(
                f"| {r['env']} | {_fmt(r['x'])} | {_fmt(r['b'])} | {diff} | {r['verdict']} |"
            )
    left = [i for i in incomplete if i.split("/")[1] in mentioned]
    if left:
        lines += ["", "Incomplete runs (left out; last step / budget): " + ", ".join(left)]
    early = [
        f"{env}/{algo}/seed-{r.seed} ({r.diverged.split(':')[0]})"
        for (env, algo), runs in sorted(unscored.items())
        if algo in mentioned
        for r in runs
    ]
    if early:
        lines += [
            "",
            f"Diverged before their first evaluation ({UNSCORED[unscored_as]}): "
            + ", ".join(early),
        ]
    return "\n".join(lines) + "\n"
