"""One writer per run directory (stackrl.train.lock): refused at once, never stale."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from stackrl.algos.config import ConfigError
from stackrl.train.agent import checkpoint_path
from stackrl.train.lock import LOCK_NAME, RunLock, holder
from tests.train.helpers import fast_agent, read_rows

TRAIN = [sys.executable, "-m", "stackrl.cli", "train", "--preset", "paper", "--no-progress"]
TRAIN += ["--no-tensorboard", "--start-steps", "500", "--update-after", "500"]
TRAIN += ["--eval-every", "1000", "--eval-episodes", "2"]

# A child that tries the lock of sys.argv[1] and prints what happened.
TRY_LOCK = """
import sys
from stackrl.train.lock import RunDirInUse, RunLock
try:
    RunLock.acquire(sys.argv[1])
    print("acquired")
except RunDirInUse as exc:
    print("refused:", exc)
"""


def try_lock(run_dir, **kwargs) -> str:
    done = subprocess.run(
        [sys.executable, "-c", TRY_LOCK, str(run_dir)],
        capture_output=True,
        text=True,
        timeout=120,
        **kwargs,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_the_lock_refuses_another_process_and_is_free_once_released(tmp_path):
    lock = RunLock.acquire(tmp_path)
    info = holder(tmp_path)
    assert info["pid"] == os.getpid() and info["host"] and info["started"]
    said = try_lock(tmp_path)
    assert said.startswith("refused:") and str(tmp_path) in said and f"pid {os.getpid()}" in said
    # The same process shares its lock (one process is one writer) ...
    again = RunLock.acquire(tmp_path)
    again.release()
    assert try_lock(tmp_path).startswith("refused:")  # ... and holds it until the last release
    lock.release()
    assert try_lock(tmp_path) == "acquired"


def test_a_child_handed_the_lock_adopts_it_and_others_are_still_refused(tmp_path):
    lock = RunLock.acquire(tmp_path)
    try:
        assert try_lock(tmp_path, pass_fds=(lock.fd,), env=lock.child_env()) == "acquired"
        assert try_lock(tmp_path).startswith("refused:")  # not handed it
        other = tmp_path / "other"
        other.mkdir()  # the handed descriptor is for another directory's lock: not adopted
        RunLock.acquire(other).release()
        held_other = RunLock.acquire(other)
        try:
            env = lock.child_env()
            assert try_lock(other, pass_fds=(lock.fd,), env=env).startswith("refused:")
        finally:
            held_other.release()
    finally:
        lock.release()


def test_an_agent_holds_its_run_directory_from_attach_to_close(tmp_path):
    agent = fast_agent("td3", seed=0, steps=1000)
    agent.attach(tmp_path / "run")
    assert holder(tmp_path / "run")["pid"] == os.getpid()
    assert try_lock(tmp_path / "run").startswith("refused:")
    with pytest.raises(ConfigError, match="already attached"):
        agent.attach(tmp_path / "elsewhere")
    assert not (tmp_path / "elsewhere").exists()
    agent.learn()
    assert try_lock(tmp_path / "run").startswith("refused:")  # learn() ended; still attached
    agent.close()
    assert try_lock(tmp_path / "run") == "acquired"


def wait_for(predicate, proc, seconds=180):
    deadline = time.monotonic() + seconds
    while not predicate():
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


@pytest.mark.slow
def test_a_second_train_on_a_directory_in_use_is_refused_and_the_first_is_untouched(tmp_path):
    out = tmp_path / "run"
    cmd = [*TRAIN, "--algo", "td3", "--seed", "0", "--steps", "200000", "--out", str(out)]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: (holder(out) or {}).get("pid") == first.pid, first)
        for extra in ([], ["--resume"]):
            second = subprocess.run([*cmd, *extra], capture_output=True, text=True, timeout=120)
            assert second.returncode == 2, second.stderr
            err = second.stderr.strip()
            assert len(err.splitlines()) == 1 and "Traceback" not in err, err
            assert f"--out={str(out)!r} is in use by pid {first.pid} on " in err, err
            assert "started 20" in err, err
        assert first.poll() is None  # still the only writer, still running
        first.send_signal(signal.SIGTERM)  # it saves where it is and exits
        said = first.communicate(timeout=120)[0]
        assert first.returncode == 143, said
    finally:
        if first.poll() is None:
            first.kill()
    steps = [int(r["step"]) for r in read_rows(out / "progress.csv")]
    assert steps == list(range(1000, 1000 * len(steps) + 1, 1000)), steps


@pytest.mark.slow
def test_a_sigkilled_holder_leaves_no_stale_lock_and_its_run_resumes(tmp_path):
    out = tmp_path / "run"
    cmd = [*TRAIN, "--algo", "td3", "--seed", "1", "--steps", "4000", "--out", str(out)]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: checkpoint_path(out).exists(), first)
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=60)
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == first.pid  # the file stays
    resumed = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    steps = [int(r["step"]) for r in read_rows(out / "progress.csv")]
    assert steps == sorted(set(steps)) and steps[-1] == 4000, steps
