"""Fault benchmark (not a test): kill a 50k-step run with SIGKILL at random moments, resume
it each time, and compare its learning curve with an uninterrupted run of the same seed.

    .venv/bin/python benchmarks/fault.py [--kills 20] [--steps 50000] [--env InvertedPendulum-v5]

Prints, per evaluation step, the two evaluation returns and whether every logged number
matches; exits 1 if the resumed run's progress.csv is malformed or ends elsewhere.
"""

from __future__ import annotations

import argparse
import random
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--eval-every", type=int, default=2_500)
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--algo", default="td3")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rng", type=int, default=0, help="seed of the kill times")
    ns = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="stackrl-fault-"))
    t0 = time.perf_counter()
    subprocess.run(command(root / "straight", ns), check=True, capture_output=True)
    straight_s = time.perf_counter() - t0
    rng = random.Random(ns.rng)
    kills, starts, t0 = 0, 0, time.perf_counter()
    while True:
        # --resume once the run directory exists (a kill may come before it is created).
        cmd = command(root / "killed", ns) + (["--resume"] if (root / "killed").exists() else [])
        starts += 1
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if kills < ns.kills:
            time.sleep(rng.uniform(1.0, max(2.0, 1.5 * straight_s / ns.kills)))
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                kills += 1
                continue
        _, err = proc.communicate()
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
        f"{kills} SIGKILLs, {starts} starts"
    )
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
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
