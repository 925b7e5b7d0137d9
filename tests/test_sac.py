
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import agent_and_batch, cli

from jbtd3 import beta as beta_lib
from jbtd3 import networks, resolve, sac, update
from jbtd3.train import make_train
from jbtd3.update import init_agent, sac_critic_step, update_block, update_step

POINT = {"env": "point", "buffer_size": 20_000, "warmup_steps": 500, "eval_every": 1_000}


def setup(B=32, **over):
    return agent_and_batch("sac", B, **over)


# ------------------------------------------------------------ tanh-Gaussian
def test_tanh_gaussian_log_prob_change_of_variables_oracle():
    """log pi(tanh u) = sum log N(u; m, s) - sum log(1 - tanh(u)^2), in float64 numpy."""
    rng = np.random.default_rng(0)
    u = rng.normal(size=(5, 3)) * 2
    mean = rng.normal(size=(5, 3))
    log_std = rng.uniform(-2, 1, size=(5, 3))
    std = np.exp(log_std)
    normal = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    want = np.sum(normal - np.log(1 - np.tanh(u) ** 2), axis=-1)
    got = sac.tanh_gaussian_log_prob(*(jnp.asarray(x, jnp.float32) for x in (u, mean, log_std)))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    # stable where 1 - tanh(u)^2 underflows in float32: log(1 - tanh^2) ~ 2 log 2 - 2|u|
    big = jnp.array([-30.0, 30.0])
    np.testing.assert_allclose(sac.tanh_log_det(big), 2 * np.log(2) - 60.0, rtol=1e-6)


def test_tanh_gaussian_sample_density_histogram_1d():
    """Monte-Carlo: a histogram of 400k samples matches exp(log pi(a)) in 1-D."""
    mean, log_std = jnp.array([[0.4]]), jnp.array([[np.log(0.8)]])
    n = 400_000
    a, logp = sac.tanh_gaussian_sample(
        jnp.broadcast_to(mean, (n, 1)), jnp.broadcast_to(log_std, (n, 1)), jax.random.PRNGKey(0)
    )
    a = np.asarray(a[:, 0])
    assert np.all(np.abs(a) < 1) and logp.shape == (n,)
    counts, edges = np.histogram(a, bins=40, range=(-0.95, 0.95))
    centres = 0.5 * (edges[1:] + edges[:-1])
    density = counts / (n * (edges[1] - edges[0]))
    u = np.arctanh(centres)[:, None]
    want = np.exp(sac.tanh_gaussian_log_prob(jnp.asarray(u, jnp.float32), mean, log_std))
    np.testing.assert_allclose(density, want, rtol=0.06, atol=0.02)
    # the log-prob returned with each sample is the density at that sample
    back = sac.tanh_gaussian_log_prob(
        jnp.arctanh(jnp.asarray(a[:1000, None])), mean, log_std
    )
    np.testing.assert_allclose(logp[:1000], back, rtol=1e-3, atol=1e-3)


def test_gaussian_actor_deterministic_action_is_tanh_mean():
    actor = networks.actor_init(jax.random.PRNGKey(0), 4, 2, (8, 8), stochastic=True)
    assert networks.is_stochastic(actor)
    assert actor.layers[-1]["b"].shape == (4,)  # 2 * A outputs
    obs = jax.random.normal(jax.random.PRNGKey(1), (5, 4))
    out = networks.mlp_apply(actor.layers, obs)
    np.testing.assert_allclose(networks.actor_apply(actor, obs), np.tanh(out[:, :2]), rtol=1e-6)
    _, log_std = networks.gaussian_apply(actor, obs)
    assert np.all((log_std >= -5) & (log_std <= 2))
    # the flag survives jit, vmap (as in the evaluation slots) and tree_map
    stacked = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), actor)
    a = jax.jit(jax.vmap(networks.actor_apply))(stacked, jnp.stack([obs, obs]))
    np.testing.assert_allclose(a[1], np.tanh(out[:, :2]), rtol=1e-6)
    td3 = networks.actor_init(jax.random.PRNGKey(0), 4, 2, (8, 8))
    assert not networks.is_stochastic(td3) and td3[-1]["b"].shape == (2,)


# ------------------------------------------------------------ losses by hand
def test_soft_target_beta0_is_min_minus_entropy_by_hand():
    r = jnp.array([1.0, -0.5, 0.0])
    d = jnp.array([0.99, 0.0, 0.5])
    q = jnp.array([[2.0, 1.0, -3.0], [1.5, 4.0, -1.0]])
    logp = jnp.array([-1.0, 0.5, 2.0])
    alpha = 0.2
    y = sac.sac_critic_target(r, d, q, logp, alpha, 0.0)
    by_hand = np.array([1.0 + 0.99 * (1.5 + 0.2), -0.5, 0.0 + 0.5 * (-3.0 - 0.4)])
    np.testing.assert_allclose(y, np.stack([by_hand, by_hand]), rtol=1e-6)
    # beta 1: each critic's own soft target; beta 0.5: the mix of both
    y1 = sac.sac_critic_target(r, d, q, logp, alpha, 1.0)
    np.testing.assert_allclose(y1, r + d * (q - alpha * logp), rtol=1e-6)
    yh = sac.sac_critic_target(r, d, q, logp, alpha, 0.5)
    np.testing.assert_allclose(yh, 0.5 * (y + y1), rtol=1e-6)


def test_actor_loss_by_hand():
    _, agent, batch = setup(B=6)
    key = jax.random.PRNGKey(3)
    loss, logp = sac.sac_actor_loss(agent.actor, agent.critic, batch.obs, 0.3, key)
    mean, log_std = networks.gaussian_apply(agent.actor, batch.obs)
    eps = jax.random.normal(key, mean.shape)
    u = np.asarray(mean + np.exp(log_std) * eps)
    want_logp = sac.tanh_gaussian_log_prob(jnp.asarray(u), mean, log_std)
    q = networks.critic_apply(agent.critic, batch.obs, jnp.tanh(jnp.asarray(u)))
    want = np.mean(0.3 * np.asarray(want_logp) - np.minimum(q[0], q[1]))
    np.testing.assert_allclose(logp, want_logp, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(loss, want, rtol=1e-5)


def test_temperature_loss_by_hand_and_gradient_sign():
    logp = jnp.array([1.0, 3.0])  # entropy -2 below the target -A = -1 (A = 1)
    np.testing.assert_allclose(sac.temperature_loss(0.5, logp, -1.0), -0.5 * (2.0 - 1.0))
    g = jax.grad(sac.temperature_loss)(jnp.float32(0.5), logp, -1.0)
    assert float(g) == -1.0  # descent raises log_alpha: too little entropy -> larger alpha
    g = jax.grad(sac.temperature_loss)(jnp.float32(0.5), jnp.array([-3.0, -1.0]), -1.0)
    assert float(g) == 3.0  # entropy 2 above the target -> alpha decreases


# ------------------------------------------------------------ update steps
def test_sac_agent_and_settings():
    cfg, agent, _ = setup()
    assert (cfg.beta, cfg.beta_lr, cfg.n_critics, cfg.policy_delay, cfg.policy_noise) == (
        0.0, 0.0, 2, 1, 0.0)
    assert (cfg.hidden, cfg.lr, cfg.batch_size) == ((64, 64), 1e-3, 32)  # point: tiny arch
    assert networks.is_stochastic(agent.actor) and not hasattr(agent, "actor_target")
    assert float(agent.log_alpha) == 0.0 and float(agent.hyper.target_entropy) == -2.0
    bsac = resolve({"algo": "sac", "beta": 0.5, "beta_lr": 0.05})
    assert bsac.beta == 0.5 and bsac.beta_lr == 0.05


@pytest.mark.parametrize("env", ["hopper", "humanoid", "halfcheetah"])
def test_sac_runs_at_its_authors_settings(env):
    """algo=sac: 256-256 nets, Adam 3e-4 for actor, critics and temperature,
    batch 256, tau 0.005, target entropy -|A| on every Brax env (humanoid's
    TD3 lr 1e-4 does not apply); explicit keys and arch= still win."""
    cfg = resolve({"env": env, "algo": "sac"})
    assert (cfg.hidden, cfg.lr, cfg.batch_size, cfg.tau) == ((256, 256), 3e-4, 256, 0.005)
    agent = init_agent(jax.random.PRNGKey(0), 11, 3, cfg)
    assert float(agent.hyper.target_entropy) == -3.0
    assert float(agent.alpha_opt.hyperparams["learning_rate"]) == np.float32(3e-4)
    assert float(agent.critic_opt.hyperparams["learning_rate"]) == np.float32(3e-4)
    assert agent.critic[0]["w"].shape == (2, 14, 256)
    over = resolve({"env": env, "algo": "sac", "lr": 1e-3, "batch_size": 100, "tau": 0.01})
    assert (over.lr, over.batch_size, over.tau, over.hidden) == (1e-3, 100, 0.01, (256, 256))
    assert resolve({"env": env, "algo": "sac", "arch": "paper"}).hidden == (400, 300)
    assert resolve({"env": env}).hidden == (400, 300)  # the TD3 family keeps the paper's


def test_soft_returns_loop_oracle():
    """R_t = r_t + sum_{k>=1} gamma^k (r_{t+k} + b_{t+k}) to the episode's end."""
    rng = np.random.default_rng(0)
    r, b = rng.normal(size=(12, 2)), rng.normal(size=(12, 2))
    done = np.zeros((12, 2))
    done[[3, 8, 11], 0] = 1
    done[[5], 1] = 1
    want = np.zeros((12, 2))
    for e in range(2):
        for t in range(12):
            ret, k = r[t, e], 1
            while not done[t + k - 1, e] and t + k < 12:
                ret += 0.9**k * (r[t + k, e] + b[t + k, e])
                k += 1
            want[t, e] = ret
    got = beta_lib.soft_returns(*(jnp.asarray(x, jnp.float32) for x in (r, b, done)), 0.9)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_only_bsac_buffers_store_the_entropy_bonus():
    for over, stored in [({"algo": "sac", "beta": 0.5, "beta_lr": 0.05}, True),
                         ({"algo": "sac"}, False), ({}, False)]:
        cfg = resolve({**POINT, **over})
        state = jax.eval_shape(make_train(cfg).init, jax.random.PRNGKey(0))
        assert (state.buffer.data.bonus is not None) == stored, over


def test_sac_explore_samples_the_policy_and_its_entropy_bonus():
    """a ~ pi(.|s) and the bonus -alpha log pi(a|s) stored for BSAC's soft returns
    (the sign matters: R_t gains the entropy, as the soft target does)."""
    _, agent, batch = setup()
    agent = agent._replace(log_alpha=jnp.log(jnp.float32(0.3)))
    key = jax.random.PRNGKey(3)
    a, bonus = update.sac_explore(agent, batch.obs, key)
    want_a, log_prob = sac.policy_sample(agent.actor, batch.obs, key)
    np.testing.assert_array_equal(a, want_a)
    np.testing.assert_allclose(bonus, -0.3 * np.asarray(log_prob), rtol=1e-5)
    assert np.ptp(np.asarray(log_prob)) > 0  # a batch of distinct log-probabilities


def test_sac_critic_step_soft_target_oracle():
    """q' from the target critics (another net's here, so the online critics'
    values would differ), the mixing at beta 0: the min, minus alpha log pi."""
    cfg, agent, batch = setup()
    other = init_agent(jax.random.PRNGKey(3), 4, 2, cfg).critic
    agent = agent._replace(log_alpha=jnp.log(jnp.float32(0.3)), critic_target=other)
    key = jax.random.PRNGKey(7)
    _, m = sac_critic_step(agent, batch, key)
    a, logp = sac.policy_sample(agent.actor, batch.next_obs, jax.random.split(key)[0])
    q1, q2 = networks.critic_apply(agent.critic_target, batch.next_obs, a)
    y = batch.reward + 0.99 * (1 - batch.terminal) * (np.minimum(q1, q2) - 0.3 * logp)
    c1, c2 = networks.critic_apply(agent.critic, batch.obs, batch.action)
    np.testing.assert_allclose(m["critic_loss"], np.mean((c1 - y) ** 2) + np.mean((c2 - y) ** 2),
                               rtol=1e-5)


def test_sac_update_step_moves_actor_temperature_and_targets():
    _, agent, batch = setup()
    new, m = jax.jit(update_step)(agent, batch, jax.random.PRNGKey(0))
    assert np.isfinite(m["actor_loss"]) and float(m["actor_loss"]) != 0.0
    assert not np.allclose(new.actor.layers[0]["w"], agent.actor.layers[0]["w"])
    assert float(new.log_alpha) != float(agent.log_alpha)
    moved = jax.tree_util.tree_map(lambda a, b: np.abs(a - b).max(), new.critic_target,
                                   agent.critic_target)
    assert max(jax.tree_util.tree_leaves(moved)) > 0
    # update_block with one batch (policy_delay 1) is the same step
    blk, _ = jax.jit(update_block)(agent, jax.tree_util.tree_map(lambda x: x[None], batch),
                                   jax.random.PRNGKey(5))
    step, _ = jax.jit(update_step)(agent, batch, jax.random.fold_in(jax.random.PRNGKey(5), 0))
    for x, y in zip(jax.tree_util.tree_leaves(blk), jax.tree_util.tree_leaves(step)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)


def test_sac_actor_step_polyak_targets_at_tau_oracle():
    """After the actor step: critic_target' = tau critic + (1 - tau) critic_target,
    leaf by leaf (numpy), with tau of the config (and another value of it)."""
    for tau in (None, 0.3):
        cfg, agent, batch = setup(**({} if tau is None else {"tau": tau}))
        tau = cfg.tau if tau is None else tau
        agent = agent._replace(critic_target=init_agent(jax.random.PRNGKey(3), 4, 2, cfg).critic)
        new, _ = jax.jit(update.sac_actor_step)(agent, batch.obs, jax.random.PRNGKey(0))
        leaves = jax.tree_util.tree_leaves
        for got, online, target in zip(leaves(new.critic_target), leaves(agent.critic),
                                       leaves(agent.critic_target)):
            want = tau * np.asarray(online) + (1 - tau) * np.asarray(target)
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
        # the critics themselves are the actor step's input, unchanged
        for a, b in zip(leaves(new.critic), leaves(agent.critic)):
            np.testing.assert_array_equal(a, b)


def test_sac_update_step_jit_vmap_over_seeds():
    cfg, _, batch = setup()
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    agents = jax.vmap(lambda k: init_agent(k, 4, 2, cfg))(keys)
    step = jax.jit(jax.vmap(update_step, in_axes=(0, None, 0)))
    first = None
    for i in range(200):
        agents, m = step(agents, batch, jax.random.split(jax.random.PRNGKey(i), 3))
        first = m["critic_loss"] if first is None else first
    assert agents.log_alpha.shape == (3,) and np.all(np.isfinite(agents.log_alpha))
    assert np.all(np.asarray(m["critic_loss"]) < 0.5 * np.asarray(first))
    # the policy's entropy stays near its target: alpha went down from 1 on this batch
    assert np.all(np.asarray(agents.log_alpha) < 0.0)


# ------------------------------------------------------------ training
@pytest.mark.parametrize("over", [{}, {"beta": 0.5, "beta_lr": 0.05, "num_envs": 2}])
def test_sac_train_runs_jitted(over):
    cfg = resolve({**POINT, "total_steps": 2_000, "algo": "sac", **over})
    state, out = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(1))
    assert np.all(np.isfinite(out["eval_returns"]))
    assert np.all(out["chunks"].finite) and np.all(np.isfinite(out["chunks"].alpha))
    assert out["chunks"].alpha.shape == (cfg.num_chunks,)
    assert networks.is_stochastic(state.agent.actor)
    if over:  # BSAC: beta is learned by the BTD3 beta update
        assert int(state.agent.beta.updates) > 0 and float(state.agent.beta.value) != 0.5
    else:
        assert float(state.agent.beta.value) == 0.0


def test_sac_learns_point_env():
    """SAC on the 2-D point env, as test_btd3_learns_point_env: from about -40 to
    -60 to above -12 within 10,000 env steps for both seeds (seen: -4.7, -6.6)."""
    cfg = resolve({**POINT, "total_steps": 10_000, "eval_every": 2_000, "algo": "sac"})
    _, out = jax.jit(jax.vmap(make_train(cfg).train))(jax.random.split(jax.random.PRNGKey(0), 2))
    curves = np.asarray(out["eval_returns"]).mean(-1)
    assert np.all(curves[:, 0] < -25)
    assert np.all(curves[:, -1] > -12), curves


def test_cli_runs_sac(tmp_path):
    out = tmp_path / "run"
    r = cli("env=point", "algo=sac", "seeds=2", "total_steps=2000", "eval_every=1000",
            "warmup_steps=500", f"out={out}")
    assert r.returncode == 0, r.stderr
    assert "sac on point" in r.stdout and (out / "summary.json").is_file()
