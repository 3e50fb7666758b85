"""End-to-end: determinism, save/load, resume, learning, every preset trains."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

import stackrl
from stackrl.algos.config import ALGOS, ConfigError
from tests.train.helpers import FAST as FAST_KW
from tests.train.helpers import assert_same_state, fast_agent, leaves, read_rows, stop_when

NONDETERMINISTIC = {"wall_time", "sps", "update_ms"}


def assert_same_rows(rows_a, rows_b):
    """The same logged rows, to the last digit, but for the timing columns."""
    for ra, rb in zip(rows_a, rows_b, strict=True):
        for k in ra:
            if k not in NONDETERMINISTIC:
                assert ra[k] == rb[k], k


def test_same_seed_same_numbers(tmp_path):
    rows = []
    for name in ("a", "b"):
        agent = fast_agent(seed=3)
        agent.attach(tmp_path / name)
        agent.learn(3000)
        rows.append(read_rows(tmp_path / name / "progress.csv"))
    assert len(rows[0]) == 3
    assert_same_rows(*rows)
    other = fast_agent(seed=4)
    other.attach(tmp_path / "c")
    other.learn(3000)
    rc = read_rows(tmp_path / "c" / "progress.csv")
    assert any(ra["critic_loss"] != r["critic_loss"] for ra, r in zip(rows[0], rc, strict=True))


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_act_identical_after_save_and_load(tmp_path, algo):
    agent = fast_agent(algo, seed=1)
    agent.learn(1500)
    obs = np.random.default_rng(0).normal(size=(32, agent.obs_dim)).astype(np.float32)
    before = agent.act(obs)
    agent.save(tmp_path / "agent.pkl")
    loaded = stackrl.load(tmp_path / "agent.pkl")
    np.testing.assert_array_equal(loaded.act(obs), before)
    # One observation against one observation: BLAS may round a 1-row product differently
    # from row 0 of a 32-row one.
    np.testing.assert_array_equal(loaded.act(obs[0]), agent.act(obs[0]))
    assert loaded.cfg == agent.cfg
    assert_same_state(agent, loaded)  # SAC's temperature (log α, its Adam state) too


# Both families: the SAC family's temperature (log α, its Adam state) with autotuning, and
# stsac-zheng's fixed α, go through the checkpoint too.
@pytest.mark.parametrize(
    "algo", ["td3", "fstd3", "stddpg-zheng-critic-leads", "sac", "stsac-zheng"]
)
def test_resume_gives_the_same_run_as_straight(tmp_path, algo):
    straight = fast_agent(algo, seed=2, steps=4000, eval_every=1000)
    straight.attach(tmp_path / "straight")
    straight.learn()
    # Stop after 2000 steps (a checkpoint at each evaluation), then resume in a new agent.
    first = fast_agent(algo, seed=2, steps=4000, eval_every=1000)
    first.attach(tmp_path / "resumed")
    first.learn(2000)
    second = fast_agent(algo, seed=2, steps=4000, eval_every=1000)
    second.attach(tmp_path / "resumed", resume=True)
    assert second.step == 2000
    second.learn()
    assert_same_state(straight, second)
    rows_a = read_rows(tmp_path / "straight" / "progress.csv")
    rows_b = read_rows(tmp_path / "resumed" / "progress.csv")
    assert [r["step"] for r in rows_b] == ["1000", "2000", "3000", "4000"]
    assert_same_rows(rows_a, rows_b)


def test_a_finished_run_resumed_with_more_steps_is_the_longer_run(tmp_path):
    """A finished run continues to a larger --steps as if it had been asked for them at the
    start (how the 300k exact-Hessian runs were grown from 50k ones); exact SDDPG here, so
    the Hessian learner's state goes through the checkpoint too."""
    kw = dict(seed=5, eval_every=500, update_after=1000, critic_hidden=(8, 8), actor_hidden=(8, 8))
    straight = fast_agent("sddpg", steps=2000, **kw)
    straight.attach(tmp_path / "straight")
    straight.learn()
    short = fast_agent("sddpg", steps=1500, **kw)
    short.attach(tmp_path / "grown")
    short.learn()
    longer = fast_agent("sddpg", steps=2000, **kw)
    longer.attach(tmp_path / "grown", resume=True)
    assert longer.step == 1500
    longer.learn()
    assert_same_state(straight, longer)
    rows_a = read_rows(tmp_path / "straight" / "progress.csv")
    rows_b = read_rows(tmp_path / "grown" / "progress.csv")
    assert [r["step"] for r in rows_b] == ["500", "1000", "1500", "2000"]
    assert_same_rows(rows_a, rows_b)


FORMAT2 = Path(__file__).resolve().parents[1] / "data" / "format2-td3"


def _format2_run(tmp_path) -> Path:
    """A run directory holding the real format-2 checkpoint (tests/data/make_reference.py):
    TD3, paper preset, 600 steps on InvertedPendulum-v5, written before the algorithm
    interface, when a checkpoint was a pickled TrainState."""
    import json
    import shutil

    run = tmp_path / "old-run"
    (run / "checkpoint").mkdir(parents=True)
    shutil.copy(FORMAT2 / "state.pkl", run / "checkpoint" / "state.pkl")
    shutil.copy(FORMAT2 / "config.json", run / "config.json")
    return run, json.loads((FORMAT2 / "config.json").read_text())["config"]


def _format2_agent(cfg: dict):
    settings = {k: cfg[k] for k in ("steps", "start_steps", "update_after", "eval_every")}
    settings.update(eval_episodes=cfg["eval_episodes"], log_every=cfg["log_every"])
    return stackrl.make(
        "td3",
        env="InvertedPendulum-v5",
        seed=0,
        **{**FAST_KW, **settings, "buffer_size": cfg["buffer_size"]},
    )


def test_a_real_format_2_checkpoint_loads_and_resumes(tmp_path):
    import pickle

    from flax import serialization

    from stackrl.train.checkpoint import checkpoint_path

    run, cfg = _format2_run(tmp_path)
    raw = (FORMAT2 / "state.pkl").read_bytes()
    assert b"stackrl.algos.learner" in raw and b"TrainState" in raw  # the old pickled class

    class Old(pickle.Unpickler):  # the pickle's own contents, without stackrl's reader
        def find_class(self, module, name):
            if (module, name) == ("stackrl.algos.learner", "TrainState"):
                return type("TrainState", (), {"__new__": lambda cls, *fields: fields})
            if (module, name) == ("stackrl.train.agent", "_Mean"):
                return type("Mean", (), {})
            return super().find_class(module, name)

    import io

    old = Old(io.BytesIO(raw)).load()
    assert old["format"] == 2 and len(old["state"]) == 7
    names = ["actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"]
    want = {k: serialization.to_state_dict(v) for k, v in zip(names, old["state"], strict=False)}
    # stackrl.load reads it: every array of the saved state, in its place.
    agent = stackrl.load(run)
    assert agent.cfg.algo == "td3" and agent.cfg.buffer_size == cfg["buffer_size"]
    got = serialization.to_state_dict(agent.state)
    for name, tree in want.items():
        for a, b in zip(leaves(got[name]), leaves(tree), strict=True):
            np.testing.assert_array_equal(a, b)
    assert int(agent.state.grad_steps) == int(old["state"][6])
    # --resume continues it from its loop: step, buffer, RNG, the logged running means.
    resumed = _format2_agent(cfg)
    resumed.attach(run, resume=True)
    # Its episode goes on where the MuJoCo that wrote it (4.1.0) reads it; another version
    # cannot read that MjData (format 2 has no portable state), so the episode restarts.
    import mujoco

    written_by = json.loads((FORMAT2 / "config.json").read_text())["versions"]["mujoco"]
    assert old["obs"] is not None
    assert (resumed.obs is not None) == (written_by == mujoco.__version__)
    assert resumed.step == cfg["steps"] == old["loop"]["step"] == 600
    assert resumed.buffer.size == old["buffer"]["size"]
    np.testing.assert_array_equal(resumed.buffer.obs[:600], old["buffer"]["obs"])
    assert resumed.rng.bit_generator.state == old["rng"]
    assert resumed._acc_log.sums == {
        **old["loop"]["acc"][0].sums,
        **(
            {"actor_updates": old["loop"]["acc"][0].counts["d_norm"]}
            if "d_norm" in old["loop"]["acc"][0].counts
            else {}
        ),
    }
    resumed.learn(300)
    resumed.close()
    assert checkpoint_path(run).name == "state.npz"  # written as format 3 from now on
    assert read_rows(run / "progress.csv")[-1]["step"] == "900"


def test_a_format_1_checkpoint_with_a_prng_key_in_the_state_resumes(tmp_path, monkeypatch):
    """Format 1 is format 2 with a PRNG key in TrainState before grad_steps: made here from the
    real format-2 file by unpickling it and pickling it again with the key put in."""
    import pickle
    import sys
    import types

    run, cfg = _format2_run(tmp_path)
    path = run / "checkpoint" / "state.pkl"
    old_fields = ["actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"]
    v2 = NamedTuple("TrainState", [(f, object) for f in [*old_fields, "grad_steps"]])
    v1 = NamedTuple("TrainState", [(f, object) for f in [*old_fields, "key", "grad_steps"]])
    module = types.ModuleType("stackrl.algos.learner")
    monkeypatch.setitem(sys.modules, "stackrl.algos.learner", module)
    for cls in (v1, v2):
        cls.__module__, cls.__qualname__ = "stackrl.algos.learner", "TrainState"
    module.TrainState = v2
    import stackrl.train.agent as agent_module

    mean = type("_Mean", (), {"__module__": "stackrl.train.agent"})
    monkeypatch.setattr(agent_module, "_Mean", mean, raising=False)
    snap = pickle.loads(path.read_bytes())
    assert snap["format"] == 2 and isinstance(snap["state"], v2)
    fields = {**snap["state"]._asdict()}
    fields = {
        **{k: fields[k] for k in old_fields},
        "key": np.zeros(2, np.uint32),
        "grad_steps": fields["grad_steps"],
    }
    module.TrainState = v1
    path.write_bytes(pickle.dumps({**snap, "format": 1, "state": v1(**fields)}))
    monkeypatch.undo()
    from_v1 = _format2_agent(cfg)
    from_v1.attach(run, resume=True)
    assert from_v1.step == 600
    shutil_run, _ = _format2_run(tmp_path / "v2")
    from_v2 = _format2_agent(cfg)
    from_v2.attach(shutil_run, resume=True)
    assert_same_state(from_v1, from_v2)
    from_v1.learn(300)  # and it trains on
    from_v2.learn(300)
    assert_same_state(from_v1, from_v2)


def test_a_checkpoint_older_than_a_field_resumes_only_with_its_default(tmp_path):
    # A checkpoint written before direction_dtype existed ran in float32: resuming it in
    # float64 is a changed configuration, refused; with the default it resumes.
    from stackrl.train import checkpoint

    first = fast_agent(seed=2)
    first.attach(tmp_path / "run")
    first.learn(1000)
    path = checkpoint.checkpoint_path(tmp_path / "run")
    snap = checkpoint.read(path)
    del snap["config"]["direction_dtype"]
    checkpoint.write(path, snap)
    wide = fast_agent(seed=2, direction_dtype="float64")
    with pytest.raises(ConfigError, match=r"'direction_dtype': \('float32', 'float64'\)"):
        wide.attach(tmp_path / "run", resume=True)
    second = fast_agent(seed=2)
    second.attach(tmp_path / "run", resume=True)
    assert second.step == 1000
    assert_same_state(first, second)


# Both families (SAC's temperature and its Adam state go through the checkpoint); the
# command line's signals are tests/train/test_robustness.py's, on one family.
@pytest.mark.parametrize("algo", ["fstd3", "sac"])
def test_request_stop_saves_at_that_step_and_resuming_there_is_the_straight_run(tmp_path, algo):
    """What SIGINT/SIGTERM do on the command line: stop after the current step, wherever it
    falls (here mid-episode, between update bursts and between evaluations, with a replay
    buffer that has wrapped around), with a checkpoint saved there, from which the run goes on
    as if never stopped: the same state, progress rows and diagnostics rows."""
    kw = dict(seed=2, steps=3000, eval_every=1000, buffer_size=700)
    straight = fast_agent(algo, **kw)
    straight.attach(tmp_path / "straight")
    straight.learn()
    first = fast_agent(algo, **kw)
    first.attach(tmp_path / "stopped")
    stop_when(first, lambda agent, _: agent.step == 1732)  # during step 1733
    with pytest.raises(stackrl.TrainingInterrupted, match="stopped by a test at step 1733"):
        first.learn()
    assert first.step == 1733 and first.obs is not None  # mid-episode
    assert first.buffer.size == 700 and first.buffer.ptr == 1733 % 700  # wrapped twice
    assert [r["step"] for r in read_rows(tmp_path / "stopped" / "progress.csv")] == ["1000"]
    second = fast_agent(algo, **kw)
    second.attach(tmp_path / "stopped", resume=True)
    assert second.step == 1733
    second.learn()
    assert_same_state(straight, second)
    rows = read_rows(tmp_path / "stopped" / "progress.csv")
    assert [r["step"] for r in rows] == ["1000", "2000", "3000"]
    assert_same_rows(read_rows(tmp_path / "straight" / "progress.csv"), rows)
    # The diagnostics' running means at the stop (inside the window of the row at 2000, one
    # every log_every = 500 steps) are resumed.
    diag = [read_rows(tmp_path / name / "diagnostics.csv") for name in ("straight", "stopped")]
    assert [r["step"] for r in diag[1]] == [r["step"] for r in diag[0]]
    assert {"1500", "2000"} <= {r["step"] for r in diag[1]}
    assert_same_rows(*diag)
    if algo != "fstd3":
        return
    # Without a run directory nothing is saved; a stop asked for before learn() is honoured
    # after its first step, and once honoured it is forgotten.
    free = fast_agent("td3", seed=0, steps=600)
    free.request_stop()
    with pytest.raises(stackrl.TrainingInterrupted, match="nothing was saved") as info:
        free.learn()
    assert (info.value.step, info.value.checkpoint, free.step) == (1, None, 1)
    free.learn(10)
    assert free.step == 11


def test_resume_at_an_episode_boundary_is_exact(tmp_path):
    # HalfCheetah's episodes are 1000 steps, so the checkpoint at 1000 falls between episodes.
    kw = dict(env="HalfCheetah-v5", steps=2000, eval_every=1000, eval_episodes=1)
    kw.update(start_steps=1500, update_after=1000)
    straight = stackrl.make("td3", seed=0, **{**FAST_KW, **kw})
    straight.learn()
    first = stackrl.make("td3", seed=0, **{**FAST_KW, **kw})
    first.attach(tmp_path / "run")
    first.learn(1000)
    second = stackrl.make("td3", seed=0, **{**FAST_KW, **kw})
    second.attach(tmp_path / "run", resume=True)
    second.learn()
    np.testing.assert_array_equal(straight.buffer.obs, second.buffer.obs)
    assert_same_state(straight, second)


def test_checkpoint_every_is_independent_of_eval_every(tmp_path):
    agent = fast_agent(seed=0, checkpoint_every=300, eval_every=1000)
    agent.attach(tmp_path / "run")
    saved = []
    real = agent.save_checkpoint
    agent.save_checkpoint = lambda: (saved.append(agent.step), real())[1]
    agent.learn(700)
    assert saved == [300, 600, 700]


def test_truncation_bootstraps_termination_does_not():
    # A time limit of 4 steps truncates most episodes; InvertedPendulum terminates the others
    # when it falls. Every stored flag must be the step's termination, never its truncation:
    # a time-limited transition is stored as "not terminated", so its backup bootstraps.
    import gymnasium as gym

    class Record(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.term, self.trunc = [], []

        def step(self, action):
            out = self.env.step(action)
            self.term.append(bool(out[2]))
            self.trunc.append(bool(out[3]) and not out[2])
            return out

    env = Record(gym.make("InvertedPendulum-v5", max_episode_steps=4))
    agent = stackrl.make("td3", env=env, seed=0, **{**FAST_KW, "eval_every": 10_000})
    agent.learn(1200)
    n = agent.buffer.size  # the training steps; the final evaluation's follow on this env
    assert n == 1200
    stored = agent.buffer.term[:n].astype(bool)
    term, trunc = env.term[:n], env.trunc[:n]
    assert stored.tolist() == term  # one row per step, in order: the terminations
    assert sum(trunc) > 50 and sum(term) > 50  # both kinds of episode end happened
    assert not stored[np.asarray(trunc)].any()
    assert sum(term) + sum(trunc) == agent.episodes


def test_target_noise_with_several_critic_updates_per_step_has_the_right_shapes(tmp_path):
    # Batches are (G, C, B, ...): each of the C critic updates gets its own (B, act_dim) noise.
    agent = fast_agent("td3", seed=0, critic_updates=3)
    asked, real_sample = [], agent.buffer.sample

    def sample(rng, shape, noise_dim):  # what the agent asks the buffer for, and gets
        batch = real_sample(rng, shape, noise_dim)
        asked.append((shape, noise_dim, np.asarray(batch.noise)))
        return batch

    agent.buffer.sample = sample
    agent.learn(1000)
    assert len(asked) == 11  # bursts at steps 500, 550, ..., 1000
    for shape, noise_dim, noise in asked:
        assert shape == (50, 3, 100) and noise_dim == agent.learner.act_dim
        assert noise.shape == (50, 3, 100, agent.learner.act_dim)
        assert not np.array_equal(noise[:, 0], noise[:, 1])  # each critic update its own draw
    assert agent.state.grad_steps == 11 * 50
    assert np.all(np.isfinite(leaves(agent.state.critic)[0]))


@pytest.mark.parametrize("algo", list(ALGOS))
def test_every_preset_trains_2k_steps_without_nan(tmp_path, algo):
    # Updates from step 1500 only (550 of them, 11 bursts, where from 1000 it was 1050): the
    # exact-Hessian presets' updates were most of this test's time.
    agent = fast_agent(algo, seed=0, start_steps=1000, update_after=1500, eval_every=2000)
    agent.attach(tmp_path / algo)
    agent.learn(2000)
    for x in leaves(agent.state):
        assert np.all(np.isfinite(x))
    rows = read_rows(tmp_path / algo / "diagnostics.csv")
    assert rows, "no diagnostics row"
    last = rows[-1]
    assert float(last["actor_updates"]) > 0
    for key in (
        "critic_loss",
        "d_norm",
        "dpg_norm",
        "cos_d_dpg",
        "critic_residual",
        "action_saturation",
        "update_ms",
    ):
        assert math.isfinite(float(last[key])), key
    cfg = agent.cfg
    if cfg.curvature == "none":
        assert float(last["cos_d_dpg"]) == pytest.approx(1.0, abs=1e-5)
        assert float(last["d_norm"]) == pytest.approx(float(last["dpg_norm"]), rel=1e-5)
    elif cfg.estimator == "batch-mean":
        # The listing rescales the DPG gradient (docs/method.md §3, property 4), on real
        # batches too.
        assert float(last["cos_d_dpg"]) == pytest.approx(1.0, abs=1e-5)
        assert float(last["d_norm"]) > 2 * float(last["dpg_norm"])
    else:
        assert float(last["cos_d_dpg"]) < 1.0 - 1e-6
    assert math.isfinite(float(last["cg_residual"])) == (
        cfg.solver == "cg" and cfg.curvature != "none"
    )


def _best_return_on_inverted_pendulum(algo: str, budget: int) -> tuple[float, int]:
    """The paper preset as the MuJoCo sweeps run it (10000 random warm-up steps), evaluated
    every 5000 steps over 5 episodes until an evaluation reaches 900 or ``budget`` steps."""
    agent = stackrl.make(
        algo,
        env="InvertedPendulum-v5",
        seed=0,
        preset="paper",
        eval_every=5000,
        eval_episodes=5,
        progress=False,
        tensorboard=False,
    )
    best = -math.inf
    while agent.step < budget and best < 900:
        agent.learn(5000)
        best = max(best, agent.last_eval[0])
    return best, agent.step


@pytest.mark.slow
def test_sac_paper_solves_inverted_pendulum_within_50k_steps():
    # Measured (benchmarks/learning_budget.py,
    # results/learning-checks/sac_paper_invertedpendulum.csv): seeds 0-9 each first evaluate
    # >= 900 between 20k and 35k steps.
    best, steps = _best_return_on_inverted_pendulum("sac", 50_000)
    assert best >= 900, f"best evaluation return {best} after {steps} steps"


@pytest.mark.slow
def test_td3_paper_solves_inverted_pendulum_within_60k_steps():
    # Measured (docs/method.md, "Learning checks"): all 10 seed-runs, 0-4 before and after the
    # target noise moved to the host, first evaluate >= 900 between 20k and 45k steps.
    best, steps = _best_return_on_inverted_pendulum("td3", 60_000)
    assert best >= 900, f"best evaluation return {best} after {steps} steps"


def test_cli_train_writes_run_directory_and_evaluate_reads_it(tmp_path, capsys):
    import json

    from stackrl.cli import main
    from stackrl.train.logs import progress_columns

    out = tmp_path / "run"
    args = ["train", "--algo", "fstd3", "--preset", "paper", "--steps", "1500", "--no-progress"]
    args += ["--start-steps", "500", "--update-after", "500", "--eval-every", "500"]
    args += ["--eval-episodes", "2", "--out", str(out)]
    assert main(args) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["algo"] == "fstd3" and config["config"]["actor_hidden"] == [16, 16]
    assert config["config"]["curvature"] == "gauss-newton" and "jax" in config["versions"]
    # The run records the code it ran: this checkout's commit and whether it was modified.
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent
    )
    if head.returncode == 0:
        assert config["versions"]["commit"] == head.stdout.strip()
        assert config["versions"]["tree"] in ("clean", "modified")
    rows = read_rows(out / "progress.csv")
    assert list(rows[0]) == progress_columns(stackrl.resolve("fstd3").family.learner.metrics)
    assert [r["step"] for r in rows] == ["500", "1000", "1500"]
    assert any(p.name.startswith("events") for p in (out / "tb").iterdir())
    assert (out / "checkpoint" / "state.npz").exists()
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "3"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("mean_return=") and "std_return=" in last
    assert main(["evaluate", str(out), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(result) == {"mean_return", "std_return", "episodes"}
    # Resuming a finished run with a larger --steps continues the same files.
    longer = [a if a != "1500" else "2500" for a in args]
    assert main([*longer, "--resume"]) == 0
    assert [r["step"] for r in read_rows(out / "progress.csv")] == [
        "500",
        "1000",
        "1500",
        "2000",
        "2500",
    ]


def test_observation_normalization_trains_saves_and_resumes(tmp_path):
    kw = dict(normalize_obs=True, steps=3000)
    straight = fast_agent("fstd3", seed=1, **kw)
    straight.learn()
    assert straight.obs_norm.count > 3000 and np.all(straight.obs_norm.var > 0)
    first = fast_agent("fstd3", seed=1, **kw)
    first.attach(tmp_path / "run")
    first.learn(2000)
    second = fast_agent("fstd3", seed=1, **kw)
    second.attach(tmp_path / "run", resume=True)
    second.learn()
    assert_same_state(straight, second)
    obs = straight.buffer.obs[:16]
    straight.save(tmp_path / "a.pkl")
    np.testing.assert_array_equal(stackrl.load(tmp_path / "a.pkl").act(obs), straight.act(obs))
    # Normalisation changed what was learned: an agent trained the same way without it acts
    # differently (before, this compared with an untrained agent, which any training passes).
    plain = fast_agent("fstd3", seed=1, steps=3000).learn()
    assert not np.array_equal(plain.act(obs), straight.act(obs))
    assert not np.array_equal(plain.obs_norm(obs), straight.obs_norm(obs))


def test_a_pickle_that_would_run_code_is_refused_not_run(tmp_path):
    # The legacy (format 1-2) reader builds arrays, optax states and plain containers only.
    import pickle

    marker = tmp_path / "ran"

    class Exploit:
        def __reduce__(self):
            return (Path.touch, (marker,))

    path = tmp_path / "agent.pkl"
    path.write_bytes(pickle.dumps({"format": 2, "state": Exploit()}))
    with pytest.raises(ConfigError, match="is not a stackrl checkpoint"):
        stackrl.load(path)
    assert not marker.exists()
