"""Shared fixtures: tiny environments registered for tests, quiet warnings."""

from __future__ import annotations

import atexit
import importlib.util
import os
import shutil
import tempfile
import warnings
from pathlib import Path

# One persistent JAX compilation cache for the whole suite and the processes it starts: most
# tests build an agent of the same shapes, and compiling its update is most of a short run's
# time (a 150-step `stackrl train` run: 22 s cold, 8 s with the cache warm). The cache is
# keyed by the compiled program, so a hit is the same executable. A cache set by the caller
# is kept; the suite's own is removed at exit. pytest-xdist's workers inherit the controller's
# variables, so they share one cache; a size limit turns on JAX's file lock around each read
# and write (without it a worker could read an entry another is still writing).
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="stackrl-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(16 * 2**30))

import gymnasium as gym
import numpy as np
import pytest


class UnboundedActionEnv(gym.Env):
    """A 1-d environment whose action space is unbounded (must be refused)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}


if "StackrlUnbounded-v0" not in gym.registry:
    gym.register("StackrlUnbounded-v0", entry_point=UnboundedActionEnv, max_episode_steps=10)


@pytest.fixture
def load_benchmark():
    """``load_benchmark("suite_cpu")``: the module benchmarks/suite_cpu.py (not a package)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def load(name: str):
        path = os.path.join(root, "benchmarks", f"{name}.py")
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        yield


class DictObsEnv(gym.Env):
    """Dict observations (flattened by stackrl) and a bounded action; ends after 20 steps."""

    observation_space = gym.spaces.Dict(
        {"pos": gym.spaces.Box(-1.0, 1.0, (2,), np.float32), "vel": gym.spaces.Box(-1, 1, (1,))}
    )
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        obs = self.observation_space.sample()
        return obs, -float(np.square(action).sum()), False, self.t >= 20, {}


class SequenceObsEnv(DictObsEnv):
    """An observation space that has no fixed-size flat form (must be refused)."""

    observation_space = gym.spaces.Sequence(gym.spaces.Discrete(3))


for _name, _cls in [("StackrlDictObs-v0", DictObsEnv), ("StackrlSequenceObs-v0", SequenceObsEnv)]:
    if _name not in gym.registry:
        gym.register(_name, entry_point=_cls)


# Where the suite's CPU goes: with STACKRL_TEST_CPU_LOG=PATH each test appends a line
# "cpu_seconds<TAB>start<TAB>end<TAB>worker<TAB>nodeid" to PATH: the user + system time of
# the test's process and of the children it waited for, and its wall-clock start and end
# (Unix time) on its pytest-xdist worker. Unlike --durations' wall time, the CPU time does not
# grow when another worker shares the cores, so cuts can be judged on a noisy machine; the
# start and end times show when a worker sat idle.
_cpu_log = os.environ.get("STACKRL_TEST_CPU_LOG")
if _cpu_log:
    import resource
    import time

    def _cpu_seconds() -> float:
        s, c = (
            resource.getrusage(resource.RUSAGE_SELF),
            resource.getrusage(resource.RUSAGE_CHILDREN),
        )
        return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        cpu, start = _cpu_seconds(), time.time()
        yield
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(_cpu_log, "a") as f:
            f.write(
                f"{_cpu_seconds() - cpu:.2f}\t{start:.2f}\t{time.time():.2f}\t{worker}"
                f"\t{item.nodeid}\n"
            )


# The fast tier (`make test-fast`): the tests listed in tests/slow_tests.txt, measured by
# benchmarks/suite_cpu.py --write-slow, are marked slow like the ones marked by hand; a test
# missing from the list (a new one) runs in both tiers until the list is regenerated.
_SLOW_LIST = Path(__file__).with_name("slow_tests.txt")


def pytest_collection_modifyitems(config, items):
    if not _SLOW_LIST.exists():
        return
    listed = {
        line.strip()
        for line in _SLOW_LIST.read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    for item in items:
        if item.nodeid in listed:
            item.add_marker(pytest.mark.slow)
