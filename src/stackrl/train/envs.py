"""Environment creation, checks of the spaces, and snapshots of the environment state."""

from __future__ import annotations

import importlib
import json
import pickle
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from stackrl.algos.config import ConfigError

DEFAULT_TIME_LIMIT = 1000


def parse_env_kwargs(text: str) -> dict[str, Any]:
    """``--env-kwargs`` is a JSON object, e.g. ``'{"ctrl_cost_weight": 0.05}'``."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--env-kwargs={text!r}: not valid JSON ({exc.msg})") from None
    if not isinstance(value, dict):
        raise ConfigError(f"--env-kwargs={text!r}: must be a JSON object like '{{\"key\": 1}}'")
    return value


def _from_module(spec: str, kwargs: dict[str, Any]) -> gym.Env:
    """``module.path:ClassOrFactory`` called with ``kwargs``."""
    module_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise ConfigError(
            f"--env={spec!r}: cannot import module {module_name!r} ({type(exc).__name__}: {exc})"
        ) from None
    factory = getattr(module, attr, None)
    if factory is None or not callable(factory):
        raise ConfigError(f"--env={spec!r}: {module_name} has no class or function {attr!r}")
    try:
        env = factory(**kwargs)
    except Exception as exc:
        raise ConfigError(
            f"--env={spec!r}: {attr}(**{kwargs}) failed: {type(exc).__name__}: {exc}"
        ) from None
    if not isinstance(env, gym.Env):
        raise ConfigError(
            f"--env={spec!r}: {attr}(...) returned {type(env).__name__}, not a gymnasium.Env"
        )
    return env


def has_time_limit(env: gym.Env) -> bool:
    return any(isinstance(w, gym.wrappers.TimeLimit) for w in _wrapper_chain(env))


def make_env(env_id: str, env_kwargs: str | dict[str, Any] = "{}") -> gym.Env:
    """A checked environment from a registered id or ``module:ClassOrFactory``.

    ``env_kwargs`` (a dict or a JSON object) go to ``gym.make`` or to the factory. An env
    without a time limit gets ``TimeLimit(1000)`` so that evaluation episodes end. The action
    space must be a bounded continuous Box; Dict/Tuple observations are flattened. Raises
    ConfigError with a clear message.
    """
    kwargs = parse_env_kwargs(env_kwargs) if isinstance(env_kwargs, str) else dict(env_kwargs)
    if ":" in env_id:
        env = _from_module(env_id, kwargs)
    else:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                env = gym.make(env_id, **kwargs)
        except gym.error.Error as exc:
            raise ConfigError(
                f"--env={env_id!r}: unknown or unavailable environment ({exc})"
            ) from None
        except Exception as exc:  # a registered env that fails to build (missing dependency, ...)
            raise ConfigError(
                f"--env={env_id!r}: could not be created: {type(exc).__name__}: {exc}"
            ) from None
    return prepare(env, env_id)


def prepare(env: gym.Env, name: str) -> gym.Env:
    """Give an env without a time limit ``TimeLimit(1000)`` (evaluation episodes must end),
    then check its spaces (:func:`check_spaces`)."""
    if not isinstance(env, gym.Env):
        raise ConfigError(f"env {name!r}: {type(env).__name__} is not a gymnasium.Env")
    if not has_time_limit(env):
        env = gym.wrappers.TimeLimit(env, max_episode_steps=DEFAULT_TIME_LIMIT)
    return check_spaces(env, name)


def check_spaces(env: gym.Env, name: str) -> gym.Env:
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        env.close()
        raise ConfigError(
            f"--env={name!r}: action space is {type(space).__name__}; stackrl needs a bounded "
            "continuous Box action space"
        )
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        env.close()
        raise ConfigError(
            f"--env={name!r}: action space {space} is unbounded; a bounded Box is required "
            "(wrap it with gymnasium.wrappers.ClipAction or RescaleAction)"
        )
    if len(space.shape) != 1:
        env.close()
        raise ConfigError(
            f"--env={name!r}: action space must be a 1-d Box, got shape {space.shape}"
        )
    obs_space = env.observation_space
    if isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1:
        return env
    try:
        flat = gym.wrappers.FlattenObservation(env)
        ok = isinstance(flat.observation_space, gym.spaces.Box)
        ok = ok and len(flat.observation_space.shape) == 1
    except Exception:
        ok = False
    if not ok:
        env.close()
        raise ConfigError(
            f"--env={name!r}: observation space {obs_space} cannot be flattened to a vector "
            "(Box, Dict/Tuple of Boxes and Discrete spaces can)"
        )
    return flat


def _wrapper_chain(env: gym.Env):
    while True:
        yield env
        if not hasattr(env, "env"):
            return
        env = env.env


class SnapshotUnreadable(Exception):
    """A snapshot's simulator state cannot be put back with the MuJoCo installed."""


def _state_components() -> dict[str, int]:
    """MuJoCo's elementary state components (``mjtState`` flags of one bit), by name."""
    import mujoco

    flags = {n[len("mjSTATE_") :]: int(v) for n, v in mujoco.mjtState.__members__.items()}
    return {n: v for n, v in flags.items() if n != "mjNSTATE" and v > 0 and v & (v - 1) == 0}


def snapshot(env: gym.Env) -> dict[str, Any] | None:
    """The environment's full state where stackrl knows how to take it (MuJoCo envs), else None.

    A snapshot holds the simulator state, the env's RNG and the time-limit counter, so that a
    resumed run continues the same episode bit for bit. The simulator state is kept twice:
    ``mjdata`` (``MjData`` pickled, exact, readable only by the MuJoCo version that wrote it,
    named in ``mujoco``) and ``state`` (each of MuJoCo's state components, ``mj_getState``, as
    float64 arrays by name), which any MuJoCo with the same components reads.
    """
    import mujoco

    base = env.unwrapped
    data = getattr(base, "data", None)
    if data is None or type(data).__name__ != "MjData":
        return None
    elapsed = [getattr(w, "_elapsed_steps", None) for w in _wrapper_chain(env)]
    rng = getattr(base, "_np_random", None)
    state = {}
    for name, flag in _state_components().items():
        values = np.empty(mujoco.mj_stateSize(base.model, flag), np.float64)
        mujoco.mj_getState(base.model, data, values, flag)
        state[name] = values
    return {
        "mjdata": pickle.dumps(data),
        "mujoco": mujoco.__version__,
        "state": state,
        "elapsed": elapsed,
        "np_random": None if rng is None else rng.bit_generator.state,
    }


def rng_state(env: gym.Env) -> dict | None:
    """The state of the env's own RNG (``np_random``), for any Gymnasium env that has one."""
    rng = getattr(env.unwrapped, "_np_random", None)
    return None if rng is None else rng.bit_generator.state


def set_rng_state(env: gym.Env, state: dict | None) -> None:
    if state is not None:
        env.unwrapped.np_random.bit_generator.state = state


def restore(env: gym.Env, snap: dict[str, Any]) -> str | None:
    """Put a snapshot from :func:`snapshot` back into a freshly reset env of the same id.

    Returns None when the state is back bit for bit (the MuJoCo that wrote it), or a note
    saying what differs when it came from the portable ``state`` written by another MuJoCo
    version: the integration state is exact, so the dynamics continue as they would have, but
    the quantities MuJoCo derives from it are recomputed for the current position, so a reward
    that reads them (a body's position before the step) may differ in the first step. Raises
    :class:`SnapshotUnreadable` when neither can be read (a checkpoint written before the
    portable state was kept, by another MuJoCo).
    """
    import io

    import mujoco

    from stackrl.train.checkpoint import SafeUnpickler

    base = env.unwrapped
    written_by = snap.get("mujoco")  # None: before the version was kept
    note = None
    if written_by in (None, mujoco.__version__):
        try:
            allowed = {"mujoco._structs": {"MjData", "MjModel"}}
            data = SafeUnpickler(io.BytesIO(snap["mjdata"]), extra=allowed).load()
        except pickle.UnpicklingError:  # not MuJoCo's: a refused class, a damaged file
            raise
        except Exception as err:  # MuJoCo refuses another version's model (ValueError in 4.2)
            data, why = None, f"MuJoCo {mujoco.__version__} cannot read its MjData: {err}"
    else:
        data, why = None, f"written by MuJoCo {written_by}, read by {mujoco.__version__}"
    if data is not None:
        mujoco.mj_copyData(base.data, base.model, data)
    elif snap.get("state") is None:
        raise SnapshotUnreadable(f"{why}, and it keeps no portable state")
    else:
        _set_state(base, snap["state"])
        note = (
            f"{why}: the simulator's integration state is restored exactly and what MuJoCo "
            "derives from it recomputed, so the first step's reward may differ"
        )
    for wrapper, value in zip(_wrapper_chain(env), snap["elapsed"], strict=False):
        if value is not None and hasattr(wrapper, "_elapsed_steps"):
            wrapper._elapsed_steps = value
    if snap["np_random"] is not None:
        base.np_random.bit_generator.state = snap["np_random"]
    return note


def _set_state(base, state: dict[str, np.ndarray]) -> None:
    """Check every component against this model first, then write them (nothing is written
    when one does not fit), then let MuJoCo derive the rest (``mj_forward``)."""
    import mujoco

    components = _state_components()
    unknown = sorted(n for n, v in state.items() if n not in components and len(v))
    if unknown:
        raise SnapshotUnreadable(f"it has state this MuJoCo does not know: {unknown}")
    put = []
    for name, flag in components.items():
        size = mujoco.mj_stateSize(base.model, flag)
        values = state.get(name)
        if values is None and size:
            raise SnapshotUnreadable(f"it has no {name} state, which this MuJoCo needs")
        if values is not None and len(values) != size:
            raise SnapshotUnreadable(f"its {name} state has {len(values)} values, not {size}")
        if size:
            put.append((flag, np.asarray(values, np.float64)))
    for flag, values in put:
        mujoco.mj_setState(base.model, base.data, values, flag)
    mujoco.mj_forward(base.model, base.data)
