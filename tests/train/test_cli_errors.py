"""Bad input exits with status 2 and a one-line message, and writes nothing."""

from __future__ import annotations

import subprocess
import sys

import pytest

from stackrl.cli import main

FAST = ["--preset", "paper", "--no-progress", "--no-tensorboard"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--algo", "nope"], "valid algorithms: ddpg, td3"),
        (["--env", "NoSuchEnv-v0"], "unknown or unavailable environment"),
        (["--env", "CartPole-v1"], "bounded continuous Box"),
        (["--env", "StackrlUnbounded-v0"], "unbounded"),
        (["--steps", "0"], "--steps=0"),
        (["--steps", "-3"], "--steps=-3"),
        (["--batch-size", "0"], "--batch-size=0"),
        (["--batch-size", "2000000"], "larger than --buffer-size"),
        (["--actor-lr", "0"], "--actor-lr"),
        (["--damping", "-1"], "--damping"),
        (["--block-size", "0"], "--block-size"),
        (["--cg-iters", "0"], "--cg-iters"),
        (["--preset", "huge"], "valid presets"),
        (["--curvature", "hessian", "--estimator", "batch-mean"], "batch-mean"),
        (["--seed", str(2**64)], "--seed"),
        (["--algo", "fstd3", "--damping", "0"], "must be > 0 with --solver=block"),
        (["--algo", "sddpg", "--preset", "standard"], "dense Hessian"),
        (["--algo", "sddpg-td", "--backup-actor", "target"], "the cross term K1 is 0"),
        # tyro's own errors, as one line: a malformed value, an unknown flag (with its hint).
        (["--steps", "abc"], "--steps: invalid literal for int() with base 10: 'abc'"),
        (["--actor-hidden", "1", "x"], "--actor-hidden: Could not find valid parse"),
        (["--stesp", "10"], "unrecognized options: --stesp, 10; perhaps you meant --steps"),
        (["--no-such-flag"], "unrecognized options: --no-such-flag (see stackrl train --help)"),
        # Another family's field, even at its default, is refused (it would mean nothing).
        (["--algo", "td3", "--alpha", "1.0"], "--alpha=1.0 is a field of the sac family"),
        (["--algo", "sac", "--no-autotune", "--expl-noise=0.1"], "which has no --expl-noise"),
        (["--algo", "td3", "--autotune"], "--autotune=True is a field of the sac family"),
        # SB3's, SBX's and CleanRL's names for a setting are answered with stackrl's.
        (
            ["--algo", "sac", "--ent-coef", "0.2"],
            "--ent-coef; ent_coef is stackrl's alpha (a fixed",
        ),
        (["--learning-starts=100"], "learning_starts is stackrl's start_steps"),
        (["--policy_noise", "0.1"], "policy_noise is stackrl's target_noise"),
        (["--algo", "std3-td", "--follower", "critic"], "choose one of paper, td, actor"),
        (
            ["--algo", "stddpg-zheng-critic-leads", "--solver", "exact", "--damping", "1e-3"]
            + ["--damping-decay", "0", "--preset", "standard"],
            "dense Hessian of the actor's",
        ),
    ],
)
def test_bad_train_input(tmp_path, capsys, args, needle):
    out = tmp_path / "run"
    code = main(["train", *FAST, "--out", str(out), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert needle in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    path = tmp_path / "file.txt"
    path.write_text("keep")
    assert main(["train", *FAST, "--out", str(path)]) == 2
    assert "is a file" in capsys.readouterr().err
    assert path.read_text() == "keep"


def test_resume_without_checkpoint(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *FAST, "--out", str(out), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert not out.exists()


def test_existing_out_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    assert main(["train", *FAST, "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["precious.txt"]
    assert (out / "precious.txt").read_text() == "keep me"


def test_unknown_command_and_missing_evaluate_dir(tmp_path, capsys):
    assert main(["fly"]) == 2
    assert main(["evaluate", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "unknown command" in err and "no saved agent" in err


def test_console_script_exit_status_and_no_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "stackrl.cli", "train", "--algo", "nope"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "valid algorithms" in proc.stderr


def test_resume_of_a_foreign_directory_is_refused_and_of_an_early_killed_run_starts(
    tmp_path, capsys
):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["train", *FAST, "--out", str(foreign), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    early = tmp_path / "early"  # killed after creating its directory, before any checkpoint
    early.mkdir()
    (early / "config.json").write_text("{}")
    args = ["--steps", "600", "--start-steps", "100", "--update-after", "500"]
    args += ["--eval-every", "300", "--eval-episodes", "1"]
    assert main(["train", *FAST, *args, "--out", str(early), "--resume"]) == 0
    assert (early / "checkpoint" / "state.npz").exists()


def test_track_without_wandb_is_refused_and_with_it_logs_offline(tmp_path, capsys, monkeypatch):
    import importlib.util

    out = tmp_path / "run"
    args = ["train", *FAST, "--steps", "300", "--start-steps", "100", "--update-after", "100"]
    args += ["--eval-every", "300", "--eval-episodes", "1", "--track", "--out", str(out)]
    if importlib.util.find_spec("wandb") is None:
        assert main(args) == 2
        assert "stackrl[track]" in capsys.readouterr().err
        assert not out.exists()
    else:
        monkeypatch.setenv("WANDB_MODE", "offline")
        assert main(args) == 0
        assert (out / "wandb").exists()


def test_sigterm_during_set_up_stops_after_the_first_step_with_a_checkpoint(
    tmp_path, capsys, monkeypatch
):
    """A signal before training starts (here while the agent is being built, before there is
    one to tell) is kept and honoured once the first step is done, not lost and not fatal;
    the signal handlers are put back afterwards."""
    import os
    import signal

    from stackrl.train.agent import Agent
    from stackrl.train.checkpoint import checkpoint_path
    from stackrl.train.checkpoint import read as read_checkpoint

    real_init = Agent.__init__

    def init(self, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)  # delivered to our handler, or it ends the test
        real_init(self, *args, **kwargs)

    monkeypatch.setattr(Agent, "__init__", init)
    before = signal.getsignal(signal.SIGTERM)
    out = tmp_path / "run"
    code = main(["train", "--algo", "td3", *FAST, "--env", "Pendulum-v1", "--out", str(out)])
    assert code == 143
    assert "stopped by SIGTERM at step 1; saved " in capsys.readouterr().err
    assert read_checkpoint(checkpoint_path(out))["loop"]["step"] == 1
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_checkpoint_that_cannot_be_written_is_one_line_exit_1(tmp_path, capsys, monkeypatch):
    # The disk fills at the second checkpoint: one line naming the step and what to do, exit
    # 1, the first checkpoint in place.
    import os

    real, calls = os.replace, []

    def replace(src, dst):
        if str(dst).endswith("state.npz"):
            calls.append(dst)
            if len(calls) == 2:
                raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    out = tmp_path / "run"
    args = ["--steps", "600", "--start-steps", "100", "--update-after", "500"]
    args += ["--eval-every", "300", "--eval-episodes", "1"]
    assert main(["train", *FAST, *args, "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("stackrl train: error: writing the checkpoint of step 600")
    assert "No space left on device; the previous checkpoint is left as it was (free the" in err
    assert [p.name for p in (out / "checkpoint").iterdir()] == ["state.npz"]


def test_another_library_s_name_is_answered_in_python_too():
    import dataclasses

    import stackrl
    from stackrl.algos.config import FOREIGN_NAMES, Config

    names = {f.name for f in dataclasses.fields(Config)}
    assert not set(FOREIGN_NAMES) & names  # none of them is a field of ours ...
    for hint in FOREIGN_NAMES.values():  # ... and each names fields that are
        assert hint.split(" ")[0] in names, hint
    with pytest.raises(stackrl.ConfigError, match="q_lr is stackrl's critic_lr") as err:
        stackrl.make("sac", q_lr=1e-3)
    assert "\n" not in str(err.value)
    # Another family's field, even at its default, is refused in Python too.
    with pytest.raises(stackrl.ConfigError, match="--alpha=1.0 is a field of the sac family"):
        stackrl.make("td3", alpha=1.0)
    with pytest.raises(stackrl.ConfigError, match="--expl-noise=0.1 is a field of the determ"):
        stackrl.resolve("stsac", expl_noise=0.1)
