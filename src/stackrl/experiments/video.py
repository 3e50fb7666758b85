"""Offscreen video of evaluation episodes (MuJoCo through EGL or OSMesa), written as MP4.

The rendering backend must be chosen before MuJoCo is imported, so it is probed in a
subprocess: the first of ``egl``, ``osmesa`` that renders a frame is used, unless
``MUJOCO_GL`` is already set.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from stackrl.algos.config import ConfigError

_PROBE = (
    "import gymnasium as gym;"
    "e = gym.make('InvertedPendulum-v5', render_mode='rgb_array', width=32, height=32);"
    "e.reset(seed=0); assert e.render().shape == (32, 32, 3)"
)


def choose_mujoco_gl() -> str:
    """Set ``MUJOCO_GL`` to a backend that works here, or raise ConfigError naming packages."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    for backend in ("egl", "osmesa"):
        env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
        try:
            ok = (
                subprocess.run(
                    [sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=120
                ).returncode
                == 0
            )
        except subprocess.TimeoutExpired:
            ok = False
        if ok:
            os.environ["MUJOCO_GL"] = backend
            os.environ["PYOPENGL_PLATFORM"] = backend
            return backend
    raise ConfigError(
        "--video: no offscreen renderer works here; install EGL (Debian: apt-get install "
        "libegl1) or OSMesa (apt-get install libosmesa6), or set MUJOCO_GL"
    )


def record(agent, path: Path, episodes: int, seed: int) -> tuple[float, float, int]:
    """Run ``episodes`` deterministic episodes on a rendering copy of the agent's env and write
    them to ``path`` (MP4). Returns (mean return, std return, frames)."""
    import numpy as np

    try:
        import imageio.v2 as imageio
    except ImportError:
        raise ConfigError("--video needs imageio: pip install 'stackrl[video]'") from None
    from stackrl.train.agent import run_episode
    from stackrl.train.envs import make_env

    cfg = agent.cfg
    env = make_env(cfg.env, {**_kwargs(cfg.env_kwargs), "render_mode": "rgb_array"})
    frames: list = []
    returns = [run_episode(env, agent.act, seed + ep, frames) for ep in range(episodes)]
    fps = int(env.metadata.get("render_fps", 30))
    env.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimwrite(path, [np.asarray(f) for f in frames], fps=fps, macro_block_size=1)
    return float(np.mean(returns)), float(np.std(returns)), len(frames)


def _kwargs(text: str) -> dict:
    import json

    return json.loads(text)
