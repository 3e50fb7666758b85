"""Write the reference runs that tests/algos/test_reference_runs.py replays.

    python tests/data/make_reference.py            # rewrite tests/data/reference/
    python tests/data/make_reference.py --format2  # also the format-2 checkpoint (once)

Each reference is a short paper-preset run on InvertedPendulum-v5: its progress and diagnostics
rows (less the wall-clock columns) and its final parameters. The deterministic family's were
first written by the code before the algorithm interface (commit 3f4e1f6), so the test shows
that moving every preset onto the interface changed no number; the SAC family's were written
when it was added. Rewrite them only on purpose, saying why in the commit.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import platform
import shutil
import tempfile
from pathlib import Path

import jax
import numpy as np

import stackrl

HERE = Path(__file__).resolve().parent
# One run per kind of update the trainer has: plain DDPG and TD3, two time scales, the paper's
# follower (Gauss-Newton diagonal, Hessian CG, the listing), the TD follower and the critic
# leader.
PRESETS = (
    "ddpg",
    "td3",
    "ddpg-ttsu",
    "fstd3",
    "sddpg-cg",
    "fsddpg-listing",
    "std3-td",
    "stddpg-zheng-critic-leads",
    # The SAC family, written when it was added (commit after 5564760): from here on they
    # guard its numbers as the others guard the deterministic family's.
    "sac",
    "stsac",
    "stsac-zheng",
)
SETTINGS = dict(
    preset="paper",
    steps=600,
    start_steps=300,
    update_after=100,
    update_every=50,
    eval_every=300,
    eval_episodes=2,
    log_every=100,
    buffer_size=2_000,
    progress=False,
    tensorboard=False,
)
# Wall-clock columns differ from run to run.
CLOCK = ("wall_time", "sps", "update_ms")


# Presets whose update amplifies the last bit of rounding within one burst (CG on an
# indefinite, undamped or barely damped Hessian): on a machine that rounds otherwise their
# first logged rows already differ by 37-55% (measured on an AMD EPYC against the references
# of an earlier machine), so there only the run's shape is compared.
CHAOTIC = ("sddpg-cg", "stddpg-zheng-critic-leads", "stsac-zheng")


def machine_fingerprint() -> str:
    """A hash of what the replays' numbers depend on besides the code: the versions of JAX,
    NumPy, MuJoCo and Gymnasium, and the bits a fixed float32 program gives on this machine:
    ReLU layers at both of the presets' sizes with their outputs and raw gradients, tanh,
    exp and log, and a linear solve, jitted as the learners' updates are, and NumPy's float32
    matmul and tanh (the actor that acts between bursts). Two machines with one hash round
    those alike, so the reference runs replay on them bit for bit; another hash means
    another rounding (or other versions)."""
    import jax.numpy as jnp

    def program(key):
        outs = []
        for batch, width in ((100, 16), (256, 256)):
            keys = jax.random.split(key, 5)
            x = jax.random.normal(keys[0], (batch, 23))
            y = jax.random.normal(keys[1], (batch,))
            p = [
                jax.random.normal(k, shape) / jnp.sqrt(shape[0])
                for k, shape in zip(
                    keys[2:], [(23, width), (width, width), (width, 1)], strict=True
                )
            ]

            def forward(p, x=x):
                return (jax.nn.relu(jax.nn.relu(x @ p[0]) @ p[1]) @ p[2])[:, 0]

            def loss(p, y=y):
                return jnp.mean((forward(p) - y) ** 2)

            def step(_, p, loss=loss):
                return [w - 1e-2 * g for w, g in zip(p, jax.grad(loss)(p), strict=True)]

            q = forward(p)
            outs += [q, jnp.tanh(q), jnp.exp(-jnp.abs(q)), jnp.log1p(q * q)]
            outs += [g.reshape(-1) for g in jax.grad(loss)(p)]
            outs += [w.reshape(-1) for w in jax.lax.fori_loop(0, 10, step, p)]
            a = x.T @ x / batch + 1e-2 * jnp.eye(23)
            outs.append(jnp.linalg.solve(a, x.T @ y))
        return jnp.concatenate(outs)

    bits = np.asarray(jax.jit(program)(jax.random.PRNGKey(0)), np.float32).tobytes()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(100, 23)).astype(np.float32)
    w = (rng.normal(size=(23, 16)) / np.sqrt(23)).astype(np.float32)
    bits += np.tanh(x @ w).tobytes()
    from importlib import metadata

    versions = [metadata.version(n) for n in ("jax", "jaxlib", "numpy", "mujoco", "gymnasium")]
    return hashlib.sha256(bits + " ".join(versions).encode()).hexdigest()[:16]


def cpu_name() -> str:
    """The CPU's model name (for the reader of a failure message), else its architecture."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in CLOCK} for r in csv.DictReader(f)]


def run(algo: str, out: Path, **extra) -> stackrl.Agent:
    agent = stackrl.make(algo, env="InvertedPendulum-v5", seed=0, **{**SETTINGS, **extra})
    agent.attach(out)
    agent.learn()
    agent.close()
    return agent


def params(agent) -> dict[str, np.ndarray]:
    """The final actor and critic parameters, flattened by path."""
    state = agent.state
    trees = {"actor": state.actor, "critic": state.critic}
    out = {}
    for name, tree in trees.items():
        flat, _ = jax.tree_util.tree_flatten_with_path(tree)
        for path, leaf in flat:
            out[name + jax.tree_util.keystr(path)] = np.asarray(leaf)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--format2", action="store_true")
    args = parser.parse_args()
    target = HERE / "reference"
    target.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for algo in PRESETS:
            out = Path(tmp) / algo
            agent = run(algo, out)
            data = {
                "algo": algo,
                "settings": SETTINGS,
                "machine": machine_fingerprint(),
                "cpu": cpu_name(),
                "progress": rows(out / "progress.csv"),
                "diagnostics": rows(out / "diagnostics.csv"),
            }
            (target / f"{algo}.json").write_text(json.dumps(data, indent=1) + "\n")
            np.savez(target / f"{algo}.npz", **params(agent))
            print(algo, data["progress"][-1]["eval_return_mean"])
        if args.format2:
            # A real checkpoint of format 2 (pickled TrainState), to show it still loads.
            out = Path(tmp) / "format2"
            run("td3", out, buffer_size=1_000)
            dest = HERE / "format2-td3"
            shutil.rmtree(dest, ignore_errors=True)
            dest.mkdir()
            shutil.copy(out / "checkpoint" / "state.pkl", dest / "state.pkl")
            shutil.copy(out / "config.json", dest / "config.json")


if __name__ == "__main__":
    main()
