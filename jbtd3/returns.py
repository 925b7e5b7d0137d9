"""Discounted returns and episode bookkeeping by reverse scans over end masks."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from jbtd3.types import check_shapes


def discounted_returns(rewards: jax.Array, ends: jax.Array, gamma) -> jax.Array:
    """G_t = r_t + gamma * (1 - end_t) * G_{t+1}, with G_T = 0 past the end.

    rewards, ends: [T] or [T, N], time first; ends[t] = 1 when the episode ended
    after step t (termination or time limit: both end the observed return).
    """
    axes = "T" if jnp.ndim(rewards) == 1 else "TN"
    check_shapes("discounted_returns", rewards=(rewards, axes), ends=(ends, axes))
    rewards = jnp.asarray(rewards, jnp.float32)
    cont = gamma * (1.0 - jnp.asarray(ends, jnp.float32))

    def body(g_next, x):
        r_t, c_t = x
        g = r_t + c_t * g_next
        return g, g

    _, g = jax.lax.scan(body, jnp.zeros(rewards.shape[1:]), (rewards, cont), reverse=True)
    return g


def next_end(ends: jax.Array, times: jax.Array, never: int) -> jax.Array:
    """For each step, the time of the first episode end at or after it.

    ends: [T] or [T, N]; times: [T] absolute time of each row; `never` where no
    end follows within the window (the episode is still running).
    """
    chex.assert_rank([ends, times], [{1, 2}, 1])
    chex.assert_equal_shape_prefix([ends, times], 1)
    ends = jnp.asarray(ends) > 0
    times = jnp.broadcast_to(times.reshape(times.shape + (1,) * (ends.ndim - 1)), ends.shape)

    def body(nxt, x):
        e_t, time_t = x
        cur = jnp.where(e_t, time_t, nxt)
        return cur, cur

    init = jnp.full(ends.shape[1:], never, dtype=times.dtype)
    _, out = jax.lax.scan(body, init, (ends, times), reverse=True)
    return out
