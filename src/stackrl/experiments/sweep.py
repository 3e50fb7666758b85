"""`stackrl sweep`: one training run per (algo, env, seed), laid out as DIR/ENV/ALGO/seed-S.

    stackrl sweep --algos td3,fstd3 --envs InvertedPendulum-v5 --seeds 0-4 --steps 300000 \\
        --out results/mujoco --preset paper [--backend local|ray] [--workers K] \
        [--address ADDR] [-- TRAIN_FLAGS...]

Each run is a `stackrl train` subprocess (its output in DIR/ENV/ALGO/seed-S.log), so a run is
isolated, killable and resumable: a finished run (its progress.csv reached --steps) is skipped, an
interrupted one is resumed from its checkpoint. A run that stopped on a divergence (its log says
so) is reported as diverged and skipped, since resuming it with the same flags replays the same
divergence; with `-- ... --on-divergence rollback` a diverged run that has a checkpoint is resumed
and rolls back from it. A run whose folder was removed starts again (its old log kept as
seed-S.log.old). The exit status is 1 if a run failed, diverged or was interrupted (by a signal
sent to it, not to the sweep). SIGTERM or Ctrl-C stops a local
sweep: no more runs start, and the running ones save a checkpoint where they are and exit (143
or 130); rerunning the command goes on from there. The local backend runs up to
--workers runs at once; the Ray backend submits one task per (algo, env, seed group) to
`ray.init(address=ADDR)` (`pip install 'stackrl[ray]'`), so the same command scales to a cluster.
Flags after `--` go to every `stackrl train`.
"""

from __future__ import annotations

import argparse
import functools
import re
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from stackrl.algos.config import (
    ConfigError,
    flag_fields,
    parse_algo_spec,
    refuse_other_families_fields,
    resolve,
)
from stackrl.train.agent import checkpoint_path, stop_signals
from stackrl.train.lock import (
    LOCK_NAME,
    RunDirInUse,
    RunLock,
    describe,
    holder,
    remove_created_dirs,
)


@dataclass(frozen=True)
class Run:
    algo: str
    env: str
    seed: int
    steps: int
    preset: str
    out: Path
    extra: tuple[str, ...] = ()

    def command(self, resume: bool | None = None) -> list[str]:
        """The ``stackrl train`` command; ``resume``: whether to pass ``--resume`` (default:
        whether the run's folder holds anything besides its lock file)."""
        algo, overrides = parse_algo_spec(self.algo)
        cmd = [sys.executable, "-m", "stackrl.cli", "train", "--algo", algo]
        for key, value in overrides.items():
            flag = "--" + key.replace("_", "-")
            if isinstance(value, bool):
                cmd.append(flag if value else "--no-" + key.replace("_", "-"))
            else:
                cmd += [flag, str(value)]
        cmd += ["--env", self.env, "--seed", str(self.seed), "--steps", str(self.steps)]
        cmd += ["--preset", self.preset, "--out", str(self.out), "--no-progress", *self.extra]
        if resume is None:
            resume = started(self.out)
        if resume:
            cmd.append("--resume")
        return cmd


def started(run_dir: Path) -> bool:
    """Whether a run's folder holds anything besides its lock file."""
    return run_dir.is_dir() and any(p.name != LOCK_NAME for p in run_dir.iterdir())


def parse_seeds(text: str) -> list[int]:
    """``0-4`` or ``0,2,7`` (or a mix, ``0-2,9``) -> sorted unique seeds."""
    seeds: set[int] = set()
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                lo, hi = part.split("-", 1)
                lo_i, hi_i = int(lo), int(hi)
                if hi_i < lo_i:
                    raise ValueError
                seeds.update(range(lo_i, hi_i + 1))
            else:
                seeds.add(int(part))
    except ValueError:
        raise ConfigError(
            f"--seeds={text!r}: use a range like 0-4, a list like 0,2,7, or both (0-2,9)"
        ) from None
    if not seeds or min(seeds) < 0:
        raise ConfigError(f"--seeds={text!r}: seeds must be integers >= 0")
    return sorted(seeds)


def finished_steps(run_dir: Path) -> int:
    """The last evaluation step in a run's progress.csv (0 if none)."""
    path = run_dir / "progress.csv"
    if not path.exists():
        return 0
    last = 0
    for line in path.read_text().splitlines()[1:]:
        try:
            last = max(last, int(line.split(",", 1)[0]))
        except ValueError:
            continue
    return last


def divergence_message(run_dir: Path) -> str:
    """The last divergence message of a run's log (DIR/ENV/ALGO/seed-S.log), or "" (none, or
    it was rolled back)."""
    log = run_dir.parent / f"{run_dir.name}.log"
    if not log.exists():
        return ""
    said = re.findall(r"training diverged at step \d+[^\n]*", log.read_text())
    return said[-1] if said and "rolled back" not in said[-1] else ""


def _rolls_back(flags: tuple[str, ...]) -> bool:
    """Whether the train flags end up with --on-divergence rollback (the last one given wins;
    `--on_divergence` is the same flag to `stackrl train`)."""
    choice = None
    for i, flag in enumerate(flags):
        name, eq, value = flag.partition("=")
        if name.replace("_", "-") != "--on-divergence":
            continue
        if eq:
            choice = value
        elif i + 1 < len(flags):
            choice = flags[i + 1]
    return choice == "rollback"


def _diverged_status(run: Run, said: str, log: Path, skipped: bool) -> str:
    """The status of a run that stopped on a divergence, with what would take it on."""
    where = said.split(":", 1)[0].removeprefix("training diverged ")  # "at step N"
    if not checkpoint_path(run.out).exists():
        how = "it has no checkpoint, so rollback has nothing to go back to"
    elif "rolled back" in log.read_text():
        how = "it ran out of rollbacks: a larger --max-rollbacks with --on-divergence rollback"
        how += " after -- goes on from its last checkpoint"
    else:
        how = "add --on-divergence rollback after -- to go on from its last checkpoint"
    first = "skipped, as resuming it would replay the same divergence; " if skipped else ""
    return f"diverged {where} ({first}{how}; or remove {run.out} to run it again)"


def plan(algos, envs, seeds, steps, preset, out: Path, extra=()) -> list[Run]:
    return [
        Run(a, e, s, steps, preset, out / e / a / f"seed-{s}", tuple(extra))
        for e in envs
        for a in algos
        for s in seeds
    ]


IN_USE = "in use by "


def execute(run: Run, wait: bool = False) -> str:
    """Run one training to completion; 'skipped', 'finished', 'diverged (...)',
    'failed (exit N, ...)', or 'in use by ...' where another process holds the run's folder
    (with ``wait``: wait until it lets go, then go on as usual).

    The sweep takes the run folder's lock before it reads or writes anything of the run (its
    folder or its log beside it) and hands it to the trainer, so two sweeps over one folder, or
    a retried Ray task and its first attempt, never run one seed at once."""
    existed = run.out.exists()
    run.out.mkdir(parents=True, exist_ok=True)
    lock = _lock(run, wait)
    if isinstance(lock, str):
        if not existed:
            remove_created_dirs([run.out])
        return lock
    try:
        return _execute_locked(run, lock, existed)
    finally:
        lock.release()
        if not existed and not started(run.out):  # made only to be locked: leave no trace
            remove_created_dirs([run.out])


def _lock(run: Run, wait: bool) -> RunLock | str:
    """The run folder's lock; if another process holds it, its description (``IN_USE``...),
    or with ``wait`` the lock once it is free (polling, so that a stopped sweep stops)."""
    while True:
        try:
            return RunLock.acquire(run.out)
        except RunDirInUse:
            who = IN_USE + describe(holder(run.out))
            if not wait or _stop.received:
                return who
            time.sleep(WAIT_POLL_S)


# Seconds between two tries at a run folder another process holds.
WAIT_POLL_S = 1.0


def _execute_locked(run: Run, lock: RunLock, existed: bool) -> str:
    if finished_steps(run.out) >= run.steps:
        return "skipped"
    log = run.out.parent / f"{run.out.name}.log"  # beside the run: train refuses foreign files
    if log.exists() and not (existed and started(run.out)):
        # The run's folder was removed: it starts again, and its old log is kept aside.
        log.replace(log.with_name(log.name + ".old"))
    said = divergence_message(run.out)  # "" for a removed folder: its log was set aside
    if said:
        can_go_on = checkpoint_path(run.out).exists() and _rolls_back(run.extra)
        if not can_go_on:
            return _diverged_status(run, said, log, skipped=True)
    if _stop.received:
        return "not started (the sweep was stopped)"
    with open(log, "a") as f:
        start = f.tell()  # this attempt's output starts here (the log keeps every attempt)
        proc = subprocess.Popen(
            run.command(),
            stdout=f,
            stderr=subprocess.STDOUT,
            pass_fds=(lock.fd,),  # the trainer adopts the sweep's lock (RunLock.acquire)
            env=lock.child_env(),
        )
        with _stop.lock:
            _stop.live.add(proc)
        try:
            if _stop.received:  # stopped while this one started: pass it on
                proc.send_signal(signal.SIGTERM)
            code = proc.wait()
        except BaseException:  # e.g. a cancelled Ray task: never leave a trainer behind
            proc.send_signal(signal.SIGTERM)
            proc.wait()
            raise
        finally:
            with _stop.lock:
                _stop.live.discard(proc)
    if code == 0:
        return "finished"
    said = divergence_message(run.out)
    if code == 3 and said:
        return _diverged_status(run, said, log, skipped=False)
    if code in (130, 143, -signal.SIGINT, -signal.SIGTERM):
        return _interrupted_status(log, start)
    return f"failed (exit {code}, see {log})"


def _interrupted_status(log: Path, start: int) -> str:
    """What a run stopped by SIGINT/SIGTERM says: the step its checkpoint was saved at (read
    from its output since ``start``; without that line, say only that it resumes)."""
    with open(log, "rb") as f:
        f.seek(max(f.seek(0, 2) - 8192, start))
        tail = f.read().decode(errors="replace")
    found = re.findall(r"stopped by SIG\w+ at step (\d+)", tail)
    if found:
        return f"interrupted at step {found[-1]} (saved there; the next sweep resumes it)"
    return "interrupted (the next sweep resumes it from its last checkpoint)"


class _Stop:
    """The local backend's stop: the first SIGINT or SIGTERM starts no more runs and passes
    SIGTERM to the running ones, which save a checkpoint at their current step and exit."""

    def __init__(self):
        # Taken by the worker threads and the handler; the main thread, where the handler
        # runs, never holds it otherwise, so the handler cannot wait on itself.
        self.lock = threading.Lock()
        self.live: set[subprocess.Popen] = set()
        self.received: list[int] = []

    def handler(self, signum, frame) -> None:
        self.received.append(signum)
        with self.lock:
            procs = list(self.live)
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)


_stop = _Stop()


def execute_all(runs: list[Run], map_fn=map) -> list[str]:
    """Every run: first those no other process holds, then (waiting for each) the ones that
    were in use, which are then skipped if their holder finished them, or taken on."""
    status = list(map_fn(execute, runs))
    busy = [i for i, s in enumerate(status) if s.startswith(IN_USE)]
    waited = map_fn(functools.partial(execute, wait=True), [runs[i] for i in busy])
    for i, s in zip(busy, waited, strict=True):
        status[i] = s if s.startswith(IN_USE) else f"{s} (after waiting: it was {status[i]})"
    return status


def run_local(runs: list[Run], workers: int) -> list[str]:
    with stop_signals(_stop.handler), ThreadPoolExecutor(max_workers=workers) as pool:
        return execute_all(runs, pool.map)


def run_ray(runs: list[Run], address: str | None, num_cpus: int | None = None) -> list[str]:
    """One Ray task per (algo, env) seed group; each runs its seeds one after another."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install 'stackrl[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)

    @ray.remote(num_cpus=1)
    def group_task(group: list[Run]) -> list[str]:
        return execute_all(group)

    groups: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        groups.setdefault((r.env, r.algo), []).append(r)
    futures = {key: group_task.remote(group) for key, group in groups.items()}
    status = {}
    for key, future in futures.items():
        for r, s in zip(groups[key], ray.get(future), strict=True):
            status[r] = s
    return [status[r] for r in runs]


def cmd_sweep(args: list[str]) -> int:
    extra: list[str] = []
    if "--" in args:
        i = args.index("--")
        args, extra = args[:i], args[i + 1 :]
    parser = argparse.ArgumentParser(prog="stackrl sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--algos",
        required=True,
        help="comma-separated, from `stackrl list`; ALGO+field=value overrides a field for "
        "that algorithm (e.g. fsddpg+block_size=4), and names its folder",
    )
    parser.add_argument("--envs", required=True, help="comma-separated environment ids")
    parser.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,2,7")
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument(
        "--preset",
        default="paper",
        choices=["paper", "standard"],
        help="hyper-parameter preset (default: paper, the reproductions' size; "
        "`stackrl train` defaults to standard)",
    )
    parser.add_argument("--backend", default="local", choices=["local", "ray"])
    parser.add_argument("--address", default=None, help="Ray cluster address (ray backend)")
    parser.add_argument("--workers", type=int, default=1, help="parallel runs (local backend)")
    ns = parser.parse_args(args)
    algos = [a for a in ns.algos.split(",") if a]
    if not algos:
        raise ConfigError("--algos: give at least one algorithm (stackrl list)")
    for spec in algos:  # ALGO or ALGO+field=value+...; raises naming what is wrong
        algo, overrides = parse_algo_spec(spec)
        # Each run refuses another family's field, even at its default: say so before any
        # run starts (the rest of its configuration is checked by the run itself).
        preset_cfg = resolve(algo, ns.preset)
        refuse_other_families_fields(preset_cfg, overrides)
        try:
            refuse_other_families_fields(preset_cfg, flag_fields(extra))
        except ConfigError as exc:
            raise ConfigError(
                f"after --: {exc}; to set it for some algorithms of the sweep only, write it "
                "in their specs (e.g. td3+expl_noise=0.2)"
            ) from None
    envs = [e for e in ns.envs.split(",") if e]
    if not envs:
        raise ConfigError("--envs: give at least one environment id")
    if ns.steps < 1 or ns.workers < 1:
        raise ConfigError("--steps and --workers must be integers >= 1")
    runs = plan(algos, envs, parse_seeds(ns.seeds), ns.steps, ns.preset, Path(ns.out), extra)
    global _stop
    _stop = _Stop()  # this sweep's, whichever backend
    if ns.backend == "local":
        results = run_local(runs, ns.workers)
    else:
        results = run_ray(runs, ns.address)
    width = max([16, *(len(r.algo) for r in runs)])
    for r, status in zip(runs, results, strict=True):
        print(f"{r.env:<28} {r.algo:<{width}} seed {r.seed:<4} {status}")
    failed = sum(s.startswith("failed") for s in results)
    diverged = sum(s.startswith("diverged") for s in results)
    stopped = sum(s.startswith(("interrupted", "not started")) for s in results)
    busy = sum(s.startswith(IN_USE) for s in results)
    ok = len(runs) - failed - diverged - stopped - busy
    summary = f"{len(runs)} runs: {ok} ok, {diverged} diverged, {failed} failed"
    if _stop.received:
        name = signal.Signals(_stop.received[0]).name
        print(f"{summary}, {stopped} stopped by {name} (rerun the same command to go on)")
        return 128 + _stop.received[0]
    if stopped:  # signalled from elsewhere, not through the sweep
        summary += f", {stopped} interrupted (rerun the same command to go on)"
    if busy:
        summary += f", {busy} in use by another process"
    print(summary)
    return 1 if failed or diverged or stopped or busy else 0
