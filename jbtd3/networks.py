"""Actor and critic ensemble as plain MLPs over parameter pytrees.

Parameters are a list of {"w": [in, out], "b": [out]} layers, so `apply` needs
no module object and every function here jits and vmaps as it is. The K critics
are one ensemble: their parameters carry a leading [K] axis and are applied with
one vmap (one batched matmul per layer, not K).

Initialization follows the PyTorch nn.Linear default used by the TD3 reference
code: weights and biases uniform in +-1/sqrt(fan_in).

The SAC actor is the same MLP with 2*A outputs (mean, log_std) wrapped in
`GaussianActor`. The wrapper type is part of the pytree structure, so it is a
static flag that survives jit, vmap, scan, tree_map and checkpoints:
`actor_apply` (evaluation, bias probe, render) gives any actor's deterministic
action without a config. (The algorithm itself is chosen by the agent's type,
update.py.)
"""

from __future__ import annotations

import math
from typing import NamedTuple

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


# Range of the Gaussian actor's log-std, reached by a tanh squash (smooth, so the
# log-std head keeps its gradient everywhere, unlike a hard clip).
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class GaussianActor(NamedTuple):
    """SAC actor parameters: MLP layers with a final layer of 2*A outputs."""

    layers: Params


def is_stochastic(params: Params) -> bool:
    """Static (pytree-structure) test: True for a `GaussianActor`."""
    return isinstance(params, GaussianActor)


def actor_init(key, obs_size: int, action_size: int, hidden: tuple[int, ...],
               stochastic: bool = False) -> Params:
    """Deterministic actor (A outputs), or a `GaussianActor` (2*A) if stochastic."""
    if stochastic:
        return GaussianActor(mlp_init(key, (obs_size, *hidden, 2 * action_size)))
    return mlp_init(key, (obs_size, *hidden, action_size))


def gaussian_apply(params: GaussianActor, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pre-tanh Gaussian: obs [..., O] -> (mean [..., A], log_std [..., A]),
    log_std squashed into [LOG_STD_MIN, LOG_STD_MAX]."""
    mean, raw = jnp.split(mlp_apply(params.layers, obs), 2, axis=-1)
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw) + 1.0)
    return mean, log_std


def actor_apply(params: Params, obs: jax.Array) -> jax.Array:
    """Deterministic policy: obs [..., O] -> action [..., A] in [-1, 1];
    tanh(mean) for a `GaussianActor`."""
    if isinstance(params, (QPolicy, QEnsemble)):  # discrete: one-hot greedy action
        return greedy_action(params, obs)
    if is_stochastic(params):
        return jnp.tanh(gaussian_apply(params, obs)[0])
    return jnp.tanh(mlp_apply(params, obs))


def critic_init(key, obs_size: int, action_size: int, hidden: tuple[int, ...], k: int) -> Params:
    """K critics stacked on a leading axis."""
    sizes = (obs_size + action_size, *hidden, 1)
    return jax.vmap(lambda kk: mlp_init(kk, sizes))(jax.random.split(key, k))


def critic_apply(params: Params, obs: jax.Array, action: jax.Array) -> jax.Array:
    """All K critics: obs [B, O], action [B, A] -> Q [K, B]. For a discrete
    `QEnsemble`, Q_k(s, argmax(action)) (the action as a score vector)."""
    if isinstance(params, QEnsemble):
        q = q_values(params, obs)  # [K, B, A]
        if action.shape != q.shape[1:]:  # an index vector [B] would argmax over B
            raise ValueError(f"a Q ensemble reads actions as scores of shape {q.shape[1:]} "
                             f"(one-hot or noise), got {action.shape}")
        idx = jnp.argmax(action, axis=-1)
        return jnp.take_along_axis(q, jnp.broadcast_to(idx[None, ..., None],
                                                       q.shape[:-1] + (1,)), axis=-1)[..., 0]
    x = jnp.concatenate([obs, action], axis=-1)
    return jax.vmap(lambda p: mlp_apply(p, x)[..., 0])(params)


# ------------------------------------------------------------------ discrete actions
# A discrete agent (update.py's DQN family) has K Q networks obs -> Q [A], one
# output per action. Actions travel through the trainer as vectors of A scores
# (a one-hot from the agent, uniform noise in the warm-up) and an env or a
# critic reads the action index as their argmax (envs.gymnax_env): the replay
# buffer, evaluation and beta update stay those of the continuous path.
class QEnsemble(NamedTuple):
    """K discrete-action Q networks, layers with a leading [K] axis."""

    layers: Params


class QPolicy(NamedTuple):
    """The greedy policy of a `QEnsemble`: argmax_a of the mean over its nets."""

    layers: Params


def q_init(key, obs_size: int, n_actions: int, hidden: tuple[int, ...], k: int,
           grid: tuple[int, int, int] | None = None, conv: int = 0) -> QEnsemble:
    """K Q networks obs [O] -> Q [A], stacked on a leading axis. With `conv`
    filters and a `grid` (H, W, C) observation, each net starts with a 3x3
    stride-1 valid convolution and a ReLU (MinAtar's DQN torso), whose
    (H-2)(W-2)conv outputs feed the hidden layers."""

    def one(kk):
        if not conv:
            return mlp_init(kk, (obs_size, *hidden, n_actions))
        h, w, c = grid
        k_conv, k_mlp = jax.random.split(kk)
        kw, kb = jax.random.split(k_conv)
        bound = 1.0 / jnp.sqrt(9 * c)  # PyTorch's Conv2d default, fan_in = 3 * 3 * C
        torso = {"conv_w": jax.random.uniform(kw, (3, 3, c, conv), minval=-bound, maxval=bound),
                 "conv_b": jax.random.uniform(kb, (conv,), minval=-bound, maxval=bound)}
        return [torso, *mlp_init(k_mlp, ((h - 2) * (w - 2) * conv, *hidden, n_actions))]

    return QEnsemble(jax.vmap(one)(jax.random.split(key, k)))


def conv_torso(torso: dict, obs: jax.Array) -> jax.Array:
    """ReLU(3x3 valid conv) of square grid observations, flattened:
    obs [..., H*W*C] (H = W, C = conv_w's input channels) -> [..., (H-2)(W-2)F]."""
    c = torso["conv_w"].shape[2]
    side = math.isqrt(obs.shape[-1] // c)
    assert side * side * c == obs.shape[-1], "conv_torso: obs is not a square H x H x C grid"
    lead = obs.shape[:-1]
    x = obs.reshape((-1, side, side, c))
    y = jax.lax.conv_general_dilated(x, torso["conv_w"], (1, 1), "VALID",
                                     dimension_numbers=("NHWC", "HWIO", "NHWC"))
    y = jax.nn.relu(y + torso["conv_b"])
    return y.reshape(lead + (-1,))


def _q_apply(layers: Params, obs: jax.Array) -> jax.Array:
    """One Q net, with its conv torso where its first layer is one (static test)."""
    if "conv_w" in layers[0]:
        return mlp_apply(layers[1:], conv_torso(layers[0], obs))
    return mlp_apply(layers, obs)


def q_values(params: QEnsemble | QPolicy, obs: jax.Array) -> jax.Array:
    """All K nets' Q of every action: obs [..., O] -> [K, ..., A]."""
    return jax.vmap(lambda p: _q_apply(p, obs))(params.layers)


def greedy_action(params: QEnsemble | QPolicy, obs: jax.Array) -> jax.Array:
    """One-hot of argmax_a mean_k Q_k(s, a): obs [..., O] -> [..., A]."""
    q = jnp.mean(q_values(params, obs), axis=0)
    return jax.nn.one_hot(jnp.argmax(q, axis=-1), q.shape[-1], dtype=q.dtype)
