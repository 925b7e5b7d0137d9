import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import agent_and_batch

from jbtd3 import networks, update
from jbtd3.update import critic_step, init_agent, update_block, update_step


def setup(algo="btd3", B=32):
    return agent_and_batch(algo, B)


def test_critic_step_uses_eq4_target_oracle():
    """One SGD-free check: the loss reported equals the hand-built BCDQ loss."""
    cfg, agent, batch = setup()
    key = jax.random.PRNGKey(7)
    _, m = critic_step(agent, batch, key)
    # oracle, step by step
    a = networks.actor_apply(agent.actor_target, batch.next_obs)
    eps = jnp.clip(0.2 * jax.random.normal(key, a.shape), -0.5, 0.5)
    a = jnp.clip(a + eps, -1, 1)
    q1, q2 = networks.critic_apply(agent.critic_target, batch.next_obs, a)
    qmin = np.minimum(q1, q2)
    disc = 0.99 * (1 - batch.terminal)
    y1 = batch.reward + disc * (0.5 * q1 + 0.5 * qmin)
    y2 = batch.reward + disc * (0.5 * q2 + 0.5 * qmin)
    c1, c2 = networks.critic_apply(agent.critic, batch.obs, batch.action)
    loss = np.mean((c1 - y1) ** 2) + np.mean((c2 - y2) ** 2)
    np.testing.assert_allclose(m["critic_loss"], loss, rtol=1e-5)


def test_update_block_equals_update_steps():
    cfg, agent, batch = setup()
    batches = jax.tree_util.tree_map(lambda x: jnp.stack([x, x[::-1]]), batch)
    key = jax.random.PRNGKey(3)
    blk, _ = jax.jit(update_block)(agent, batches, key)
    step = jax.jit(update_step)
    a = agent
    for i in range(2):
        a, _ = step(a, jax.tree_util.tree_map(lambda x: x[i], batches), jax.random.fold_in(key, i))
    for x, y in zip(jax.tree_util.tree_leaves(blk), jax.tree_util.tree_leaves(a)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    # the actor moved exactly once, on the second call
    assert not np.allclose(a.actor[0]["w"], agent.actor[0]["w"])


def test_update_step_vmaps_over_seeds_and_learns():
    cfg, _, batch = setup()
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    agents = jax.vmap(lambda k: init_agent(k, 4, 2, cfg))(keys)
    step = jax.jit(jax.vmap(update_step, in_axes=(0, None, None)))
    first = None
    for i in range(200):
        agents, m = step(agents, batch, jax.random.PRNGKey(i))
        first = m["critic_loss"] if first is None else first
    assert agents.beta.value.shape == (3,)
    assert np.all(np.asarray(m["critic_loss"]) < 0.5 * np.asarray(first))


def test_algorithm_settings():
    _, btd3, _ = setup("btd3")
    _, td3, _ = setup("td3")
    _, ddpg, _ = setup("ddpg")
    assert float(btd3.beta.value) == 0.5 and np.isclose(float(btd3.hyper.beta_lr), 0.05)
    np.testing.assert_allclose(btd3.hyper.actor_weights, [0.5, 0.5])
    assert float(td3.beta.value) == 0.0 and float(td3.hyper.beta_lr) == 0.0
    np.testing.assert_allclose(td3.hyper.actor_weights, [1.0, 0.0])
    assert jax.tree_util.tree_leaves(ddpg.critic)[0].shape[0] == 1
    assert float(ddpg.hyper.policy_noise) == 0.0 and int(ddpg.hyper.policy_delay) == 1


def test_update_step_rejects_wrong_batch_shapes():
    _, agent, batch = setup()
    key = jax.random.PRNGKey(0)
    b, o, a = batch.obs.shape[0], batch.obs.shape[1], batch.action.shape[1]
    bad = [
        (dict(reward=batch.reward[:, None]),
         rf"batch.reward has shape \({b}, 1\); expected \[B\]$"),
        (dict(terminal=batch.terminal[:5]),
         rf"batch.terminal has shape \(5,\); expected \[B\] with B = {b} \(from batch.obs\)"),
        (dict(obs=batch.obs[:, :-1]),
         rf"batch.obs has shape \({b}, {o - 1}\); expected \[B, O\] "
         rf"with O = {o} \(from the agent's networks\)"),
        (dict(action=jnp.zeros((b, a + 1))),
         rf"batch.action has shape \({b}, {a + 1}\); expected "
         rf"\[B, A\] with A = {a} \(from the agent's networks\)"),
    ]
    for change, msg in bad:
        with pytest.raises(ValueError, match="update_step: " + msg):
            update_step(agent, batch._replace(**change), key)
    with pytest.raises(ValueError, match="update_step: batch.next_obs"):  # under jit and vmap too
        two = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), (agent, batch))
        jax.jit(jax.vmap(update_step))(two[0], two[1]._replace(next_obs=two[1].obs[..., :-1]),
                                       jax.random.split(key, 2))


def test_td3_family_agent_has_no_sac_leaves():
    _, td3, _ = setup("td3")
    _, sac_agent, _ = setup("sac")
    assert isinstance(td3, update.TD3Agent) and not hasattr(td3, "log_alpha")
    assert not hasattr(td3.hyper, "target_entropy")
    assert isinstance(sac_agent, update.SACAgent) and not hasattr(sac_agent, "actor_target")
    assert update.algorithm_of(td3) is update.TD3_FAMILY
    assert update.algorithm_of(sac_agent) is update.SAC


def test_block_targets_equal_each_critic_steps_own_target():
    """td3_block_targets: one batched pass gives step i's eq. 4 target with key i
    (same noise draws), as the oracle of critic_step's loss builds it."""
    cfg, agent, batch = setup()
    batches = jax.tree_util.tree_map(lambda x: jnp.stack([x, x[::-1]]), batch)
    keys = jnp.stack([jax.random.PRNGKey(5), jax.random.PRNGKey(6)])
    got = jax.jit(update.td3_block_targets)(agent, batches, keys)
    assert got.shape == (2, 2, batch.reward.shape[0])
    for i in range(2):
        b = jax.tree_util.tree_map(lambda x: x[i], batches)
        a = networks.actor_apply(agent.actor_target, b.next_obs)
        eps = jnp.clip(0.2 * jax.random.normal(keys[i], a.shape), -0.5, 0.5)
        q1, q2 = networks.critic_apply(agent.critic_target, b.next_obs, jnp.clip(a + eps, -1, 1))
        qmin = np.minimum(q1, q2)
        disc = 0.99 * (1 - b.terminal)
        want = np.stack([b.reward + disc * (0.5 * q + 0.5 * qmin) for q in (q1, q2)])
        np.testing.assert_allclose(got[i], want, rtol=1e-5, atol=1e-5)


def test_flat_adam_equals_adam_on_each_leaf():
    """optimizer=adam_flat runs Adam on one flat vector per network (fewer small
    kernels, NOTES.md 10); oracle: optax.adam on each leaf, three steps of a critic
    pair (equal up to rounding)."""
    import optax

    from jbtd3 import resolve

    params = networks.critic_init(jax.random.PRNGKey(0), 5, 2, (16, 8), 2)
    lr = 1e-3
    state = update.opt_init(resolve({"env": "point", "lr": lr, "optimizer": "adam_flat"}),
                            params)
    ref_opt = optax.adam(lr)
    ref_params, ref_state = params, ref_opt.init(params)

    def loss(p, x):
        q = networks.critic_apply(p, x[:, :5], x[:, 5:])
        return jnp.mean(q ** 2), q

    for i in range(3):
        x = jax.random.normal(jax.random.PRNGKey(i + 1), (32, 7))
        params, state, _, _ = update.opt_step(loss, params, state, x)
        grads = jax.grad(lambda p: loss(p, x)[0])(ref_params)
        upd, ref_state = ref_opt.update(grads, ref_state, ref_params)
        ref_params = optax.apply_updates(ref_params, upd)
    leaves = jax.tree_util.tree_leaves(params)
    assert len(leaves) == len(jax.tree_util.tree_leaves(ref_params)) > 1
    for a, b in zip(leaves, jax.tree_util.tree_leaves(ref_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    n = sum(x.size for x in leaves)  # the moments are one vector each (mu, nu)
    assert sum(x.shape == (n,) for x in jax.tree_util.tree_leaves(state)) == 2
    start = networks.critic_init(jax.random.PRNGKey(0), 5, 2, (16, 8), 2)
    moved = jax.tree_util.tree_leaves(start)
    assert any(not np.allclose(a, b) for a, b in zip(leaves, moved))
