"""Actor and critic MLPs (Flax linen) and a NumPy mirror of the actor for fast acting.

The actor maps observations to actions inside the action box:
``a = center + half_range * tanh(f(s))``. The critic maps ``(s, a)`` to a scalar.
Several critics (TD3's twin) are one parameter pytree with a leading ensemble axis.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


class MLP(nn.Module):
    """ReLU MLP; the last layer is linear. Layers are named ``Dense_0 .. Dense_k``."""

    hidden: Sequence[int]
    out_dim: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for size in self.hidden:
            x = nn.relu(nn.Dense(size)(x))
        return nn.Dense(self.out_dim)(x)


class Actor(nn.Module):
    """Deterministic policy ``pi_theta(s)`` squashed into ``[low, high]``."""

    hidden: Sequence[int]
    act_dim: int
    center: Sequence[float]
    half_range: Sequence[float]

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        raw = MLP(self.hidden, self.act_dim, name="net")(obs)
        center = jnp.asarray(self.center, dtype=raw.dtype)
        half = jnp.asarray(self.half_range, dtype=raw.dtype)
        return center + half * jnp.tanh(raw)


class Critic(nn.Module):
    """State-action value ``Q_w(s, a)``, shape ``(B,)``."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, act: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, act], axis=-1)
        return MLP(self.hidden, 1, name="net")(x)[..., 0]


def numpy_actor(params, center: np.ndarray, half_range: np.ndarray):
    """Return ``f(obs) -> action`` evaluating the actor in NumPy float32.

    One environment step needs one tiny forward pass; NumPy does it in a few microseconds,
    without a device dispatch. Parameters are copied once per call of this function.
    """
    net = params["params"]["net"]
    layers = []
    i = 0
    while f"Dense_{i}" in net:
        layer = net[f"Dense_{i}"]
        layers.append(
            (np.asarray(layer["kernel"], np.float32), np.asarray(layer["bias"], np.float32))
        )
        i += 1
    center = np.asarray(center, np.float32)
    half = np.asarray(half_range, np.float32)

    def act(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        for kernel, bias in layers[:-1]:
            x = np.maximum(x @ kernel + bias, 0.0)
        kernel, bias = layers[-1]
        return center + half * np.tanh(x @ kernel + bias)

    return act
