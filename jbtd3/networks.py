"""Actor and critic ensemble as plain MLPs over parameter pytrees.

Parameters are a list of {"w": [in, out], "b": [out]} layers, so `apply` needs
no module object and every function here jits and vmaps as it is. The K critics
are one ensemble: their parameters carry a leading [K] axis and are applied with
one vmap (one batched matmul per layer, not K).

Initialization follows the PyTorch nn.Linear default used by the TD3 reference
code: weights and biases uniform in +-1/sqrt(fan_in).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jbtd3.types import Params


def mlp_init(key: jax.Array, sizes: tuple[int, ...]) -> Params:
    layers = []
    keys = jax.random.split(key, len(sizes) - 1)
    for k, fan_in, fan_out in zip(keys, sizes[:-1], sizes[1:]):
        kw, kb = jax.random.split(k)
        bound = 1.0 / jnp.sqrt(fan_in)
        layers.append(
            {
                "w": jax.random.uniform(kw, (fan_in, fan_out), minval=-bound, maxval=bound),
                "b": jax.random.uniform(kb, (fan_out,), minval=-bound, maxval=bound),
            }
        )
    return layers


def mlp_apply(params: Params, x: jax.Array) -> jax.Array:
    for layer in params[:-1]:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x @ params[-1]["w"] + params[-1]["b"]


def actor_init(key, obs_size: int, action_size: int, hidden: tuple[int, ...]) -> Params:
    return mlp_init(key, (obs_size, *hidden, action_size))


def actor_apply(params: Params, obs: jax.Array) -> jax.Array:
    """Deterministic policy: obs [..., O] -> action [..., A] in [-1, 1]."""
    return jnp.tanh(mlp_apply(params, obs))


def critic_init(key, obs_size: int, action_size: int, hidden: tuple[int, ...], k: int) -> Params:
    """K critics stacked on a leading axis."""
    sizes = (obs_size + action_size, *hidden, 1)
    return jax.vmap(lambda kk: mlp_init(kk, sizes))(jax.random.split(key, k))


def critic_apply(params: Params, obs: jax.Array, action: jax.Array) -> jax.Array:
    """All K critics: obs [B, O], action [B, A] -> Q [K, B]."""
    x = jnp.concatenate([obs, action], axis=-1)
    return jax.vmap(lambda p: mlp_apply(p, x)[..., 0])(params)
