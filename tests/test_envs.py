import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import envs


def vector_step(env, episode_length, carry, action, key, bound=0.0):
    """E env steps then the auto-reset, as the trainer composes them."""
    stepped = jax.vmap(env.step)(carry.state, action)
    return envs.auto_reset(env, episode_length, carry, action, stepped, key, bound=bound)


def counter_env(terminate_at=3):
    """obs = [count, tag]; reward = new count; terminates when count hits terminate_at."""

    def reset(key):
        tag = jax.random.uniform(key)
        return (jnp.float32(0.0), tag), jnp.stack([0.0, tag])

    def step(state, action):
        c, tag = state
        c = c + 1.0
        return (c, tag), jnp.stack([c, tag]), c, (c == terminate_at).astype(jnp.float32)

    return envs.Env("counter", 2, 1, reset, step)


def run(env, length, n_steps, num_envs=2):
    carry = envs.vector_reset(env, jax.random.PRNGKey(0), num_envs)
    out = []
    for i in range(n_steps):
        a = jnp.zeros((num_envs, 1))
        new, tr, fin, _ = vector_step(env, length, carry, a, jax.random.PRNGKey(i + 1))
        out.append((carry, new, tr, fin))
        carry = new
    return out


def test_termination_keeps_true_next_obs_and_fresh_reset():
    steps = run(counter_env(3), length=10, n_steps=3)
    old, new, tr, fin = steps[-1]
    np.testing.assert_array_equal(tr.terminal, [1, 1])
    np.testing.assert_array_equal(tr.done, [1, 1])
    np.testing.assert_array_equal(tr.next_obs[:, 0], [3, 3])  # the real s', not a reset
    np.testing.assert_array_equal(tr.next_obs[:, 1], old.obs[:, 1])
    np.testing.assert_array_equal(new.obs[:, 0], [0, 0])  # carry restarts
    assert np.all(np.asarray(new.obs[:, 1]) != np.asarray(old.obs[:, 1]))  # fresh noise
    np.testing.assert_array_equal(new.t, [0, 0])
    np.testing.assert_allclose(fin, [6.0, 6.0])  # 1 + 2 + 3
    for _, _, tr_early, fin_early in steps[:-1]:
        np.testing.assert_array_equal(tr_early.done, [0, 0])
        np.testing.assert_array_equal(fin_early, [0, 0])


def test_a_non_finite_step_truncates_its_episode_and_stores_nothing_non_finite():
    """The counter env, but env 0's second step blows up (obs and reward NaN, as a
    simulator fault does): that env's transition keeps s' = s and reward 0, ends
    its episode as a truncation (not a termination, though the env's health test
    reads the NaN state as a fall, as Brax's hopper does), returns no finished
    episode and restarts; env 1 is untouched. Hand-computed."""
    base = counter_env(terminate_at=10)

    def step(state, action):
        state, obs, reward, terminated = base.step(state, action)
        blown = (state[0] == 2.0) & (action[0] > 0)
        obs = jnp.where(blown, jnp.nan, obs)
        healthy = jnp.all(obs < 100.0)  # False on NaN
        return state, obs, jnp.where(blown, jnp.nan, reward), jnp.maximum(terminated, ~healthy)

    env = base._replace(step=step)
    carry = envs.vector_reset(env, jax.random.PRNGKey(0), 2)
    a = jnp.array([[1.0], [-1.0]])  # env 0 faults at count 2, env 1 never
    carry, _, _, fault1 = vector_step(env, 10, carry, a, jax.random.PRNGKey(1))
    before = carry
    new, tr, fin, fault = vector_step(env, 10, carry, a, jax.random.PRNGKey(2))
    np.testing.assert_array_equal(fault1, [False, False])
    np.testing.assert_array_equal(fault, [True, False])
    np.testing.assert_array_equal(tr.next_obs[0], before.obs[0])  # s' = s: [1, tag]
    np.testing.assert_array_equal(tr.next_obs[1, 0], 2.0)
    np.testing.assert_array_equal(tr.reward, [0.0, 2.0])
    np.testing.assert_array_equal(tr.terminal, [0, 0])
    np.testing.assert_array_equal(tr.done, [1, 0])
    np.testing.assert_array_equal(fin, [0.0, 0.0])  # no finished episode, no NaN return
    assert np.isfinite(np.asarray(new.obs)).all() and np.isfinite(np.asarray(new.ep_return)).all()
    np.testing.assert_array_equal(new.t, [0, 2])
    np.testing.assert_array_equal(new.obs[:, 0], [0.0, 2.0])  # env 0 restarts
    np.testing.assert_array_equal(new.ep_return, [0.0, 3.0])


def blowing_up_env(obs_value, reward_value):
    """The counter env, but env 0's (action > 0) second step returns obs
    [obs_value, tag] and reward `reward_value`, the other env's the counter's."""
    base = counter_env(terminate_at=10)

    def step(state, action):
        state, obs, reward, terminated = base.step(state, action)
        blown = (state[0] == 2.0) & (action[0] > 0)
        obs = jnp.where(blown, jnp.stack([obs_value, obs[1]]), obs)
        return state, obs, jnp.where(blown, reward_value, reward), terminated

    return base._replace(step=step)


def second_step(env, bound):
    carry = envs.vector_reset(env, jax.random.PRNGKey(0), 2)
    a = jnp.array([[1.0], [-1.0]])
    carry, _, _, _ = vector_step(env, 10, carry, a, jax.random.PRNGKey(1), bound)
    return carry, vector_step(env, 10, carry, a, jax.random.PRNGKey(2), bound)


def test_a_fault_whose_reward_is_finite_stores_reward_0():
    """A blown-up state's reward may stay finite (halfcheetah's is the x
    displacement over dt): NaN obs with reward 1e20 is a fault, and the stored
    reward is 0, not 1e20. Hand-computed."""
    before, (new, tr, fin, fault) = second_step(blowing_up_env(jnp.nan, 1e20), bound=0.0)
    np.testing.assert_array_equal(fault, [True, False])
    np.testing.assert_array_equal(tr.reward, [0.0, 2.0])
    np.testing.assert_array_equal(tr.next_obs[0], before.obs[0])
    np.testing.assert_array_equal(new.ep_return, [0.0, 3.0])


@pytest.mark.parametrize("bound, value, faults", [
    (1e4, 5e4, True),     # beyond the bound: a fault
    (1e4, -5e4, True),    # either sign
    (1e4, 1e4, False),    # at the bound: kept
    (0.0, 5e4, False),    # bound 0: only non-finite values are faults
])
def test_an_observation_beyond_fault_bound_is_a_fault(bound, value, faults):
    """With fault_bound > 0 a finite obs entry beyond +-bound is a fault (s' = s,
    reward 0, a truncation); at the bound, or with bound 0, the step is stored
    as it came. Hand-computed."""
    before, (new, tr, fin, fault) = second_step(blowing_up_env(jnp.float32(value), 2.0), bound)
    np.testing.assert_array_equal(fault, [faults, False])
    if faults:
        np.testing.assert_array_equal(tr.next_obs[0], before.obs[0])
        np.testing.assert_array_equal(tr.reward, [0.0, 2.0])
        np.testing.assert_array_equal(tr.done, [1, 0])
        np.testing.assert_array_equal(new.t, [0, 2])
    else:
        np.testing.assert_array_equal(tr.next_obs[0, 0], value)
        np.testing.assert_array_equal(tr.reward, [2.0, 2.0])
        np.testing.assert_array_equal(tr.done, [0, 0])
        np.testing.assert_array_equal(new.t, [2, 2])
    np.testing.assert_array_equal(tr.terminal, [0, 0])


def test_a_reward_beyond_fault_bound_is_a_fault():
    """A finite obs with reward 1e6 beyond bound 1e4: a fault, stored reward 0."""
    _, (_, tr, fin, fault) = second_step(blowing_up_env(jnp.float32(2.0), 1e6), bound=1e4)
    np.testing.assert_array_equal(fault, [True, False])
    np.testing.assert_array_equal(tr.reward, [0.0, 2.0])
    np.testing.assert_array_equal(fin, [0.0, 0.0])


def test_episodes_after_a_reset_restart_the_simulator_and_the_return_oracle():
    """Three episodes in a row of the counter env (ends at count 3), as a plain
    loop: each starts from a fresh state (counts 0, 1, 2 again, s' = s + 1, the
    reset's tag carried by the state through the episode) and each finished
    return is 1 + 2 + 3, not a running sum over episodes."""
    steps = run(counter_env(3), length=10, n_steps=9)
    tags = []
    for i, (_, _, tr, fin) in enumerate(steps):
        k = i % 3  # the step's count within its episode
        np.testing.assert_array_equal(tr.obs[:, 0], [k, k])
        np.testing.assert_array_equal(tr.next_obs[:, 0], [k + 1, k + 1])
        np.testing.assert_array_equal(tr.next_obs[:, 1], tr.obs[:, 1])  # the state's own tag
        np.testing.assert_allclose(fin, [6.0, 6.0] if k == 2 else [0.0, 0.0])
        if k == 0:
            tags.append(np.asarray(tr.obs[:, 1]))
    assert len({float(t[0]) for t in tags}) == 3  # each episode's reset drew its own noise


def test_time_limit_is_truncation_not_termination():
    steps = run(counter_env(100), length=2, n_steps=4)
    dones = [np.asarray(s[2].done) for s in steps]
    terms = [np.asarray(s[2].terminal) for s in steps]
    np.testing.assert_array_equal(dones, [[0, 0], [1, 1], [0, 0], [1, 1]])
    np.testing.assert_array_equal(terms, np.zeros((4, 2)))
    np.testing.assert_array_equal(steps[1][2].next_obs[:, 0], [2, 2])


def test_step_together_matches_separate_steps():
    env = envs.point_env()
    s1, _ = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    s2, _ = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), 2))
    a1, a2 = jnp.ones((3, 2)), -jnp.ones((2, 2))
    o1, o2 = envs.step_together(env, [s1, s2], [a1, a2])
    for got, (s, a) in zip([o1, o2], [(s1, a1), (s2, a2)]):
        want = jax.vmap(env.step)(s, a)
        for x, y in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_brax_hopper_adapter_true_terminal_obs():
    """On MJX hopper: random actions until it falls; the stored s' is the fallen
    state (unhealthy), the carried obs is a fresh reset, truncation stays apart."""
    env = envs.make_env("hopper", "fast")
    carry = envs.vector_reset(env, jax.random.PRNGKey(0), 2)
    step = jax.jit(lambda c, a, k: vector_step(env, 1000, c, a, k))
    key = jax.random.PRNGKey(1)
    for _ in range(400):
        key, ka, ks = jax.random.split(key, 3)
        a = jax.random.uniform(ka, (2, env.action_size), minval=-1, maxval=1)
        new, tr, fin, _ = step(carry, a, ks)
        if float(tr.terminal.max()) > 0:
            e = int(np.argmax(np.asarray(tr.terminal)))
            assert float(tr.done[e]) == 1.0
            # s' is what the raw env step returns from the pre-step state ...
            pre = jax.tree_util.tree_map(lambda x: x[e], carry.state)
            np.testing.assert_allclose(tr.next_obs[e], jax.jit(env.step)(pre, a[e])[1], atol=1e-5)
            # ... and the carried obs is a fresh reset from this step's key
            fresh = jax.jit(env.reset)(jax.random.split(ks, 2)[e])[1]
            np.testing.assert_allclose(new.obs[e], fresh, atol=1e-6)
            assert not np.allclose(tr.next_obs[e], new.obs[e])
            assert int(new.t[e]) == 0 and float(fin[e]) != 0.0
            return
        carry = new
    pytest.fail("hopper never terminated under random actions")


def test_reset_pool_restarts_from_its_states_only():
    """reset_pool=P: finished envs restart from one of the P states drawn at the
    start (uniform draws), the pool itself never changes, and the default
    (no pool) draws fresh resets."""
    env = envs.make_env("point")
    carry = envs.vector_reset(env, jax.random.PRNGKey(0), 8, pool_size=3)
    pool_obs = np.asarray(carry.pool[1])
    assert pool_obs.shape == (3, 4)
    seen = set()
    for t in range(30):
        action = jnp.zeros((8, 2))
        stepped = jax.vmap(env.step)(carry.state, action)
        carry, tr, _, _ = envs.auto_reset(env, 3, carry, action, stepped, jax.random.PRNGKey(t))
        np.testing.assert_array_equal(carry.pool[1], pool_obs)  # the pool never changes
        if t % 3 == 2:  # every env hit the 3-step limit: all restarted from the pool
            for o in np.asarray(carry.obs):
                hits = np.where(np.all(np.isclose(pool_obs, o), axis=1))[0]
                assert len(hits) == 1
                seen.add(int(hits[0]))
    assert seen == {0, 1, 2}
    fresh = envs.vector_reset(env, jax.random.PRNGKey(0), 8)
    assert fresh.pool is None


def test_reset_pool_trains_and_changes_the_restarts():
    from jbtd3 import resolve
    from jbtd3.train import make_train

    base = {"env": "pendulum", "total_steps": 600, "eval_every": 300, "warmup_steps": 200,
            "eval_episodes": 2, "episode_length": 50}
    out = {}
    for pool in (0, 16):
        cfg = resolve({**base, "reset_pool": pool})
        state, res = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(0))
        assert np.all(np.isfinite(res["eval_returns"]))
        out[pool] = (state, res)
    assert out[0][0].env.pool is None
    assert out[16][0].env.pool[1].shape == (16, 3)
    # the pool changes where episodes restart, so training differs
    assert not np.allclose(out[0][1]["eval_returns"], out[16][1]["eval_returns"])


def test_making_a_brax_env_prints_nothing_of_mujoco_warp():
    """mujoco.mjx prints 'Failed to import warp' where MuJoCo Warp (an optional GPU
    backend) is absent; the trainer does not use it, so the note is dropped."""
    import subprocess
    import sys

    code = "from jbtd3 import envs; print('obs', envs.make_env('inverted_pendulum').obs_size)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"}, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == ["obs 4"], r.stdout


def test_solver_presets_are_recorded_as_set():
    """Env.solver is MJX's solver as the preset left it; a run writes it to
    config.json (run.solver_record), so a later change of a preset shows."""
    from jbtd3 import run

    fast, accurate = envs.make_env("walker2d", "fast"), envs.make_env("walker2d", "accurate")
    assert dict(fast.solver) == {"iterations": 2, "ls_iterations": 8}
    assert dict(accurate.solver) == {"iterations": 4, "ls_iterations": 50}  # Brax's own
    assert dict(envs.make_env("hopper").solver) == {"iterations": 1, "ls_iterations": 4}
    assert run.solver_record(fast) == {"solver": {"iterations": 2, "ls_iterations": 8}}
    hash(fast)  # an Env is a cache key (render's rollout program)
    other = envs.brax_env("walker2d", "fast", {"iterations": 3, "ls_iterations": 5})
    assert dict(other.solver) == {"iterations": 3, "ls_iterations": 5}  # a candidate
    assert envs.make_env("pendulum").solver is None and run.solver_record(
        envs.make_env("pendulum")) == {}
