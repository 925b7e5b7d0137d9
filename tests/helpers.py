"""Shared test fixtures: an agent and a random batch on the point env's shapes."""

import jax
import jax.numpy as jnp

from jbtd3 import resolve
from jbtd3.types import Transition
from jbtd3.update import init_agent


def agent_and_batch(algo="btd3", B=32, **over):
    cfg = resolve({"env": "point", "algo": algo, "batch_size": B, "warmup_steps": B, **over})
    agent = init_agent(jax.random.PRNGKey(0), 4, 2, cfg)
    k = jax.random.split(jax.random.PRNGKey(1), 6)
    batch = Transition(
        obs=jax.random.normal(k[0], (B, 4)),
        action=jax.random.uniform(k[1], (B, 2), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (B,)),
        next_obs=jax.random.normal(k[3], (B, 4)),
        terminal=jax.random.bernoulli(k[4], 0.2, (B,)).astype(jnp.float32),
        done=jnp.zeros((B,)),
    )
    return cfg, agent, batch
