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
    if beta == 0.0:  # cdqn: every net regresses on the min
        np.testing.assert_allclose(got, oracle(r, d, on, tg, 0.0, "cdqn"), rtol=1e-5)
        np.testing.assert_allclose(got[0], got[1])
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


# ------------------------------------------------------------------ gymnax adapter
@pytest.mark.parametrize("name,n_obs,n_act", [("cartpole", 4, 2), ("acrobot", 6, 3)])
def test_gymnax_adapter_shapes_and_termination(name, n_obs, n_act):
    from jbtd3 import envs

    env = envs.make_env(name)
    assert (env.obs_size, env.action_size, env.discrete) == (n_obs, n_act, True)
    state, obs = env.reset(jax.random.PRNGKey(0))
    assert obs.shape == (n_obs,) and obs.dtype == jnp.float32
    # far past gymnax's own 500-step limit: the adapter never truncates, only
    # `auto_reset` does (at cfg.episode_length)
    step = jax.jit(env.step)
    push = jax.nn.one_hot(0, n_act)
    terminated_at = None
    for t in range(600):
        state, obs, reward, term = step(state, push)
        if float(term) == 1.0:
            terminated_at = t
            break
    if name == "cartpole":  # pushing one way always tips the pole within ~10-60 steps
        assert terminated_at is not None and terminated_at < 100
        assert float(reward) == 1.0


def test_auto_reset_keeps_final_obs_and_separates_flags():
    from jbtd3 import envs

    env = envs.make_env("cartpole")
    carry = envs.vector_reset(env, jax.random.PRNGKey(0), 2)
    # env 0 pushes one way until it terminates; time limit 30 for both
    action = jnp.stack([jax.nn.one_hot(0, 2), jax.nn.one_hot(0, 2)])
    alt = jnp.stack([jax.nn.one_hot(0, 2), jax.nn.one_hot(1, 2)])
    seen_term = seen_trunc = False
    for t in range(40):
        a = action if t % 2 == 0 else alt  # env 1 alternates: no termination by 30
        stepped = jax.vmap(env.step)(carry.state, a)
        raw_next = stepped[1]
        carry, tr, _, _ = envs.auto_reset(env, 30, carry, a, stepped, jax.random.PRNGKey(t))
        np.testing.assert_array_equal(tr.next_obs, raw_next)  # the true s', not the reset
        for e in range(2):
            if tr.terminal[e] == 1:
                seen_term = True
                assert tr.done[e] == 1
                assert not np.allclose(carry.obs[e], raw_next[e])  # reset happened
            elif tr.done[e] == 1:  # time limit: done but not terminal (bootstraps)
                seen_trunc = True
                assert t == 29 and e == 1
    assert seen_term and seen_trunc


# ------------------------------------------------------------------ trainer
SMALL = {"env": "cartpole", "total_steps": 2_000, "eval_every": 1_000, "warmup_steps": 500,
         "buffer_size": 5_000, "eval_episodes": 2, "episode_length": 200, "hidden": (32, 32)}


@pytest.mark.parametrize("algo", ["dqn", "ddqn", "cdqn", "bdqn"])
def test_jit_vmap_train_two_seeds(algo):
    from jbtd3 import resolve
    from jbtd3.train import make_train

    cfg = resolve({**SMALL, "algo": algo, "target_every": 100})
    state, out = jax.jit(jax.vmap(make_train(cfg).train))(
        jax.random.split(jax.random.PRNGKey(0), 2))
    assert out["eval_returns"].shape == (2, cfg.num_chunks + 1, cfg.eval_episodes)
    assert np.all(np.isfinite(out["eval_returns"])) and np.all(out["chunks"].finite)
    assert int(state.buffer.rows[0]) == 2_000
    k = 1 if algo in ("dqn", "ddqn") else 2
    assert jax.tree_util.tree_leaves(state.agent.critic)[0].shape[:2] == (2, k)
    beta = np.asarray(out["chunks"].beta)
    if algo == "cdqn":
        assert np.all(beta == 0.0)
    if algo == "bdqn":
        assert np.all(np.asarray(state.agent.beta.updates) > 0)
    # hard targets: the last copy was at a multiple of target_every
    if algo == "dqn":
        steps = int(state.agent.updates[0])
        assert steps == 1_500


def test_bad_combos_are_config_errors():
    from jbtd3 import ConfigError, resolve

    with pytest.raises(ConfigError, match="does not fit env='cartpole'"):
        resolve({"env": "cartpole", "algo": "btd3"})
    with pytest.raises(ConfigError, match="does not fit env='pendulum'"):
        resolve({"env": "pendulum", "algo": "bdqn"})
    with pytest.raises(ConfigError, match="target_update"):
        resolve({"env": "cartpole", "algo": "dqn", "target_update": "soft"})
    cfg = resolve({"env": "cartpole", "algo": "bdqn"})
    assert (cfg.hidden, cfg.lr, cfg.batch_size, cfg.buffer_size) == ((120, 84), 2.5e-4, 128,
                                                                      10_000)
    assert (cfg.eps_decay_steps, cfg.target_every, cfg.loss) == (250_000, 500, "mse")


# ------------------------------------------------------------------ CLI and learning
def test_cli_run_folder_summary_and_beta(tmp_path):
    import json

    from helpers import cli

    out = tmp_path / "run"
    r = cli("env=cartpole", "algo=bdqn", "seeds=2", "total_steps=2000", "eval_every=1000",
            "warmup_steps=500", "eval_episodes=2", "hidden=32,32", "tensorboard=false",
            "progress=off", f"out={out}")
    assert r.returncode == 0, r.stderr
    assert "Table 1 (bdqn, cartpole" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algo"] == "bdqn" and len(summary["per_seed_max"]) == 2
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert {"beta", "beta_updates", "q_mean"} <= set(rows[-1])
    bad = cli("env=cartpole", "algo=td3", f"out={tmp_path / 'bad'}")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "does not fit" in bad.stderr


LEARN_STEPS, LEARN_TARGET = 20_000, 150.0


def test_bdqn_learns_cartpole():
    """bdqn on cartpole, 2 seeds x 20k env steps (CPU, ~40-60 s): every seed's
    best evaluation (10 greedy episodes) reaches a mean return >= 150."""
    from jbtd3 import resolve
    from jbtd3.train import make_train

    cfg = resolve({"env": "cartpole", "algo": "bdqn", "total_steps": LEARN_STEPS,
                   "eval_every": 5_000, "warmup_steps": 1_000, "eps_decay_steps": 10_000})
    _, out = jax.jit(jax.vmap(make_train(cfg).train))(
        jax.random.split(jax.random.PRNGKey(0), 2))
    best = np.asarray(out["eval_returns"]).mean(-1).max(-1)
    assert np.all(best >= LEARN_TARGET), best


def test_train_frequency_runs_one_round_of_updates_every_f_iterations():
    """UTD 1/f (CleanRL's DQN: f = 10): after the warm-up (500 of 2,000 steps, one
    env per seed) gradient steps run on iterations 500, 504, ...: 375 of them; the
    epsilon schedule still counts env steps."""
    from jbtd3 import networks, resolve, update
    from jbtd3.config import ConfigError
    from jbtd3.train import make_train

    cfg = resolve({**SMALL, "algo": "dqn", "train_frequency": 4, "eps_decay_steps": 1000,
                   "eps_end": 0.0})
    state, out = jax.jit(jax.vmap(make_train(cfg).train))(
        jax.random.split(jax.random.PRNGKey(0), 2))
    assert np.all(np.asarray(state.agent.updates) == len(range(500, 2000, 4)))
    assert np.all(out["chunks"].finite)
    # env step 500 + 375 * 4 = 2000 > eps_decay_steps: epsilon is 0, every action
    # greedy (counting updates as env steps would give 875, epsilon 0.125)
    agent = jax.tree_util.tree_map(lambda x: x[0], state.agent)
    obs = jax.random.normal(jax.random.PRNGKey(1), (256, 4))
    acts = update.dqn_explore(agent, obs, jax.random.PRNGKey(2))[0]
    assert np.array_equal(np.asarray(acts), np.asarray(networks.greedy_action(agent.critic, obs)))
    with pytest.raises(ConfigError, match="train_frequency=0: must be positive"):
        resolve({**SMALL, "algo": "dqn", "train_frequency": 0})


# ------------------------------------------------------------ the update's parts
def _dqn_agent(**over):
    from jbtd3 import resolve, update

    cfg = resolve({**SMALL, "algo": "dqn", **over})
    return cfg, update.init_agent(jax.random.PRNGKey(0), 4, 2, cfg)


def _discrete_batch(n=64, seed=1):
    from jbtd3.types import Transition

    k = jax.random.split(jax.random.PRNGKey(seed), 4)
    action = jax.nn.one_hot(jax.random.randint(k[1], (n,), 0, 2), 2)
    return Transition(jax.random.normal(k[0], (n, 4)), action, jax.random.normal(k[2], (n,)),
                      jax.random.normal(k[3], (n, 4)), jnp.zeros((n,)), jnp.zeros((n,)))


def test_q_loss_huber_delta_1_and_squared_oracle():
    """Per net the batch mean of 0.5 e^2 (|e| <= 1) or |e| - 0.5 (huber), or e^2;
    summed over nets. Errors from -3 to 3, so both pieces of the Huber count."""
    from jbtd3 import networks

    q_params = networks.q_init(jax.random.PRNGKey(0), 4, 2, (8,), 2)
    batch = _discrete_batch()
    q = np.asarray(networks.critic_apply(q_params, batch.obs, batch.action), np.float64)
    e = np.linspace(-3, 3, q.size).reshape(q.shape)
    target = jnp.asarray(q - e, jnp.float32)
    huber = np.where(np.abs(e) <= 1, 0.5 * e**2, np.abs(e) - 0.5)
    for flag, per in ((True, huber), (False, e**2)):
        loss, _ = dqn.q_loss(q_params, target, batch.obs, batch.action, jnp.bool_(flag))
        assert float(loss) == pytest.approx(per.mean(axis=1).sum(), rel=1e-5)
    assert np.mean(np.abs(e) > 1) > 0.5


def test_hard_target_copies_every_target_every_gradient_steps_oracle():
    """target_every=3: the target nets become the online nets exactly after
    gradient steps 3 and 6, and stay as they were after the others; polyak:
    target' = tau online + (1 - tau) target at every step."""
    from jbtd3 import update

    leaves = jax.tree_util.tree_leaves
    for mode in ("hard", "polyak"):
        cfg, agent = _dqn_agent(target_every=3, target_update=mode, tau=0.1)
        step = jax.jit(lambda a, b: update.dqn_target_step(update.dqn_critic_step(a, b)[0])[0])
        for i in range(1, 8):
            before = agent.critic_target
            agent = step(agent, _discrete_batch(seed=i))
            assert int(agent.updates) == i
            for got, online, old in zip(leaves(agent.critic_target), leaves(agent.critic),
                                        leaves(before)):
                if mode == "polyak":
                    want = 0.1 * np.asarray(online) + 0.9 * np.asarray(old)
                    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
                else:
                    np.testing.assert_array_equal(got, online if i % 3 == 0 else old)
            if mode == "hard" and i % 3:  # the online nets did move away
                assert not np.array_equal(leaves(agent.critic)[0], leaves(agent.critic_target)[0])


def test_epsilon_counts_the_warm_up_env_steps():
    """dqn_explore's epsilon is at env step step0 + updates x train_frequency, step0
    the warm-up's env steps: with the decay as long as the warm-up, the first
    action after it is already at eps_end (0 here: every action greedy)."""
    from jbtd3 import networks, update

    cfg, agent = _dqn_agent(warmup_steps=1_000, eps_decay_steps=1_000, eps_end=0.0)
    assert int(agent.hyper.step0) == 1_000
    obs = jax.random.normal(jax.random.PRNGKey(1), (512, 4))
    greedy = np.asarray(networks.greedy_action(agent.critic, obs))
    acts = np.asarray(update.dqn_explore(agent, obs, jax.random.PRNGKey(2))[0])
    np.testing.assert_array_equal(acts, greedy)
    early = agent._replace(hyper=agent.hyper._replace(step0=jnp.int32(0)))  # epsilon 1
    acts = np.asarray(update.dqn_explore(early, obs, jax.random.PRNGKey(2))[0])
    assert 0.35 < np.mean(np.all(acts == greedy, axis=-1)) < 0.65  # uniform over 2 actions


def test_double_selection_for_every_algorithm_but_dqn():
    """ddqn, cdqn and bdqn select a' with the online nets (docs: section 6);
    only dqn maximizes each target net."""
    for algo, double in (("dqn", False), ("ddqn", True), ("cdqn", True), ("bdqn", True)):
        _, agent = _dqn_agent(algo=algo)
        assert bool(agent.hyper.double) == double, algo
