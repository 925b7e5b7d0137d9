"""Uniform random actions in a batch of envs, scanned on the device: the one
rollout loop behind obs_range.py, blowup_probe.py and physics_check.py's (and so
solver_probe.py's) random rollouts; each of them reduces its arrays its own way."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def random_rollout(env, batch: int, steps: int, reset_key, action_key,
                   restart: bool = False):
    """`steps` uniform random actions in [-1, 1] in `batch` envs reset with
    `reset_key`. Returns numpy arrays [steps, batch]: each step's max |obs| entry,
    whether the observation is finite, and the reward. Without `restart` episodes
    never reset (a blow-up keeps going); with it an env whose step ends its
    episode (done > 0) restarts from its own first state."""
    start, _ = jax.vmap(env.reset)(jax.random.split(reset_key, batch))

    def body(state, k):
        a = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
        state, obs, reward, done = jax.vmap(env.step)(state, a)
        if restart:
            state = jax.tree_util.tree_map(
                lambda f, s: jnp.where(done.reshape((-1,) + (1,) * (s.ndim - 1)) > 0, f, s),
                start, state)
        return state, (jnp.max(jnp.abs(obs), -1), jnp.all(jnp.isfinite(obs), -1), reward)

    run = jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, steps))[1])
    return tuple(np.asarray(x) for x in run(start, action_key))
