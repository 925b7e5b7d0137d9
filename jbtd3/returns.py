"""Discounted returns and episode bookkeeping by reverse (parallel) scans over end masks."""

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
    if jnp.ndim(rewards) not in (1, 2):
        raise ValueError(f"discounted_returns: rewards has shape {jnp.shape(rewards)}; "
                         "expected [T] or [T, N]")
    axes = "T" if jnp.ndim(rewards) == 1 else "TN"
    check_shapes("discounted_returns", rewards=(rewards, axes), ends=(ends, axes))
    rewards = jnp.asarray(rewards, jnp.float32)
    cont = gamma * (1.0 - jnp.asarray(ends, jnp.float32))

    # Step t is the affine map x -> r_t + c_t x and G_t = f_t(f_{t+1}(...(0))):
    # maps compose associatively, so a parallel scan (log T depth) replaces the
    # T sequential steps of lax.scan (NOTES.md 19).
    def compose(later, earlier):  # earlier o later
        c_l, r_l = later
        c_e, r_e = earlier
        return c_e * c_l, r_e + c_e * r_l

    _, g = jax.lax.associative_scan(compose, (cont, rewards), reverse=True)
    return g


def next_end(ends: jax.Array, times: jax.Array, never: int) -> jax.Array:
    """For each step, the time of the first episode end at or after it.

    ends: [T] or [T, N]; times: [T] absolute time of each row; `never` where no
    end follows within the window (the episode is still running).
    """
    chex.assert_rank([ends, times], [{1, 2}, 1])
    chex.assert_equal_shape_prefix([ends, times], 1)
    ends = jnp.asarray(ends) > 0
    n = ends.shape[0]
    index = jnp.arange(n, dtype=jnp.int32).reshape((n,) + (1,) * (ends.ndim - 1))
    # the first end's index at or after each step: a reverse running min (parallel)
    first = jax.lax.cummin(jnp.where(ends, index, n), axis=0, reverse=True)
    found = jnp.take(times, jnp.minimum(first, n - 1))
    return jnp.where(first < n, found, jnp.asarray(never, times.dtype))
