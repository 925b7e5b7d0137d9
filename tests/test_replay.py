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
