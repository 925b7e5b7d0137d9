"""Replay buffer living in the train state: pure init / add / sample / recent.

Time-major ring: `data` leaves are [R + 1, E, ...]; each `add` writes one row
(the E transitions of one vectorized step) at `rows % R`. Row R is scratch: a
skipped `add` writes there, so no branch or read-back is needed (either would
make XLA copy the whole buffer every step). Sampling draws flat indices
uniformly over the filled R' x E entries: O(batch) per sample. A wrong row
shape or a bad size fails at trace time with a chex message.
"""

from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from jbtd3.types import Transition


class ReplayState(NamedTuple):
    """Time-major ring buffer: row r holds the num_envs transitions of one step."""

    data: Transition  # leaves [R + 1, E, ...]
    rows: jax.Array  # [], int32: rows ever added (write position = rows % R)


def init(example_row: Transition, capacity_rows: int) -> ReplayState:
    """example_row: one row, leaves [E, ...]; storage is allocated once, zeroed."""
    chex.assert_scalar_positive(capacity_rows)
    chex.assert_rank(example_row.reward, 1)
    chex.assert_tree_shape_prefix(example_row, example_row.reward.shape)
    data = jax.tree_util.tree_map(
        lambda x: jnp.zeros((capacity_rows + 1,) + x.shape, x.dtype), example_row
    )
    return ReplayState(data=data, rows=jnp.int32(0))


def capacity(buf: ReplayState) -> int:
    return buf.data.reward.shape[0] - 1


def add(buf: ReplayState, row: Transition, skip=False) -> ReplayState:
    """Write one row (leaves [E, ...], the buffer's row shapes) at `rows % R`;
    with `skip` (a traced bool) the row goes to the scratch row and the buffer's
    contents and count stay as they were."""
    jax.tree_util.tree_map(lambda store, x: chex.assert_shape(x, store.shape[1:]), buf.data, row)
    pos = jnp.where(skip, capacity(buf), buf.rows % capacity(buf))

    def put(store, x):
        return jax.lax.dynamic_update_index_in_dim(store, x.astype(store.dtype), pos, 0)

    data = jax.tree_util.tree_map(put, buf.data, row)
    return ReplayState(data=data, rows=buf.rows + jnp.where(skip, 0, 1).astype(jnp.int32))


def sample(buf: ReplayState, key: jax.Array, batch_size: int) -> Transition:
    """Uniform over stored transitions (with replacement): leaves [B, ...]."""
    chex.assert_scalar_positive(batch_size)
    r1, e = buf.data.reward.shape[:2]
    filled = jnp.minimum(buf.rows, r1 - 1) * e
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(filled, 1))
    return jax.tree_util.tree_map(lambda x: x.reshape((r1 * e,) + x.shape[2:])[idx], buf.data)


def recent(buf: ReplayState, n_rows: int) -> tuple[Transition, jax.Array]:
    """The last n_rows (<= capacity) rows in time order (oldest first) and their
    absolute row numbers [n_rows] (negative where nothing was written yet)."""
    chex.assert_scalar_positive(n_rows)
    if n_rows > capacity(buf):
        raise AssertionError(
            f"replay.recent: {n_rows} rows asked of a buffer of {capacity(buf)}")
    absolute = buf.rows - n_rows + jnp.arange(n_rows)
    idx = absolute % capacity(buf)
    return jax.tree_util.tree_map(lambda x: x[idx], buf.data), absolute
