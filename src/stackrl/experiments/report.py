"""Plots and tables of a sweep folder laid out as DIR/ENV/ALGO/seed-S (``stackrl sweep``).

    stackrl plot results/mujoco --out results/mujoco/plots
    stackrl table results/mujoco [--steps 300000] [--out results/mujoco/tables.md]
    stackrl table results/mujoco results/stackelberg-td --algos td3,sac --unscored random

A run counts once its progress.csv reached the budget (``--steps``; default: the largest last
step of any run of that environment); shorter runs are listed as incomplete and left out of
the tables, and drawn up to where they got in the plots.

Scores: *final* is a run's last evaluation return, *best* its largest evaluation return; each
evaluation is the mean over the run's evaluation episodes. The aggregate IQM (rliable,
stratified bootstrap) uses scores normalized per environment by TD3:
``(R - R_random) / (R_TD3 - R_random)`` with ``R_TD3`` TD3's mean final return and
``R_random`` a uniform-random policy's mean return over 10 episodes (DIR/random_returns.csv,
written by :func:`random_returns` when missing), so 0 is random and 1 is TD3. Each algorithm is
aggregated over every environment where it and TD3 have complete runs; algorithms run on the
same environments share one IQM table. Several sweep folders are merged into one table (an
(environment, algorithm) must have its runs in one of them; an environment's ``R_random`` comes
from the first folder whose random_returns.csv has it, and one that none has is computed into
the file of the first folder with its runs); ``--algos`` picks columns after the runs are
scored, so the budget does not depend on it; a run that diverged before its
first evaluation is listed and left out (``--unscored drop``, the default) or scores
``R_random`` (``--unscored random``, as ``stackrl compare`` scores it).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stackrl.algos.config import ALGOS, ConfigError
from stackrl.experiments.plots import save_figure
from stackrl.experiments.sweep import divergence_message
from stackrl.train.files import atomic_write_bytes, read_csv

RANDOM_FILE = "random_returns.csv"


@dataclass
class Run:
    env: str
    algo: str
    seed: int
    progress: list[dict[str, float]]
    diagnostics: list[dict[str, float]]
    diverged: str = ""  # the divergence message of its log (DIR/ENV/ALGO/seed-S.log), if any

    @property
    def last_step(self) -> int:
        return int(self.progress[-1]["step"]) if self.progress else 0

    def returns(self) -> tuple[np.ndarray, np.ndarray]:
        steps = np.array([r["step"] for r in self.progress])
        return steps, np.array([r["eval_return_mean"] for r in self.progress])


def sweep_envs(root: Path) -> list[str]:
    """The environments of a sweep folder that have a run to show (what :func:`load_sweep`
    loads: an evaluation, or a divergence before the first); [] if none."""
    root = Path(root)
    if not root.is_dir():
        return []
    # A scan, not a load: the first data line of progress.csv, or the log's divergence.
    return sorted(
        {
            run_dir.parent.parent.name
            for run_dir in _run_dirs(root)
            if _has_rows(run_dir / "progress.csv") or divergence_message(run_dir)
        }
    )


def sweep_algos(root: Path, envs: Sequence[str] | None = None) -> list[str]:
    """The algorithms of a sweep folder that have a run to show (what :func:`load_sweep`
    loads), on the environments ``envs`` if given; [] if none."""
    return sorted(
        {
            run_dir.parent.name
            for run_dir in _run_dirs(Path(root))
            if (envs is None or run_dir.parent.parent.name in envs)
            and (_has_rows(run_dir / "progress.csv") or divergence_message(run_dir))
        }
    )


def _run_dirs(root: Path) -> list[Path]:
    """Every DIR/ENV/ALGO/seed-S holding a progress.csv, sorted."""
    return [
        progress.parent
        for progress in sorted(root.glob("*/*/seed-*/progress.csv"))
        if re.fullmatch(r"seed-(\d+)", progress.parent.name)
    ]


def _has_rows(csv_path: Path) -> bool:
    """Whether :func:`read_csv` would return a row, read up to the first one only."""
    with open(csv_path, encoding="utf-8") as f:
        reader = csv.reader(f)
        next(reader, None)  # the header
        return any(reader)  # csv.DictReader skips blank lines ([]), so this does too


def load_sweep(root: Path, envs: Sequence[str] | None = None) -> dict[str, dict[str, list[Run]]]:
    """``{env: {algo: [Run, ...]}}`` of every DIR/ENV/ALGO/seed-S with a progress.csv; only
    the environments ``envs`` if given (each must have a run to show)."""
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"{root}: not a folder; give a sweep folder (DIR/ENV/ALGO/seed-S)")
    if isinstance(envs, str) or (envs is not None and not envs):
        raise ConfigError(f"envs={envs!r}: give a non-empty list of environment ids")
    out: dict[str, dict[str, list[Run]]] = {}
    for run_dir in _run_dirs(root):
        algo, env = run_dir.parent.name, run_dir.parent.parent.name
        if envs is not None and env not in envs:
            continue
        rows = read_csv(run_dir / "progress.csv")
        diag = run_dir / "diagnostics.csv"
        seed = int(run_dir.name.removeprefix("seed-"))
        run = Run(env, algo, seed, rows, read_csv(diag) if diag.exists() else [])
        run.diverged = divergence_message(run_dir)  # a rollback message means it recovered
        if not rows and not run.diverged:
            continue  # just started: nothing to show yet
        # Kept without evaluations when it diverged before its first: tables say so.
        out.setdefault(env, {}).setdefault(algo, []).append(run)
    if envs is not None:
        missing = list(dict.fromkeys(e for e in envs if e not in out))
        if missing:
            have = sweep_envs(root)
            raise ConfigError(
                f"{', '.join(missing)}: no run with an evaluation yet in {root}; the "
                f"environments with one are {', '.join(have) or 'none'}"
            )
    if not out:
        raise ConfigError(
            f"{root}: no runs found (expected DIR/ENV/ALGO/seed-S/progress.csv, as written by "
            "stackrl sweep)"
        )
    for algos in out.values():
        for runs in algos.values():
            runs.sort(key=lambda r: r.seed)
    return out


def find_sweeps(root: Path) -> list[Path]:
    """``[root]`` if it is a sweep folder, else its sub-folders that are (``results/`` holds
    ``results/mujoco``, ``results/direction``, ...)."""
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"{root}: not a folder; give a sweep folder (DIR/ENV/ALGO/seed-S)")
    if _run_dirs(root):  # the same test every reader applies: seed-S with S a number
        return [root]
    found = sorted(p for p in root.iterdir() if p.is_dir() and _run_dirs(p))
    if not found:
        raise ConfigError(
            f"{root}: no runs found (expected DIR/ENV/ALGO/seed-S/progress.csv, as written by "
            "stackrl sweep, in it or in its sub-folders)"
        )
    return found


def _algo_order(algos) -> list[str]:
    known = [a for a in ALGOS if a in algos]
    return known + sorted(a for a in algos if a not in ALGOS)


def bootstrap_ci(values: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95% percentile-bootstrap interval of the mean of ``values`` (NaN, NaN if empty)."""
    values = np.asarray(values, float)
    if values.size == 0:
        return math.nan, math.nan
    if values.size == 1:
        return float(values[0]), float(values[0])
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(reps, values.size), replace=True).mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def curve(runs: list[Run]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per evaluation step: mean over the seeds that reached it, 95% bootstrap interval, and
    how many seeds that is."""
    by_step: dict[float, list[float]] = {}
    for run in runs:
        for step, ret in zip(*run.returns(), strict=True):
            by_step.setdefault(float(step), []).append(float(ret))
    steps = np.array(sorted(by_step))
    mean = np.array([np.mean(by_step[s]) for s in steps])
    ci = np.array([bootstrap_ci(np.array(by_step[s])) for s in steps]).reshape(-1, 2)
    count = np.array([len(by_step[s]) for s in steps])
    return steps, mean, ci[:, 0], ci[:, 1], count


def plot_sweep(
    roots: Path | Sequence[Path],
    out: Path,
    envs: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
) -> list[Path]:
    """Per environment (all, or ``envs``): learning curves (mean and 95% bootstrap interval
    over seeds) and the diagnostics (cos(D, ∇θJ), critic loss), PNG and SVG each; plus one
    overview PNG/SVG. ``roots``: a sweep folder or several, merged (:func:`merge_sweeps`);
    only the algorithms ``algos`` if given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    roots = as_roots(roots)
    data = merge_sweeps(roots, envs)
    if algos is not None:
        data = keep_algos(data, set(check_algos(data, algos, roots, envs)))
    out = Path(out)
    paths: list[Path] = []
    envs = sorted(data)
    cols = min(4, len(envs))
    rows_n = math.ceil(len(envs) / cols)
    overview, axes = plt.subplots(
        rows_n, cols, figsize=(4.3 * cols, 3.4 * rows_n), dpi=110, squeeze=False
    )
    colors = algo_colors(_algo_order({a for e in data.values() for a in e}))
    for k, env in enumerate(envs):
        fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
        for target in (ax, axes[k // cols][k % cols]):
            for algo in _algo_order(data[env]):
                runs = [r for r in data[env][algo] if r.progress]
                if not runs:  # every seed diverged before its first evaluation
                    continue
                steps, mean, lo, hi, count = curve(runs)
                label = f"{algo} (n={count.max()})"
                target.plot(steps, mean, color=colors[algo], label=label, lw=1.4)
                target.fill_between(steps, lo, hi, color=colors[algo], alpha=0.18, lw=0)
            target.set_title(env)
            _steps_axis(target)
            target.set_ylabel("evaluation return")
            target.grid(alpha=0.3)
        ax.legend(fontsize=8)
        for ext in ("png", "svg"):
            paths.append(save_figure(fig, out / f"{env}.{ext}", close=ext == "svg"))
        paths.extend(_plot_diagnostics(data[env], env, out, colors))
    for k in range(len(envs), rows_n * cols):
        axes[k // cols][k % cols].axis("off")
    widest = max(range(len(envs)), key=lambda k: len(data[envs[k]]))  # the fullest legend
    axes[widest // cols][widest % cols].legend(fontsize=7)
    for ext in ("png", "svg"):
        paths.append(save_figure(overview, out / f"all_envs.{ext}", close=ext == "svg"))
    return paths


def algo_colors(algos: list[str]) -> dict:
    """One colour per algorithm: the ten default colours, or tab20's twenty beyond ten."""
    import matplotlib.pyplot as plt

    palette = [f"C{i}" for i in range(10)] if len(algos) <= 10 else plt.get_cmap("tab20").colors
    return {a: palette[i % len(palette)] for i, a in enumerate(algos)}


def _steps_axis(ax) -> None:
    """Environment steps in thousands (``300k``), so the tick labels do not overlap."""
    from matplotlib.ticker import FuncFormatter

    ax.set_xlabel("environment steps")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x else "0"))


def _logged(r: dict[str, float], key: str) -> float:
    """A diagnostics row's ``key``: NaN where it lacks the column (a family that does not log
    that metric, or a run older than it)."""
    return r.get(key, math.nan)


def _length_ratio(r: dict[str, float]) -> float:
    """``|D| / |∇θJ|`` of a diagnostics row: NaN where ``|∇θJ|`` is 0 or not logged."""
    norm = _logged(r, "dpg_norm")
    return _logged(r, "d_norm") / norm if norm > 0 else math.nan


def _plot_diagnostics(algos: dict[str, list[Run]], env: str, out: Path, colors) -> list[Path]:
    import matplotlib.pyplot as plt

    panels = [
        ("cos_d_dpg", "cos(D, ∇θJ)", False),
        ("d_norm", "|D| / |∇θJ|", True),
        ("critic_loss", "critic loss (TD)", True),
        ("critic_residual", "follower residual² (method.md §1)", True),
        ("action_saturation", "actions at the bounds (fraction)", False),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), dpi=110)
    for ax, (key, label, log) in zip(axes, panels, strict=True):
        for algo in _algo_order(algos):
            series: dict[float, list[float]] = {}
            for run in algos[algo]:
                for r in run.diagnostics:
                    value = _length_ratio(r) if key == "d_norm" else _logged(r, key)
                    if math.isfinite(value):
                        series.setdefault(r["step"], []).append(value)
            if not series:
                continue
            steps = sorted(series)
            ax.plot(steps, [np.mean(series[s]) for s in steps], color=colors[algo], label=algo)
        ax.set_title(label)
        _steps_axis(ax)
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].axhline(0.0, color="grey", lw=0.8)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{env}: diagnostics, mean over seeds")
    return [
        save_figure(fig, out / f"{env}_diagnostics.{ext}", close=ext == "svg")
        for ext in ("png", "svg")
    ]


def random_returns(envs: list[str], episodes: int = 10) -> dict[str, float]:
    """Mean return of uniformly random actions over ``episodes`` seeded episodes per env."""
    from stackrl.train.envs import make_env

    out = {}
    for env_id in envs:
        env = make_env(env_id)
        rng = np.random.default_rng(0)
        total = []
        for ep in range(episodes):
            env.reset(seed=10_000 + ep)
            ret, done = 0.0, False
            while not done:
                action = rng.uniform(env.action_space.low, env.action_space.high)
                _, r, term, trunc, _ = env.step(action.astype(np.float32))
                ret += float(r)
                done = term or trunc
            total.append(ret)
        out[env_id] = float(np.mean(total))
        env.close()
    return out


def load_random_returns(root: Path, envs: list[str], compute: bool = True) -> dict[str, float]:
    """DIR/random_returns.csv; the missing environments are computed and added to it."""
    path = Path(root) / RANDOM_FILE
    known: dict[str, float] = {}
    if path.exists():
        with open(path) as f:
            known = {row["env"]: float(row["random_return"]) for row in csv.DictReader(f)}
    missing = [e for e in envs if e not in known]
    if missing and compute:
        known.update(random_returns(missing))
        lines = ["env,random_return"] + [f"{e},{known[e]!r}" for e in sorted(known)]
        atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return known


def as_roots(roots: Path | str | Sequence[Path]) -> list[Path]:
    """A sweep folder, or several, as a list of paths."""
    return [Path(roots)] if isinstance(roots, str | Path) else [Path(r) for r in roots]


def keep_algos(data: dict[str, dict[str, list]], keep) -> dict[str, dict[str, list]]:
    """``{env: {algo: runs}}`` with only the algorithms in ``keep``; environments left with
    none are dropped."""
    kept = {e: {a: r for a, r in d.items() if a in keep} for e, d in data.items()}
    return {e: d for e, d in kept.items() if d}


def merge_sweeps(
    roots: Path | Sequence[Path], envs: Sequence[str] | None = None
) -> dict[str, dict[str, list[Run]]]:
    """``{env: {algo: runs}}`` of one sweep folder or several (:func:`load_sweep` of each),
    only the environments ``envs`` if given (each must have a run to show in one of them); an
    (env, algo) with runs in two folders is refused."""
    roots = as_roots(roots)
    if not roots:
        raise ConfigError("no sweep folder given: name one or more (DIR/ENV/ALGO/seed-S)")
    if isinstance(envs, str) or (envs is not None and not envs):
        raise ConfigError(f"envs={envs!r}: give a non-empty list of environment ids")
    merged: dict[str, dict[str, list[Run]]] = {}
    where: dict[tuple[str, str], Path] = {}
    for root in roots:
        if not root.is_dir():
            raise ConfigError(f"{root}: not a folder (a sweep folder DIR/ENV/ALGO/seed-S)")
        here = None
        if envs is not None:
            has = set(sweep_envs(root))
            here = [e for e in dict.fromkeys(envs) if e in has]
            if not here:
                continue
        for env, algos in load_sweep(root, here).items():
            for algo, runs in algos.items():
                if (env, algo) in where:
                    raise ConfigError(
                        f"{env}/{algo} has runs in both {where[env, algo]} and {root}: "
                        "give each (environment, algorithm) in one folder only"
                    )
                where[env, algo] = root
                merged.setdefault(env, {})[algo] = runs
    if envs is not None:
        missing = list(dict.fromkeys(e for e in envs if e not in merged))
        if missing:
            have = sorted({e for root in roots for e in sweep_envs(root)})
            raise ConfigError(
                f"--envs: {', '.join(missing)}: no run with an evaluation yet in "
                f"{', '.join(map(str, roots))}; the environments with one are "
                f"{', '.join(have) or 'none'}"
            )
    return merged


def check_algos(data, algos: Sequence[str], roots: Sequence[Path], envs=None) -> list[str]:
    """``algos`` if each has runs in ``data`` (of ``roots``, on ``envs``), else ConfigError."""
    have = sorted({a for e in data.values() for a in e})
    absent = [a for a in algos if a not in have]
    if absent or not algos:
        where = ", ".join(map(str, roots)) + (" on the environments picked" if envs else "")
        raise ConfigError(
            f"--algos: {', '.join(absent) or 'none given'}: no runs in {where} "
            f"(algorithms there: {', '.join(have)})"
        )
    return list(algos)


def random_returns_of(roots: Sequence[Path], envs: Sequence[str]) -> dict[str, float]:
    """``{env: R_random}`` for ``envs``: each environment's from the first folder whose
    random_returns.csv has it, so that the answer for one environment does not depend on
    which others are asked for; one that no folder has is computed into the file of the
    first folder with its runs (:func:`load_random_returns`), else of the first folder."""
    roots = as_roots(roots)
    out: dict[str, float] = {}
    for root in roots:
        if (root / RANDOM_FILE).exists():
            known = load_random_returns(root, [], compute=False)
            out.update({e: known[e] for e in envs if e in known and e not in out})
    missing = [e for e in envs if e not in out]
    has = {r: set(sweep_envs(r)) for r in roots} if missing else {}  # one scan of each
    homes: dict[Path, list[str]] = {}
    for env in missing:
        home = next((r for r in roots if env in has[r]), roots[0])
        homes.setdefault(home, []).append(env)
    for home, its_envs in homes.items():
        known = load_random_returns(home, its_envs)
        out.update({e: known[e] for e in its_envs})
    return out


# What a run that diverged before its first evaluation scores, and how the output says so.
UNSCORED = {"random": "scored as the random policy's return", "drop": "not scored"}


def with_stand_ins(
    complete: dict[str, dict[str, list[Run]]],
    unscored: dict[tuple[str, str], list[Run]],
    rand: dict[str, float],
) -> dict[str, dict[str, list[Run]]]:
    """``complete`` (of :func:`scored_runs`) with each run of ``unscored`` added in its seed's
    place, scored as one evaluation of the random policy's return ``rand[env]``: it learned
    nothing that could be evaluated. They keep their divergence message, and log no
    diagnostics (they are not complete seeds)."""
    out = {env: dict(algos) for env, algos in complete.items()}
    for (env, algo), runs in unscored.items():
        stand_ins = [
            dataclasses.replace(
                r, progress=[{"step": 0.0, "eval_return_mean": rand[env]}], diagnostics=[]
            )
            for r in runs
        ]
        out.setdefault(env, {})[algo] = sorted(
            [*out.get(env, {}).get(algo, []), *stand_ins], key=lambda r: r.seed
        )
    return out


def run_scores(run: Run) -> tuple[float, float]:
    _, returns = run.returns()
    return float(returns[-1]), float(returns.max())


def scored_runs(
    data: dict[str, dict[str, list[Run]]], steps: int | None = None
) -> tuple[dict[str, dict[str, list[Run]]], list[str], dict[tuple[str, str], list[Run]]]:
    """The runs that are scored at the budget (``steps``; default: per environment, the largest
    last step of any of its runs), each cut to its evaluations up to the budget: a run that
    reached it, or one that diverged (on its last evaluation before it did). Returns those
    ``{env: {algo: runs}}``, the incomplete runs as ``"ENV/ALGO/seed-S (last/budget)"``, and
    the runs that diverged before any evaluation, by ``(env, algo)``."""
    complete: dict[str, dict[str, list[Run]]] = {}
    incomplete: list[str] = []
    unscored: dict[tuple[str, str], list[Run]] = {}  # diverged before any evaluation
    for env in sorted(data):
        budget = steps or max(r.last_step for runs in data[env].values() for r in runs)
        for algo in _algo_order(data[env]):
            done = []
            for r in data[env][algo]:
                if r.diverged and not any(row["step"] <= budget for row in r.progress):
                    unscored.setdefault((env, algo), []).append(r)
                elif r.last_step >= budget or r.diverged:
                    # Scored on its evaluations up to the budget; a diverged run on its last
                    # evaluation before it diverged (it counts, so instability is not hidden).
                    rows = [row for row in r.progress if row["step"] <= budget]
                    done.append(dataclasses.replace(r, progress=rows))
                else:
                    incomplete.append(f"{env}/{algo}/seed-{r.seed} ({r.last_step}/{budget})")
            if done:
                complete.setdefault(env, {})[algo] = done
    return complete, incomplete, unscored


def table_sweep(
    roots: Path | Sequence[Path],
    steps: int | None = None,
    reps: int = 2000,
    baseline: str = "td3",
    envs: Sequence[str] | None = None,
    algos: Sequence[str] | None = None,
    unscored_as: str = "drop",
) -> str:
    """Markdown: final and best return per (env, algo), mean ± std over complete seeds and the
    95% bootstrap interval of the mean; then the aggregate IQM normalized by ``baseline``.
    ``roots`` is a sweep folder or several, merged (:func:`merge_sweeps`); only the
    environments ``envs`` and the algorithms ``algos`` (and ``baseline``) if given. A run that
    diverged before its first evaluation is listed and left out (``unscored_as="drop"``) or
    scored as the random policy's return (``"random"``, as ``stackrl compare`` does)."""
    if unscored_as not in UNSCORED:
        raise ConfigError(f"--unscored={unscored_as!r}: must be one of {', '.join(UNSCORED)}")
    roots = as_roots(roots)
    data = merge_sweeps(roots, envs)
    lines: list[str] = []
    # Scored before --algos picks, so that the budget (the longest run of an environment by
    # default) and with it which runs count do not depend on the algorithms shown.
    complete, incomplete, unscored = scored_runs(data, steps)
    if algos is not None:
        keep = {*check_algos(data, algos, roots, envs), baseline}
        complete = keep_algos(complete, keep)
        incomplete = [i for i in incomplete if i.split("/")[1] in keep]
        unscored = {k: runs for k, runs in unscored.items() if k[1] in keep}
    if not complete and not unscored:
        raise ConfigError(
            f"{', '.join(map(str, roots))}: no run reached its budget yet; nothing to tabulate"
        )
    algos = _algo_order({a for e in complete.values() for a in e} | {a for _, a in unscored})
    # R_random of every environment that needs it (each read from one file, whatever else
    # is asked for, so a stand-in and the IQM's normalisation of it agree).
    needed = {e for e in complete if baseline in complete[e]}
    if unscored_as == "random":
        needed |= {e for e, _ in unscored}
    rand = random_returns_of(roots, sorted(needed)) if needed else {}
    if unscored and unscored_as == "random":
        complete = with_stand_ins(complete, unscored, rand)
    for kind, index in (("Final", 0), ("Best", 1)):
        lines += [
            f"### {kind} evaluation return (mean ± sample std over seeds [95% bootstrap CI of "
            "the mean], n seeds; a diverged seed counts with its last evaluation)",
            "",
            "| environment | " + " | ".join(algos) + " |",
            "|---|" + "---|" * len(algos),
        ]
        for env in sorted({*complete, *(e for e, _ in unscored)}):
            cells, means = [], {}
            for algo in algos:
                runs = complete.get(env, {}).get(algo, [])
                early = len(unscored.get((env, algo), []))
                if not runs:
                    cells.append(
                        f"none scored: {early} diverged before evaluating" if early else "–"
                    )
                    continue
                vals = np.array([run_scores(r)[index] for r in runs])
                means[algo] = vals.mean()
                diverged = sum(bool(r.diverged) for r in runs)
                if len(vals) > 1:
                    lo, hi = bootstrap_ci(vals, reps)
                    spread = f"± {vals.std(ddof=1):.1f} [{lo:.1f}, {hi:.1f}]"
                else:  # a sample std and a bootstrap interval need two seeds
                    spread = "(1 seed: no spread)"
                if unscored_as == "random":
                    note = f" ({early} before evaluating, at R_random)" if early else ""
                    note = f", {diverged} diverged{note}" if diverged else ""
                else:
                    note = f", {diverged} diverged" if diverged else ""
                    note += f", {early} more diverged before evaluating" if early else ""
                cells.append(f"{vals.mean():.1f} {spread} n={len(vals)}{note}")
            top = max(means.values()) if means else math.nan
            cells = [  # every algorithm tied with the best mean is bold
                f"**{c}**" if means.get(algo, -math.inf) >= top - 1e-9 else c
                for algo, c in zip(algos, cells, strict=True)
            ]
            lines.append(f"| {env} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += _iqm_section(rand, complete, algos, reps, baseline)
    lines += ["", *_diagnostics_section(complete)]
    if incomplete:
        lines += ["", "Incomplete runs (interrupted; left out; last evaluation step / budget): "]
        lines += [", ".join(incomplete)]
    if unscored:
        lines += [
            "",
            f"Diverged before their first evaluation ({UNSCORED[unscored_as]}; where they "
            "stopped): ",
        ]
        lines += [
            ", ".join(
                f"{env}/{algo}/seed-{r.seed} ({r.diverged.split(':')[0]})"
                for (env, algo), runs in sorted(unscored.items())
                for r in runs
            )
        ]
    return "\n".join(lines) + "\n"


def _diagnostics_section(complete: dict[str, dict[str, list[Run]]]) -> list[str]:
    """Per (env, algo): what the actor direction and the critic did, from diagnostics.csv."""
    lines = [
        "### Diagnostics (medians over every logged interval of every complete seed)",
        "",
        "| environment | algorithm | cos(D, ∇θJ) | abs(D) / abs(∇θJ) | critic loss, last 10% "
        "| follower residual², last 10% | actions at the bounds |",
        "|---|---|---|---|---|---|---|",
    ]

    def col(rows, key):  # a column that a family (or an older run) does not log: "–"
        return (_logged(r, key) for r in rows)

    for env in sorted(complete):
        for algo in _algo_order(complete[env]):
            rows = [r for run in complete[env][algo] for r in run.diagnostics]
            if not rows:
                continue
            last = max(r["step"] for r in rows)
            tail = [r for r in rows if r["step"] >= 0.9 * last]

            def med(values):
                values = [v for v in values if math.isfinite(v)]
                return f"{np.median(values):.3g}" if values else "–"

            ratio = med(_length_ratio(r) for r in rows)  # med drops the NaNs
            lines.append(
                f"| {env} | {algo} | {med(col(rows, 'cos_d_dpg'))} | {ratio} | "
                f"{med(col(tail, 'critic_loss'))} | {med(col(tail, 'critic_residual'))} | "
                f"{med(col(rows, 'action_saturation'))} |"
            )
    return lines


def _iqm_section(rand, complete, algos, reps, baseline) -> list[str]:
    """One IQM table per set of environments: every algorithm is aggregated over all the
    environments where it and ``baseline`` have complete runs, and algorithms with the same
    set share a table (the main algorithms on every environment, ablations on fewer)."""
    with_base = [e for e in sorted(complete) if baseline in complete[e]]
    groups: dict[tuple[str, ...], list[str]] = {}
    for algo in algos:
        envs = tuple(e for e in with_base if algo in complete[e])
        if envs:
            groups.setdefault(envs, []).append(algo)
    if not groups:
        return [f"No environment has complete runs of {baseline}: no IQM."]
    # Per environment: (R_random, R_baseline - R_random), the normalization of every table.
    norm = {}
    for env in with_base:
        ref = np.mean([run_scores(r)[0] for r in complete[env][baseline]])
        denom = ref - rand[env]
        norm[env] = (rand[env], denom if abs(denom) > 1e-9 else 1e-9)
    lines: list[str] = []
    for envs, members in sorted(groups.items(), key=lambda kv: (-len(kv[0]), kv[0])):
        members = list(dict.fromkeys([baseline, *members]))  # the baseline in every table
        # rliable wants a (runs, tasks) matrix per algorithm, but each algorithm is
        # bootstrapped on its own: an algorithm with fewer scored seeds somewhere uses its
        # lowest seeds up to that count, and the others keep all of theirs.
        counts = {a: [len(complete[e][a]) for e in envs] for a in members}
        seeds = {a: min(c) for a, c in counts.items()}
        scores = {}
        for algo in members:
            cols = []
            for env in envs:
                zero, unit = norm[env]
                runs = complete[env][algo][: seeds[algo]]
                vals = np.array([run_scores(r)[0] for r in runs])
                cols.append((vals - zero) / unit)
            scores[algo] = np.stack(cols, axis=1)  # (runs, tasks)
        point, interval = _iqm(scores, reps)
        lines += [
            f"### Aggregate IQM of final return, normalized by {baseline} "
            f"(0 = random policy, 1 = {baseline}); {len(envs)} environments, "
            "stratified bootstrap 95% CI; seeds = scored seeds per environment",
            "",
            "| algorithm | IQM | 95% CI | seeds |",
            "|---|---|---|---|",
        ]
        for algo in members:
            lo, hi = interval[algo]
            lo_n, hi_n = seeds[algo], max(counts[algo])
            note = "" if lo_n == hi_n else f" (its lowest; {lo_n}-{hi_n} scored)"
            lines.append(
                f"| {algo} | {point[algo]:.3f} | [{lo:.3f}, {hi:.3f}] | {seeds[algo]}{note} |"
            )
        lines += ["", "Environments in this IQM: " + ", ".join(envs), ""]
    return lines[:-1]


def _iqm(scores: dict[str, np.ndarray], reps: int):
    try:
        from rliable import library as rly
        from rliable import metrics
    except ImportError:
        raise ConfigError(
            "the aggregate IQM (stackrl table, stackrl compare) needs rliable: "
            "pip install 'stackrl[report]'"
        ) from None

    def aggregate(x):
        return np.array([metrics.aggregate_iqm(x)])

    # rliable 1.2's StratifiedBootstrap ignores random_state and resamples with the global
    # np.random, so the intervals changed from run to run: seed it here, then put it back.
    # It is seeded afresh for each algorithm, so that an algorithm's interval depends on its
    # own scores only, not on which algorithms were drawn before it from the same stream.
    # rliable also hands arch a RandomState, which arch 7 deprecates with a FutureWarning on
    # every interval; the intervals are right (and seeded as above), so that warning is dropped.
    saved = np.random.get_state()
    point, interval = {}, {}
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore", message="random_state is deprecated", category=FutureWarning
            )
            for algo, x in scores.items():
                np.random.seed(0)
                p, i = rly.get_interval_estimates(
                    {algo: x}, aggregate, reps=reps, random_state=np.random.RandomState(0)
                )
                point.update(p)
                interval.update(i)
    finally:
        np.random.set_state(saved)
    return (
        {a: float(v[0]) for a, v in point.items()},
        {a: (float(v[0, 0]), float(v[1, 0])) for a, v in interval.items()},
    )
