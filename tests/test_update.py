import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import agent_and_batch, with_distinct_targets

from jbtd3 import networks, resolve, update
from jbtd3.update import critic_step, init_agent, update_block, update_step


def setup(algo="btd3", B=32):
    return agent_and_batch(algo, B)


def test_critic_step_uses_eq4_target_oracle():
    """One SGD-free check: the loss reported equals the hand-built BCDQ loss."""
    cfg, agent, batch = setup()
    key = jax.random.PRNGKey(7)
    _, m = critic_step(agent, batch, key)
    # oracle, step by step
    y1, y2 = _eq4_by_hand(_next_q_by_hand(agent.actor_target, agent.critic_target,
                                          batch.next_obs, key), batch.reward, batch.terminal)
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


def _next_q_by_hand(actor, critic, next_obs, key):
    """q' [2, B] of `critic` at TD3's smoothed action of `actor` (std 0.2 clipped at
    0.5, then into [-1, 1]), step by step."""
    a = networks.actor_apply(actor, next_obs)
    eps = jnp.clip(0.2 * jax.random.normal(key, a.shape), -0.5, 0.5)
    return np.asarray(networks.critic_apply(critic, next_obs, jnp.clip(a + eps, -1, 1)))


def _eq4_by_hand(next_q, reward, terminal, beta=0.5, gamma=0.99):
    """y_k = r + gamma (1 - terminal) (beta q'_k + (1 - beta) min_j q'_j), [2, B]."""
    mixed = beta * next_q + (1 - beta) * next_q.min(0)
    return np.asarray(reward) + gamma * (1 - np.asarray(terminal)) * mixed


def _polyak_by_hand(online, target, tau):
    """tau * online + (1 - tau) * target, leaf by leaf (numpy)."""
    return [tau * np.asarray(o) + (1 - tau) * np.asarray(t) for o, t in
            zip(jax.tree_util.tree_leaves(online), jax.tree_util.tree_leaves(target))]


def _assert_leaves_close(tree, want):
    got = jax.tree_util.tree_leaves(tree)
    assert len(got) == len(want) > 0
    for x, y in zip(got, want):
        np.testing.assert_allclose(np.asarray(x), y, rtol=1e-5, atol=1e-6)


def test_td3_target_reads_the_target_nets():
    """td3_target takes a' from actor_target and q' from critic_target: with the
    targets moved off the online nets, it equals eq. 4 built by hand from the
    targets, and that oracle differs from one built with the online actor or critic."""
    _, agent, batch = setup()
    agent = with_distinct_targets(agent)
    key = jax.random.PRNGKey(7)
    got = np.asarray(jax.jit(update.td3_target)(agent, batch, key))
    q = _next_q_by_hand(agent.actor_target, agent.critic_target, batch.next_obs, key)
    want = _eq4_by_hand(q, batch.reward, batch.terminal)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    for actor, critic in ((agent.actor, agent.critic_target), (agent.actor_target, agent.critic)):
        other = _eq4_by_hand(_next_q_by_hand(actor, critic, batch.next_obs, key),
                             batch.reward, batch.terminal)
        assert np.max(np.abs(other - want)) > 1e-3


def test_td3_target_bootstraps_through_truncation():
    """A time-limit end (done 1, terminal 0) bootstraps like a mid-episode step,
    y = r + gamma q'mix; only a termination (terminal 1, done 1) gives y = r: the
    target reads terminal, never done."""
    _, agent, batch = setup()
    agent = with_distinct_targets(agent)
    kind = np.arange(batch.reward.shape[0]) % 3  # 0 mid-episode, 1 truncated, 2 terminated
    batch = batch._replace(terminal=jnp.asarray(kind == 2, jnp.float32),
                           done=jnp.asarray(kind >= 1, jnp.float32))
    key = jax.random.PRNGKey(4)
    got = np.asarray(jax.jit(update.td3_target)(agent, batch, key))
    q = _next_q_by_hand(agent.actor_target, agent.critic_target, batch.next_obs, key)
    r = np.asarray(batch.reward)
    want = np.where(kind == 2, r, r + 0.99 * (0.5 * q + 0.5 * q.min(0)))
    np.testing.assert_allclose(got[:, kind == 1], want[:, kind == 1], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got[:, kind == 2], want[:, kind == 2], rtol=1e-6)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_update_step_moves_targets_only_with_the_actor():
    """btd3 (policy_delay 2): update_step's first call is a critic step alone, so the
    actor and every target stay put; the second adds the actor step and one Polyak
    step, target' = tau online' + (1 - tau) target (tau of the config)."""
    cfg, agent, batch = setup()
    agent = with_distinct_targets(agent)
    step = jax.jit(update_step)
    one, _ = step(agent, batch, jax.random.PRNGKey(0))
    for name in ("actor", "actor_target", "critic_target"):
        for x, y in zip(*(jax.tree_util.tree_leaves(getattr(a, name)) for a in (one, agent))):
            np.testing.assert_array_equal(x, y)
    assert not np.allclose(one.critic[0]["w"], agent.critic[0]["w"])
    two, _ = step(one, batch, jax.random.PRNGKey(1))
    assert not np.allclose(two.actor[0]["w"], one.actor[0]["w"])
    _assert_leaves_close(two.actor_target, _polyak_by_hand(two.actor, one.actor_target, cfg.tau))
    _assert_leaves_close(two.critic_target, _polyak_by_hand(two.critic, one.critic_target, cfg.tau))


def test_update_block_ends_with_one_polyak_step():
    """update_block (2 critic steps, then the actor step): each target moves once,
    tau of the way towards the online net the block leaves, from where it was."""
    cfg, agent, batch = setup()
    agent = with_distinct_targets(agent)
    batches = jax.tree_util.tree_map(lambda x: jnp.stack([x, x[::-1]]), batch)
    new, _ = jax.jit(update_block)(agent, batches, jax.random.PRNGKey(2))
    assert cfg.tau == 0.005
    _assert_leaves_close(new.actor_target, _polyak_by_hand(new.actor, agent.actor_target, cfg.tau))
    _assert_leaves_close(new.critic_target,
                         _polyak_by_hand(new.critic, agent.critic_target, cfg.tau))


@pytest.mark.parametrize("algo, w", [("btd3", (0.5, 0.5)), ("td3", (1.0, 0.0))])
def test_actor_step_ascends_the_weighted_critics(algo, w):
    """actor_step's loss is -mean_b(w1 Q1 + w2 Q2)(s, pi(s)) of the online nets, BTD3
    weighing both critics .5, TD3 taking Q1 alone (docs/algorithm.md); its step
    raises that weighted Q."""
    _, agent, batch = setup(algo)
    new, m = jax.jit(update.actor_step)(agent, batch.obs)

    def weighted_q(actor):
        q1, q2 = np.asarray(networks.critic_apply(agent.critic, batch.obs,
                                                  networks.actor_apply(actor, batch.obs)))
        return np.mean(w[0] * q1 + w[1] * q2)

    np.testing.assert_allclose(m["actor_loss"], -weighted_q(agent.actor), rtol=1e-5, atol=1e-7)
    assert weighted_q(new.actor) > weighted_q(agent.actor)


@pytest.mark.parametrize("algo", ["btd3", "sac", "bdqn"])
def test_critic_target_reads_terminal_not_done(algo):
    """Every family's critic step bootstraps through a time-limit end: marking every
    row done (terminal unchanged) changes neither the loss nor the new critic, and
    marking them terminal does."""
    if algo == "bdqn":
        cfg = resolve({"env": "cartpole", "algo": "bdqn", "batch_size": 32})
        agent = init_agent(jax.random.PRNGKey(0), 4, 2, cfg)
        _, _, batch = setup()
        batch = batch._replace(action=jax.nn.one_hot(jnp.arange(32) % 2, 2))
    else:
        _, agent, batch = setup(algo)
    agent = with_distinct_targets(agent)
    step = jax.jit(update.algorithm_of(agent).critic_step)
    key = jax.random.PRNGKey(5)
    base, m = step(agent, batch, key)
    ended, m_done = step(agent, batch._replace(done=jnp.ones_like(batch.done)), key)
    _, m_term = step(agent, batch._replace(terminal=jnp.ones_like(batch.terminal)), key)
    assert float(m_done["critic_loss"]) == float(m["critic_loss"])
    leaves = jax.tree_util.tree_leaves
    for x, y in zip(leaves(base.critic), leaves(ended.critic)):
        np.testing.assert_array_equal(x, y)
    assert abs(float(m_term["critic_loss"]) - float(m["critic_loss"])) > 1e-4


def test_library_entry_points_refuse_configs_resolve_did_not_make():
    """make_train and init_agent take a resolved Config: an unknown algo (before:
    trained as btd3), a Config(...) without the presets (before: a TypeError deep
    inside) and an n_critics other than the algorithm's (before: a
    ZeroDivisionError) are ConfigErrors; resolve refuses the algorithm's own
    fields as keys, as the command line does."""
    import dataclasses

    import jbtd3
    from jbtd3 import ConfigError

    cfg = resolve({"env": "point"})
    with pytest.raises(ConfigError, match=r"algo='foo': unknown; allowed: btd3, td3"):
        jbtd3.make_train(dataclasses.replace(cfg, algo="foo"))
    with pytest.raises(ConfigError, match=r"^seeds, total_steps, hidden, .*: unset; build "
                                          r"the Config with jbtd3.resolve"):
        jbtd3.make_train(jbtd3.Config(env="point"))
    with pytest.raises(ConfigError, match=r": unset; build the Config with jbtd3.resolve"):
        init_agent(jax.random.PRNGKey(0), 4, 2, jbtd3.Config(env="point"))
    with pytest.raises(ConfigError, match=r"n_critics=0 with algo=btd3: the algorithm sets "
                                          r"it \(2\)"):
        init_agent(jax.random.PRNGKey(0), 4, 2, dataclasses.replace(cfg, n_critics=0))
    for key in ("n_critics", "actor_q"):
        with pytest.raises(ConfigError, match=f"{key}: set by algo, not a key"):
            resolve({"env": "point", key: 1})
    with pytest.raises(ConfigError, match="algo='foo': unknown"):
        update.algorithm(dataclasses.replace(cfg, algo="foo"))
