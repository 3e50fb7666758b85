"""Tiny sweeps of two runs, local and on a local Ray cluster: run, skip, resume."""

from __future__ import annotations

import shutil

import pytest

from stackrl.algos.config import ConfigError
from stackrl.cli import main
from stackrl.experiments.sweep import finished_steps, parse_seeds
from tests.train.helpers import read_rows

TRAIN = ["--", "--start-steps", "100", "--update-after", "100", "--eval-every", "150"]
TRAIN += ["--eval-episodes", "1", "--no-tensorboard"]


def sweep(out, backend, algos, seeds, steps=150):
    args = ["sweep", "--algos", algos, "--envs", "InvertedPendulum-v5", "--seeds", seeds]
    args += ["--steps", str(steps), "--out", str(out), "--backend", backend, "--workers", "2"]
    return main([*args, *TRAIN])


def run_dirs(out):
    return sorted(p.relative_to(out).as_posix() for p in out.glob("*/*/seed-*") if p.is_dir())


def test_local_sweep_runs_skips_and_resumes(tmp_path, capsys):
    out = tmp_path / "sweep"
    # TD3 at the paper preset, as in most of the suite: its compiled update is in the cache.
    assert sweep(out, "local", "td3", "0-1") == 0  # two runs at once (--workers 2)
    assert run_dirs(out) == ["InvertedPendulum-v5/td3/seed-0", "InvertedPendulum-v5/td3/seed-1"]
    runs = [out / r for r in run_dirs(out)]
    assert all(finished_steps(r) == 150 for r in runs)
    capsys.readouterr()
    assert sweep(out, "local", "td3", "0-1") == 0  # all finished: skipped
    assert capsys.readouterr().out.count("skipped") == 2
    first = [read_rows(r / "progress.csv") for r in runs]
    assert sweep(out, "local", "td3", "0-1", steps=300) == 0  # longer: both resume at 150
    for r, before in zip(runs, first, strict=True):
        rows = read_rows(r / "progress.csv")
        assert [row["step"] for row in rows] == ["150", "300"]
        assert rows[0] == before[0]  # kept, wall_time included: resumed, not rerun from 0


def test_ray_sweep_runs_a_seed_group_and_skips_it(tmp_path, capsys):
    # Skipping and resuming are execute()'s, shared by both backends (the local test resumes);
    # here one Ray task runs a group's two seeds one after the other.
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = tmp_path / "sweep"
        assert sweep(out, "ray", "fstd3", "0-1") == 0
        assert run_dirs(out) == [
            "InvertedPendulum-v5/fstd3/seed-0",
            "InvertedPendulum-v5/fstd3/seed-1",
        ]
        assert all(finished_steps(out / r) == 150 for r in run_dirs(out))
        capsys.readouterr()
        assert sweep(out, "ray", "fstd3", "0-1") == 0
        assert capsys.readouterr().out.count("skipped") == 2
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_sigterm_stops_a_sweep_with_its_running_run_saved_and_the_rerun_goes_on(tmp_path):
    import re
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "stackrl.cli", "sweep", "--algos", "td3", "--envs"]
    cmd += ["InvertedPendulum-v5", "--seeds", "0-1", "--steps", "3000", "--out", str(out)]
    cmd += ["--workers", "1", *TRAIN]
    first = out / "InvertedPendulum-v5" / "td3" / "seed-0"
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 180
    while finished_steps(first) < 300 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()[0]
    proc.send_signal(signal.SIGTERM)  # to the sweep only: it passes the stop on
    said = proc.communicate(timeout=120)[0]
    assert proc.returncode == 143, said
    found = re.search(r"seed 0 +interrupted at step (\d+) \(saved there", said)
    assert found and 300 <= int(found.group(1)) < 3000, said
    assert re.search(r"seed 1 +not started", said), said
    assert "2 runs: 0 ok, 0 diverged, 0 failed, 2 stopped by SIGTERM" in said, said
    assert not (out / "InvertedPendulum-v5" / "td3" / "seed-1").exists()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    assert again.stdout.count("finished") == 2
    log = (first.parent / "seed-0.log").read_text()
    assert f"resuming {first} at step {found.group(1)}\n" in log, log
    assert finished_steps(first) == 3000


def test_the_local_backend_handles_sigint_and_sigterm_while_it_runs_unless_ignored(monkeypatch):
    import signal

    from stackrl.experiments import sweep as sweep_module

    seen = []

    def execute(run, wait=False):  # what the handlers are while a run goes on
        seen.append((signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)))
        return "finished"

    monkeypatch.setattr(sweep_module, "execute", execute)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        # SIGINT at Python's default first, whatever this process inherited: a suite started
        # in the background inherits it ignored, which made this check depend on how (and, with
        # xdist, on which worker after which tests) pytest ran.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        start = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
        sweep_module.run_local(["run"], workers=1)  # in a worker thread, as each run is
        assert seen[-1][0] is not start[0] and seen[-1][1] is not start[1]
        assert seen[-1][0].__func__ is sweep_module._Stop.handler
        assert seen[-1][1].__func__ is sweep_module._Stop.handler
        assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == start
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a background job starts
        sweep_module.run_local(["run"], workers=1)
        assert seen[-1][0] is signal.SIG_IGN and seen[-1][1].__func__ is sweep_module._Stop.handler
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before[0])
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_seed_parsing_and_bad_sweeps(tmp_path, capsys):
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]
    assert parse_seeds("3") == [3]
    for bad in ("2-0", "a", "", "-1"):
        with pytest.raises(ConfigError):
            parse_seeds(bad)
    args = ["sweep", "--envs", "InvertedPendulum-v5", "--steps", "10", "--out", str(tmp_path)]
    assert main([*args, "--algos", "nope"]) == 2
    assert "valid algorithms" in capsys.readouterr().err


def test_algorithm_specs_name_folders_and_set_flags(tmp_path, capsys):
    from stackrl.experiments.sweep import plan

    (run,) = plan(["fsddpg+block_size=4+normalize_obs=true"], ["E-v0"], [3], 10, "paper", tmp_path)
    assert run.out == tmp_path / "E-v0" / "fsddpg+block_size=4+normalize_obs=true" / "seed-3"
    cmd = run.command()
    assert cmd[cmd.index("--algo") + 1] == "fsddpg"
    assert cmd[cmd.index("--block-size") + 1] == "4"
    assert "--normalize-obs" in cmd
    args = ["sweep", "--envs", "InvertedPendulum-v5", "--steps", "10", "--out", str(tmp_path)]
    assert main([*args, "--algos", "fsddpg+block_size=two"]) == 2
    assert "block_size='two' is not a int" in capsys.readouterr().err
    assert main([*args, "--algos", "fsddpg+colour=red"]) == 2
    assert "is not FIELD=VALUE with a config field" in capsys.readouterr().err


def test_algorithm_specs_reject_run_identity_fields_and_keep_signed_values():
    from stackrl.algos.config import parse_algo_spec

    assert parse_algo_spec("fsddpg+sign=+1+damping=1e+3") == (
        "fsddpg",
        {"sign": 1.0, "damping": 1000.0},
    )
    assert parse_algo_spec("td3+normalize_obs=false") == ("td3", {"normalize_obs": False})
    for bad, said in [
        ("td3+seed=3", "seed cannot be set"),
        ("td3+steps=10", "steps cannot be set"),
        ("td3+actor_hidden=64", "actor_hidden cannot be set"),
        ("td3+normalize_obs=maybe", "is not a bool"),
    ]:
        with pytest.raises(ConfigError, match=said):
            parse_algo_spec(bad)


def test_a_diverged_run_is_skipped_unless_rollback_can_take_it_on(tmp_path, monkeypatch, capsys):
    from stackrl.experiments import sweep as sweep_module

    launched, exit_codes = [], []

    class FakeTrain:  # a `stackrl train` process that diverges if told to
        def __init__(self, cmd, stdout, stderr, **kwargs):  # pass_fds, env: the run's lock
            launched.append(cmd)
            self.returncode = exit_codes.pop(0) if exit_codes else 0
            if self.returncode == 3:
                stdout.write("stackrl train: training diverged at step 9050: ... is NaN\n")

        def wait(self):
            return self.returncode

    monkeypatch.setattr(sweep_module.subprocess, "Popen", FakeTrain)
    out = tmp_path / "sweep"
    run_dir = out / "InvertedPendulum-v5" / "sddpg" / "seed-0"
    run_dir.mkdir(parents=True)
    (run_dir / "progress.csv").write_text("step,eval_return_mean\n5000,2.0\n")
    log = run_dir.parent / "seed-0.log"
    log.write_text("stackrl train: training diverged at step 7050: a parameter ... is NaN\n")

    def status(*extra):
        runs = sweep_module.plan(
            ["sddpg"], ["InvertedPendulum-v5"], [0], 10000, "paper", out, extra
        )
        return sweep_module.execute(runs[0])

    # No checkpoint: rollback has nothing to go back to, so it is skipped even when asked for.
    said = status("--on-divergence", "rollback")
    assert said.startswith("diverged at step 7050 (skipped") and "no checkpoint" in said
    (run_dir / "checkpoint").mkdir()
    (run_dir / "checkpoint" / "state.pkl").write_bytes(b"")
    said = status("--eval-episodes", "5")
    assert (
        said.startswith("diverged at step 7050 (skipped") and "add --on-divergence rollback" in said
    )
    # The last --on-divergence given wins, in any spelling train accepts.
    assert status("--on-divergence", "rollback", "--on-divergence=stop").startswith("diverged")
    assert launched == []
    assert status("--on-divergence=stop", "--on_divergence", "rollback") == "finished"
    assert launched[-1][-3:] == ["--on_divergence", "rollback", "--resume"]
    # After a rollback the run is not a diverged run: it is resumed as usual ...
    log.write_text(log.read_text() + "stackrl: training diverged at step 7050: ...; rolled back\n")
    assert status() == "finished" and len(launched) == 2
    # ... unless it diverged again past its rollbacks: then the advice is --max-rollbacks.
    log.write_text(log.read_text() + "stackrl train: training diverged at step 8050: ...\n")
    assert "--max-rollbacks" in status() and len(launched) == 2
    # A run that diverges now is counted as diverged, and the sweep exits 1.
    exit_codes.append(3)
    args = ["sweep", "--algos", "sddpg", "--envs", "InvertedPendulum-v5", "--seeds", "0"]
    args += ["--steps", "10000", "--out", str(out), "--", "--on-divergence", "rollback"]
    capsys.readouterr()
    assert main(args) == 1
    printed = capsys.readouterr().out
    assert "diverged at step 9050 (" in printed and "(skipped" not in printed
    assert "1 runs: 0 ok, 1 diverged, 0 failed" in printed
    # Its folder removed, it runs again from step 0 and its old log is kept aside, unread.
    shutil.rmtree(run_dir)
    assert status() == "finished" and len(launched) == 4
    assert "step 9050" in (run_dir.parent / "seed-0.log.old").read_text()
    assert "diverged" not in log.read_text()


@pytest.mark.slow
def test_two_sweeps_over_one_folder_run_each_seed_once_and_end_complete(tmp_path):
    # Two sweeps started together over the same folder (a sweep launched twice): neither ever
    # runs a seed the other is running. Each seed is finished by exactly one of them, the other
    # skips it (at once, or after waiting for it), both end with status 0, and every run's
    # progress.csv is the one a single writer makes.
    import subprocess
    import sys

    def command(out):
        cmd = [sys.executable, "-m", "stackrl.cli", "sweep", "--algos", "td3", "--envs"]
        cmd += ["InvertedPendulum-v5", "--seeds", "0-2", "--steps", "600", "--out", str(out)]
        return [*cmd, "--workers", "1", *TRAIN]

    out = tmp_path / "shared"
    procs = [
        subprocess.Popen(command(out), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for _ in range(2)
    ]
    said = [p.communicate(timeout=900)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], said
    for seed in range(3):
        lines = [line for text in said for line in text.splitlines() if f"seed {seed} " in line]
        assert len(lines) == 2, said
        assert sum(" finished" in line for line in lines) == 1, lines
        assert sum(" skipped" in line for line in lines) == 1, lines
    alone = tmp_path / "alone"
    single = subprocess.run(command(alone), capture_output=True, text=True, timeout=900)
    assert single.returncode == 0, single.stdout
    for seed in range(3):
        rel = f"InvertedPendulum-v5/td3/seed-{seed}"
        rows = read_rows(out / rel / "progress.csv")
        steps = [int(r["step"]) for r in rows]
        assert steps == [150, 300, 450, 600], steps
        want = read_rows(alone / rel / "progress.csv")
        for row, ref in zip(rows, want, strict=True):
            for key in ("step", "eval_return_mean", "critic_loss", "train_episode_return"):
                assert row[key] == ref[key], (seed, key)


@pytest.mark.parametrize(
    "algos, extra, needle",
    [
        ("td3,sac", ["--", "--expl-noise", "0.1"], "after --: --expl-noise is a field of the det"),
        ("td3,sac", ["--", "--no-autotune"], "after --: --autotune is a field of the sac"),
        ("td3,sac+expl_noise=0.1", [], "--expl-noise=0.1 is a field of the deterministic"),
    ],
)
def test_a_sweep_refuses_another_family_s_field_before_any_run(
    tmp_path, capsys, algos, extra, needle
):
    # Each run would refuse it (it means nothing to that algorithm): the sweep says so at
    # once, with how to set it for some algorithms only, and starts nothing.
    out = tmp_path / "sweep"
    args = ["sweep", "--algos", algos, "--envs", "InvertedPendulum-v5", "--seeds", "0"]
    assert main([*args, "--steps", "100", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and not out.exists()
    if extra:
        assert "td3+expl_noise=0.2" in err
