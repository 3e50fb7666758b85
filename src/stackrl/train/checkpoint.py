"""The checkpoint format: a versioned state dict of arrays and plain values.

Format 3 (this one) is one ``.npz`` file, read with ``allow_pickle=False``: the entry ``meta``
holds a JSON document of every plain value (configuration, loop counters, RNG states, logged
running means), and each array (network and optimizer state, replay buffer, observation
statistics) is its own entry, referenced from the JSON by name. The learner's state is a state
dict (:func:`flax.serialization.to_state_dict`): nested dicts keyed by field and parameter
names, so no class of stackrl's is stored and renaming one breaks no checkpoint.

The snapshot, as :func:`write` takes it and :func:`read` returns it::

    format 3, family, config, state, obs_norm
    and, to resume: buffer, rng, env (MuJoCo's simulator state: its pickled bytes and its
    portable state arrays, or None), env_rng, last_eval, obs, loop (step, episodes, ..., acc:
    the running means as state dicts)

Formats 1 and 2 (pickles of the deterministic family's ``TrainState``, before the algorithm
interface) are still read and converted to this layout, by an unpickler that builds only arrays,
optax states and plain containers (:class:`SafeUnpickler`). The one pickle inside format 3 is
the MuJoCo simulator state (``env.mjdata``, ``pickle.dumps`` of MuJoCo's ``MjData``), which
:func:`stackrl.train.envs.restore` reads with the same restricted unpickler.
"""

from __future__ import annotations

import io
import json
import pickle
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from stackrl.algos.base import ConfigError
from stackrl.train.files import atomic_write_bytes

FORMAT = 3
FILE = "state.npz"
LEGACY_FILE = "state.pkl"  # formats 1 and 2


def checkpoint_path(run_dir: Path) -> Path:
    """Where a run directory keeps its (atomically written) checkpoint: ``checkpoint/state.npz``,
    or a run's format-2 ``checkpoint/state.pkl`` where only that exists."""
    folder = Path(run_dir) / "checkpoint"
    if not (folder / FILE).exists() and (folder / LEGACY_FILE).exists():
        return folder / LEGACY_FILE
    return folder / FILE


def write_path(run_dir: Path) -> Path:
    """Where a checkpoint of this format is written (``checkpoint/state.npz``)."""
    return Path(run_dir) / "checkpoint" / FILE


# -- the learner's state as a state dict ----------------------------------------------------------
def state_dict(state: Any) -> dict[str, Any]:
    """A learner's state (any pytree of arrays, NamedTuples included) as nested dicts of NumPy
    arrays keyed by names."""
    return serialization.to_state_dict(jax.device_get(state))


def _flat(tree: Any) -> dict[str, Any]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): leaf for path, leaf in leaves}


def load_state(template: Any, saved: dict[str, Any]) -> Any:
    """``saved`` (a :func:`state_dict`) put into the structure of ``template`` (the learner's
    fresh state); ConfigError unless every name, shape and dtype matches."""
    want, got = _flat(state_dict(template)), _flat(saved)
    mismatch = set(want) != set(got) or any(
        np.shape(want[k]) != np.shape(got[k])
        or np.asarray(want[k]).dtype != np.asarray(got[k]).dtype
        for k in want
    )
    if mismatch:
        raise ConfigError(
            "the checkpoint's networks do not match this configuration and environment "
            "(different observation/action sizes, layer sizes or algorithm family)"
        )
    restored = serialization.from_state_dict(template, saved)
    return jax.tree_util.tree_map(jax.numpy.asarray, restored)


# -- the file -----------------------------------------------------------------------------------
def _encode(obj: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(obj, dict):
        if not all(isinstance(k, str) for k in obj):
            raise TypeError(f"checkpoint dict keys must be strings, got {list(obj)[:3]}")
        return {k: _encode(v, arrays) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_encode(v, arrays) for v in obj]
    if isinstance(obj, bytes):
        name = f"a{len(arrays)}"
        arrays[name] = np.frombuffer(obj, np.uint8)
        return {"__bytes__": name}
    if isinstance(obj, np.ndarray | jax.Array):
        name = f"a{len(arrays)}"
        arrays[name] = np.asarray(obj)
        return {"__array__": name}
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    raise TypeError(f"a checkpoint holds arrays and plain values, not {type(obj).__name__}")


def _decode(obj: Any, arrays) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__array__"}:
            return arrays[obj["__array__"]]
        if set(obj) == {"__bytes__"}:
            return arrays[obj["__bytes__"]].tobytes()
        return {k: _decode(v, arrays) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v, arrays) for v in obj]
    return obj


def write(path: Path, snapshot: dict[str, Any]) -> None:
    """Write ``snapshot`` (format :data:`FORMAT`) to ``path`` atomically."""
    arrays: dict[str, np.ndarray] = {}
    meta = _encode({**snapshot, "format": FORMAT}, arrays)
    buf = io.BytesIO()
    text = json.dumps(meta).encode()
    np.savez(buf, meta=np.frombuffer(text, np.uint8), **arrays)
    atomic_write_bytes(Path(path), buf.getvalue())


def read(path: Path) -> dict[str, Any]:
    """A checkpoint of format 3, or of format 1 or 2 converted to it; ConfigError otherwise."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except FileNotFoundError:
        raise ConfigError(f"no saved agent at {path}") from None
    except OSError as exc:
        raise ConfigError(f"{path} cannot be read: {exc.strerror}") from None
    try:
        if magic.startswith(b"PK"):
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            snap = _decode(json.loads(arrays.pop("meta").tobytes()), arrays)
        else:
            snap = _read_legacy(path)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"{path} is not a stackrl checkpoint ({type(exc).__name__})") from None
    if not isinstance(snap, dict) or snap.get("format") != FORMAT:
        raise ConfigError(f"{path} is not a stackrl checkpoint of format {FORMAT} (or 1, 2)")
    if snap.get("last_eval") is not None:
        snap["last_eval"] = tuple(snap["last_eval"])
    return snap


# -- formats 1 and 2 ----------------------------------------------------------------------------
class _LegacyMean:
    """What the loop's running means (``stackrl.train.agent._Mean``) unpickle as."""


class _LegacyTrainState:
    """What the deterministic family's pickled TrainState unpickles as: a dict of its fields,
    as formats 1 (8 fields, with a PRNG key) and 2 (7 fields) wrote them."""

    def __new__(cls, *fields):
        names = ["actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"]
        names += ["key", "grad_steps"] if len(fields) == 8 else ["grad_steps"]
        return dict(zip(names, fields, strict=True))


# What a pickle read here may build: arrays, optimiser states and plain containers. Anything
# else (a function, a class of another package) is refused, so a crafted file cannot run code.
_SAFE_ROOTS = ("numpy", "optax")
_SAFE_BUILTINS = frozenset({"tuple", "list", "dict", "set", "frozenset", "slice", "complex"})


class SafeUnpickler(pickle.Unpickler):
    """An unpickler that builds only NumPy arrays, optax states, plain containers and the
    classes ``extra`` allows (``{module: {names}}``); anything else raises UnpicklingError."""

    def __init__(self, file, extra: dict[str, set[str]] | None = None):
        super().__init__(file)
        self.extra = extra or {}

    def find_class(self, module: str, name: str):
        if module.split(".")[0] in _SAFE_ROOTS or name in self.extra.get(module, ()):
            return super().find_class(module, name)
        if module == "builtins" and name in _SAFE_BUILTINS:
            return super().find_class(module, name)
        if module == "collections" and name == "OrderedDict":
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a pickle")


class _Unpickler(SafeUnpickler):
    def find_class(self, module: str, name: str):
        if (module, name) == ("stackrl.algos.learner", "TrainState"):
            return _LegacyTrainState
        if (module, name) == ("stackrl.train.agent", "_Mean"):
            return _LegacyMean
        return super().find_class(module, name)


def _read_legacy(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        snap = _Unpickler(f, extra={"mujoco._structs": {"MjData"}}).load()
    if not isinstance(snap, dict) or snap.get("format") not in (1, 2):
        raise ConfigError(f"{path} is not a stackrl checkpoint of format {FORMAT} (or 1, 2)")
    fields = dict(snap["state"])
    fields.pop("key", None)  # format 1's PRNG key: TD3's target noise now comes with the batch
    snap["state"] = {k: serialization.to_state_dict(v) for k, v in fields.items()}
    snap["family"] = "deterministic"
    loop = snap.get("loop")
    if loop is not None:
        means = []
        for old in loop["acc"]:
            sums, counts = dict(old.sums), dict(old.counts)
            if "d_norm" in counts:  # the actor-update count, then read from d_norm's
                sums["actor_updates"], counts["actor_updates"] = counts["d_norm"], counts["d_norm"]
            means.append({"sums": sums, "counts": counts})
        loop["acc"] = means
    snap["format"] = FORMAT
    return snap
