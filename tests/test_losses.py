import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import bcdq_target, beta_gradient, beta_update
from jbtd3.losses import actor_loss


def test_bcdq_target_hand():
    r = jnp.array([1.0, 0.0])
    disc = jnp.array([0.5, 0.0])  # second is terminal
    q = jnp.array([[2.0, 10.0], [4.0, -3.0]])  # [K=2, B=2]
    np.testing.assert_allclose(bcdq_target(r, disc, q, 0.0), [[2.0, 0.0], [2.0, 0.0]])
    np.testing.assert_allclose(bcdq_target(r, disc, q, 1.0), [[2.0, 0.0], [3.0, 0.0]])
    # beta .25: critic 1: .25*2 + .75*2 = 2 -> 1 + .5*2 = 2; critic 2: .25*4 + .75*2 = 2.5 -> 2.25
    np.testing.assert_allclose(bcdq_target(r, disc, q, 0.25)[:, 0], [2.0, 2.25])


def test_bcdq_beta0_is_min_and_beta1_is_own():
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.normal(size=(2, 16)), jnp.float32)
    r = jnp.asarray(rng.normal(size=16), jnp.float32)
    d = jnp.full(16, 0.99)
    y0 = bcdq_target(r, d, q, 0.0)
    np.testing.assert_allclose(y0[0], r + 0.99 * q.min(0), rtol=1e-6)
    np.testing.assert_allclose(y0[1], y0[0])
    np.testing.assert_allclose(bcdq_target(r, d, q, 1.0), r + 0.99 * q, rtol=1e-6)


def test_beta_gradient_masked_mean():
    g, n = beta_gradient(jnp.array([1.0, 5.0, 3.0]), jnp.array([0.0, 0.0, 1.0]),
                         jnp.array([1, 0, 1]))
    assert float(n) == 2
    np.testing.assert_allclose(g, (1.0 + 2.0) / 2)


def test_beta_step_sign_and_clip():
    # overestimation (g > 0) lowers beta; underestimation raises it
    b, _ = beta_update(0.5, 0.0, 2.0, 0.05, False)
    np.testing.assert_allclose(b, 0.4)
    b, _ = beta_update(0.5, 0.0, -2.0, 0.05, False)
    np.testing.assert_allclose(b, 0.6)
    # literal step with a large g clips at the bounds
    assert float(beta_update(0.5, 0.0, 40.0, 0.05, False)[0]) == 0.0
    assert float(beta_update(0.5, 0.0, -40.0, 0.05, False)[0]) == 1.0
    # not applied: unchanged
    b, s = beta_update(0.5, 3.0, 40.0, 0.05, False, apply=False)
    assert float(b) == 0.5 and float(s) == 3.0


def test_beta_step_normalized():
    # first step: scale = |g| -> step of exactly lr * sign(g)
    b, s = beta_update(0.5, 0.0, 40.0, 0.05, True)
    np.testing.assert_allclose([b, s], [0.45, 40.0])
    # running mean: .9 * 40 + .1 * 20 = 38; step = -20 / 38
    b2, s2 = beta_update(b, s, -20.0, 0.05, True)
    np.testing.assert_allclose([s2, b2], [38.0, 0.45 + 0.05 * 20 / 38], rtol=1e-6)


def test_bcdq_target_rejects_wrong_shapes():
    q = jnp.zeros((2, 4))
    with pytest.raises(ValueError, match=r"bcdq_target: next_q has shape \(4,\); "
                                         r"expected \[K, B\]$"):  # no critic axis
        bcdq_target(jnp.zeros(4), jnp.zeros(4), jnp.zeros(4), 0.5)
    with pytest.raises(ValueError, match=r"bcdq_target: discount has shape \(4,\); "
                                         r"expected \[B\] with B = 3 \(from reward\)"):
        bcdq_target(jnp.zeros(3), jnp.zeros(4), q, 0.5)
    with pytest.raises(ValueError, match=r"bcdq_target: beta has shape \(2,\); expected \[\]"):
        bcdq_target(jnp.zeros(4), jnp.zeros(4), q, jnp.zeros(2))


def _mlp_by_hand(layers, x):
    """ReLU MLP in numpy, linear last layer."""
    for layer in layers[:-1]:
        x = np.maximum(x @ np.asarray(layer["w"]) + np.asarray(layer["b"]), 0.0)
    return x @ np.asarray(layers[-1]["w"]) + np.asarray(layers[-1]["b"])


@pytest.mark.parametrize("weights", [(0.5, 0.5), (1.0, 0.0), (1.0,)])  # btd3, td3, ddpg
def test_actor_loss_is_minus_weighted_mean_of_critics(weights):
    """actor_loss = -mean_b sum_k w_k Q_k(s, pi(s)), Q_k and pi by hand in numpy
    (tanh actor, critics on obs ++ action); aux: the Q_k [K, B]."""
    k, rng = len(weights), np.random.default_rng(0)

    def layers(*sizes):  # numpy parameters in networks.mlp_init's layout
        return [{"w": rng.normal(0, 0.5, (m, n)).astype(np.float32),
                 "b": rng.normal(0, 0.1, n).astype(np.float32)}
                for m, n in zip(sizes[:-1], sizes[1:])]

    actor = layers(3, 8, 8, 2)
    critics = [layers(5, 8, 8, 1) for _ in range(k)]
    critic = jax.tree_util.tree_map(lambda *x: np.stack(x), *critics)  # [K, ...] leaves
    x = rng.normal(size=(16, 3)).astype(np.float32)
    a = np.tanh(_mlp_by_hand(actor, x))
    q = np.stack([_mlp_by_hand(c, np.concatenate([x, a], axis=1))[:, 0] for c in critics])
    want = -np.mean(sum(w * q[i] for i, w in enumerate(weights)))
    loss, q_pi = jax.jit(actor_loss)(actor, critic, x, jnp.asarray(weights))
    np.testing.assert_allclose(q_pi, q, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(loss, want, rtol=1e-5, atol=1e-7)
    assert abs(want) > 1e-3  # a sign flip shows


def test_smoothed_target_action_clips_noise_then_action_oracle():
    """clip(pi'(s') + clip(N(0, std), -c, c), -1, 1), in numpy from the same normal
    draws; an actor pushed near +-1 (output biases +-3) so the outer clip binds."""
    from helpers import agent_and_batch

    from jbtd3 import networks
    from jbtd3.losses import smoothed_target_action

    _, agent, batch = agent_and_batch("btd3", B=512)
    actor = [*agent.actor_target[:-1], dict(agent.actor_target[-1], b=jnp.array([3.0, -3.0]))]
    key = jax.random.PRNGKey(4)
    got = np.asarray(smoothed_target_action(actor, batch.next_obs, key, 0.4, 0.5))
    pi = np.asarray(networks.actor_apply(actor, batch.next_obs), np.float64)
    eps = np.clip(0.4 * np.asarray(jax.random.normal(key, pi.shape), np.float64), -0.5, 0.5)
    np.testing.assert_allclose(got, np.clip(pi + eps, -1, 1), atol=1e-6)
    assert np.mean(np.abs(got) == 1.0) > 0.3  # the outer clip was exercised
    assert np.mean(np.abs(eps) == 0.5) > 0.1  # and the noise clip


def test_pure_functions_take_python_lists():
    """bcdq_target and beta_gradient read lists as discounted_returns and beta_update
    do (before: a TypeError in jnp.min, an AttributeError on .astype)."""
    np.testing.assert_allclose(bcdq_target([1.0, 1.0], [0.9, 0.9], [[1, 2], [3, 4]], 0.5),
                               [[1.9, 2.8], [2.8, 3.7]], rtol=1e-6)  # min [1, 2]; by hand
    g, n = beta_gradient([1.0, 2.0, 5.0], [0.0, 0.0, 0.0], [1, 1, 0])
    assert float(g) == 1.5 and float(n) == 2.0
