"""The Fig. 1 bias probe: rollouts from restored simulator states."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import bias, envs, networks, replay, resolve
from jbtd3.train import make_train
from jbtd3.types import Transition


def direct_return(env, actor, state, action, gamma, horizon):
    """Oracle: a plain Python loop from the ORIGINAL state (no restore). Also
    returns the first step's reward and termination (what the buffer stores)."""
    ret, disc, a, first = 0.0, 1.0, action, None
    for _ in range(horizon):
        state, obs, r, term = env.step(state, a)
        first = first or (float(r), float(term))
        ret += disc * float(r)
        if float(term) > 0:
            break
        disc *= gamma
        a = networks.actor_apply(actor, obs)
    return ret, first


@pytest.mark.parametrize("name", ["point", "pendulum"])
def test_rollout_from_restored_state_matches_direct_rollout(name):
    env = envs.make_env(name)
    actor = networks.actor_init(jax.random.PRNGKey(3), env.obs_size, env.action_size, (16, 16))
    states, obs = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    # walk a few steps so the states are not fresh resets
    for _ in range(3):
        states, obs, _, _ = jax.vmap(env.step)(states, networks.actor_apply(actor, obs))
    sim = jax.vmap(env.sim_state)(states)
    restored, robs = jax.vmap(env.restore)(sim)
    np.testing.assert_allclose(robs, obs, atol=1e-6)
    action = jax.random.uniform(jax.random.PRNGKey(5), (4, env.action_size), minval=-1, maxval=1)
    wants, firsts = [], []
    for i in range(4):
        s_i = jax.tree_util.tree_map(lambda x, i=i: x[i], states)
        want, first = direct_return(env, actor, s_i, action[i], 0.9, 30)
        wants.append(want)
        firsts.append(first)
    r0, t0 = (jnp.array(x, jnp.float32) for x in zip(*firsts))
    got = bias.true_returns(env, actor, sim, action, r0, t0, 0.9, 30)
    np.testing.assert_allclose(got, wants, rtol=1e-5, atol=1e-5)
    # the first step's reward is the stored one, not a re-computed one
    shifted = bias.true_returns(env, actor, sim, action, r0 + 1.0, t0, 0.9, 30)
    np.testing.assert_allclose(shifted - got, 1.0, rtol=1e-5)


def test_true_returns_stop_at_termination():
    """Counter env: reward 1 per step, terminates on the 3rd step from x=0."""

    def step(x, a):
        # after termination the "physics" goes non-finite: it must not leak in
        r = jnp.where(x + 1 > 3, jnp.nan, 1.0)
        return x + 1, jnp.stack([x + 1]), r, (x + 1 >= 3).astype(jnp.float32)

    env = envs.Env("counter", 1, 1, None, step, lambda x: jnp.stack([x]),
                   lambda s: (s[0], s))
    actor = networks.actor_init(jax.random.PRNGKey(0), 1, 1, (4,))
    got = bias.true_returns(env, actor, jnp.array([[0.0], [2.0]]), jnp.zeros((2, 1)),
                            jnp.ones(2), jnp.array([0.0, 1.0]), 0.5, 10)
    # from 0: 1 + .5 + .25 (ends at x=3); from 2: the stored step already terminated
    np.testing.assert_allclose(got, [1.75, 1.0])


def test_training_stores_the_state_behind_each_obs():
    """Point env: its sim state is its obs, so the stored sim must equal the
    stored obs row by row (not s', not a reset)."""
    cfg = resolve({"env": "point", "total_steps": 2_000, "eval_every": 1_000,
                   "warmup_steps": 500, "store_sim_state": True})
    trainer = make_train(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    state, _, _ = jax.jit(trainer.chunk)(state, np.int32(0))
    n = int(state.buffer.rows)
    assert n > 0
    np.testing.assert_array_equal(state.buffer.data.sim[:n], state.buffer.data.obs[:n])
    assert not np.array_equal(state.buffer.data.sim[:n], state.buffer.data.next_obs[:n])
    out = jax.jit(lambda s, k: bias.probe(envs.make_env("point"), s.agent, s.buffer, k, 64, 20))(
        state, jax.random.PRNGKey(1))
    assert int(out.pairs) == 64
    assert np.isfinite([out.q_mean, out.q_min, out.true_return]).all()
    # point rewards are -distance, at most 20 steps: the truth lies in (-20 * 3, 0]
    assert -60.0 < float(out.true_return) <= 0.0
    # the estimates: the ONLINE critics (the targets here another net's) at the
    # probe's draws, their mean and their min (TD3's convention), averaged
    agent = state.agent._replace(critic=make_train(cfg).init(jax.random.PRNGKey(7)).agent.critic)
    out = bias.probe(envs.make_env("point"), agent, state.buffer, jax.random.PRNGKey(1), 64, 20)
    batch = replay.sample(state.buffer, jax.random.PRNGKey(1), 64)
    q = np.asarray(networks.critic_apply(agent.critic, batch.obs, batch.action), np.float64)
    assert q.shape[0] == 2 and not np.allclose(q[0], q[1])
    np.testing.assert_allclose([out.q_mean, out.q_min], [q.mean(), q.min(0).mean()], rtol=1e-5)


def test_probe_without_sim_state_is_refused():
    cfg = resolve({"env": "point", "total_steps": 2_000, "eval_every": 1_000})
    state = make_train(cfg).init(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="store_sim_state"):
        bias.probe(envs.make_env("point"), state.agent, state.buffer, jax.random.PRNGKey(0), 8, 5)


def test_replay_carries_optional_sim_leaf():
    row = Transition(jnp.zeros((2, 3)), jnp.zeros((2, 1)), jnp.zeros(2), jnp.zeros((2, 3)),
                     jnp.zeros(2), jnp.zeros(2), jnp.arange(8.0).reshape(2, 4))
    buf = replay.add(replay.init(row, 5), row)
    assert buf.data.sim.shape == (6, 2, 4)
    np.testing.assert_array_equal(buf.data.sim[0], row.sim)
    assert replay.sample(buf, jax.random.PRNGKey(0), 3).sim.shape == (3, 4)


@pytest.mark.slow
def test_brax_hopper_restore_reproduces_state():
    """qpos/qvel -> State: same obs, and the same next step as the original."""
    env = envs.make_env("hopper", "fast")
    s, _ = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    for k in range(25):  # a moving body: joints swing, the torso falls and tilts
        s, *_ = step(s, jnp.full((env.action_size,), 0.8 * (-1) ** (k // 4)))
    assert float(jnp.abs(s.pipeline_state.qd).max()) > 0.5
    r, robs = jax.jit(lambda x: env.restore(env.sim_state(x)))(s)
    # obs[0] is Brax's torso height from x.pos, which after a step lags q by one
    # physics substep; restored, it is exact. Everything else is q and qd.
    np.testing.assert_allclose(robs[1:], s.obs[1:], atol=1e-6)
    np.testing.assert_allclose(robs[0], s.obs[0], atol=2e-3)
    a = jnp.full((env.action_size,), 0.5)
    s1, o1, _, d1 = step(s, a)
    s2, o2, _, d2 = step(r, a)
    # the dynamics read q and qd only: the next states agree (to the solver's
    # warm start); the first reward is taken from the buffer (see bias.true_returns)
    np.testing.assert_allclose(o2, o1, atol=2e-3)
    assert float(d1) == float(d2)


def test_true_returns_never_revive_a_terminated_episode():
    """Counter env whose termination flag is a one-step pulse (at x=3, then 0 again):
    the rewards after it still count for nothing."""

    def step(x, a):
        return x + 1, jnp.stack([x + 1]), jnp.float32(1.0), (x + 1 == 3).astype(jnp.float32)

    env = envs.Env("pulse", 1, 1, None, step, lambda x: jnp.stack([x]), lambda s: (s[0], s))
    actor = networks.actor_init(jax.random.PRNGKey(0), 1, 1, (4,))
    got = bias.true_returns(env, actor, jnp.array([[0.0]]), jnp.zeros((1, 1)), jnp.ones(1),
                            jnp.zeros(1), 0.5, 8)
    np.testing.assert_allclose(got, [1.75])  # 1 + .5 + .25, ended at x=3


def test_probe_oracle_on_a_hand_filled_buffer():
    """No training: 5 point-env transitions written by hand. The probe's truth is
    the mean of direct rollouts of its draws with the AGENT's gamma (0.5 here) and
    the stored first reward; its estimates the online critics' at the same draws.
    A buffer with no rows counts nothing (0 pairs, zeros), whatever its storage."""
    cfg = resolve({"env": "point", "total_steps": 2_000, "eval_every": 1_000,
                   "buffer_size": 4_000, "store_sim_state": True, "gamma": 0.5})
    env = envs.make_env("point")
    agent = make_train(cfg, env).init(jax.random.PRNGKey(0)).agent
    states, obs = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), 5))
    actions = jax.random.uniform(jax.random.PRNGKey(2), (5, 2), minval=-1, maxval=1)
    _, next_obs, r, term = jax.vmap(env.step)(states, actions)
    sim = jax.vmap(env.sim_state)(states)
    rows = Transition(obs, actions, r, next_obs, term, term, sim)
    one = jax.tree_util.tree_map(lambda x: x[:1], rows)
    buf = replay.init(one, 8)
    for i in range(5):
        buf = replay.add(buf, jax.tree_util.tree_map(lambda x, i=i: x[i:i + 1], rows))
    key, pairs, horizon = jax.random.PRNGKey(3), 6, 8
    out = bias.probe(env, agent, buf, key, pairs, horizon)
    batch = replay.sample(buf, key, pairs)
    want = []
    for i in range(pairs):
        s_i, _ = env.restore(batch.sim[i])
        ret, (r0, _) = direct_return(env, agent.actor, s_i, batch.action[i], 0.5, horizon)
        assert r0 == pytest.approx(float(batch.reward[i]), abs=1e-6)
        want.append(ret)
    q = np.asarray(networks.critic_apply(agent.critic, batch.obs, batch.action), np.float64)
    assert int(out.pairs) == pairs
    np.testing.assert_allclose([out.q_mean, out.q_min, out.true_return],
                               [q.mean(), q.min(0).mean(), np.mean(want)], rtol=1e-5, atol=1e-6)
    assert abs(np.mean(want) - float(batch.reward.mean())) > 1e-3  # the tail counts
    empty = bias.probe(env, agent, buf._replace(rows=jnp.int32(0)), key, pairs, horizon)
    assert int(empty.pairs) == 0
    assert [float(x) for x in empty[:3]] == [0.0, 0.0, 0.0]


def test_probe_leaves_out_rollouts_of_non_finite_physics():
    """A 1-D env whose step from x >= 2 blows up (NaN state, obs and reward) while
    alive: draws starting at x = 0 roll out finitely, those at x = 2 fault. The
    probe's means are over the finite draws only (by hand: the same draws probed
    in a buffer of the finite rows alone), `faulted` counts the others, and if every
    draw faults the means are NaN."""

    def step(x, a):
        nx = jnp.where(x >= 2, jnp.nan, x + 1)
        return nx, jnp.stack([nx]), nx * 0 + 1.0, jnp.float32(0.0)

    env = envs.Env("blow", 1, 1, None, step, lambda x: jnp.stack([x]), lambda s: (s[0], s))
    actor = networks.actor_init(jax.random.PRNGKey(0), 1, 1, (4,))
    critic = networks.critic_init(jax.random.PRNGKey(1), 1, 1, (4,), 2)

    class Agent:  # the fields bias.probe reads
        pass

    agent = Agent()
    agent.actor, agent.critic = actor, critic
    agent.hyper = type("H", (), {"gamma": 0.5})()

    def buffer(starts):
        n = len(starts)
        x = jnp.array(starts, jnp.float32)[:, None]
        rows = Transition(x, jnp.zeros((n, 1)), jnp.ones(n), x + 1, jnp.zeros(n), jnp.zeros(n), x)
        buf = replay.init(jax.tree_util.tree_map(lambda v: v[:1], rows), 8)
        for i in range(n):
            buf = replay.add(buf, jax.tree_util.tree_map(lambda v, i=i: v[i:i + 1], rows))
        return buf

    key, pairs, horizon = jax.random.PRNGKey(3), 12, 2
    mixed = buffer([0.0, 2.0, 0.0, 2.0])  # rows 0, 2 finite; 1, 3 fault
    out = bias.probe(env, agent, mixed, key, pairs, horizon)
    batch = replay.sample(mixed, key, pairs)
    good = np.asarray(batch.obs[:, 0]) == 0.0
    q = np.asarray(networks.critic_apply(critic, batch.obs, batch.action), np.float64)
    # from x = 0: reward 1 (stored, the step to x = 1), then the step to x = 2: 1 + 0.5
    assert int(out.pairs) == good.sum() and int(out.faulted) == pairs - good.sum() > 0
    np.testing.assert_allclose(
        [out.q_mean, out.q_min, out.true_return],
        [q.mean(0)[good].mean(), q.min(0)[good].mean(), 1 + 0.5], rtol=1e-5)
    bad = bias.probe(env, agent, buffer([2.0]), key, pairs, horizon)
    assert int(bad.pairs) == 0 and int(bad.faulted) == pairs
    assert all(np.isnan(float(x)) for x in bad[:3])


def bounded_return(next_x, bound):
    """true_returns of a 1-D env (obs = state, reward 1 a step, never terminating)
    whose step maps x to next_x(x), from x = 1, horizon 3, gamma 0.5."""

    def step(x, a):
        nx = next_x(x)
        return nx, jnp.stack([nx]), jnp.float32(1.0), jnp.float32(0.0)

    env = envs.Env("line", 1, 1, None, step, lambda x: jnp.stack([x]), lambda s: (s[0], s))
    actor = networks.actor_init(jax.random.PRNGKey(0), 1, 1, (4,))
    return bias.true_returns(env, actor, jnp.array([[1.0]]), jnp.zeros((1, 1)), jnp.ones(1),
                             jnp.zeros(1), 0.5, 3, bound)


def test_true_returns_with_a_bound_fault_on_a_step_beyond_it():
    """The state grows 100-fold per step: the rollout's obs are 100 (the stored
    step's), 1e4, 1e6. Without a bound the return is 1 + .5 + .25; with bound 1e5
    the third step is beyond it, so the return is NaN (a fault, left out by
    `probe`); with bound 1e7 nothing is."""
    grow = lambda x: x * 100.0  # noqa: E731
    np.testing.assert_allclose(bounded_return(grow, 0.0), [1.75])
    assert np.isnan(np.asarray(bounded_return(grow, 1e5))).all()
    np.testing.assert_allclose(bounded_return(grow, 1e7), [1.75])


def test_true_returns_test_the_re_simulated_first_step_too():
    """The first (stored) step jumps from 1 to 100 and every later one to 0: only
    the first step's obs is beyond bound 50, and the return is still NaN (a stored
    fault re-simulated from its state blows up again at once); bound 0: 1.75."""
    jump = lambda x: jnp.where(x == 1.0, 100.0, 0.0)  # noqa: E731
    np.testing.assert_allclose(bounded_return(jump, 0.0), [1.75])
    assert np.isnan(np.asarray(bounded_return(jump, 50.0))).all()
