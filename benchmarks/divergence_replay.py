#!/usr/bin/env python
"""Replay a diverged run from its last checkpoint and name what went non-finite first.

    benchmarks/divergence_replay.py RUN_DIR [--scratch DIR]

``RUN_DIR`` is a run folder of ``stackrl train`` or ``stackrl sweep`` that stopped with
"training diverged" and still has its checkpoint (``checkpoint/state.pkl``; checkpoints are
gitignored, so a committed run has none). The run is copied into ``--scratch`` (a temporary
folder by default; ``RUN_DIR`` itself is never written), resumed there (resuming is exact), and
trained until it diverges again. The diverging update burst is then replayed one gradient step
at a time from the state before it, with the same batches, and the first step that leaves a
non-finite actor or critic parameter is reported with its metrics. For ``--curvature hessian
--solver exact`` (full SDDPG) that step's direction is taken apart: the critic-loss Hessian
(zero rows, its eigenvalues and the damped matrix's condition number, in float64), the dense
solve ``(H + λI)^-1 ∇wJ`` in the run's ``direction_dtype``, ``K1 x`` and ``D``, each with its
count of non-finite entries, from a replica of the exact path compiled on its own, beside the
learner's own jitted direction and a float64 solve. An ill-conditioned float32 solve can give
finite values in one compilation and non-finite ones in another, so the replica's pieces need not
match the learner's. Exit 2 with a message on bad input.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from stackrl.algos.config import Config, ConfigError
from stackrl.core import stackelberg
from stackrl.core.networks import critic_loss_hessian
from stackrl.core.solvers import dense_solve
from stackrl.train.agent import Agent, TrainingDiverged, checkpoint_path


def nonfinite(tree) -> int:
    return sum(int(np.sum(~np.isfinite(np.asarray(x)))) for x in jax.tree_util.tree_leaves(tree))


def resume_to_divergence(run_dir: Path, scratch: Path):
    """Resume a copy of ``run_dir`` in ``scratch`` until it diverges: ``(agent, message,
    state, batches)`` with the state and batches of the diverging burst (message None and
    the rest None if it ran to its end)."""
    try:
        saved = json.loads((run_dir / "config.json").read_text())["config"]
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"{run_dir}/config.json is not a stackrl run's config ({exc})") from None
    if not checkpoint_path(run_dir).exists():
        raise ConfigError(
            f"{run_dir} has no checkpoint ({checkpoint_path(run_dir)}); only a run that still has "
            "its last checkpoint can be replayed (checkpoints are not committed)"
        )
    shutil.copytree(run_dir, scratch, dirs_exist_ok=True)
    cfg = Config.from_dict({**saved, "out": str(scratch), "progress": False})
    agent = Agent(cfg)
    agent.attach(scratch, resume=True)
    start = agent.step
    kept: dict = {}
    sample = agent._sample_burst

    def keep(grad_shape):
        # A copy: the burst donates its input, and on the CPU device_get may share its memory.
        kept["state"] = jax.tree_util.tree_map(lambda x: np.array(x, copy=True), agent.state)
        kept["batches"] = sample(grad_shape)
        return kept["batches"]

    agent._sample_burst = keep
    try:
        agent.learn()
    except TrainingDiverged as exc:
        return agent, start, str(exc), kept["state"], kept["batches"]
    return agent, start, None, None, None


def first_bad_step(agent: Agent, state, batches):
    """The first gradient step of the burst whose result has a non-finite parameter:
    ``(index, state before it, its batch, its metrics, bad actor count, bad critic count)``."""
    step = jax.jit(agent.learner._grad_step)
    state = jax.tree_util.tree_map(jnp.asarray, state)
    for i in range(batches.obs.shape[0]):
        batch = jax.tree_util.tree_map(lambda x, i=i: jnp.asarray(x[i]), batches)
        new, metrics = step(state, batch)
        bad_actor, bad_critic = nonfinite(new.actor), nonfinite(new.critic)
        if bad_actor or bad_critic:
            return i, state, batch, jax.device_get(metrics), bad_actor, bad_critic
        state = new
    return None


def hessian_pieces(agent: Agent, state, batch) -> dict:
    """Full SDDPG's direction at ``state`` taken apart (see the module docstring)."""
    learner, cfg = agent.learner, agent.cfg
    state, (_, ys) = jax.lax.scan(learner._critic_step, state, batch)
    obs, y = batch.obs[-1], ys[-1]
    theta = state.actor
    w = jax.tree_util.tree_map(lambda x: x[0], state.critic)
    theta_flat, unravel_theta = ravel_pytree(theta)
    w_flat, unravel_w = ravel_pytree(w)
    dtype = jnp.float64 if cfg.direction_dtype == "float64" else jnp.float32

    def pieces(theta_flat, w_flat, obs, y):
        def q(t, wf):
            return learner.q(unravel_w(wf), obs, learner.pi(unravel_theta(t), obs))

        grad_theta_j, grad_w_j = jax.grad(lambda t, wf: jnp.mean(q(t, wf)), argnums=(0, 1))(
            theta_flat, w_flat
        )
        hessian = critic_loss_hessian(
            unravel_w(w_flat), obs, learner.pi(unravel_theta(theta_flat), obs), y
        )
        x = dense_solve(hessian + cfg.damping * jnp.eye(w_flat.shape[0], dtype=dtype), grad_w_j)
        grad_w_l = jax.grad(lambda t, wf: jnp.mean((q(t, wf) - y) ** 2), argnums=1)
        k1x = jax.grad(lambda t: jnp.vdot(grad_w_l(t, w_flat), x))(theta_flat)
        return grad_theta_j, grad_w_j, hessian, x, k1x, grad_theta_j + cfg.sign * k1x

    args = [jnp.asarray(a, dtype) for a in (theta_flat, w_flat, obs, y)]
    with jax.enable_x64(dtype == jnp.float64):
        out = jax.device_get(jax.jit(pieces)(*args))
    grad_theta_j, grad_w_j, hessian, x, k1x, d = out
    h64 = np.asarray(hessian, np.float64)
    ev = np.linalg.eigvalsh(h64) if np.isfinite(h64).all() else None
    damped = None if ev is None else np.abs(ev + cfg.damping)
    # The learner's own jitted direction: what training computed (up to the burst's fusion),
    # with its dense solve's result copied out by a callback (which leaves the solve as it is).
    seen = []

    def solve_and_keep(matrix, b):
        x = original_solve(matrix, b)
        jax.debug.callback(lambda v: seen.append(np.array(v)), x)
        return x

    original_solve = stackelberg.dense_solve
    stackelberg.dense_solve = solve_and_keep
    try:
        d_learner, _ = jax.device_get(jax.jit(lambda *a: learner.direction(*a))(theta, w, obs, y))
        jax.effects_barrier()
    finally:
        stackelberg.dense_solve = original_solve
    x_learner = seen[-1] if seen else None
    x64 = None
    if ev is not None:
        g64 = np.asarray(grad_w_j, np.float64)
        x64 = np.linalg.solve(h64 + cfg.damping * np.eye(h64.shape[0]), g64)
    finite_x = np.asarray(x)[np.isfinite(x)]
    return {
        "learner_direction": nonfinite(d_learner),
        "learner_x": None if x_learner is None else nonfinite(x_learner),
        "x64_max": None if x64 is None else float(np.max(np.abs(x64))),
        "x_max": float(np.max(np.abs(finite_x))) if finite_x.size else float("nan"),
        "saturation": float(learner.saturation(theta, obs)),
        "grad_theta_j": (nonfinite(grad_theta_j), float(np.max(np.abs(grad_theta_j)))),
        "grad_w_j": (nonfinite(grad_w_j), float(np.max(np.abs(grad_w_j)))),
        "hessian": (nonfinite(hessian), int(np.sum(~np.any(h64 != 0, axis=1))), h64.shape[0]),
        "eigenvalues": None if ev is None else (float(ev.min()), float(ev.max())),
        "condition": None if ev is None else float(damped.max() / damped.min()),
        "x": nonfinite(x),
        "k1x": (nonfinite(k1x), k1x.size),
        "direction": nonfinite(d),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--scratch", type=Path, default=None)
    args = parser.parse_args(argv)
    scratch = args.scratch or Path(tempfile.mkdtemp(prefix="stackrl-replay-")) / "run"
    try:
        if args.scratch is not None and args.scratch.exists() and any(args.scratch.iterdir()):
            raise ConfigError(f"--scratch={str(args.scratch)!r} exists and is not empty")
        agent, start, message, state, batches = resume_to_divergence(args.run, scratch)
    except ConfigError as exc:
        print(f"divergence_replay: {exc}", file=sys.stderr)
        return 2
    print(f"resumed {args.run} at step {start} in {scratch}")
    if message is None:
        print(f"it did not diverge: it ran to step {agent.step}")
        return 0
    print(message.split("; the last good")[0])
    found = first_bad_step(agent, state, batches)
    if found is None:
        print(
            "replayed one step at a time, the burst stays finite (jit of the whole burst differs)"
        )
        return 0
    i, before, batch, metrics, bad_actor, bad_critic = found
    n_steps = batches.obs.shape[0]
    print(
        f"first non-finite parameters after gradient step {i} of the burst's {n_steps}: "
        f"{bad_actor} actor, {bad_critic} critic entries"
    )
    print("its metrics: " + ", ".join(f"{k} {float(v):.4g}" for k, v in sorted(metrics.items())))
    cfg = agent.cfg
    if cfg.curvature == "hessian" and cfg.solver == "exact":
        p = hessian_pieces(agent, before, batch)
        n, zero, size = p["hessian"]
        print(
            f"actor saturation {p['saturation']:.4f}; ∇θJ: {p['grad_theta_j'][0]} non-finite, "
            f"max abs {p['grad_theta_j'][1]:.3g}; ∇wJ: {p['grad_w_j'][0]} non-finite, max abs "
            f"{p['grad_w_j'][1]:.3g}"
        )
        print(f"Hessian {size}x{size}: {n} non-finite, {zero} zero rows", end="")
        if p["condition"] is not None:
            lo, hi = p["eigenvalues"]
            print(
                f"; eigenvalues {lo:.4g} to {hi:.4g}; condition of H + {cfg.damping:g} I "
                f"{p['condition']:.3g} (float64)"
            )
        else:
            print()
        print(
            f"the learner's direction (jitted alone): {p['learner_direction']} of "
            f"{p['k1x'][1]} entries non-finite; its solve x: {p['learner_x']} of {size}"
        )
        print(
            f"a replica compiled apart: {cfg.direction_dtype} solve x = (H + λI)^-1 ∇wJ "
            f"{p['x']} of {size} non-finite (max abs of the rest {p['x_max']:.3g}); K1 x "
            f"{p['k1x'][0]} non-finite; D {p['direction']} non-finite (an ill-conditioned "
            "solve can differ between compilations)"
        )
        if p["x64_max"] is not None:
            print(f"float64 solve: max abs x {p['x64_max']:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
