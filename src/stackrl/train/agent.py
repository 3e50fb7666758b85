"""The training loop (collect, update, evaluate, log, checkpoint) behind an SB3-shaped API.

agent = stackrl.make("td3", env="HalfCheetah-v5", seed=0, preset="paper")
agent.learn(100_000)
agent.save("td3.npz"); agent = stackrl.load("td3.npz")
action = agent.act(obs)

The loop exists once, for every algorithm family: it sees a family only through the learner
interface (:mod:`stackrl.algos.base`). The checkpoint format is :mod:`stackrl.train.checkpoint`,
the run logs :mod:`stackrl.train.logs`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import functools
import json
import math
import platform
import signal
import subprocess
import sys
import threading
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import numpy as np

from stackrl.algos.base import Batch, Learner
from stackrl.algos.config import Config, ConfigError, resolve, validate
from stackrl.train import checkpoint, envs
from stackrl.train.buffer import ReplayBuffer
from stackrl.train.checkpoint import checkpoint_path
from stackrl.train.files import atomic_write_bytes, keep_first_lines, stale_temporaries
from stackrl.train.lock import LOCK_NAME, RunLock, remove_created_dirs
from stackrl.train.logs import RunLogs, RunningMeans

__all__ = ["Agent", "TrainingDiverged", "TrainingInterrupted", "checkpoint_path", "load", "make"]


class TrainingDiverged(RuntimeError):
    """A loss, direction or parameter became NaN or Inf."""


class CheckpointWriteError(OSError):
    """Writing a checkpoint failed (a full disk, a permission taken away; ``errno`` is the
    cause's); the one before it is left as it was, since a checkpoint is replaced only by a
    complete new one."""


class TrainingInterrupted(RuntimeError):
    """``learn()`` stopped early at ``step`` because ``request_stop(reason)`` was called (the
    command line calls it on SIGINT and SIGTERM); ``checkpoint`` is where the run was saved at
    that step (None without a run directory), so ``--resume`` loses nothing."""

    def __init__(self, step: int, reason: str, checkpoint: Path | None):
        self.step, self.reason, self.checkpoint = step, reason, checkpoint
        where = f"stopped by {reason} at step {step}"
        if checkpoint is None:
            super().__init__(where + " (no run directory, so nothing was saved)")
        else:
            super().__init__(f"{where}; saved {checkpoint}; rerun with --resume to continue")


@contextlib.contextmanager
def stop_signals(handler):
    """While inside, SIGINT and SIGTERM call ``handler(signum, frame)``; the handlers before
    are put back on the way out. One ignored when the process started (SIGINT for a background
    job) stays ignored, and off the main thread, where handlers cannot be set, nothing changes.
    (``stackrl train`` and a local ``stackrl sweep`` stop on these signals through it.)"""
    before = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous = signal.getsignal(sig)
            if previous is not signal.SIG_IGN:
                before[sig] = previous
                signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, previous in before.items():
            signal.signal(sig, previous)


def package_versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in ("stackrl", "jax", "jaxlib", "flax", "optax", "numpy", "gymnasium", "mujoco"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    out.update(code_commit())
    return out


@functools.cache
def code_commit() -> dict[str, str]:
    """The git commit of the stackrl source that runs, and whether its tree was clean
    (``commit`` and ``tree``: "clean" or "modified"); empty where the source is not in a git
    checkout or git is missing (an installed wheel)."""
    src = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        done = subprocess.run(
            ["git", "-C", str(src), *args], capture_output=True, text=True, timeout=10
        )
        if done.returncode:
            raise OSError(done.stderr.strip())
        return done.stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"commit": commit, "tree": "modified" if dirty else "clean"}


class ObsNormalizer:
    """Running mean and variance of observations (Chan et al.'s parallel update); ``__call__``
    standardises and clips to ±10. Disabled, it is the identity."""

    def __init__(self, dim: int, enabled: bool):
        self.enabled = enabled
        self.mean = np.zeros(dim, np.float64)
        self.var = np.ones(dim, np.float64)
        self.count = 1e-4

    def update(self, obs: np.ndarray) -> None:
        if not self.enabled:
            return
        x = np.asarray(obs, np.float64).reshape(-1, self.mean.shape[0])
        n, mean, var = x.shape[0], x.mean(0), x.var(0)
        delta, total = mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if not self.enabled:
            return obs
        z = (np.asarray(obs, np.float64) - self.mean) / np.sqrt(self.var + 1e-8)
        return np.clip(z, -10.0, 10.0).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        if state is not None:
            self.mean, self.var, self.count = state["mean"], state["var"], state["count"]


class Agent:
    """An agent of any algorithm preset, with its environments and buffer."""

    def __init__(self, cfg: Config, env=None, eval_env=None):
        validate(cfg)
        self.cfg = cfg
        self.env = env if env is not None else envs.make_env(cfg.env, cfg.env_kwargs)
        if eval_env is None and env is None:
            eval_env = envs.make_env(cfg.env, cfg.env_kwargs)
        self.eval_env = eval_env  # None: evaluate on the training env (an Env instance given)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.learner = self._build_learner()
        self.state = self.learner.init(jax.random.PRNGKey(cfg.seed))
        self.buffer = ReplayBuffer(self.obs_dim, self.learner.act_dim, cfg.buffer_size)
        self.rng = np.random.default_rng(cfg.seed)
        self.obs_norm = ObsNormalizer(self.obs_dim, cfg.normalize_obs)
        self.step = 0
        self.episodes = 0
        self.eval_index = 0
        self.wall_time = 0.0
        self.obs: np.ndarray | None = None
        self.episode_return = 0.0
        self.episode_length = 0
        self._returns_since_eval: list[float] = []
        self._acc_log, self._acc_eval = RunningMeans(), RunningMeans()
        self._update_ms = RunningMeans()
        self.out: Path | None = None
        self._lock: RunLock | None = None  # held from attach() to close()
        self._logs: RunLogs | None = None
        self.last_eval: tuple[float, float] | None = None
        self.rollbacks = 0
        self._checkpoint_rollbacks = 0  # the rollbacks the resumed checkpoint had seen
        self.stop_reason: str | None = None  # set by request_stop(), cleared when honoured
        self._refresh_policy()

    def _build_learner(self) -> Learner:
        space = self.env.action_space
        return self.cfg.family.learner(self.cfg, self.obs_dim, space.low, space.high)

    # -- acting ------------------------------------------------------------------------
    def _refresh_policy(self) -> None:
        self._policy = self.learner.policy(self.state)

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action for one observation (or a batch); explores (the family's way: Gaussian noise
        on a deterministic actor, a sample of a stochastic one) unless deterministic."""
        obs2d = self.obs_norm(np.asarray(obs, np.float32).reshape(-1, self.obs_dim))
        a = self._policy(obs2d, None if deterministic else self.rng)
        return a[0] if np.ndim(obs) == 1 else a

    def evaluate(self, episodes: int | None = None, seed: int | None = None) -> tuple[float, float]:
        """Mean and std of the deterministic return over ``episodes`` episodes."""
        env = self.eval_env if self.eval_env is not None else self.env
        episodes = self.cfg.eval_episodes if episodes is None else episodes
        if episodes < 1:
            raise ConfigError(f"episodes={episodes}: must be an integer >= 1")
        if seed is None:  # distinct for every (run seed, evaluation): no overlap across seeds
            seeds = np.random.SeedSequence([self.cfg.seed, 10_000, self.eval_index])
            seeds = [int(x) for x in seeds.generate_state(episodes)]
        else:
            seeds = [seed + ep for ep in range(episodes)]
        returns = [run_episode(env, self.act, s) for s in seeds]
        if env is self.env:  # the training episode was interrupted; start a fresh one
            self.obs = None
        return float(np.mean(returns)), float(np.std(returns))

    # -- run directory ------------------------------------------------------------------
    def attach(self, out: str | Path, resume: bool = False) -> None:
        """Log and checkpoint into ``out``; with ``resume`` continue from its checkpoint."""
        out = Path(out)
        if self.cfg.track:
            try:
                import wandb  # noqa: F401
            except ImportError:
                raise ConfigError(
                    "--track needs Weights & Biases: pip install 'stackrl[track]' "
                    "(or leave --track off; nothing else needs it)"
                ) from None
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out={str(out)!r} is a file; a run directory is required")
        if self._lock is not None:
            raise ConfigError(f"this agent is already attached to {self._lock.run_dir}")
        created = [d for d in (out, *out.parents) if not d.exists()]
        lock_file_was_there = (out / LOCK_NAME).exists()
        try:
            out.mkdir(parents=True, exist_ok=True)
            lock = RunLock.acquire(out)  # RunDirInUse if another process writes there
        except OSError as exc:
            remove_created_dirs(created)
            raise ConfigError(f"--out={str(out)!r} cannot be written: {exc.strerror}") from None
        try:
            self._attach_locked(out, resume, existed=out not in created)
        except BaseException:
            if not lock_file_was_there:  # a refused attach leaves the directory as it was
                (out / LOCK_NAME).unlink(missing_ok=True)
            lock.release()
            remove_created_dirs(created)
            raise
        self._lock = lock

    def _attach_locked(self, out: Path, resume: bool, existed: bool) -> None:
        ckpt = checkpoint_path(out)
        ours = {"config.json", "progress.csv", "diagnostics.csv", "tb", "checkpoint", LOCK_NAME}
        # A kill during an atomic write leaves its temporary file: not the run's data.
        stale = [
            *stale_temporaries(
                out, {"config.json", "progress.csv", "diagnostics.csv", "wandb_id.txt"}
            ),
            *stale_temporaries(out / "checkpoint", {checkpoint.FILE}),
        ]
        present = {p.name for p in out.iterdir()} - {p.name for p in stale}
        killed_early = existed and present <= ours
        if resume and not ckpt.exists() and killed_early:
            # Killed before its first checkpoint: nothing was saved, so it starts again.
            print(f"stackrl: {out} has no checkpoint yet; starting it from step 0", file=sys.stderr)
            resume = False
            for name in ("progress.csv", "diagnostics.csv"):
                if (out / name).exists():
                    (out / name).unlink()
        elif resume:
            if not ckpt.exists():
                raise ConfigError(f"--resume: no checkpoint at {ckpt}")
            self._load_checkpoint(ckpt)
            print(f"stackrl: resuming {out} at step {self.step}", file=sys.stderr)
        elif present - {LOCK_NAME}:
            raise ConfigError(
                f"--out={str(out)!r} already exists and is not empty; pass --resume to continue "
                "it or choose another directory (nothing was overwritten)"
            )
        try:  # the directory exists (attach made it to lock it): can it be written?
            probe = out / ".stackrl-write-test"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise ConfigError(f"--out={str(out)!r} cannot be written: {exc.strerror}") from None
        for path in stale:  # under the run lock, so no other writer's
            path.unlink(missing_ok=True)
        if resume:  # a rollback after the checkpoint is replayed, and logged again, from it
            keep_first_lines(out / "divergence.log", self._checkpoint_rollbacks)
        self.out = out
        self._write_config()
        self._logs = RunLogs(out, self.learner.metrics, self.cfg, self.step if resume else None)

    def _write_config(self) -> None:
        config = {"config": self.cfg.to_dict(), "versions": package_versions()}
        data = (json.dumps(config, indent=2) + "\n").encode()
        atomic_write_bytes(self.out / "config.json", data)

    def close(self) -> None:
        """Close the logs and release the run directory's lock (``attach``); a process that
        exits releases it too."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if self._logs is not None:
            self._logs.close()
            self._logs = None

    def _scalar(self, tag: str, value: float) -> None:
        if self._logs is not None:
            self._logs.scalar(tag, value, self.step)

    # -- training -----------------------------------------------------------------------
    def request_stop(self, reason: str = "request_stop()") -> None:
        """Ask ``learn()`` to stop once the current environment step is done: it saves a
        checkpoint there (with a run directory) and raises ``TrainingInterrupted``. Only sets
        a flag, so it is safe to call from a signal handler or another thread. Until the stop
        is honoured, later calls change nothing (the first reason is the one reported)."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def learn(self, steps: int | None = None, *, evaluate_at_end: bool = True) -> Agent:
        """Train for ``steps`` more environment steps (default: up to ``cfg.steps`` in all).

        Evaluates every ``cfg.eval_every`` steps and, with ``evaluate_at_end``, when the call
        ends (timing benchmarks turn that off)."""
        cfg = self.cfg
        target = self.step + steps if steps is not None else cfg.steps
        if target <= self.step:
            return self
        env, learner = self.env, self.learner
        low, high = learner.low, learner.high
        grad_shape = (cfg.update_every, cfg.critic_updates, cfg.batch_size)
        start_wall, start_step = time.perf_counter(), self.step
        wall_offset = self.wall_time
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=target, initial=self.step, unit="step", dynamic_ncols=True)
        try:
            while self.step < target:
                if self.obs is None:
                    seed = cfg.seed if self.episodes == 0 else None
                    self.obs, _ = env.reset(seed=seed)
                    self.obs_norm.update(self.obs)
                    self.episode_return, self.episode_length = 0.0, 0
                if self.step < cfg.start_steps:
                    action = self.rng.uniform(low, high).astype(np.float32)
                else:
                    action = self.act(self.obs, deterministic=False).astype(np.float32)
                next_obs, reward, term, trunc, _ = env.step(action)
                self.obs_norm.update(next_obs)
                self.buffer.add(self.obs, action, reward, next_obs, term)
                self.episode_return += float(reward)
                self.episode_length += 1
                self.step += 1
                if term or trunc:
                    self.episodes += 1
                    self._returns_since_eval.append(self.episode_return)
                    self._scalar("charts/episode_return", self.episode_return)
                    self.obs = None
                else:
                    self.obs = next_obs

                if self.step >= cfg.update_after and self.step % cfg.update_every == 0:
                    if self._update(grad_shape):  # rolled back to the last checkpoint
                        continue
                if self.step % cfg.log_every == 0:
                    self._log_diagnostics()
                if bar is not None and self.step % 100 == 0:
                    bar.update(self.step - bar.n)
                at_end = evaluate_at_end and self.step == target
                if self.step % cfg.eval_every == 0 or at_end:
                    elapsed = time.perf_counter() - start_wall
                    self.wall_time = wall_offset + elapsed
                    sps = (self.step - start_step) / max(elapsed, 1e-9)
                    self._evaluate_and_log(sps)
                    if bar is not None:
                        bar.set_postfix(sps=f"{sps:.0f}", eval=f"{self.last_eval[0]:.1f}")
                every = cfg.checkpoint_every or cfg.eval_every
                stop = self.stop_reason
                if self.out is not None and (
                    stop is not None or self.step % every == 0 or self.step == target
                ):
                    self.wall_time = wall_offset + time.perf_counter() - start_wall
                    self.save_checkpoint()
                if stop is not None:
                    self.stop_reason = None
                    if self.step < target:  # at the target the run is simply done
                        saved = None if self.out is None else checkpoint_path(self.out)
                        raise TrainingInterrupted(self.step, stop, saved)
        finally:
            if bar is not None:
                bar.update(self.step - bar.n)
                bar.close()
            self.wall_time = wall_offset + time.perf_counter() - start_wall
        return self

    def _update(self, grad_shape: tuple[int, int, int]) -> bool:
        """One update burst; True if it diverged and the run was rolled back."""
        batches = self._sample_burst(grad_shape)
        t0 = time.perf_counter()
        self.state, metrics = self.learner.burst(self.state, batches)
        metrics = jax.device_get(metrics)
        elapsed_ms = (time.perf_counter() - t0) * 1e3
        summary = self.learner.summarize(metrics)  # {name: (mean, weight)}
        checked = self.learner.checked_metrics
        problem = _divergence(summary, checked, bool(metrics["params_finite"]))
        if problem is not None:
            self._diverged(problem)
            return True
        for acc in (self._acc_log, self._acc_eval):
            acc.add_weighted(summary)
        self._update_ms.add({"update_ms": elapsed_ms / grad_shape[0]}, weight=grad_shape[0])
        self._refresh_policy()
        return False

    def _sample_burst(self, grad_shape: tuple[int, int, int]) -> Batch:
        """The next burst's batches, ``(G, C, B, ...)``, as the learner sees them."""
        batches = self.buffer.sample(self.rng, grad_shape, self.learner.noise_dim)
        if self.obs_norm.enabled:  # the buffer keeps raw observations
            norm = self.obs_norm
            batches = batches._replace(obs=norm(batches.obs), next_obs=norm(batches.next_obs))
        return batches

    def _diverged(self, problem: str) -> None:
        """Stop, or roll back to the last checkpoint with a smaller step / more damping."""
        where = f"training diverged at step {self.step}: {problem}"
        ckpt = None if self.out is None else checkpoint_path(self.out)
        if self.cfg.on_divergence != "rollback" or self.rollbacks >= self.cfg.max_rollbacks:
            kept = ""
            if ckpt and ckpt.exists():
                kept = f"; the last good checkpoint is {ckpt}"
                if self.cfg.on_divergence != "rollback":
                    kept += (
                        " (--resume --on-divergence rollback goes on from it with a halved "
                        + self.cfg.family.rollback_lr(self.cfg).removesuffix("_lr")
                        + " step size"
                        + (" and 10x the damping)" if self.cfg.is_stackelberg else ")")
                    )
            raise TrainingDiverged(where + kept)
        if ckpt is None or not ckpt.exists():
            raise TrainingDiverged(where + "; no checkpoint to roll back to")
        old = self.cfg
        lr = old.family.rollback_lr(old)
        changes = {lr: getattr(old, lr) / 2}
        if old.is_stackelberg:
            changes["damping"] = max(old.damping * 10, 1e-8)
        self.cfg = dataclasses.replace(old, **changes)
        self.learner = self._build_learner()
        self._load_checkpoint(ckpt, check_config=False)
        if self._logs is not None:  # rows written after the checkpoint are replayed
            self._logs.repair(self.step)
        self.rollbacks += 1
        said = ", ".join(f"{k} {getattr(old, k):g} -> {v:g}" for k, v in changes.items())
        message = f"stackrl: {where}; rolled back to step {self.step} with {said}"
        print(message, file=sys.stderr)
        if self.out is not None:
            with open(self.out / "divergence.log", "a") as f:
                f.write(message + "\n")
            self._write_config()

    def _log_diagnostics(self) -> None:
        acc = self._acc_log
        if not acc.counts:
            return
        row = {"step": self.step, "actor_updates": acc.counts.get("actor_updates", 0)}
        row.update({k: acc.mean(k) for k in self.learner.metrics})
        row["update_ms"] = self._update_ms.mean("update_ms")
        if self._logs is not None:
            self._logs.diagnostics_row(row)
        self._acc_log, self._update_ms = RunningMeans(), RunningMeans()

    def _evaluate_and_log(self, sps: float) -> None:
        mean, std = self.evaluate()
        self.eval_index += 1
        self.last_eval = (mean, std)
        returns = self._returns_since_eval
        row = {
            "step": self.step,
            "wall_time": self.wall_time,
            "sps": sps,
            "eval_return_mean": mean,
            "eval_return_std": std,
            "train_episode_return": float(np.mean(returns)) if returns else float("nan"),
            **{k: self._acc_eval.mean(k) for k in self.learner.metrics},
        }
        if self._logs is not None:
            self._logs.progress_row(row)
        self._returns_since_eval = []
        self._acc_eval = RunningMeans()

    # -- persistence --------------------------------------------------------------------
    def _snapshot(self, include_buffer: bool) -> dict[str, Any]:
        snap = {
            "format": checkpoint.FORMAT,
            "family": self.cfg.family.name,
            "config": self.cfg.to_dict(),
            "state": checkpoint.state_dict(self.state),
            "obs_norm": self.obs_norm.state_dict(),
        }
        if include_buffer:
            snap.update(
                buffer=self.buffer.state_dict(),
                rng=self.rng.bit_generator.state,
                env=envs.snapshot(self.env) if self.obs is not None else None,
                env_rng=envs.rng_state(self.env),
                last_eval=self.last_eval,
                obs=self.obs,
                loop=dict(
                    step=self.step,
                    episodes=self.episodes,
                    eval_index=self.eval_index,
                    wall_time=self.wall_time,
                    episode_return=self.episode_return,
                    episode_length=self.episode_length,
                    returns_since_eval=list(self._returns_since_eval),
                    rollbacks=self.rollbacks,
                    acc=[a.state_dict() for a in (self._acc_log, self._acc_eval, self._update_ms)],
                ),
            )
        return snap

    def save_checkpoint(self) -> None:
        """Everything needed to resume, written atomically to ``out/checkpoint/state.npz``
        (:mod:`stackrl.train.checkpoint`)."""
        if self.out is None:
            raise ConfigError("save_checkpoint: the agent has no run directory (attach one)")
        path = checkpoint.write_path(self.out)
        try:
            checkpoint.write(path, self._snapshot(include_buffer=True))
        except OSError as exc:
            full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
            error = CheckpointWriteError(
                f"writing the checkpoint of step {self.step} to {path} failed: "
                f"{exc.strerror or exc}; the previous checkpoint is left as it was "
                f"({'free the space' if full else 'fix that'}, then --resume continues from it)"
            )
            error.errno = exc.errno
            raise error from exc

    def save(self, path: str | Path, include_buffer: bool = False) -> None:
        """Save configuration and parameters (and, optionally, the replay buffer and loop) to
        ``path``, in the checkpoint format (a ``.npz`` file whatever the name)."""
        checkpoint.write(Path(path), self._snapshot(include_buffer))

    def _restore_state(self, snap: dict[str, Any]) -> None:
        family = snap.get("family", "deterministic")
        if family != self.cfg.family.name:
            raise ConfigError(
                f"the checkpoint holds a {family} agent; {self.cfg.algo} is of the "
                f"{self.cfg.family.name} family"
            )
        self.state = checkpoint.load_state(self.learner.init(jax.random.PRNGKey(0)), snap["state"])
        self.obs_norm.load_state_dict(snap.get("obs_norm"))
        self._refresh_policy()

    def _load_checkpoint(self, path: Path, check_config: bool = True) -> None:
        snap = checkpoint.read(path)
        saved, given = snap["config"], self.cfg.to_dict()
        if not check_config:
            saved = given
        # What happens at a divergence may change on resume: the run up to one is the same.
        ignore = {"resume", "progress", "steps", "out", "tensorboard"}
        ignore |= {"on_divergence", "max_rollbacks"}
        rolled_back = snap.get("loop", {}).get("rollbacks", 0)
        if rolled_back and check_config:
            # A rollback changed these on purpose; the checkpoint's values win.
            saved_cfg = Config.from_dict(saved)
            changed = (saved_cfg.family.rollback_lr(saved_cfg), "damping")
            ignore |= set(changed)
            self.cfg = dataclasses.replace(self.cfg, **{k: saved[k] for k in changed if k in saved})
            self.learner = self._build_learner()
        # A field newer than the checkpoint was its default when the checkpoint was written.
        defaults = {f.name: f.default for f in dataclasses.fields(Config)}
        saved = {**{k: defaults[k] for k in given if k not in saved}, **saved}
        # The file keeps tuples (layer sizes) as lists.
        saved = {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}
        diff = {
            k: (saved[k], given.get(k))
            for k in saved
            if k not in ignore and saved[k] != given.get(k)
        }
        if diff:
            raise ConfigError(
                f"--resume: the configuration differs from the checkpoint's: {diff} (saved, given)"
            )
        self._restore_state(snap)
        self.buffer.load_state_dict(snap["buffer"])
        self.rng.bit_generator.state = snap["rng"]
        loop = snap["loop"]
        self.step, self.episodes = loop["step"], loop["episodes"]
        self.eval_index, self.wall_time = loop["eval_index"], loop["wall_time"]
        self._returns_since_eval = list(loop["returns_since_eval"])
        self._checkpoint_rollbacks = loop.get("rollbacks", 0)
        self.rollbacks = max(self.rollbacks, self._checkpoint_rollbacks)
        self._acc_log, self._acc_eval, self._update_ms = (
            RunningMeans.from_state_dict(a) for a in loop["acc"]
        )
        self.obs = None
        self.last_eval = snap.get("last_eval")
        if snap["obs"] is None:
            # Between episodes: the next reset draws from the env's RNG, saved as it was.
            self.env.reset(seed=self.cfg.seed)
            envs.set_rng_state(self.env, snap.get("env_rng"))
        else:
            why = f"{self.cfg.env} has no state snapshot"
            if snap["env"] is not None:
                self.env.reset(seed=self.cfg.seed)
                try:
                    note = envs.restore(self.env, snap["env"])
                except envs.SnapshotUnreadable as err:
                    why = f"the checkpoint's simulator state is unreadable ({err})"
                else:
                    if note is not None:
                        print(f"stackrl: resuming at step {self.step}: {note}", file=sys.stderr)
                    self.obs = snap["obs"]
                    self.episode_return = loop["episode_return"]
                    self.episode_length = loop["episode_length"]
            if self.obs is None:
                # No snapshot to put back: the interrupted episode is restarted.
                print(
                    f"stackrl: resuming at step {self.step}: {why}, so the interrupted "
                    "training episode restarts",
                    file=sys.stderr,
                )
                self.env.reset(seed=self.cfg.seed + self.step)


def run_episode(env, act, seed: int, frames: list | None = None) -> float:
    """One episode with ``act(obs)`` from ``reset(seed=seed)``; its return. With ``frames``,
    every rendered frame (after the reset and after each step) is appended to it."""
    obs, _ = env.reset(seed=seed)
    if frames is not None:
        frames.append(env.render())
    total, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(act(obs))
        if frames is not None:
            frames.append(env.render())
        total += float(r)
        done = term or trunc
    return total


def _divergence(
    summary: dict[str, tuple[float, int]], checked: tuple[str, ...], params_finite: bool
) -> str | None:
    """Name what is non-finite after a burst, or None: the parameters first, then each of the
    burst's ``checked`` metrics that is (among those with updates behind them). The metrics are
    means over the burst's updates, so once one update leaves a NaN every later one is NaN too,
    and the list cannot say what went first: ``benchmarks/divergence_replay.py`` replays the
    burst a step at a time for that."""
    labels = {"d_norm": "the actor direction |D|", "dpg_norm": "the plain actor gradient ∇θJ"}
    bad = [
        f"{labels.get(name, name)} is {summary[name][0]}"
        for name in checked
        if summary[name][1] and not math.isfinite(summary[name][0])
    ]
    if not params_finite:
        return "a parameter of the actor or critic is NaN or Inf" + (
            f" ({', '.join(bad)})" if bad else ""
        )
    return ", ".join(bad) or None


def make(algo: str, env: Any = "InvertedPendulum-v5", seed: int = 0, **overrides: Any) -> Agent:
    """Build an agent: ``make("fstd3", env="HalfCheetah-v5", seed=0, preset="paper")``.

    ``env`` is a registered id or ``module:ClassOrFactory`` string, a ``gymnasium.Env``
    instance (also used for evaluation), or a factory called once for training and once for
    evaluation; ``overrides`` are any :class:`Config` fields.
    """
    preset = overrides.pop("preset", "standard")
    if isinstance(env, str):
        cfg = resolve(algo, preset, env=env, seed=seed, **overrides)
        return Agent(cfg)
    if callable(env) and not isinstance(env, gym.Env):  # a factory: one env each
        train_env, eval_env = env(), env()
    else:  # an instance: evaluated on itself
        train_env, eval_env = env, None
    name = getattr(getattr(train_env, "spec", None), "id", None) or "custom"
    cfg = resolve(algo, preset, env=name, seed=seed, **overrides)
    return Agent(
        cfg,
        env=envs.prepare(train_env, name),
        eval_env=None if eval_env is None else envs.prepare(eval_env, name),
    )


def load(path: str | Path, env: Any = None) -> Agent:
    """Load an agent saved with :meth:`Agent.save`, a checkpoint file, or a run directory."""
    path = Path(path)
    if path.is_dir():
        path = checkpoint_path(path)
    snap = checkpoint.read(path)
    cfg = Config.from_dict(snap["config"])
    agent = Agent(cfg, env=None if env is None else envs.prepare(env, cfg.env))
    agent._restore_state(snap)
    return agent
