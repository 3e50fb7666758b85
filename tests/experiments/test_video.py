from __future__ import annotations

import subprocess
import sys

import pytest

from tests.train.helpers import fast_agent


def _renderer_available() -> str | None:
    from stackrl.algos.config import ConfigError

    try:
        from stackrl.experiments.video import choose_mujoco_gl

        return choose_mujoco_gl()
    except ConfigError:
        return None


def test_evaluate_writes_a_video(tmp_path):
    backend = _renderer_available()
    if backend is None:
        pytest.skip("no offscreen renderer (EGL or OSMesa) on this machine")
    agent = fast_agent(seed=0)
    agent.attach(tmp_path / "run")
    agent.learn(1000)
    video = tmp_path / "eval.mp4"
    # A fresh process, as a user runs it: the backend is chosen before MuJoCo loads.
    proc = subprocess.run(
        [sys.executable, "-m", "stackrl.cli", "evaluate", str(tmp_path / "run"),
         "--episodes", "1", "--video", str(video)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "mean_return=" in proc.stdout.strip().splitlines()[-1]
    assert video.exists() and video.stat().st_size > 1000
    import imageio.v2 as imageio

    frames = imageio.mimread(video, memtest=False)
    assert len(frames) >= 2 and frames[0].ndim == 3
