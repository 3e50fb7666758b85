"""Command-line entry points. No logic of its own: it parses, then calls the library.

stackrl train --algo fstd3 --env HalfCheetah-v5 --preset paper --seed 0 --steps 300000
stackrl evaluate runs/HalfCheetah-v5/fstd3/seed-0 --episodes 10
stackrl list
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import signal
import sys
from collections.abc import Callable

USAGE = """usage: stackrl COMMAND [ARGS]

commands:
  train      train an agent (stackrl train --help lists every config field)
  evaluate   evaluate a trained run: stackrl evaluate DIR [--episodes N] [--json] [--video F.mp4]
  list       list algorithms and hyper-parameter presets
  plot       plot one run or sweeps: stackrl plot RUN_DIR|SWEEP_DIR [SWEEP_DIR ...] [--out DIR]
  table      Markdown tables (final/best return, IQM) of sweeps: stackrl table SWEEP_DIR...
  compare    verdicts of method against base by fixed rules: stackrl compare DIR... --pair X:B
  time       seconds per episode of each algorithm: stackrl time --algos A,B --envs X
  sweep      one run per (algo, env, seed), local processes or Ray: stackrl sweep --help
  toy        toy examples of Sec. 6.1: stackrl toy --example {1,2} --method {ddpg,sddpg,fsddpg,all}
  toy-rate   Theorem 1 constants at a toy's optimum: stackrl toy-rate --example {1,2}
  toy-sweep  the toys' (A, B, damping) grid and its verdicts: stackrl toy-sweep --out DIR
"""


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit status 2."""


def _split_preselectors(args: list[str]) -> tuple[str, str, list[str]]:
    """Take ``--algo`` and ``--preset`` out first: they choose the defaults of the rest."""
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--algo", default="td3")
    pre.add_argument("--preset", default="standard")
    known, rest = pre.parse_known_args(args)
    return known.algo, known.preset, rest


class _Stopper:
    """SIGINT and SIGTERM stop the run at the end of its current step, with a checkpoint saved
    there (``Agent.request_stop``); a second SIGINT stops at once, losing what followed the
    last checkpoint. A signal before the agent exists is kept for it (``received``)."""

    def __init__(self):
        self.agent = None
        self.received: list[int] = []

    def handler(self, signum, frame) -> None:
        if signum == signal.SIGINT and signal.SIGINT in self.received:
            raise KeyboardInterrupt
        self.received.append(signum)
        if self.agent is not None:
            self.agent.request_stop(signal.Signals(signum).name)


def _tyro_cli(tyro, *args, prog: str, **kwargs):
    """``tyro.cli``, with its error panels (a malformed value, an unknown flag) turned into one
    line: a :class:`UsageError` saying what was wrong, and what tyro suggests. Help still
    prints as tyro formats it."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(*args, prog=prog, **kwargs)
    except SystemExit as exc:
        if exc.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        raise UsageError(_one_line(captured.getvalue(), prog)) from None


def _one_line(panel: str, prog: str) -> str:
    """The first block of a tyro error panel as one line, with the flags it suggests. tyro
    draws the panel in box characters on a terminal that takes them (the title in the top
    border) and in plain text otherwise (the title as the first block); both are read."""
    panel = re.sub(r"\x1b\[[0-9;]*m", "", panel)  # colours, where the terminal takes them
    lines = [line.strip() for line in panel.splitlines() if line.strip()]
    boxed = bool(lines) and lines[0].startswith("╭")
    blocks: list[list[str]] = [[]]
    for line in lines:
        if line[0] in "╭╰":  # the top border (with the title) and the bottom one
            continue
        text = line.strip("│").strip()
        if text and set(text) <= set("─-"):  # a separator
            blocks.append([])
        elif text:
            blocks[-1].append(text)
    blocks = [b for b in blocks if b][0 if boxed else 1 :]
    if not blocks:
        return f"could not parse the arguments (see {prog} --help)"
    message = " ".join(blocks[0])
    if message.startswith("Error parsing "):  # "Error parsing --steps: ..." -> "--steps: ..."
        message = message.removeprefix("Error parsing ")
    message = message[0].lower() + message[1:]
    for other in blocks[1:]:
        if other[0].lower().startswith("perhaps you meant"):
            flags = [w for line in other[1:] for w in line.split() if w.startswith("--")]
            if flags:
                message += f"; perhaps you meant {', '.join(dict.fromkeys(flags))}"
    return f"{message} (see {prog} --help)"


def cmd_train(args: list[str]) -> int:
    import tyro

    from stackrl.algos.config import (
        Config,
        flag_fields,
        foreign_hint,
        refuse_other_families_fields,
        resolve,
        validate,
    )

    algo, preset, rest = _split_preselectors(args)
    given = flag_fields(rest)
    # Another library's name for a setting: say stackrl's (flags are fields, dashed).
    foreign = sorted(n for n in given if foreign_hint([n]))
    if foreign:
        flags = ", ".join(f"--{n.replace('_', '-')}" for n in foreign)
        raise UsageError(
            f"unrecognized option {flags}{foreign_hint(foreign)}; flags are those fields with "
            "dashes (see stackrl train --help)"
        )
    default = resolve(algo, preset)
    cfg = _tyro_cli(
        tyro,
        Config,
        default=default,
        args=rest,
        prog="stackrl train",
        description=(
            "Train an agent. --algo and --preset choose the defaults shown here; "
            "every other flag overrides one field."
        ),
    )
    cfg.algo, cfg.preset = algo, preset
    refuse_other_families_fields(cfg, {n: getattr(cfg, n, None) for n in given})
    validate(cfg)
    if cfg.out is None:
        cfg.out = os.path.join("runs", cfg.env, cfg.algo, f"seed-{cfg.seed}")

    from stackrl.train.agent import Agent, TrainingInterrupted, stop_signals

    stopper = _Stopper()  # before the set-up, which can take a while (JIT, a resumed buffer)
    with stop_signals(stopper.handler):
        try:
            agent = stopper.agent = Agent(cfg)
            agent.attach(cfg.out, resume=cfg.resume)
            if stopper.received:  # a signal came during the set-up: stop after the first step
                agent.request_stop(signal.Signals(stopper.received[0]).name)
            agent.learn()
        except TrainingInterrupted as exc:
            print(f"stackrl train: {exc}", file=sys.stderr)
            return 128 + stopper.received[0]  # as if the signal had ended the process: 130, 143
        finally:
            if stopper.agent is not None:
                stopper.agent.close()
    mean, std = agent.last_eval if agent.last_eval else (float("nan"), float("nan"))
    print(f"done: {cfg.algo} on {cfg.env}, {agent.step} steps, eval return {mean:.2f} +- {std:.2f}")
    print(f"run directory: {cfg.out}")
    return 0


def cmd_evaluate(args: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="stackrl evaluate",
        description="Evaluate a run's policy (a run directory's latest checkpoint) over "
        "deterministic episodes. Its episodes are seeded apart from training's evaluations, so "
        "the return is not progress.csv's last row but an independent estimate of it.",
    )
    parser.add_argument("path", help="run directory, checkpoint file, or file from Agent.save")
    parser.add_argument("--episodes", type=int, default=10, help="episodes to run (>= 1)")
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the first episode, the next ones follow it (default: the run's seed + 20000)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--video", default=None, help="also render the episodes to this MP4")
    ns = parser.parse_args(args)
    if ns.episodes < 1:
        raise UsageError(f"--episodes={ns.episodes}: must be an integer >= 1")
    if ns.video is not None:
        from stackrl.experiments.video import choose_mujoco_gl

        choose_mujoco_gl()  # before MuJoCo is imported

    from stackrl.train.agent import load

    agent = load(ns.path)
    seed = ns.seed if ns.seed is not None else agent.cfg.seed + 20_000
    if ns.video is not None:
        from stackrl.experiments.video import record

        mean, std, frames = record(agent, ns.video, ns.episodes, seed)
        print(f"video: {ns.video} ({frames} frames)")
    else:
        mean, std = agent.evaluate(ns.episodes, seed=seed)
    if ns.json:
        print(json.dumps({"mean_return": mean, "std_return": std, "episodes": ns.episodes}))
    else:
        print(f"{agent.cfg.algo} on {agent.cfg.env}: {ns.episodes} episodes")
        print(f"mean_return={mean:.4f} std_return={std:.4f}")
    return 0


def cmd_list(args: list[str]) -> int:
    from stackrl.algos.config import ALGOS, FAMILIES, HYPER_PRESETS

    argparse.ArgumentParser(
        prog="stackrl list",
        description="The algorithm presets (--algo) and the hyperparameter presets (--preset).",
    ).parse_args(args)
    width = max(map(len, [*ALGOS, *HYPER_PRESETS]))
    for preset in ALGOS.values():
        print(f"algo    {preset.name:<{width}} {preset.summary}")
    for name, values in HYPER_PRESETS.items():
        hidden = "x".join(map(str, values["actor_hidden"]))
        print(
            f"preset  {name:<{width}} {hidden} networks, lr {values['actor_lr']:g}, "
            f"batch {values['batch_size']}, update every {values['update_every']}"
        )
        for family in FAMILIES:  # what a family's own values change (SAC's step sizes, ...)
            own = {
                k: v
                for k, v in family.hyper_presets.get(name, {}).items()
                if values.get(k) != v and k in values
            }
            if own:
                sets = ", ".join(
                    f"{k} {v:g}" if isinstance(v, float | int) else f"{k} {v}"
                    for k, v in own.items()
                )
                print(f"        {'':<{width}}   the {family.name} family: {sets}")
    return 0


_ENVS_HELP = (
    "comma-separated environments to include (default: every environment of the sweep), "
    "e.g. to leave out one whose runs are still going"
)


def _names(arg: str, flag: str, what: str) -> list[str]:
    """The comma-separated names of ``--flag=arg``, each once; none is an error."""
    names = list(dict.fromkeys(n.strip() for n in arg.split(",") if n.strip()))
    if not names:
        raise UsageError(f"{flag}={arg!r}: give one {what} or more, comma-separated")
    return names


def _sweeps_and_envs(root, envs_arg: str | None):
    """``[(sweep, envs or None)]`` for the sweep folder(s) under ``root``: with ``--envs``,
    each sweep keeps those of the named environments it has, a sweep with none of them is
    skipped, and a name no sweep has is an error."""
    from stackrl.experiments.report import find_sweeps, sweep_envs

    sweeps = find_sweeps(root)
    if envs_arg is None:
        return [(sweep, None) for sweep in sweeps]
    wanted = _names(envs_arg, "--envs", "environment id")
    have = {sweep: sweep_envs(sweep) for sweep in sweeps}
    everywhere = sorted(set().union(*have.values()))
    missing = [e for e in wanted if e not in everywhere]
    if missing:
        raise UsageError(
            f"--envs: {', '.join(missing)}: no run with an evaluation yet under {root}; the "
            f"environments with one are {', '.join(everywhere) or 'none'}"
        )
    picked = [(s, [e for e in wanted if e in have[s]]) for s in sweeps]
    return [(s, envs) for s, envs in picked if envs]


def _selection(paths: list[str], envs_arg: str | None, algos_arg: str | None):
    """What ``table`` and ``plot`` draw from: ``(parts, [(source, envs, algos), ...])``. Several
    sweep folders are one source, merged; one sweep folder is itself; a folder of sweeps gives
    one source per sweep that has any of ``--envs`` and ``--algos`` (``parts`` is True then).
    A name in ``--envs`` or ``--algos`` that nothing has is an error."""
    from pathlib import Path

    from stackrl.experiments.report import find_sweeps, sweep_algos

    algos = None if algos_arg is None else _names(algos_arg, "--algos", "algorithm name")
    if len(paths) > 1:  # merged: each must be a sweep folder itself
        roots = [Path(p) for p in paths]
        for root in roots:
            if (root / "progress.csv").exists() or find_sweeps(root) != [root]:
                raise UsageError(
                    f"{root}: not a sweep folder (a run, or a folder of sweeps); to merge, "
                    "give sweep folders (DIR/ENV/ALGO/seed-S) only"
                )
        envs = None if envs_arg is None else _names(envs_arg, "--envs", "environment id")
        return False, [(roots, envs, algos)]  # the loaders check the names against the runs
    root = Path(paths[0])
    selected = _sweeps_and_envs(root, envs_arg)
    if [sweep for sweep, _ in selected] == [root]:
        return False, [(root, selected[0][1], algos)]
    if algos is None:
        return True, [(sweep, envs, None) for sweep, envs in selected]
    have = {sweep: sweep_algos(sweep, envs) for sweep, envs in selected}
    missing = [a for a in algos if not any(a in h for h in have.values())]
    if missing:
        known = sorted(set().union(*have.values()))
        raise UsageError(
            f"--algos: {', '.join(missing)}: no runs in the sweeps under {root}"
            + (" on the environments picked" if envs_arg else "")
            + f" (algorithms there: {', '.join(known) or 'none'})"
        )
    picks = [(s, e, [a for a in algos if a in have[s]]) for s, e in selected]
    return True, [(s, e, a) for s, e, a in picks if a]


def cmd_plot(args: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="stackrl plot",
        description="PNGs of one run (returns, losses, diagnostics), or PNG+SVG learning "
        "curves (mean and 95% bootstrap interval over seeds) and diagnostics per environment "
        "of a sweep folder DIR/ENV/ALGO/seed-S (several sweep folders: merged, with --out).",
    )
    parser.add_argument(
        "runs",
        nargs="+",
        metavar="run",
        help="a run directory (holding progress.csv), a sweep folder, or several sweep folders",
    )
    parser.add_argument(
        "--out", default=None, help="output folder (default: RUN/plots or SWEEP/plots)"
    )
    parser.add_argument("--envs", default=None, help=_ENVS_HELP)
    parser.add_argument(
        "--algos", default=None, help="comma-separated algorithms to draw (default: all)"
    )
    ns = parser.parse_args(args)
    from pathlib import Path

    run = Path(ns.runs[0])
    out = None if ns.out is None else Path(ns.out)
    if len(ns.runs) == 1 and (run / "progress.csv").exists():
        if ns.envs is not None or ns.algos is not None:
            raise UsageError("--envs and --algos select from a sweep folder, not from one run")
        from stackrl.experiments.plots import plot_run

        paths = plot_run(run, out)
    elif len(ns.runs) == 1 and not run.is_dir():
        raise UsageError(f"{ns.runs[0]}: not a run directory or a sweep folder")
    else:
        from stackrl.experiments.report import plot_sweep

        parts, picks = _selection(ns.runs, ns.envs, ns.algos)
        if out is None and len(ns.runs) > 1:
            raise UsageError("several sweep folders need --out: they have no one plots folder")
        if out is None and (ns.envs is not None or ns.algos is not None):
            raise UsageError(
                f"--envs and --algos need --out: the default {run / 'plots'} holds the plots "
                "of every environment and algorithm, and the overview would be overwritten "
                "with a subset"
            )
        base = out if out is not None else run / "plots"
        paths = []
        for source, envs, algos in picks:  # a folder of sweeps: one folder of plots each
            paths += plot_sweep(source, base / source.name if parts else base, envs, algos)
    for path in paths:
        print(path)
    return 0


def cmd_table(args: list[str]) -> int:
    from stackrl.experiments.report import __doc__ as doc

    parser = argparse.ArgumentParser(
        prog="stackrl table",
        description=doc.split("\n\n")[0],
        epilog=doc.split("\n\n", 2)[2],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "sweeps",
        nargs="+",
        metavar="sweep",
        help="a sweep folder DIR/ENV/ALGO/seed-S, or a folder of them (results, one table "
        "each); several sweep folders are merged into one table",
    )
    parser.add_argument("--steps", type=int, default=None, help="budget a run must reach")
    parser.add_argument("--baseline", default="td3", help="normalizer of the IQM")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--out", default=None, help="also write the Markdown to this file")
    parser.add_argument("--envs", default=None, help=_ENVS_HELP)
    parser.add_argument(
        "--algos",
        default=None,
        help="comma-separated algorithms to include (default: all; the baseline is always in)",
    )
    parser.add_argument(
        "--unscored",
        default="drop",
        help="a run that diverged before its first evaluation: drop (listed, left out) or "
        "random (scores R_random, as in stackrl compare)",
    )
    ns = parser.parse_args(args)
    if ns.steps is not None and ns.steps < 1:
        raise UsageError(f"--steps={ns.steps}: must be an integer >= 1")
    if ns.reps < 10:
        raise UsageError(f"--reps={ns.reps}: must be an integer >= 10")
    from pathlib import Path

    from stackrl.experiments.report import table_sweep
    from stackrl.train.files import atomic_write_bytes

    parts, picks = _selection(ns.sweeps, ns.envs, ns.algos)
    texts = [
        table_sweep(source, ns.steps, ns.reps, ns.baseline, envs, algos, ns.unscored)
        for source, envs, algos in picks
    ]
    if parts:  # a folder of sweeps: say which each part is
        texts = [f"## {s}\n\n{t}" for (s, _, _), t in zip(picks, texts, strict=True)]
    text = "\n".join(texts)
    if ns.out is not None:
        atomic_write_bytes(Path(ns.out), text.encode())
    print(text, end="")
    return 0


def cmd_compare(args: list[str]) -> int:
    from stackrl.experiments.compare import __doc__ as doc

    parser = argparse.ArgumentParser(
        prog="stackrl compare",
        description=doc.split("\n\n")[0],
        epilog=doc.split("\n\n", 2)[2],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("sweeps", nargs="+", help="sweep folders DIR/ENV/ALGO/seed-S, merged")
    parser.add_argument(
        "--pair", action="append", default=[], help="METHOD:BASE (repeat for several)"
    )
    parser.add_argument("--steps", type=int, default=None, help="budget a run must reach")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--out", default=None, help="also write the Markdown to this file")
    parser.add_argument(
        "--envs", default=None, help="comma-separated environments to judge (default: all)"
    )
    parser.add_argument(
        "--unscored",
        default="random",
        help="a run that diverged before its first evaluation: random (scores R_random) "
        "or drop (left out)",
    )
    parser.add_argument(
        "--no-aggregate",
        action="store_true",
        help="per-environment verdicts only: no IQM, no verdict over the environments",
    )
    ns = parser.parse_args(args)
    if ns.steps is not None and ns.steps < 1:
        raise UsageError(f"--steps={ns.steps}: must be an integer >= 1")
    if ns.reps < 10:
        raise UsageError(f"--reps={ns.reps}: must be an integer >= 10")
    envs = None if ns.envs is None else _names(ns.envs, "--envs", "environment id")
    from pathlib import Path

    from stackrl.experiments.compare import compare_sweeps, parse_pair
    from stackrl.train.files import atomic_write_bytes

    pairs = [parse_pair(p) for p in ns.pair]
    text = compare_sweeps(
        [Path(s) for s in ns.sweeps],
        pairs,
        ns.steps,
        ns.reps,
        envs,
        ns.unscored,
        aggregate=not ns.no_aggregate,
    )
    if ns.out is not None:
        atomic_write_bytes(Path(ns.out), text.encode())
    print(text, end="")
    return 0


def cmd_time(args: list[str]) -> int:
    from stackrl.experiments.timing import cmd_time as run

    return run(args)


def cmd_sweep(args: list[str]) -> int:
    from stackrl.experiments.sweep import cmd_sweep as sweep

    return sweep(args)


def cmd_toy(args: list[str]) -> int:
    from stackrl.experiments.toys.cli import cmd_toy as toy

    return toy(args)


def cmd_toy_rate(args: list[str]) -> int:
    from stackrl.experiments.toys.cli import cmd_toy_rate as toy_rate

    return toy_rate(args)


def cmd_toy_sweep(args: list[str]) -> int:
    from stackrl.experiments.toys.cli import cmd_toy_sweep as toy_sweep

    return toy_sweep(args)


COMMANDS: dict[str, Callable[[list[str]], int]] = {
    "train": cmd_train,
    "evaluate": cmd_evaluate,
    "list": cmd_list,
    "plot": cmd_plot,
    "table": cmd_table,
    "compare": cmd_compare,
    "time": cmd_time,
    "sweep": cmd_sweep,
    "toy": cmd_toy,
    "toy-rate": cmd_toy_rate,
    "toy-sweep": cmd_toy_sweep,
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE, end="")
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(
            f"stackrl: error: unknown command {command!r}; choose one of {', '.join(COMMANDS)}",
            file=sys.stderr,
        )
        return 2

    from stackrl.algos.config import ConfigError
    from stackrl.train.agent import CheckpointWriteError, TrainingDiverged

    try:
        return COMMANDS[command](rest)
    except (ConfigError, UsageError) as exc:
        print(f"stackrl {command}: error: {exc}", file=sys.stderr)
        return 2
    except TrainingDiverged as exc:
        print(f"stackrl {command}: {exc}", file=sys.stderr)
        return 3
    except CheckpointWriteError as exc:
        print(f"stackrl {command}: error: {exc}", file=sys.stderr)
        return 1
    except SystemExit as exc:  # argument parsers exit 2 after printing their message
        return exc.code if isinstance(exc.code, int) else 2
    except KeyboardInterrupt:
        print(f"stackrl {command}: interrupted; rerun with --resume to continue", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
