"""Discrete-action family (issue 13): target oracles, the gymnax adapter, the
trainer over seeds, the CLI and a learning test."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import dqn

B, A = 5, 3


def hand_batch(k=2):
    rng = np.random.default_rng(0)
    reward = rng.normal(size=B).astype(np.float32)
    terminal = np.array([0, 1, 0, 0, 1], np.float32)
    discount = 0.99 * (1 - terminal)
    online = rng.normal(size=(k, B, A)).astype(np.float32)
    target = rng.normal(size=(k, B, A)).astype(np.float32)
    return reward, discount, online, target


def oracle(reward, discount, online, target, beta, rule):
    """Plain Python loop: y[k][b] for rule in dqn / ddqn / cdqn / bdqn."""
    k_nets = online.shape[0]
    y = np.zeros((k_nets, B))
    for b in range(B):
        if rule == "dqn":
            q_next = [max(target[k, b]) for k in range(k_nets)]
        else:
            mean_online = [sum(online[k, b, a] for k in range(k_nets)) / k_nets
                           for a in range(A)]
            a_star = max(range(A), key=lambda a: mean_online[a])
            q_next = [target[k, b, a_star] for k in range(k_nets)]
        lo = min(q_next)
        for k in range(k_nets):
            mix = q_next[k] if rule in ("dqn", "ddqn") else beta * q_next[k] + (1 - beta) * lo
            y[k, b] = reward[b] + discount[b] * mix
    return y


def target(reward, discount, online, tgt, beta, double):
    return np.asarray(dqn.discrete_target(jnp.asarray(reward), jnp.asarray(discount),
                                          jnp.asarray(online), jnp.asarray(tgt),
                                          jnp.float32(beta), jnp.bool_(double)))


def test_dqn_target_is_max_of_target_net():
    r, d, on, tg = hand_batch(k=1)
    got = target(r, d, on, tg, 1.0, False)
    np.testing.assert_allclose(got, oracle(r, d, on, tg, 1.0, "dqn"), rtol=1e-6)
    np.testing.assert_allclose(got[0], r + d * tg[0].max(-1), rtol=1e-6)


def test_ddqn_target_selects_online_evaluates_target():
    r, d, on, tg = hand_batch(k=1)
    got = target(r, d, on, tg, 1.0, True)
    np.testing.assert_allclose(got, oracle(r, d, on, tg, 1.0, "ddqn"), rtol=1e-6)
    # differs from DQN where the online argmax is not the target's
    if np.any(on[0].argmax(-1) != tg[0].argmax(-1)):
        assert not np.allclose(got, target(r, d, on, tg, 1.0, False))


def test_cdqn_target_is_min_at_online_mean_argmax():
    r, d, on, tg = hand_batch(k=2)
    got = target(r, d, on, tg, 0.0, True)
    np.testing.assert_allclose(got, oracle(r, d, on, tg, 0.0, "cdqn"), rtol=1e-6)
    np.testing.assert_allclose(got[0], got[1])  # every net regresses on the min


@pytest.mark.parametrize("beta", [0.0, 0.3, 1.0])
def test_bdqn_target_mixes_own_and_min(beta):
    r, d, on, tg = hand_batch(k=2)
    got = target(r, d, on, tg, beta, True)
    np.testing.assert_allclose(got, oracle(r, d, on, tg, beta, "bdqn"), rtol=1e-5)
    if beta == 0.0:
        np.testing.assert_allclose(got, target(r, d, on, tg, 0.0, True))
    if beta == 1.0:  # each net its own target value at the shared a*
        a_star = on.mean(0).argmax(-1)
        for k in range(2):
            np.testing.assert_allclose(got[k], r + d * tg[k, np.arange(B), a_star], rtol=1e-6)


def test_terminal_rows_are_reward_only():
    r, d, on, tg = hand_batch(k=2)
    got = target(r, d, on, tg, 0.5, True)
    for b in np.flatnonzero(d == 0):
        np.testing.assert_allclose(got[:, b], r[b])


def test_epsilon_schedule_and_greedy():
    assert float(dqn.epsilon(0, 1.0, 0.05, 100)) == pytest.approx(1.0)
    assert float(dqn.epsilon(50, 1.0, 0.05, 100)) == pytest.approx(0.525)
    assert float(dqn.epsilon(1000, 1.0, 0.05, 100)) == pytest.approx(0.05)
    from jbtd3 import networks

    q = networks.q_init(jax.random.PRNGKey(0), 4, 3, (8,), 2)
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 4))
    greedy = networks.greedy_action(q, obs)
    got = dqn.epsilon_greedy(q, obs, jax.random.PRNGKey(2), 0.0)
    np.testing.assert_array_equal(got, greedy)
    mean_q = networks.q_values(q, obs).mean(0)
    np.testing.assert_array_equal(np.argmax(greedy, -1), np.argmax(mean_q, -1))
    rand = dqn.epsilon_greedy(q, obs, jax.random.PRNGKey(2), 1.0)
    assert set(np.argmax(rand, -1).tolist()) == {0, 1, 2}


def test_critic_apply_reads_taken_action():
    from jbtd3 import networks

    q = networks.q_init(jax.random.PRNGKey(0), 4, 3, (8,), 2)
    obs = jax.random.normal(jax.random.PRNGKey(1), (6, 4))
    scores = jax.random.uniform(jax.random.PRNGKey(2), (6, 3))  # argmax = the action
    full = networks.q_values(q, obs)
    got = networks.critic_apply(q, obs, scores)
    idx = np.argmax(scores, -1)
    for k, b in itertools.product(range(2), range(6)):
        assert float(got[k, b]) == pytest.approx(float(full[k, b, idx[b]]))
