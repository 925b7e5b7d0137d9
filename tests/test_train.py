import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import envs, networks, replay, resolve
from jbtd3.evaluate import evaluate
from jbtd3 import beta as beta_lib
from jbtd3.train import make_train
from jbtd3.types import Transition

POINT = {"env": "point", "buffer_size": 20_000, "warmup_steps": 500, "eval_every": 1_000}


def test_jit_vmap_train_two_seeds_shapes():
    cfg = resolve({**POINT, "total_steps": 2_000})
    trainer = make_train(cfg)
    state, out = jax.jit(jax.vmap(trainer.train))(jax.random.split(jax.random.PRNGKey(0), 2))
    assert out["eval_returns"].shape == (2, cfg.num_chunks + 1, cfg.eval_episodes)
    assert out["chunks"].beta.shape == (2, cfg.num_chunks)
    assert np.all(np.isfinite(out["eval_returns"]))
    assert np.all(out["chunks"].finite)
    # seeds differ
    assert not np.allclose(out["eval_returns"][0], out["eval_returns"][1])
    assert int(state.buffer.rows[0]) * cfg.num_envs == cfg.num_chunks * cfg.env_steps_per_chunk


def test_run_compiles_training_program_once():
    cfg = resolve({**POINT, "total_steps": 3_000, "seeds": 2})
    trainer = make_train(cfg)
    traces = []

    def counted(state, index):
        traces.append(1)
        return trainer.chunk(state, index)

    chunk = jax.jit(jax.vmap(counted, in_axes=(0, None)), donate_argnums=0)
    state = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.PRNGKey(0), 2))
    for c in range(cfg.num_calls):
        state, m, ret = chunk(state, np.int32(c))
    jax.block_until_ready(state)
    assert cfg.num_calls >= 4 and len(traces) == 1


def test_overlapped_evaluation_equals_separate_evaluation():
    # 2 evaluations in flight: a 50-step episode spans 2 chunks of 20 iterations
    cfg = resolve({**POINT, "eval_every": 40, "total_steps": 120, "warmup_steps": 64})
    assert cfg.eval_slots == 2
    env = envs.make_env("point")
    trainer = make_train(cfg, env)
    state = trainer.init(jax.random.PRNGKey(0))
    chunk = jax.jit(trainer.chunk)
    snapshots, got = {}, {}
    for c in range(cfg.num_calls):
        if c <= cfg.num_chunks:
            snapshots[c] = (state.agent.actor, jax.random.split(state.key)[1])
        state, _, ret = chunk(state, np.int32(c))
        if c >= cfg.eval_slots - 1:
            got[c - cfg.eval_slots + 1] = np.asarray(ret)
    assert sorted(got) == list(range(cfg.num_chunks + 1))
    for c, (actor, key) in snapshots.items():
        want = evaluate(env, actor, key, cfg.eval_episodes, cfg.episode_length)
        np.testing.assert_allclose(got[c], want, rtol=1e-5, atol=1e-5)
    # the policy changed during training, so the evaluations are not all alike
    assert not np.allclose(got[0], got[cfg.num_chunks])


def beta_oracle(window, last_row, rows_total, critic, gamma, beta, lr, U, E):
    """Plain-loop version of eq. 5 over episodes finished since `last_row`."""
    W = window.reward.shape[0]
    first_row = rows_total - W
    if (rows_total - last_row) * E < U:
        return beta, False
    pairs_q, pairs_r = [], []
    any_end = False
    for e in range(E):
        t = W - 1
        g = 0.0
        end_row = None
        for t in reversed(range(W)):
            row = first_row + t
            if window.done[t, e]:
                g, end_row = 0.0, row
            g = window.reward[t, e] + gamma * g
            if window.done[t, e] and row >= last_row:
                any_end = True
            if end_row is not None and end_row >= last_row and row >= 0:
                q = networks.critic_apply(critic, window.obs[t, e][None], window.action[t, e][None])
                pairs_q.append(float(jnp.mean(q)))
                pairs_r.append(g)
    if not any_end or not pairs_q:
        return beta, False
    grad = np.mean(np.array(pairs_q) - np.array(pairs_r))
    return float(np.clip(beta - lr * grad, 0, 1)), True


@pytest.mark.parametrize("last_row,rows_total", [(8, 30), (25, 30), (0, 12)])
def test_beta_update_matches_loop_oracle(last_row, rows_total):
    cfg = resolve({**POINT, "num_envs": 2, "episode_length": 5, "beta_update_every": 10,
                   "beta_check_every": 2, "warmup_steps": 64})
    trainer = make_train(cfg)
    state = trainer.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(rows_total)
    buf = state.buffer
    rows = []
    for _ in range(rows_total):
        done = (rng.random(2) < 0.3).astype(np.float32)
        row = Transition(
            obs=jnp.asarray(rng.normal(size=(2, 4)), jnp.float32),
            action=jnp.asarray(rng.uniform(-1, 1, size=(2, 2)), jnp.float32),
            reward=jnp.asarray(rng.normal(size=2), jnp.float32),
            next_obs=jnp.zeros((2, 4)), terminal=jnp.asarray(done), done=jnp.asarray(done),
        )
        buf = replay.add(buf, row)
        rows.append(row)
    agent = state.agent._replace(beta=state.agent.beta._replace(last_row=jnp.int32(last_row)))
    new, g = jax.jit(lambda a, b: beta_lib.maybe_update(a, b, cfg))(agent, buf)
    window, _ = replay.recent(buf, cfg.beta_window_rows)
    window = jax.tree_util.tree_map(np.asarray, window)
    want, applied = beta_oracle(window, last_row, rows_total, state.agent.critic, 0.99, 0.5,
                                0.05, cfg.beta_update_every, 2)
    np.testing.assert_allclose(float(new.value), want, rtol=1e-4, atol=1e-6)
    assert bool(np.isfinite(g)) == applied
    assert int(new.last_row) == (rows_total if applied else last_row)


@pytest.mark.parametrize("over", [{"algo": "td3"}, {"algo": "ddpg"},
                                  {"beta": 0.25, "beta_lr": 0.0},
                                  {"beta_step": "normalized", "num_envs": 3}])
def test_variants_run(over):
    cfg = resolve({**POINT, "total_steps": 1_000, **over})
    state, out = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(1))
    assert np.all(np.isfinite(out["eval_returns"]))
    assert np.all(np.isnan(out["chunks"].alpha))  # SAC's temperature only
    if "beta" in over:
        assert float(state.agent.beta.value) == 0.25
    if over.get("algo") == "td3":
        assert float(state.agent.beta.value) == 0.0


def test_btd3_learns_point_env():
    """BTD3 on the 2-D point env: the untrained policy scores about -40 to -60;
    within 10,000 env steps both seeds' final evaluation is above -12."""
    cfg = resolve({**POINT, "total_steps": 10_000, "eval_every": 2_000})
    _, out = jax.jit(jax.vmap(make_train(cfg).train))(jax.random.split(jax.random.PRNGKey(0), 2))
    curves = np.asarray(out["eval_returns"]).mean(-1)
    assert np.all(curves[:, 0] < -25)
    assert np.all(curves[:, -1] > -12), curves
