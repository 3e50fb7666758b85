"""Fault benchmark (not a test): kill a 50k-step run with SIGKILL at random moments, resume
it each time, and compare its learning curve with an uninterrupted run of the same seed.

    .venv/bin/python benchmarks/fault.py [--kills 20] [--steps 50000] [--env InvertedPendulum-v5]
        [--signal KILL|TERM|INT]

Prints, per evaluation step, the two evaluation returns and whether every logged number
matches; exits 1 if the resumed run's progress.csv is malformed or ends elsewhere. With
--signal TERM or INT (a graceful stop: a checkpoint at the current step) it also prints where
each start stopped and resumed, and exits 1 unless every start resumed where the last one
stopped (nothing replayed) or was stopped before it trained (the default action).
"""

from __future__ import annotations

import argparse
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NUMBERS = ("eval_return_mean", "eval_return_std", "critic_loss", "actor_objective")


def command(out: Path, ns) -> list[str]:
    return [
        sys.executable, "-m", "stackrl.cli", "train", "--algo", ns.algo, "--env", ns.env,
        "--preset", "paper", "--steps", str(ns.steps), "--seed", str(ns.seed),
        "--eval-every", str(ns.eval_every), "--eval-episodes", "5", "--no-progress",
        "--no-tensorboard", "--out", str(out),
    ]  # fmt: skip


def rows(path: Path) -> list[dict[str, str]]:
    lines = path.read_text().strip().split("\n")
    header = lines[0].split(",")
    return [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]


def logged(run: Path) -> int:
    """Rows of the run's progress.csv so far (0 before it has one)."""
    try:
        return max((run / "progress.csv").read_bytes().count(b"\n") - 1, 0)
    except FileNotFoundError:
        return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--eval-every", type=int, default=2_500)
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--algo", default="td3")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rng", type=int, default=0, help="seed of the kill times")
    parser.add_argument("--signal", default="KILL", choices=["KILL", "TERM", "INT"])
    ns = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="stackrl-fault-"))
    t0 = time.perf_counter()
    subprocess.run(command(root / "straight", ns), check=True, capture_output=True)
    straight_s = time.perf_counter() - t0
    rng = random.Random(ns.rng)
    sig = getattr(signal, "SIG" + ns.signal)
    stopped, resumed, early = [], [], 0  # graceful stops' steps; each start's; default action
    kills, starts, t0 = 0, 0, time.perf_counter()
    while True:
        # --resume once the run directory exists (a kill may come before it is created).
        cmd = command(root / "killed", ns) + (["--resume"] if (root / "killed").exists() else [])
        starts += 1
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if kills < ns.kills:
            if sig == signal.SIGKILL:  # anywhere: start-up, training, evaluation, a checkpoint
                time.sleep(rng.uniform(1.0, max(2.0, 1.5 * straight_s / ns.kills)))
            else:  # once it trains (before, the stop comes after its first step)
                before = logged(root / "killed")
                while proc.poll() is None and logged(root / "killed") <= before:
                    time.sleep(0.02)
                time.sleep(rng.uniform(0.0, 1.0))
            if proc.poll() is None:
                proc.send_signal(sig)
                _, err = proc.communicate()
                kills += 1
                said = err.decode()
                resumed += [int(n) for n in re.findall(r"resuming .* at step (\d+)", said)]
                if proc.returncode == 0:  # it reached the end just as the signal came
                    break
                if sig != signal.SIGKILL:
                    found = re.search(r"stopped by SIG\w+ at step (\d+)", said)
                    if found and proc.returncode == 128 + sig:
                        stopped.append(int(found.group(1)))
                    elif proc.returncode == -sig:
                        early += 1  # before the handlers: nothing trained, nothing lost
                    else:
                        print(f"unexpected exit {proc.returncode}:\n{said}", file=sys.stderr)
                        return 1
                continue
        _, err = proc.communicate()
        resumed += [int(n) for n in re.findall(r"resuming .* at step (\d+)", err.decode())]
        if proc.returncode != 0:
            print(err.decode(), file=sys.stderr)
            return 1
        break
    killed_s = time.perf_counter() - t0
    a, b = rows(root / "straight" / "progress.csv"), rows(root / "killed" / "progress.csv")
    steps = [int(r["step"]) for r in b]
    ok = steps == [int(r["step"]) for r in a] and steps[-1] == ns.steps
    print(
        f"{ns.algo} on {ns.env}, {ns.steps} steps, seed {ns.seed}: "
        f"{kills} SIG{ns.signal}s, {starts} starts"
    )
    print(f"resumed at steps {resumed}")
    if sig != signal.SIGKILL:
        print(f"stopped at steps {stopped} ({early} more before training started)")
        # A start ended before training (the default action) leaves the checkpoint as it was.
        chain = resumed == stopped
        print(f"every start resumed where the last stopped: {chain}")
        ok_chain = chain
    else:
        ok_chain = True
    print(
        f"uninterrupted {straight_s:.1f} s; killed and resumed {killed_s:.1f} s (wall, all starts)"
    )
    print(f"{'step':>8} {'uninterrupted':>14} {'resumed':>10} {'all numbers equal':>18}")
    for ra, rb in zip(a, b, strict=False):
        same = all(ra[k] == rb[k] for k in NUMBERS)
        ok &= same
        print(
            f"{ra['step']:>8} {float(ra['eval_return_mean']):>14.1f} "
            f"{float(rb['eval_return_mean']):>10.1f} {str(same):>18}"
        )
    print("identical learning curves" if ok else "DIFFERENT learning curves")
    return 0 if ok and ok_chain else 1


if __name__ == "__main__":
    raise SystemExit(main())
