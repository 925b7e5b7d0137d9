import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import discounted_returns
from jbtd3.returns import next_end


def loop_returns(rewards, ends, gamma):
    """Plain Python oracle: running sum reset at episode ends, time first."""
    rewards, ends = np.asarray(rewards, float), np.asarray(ends, float)
    out = np.zeros_like(rewards)
    g = np.zeros(rewards.shape[1:])
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * (1 - ends[t]) * g
        out[t] = g
    return out


def test_hand_computed_single_episode_end_in_middle():
    r = jnp.array([1.0, 2.0, 3.0, 4.0])
    ends = jnp.array([0, 1, 0, 0])
    g = discounted_returns(r, ends, 0.5)
    # episode 1: [1, 2] -> G0 = 1 + .5*2 = 2, G1 = 2; episode 2 (unfinished): G3 = 4, G2 = 3 + 2
    np.testing.assert_allclose(g, [2.0, 2.0, 5.0, 4.0])


def test_matches_loop_several_envs():
    key = jax.random.PRNGKey(0)
    r = jax.random.normal(key, (50, 7))
    ends = jax.random.bernoulli(jax.random.PRNGKey(1), 0.1, (50, 7))
    np.testing.assert_allclose(
        discounted_returns(r, ends, 0.99), loop_returns(r, ends, 0.99), rtol=1e-5, atol=1e-5
    )


def test_jit_and_vmap():
    r = jax.random.normal(jax.random.PRNGKey(2), (3, 20))
    ends = jax.random.bernoulli(jax.random.PRNGKey(3), 0.2, (3, 20))
    out = jax.jit(jax.vmap(discounted_returns, in_axes=(0, 0, None)))(r, ends, 0.9)
    for i in range(3):
        np.testing.assert_allclose(out[i], loop_returns(r[i], ends[i], 0.9), rtol=1e-5, atol=1e-5)


def test_next_end_oracle():
    ends = np.array([[0, 1], [1, 0], [0, 0], [0, 1], [0, 0]])
    times = np.arange(10, 15)
    out = np.asarray(next_end(jnp.array(ends), jnp.array(times), -1))
    expect = np.full(ends.shape, -1)
    for e in range(2):
        nxt = -1
        for t in reversed(range(5)):
            if ends[t, e]:
                nxt = times[t]
            expect[t, e] = nxt
    np.testing.assert_array_equal(out, expect)


def test_discounted_returns_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match=r"discounted_returns: ends has shape \(5, 3\); "
                                         r"expected \[T, N\] with N = 2 \(from rewards\)"):
        discounted_returns(jnp.zeros((5, 2)), jnp.zeros((5, 3)), 0.9)
    for bad in (jnp.zeros((5, 2, 2)), 1.0):  # (before, a scalar was told "expected [T, N]")
        with pytest.raises(ValueError, match=r"discounted_returns: rewards has shape "
                                             r"\((5, 2, 2)?\); expected \[T\] or \[T, N\]$"):
            discounted_returns(bad, bad, 0.9)


def test_long_windows_many_envs_match_the_loop():
    """A beta window's size (2,000 rows) with rare ends: the parallel scans keep the
    sequential recursion's values (float32 sums in another order)."""
    r = jax.random.normal(jax.random.PRNGKey(4), (2000, 5)) + 1.0
    ends = jax.random.bernoulli(jax.random.PRNGKey(5), 0.002, (2000, 5))
    np.testing.assert_allclose(discounted_returns(r, ends, 0.99),
                               loop_returns(r, ends, 0.99), rtol=2e-5, atol=2e-4)
    times = np.arange(2000) - 700  # rows not yet written are negative (replay.recent)
    out = np.asarray(jax.jit(lambda e: next_end(e, jnp.asarray(times), 2**31 - 1))(ends))
    expect = np.empty(ends.shape, np.int64)
    for e in range(5):
        nxt = 2**31 - 1
        for t in reversed(range(2000)):
            if ends[t, e]:
                nxt = times[t]
            expect[t, e] = nxt
    np.testing.assert_array_equal(out, expect)
    assert (expect == 2**31 - 1).any() and (expect < 0).any()
