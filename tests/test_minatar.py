"""MinAtar (issue 13): the conv torso against a plain-loop convolution, centered
RMSProp against PyTorch's update written out, the gymnax MinAtar adapter, the
minatar preset, and the trainer over two seeds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import networks


def conv_oracle(torso, grid):
    """ReLU(valid 3x3 conv) of one [H, W, C] grid by loops, flattened (H', W', F)."""
    w, b = np.asarray(torso["conv_w"]), np.asarray(torso["conv_b"])
    h, wd, c = grid.shape
    f = w.shape[-1]
    out = np.zeros((h - 2, wd - 2, f))
    for i in range(h - 2):
        for j in range(wd - 2):
            for o in range(f):
                acc = b[o]
                for di in range(3):
                    for dj in range(3):
                        for ci in range(c):
                            acc += grid[i + di, j + dj, ci] * w[di, dj, ci, o]
                out[i, j, o] = max(acc, 0.0)
    return out.reshape(-1)


def test_conv_torso_matches_loop():
    q = networks.q_init(jax.random.PRNGKey(0), 10 * 10 * 4, 3, (8,), 2, grid=(10, 10, 4),
                        conv=5)
    torso0 = jax.tree_util.tree_map(lambda x: x[0], q.layers[0])
    assert torso0["conv_w"].shape == (3, 3, 4, 5)
    assert q.layers[1]["w"].shape == (2, 8 * 8 * 5, 8)  # [K, (H-2)(W-2)F, hidden]
    rng = np.random.default_rng(0)
    obs = (rng.random((3, 400)) < 0.3).astype(np.float32)  # MinAtar grids are 0/1
    got = np.asarray(networks.conv_torso(torso0, jnp.asarray(obs)))
    for n in range(3):
        np.testing.assert_allclose(got[n], conv_oracle(torso0, obs[n].reshape(10, 10, 4)),
                                   rtol=1e-5, atol=1e-6)
    # the Q nets: [K, B, A], net k reads its own torso
    qv = networks.q_values(q, jnp.asarray(obs))
    assert qv.shape == (2, 3, 3)
    layers1 = jax.tree_util.tree_map(lambda x: x[1], q.layers)
    h = networks.conv_torso(layers1[0], jnp.asarray(obs))
    np.testing.assert_allclose(qv[1], networks.mlp_apply(layers1[1:], h), rtol=1e-5)


def test_conv_torso_refuses_non_square_obs():
    torso = {"conv_w": jnp.zeros((3, 3, 4, 2)), "conv_b": jnp.zeros(2)}
    with pytest.raises(AssertionError, match="square"):
        networks.conv_torso(torso, jnp.zeros((1, 4 * 12)))


def test_rmsprop_step_is_pytorch_centered_rmsprop():
    """Three steps on a quadratic against torch.optim.RMSprop(centered=True,
    momentum, alpha, eps) written out: eps outside the square root."""
    from jbtd3 import resolve
    from jbtd3.update import RMSPropState, opt_init, opt_step

    cfg = resolve({"env": "breakout_minatar", "algo": "dqn"})
    assert cfg.optimizer == "rmsprop" and cfg.lr == 2.5e-4
    target = np.array([1.0, -2.0, 0.5], np.float32)
    params = jnp.zeros(3)
    state = opt_init(cfg, params)
    assert isinstance(state, RMSPropState)

    def loss(p, tgt):
        return jnp.sum((p - tgt) ** 2 * jnp.array([1.0, 3.0, 10.0])), None

    p_ref = np.zeros(3)
    sq, ga, buf = np.zeros(3), np.zeros(3), np.zeros(3)
    lr, alpha, eps, mom = 2.5e-4, 0.95, 0.01, 0.95
    for _ in range(3):
        params, state, _, _ = opt_step(loss, params, state, jnp.asarray(target))
        g = 2 * (p_ref - target) * np.array([1.0, 3.0, 10.0])
        sq = alpha * sq + (1 - alpha) * g * g
        ga = alpha * ga + (1 - alpha) * g
        avg = np.sqrt(sq - ga * ga) + eps
        buf = mom * buf + g / avg
        p_ref = p_ref - lr * buf
        np.testing.assert_allclose(np.asarray(params), p_ref, rtol=1e-5, atol=1e-8)


# ------------------------------------------------------------------ env adapter
@pytest.mark.parametrize("name,channels,n_act", [("breakout_minatar", 4, 3),
                                                 ("asterix_minatar", 4, 5),
                                                 ("space_invaders_minatar", 6, 4),
                                                 ("freeway_minatar", 7, 3)])
def test_minatar_adapter_shapes(name, channels, n_act):
    from jbtd3 import envs

    env = envs.make_env(name)
    assert env.grid == (10, 10, channels) and env.obs_size == 100 * channels
    assert (env.action_size, env.discrete) == (n_act, True)
    _, obs = env.reset(jax.random.PRNGKey(0))
    assert obs.shape == (100 * channels,) and obs.dtype == jnp.float32
    assert set(np.unique(np.asarray(obs))) <= {0.0, 1.0}


def test_breakout_terminates_with_true_final_obs_and_freeway_never_does():
    from jbtd3 import envs

    env = envs.make_env("breakout_minatar")
    carry = envs.vector_reset(env, jax.random.PRNGKey(0), 4)
    step = jax.jit(lambda c, a, k: envs.auto_reset(env, 10_000, c, a,
                                                   jax.vmap(env.step)(c.state, a), k))
    noop = jnp.tile(jax.nn.one_hot(0, 3), (4, 1))  # the paddle stays: the ball is lost
    terminal_seen = False
    for t in range(300):
        raw = jax.vmap(env.step)(carry.state, noop)
        carry, tr, _, _ = step(carry, noop, jax.random.PRNGKey(t))
        np.testing.assert_array_equal(tr.next_obs, raw[1])  # the true s', not the reset
        if np.any(np.asarray(tr.terminal) == 1):
            terminal_seen = True
            break
    assert terminal_seen
    fw = envs.make_env("freeway_minatar")
    state, _ = fw.reset(jax.random.PRNGKey(0))
    fstep = jax.jit(fw.step)
    up = jax.nn.one_hot(1, 3)
    for _ in range(2_600):  # past freeway's 2500-frame clock: a time limit, not a termination
        state, _, _, term = fstep(state, up)
        assert float(term) == 0.0


def test_minatar_preset_and_errors():
    from jbtd3 import ConfigError, resolve

    cfg = resolve({"env": "asterix_minatar", "algo": "bdqn"})
    assert (cfg.arch, cfg.conv, cfg.hidden, cfg.batch_size) == ("minatar", 16, (128,), 32)
    assert (cfg.buffer_size, cfg.warmup_steps, cfg.eps_end, cfg.eps_decay_steps) == (
        100_000, 5_000, 0.1, 105_000)
    assert (cfg.target_every, cfg.loss, cfg.total_steps) == (1_000, "huber", 5_000_000)
    assert cfg.beta_check_every == 1_000
    assert resolve({"env": "freeway_minatar", "algo": "dqn"}).episode_length == 2_500
    assert resolve({"env": "cartpole", "algo": "dqn"}).optimizer == "adam"
    with pytest.raises(ConfigError, match="needs grid observations"):
        resolve({"env": "cartpole", "algo": "dqn", "conv": 8})
    with pytest.raises(ConfigError, match="replay the same random stream"):
        resolve({"env": "asterix_minatar", "algo": "dqn", "reset_pool": 100})
    with pytest.raises(ConfigError, match="optimizer='sgd'"):
        resolve({"env": "cartpole", "algo": "dqn", "optimizer": "sgd"})
    # an MLP on the flat grid is allowed (conv=0)
    assert resolve({"env": "breakout_minatar", "algo": "dqn", "conv": 0}).conv == 0


def test_jit_vmap_train_minatar_two_seeds():
    from jbtd3 import resolve
    from jbtd3.train import make_train

    cfg = resolve({"env": "breakout_minatar", "algo": "bdqn", "total_steps": 600,
                   "eval_every": 300, "warmup_steps": 200, "buffer_size": 1_000,
                   "eval_episodes": 2, "episode_length": 100, "hidden": (16,), "conv": 4,
                   "target_every": 50, "beta_update_every": 50,
                   "beta_check_every": 50})
    state, out = jax.jit(jax.vmap(make_train(cfg).train))(
        jax.random.split(jax.random.PRNGKey(0), 2))
    assert out["eval_returns"].shape == (2, cfg.num_chunks + 1, 2)
    assert np.all(np.isfinite(out["eval_returns"])) and np.all(out["chunks"].finite)
    torso = state.agent.critic.layers[0]
    assert torso["conv_w"].shape == (2, 2, 3, 3, 4, 4)  # [seed, K, 3, 3, C, F]
    from jbtd3.update import RMSPropState

    assert isinstance(state.agent.critic_opt, RMSPropState)  # the minatar arch's optimizer
    assert int(state.agent.updates[0]) == 400


@pytest.mark.parametrize("name", ["cartpole", "acrobot", "breakout_minatar", "asterix_minatar",
                                  "space_invaders_minatar", "freeway_minatar"])
def test_gymnax_restore_steps_exactly_as_the_original(name):
    """sim_state -> restore rebuilds the state, key included: the obs, and 20 steps
    from it, equal those of the original (the bias probe's premise)."""
    from jbtd3 import envs

    env = envs.make_env(name)
    state, obs = env.reset(jax.random.PRNGKey(3))
    step = jax.jit(env.step)
    rng = np.random.default_rng(0)
    for _ in range(15):  # somewhere into an episode
        state, obs, _, _ = step(state, jax.nn.one_hot(rng.integers(env.action_size),
                                                      env.action_size))
    sim = jax.jit(env.sim_state)(state)
    assert sim.dtype == jnp.float32 and sim.ndim == 1
    twin, twin_obs = jax.jit(env.restore)(sim)
    np.testing.assert_array_equal(twin_obs, obs)
    for _ in range(20):
        a = jax.nn.one_hot(rng.integers(env.action_size), env.action_size)
        state, obs, r, term = step(state, a)
        twin, twin_obs, r2, term2 = step(twin, a)
        np.testing.assert_array_equal(twin_obs, obs)
        assert float(r) == float(r2) and float(term) == float(term2)
