import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import ConfigError, envs, networks, parallel, replay, resolve
from jbtd3 import beta as beta_lib
from jbtd3 import train as train_lib
from jbtd3.evaluate import evaluate
from jbtd3.train import make_train
from jbtd3.types import Transition
from jbtd3.update import td3_explore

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
    assert int(state.buffer.rows[0]) * cfg.num_envs == cfg.eval_steps[-1] == 2_000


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


def test_seeds_chunk_equals_vmap_of_chunk():
    # the programs' chunk (vmap inside the iterations' loop) against vmap around it,
    # over every call of a run: training, beta updates, the drain calls
    cfg = resolve({**POINT, "total_steps": 3_000, "num_envs": 2, "beta_update_every": 60})
    trainer = make_train(cfg)
    outer = jax.jit(jax.vmap(trainer.chunk, in_axes=(0, None)))
    inner = jax.jit(trainer.seeds_chunk)
    a = b = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.PRNGKey(3), 2))
    for c in range(cfg.num_calls):
        a, ma, ra = outer(a, np.int32(c))
        b, mb, rb = inner(b, np.int32(c))
        leaves = jax.tree_util.tree_leaves
        for x, y in zip(leaves((a, ma, ra)), leaves((b, mb, rb))):
            assert x.shape == y.shape and x.dtype == y.dtype
            np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64),
                                       rtol=1e-5, atol=1e-6)
    assert int(b.agent.beta.updates.min()) > 0 and cfg.num_calls > cfg.num_chunks


def test_chunk_of_two_programs_equals_chunk():
    # parallel.programs' chunk (the evaluation starts a program of their own, fed
    # to the chunk) against the chunk that makes them itself, over every call of a
    # run (the drain calls' starts are unused), compiled through lower().compile()
    # as jbtd3.run does: the same numbers, bit for bit
    cfg = resolve({**POINT, "total_steps": 3_000, "num_envs": 2, "eval_episodes": 3})
    trainer = make_train(cfg)
    init, chunk = parallel.programs(trainer, parallel.make_layout(2, 1))
    own = jax.jit(trainer.seeds_chunk)
    a = init(jax.random.split(jax.random.PRNGKey(5), 2))
    b = jax.tree_util.tree_map(jnp.copy, a)
    times = {}
    chunk = chunk.lower(a, np.int32(0)).compile(times)
    assert isinstance(chunk, parallel.Chunk) and "while" in chunk.as_text()
    assert set(times) == {"starts_xla_s", "run_xla_s"} and min(times.values()) > 0
    starts = jax.vmap(trainer.eval_starts)(a.key)
    assert starts[1].shape == (2, 3, a.eval.obs.shape[-1])
    for c in range(cfg.num_calls):
        a, ma, ra = chunk(a, np.int32(c))
        b, mb, rb = own(b, np.int32(c))
        for x, y in zip(jax.tree_util.tree_leaves((a, ma, ra)),
                        jax.tree_util.tree_leaves((b, mb, rb))):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert np.all(np.isfinite(np.asarray(ra)))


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
        e = parallel.eval_index(cfg, c)
        if e is not None:
            got[e] = np.asarray(ret)
    assert sorted(got) == list(range(cfg.num_chunks + 1))
    for c, (actor, key) in snapshots.items():
        want = evaluate(env, actor, key, cfg.eval_episodes, cfg.episode_length)
        np.testing.assert_allclose(got[c], want, rtol=1e-5, atol=1e-5)
    # the policy changed during training, so the evaluations are not all alike
    assert not np.allclose(got[0], got[cfg.num_chunks])


def episode_rows(lengths_per_env, n_rows, seed):
    """A synthetic buffer's rows: env e runs episodes of the given lengths in turn
    (uneven), with random obs, actions, rewards and SAC-style bonuses."""
    rng = np.random.default_rng(seed)
    E = len(lengths_per_env)
    done = np.zeros((n_rows, E), np.float32)
    for e, lengths in enumerate(lengths_per_env):
        t, i = 0, 0
        while True:
            t += lengths[i % len(lengths)]
            if t > n_rows:
                break
            done[t - 1, e] = 1.0
            i += 1
    return dict(obs=rng.normal(size=(n_rows, E, 4)).astype(np.float32),
                action=rng.uniform(-1, 1, size=(n_rows, E, 2)).astype(np.float32),
                reward=rng.normal(size=(n_rows, E)).astype(np.float32),
                bonus=rng.normal(size=(n_rows, E)).astype(np.float32) * 0.3,
                done=done)


def oracle_updates(d, critic, U, gamma, beta, lr, soft, check=1, per_threshold=False,
                   normalize=False):
    """Plain loops: after every `check` rows, the pairs of every episode that
    ended since the last update (all its steps); an update fires once they are
    >= U pairs. R_t sums rewards to the episode's end, plus gamma^k bonus_{t+k}
    for k >= 1 when `soft`. per_check: one step over all of them, and the next
    update counts from the check's row. per_threshold: those episodes are walked
    in the order they ended (row, then env), adding up their pairs; each time
    the sum reaches U, one step over the episodes since the last step, and the
    sum restarts; the last step also takes the rest of its row's episodes, and
    later ones count towards the next check.
    Returns [(rows at the check, [g of each step], mean Q - R over the pairs the
    steps used, beta after, scale after)]."""
    n_rows, E = d["done"].shape
    q = {}
    out, last, scale = [], 0, 0.0

    def step(beta, scale, g):
        scale = 0.9 * scale + 0.1 * abs(g) if scale > 0 else abs(g)
        return float(np.clip(beta - lr * (g / max(scale, 1e-8) if normalize else g), 0, 1)), scale

    for now in range(check, n_rows + 1, check):
        pairs = []
        for e in range(E):
            start = 0
            for t in range(now):
                if d["done"][t, e]:
                    if t >= last:  # this episode ended since the last update
                        for s in range(start, t + 1):
                            ret = d["reward"][s, e]
                            for k in range(1, t - s + 1):
                                extra = d["bonus"][s + k, e] if soft else 0.0
                                ret += gamma**k * (d["reward"][s + k, e] + extra)
                            pairs.append((s, e, ret, t))
                    start = t + 1
        if len(pairs) < U:
            continue
        diff = {}
        for s, e, ret, _ in pairs:
            if (s, e) not in q:
                qq = networks.critic_apply(critic, d["obs"][s, e][None], d["action"][s, e][None])
                q[s, e] = float(jnp.mean(qq))
            diff[s, e] = q[s, e] - ret
        if not per_threshold:
            g = float(np.mean(list(diff.values())))
            beta, scale = step(beta, scale, g)
            out.append((now, [g], g, beta, scale))
            last = now
            continue
        episodes = sorted({(t, e) for _, e, _, t in pairs})
        size = {ep: sum(1 for _, e, _, t in pairs if (t, e) == ep) for ep in episodes}
        gs, group, used, i = [], [], [], 0
        while i < len(episodes):
            row, env = episodes[i]
            group += [diff[s, e] for s, e, _, t in pairs if (t, e) == (row, env)]
            i += 1
            if len(group) >= U:
                if sum(size[ep] for ep in episodes[i:]) < U:  # the last: the rest of its row
                    while i < len(episodes) and episodes[i][0] == row:
                        group += [diff[s, e] for s, e, _, t in pairs if (t, e) == episodes[i]]
                        i += 1
                gs.append(float(np.mean(group)))
                beta, scale = step(beta, scale, gs[-1])
                used += group
                group, last = [], row + 1
        out.append((now, gs, float(np.mean(used)) if used else np.nan, beta, scale))
    return out


@pytest.mark.parametrize("soft,buffer_size,steps", [
    (False, 20_000, "per_threshold"), (True, 20_000, "per_threshold"),
    (False, 50, "per_threshold"), (False, 20_000, "per_check")])
def test_beta_updates_fire_on_finished_pairs_oracle(soft, buffer_size, steps):
    """Eq. 5's schedule: an update fires when the pairs of the episodes finished
    since the last one reach the threshold (here 12), never on fewer; g is the
    mean of Q - R over exactly those pairs (soft returns for BSAC's buffer), Q
    from the online critics (the target critics here are another net's). With
    buffer_size 50 (25 rows, the least that holds the beta window) the 60 rows
    wrap the ring twice. A check every row: both beta_steps rules agree."""
    U, n_rows = 12, 60
    cfg = resolve({**POINT, "num_envs": 2, "episode_length": 9, "beta_update_every": U,
                   "beta_check_every": 1, "warmup_steps": 64, "buffer_size": buffer_size,
                   "batch_size": 32, "beta_steps": steps})
    assert buffer_size > 50 or cfg.buffer_rows == cfg.beta_window_rows == 25
    state = make_train(cfg).init(jax.random.PRNGKey(0))
    d = episode_rows([[3, 9, 2, 7], [5, 1, 8]], n_rows, seed=1)
    other = make_train(cfg).init(jax.random.PRNGKey(9)).agent.critic
    agent = state.agent._replace(beta=beta_lib.init(0.5, 0), critic_target=other)
    buf = state.buffer
    if soft:  # a BSAC buffer: the same rows with the entropy bonus stored
        buf = buf._replace(data=buf.data._replace(bonus=jnp.zeros_like(buf.data.reward)))
    update = jax.jit(lambda a, b: beta_lib.maybe_update(a, b, cfg))
    got = []
    for t in range(n_rows):
        row = Transition(obs=d["obs"][t], action=d["action"][t], reward=d["reward"][t],
                         next_obs=d["obs"][t], terminal=d["done"][t], done=d["done"][t],
                         bonus=d["bonus"][t] if soft else None)
        buf = replay.add(buf, row)
        new, g = update(agent, buf)
        if int(new.updates) > int(agent.beta.updates):
            got.append((t + 1, float(g), float(new.value)))
            assert int(new.last_row) == t + 1
        else:
            assert np.isnan(g) and float(new.value) == float(agent.beta.value)
        agent = agent._replace(beta=new)
    for rule in ("per_threshold", "per_check"):
        want = oracle_updates(d, state.agent.critic, U, 0.99, 0.5, 0.05, soft,
                              per_threshold=rule == "per_threshold")
        assert len(want) >= 3 and all(len(w[1]) == 1 for w in want)
        assert [w[0] for w in got] == [w[0] for w in want]
        np.testing.assert_allclose([w[1:] for w in got], [(w[2], w[3]) for w in want],
                                   rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("steps", ["per_threshold", "per_check"])
def test_beta_update_fires_at_exactly_the_threshold(steps):
    """One env whose episodes have exactly U = 6 pairs: each one's end brings the
    count to the threshold, and an update fires there (>=, not >)."""
    cfg = resolve({**POINT, "num_envs": 1, "episode_length": 9, "beta_update_every": 6,
                   "beta_check_every": 1, "warmup_steps": 64, "beta_steps": steps})
    state = make_train(cfg).init(jax.random.PRNGKey(0))
    d = episode_rows([[6, 6, 6]], 18, seed=3)
    agent, buf, fired = state.agent._replace(beta=beta_lib.init(0.5, 0)), state.buffer, []
    update = jax.jit(lambda a, b: beta_lib.maybe_update(a, b, cfg))
    for t in range(18):
        buf = replay.add(buf, Transition(d["obs"][t], d["action"][t], d["reward"][t],
                                         d["obs"][t], d["done"][t], d["done"][t]))
        new, _ = update(agent, buf)
        if int(new.updates) > int(agent.beta.updates):
            fired.append(t + 1)
        agent = agent._replace(beta=new)
    assert fired == [6, 12, 18]


@pytest.mark.parametrize("steps,rule,lengths", [
    ("per_threshold", "normalized", [[3, 9, 2, 7], [5, 1, 8], [4, 4, 6]]),
    ("per_threshold", "literal", [[3, 9, 2, 7], [5, 1, 8], [4, 4, 6]]),
    ("per_check", "normalized", [[3, 9, 2, 7], [5, 1, 8], [4, 4, 6]]),
    ("per_threshold", "normalized", [[9, 1, 7, 2, 8]]),  # one env: later episodes wait
    ("per_threshold", "normalized", [[4]] * 5)])  # every env ends on one row
def test_beta_steps_against_the_papers_rule_oracle(steps, rule, lengths):
    """Checks every 6 rows find several thresholds' worth of pairs (U = 6) over
    several envs: per_threshold makes the updates the paper's rule makes, one
    per U pairs of whole episodes in the order they ended (also of episodes that
    ended on one row), each from the beta and |g| scale the last left, later
    episodes waiting for the next check; per_check one update over all. The normalized
    rule's running scale makes the steps' order and grouping matter. Plain loops."""
    U, n_rows, C = 6, 60, 6
    cfg = resolve({**POINT, "num_envs": len(lengths), "episode_length": 9,
                   "beta_update_every": U, "beta_check_every": C, "warmup_steps": 64,
                   "beta_steps": steps, "beta_step": rule, "beta_lr": 0.01})
    state = make_train(cfg).init(jax.random.PRNGKey(0))
    d = episode_rows(lengths, n_rows, seed=4)
    agent = state.agent._replace(beta=beta_lib.init(0.5, 0))
    buf = state.buffer
    update = jax.jit(lambda a, b: beta_lib.maybe_update(a, b, cfg))
    got = []
    for t in range(n_rows):
        buf = replay.add(buf, Transition(d["obs"][t], d["action"][t], d["reward"][t],
                                         d["obs"][t], d["done"][t], d["done"][t]))
        if (t + 1) % C:
            continue
        new, g = update(agent, buf)
        if int(new.updates) > int(agent.beta.updates):
            got.append((t + 1, int(new.updates - agent.beta.updates), float(g),
                        float(new.value), float(new.scale)))
        agent = agent._replace(beta=new)
    want = [w for w in oracle_updates(d, state.agent.critic, U, 0.99, 0.5, 0.01, False, check=C,
                                      per_threshold=steps == "per_threshold",
                                      normalize=rule == "normalized") if w[1]]
    assert [w[:2] for w in got] == [(w[0], len(w[1])) for w in want]
    if steps == "per_threshold" and len(lengths) > 1:
        assert max(len(w[1]) for w in want) >= 2  # the case per_check differs on
    # g logged (the mean over the pairs used), beta and its |g| scale after the check
    np.testing.assert_allclose([w[2:] for w in got], [w[2:] for w in want], rtol=1e-5,
                               atol=1e-6)
    assert 0.0 < got[-1][3] < 1.0  # no clip hid a step


def test_bootstrap_returns_add_the_final_state_value_at_time_limits():
    """beta_returns=bootstrap: where a time limit cut an episode (done, not
    terminal), R_t gains gamma^(T-t) V(s'_T), V the critics' mean at the
    policy's action; terminations and `observed` returns stay cut. Plain loops."""
    n_rows, gamma = 30, 0.99
    d = episode_rows([[4, 7, 3], [6, 5]], n_rows, seed=2)
    rng = np.random.default_rng(5)
    terminal = d["done"] * (rng.random(d["done"].shape) < 0.5)  # half the ends are terminations
    next_obs = rng.normal(size=d["obs"].shape).astype(np.float32)
    for mode in ("observed", "bootstrap"):
        cfg = resolve({**POINT, "num_envs": 2, "episode_length": 9, "beta_update_every": 30,
                       "beta_check_every": 1, "warmup_steps": 64, "beta_returns": mode,
                       "beta_steps": "per_check"})  # one g over every pair, whatever its count
        state = make_train(cfg).init(jax.random.PRNGKey(0))
        agent = state.agent._replace(beta=beta_lib.init(0.5, 0))
        buf = state.buffer
        for t in range(n_rows):
            buf = replay.add(buf, Transition(d["obs"][t], d["action"][t], d["reward"][t],
                                             next_obs[t], terminal[t], d["done"][t]))
        _, g = jax.jit(lambda a, b, cfg=cfg: beta_lib.maybe_update(a, b, cfg))(agent, buf)

        def value(o):
            a = networks.actor_apply(agent.actor, o[None])
            return float(jnp.mean(networks.critic_apply(agent.critic, o[None], a)))

        diffs = []
        for e in range(2):
            start = 0
            for t in range(n_rows):
                if not d["done"][t, e]:
                    continue
                for s_ in range(start, t + 1):
                    ret = sum(gamma**k * d["reward"][s_ + k, e] for k in range(t - s_ + 1))
                    if mode == "bootstrap" and terminal[t, e] == 0:
                        ret += gamma ** (t - s_ + 1) * value(next_obs[t, e])
                    q = networks.critic_apply(agent.critic, d["obs"][s_, e][None],
                                              d["action"][s_, e][None])
                    diffs.append(float(jnp.mean(q)) - ret)
                start = t + 1
        assert 0 < terminal.sum() < d["done"].sum() and cfg.beta_window_rows >= n_rows
        assert float(g) == pytest.approx(np.mean(diffs), rel=1e-4, abs=1e-5), mode
    with pytest.raises(ConfigError, match="beta_returns=bootstrap with algo=sac"):
        resolve({**POINT, "algo": "sac", "beta_returns": "bootstrap"})


def test_fixed_beta_never_moves_even_on_a_nan_gradient():
    """beta_lr = 0 (traced, as in a vmapped grid of beta settings): a NaN g
    (diverged critics) leaves beta, its scale and the update count as they were."""
    b, sc = jax.jit(beta_lib.beta_update)(0.3, 2.0, jnp.nan, 0.0, False)
    assert float(b) == np.float32(0.3) and float(sc) == 2.0
    cfg = resolve({**POINT, "num_envs": 2, "episode_length": 5, "beta_update_every": 4,
                   "beta_check_every": 1, "warmup_steps": 64})
    state = make_train(cfg).init(jax.random.PRNGKey(0))
    d = episode_rows([[3], [4]], 20, seed=0)
    buf = state.buffer
    for t in range(20):
        buf = replay.add(buf, Transition(d["obs"][t], d["action"][t], d["reward"][t],
                                         d["obs"][t], d["done"][t], d["done"][t]))
    nan_critic = jax.tree_util.tree_map(lambda x: x * jnp.nan, state.agent.critic)
    agent = state.agent._replace(critic=nan_critic, beta=beta_lib.init(0.3, 0))

    def update(agent, lr):
        agent = agent._replace(hyper=agent.hyper._replace(beta_lr=lr))
        return beta_lib.maybe_update(agent, buf, cfg)

    new, g = jax.jit(update)(agent, jnp.float32(0.0))
    assert float(new.value) == np.float32(0.3) and int(new.updates) == 0 and np.isnan(g)
    new, g = jax.jit(update)(agent, jnp.float32(0.05))  # a learned beta does take it
    assert int(new.updates) >= 1 and np.isnan(float(new.value))  # one per 4 pairs


@pytest.mark.parametrize("over", [{"algo": "td3"}, {"algo": "ddpg"},
                                  # a ring below a beta window (250 transitions): a
                                  # fixed beta reads none, so it is no refusal
                                  {"algo": "td3", "buffer_size": 200, "batch_size": 64},
                                  {"beta": 0.25, "beta_lr": 0.0},
                                  {"beta_step": "normalized", "num_envs": 3}])
def test_variants_run(over):
    cfg = resolve({**POINT, "total_steps": 1_000, **over})
    state, out = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(1))
    assert np.all(np.isfinite(out["eval_returns"]))
    assert np.all(np.isnan(out["chunks"].alpha))  # SAC's temperature only
    if state.agent.hyper.beta_lr == 0:  # a fixed beta: no update in the program
        assert np.all(out["chunks"].beta_updates == 0)
        assert np.all(np.isnan(out["chunks"].beta_g))
    if "beta" in over:
        assert float(state.agent.beta.value) == 0.25
    if over.get("algo") == "td3":
        assert float(state.agent.beta.value) == 0.0


def test_exploration_uniform_in_the_warm_up_then_the_policy_plus_gaussian_noise():
    """Stored actions: uniform on [-1, 1] for the warm-up's rows, then
    clip(pi(s) + N(0, expl_noise), -1, 1). lr 0 keeps the actor of every row the
    initial one, so pi(s) is known for each stored row."""
    cfg = resolve({**POINT, "total_steps": 1_500, "warmup_steps": 500, "num_envs": 4,
                   "eval_every": 500, "lr": 0.0})
    state, _ = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(0))
    rows, warm = int(state.buffer.rows), cfg.warmup_iters * cfg.steps_per_iter
    assert (rows, warm) == (375, 125)
    obs, act = (np.asarray(x[:rows]) for x in (state.buffer.data.obs, state.buffer.data.action))
    pi = np.asarray(networks.actor_apply(state.agent.actor, jnp.asarray(obs)))
    assert np.all(np.abs(act) <= 1.0)
    w = act[:warm]
    assert abs(w.mean()) < 0.05 and 0.53 < w.std() < 0.63 and w.min() < -0.98 and w.max() > 0.98
    assert np.std(w - pi[:warm]) > 0.4  # not the policy's
    inner = np.abs(pi[warm:]) < 0.6  # where the clip at +-1 is 4 std away
    assert inner.mean() > 0.5
    noise = (act[warm:] - pi[warm:])[inner]
    assert abs(noise.mean()) < 0.01 and 0.09 < noise.std() < 0.11, (noise.mean(), noise.std())
    # the clip: at noise std 2 about 62% of the draws land beyond +-1, each on it
    big, _ = td3_explore(state.agent, jnp.asarray(obs[warm:]), jax.random.PRNGKey(1), 2.0)
    big = np.asarray(big)
    assert np.all(np.abs(big) <= 1.0) and 0.55 < np.mean(np.abs(big) == 1.0) < 0.7


def balancing_env():
    """inverted_pendulum's trap in one dimension: reward 1 per step whatever the
    state; terminates once |x| > 5, a test that a NaN x never passes."""

    def reset(key):
        x = jax.random.uniform(key, (1,), minval=-0.1, maxval=0.1)
        return x, x

    def step(x, action):
        x = x + 0.01 * action[:1]
        return x, x, jnp.float32(1.0), (jnp.abs(x[0]) > 5.0).astype(jnp.float32)

    return envs.Env("balancing", 1, 1, reset, step)


def test_a_diverged_policy_scores_nan_not_a_perfect_return():
    """A NaN policy drives the state to NaN, so the episode never terminates and,
    reward 1 per step, would score the full episode length. Its returns are NaN,
    in evaluate and in the overlapped slots alike; a finite policy's are 20."""
    from jbtd3 import evaluate as ev

    cfg = resolve({**POINT, "total_steps": 1_000, "episode_length": 20})
    env = balancing_env()
    actor = make_train(cfg, env).init(jax.random.PRNGKey(0)).agent.actor
    nan_actor = jax.tree_util.tree_map(lambda x: jnp.full_like(x, jnp.nan), actor)
    key = jax.random.PRNGKey(1)
    for policy, want in ((actor, 20.0), (nan_actor, np.nan)):
        np.testing.assert_array_equal(np.asarray(evaluate(env, policy, key, 3, 20)), want)
        state, obs = env.reset(key)
        slots = ev.slots_init(policy, 2, 3, state, obs)
        slots = ev.slots_start(slots, 1, policy, ev.fresh_starts(env, key, 3))
        for _ in range(25):
            stepped = jax.vmap(env.step)(ev.flat_states(slots), ev.slots_actions(slots))
            slots = ev.slots_absorb(slots, stepped, 20)
        np.testing.assert_array_equal(np.asarray(slots.total[1]), want)
        np.testing.assert_array_equal(np.asarray(slots.total[0]), 0.0)  # idle slot


def test_every_evaluation_episode_starts_from_its_own_reset():
    """With lr 0 the policy never changes, so only the starts tell evaluations
    apart: each episode of an evaluation starts elsewhere (distinct returns of
    the deterministic policy), and each evaluation draws new starts."""
    cfg = resolve({**POINT, "total_steps": 2_000, "eval_every": 500, "lr": 0.0,
                   "eval_episodes": 6})
    _, out = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(0))
    ret = np.asarray(out["eval_returns"])  # [evaluations, episodes]
    assert ret.shape == (5, 6)
    assert all(len(set(row.tolist())) == 6 for row in ret), ret
    assert len({tuple(row.tolist()) for row in ret}) == 5, ret


def test_btd3_learns_point_env():
    """BTD3 on the 2-D point env: the untrained policy scores about -40 to -60;
    within 10,000 env steps both seeds' final evaluation is above -12."""
    cfg = resolve({**POINT, "total_steps": 10_000, "eval_every": 2_000})
    _, out = jax.jit(jax.vmap(make_train(cfg).train))(jax.random.split(jax.random.PRNGKey(0), 2))
    curves = np.asarray(out["eval_returns"]).mean(-1)
    assert np.all(curves[:, 0] < -25)
    assert np.all(curves[:, -1] > -12), curves


def test_evaluations_at_the_stated_steps_with_num_envs_not_dividing():
    """num_envs=3 (6 env steps per iteration) and eval_every=200: each
    evaluation at the iteration boundary nearest to a multiple of 200, labelled
    with its actual env step; training ends at the boundary nearest total_steps."""
    cfg = resolve({**POINT, "num_envs": 3, "eval_every": 200, "total_steps": 1_000,
                   "warmup_steps": 120, "buffer_size": 6_000})
    t = cfg.transitions_per_iter
    assert t == 6 and cfg.eval_steps == (0, 198, 402, 600, 798, 1002)
    for i, step in enumerate(cfg.eval_steps):
        assert step % t == 0 and abs(step - min(200 * i, 1_000)) <= t / 2
    # exact where an iteration's steps divide eval_every; the last at total_steps
    assert resolve({**POINT, "total_steps": 3_000}).eval_steps == (0, 1_000, 2_000, 3_000)
    assert resolve({**POINT, "total_steps": 2_500}).eval_steps[-2:] == (2_000, 2_500)
    state, out = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(0))
    assert out["eval_returns"].shape == (len(cfg.eval_steps), cfg.eval_episodes)
    assert int(state.buffer.rows) * cfg.num_envs == cfg.eval_steps[-1]
    assert np.all(np.isfinite(out["eval_returns"]))
    with pytest.raises(ConfigError, match="eval_every"):
        resolve({**POINT, "num_envs": 16, "eval_every": 10})


def test_cli_labels_evaluations_with_their_env_steps(tmp_path):
    from jbtd3 import logio
    from jbtd3 import run as run_mod

    out = tmp_path / "r"
    rc = run_mod.main(["env=point", "seeds=1", "num_envs=3", "eval_every=200",
                       "total_steps=600", "warmup_steps=120", "buffer_size=6000",
                       "tensorboard=false", "progress=off", f"out={out}"])
    assert rc == 0
    steps = sorted({r["env_step"] for r in logio.read_metrics(out)})
    assert steps == [0, 198, 402, 600]
    rows = [r for r in logio.read_metrics(out) if r["env_step"] == 402]
    assert "critic_loss" in rows[0]  # the chunk's training metrics join its evaluation


def _dot_precisions(fn, *args):
    """The operand precision of every dot_general in fn's lowered program (BF16: a
    dot algorithm with bfloat16 operands)."""
    import re

    text = jax.jit(fn).lower(*args).as_text()
    dots = re.findall(r"stablehlo\.dot_general .*?precision = \[(\w+), \w+\](, algorithm = "
                      r"<lhs_precision_type = (\w+))?", text)
    return [p if not alg else alg.upper() for p, _, alg in dots]


def test_matmul_precision_reaches_every_network_matmul_of_the_program():
    key = jax.random.PRNGKey(0)
    found = {}
    for p in ("default", "float32", "bf16"):
        cfg = resolve({**POINT, "total_steps": 1_000, "matmul_precision": p})
        trainer = make_train(cfg)
        state = trainer.init(key)
        found[p] = set(_dot_precisions(trainer.chunk, state, np.int32(0)))
        found[p + " init"] = set(_dot_precisions(trainer.init, key))
    # actor, critics, their gradients, the beta pass, the evaluation slots
    assert found["default"] == {"DEFAULT"} and found["float32"] == {"HIGHEST"}
    assert found["bf16"] == {"BF16"}
    assert found["default init"] <= {"DEFAULT"} and found["float32 init"] <= {"HIGHEST"}
    assert found["bf16 init"] <= {"BF16"}
    allowed = "matmul_precision='tf32': allowed: default, float32, bf16"
    with pytest.raises(ConfigError, match=allowed):
        resolve({**POINT, "matmul_precision": "tf32"})


def test_matmul_precision_leaves_the_physics_at_jax_setting():
    m = jnp.eye(3) * 0.5

    def step(s, a):
        s = s @ m + a
        return s, s, jnp.sum(s), jnp.float32(0)

    env = envs.Env("lin", 3, 3, lambda k: (jnp.zeros(3), jnp.zeros(3)), step)
    kept = train_lib.physics_kept(env, "float32")
    assert train_lib.physics_kept(env, None) is env

    def program(e):  # a network matmul, then one env step, traced at float32
        return train_lib.traced_at(lambda s, a: e.step(s @ m, a)[0], "float32")

    args = (jnp.ones(3), jnp.ones(3))
    assert _dot_precisions(program(env), *args) == ["HIGHEST", "HIGHEST"]
    assert _dot_precisions(program(kept), *args) == ["HIGHEST", "DEFAULT"]
    with jax.default_matmul_precision("float32"):  # JAX's setting, as when it is set globally
        kept = train_lib.physics_kept(env, "float32")
    assert _dot_precisions(program(kept), *args) == ["HIGHEST", "HIGHEST"]
    # the helper for programs outside the trainer (bias probe, physics_check's evaluation)
    cfg = resolve({**POINT, "matmul_precision": "bf16"})
    outside = train_lib.at_network_precision(cfg, env, lambda e, s, a: e.step(s @ m, a)[0])
    assert _dot_precisions(outside, *args) == ["BF16", "DEFAULT"]


def test_matmul_precision_float32_and_bf16_equal_default_on_the_cpu():
    """A CPU computes float32 matmuls in full float32 at every setting (it runs
    BF16_BF16_F32 dots in float32 too): same run."""
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    out = {}
    for p in ("default", "float32", "bf16"):
        cfg = resolve({**POINT, "total_steps": 1_500, "matmul_precision": p})
        out[p] = jax.jit(jax.vmap(make_train(cfg).train))(keys)[1]
    for p in ("float32", "bf16"):
        np.testing.assert_allclose(out[p]["eval_returns"], out["default"]["eval_returns"],
                                   rtol=1e-5)
        np.testing.assert_allclose(out[p]["chunks"].critic_loss,
                                   out["default"]["chunks"].critic_loss, rtol=1e-4)
