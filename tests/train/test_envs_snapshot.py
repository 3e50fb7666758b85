"""The MuJoCo simulator state in a checkpoint: exact under the MuJoCo that wrote it, portable
(MuJoCo's state components) under another version, refused clearly where neither can be read."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import stackrl
from stackrl.train import checkpoint, envs
from tests.train.helpers import fast_agent, read_rows, stop_when


def _walk(name, steps, seed=0):
    env = gym.make(name)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, env.action_space.shape))
    return env


def _go_on(env, steps, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        out.append((obs, reward))
    return out


@pytest.mark.parametrize("name", ["HalfCheetah-v5", "Ant-v5"])
def test_the_portable_state_continues_the_dynamics_of_the_exact_one(name):
    snap = envs.snapshot(_walk(name, 37))
    assert set(snap["state"]) >= {"TIME", "QPOS", "QVEL", "WARMSTART", "CTRL"}
    exact, portable = gym.make(name), gym.make(name)
    for env in (exact, portable):
        env.reset(seed=5)  # another episode, which the snapshot replaces
    assert envs.restore(exact, snap) is None
    note = envs.restore(portable, {**snap, "mujoco": "0.0.0"})
    assert "written by MuJoCo 0.0.0" in note and "first step's reward may differ" in note
    # Right after the restore: the whole integration state (time and warm start included) and
    # what MuJoCo derives from it (body positions, which Ant's reward reads) as a forward pass
    # from that state gives them.
    import mujoco

    flag = mujoco.mjtState.mjSTATE_INTEGRATION
    models = [env.unwrapped.model for env in (exact, portable)]
    size = mujoco.mj_stateSize(models[0], flag)
    states = [np.empty(size), np.empty(size)]
    for env, values in zip((exact, portable), states, strict=True):
        mujoco.mj_getState(env.unwrapped.model, env.unwrapped.data, values, flag)
    np.testing.assert_array_equal(states[0], states[1])
    forward = mujoco.MjData(models[0])
    mujoco.mj_setState(models[0], forward, states[0], flag)
    mujoco.mj_forward(models[0], forward)
    np.testing.assert_array_equal(portable.unwrapped.data.xpos, forward.xpos)
    want, got = _go_on(exact, 40), _go_on(portable, 40)
    for i, ((obs_a, r_a), (obs_b, r_b)) in enumerate(zip(want, got, strict=True)):
        np.testing.assert_array_equal(obs_a, obs_b, err_msg=f"step {i}")
        if i or name == "HalfCheetah-v5":  # HalfCheetah's reward reads positions only
            assert r_a == r_b, i


def test_a_state_that_cannot_be_read_is_refused_with_the_reason():
    snap = envs.snapshot(_walk("HalfCheetah-v5", 5))
    env = gym.make("HalfCheetah-v5")
    env.reset(seed=0)
    old = {k: v for k, v in snap.items() if k != "state"}
    with pytest.raises(envs.SnapshotUnreadable, match="by MuJoCo 0.0.0, .*no portable state"):
        envs.restore(env, {**old, "mujoco": "0.0.0"})
    short = {**snap["state"], "QPOS": snap["state"]["QPOS"][:-1]}
    with pytest.raises(envs.SnapshotUnreadable, match="QPOS state has 8 values, not 9"):
        envs.restore(env, {**snap, "mujoco": "0.0.0", "state": short})
    alien = {**snap["state"], "FUTURE": np.ones(2)}
    before = env.unwrapped.data.qpos.copy()
    with pytest.raises(envs.SnapshotUnreadable, match="does not know: \\['FUTURE'\\]"):
        envs.restore(env, {**snap, "mujoco": "0.0.0", "state": alien})
    np.testing.assert_array_equal(env.unwrapped.data.qpos, before)  # nothing was written


@pytest.mark.parametrize("portable", [True, False])
def test_resume_under_another_mujoco(tmp_path, capfd, portable):
    """From the portable state a mid-episode InvertedPendulum run (its observation and reward
    read positions and velocities only) goes on to the uninterrupted run's numbers; without it
    the interrupted episode restarts, and the run says which."""
    kw = dict(seed=4, steps=2000, eval_every=1000)
    straight = fast_agent("td3", **kw)
    straight.attach(tmp_path / "straight")
    straight.learn()
    first = fast_agent("td3", **kw)
    first.attach(tmp_path / "stopped")
    # The first step from 1233 on that does not end its episode.
    asked = stop_when(first, lambda agent, terminated: agent.step >= 1232 and not terminated)
    with pytest.raises(stackrl.TrainingInterrupted):
        first.learn()
    assert first.obs is not None  # mid-episode
    path = checkpoint.checkpoint_path(tmp_path / "stopped")
    snap = checkpoint.read(path)
    snap["env"]["mujoco"] = "0.0.0"
    if not portable:
        del snap["env"]["state"]
    checkpoint.write(path, snap)
    capfd.readouterr()
    second = fast_agent("td3", **kw)
    second.attach(tmp_path / "stopped", resume=True)
    err = capfd.readouterr().err
    assert second.step == asked[0]
    if portable:
        assert f"resuming at step {asked[0]}: written by MuJoCo 0.0.0" in err
        assert second.obs is not None
    else:
        assert "simulator state is unreadable (written by MuJoCo 0.0.0" in err
        assert "interrupted training episode restarts" in err and second.obs is None
    second.learn()
    rows = read_rows(tmp_path / "stopped" / "progress.csv")
    assert [r["step"] for r in rows] == ["1000", "2000"]
    want = read_rows(tmp_path / "straight" / "progress.csv")
    same = [rows[-1][k] == want[-1][k] for k in ("eval_return_mean", "critic_loss")]
    assert all(same) if portable else not all(same)
