"""benchmarks/divergence_replay.py on a tiny full-SDDPG run made to diverge (a huge actor step)."""

from __future__ import annotations

import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stackrl.train.agent import TrainingDiverged
from stackrl.train.checkpoint import checkpoint_path, load_state
from stackrl.train.checkpoint import read as read_checkpoint
from tests.train.helpers import fast_agent


def digest(folder):
    return {
        p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def all_finite(state):
    return all(bool(np.all(np.isfinite(x))) for x in jax.tree_util.tree_leaves(state))


@pytest.fixture(scope="module", params=["float32", "float64"])
def diverged(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("diverged") / "run"
    # Checkpoint at 500 (no update yet); the first burst, at 600, takes Adam steps of 1e30.
    agent = fast_agent(
        "sddpg",
        seed=0,
        steps=2000,
        actor_lr=1e30,
        update_after=600,
        checkpoint_every=500,
        direction_dtype=request.param,
    )
    agent.attach(out)
    with pytest.raises(TrainingDiverged) as info:
        agent.learn()
    agent.close()
    return out, str(info.value)


def recorded(monkeypatch, module, name):
    """Wrap ``module.name`` so that what it returns is kept (``main`` looks it up there)."""
    kept, original = [], getattr(module, name)

    def wrapper(*args, **kwargs):
        kept.append(original(*args, **kwargs))
        return kept[-1]

    monkeypatch.setattr(module, name, wrapper)
    return kept


def test_replay_names_the_first_bad_step_and_leaves_the_run_alone(
    diverged, load_benchmark, tmp_path, capsys, monkeypatch
):
    replay = load_benchmark("divergence_replay")
    run, message = diverged
    before = digest(run)
    # What the command resumed and found, checked below against the run and the burst
    # replayed here step by step (so the resume and the search are not run a second time).
    resumed = recorded(monkeypatch, replay, "resume_to_divergence")
    found = recorded(monkeypatch, replay, "first_bad_step")
    assert replay.main([str(run), "--scratch", str(tmp_path / "scratch")]) == 0
    printed = capsys.readouterr().out
    assert f"resumed {run} at step 500" in printed
    assert message.split("; the last good")[0] in printed
    assert "Hessian 385x385" in printed  # InvertedPendulum's 16x16 critic: 385 parameters
    assert "its solve x: None" not in printed  # the learner's own solve was copied out
    assert digest(run) == before

    assert len(resumed) == 1 and len(found) == 1 and found[0] is not None
    agent, start, _, state, batches = resumed[0]
    if "diverged at step 600:" in message:
        # No update between the checkpoint (500) and the first burst (600): the state saved
        # before the diverging burst is the checkpoint's.
        snap = read_checkpoint(checkpoint_path(run))
        saved = jax.tree_util.tree_leaves(load_state(state, snap["state"]))
        for a, b in zip(jax.tree_util.tree_leaves(state), saved, strict=True):
            np.testing.assert_array_equal(a, b)
    # The whole burst from the saved state is non-finite, as it was in training.
    with jax.enable_x64(agent.cfg.direction_dtype == "float64"):
        _, metrics = agent.learner._burst_jit(jax.tree_util.tree_map(jnp.asarray, state), batches)
    assert not bool(metrics["params_finite"])

    # The step it names is the first whose result is non-finite when the burst's steps run
    # one by one from the saved state: finite before it, non-finite after it.
    i, *_ = found[0]
    assert f"gradient step {i + 1} of the burst's 50" in printed
    with jax.enable_x64(agent.cfg.direction_dtype == "float64"):
        step = jax.jit(agent.learner._grad_step)
        s = jax.tree_util.tree_map(jnp.asarray, state)
        for k in range(i):
            s, _ = step(s, jax.tree_util.tree_map(lambda x, k=k: x[k], batches))
        assert all_finite((s.actor, s.critic))
        s, _ = step(s, jax.tree_util.tree_map(lambda x: x[i], batches))
        assert not all_finite((s.actor, s.critic))


def test_replay_refuses_bad_input(load_benchmark, tmp_path, capsys):
    replay = load_benchmark("divergence_replay")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text('{"config": {"algo": "sddpg"}}')
    assert replay.main([str(tmp_path / "run")]) == 2
    assert "has no checkpoint" in capsys.readouterr().err
    assert replay.main([str(tmp_path / "missing")]) == 2
    assert "is not a stackrl run's config" in capsys.readouterr().err
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("")
    assert replay.main([str(tmp_path / "run"), "--scratch", str(tmp_path / "busy")]) == 2
    assert "must be a new or empty folder" in capsys.readouterr().err
