"""Deterministic policy evaluation: episodes rolled out in parallel in one scan."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jbtd3 import networks
from jbtd3.envs import Env


def evaluate(env: Env, actor, key, n_episodes: int, episode_length: int) -> jax.Array:
    """Undiscounted returns [n_episodes] of the deterministic policy pi(s).

    Every episode runs for at most `episode_length` steps; rewards after an
    episode's termination are masked out (the env keeps stepping, unused).
    """
    state, obs = jax.vmap(env.reset)(jax.random.split(key, n_episodes))

    def body(carry, _):
        state, obs, alive, total = carry
        action = networks.actor_apply(actor, obs)
        state, obs, reward, terminated = jax.vmap(env.step)(state, action)
        total = total + jnp.where(alive, reward, 0.0)
        alive = alive & (terminated == 0)
        return (state, obs, alive, total), None

    init = (state, obs, jnp.ones((n_episodes,), bool), jnp.zeros((n_episodes,)))
    (_, _, _, total), _ = jax.lax.scan(body, init, None, length=episode_length)
    return total
