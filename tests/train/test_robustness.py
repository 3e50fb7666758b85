"""Divergence guards: a NaN stops the run with a message, or rolls back."""

from __future__ import annotations

import json

import numpy as np
import pytest

import stackrl
from stackrl.train.agent import TrainingDiverged
from tests.train.helpers import assert_same_state, fast_agent, read_rows


def poison_next_bursts(agent, count):
    """Test hook: the next ``count`` update bursts draw batches with NaN rewards (the buffer
    object survives a rollback, so the hook does too)."""
    real = agent.buffer.sample
    left = [count]

    def sample(rng, shape, noise_dim=0):
        batch = real(rng, shape, noise_dim)
        if left[0] > 0:
            left[0] -= 1
            batch = batch._replace(rew=np.full_like(batch.rew, np.nan))
        return batch

    agent.buffer.sample = sample


def test_nan_stops_with_step_and_quantity_and_keeps_last_checkpoint(tmp_path):
    agent = fast_agent(seed=0)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    good = agent.act(np.zeros(agent.obs_dim, np.float32))
    poison_next_bursts(agent, 1)
    with pytest.raises(TrainingDiverged, match=r"step 2050: .*(NaN|nan)"):
        agent.learn(1000)
    loaded = stackrl.load(tmp_path / "run")
    np.testing.assert_array_equal(loaded.act(np.zeros(agent.obs_dim, np.float32)), good)


def test_rollback_restores_checkpoint_lowers_step_size_and_goes_on(tmp_path):
    agent = fast_agent("fstd3", seed=0, on_divergence="rollback", steps=3000)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    lr, damping = agent.cfg.actor_lr, agent.cfg.damping
    poison_next_bursts(agent, 1)
    agent.learn()
    assert agent.step == 3000 and agent.rollbacks == 1
    assert agent.cfg.actor_lr == lr / 2 and agent.cfg.damping == damping * 10
    # ... and the learner was rebuilt with them (its Adam and direction read its own config).
    assert agent.learner.cfg.actor_lr == lr / 2 and agent.learner.cfg.damping == damping * 10
    for name in ("progress.csv", "diagnostics.csv"):  # replayed rows are not duplicated
        steps = [int(r["step"]) for r in read_rows(tmp_path / "run" / name)]
        assert steps == sorted(set(steps)), (name, steps)
    log = (tmp_path / "run" / "divergence.log").read_text()
    assert "rolled back to step 2000" in log and "actor_lr" in log
    # The rolled-back values stay in force when the run is resumed later.
    again = fast_agent("fstd3", seed=0, on_divergence="rollback", steps=4000)
    again.attach(tmp_path / "run", resume=True)
    assert again.cfg.actor_lr == lr / 2 and again.learner.cfg.actor_lr == lr / 2
    again.learn()
    assert again.step == 4000


def test_a_run_stopped_by_divergence_goes_on_when_resumed_with_rollback(tmp_path):
    agent = fast_agent("fsddpg", seed=0, steps=3000)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    lr, damping = agent.cfg.actor_lr, agent.cfg.damping
    poison_next_bursts(agent, 1)
    with pytest.raises(TrainingDiverged, match="--resume --on-divergence rollback") as stopped:
        agent.learn()
    assert "10x the damping" in str(stopped.value)
    # Only what happens at a divergence changed, so the checkpoint is accepted.
    again = fast_agent("fsddpg", seed=0, steps=3000, on_divergence="rollback")
    again.attach(tmp_path / "run", resume=True)
    assert again.step == 2000
    poison_next_bursts(again, 1)
    again.learn()
    assert again.step == 3000 and again.rollbacks == 1
    assert again.cfg.actor_lr == lr / 2 and again.cfg.damping == damping * 10
    assert "rolled back to step 2000" in (tmp_path / "run" / "divergence.log").read_text()
    saved = json.loads((tmp_path / "run" / "config.json").read_text())["config"]
    assert saved["on_divergence"] == "rollback" and saved["actor_lr"] == lr / 2
    # Anything else that differs is still refused.
    other = fast_agent("fsddpg", seed=0, steps=3000, on_divergence="rollback", critic_lr=0.5)
    with pytest.raises(stackrl.ConfigError, match="critic_lr"):
        other.attach(tmp_path / "run", resume=True)


def test_a_kill_after_a_rollback_replays_it_and_logs_it_once(tmp_path):
    # Killed (SIGKILL: the files as they are on disk, copied mid-run) after a rollback and
    # before the next checkpoint, the run resumes from the checkpoint before the divergence,
    # meets it again and rolls back again: the same run, and divergence.log says it once.
    import shutil

    agent = fast_agent("fstd3", seed=0, on_divergence="rollback", steps=3000)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    poison_next_bursts(agent, 1)
    real_add = agent.buffer.add

    def add(*args):
        real_add(*args)
        if agent.step == 2499 and agent.rollbacks == 1:
            shutil.copytree(tmp_path / "run", tmp_path / "killed")

    agent.buffer.add = add
    agent.learn()
    assert agent.rollbacks == 1 and (tmp_path / "killed").exists()
    log = (tmp_path / "run" / "divergence.log").read_text()
    assert log.count("\n") == 1 and log == (tmp_path / "killed" / "divergence.log").read_text()
    again = fast_agent("fstd3", seed=0, on_divergence="rollback", steps=3000)
    again.attach(tmp_path / "killed", resume=True)
    assert again.step == 2000 and again.rollbacks == 0
    poison_next_bursts(again, 1)  # the same divergence, replayed
    again.learn()
    assert again.rollbacks == 1 and (tmp_path / "killed" / "divergence.log").read_text() == log
    assert_same_state(agent, again)


def test_a_failed_checkpoint_write_keeps_the_last_one_and_leaves_no_temporary(
    tmp_path, monkeypatch
):
    # The disk fills while the checkpoint at 2000 is written: the error says so, the one at
    # 1000 is intact and resumes to the straight run, and no partial file is left.
    import os

    kw = dict(seed=1, steps=3000)
    straight = fast_agent(**kw)
    straight.attach(tmp_path / "straight")
    straight.learn()
    agent = fast_agent(**kw)
    agent.attach(tmp_path / "run")
    agent.learn(1000)
    real = os.replace

    def replace(src, dst):
        if str(dst).endswith("state.npz"):
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    message = "step 2000 .*No space left.*left as it was"
    with pytest.raises(stackrl.CheckpointWriteError, match=message) as err:
        agent.learn()
    monkeypatch.undo()
    assert "\n" not in str(err.value) and err.value.errno == 28
    folder = tmp_path / "run" / "checkpoint"
    assert [p.name for p in folder.iterdir()] == ["state.npz"]
    again = fast_agent(**kw)
    again.attach(tmp_path / "run", resume=True)
    assert again.step == 1000
    again.learn()
    assert_same_state(straight, again)


def test_temporaries_of_a_killed_write_are_removed_on_resume_and_nothing_else(tmp_path):
    agent = fast_agent(seed=0, steps=1000)
    agent.attach(tmp_path / "run")
    agent.learn()
    agent.close()
    run = tmp_path / "run"
    stale = [run / "checkpoint" / ".state.npz.k1ll3d_0.tmp", run / ".config.json.abc123xy.tmp"]
    theirs = [run / ".notes.tmp", run / "checkpoint" / ".other.npz.abcdefgh.tmp"]
    theirs += [run / "notes.txt", run / ".config.json.bak.tmp"]
    for path in stale + theirs:
        path.write_bytes(b"partial")
    # A refused resume (another configuration) leaves the directory as it was ...
    with pytest.raises(stackrl.ConfigError, match="critic_lr"):
        fast_agent(seed=0, steps=2000, critic_lr=0.5).attach(run, resume=True)
    assert all(p.exists() for p in stale + theirs)
    # ... and an accepted one removes only the temporaries of its own files.
    again = fast_agent(seed=0, steps=2000)
    again.attach(run, resume=True)
    assert not any(p.exists() for p in stale) and all(p.exists() for p in theirs)


def test_rollbacks_are_bounded(tmp_path):
    agent = fast_agent(seed=0, on_divergence="rollback", max_rollbacks=2)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    poison_next_bursts(agent, 100)
    with pytest.raises(TrainingDiverged):
        agent.learn(2000)
    assert agent.rollbacks == 2


def _train_cmd(out, steps):
    import sys

    return [
        sys.executable, "-m", "stackrl.cli", "train", "--algo", "td3", "--preset", "paper",
        "--steps", str(steps), "--start-steps", "500", "--update-after", "500",
        "--eval-every", "500", "--eval-episodes", "1", "--no-progress", "--no-tensorboard",
        "--seed", "5", "--out", str(out),
    ]  # fmt: skip


@pytest.mark.slow
def test_kills_and_stops_at_random_moments_then_resume_ends_like_an_uninterrupted_run(tmp_path):
    """SIGKILL loses what followed the last checkpoint; SIGTERM and SIGINT stop the run at the
    end of its current step with a checkpoint saved there (exit 143 and 130). Either way the
    resumed run ends as the uninterrupted one does. The signals' handling is the loop's, the
    same for every family; the SAC family's state through a stop and a resume is
    tests/train/test_training.py's (request_stop, resume)."""
    import random
    import re
    import signal
    import subprocess
    import time

    from stackrl.train.checkpoint import checkpoint_path
    from stackrl.train.checkpoint import read as read_checkpoint
    from tests.train.helpers import read_rows

    # 11 rows of 500 steps: room for the worst case of the plan below (see `wanted`).
    steps = 5500
    straight = tmp_path / "straight"
    subprocess.run(_train_cmd(straight, steps), check=True, capture_output=True, timeout=300)

    out = tmp_path / "killed"

    def rows_written():
        try:
            return max((out / "progress.csv").read_bytes().count(b"\n") - 1, 0)
        except FileNotFoundError:
            return 0

    rng = random.Random(1234)
    # An attempt waits for `wanted` rows (500 steps each), then a random time that never runs
    # past the next row, so it moves the run on by at most three rows (a SIGKILL's wanted is
    # at most two ahead): the four signals come by row 10 of 11, while the run still
    # trains, however fast the machine (a stop at the last step would be no stop).
    plan = [signal.SIGTERM, signal.SIGKILL, signal.SIGINT, signal.SIGKILL]
    sent = []
    for _ in range(12):
        cmd = _train_cmd(out, steps) + (["--resume"] if out.exists() else [])
        before = rows_written()
        # SIGINT as a terminal gives it: a suite started in the background (`make test &`)
        # hands its children SIGINT ignored, which `stackrl train` then leaves ignored.
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        if len(sent) < len(plan):
            sig = plan[len(sent)]
            # Kill at a random moment relative to the run's progress, not to the clock (a
            # fast machine finishes the whole run within seconds): before its first new row
            # (during start-up or the first updates) or a little after its first or second.
            # SIGTERM and SIGINT come once it trains (before, they end it as usual).
            wanted = before + (rng.choice([0, 1, 2]) if sig == signal.SIGKILL else 1)
            deadline = time.monotonic() + 120
            while proc.poll() is None and rows_written() < wanted and time.monotonic() < deadline:
                time.sleep(0.02)
            pause = rng.uniform(0.0, 0.4) if wanted > before else rng.uniform(0.5, 2.0)
            until = time.monotonic() + pause
            while proc.poll() is None and rows_written() <= wanted and time.monotonic() < until:
                time.sleep(0.01)
            if proc.poll() is None:
                proc.send_signal(sig)
                _, err = proc.communicate(timeout=120)
                sent.append(sig)
                if sig != signal.SIGKILL:
                    err = err.decode()
                    assert proc.returncode == 128 + sig, err
                    name = signal.Signals(sig).name
                    found = re.search(rf"stopped by {name} at step (\d+); saved ", err)
                    assert found, err
                    snap = read_checkpoint(checkpoint_path(out))
                    assert snap["loop"]["step"] == int(found.group(1))
                continue
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err.decode()
        break
    assert sent == plan, sent
    rows = read_rows(out / "progress.csv")
    assert [int(r["step"]) for r in rows] == list(range(500, steps + 1, 500))
    want = read_rows(straight / "progress.csv")
    for got, ref in zip(rows, want, strict=True):
        for key in ["eval_return_mean", "critic_loss", "actor_objective"]:
            assert got[key] == ref[key], (got["step"], key)


def test_dict_observations_are_flattened_and_train(tmp_path):
    agent = stackrl.make(
        "td3", env="StackrlDictObs-v0", preset="paper", start_steps=50, update_after=50,
        update_every=10, eval_every=100, eval_episodes=1, progress=False, tensorboard=False,
        batch_size=16,
    )  # fmt: skip
    assert agent.obs_dim == 3
    agent.learn(200)
    assert agent.step == 200


def test_observation_space_without_flat_form_is_refused(capsys):
    from stackrl.cli import main

    assert main(["train", "--env", "StackrlSequenceObs-v0", "--no-progress"]) == 2
    assert "cannot be flattened" in capsys.readouterr().err


def test_validation_table_in_docs_covers_every_config_field():
    import dataclasses
    from pathlib import Path

    from stackrl.algos.config import Config

    text = (Path(__file__).parents[2] / "docs" / "robustness.md").read_text()
    for field in dataclasses.fields(Config):
        assert f"`--{field.name.replace('_', '-')}`" in text, field.name


def test_resuming_a_run_logged_with_other_columns_keeps_its_rows(tmp_path):
    # As if an older version wrote the run: progress.csv without critic_residual and with a
    # column this version does not know. Resuming must keep every row and value it had.
    agent = fast_agent("td3", seed=0, steps=3000, checkpoint_every=2000)
    agent.attach(tmp_path / "run")
    agent.learn(2000)
    path = tmp_path / "run" / "progress.csv"
    old = read_rows(path)
    assert [int(r["step"]) for r in old] == [1000, 2000]
    header = [c for c in old[0] if c != "critic_residual"] + ["retired"]
    lines = [",".join(header)] + [",".join(r.get(c, "7.5") for c in header) for r in old]
    path.write_text("\n".join(lines) + "\n")
    again = fast_agent("td3", seed=0, steps=3000, checkpoint_every=2000)
    again.attach(tmp_path / "run", resume=True)
    again.learn()
    rows = read_rows(path)
    assert [int(r["step"]) for r in rows] == [1000, 2000, 3000]
    for before, after in zip(old, rows[:2], strict=True):
        assert after["eval_return_mean"] == before["eval_return_mean"]
        assert after["critic_residual"] == "nan" and after["retired"] == "7.5"
    assert rows[2]["critic_residual"] != "nan" and rows[2]["retired"] == "nan"


def test_divergence_message_names_every_non_finite_quantity():
    from stackrl.train.agent import _divergence as divergence

    checked = ("critic_loss", "actor_objective", "d_norm", "dpg_norm")

    def _divergence(summary, finite):  # a learner's summary: {name: (mean, weight)}
        updates = summary.pop("actor_updates")
        weighted = {k: (v, 50 if k == "critic_loss" else updates) for k, v in summary.items()}
        return divergence(weighted, checked, finite)

    ok = dict(critic_loss=1.0, actor_objective=2.0, d_norm=3.0, dpg_norm=4.0, actor_updates=5)
    assert _divergence(dict(ok), True) is None
    nan_d = {**ok, "d_norm": float("nan")}
    assert _divergence(dict(nan_d), True) == "the actor direction |D| is nan"
    both = _divergence({**nan_d, "critic_loss": float("inf")}, False)
    assert both == (
        "a parameter of the actor or critic is NaN or Inf "
        "(critic_loss is inf, the actor direction |D| is nan)"
    )
    assert _divergence(dict(ok), False) == "a parameter of the actor or critic is NaN or Inf"
    two = {**ok, "actor_objective": float("nan"), "dpg_norm": float("inf")}
    assert _divergence(two, True) == "actor_objective is nan, the plain actor gradient ∇θJ is inf"
    # Without actor updates the actor's metrics are NaN by definition, not by divergence.
    idle = {**ok, "actor_updates": 0, "d_norm": float("nan"), "dpg_norm": float("nan")}
    assert _divergence(idle, True) is None
