"""benchmarks/divergence_replay.py on a tiny full-SDDPG run made to diverge (a huge actor step)."""

from __future__ import annotations

import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stackrl.train.agent import TrainingDiverged
from tests.train.helpers import fast_agent


def digest(folder):
    return {
        p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def diverged(tmp_path_factory):
    out = tmp_path_factory.mktemp("diverged") / "run"
    # Checkpoint at 500 (no update yet); the first burst, at 600, takes Adam steps of 1e30.
    agent = fast_agent(
        "sddpg", seed=0, steps=2000, actor_lr=1e30, update_after=600, checkpoint_every=500
    )
    agent.attach(out)
    with pytest.raises(TrainingDiverged) as info:
        agent.learn()
    agent.close()
    return out, str(info.value)


def test_replay_names_the_first_bad_step_and_leaves_the_run_alone(
    diverged, load_benchmark, tmp_path, capsys
):
    replay = load_benchmark("divergence_replay")
    run, message = diverged
    before = digest(run)
    assert replay.main([str(run), "--scratch", str(tmp_path / "scratch")]) == 0
    printed = capsys.readouterr().out
    assert f"resumed {run} at step 500" in printed
    assert message.split("; the last good")[0] in printed
    assert "first non-finite parameters after gradient step" in printed
    assert "Hessian 385x385" in printed  # InvertedPendulum's 16x16 critic: 385 parameters
    assert digest(run) == before

    # The step it names is the first whose result is non-finite when the burst's steps run
    # one by one from the saved state, with the state before it finite.
    agent, _, _, state, batches = replay.resume_to_divergence(run, tmp_path / "again")
    i, _, _, _, bad_actor, bad_critic = replay.first_bad_step(agent, state, batches)
    assert f"after gradient step {i} of the burst's" in printed
    assert bad_actor + bad_critic > 0
    step = jax.jit(agent.learner._grad_step)
    s = jax.tree_util.tree_map(jnp.asarray, state)
    for k in range(i):
        s, _ = step(s, jax.tree_util.tree_map(lambda x, k=k: x[k], batches))
    assert all_finite(s)
    s, _ = step(s, jax.tree_util.tree_map(lambda x: x[i], batches))
    assert not all_finite(s)


def all_finite(state):
    return all(
        bool(np.all(np.isfinite(x))) for x in jax.tree_util.tree_leaves((state.actor, state.critic))
    )


def test_replay_refuses_a_run_without_a_checkpoint(load_benchmark, tmp_path, capsys):
    replay = load_benchmark("divergence_replay")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text('{"config": {"algo": "sddpg"}}')
    assert replay.main([str(tmp_path / "run")]) == 2
    assert "has no checkpoint" in capsys.readouterr().err
    assert replay.main([str(tmp_path / "missing")]) == 2
    assert "is not a stackrl run's config" in capsys.readouterr().err
