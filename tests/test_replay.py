import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import replay
from jbtd3.types import Transition


def row(v, e=2):
    x = jnp.full((e,), float(v))
    return Transition(x[:, None], x[:, None], x, x[:, None], x, x)


def test_wraparound_and_recent():
    buf = replay.init(row(0), 4)
    for v in range(1, 7):  # 6 rows into capacity 4: rows 3..6 survive
        buf = replay.add(buf, row(v))
    assert int(buf.rows) == 6
    np.testing.assert_array_equal(np.sort(np.unique(buf.data.reward[:4])), [3, 4, 5, 6])
    data, absolute = replay.recent(buf, 3)
    np.testing.assert_array_equal(data.reward[:, 0], [4, 5, 6])
    np.testing.assert_array_equal(absolute, [3, 4, 5])


def test_recent_before_full_marks_unwritten_rows():
    buf = replay.init(row(0), 8)
    buf = replay.add(buf, row(1))
    _, absolute = replay.recent(buf, 3)
    np.testing.assert_array_equal(absolute, [-2, -1, 0])


def test_sample_only_filled():
    buf = replay.init(row(0), 100)
    for v in range(1, 4):
        buf = replay.add(buf, row(v))
    batch = jax.jit(replay.sample, static_argnums=2)(buf, jax.random.PRNGKey(0), 500)
    values = np.asarray(batch.reward)
    assert set(np.unique(values)) == {1.0, 2.0, 3.0}
    np.testing.assert_array_equal(batch.obs[:, 0], values)  # fields stay aligned


def test_skipped_add_changes_nothing_visible():
    buf = replay.init(row(0), 3)
    for v in range(1, 5):  # full and wrapped
        buf = replay.add(buf, row(v))
    skipped = jax.jit(replay.add)(buf, row(99), True)
    assert int(skipped.rows) == int(buf.rows)
    np.testing.assert_array_equal(skipped.data.reward[:3], buf.data.reward[:3])
    batch = replay.sample(skipped, jax.random.PRNGKey(0), 300)
    assert 99.0 not in np.asarray(batch.reward)
    np.testing.assert_array_equal(replay.recent(skipped, 3)[0].reward[:, 0], [2, 3, 4])


def test_add_rejects_a_row_of_another_shape():
    buf = replay.init(row(0), 4)
    with pytest.raises(AssertionError):
        replay.add(buf, row(1, e=3))
    with pytest.raises(AssertionError):
        replay.recent(buf, 5)


def test_sample_is_uniform_over_every_stored_env_transition_oracle():
    """Every (row, env) transition stored is drawn, equally often, and nothing else:
    each one's reward names it (10 x add number + env), 3 envs, a ring of 5 rows,
    before it is full and after it wrapped."""
    E, R, B = 3, 5, 30_000

    def distinct(v):
        x = 10.0 * v + jnp.arange(E, dtype=jnp.float32)
        return Transition(x[:, None], x[:, None], x, x[:, None], x, x)

    buf = replay.init(distinct(0), R)
    draw = jax.jit(replay.sample, static_argnums=2)
    for n_adds in (1, 3, 8):
        while int(buf.rows) < n_adds:
            buf = replay.add(buf, distinct(int(buf.rows) + 1))
        kept = range(max(1, n_adds - R + 1), n_adds + 1)  # the adds the ring still holds
        want = {10.0 * v + e for v in kept for e in range(E)}
        values, counts = np.unique(np.asarray(draw(buf, jax.random.PRNGKey(n_adds), B).reward),
                                   return_counts=True)
        assert set(values) == want, n_adds
        expected = B / len(want)
        assert np.all(np.abs(counts - expected) < 0.1 * expected), counts
