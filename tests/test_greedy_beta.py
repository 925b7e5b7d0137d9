"""beta_pairs=greedy: eq. 5 over the episodes of extra envs that follow the
current greedy / deterministic policy (train.Probe), never stored in the replay
buffer. Oracles: the policy applied by hand, and g by plain loops."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import cli

from jbtd3 import ConfigError, logio, networks, resolve
from jbtd3.config import resolve_group
from jbtd3.train import make_train

POINT = {"env": "point", "buffer_size": 20_000, "beta_pairs": "greedy"}


def ordered(buf):
    """The ring's rows in time order (oldest first), as numpy, and their row numbers."""
    cap = buf.data.reward.shape[0] - 1
    rows = int(buf.rows) - cap + np.arange(cap)
    idx = rows % cap
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], buf.data), rows


def test_greedy_envs_follow_the_policy_and_stay_out_of_the_replay_buffer():
    """Through the warm-up (actor fixed): every greedy-env action is the
    deterministic policy at its observation, each greedy env chains obs -> next
    obs between episode ends, and the training envs and replay buffer are exactly
    those of the same run with replay pairs. After the warm-up each chunk's first
    greedy actions are the current actor's (not its target's)."""
    over = {**POINT, "num_envs": 2, "beta_envs": 3, "warmup_steps": 400,
            "total_steps": 800, "eval_every": 200}
    cfg = resolve(over)
    trainer = make_train(cfg)
    plain = make_train(resolve({k: v for k, v in over.items()
                                if k not in ("beta_pairs", "beta_envs")}))
    state = trainer.init(jax.random.PRNGKey(3))
    other = plain.init(jax.random.PRNGKey(3))
    assert other.probe is None and state.probe.env.obs.shape[0] == 3
    actor0 = state.agent.actor
    for c in range(2):  # 400 env steps: the warm-up
        state, _, _ = jax.jit(trainer.chunk)(state, np.int32(c))
        other, _, _ = jax.jit(plain.chunk)(other, np.int32(c))
    for x, y in zip(jax.tree_util.tree_leaves((state.buffer, state.env)),
                    jax.tree_util.tree_leaves((other.buffer, other.env))):
        np.testing.assert_array_equal(x, y)
    assert int(state.probe.buffer.rows) == int(state.buffer.rows) == 400 // cfg.num_envs
    d, rows = ordered(state.probe.buffer)
    seen = rows >= 0
    obs, act = d.obs[seen], d.action[seen]
    want = networks.actor_apply(actor0, jnp.asarray(obs.reshape(-1, obs.shape[-1])))
    np.testing.assert_allclose(act.reshape(want.shape), want, rtol=1e-6, atol=1e-6)
    done = d.done[seen]
    assert np.all(done.sum(axis=0) >= 2)  # point's 50-step episodes ended in every env
    cont = done[:-1] == 0
    np.testing.assert_array_equal(d.next_obs[seen][:-1][cont], obs[1:][cont])
    for c in range(2, 4):  # learning: the actor moves every iteration
        actor, rows_before = state.agent.actor, int(state.probe.buffer.rows)
        state, _, _ = jax.jit(trainer.chunk)(state, np.int32(c))
        cap = state.probe.buffer.data.reward.shape[0] - 1
        first = jax.tree_util.tree_map(lambda x: np.asarray(x)[rows_before % cap],
                                       state.probe.buffer.data)
        np.testing.assert_allclose(first.action, networks.actor_apply(actor, first.obs),
                                   rtol=1e-6, atol=1e-6)
        assert not np.allclose(first.action,
                               networks.actor_apply(state.agent.actor_target, first.obs))


def test_greedy_envs_restart_from_the_training_envs_reset_pool():
    """reset_pool=P: the greedy envs keep no pool of their own; a finished greedy
    episode restarts from one of the training envs' P reset states."""
    cfg = resolve({**POINT, "beta_envs": 2, "reset_pool": 4, "warmup_steps": 200,
                   "total_steps": 400, "eval_every": 200})
    trainer = make_train(cfg)
    state = trainer.init(jax.random.PRNGKey(1))
    assert state.probe.env.pool is None and state.env.pool is not None
    state, _, _ = jax.jit(trainer.chunk)(state, np.int32(0))
    d, rows = ordered(state.probe.buffer)
    pool_obs = np.asarray(state.env.pool[1])
    ends = np.argwhere((d.done > 0) & (rows >= 0)[:, None])
    assert len(ends) >= 2
    for t, e in ends:
        if t + 1 < len(rows):
            assert np.any(np.all(np.isclose(pool_obs, d.obs[t + 1, e]), axis=-1))


def plain_g(agent, buf, last_row, gamma, bootstrap=False):
    """Eq. 5 by loops: over the ring's rows in time order, every pair of each
    episode that ended at or after row `last_row`; Q the critics' mean; with
    `bootstrap`, R_t gains gamma^(T-t+1) V(s'_T) where a time limit cut it."""
    d, rows = ordered(buf)
    diffs = []
    for e in range(d.reward.shape[1]):
        start = 0
        for t in range(len(rows)):
            if rows[t] < 0:
                start = t + 1
                continue
            if not d.done[t, e]:
                continue
            if rows[t] >= last_row:
                for s in range(start, t + 1):
                    ret = sum(gamma**k * d.reward[s + k, e] for k in range(t - s + 1))
                    if bootstrap and not d.terminal[t, e]:
                        nxt = d.next_obs[t, e][None]
                        v = networks.critic_apply(agent.critic, nxt,
                                                  networks.actor_apply(agent.actor, nxt))
                        ret += gamma ** (t - s + 1) * float(jnp.mean(v))
                    q = networks.critic_apply(agent.critic, d.obs[s, e][None],
                                              d.action[s, e][None])
                    diffs.append(float(jnp.mean(q)) - ret)
            start = t + 1
    return np.mean(diffs) if diffs else np.nan


@pytest.mark.parametrize("returns", ["observed", "bootstrap"])
def test_beta_updates_read_the_greedy_envs_oracle(returns):
    """One iteration per chunk call, a check at every iteration: each update's g
    is eq. 5 over the greedy ring (plain loops) with the critics after that
    iteration's gradient steps, and not the same sum over the replay buffer;
    beta_returns applies to the greedy episodes as to the replay's."""
    cfg = resolve({**POINT, "beta_returns": returns, "beta_envs": 2, "warmup_steps": 64,
                   "total_steps": 200, "eval_every": 2, "eval_episodes": 1, "beta_update_every": 40,
                   "beta_check_every": 1})
    assert cfg.iters_per_chunk == 1 and cfg.beta_window_rows == 20 + 100 + 2
    trainer = make_train(cfg)
    chunk = jax.jit(trainer.chunk)
    state = trainer.init(jax.random.PRNGKey(0))
    checked = 0
    for c in range(cfg.num_chunks):
        before = state.agent.beta
        state, m, _ = chunk(state, np.int32(c))
        if np.isnan(float(m.beta_g)) or checked >= 3:
            continue
        agent = state.agent._replace(beta=before)
        boot = returns == "bootstrap"
        want = plain_g(agent, state.probe.buffer, int(before.last_row), cfg.gamma, boot)
        assert float(m.beta_g) == pytest.approx(want, rel=1e-4, abs=1e-5)
        # the replay buffer's episodes would give another g
        assert float(m.beta_g) != pytest.approx(
            plain_g(agent, state.buffer, int(before.last_row), cfg.gamma, boot), rel=1e-3)
        if boot:  # point's episodes end at the time limit: the tail counts
            assert want != pytest.approx(
                plain_g(agent, state.probe.buffer, int(before.last_row), cfg.gamma), rel=1e-3)
        checked += 1
    assert checked == 3 and int(state.agent.beta.updates) >= 3


@pytest.mark.parametrize("over,needle", [
    ({"algo": "sac"}, "beta_pairs=greedy with algo=sac"),
    ({"algo": "td3"}, "beta_pairs=greedy with a fixed beta (algo=td3, beta_lr=0)"),
    ({"beta_pairs": "replay", "beta_envs": 2}, "beta_envs=2: only used with "
                                               "beta_pairs=greedy"),
    ({"beta_pairs": "exploring"}, "beta_pairs='exploring': allowed: replay, greedy"),
    ({"beta_envs": 0}, "beta_envs=0: must be positive"),
    ({"algo": "btd3,td3", "beta": 0.0, "beta_lr": 0.0},
     "beta_pairs=greedy with a fixed beta (algo=btd3,td3, beta_lr=0)"),
])
def test_greedy_refusals(over, needle):
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        resolve_group({**POINT, **over})


def test_greedy_window_and_groups():
    """The ring holds the window of beta_envs envs (not of num_envs, and the
    replay buffer need not hold it); btd3,td3 share one program (td3's beta stays
    fixed); bdqn on cartpole takes it."""
    cfg = resolve({**POINT, "num_envs": 8, "beta_envs": 2, "buffer_size": 100})
    assert cfg.beta_pair_envs == 2 and cfg.beta_window_rows == 25 + 100 + 100
    assert resolve({**POINT, "num_envs": 8}).beta_envs == 8  # default: as many as train
    assert [c.algo for c in resolve_group({**POINT, "algo": "btd3,td3"})] == ["btd3", "td3"]
    assert resolve({"env": "cartpole", "algo": "bdqn", "beta_pairs": "greedy"}).beta_envs == 1


def test_cli_greedy_run_group_and_resume(tmp_path):
    """A two-algorithm greedy run stopped by its time limit and resumed writes the
    rows of the same run done straight (the greedy envs are in the checkpoint)."""
    args = ["env=point", "algo=btd3,td3", "seeds=2", "total_steps=1200", "eval_every=300",
            "warmup_steps=300", "buffer_size=5000", "beta_pairs=greedy", "beta_envs=2",
            "checkpoint_every=1", "tensorboard=false", "progress=off"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    r = cli(*args, f"out={straight}")
    assert r.returncode == 0, r.stderr
    r = cli(*args, "time_limit=0.001", f"out={split}")
    assert r.returncode == 0, r.stderr
    r = cli(f"resume={split}")
    assert r.returncode == 0 and "resuming at call" in r.stdout, r.stderr
    for algo in ("btd3", "td3"):
        a = logio.read_metrics(straight / algo)
        b = logio.read_metrics(split / algo)
        assert json.dumps(a) == json.dumps(b)
    btd3 = logio.read_summary(straight / "btd3")
    td3 = logio.read_summary(straight / "td3")
    assert td3["final_beta"] == [0.0, 0.0] and btd3["final_beta"] != [0.5, 0.5]
    rec = logio.read_json(straight / "btd3" / "config.json")
    assert rec["beta_pairs"] == "greedy" and rec["beta_envs"] == 2


def test_greedy_ring_counts_in_the_memory_estimate():
    from jbtd3 import envs
    from jbtd3.memory import replay_bytes_per_seed

    env = envs.make_env("point")
    base = resolve({"env": "point", "buffer_size": 20_000})
    cfg = resolve({**POINT, "beta_envs": 3})
    ring = cfg.beta_window_rows * 3 * (2 * env.obs_size + env.action_size + 3) * 4
    assert replay_bytes_per_seed(cfg, env) == replay_bytes_per_seed(base, env) + ring
