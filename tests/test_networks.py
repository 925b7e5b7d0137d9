"""networks.py's initializations and squashes, by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import networks


def test_mlp_init_is_uniform_within_one_over_sqrt_fan_in():
    """PyTorch's nn.Linear default: w and b ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)),
    one bound per layer (here 1/sqrt(7) and 1/sqrt(256))."""
    layers = networks.mlp_init(jax.random.PRNGKey(0), (7, 256, 1))
    for layer, fan_in in zip(layers, (7, 256)):
        bound = 1 / np.sqrt(fan_in)
        w = np.asarray(layer["w"])
        assert np.abs(w).max() <= bound and np.abs(w).max() > 0.9 * bound, fan_in
        assert np.abs(np.asarray(layer["b"])).max() <= bound
        assert abs(w.mean()) < 0.1 * bound  # centred


def test_ensemble_members_start_as_different_nets():
    """Each of the K critics (and K Q nets) has its own initial weights: identical
    nets trained on the same batches stay identical, and their min is no min."""
    critics = networks.critic_init(jax.random.PRNGKey(0), 4, 2, (16,), 2)
    q = networks.q_init(jax.random.PRNGKey(0), 4, 3, (16,), 2)
    for ens in (critics, q):
        for leaf in jax.tree_util.tree_leaves(ens):
            assert leaf.shape[0] == 2 and not np.allclose(leaf[0], leaf[1])
    obs, act = jnp.ones((5, 4)), jnp.zeros((5, 2))
    values = np.asarray(networks.critic_apply(critics, obs, act))
    assert not np.allclose(values[0], values[1])


def test_gaussian_log_std_squashed_into_minus_5_and_2():
    """log_std = -5 + 3.5 (tanh(raw) + 1): -5 and 2 at the extremes, -1.5 at raw 0."""
    actor = networks.actor_init(jax.random.PRNGKey(0), 3, 2, (8,), stochastic=True)
    last = actor.layers[-1]
    obs = jnp.ones((1, 3))
    for raw_bias, want in ((100.0, 2.0), (-100.0, -5.0), (0.0, -1.5)):
        w = last["w"].at[:, 2:].set(0.0)  # the log-std head: its bias only
        b = last["b"].at[2:].set(raw_bias)
        params = networks.GaussianActor([*actor.layers[:-1], {"w": w, "b": b}])
        _, log_std = networks.gaussian_apply(params, obs)
        np.testing.assert_allclose(log_std, want, atol=1e-5)


def test_q_ensemble_reads_each_rows_action_and_refuses_an_index_vector():
    """critic_apply of a discrete Q ensemble picks Q_k(s_b, a_b) row by row (oracle:
    indexing q_values); an action index vector [B] instead of scores [B, A] would
    argmax over the batch, so it is refused."""
    q = networks.q_init(jax.random.PRNGKey(0), 4, 3, (8,), 2)
    obs = jax.random.normal(jax.random.PRNGKey(1), (6, 4))
    idx = np.array([0, 2, 1, 1, 0, 2])
    got = np.asarray(networks.critic_apply(q, obs, jax.nn.one_hot(idx, 3)))
    all_q = np.asarray(networks.q_values(q, obs))
    np.testing.assert_allclose(got, all_q[:, np.arange(6), idx], rtol=1e-6)
    with pytest.raises(ValueError, match=r"\(6, 3\).*got \(6,\)"):
        networks.critic_apply(q, obs, jnp.asarray(idx))
