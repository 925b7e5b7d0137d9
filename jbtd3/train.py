"""The training loop: `make_train(cfg)` -> programs over one seed's TrainState.

One iteration (static shapes, no per-seed conds):
  1. `steps_per_iter` vectorized env steps of `num_envs` envs (random actions in
     the warm-up phase, pi(s) + N(0, expl_noise) after; SAC samples its policy),
     stored in the ring buffer;
  2. as many gradient steps as transitions collected (UTD 1), as blocks of
     `policy_delay` critic steps + 1 actor/target step;
  3. every `beta_check_iters` iterations, the beta update of eq. 5 if due.
The phase predicates depend on the iteration number only, which is the same for
every seed and is never batched, so under `vmap` each `lax.cond` stays a real
branch.

A chunk = `iters_per_chunk` iterations (eval_every env steps). Evaluation
overlaps training: at each chunk's start the current policy is snapshotted into
an evaluation slot whose episodes step in the training envs' batched env call
(evaluate.py); the result is read out `eval_slots` chunks later. After the last
training chunk, `eval_slots` more chunk calls only finish those evaluations.
`train(key)` is the whole run in one scan over chunk calls.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jbtd3 import envs as envs_lib
from jbtd3 import evaluate as ev
from jbtd3 import losses, networks, replay, returns, sac, update
from jbtd3.types import ChunkMetrics, TrainState, Transition

NEVER = jnp.iinfo(jnp.int32).max


class Trainer(NamedTuple):
    init: Callable  # key -> TrainState
    chunk: Callable  # (TrainState, index) -> (TrainState, ChunkMetrics, returns)
    train: Callable  # key -> (TrainState, metrics), the whole run in one program


def maybe_update_beta(state: TrainState, cfg) -> tuple[TrainState, jax.Array]:
    """Eq. 5 over all pairs of episodes finished since the last update, if at
    least `beta_update_every` env steps passed and an episode ended since.

    Pairs come from the last `beta_window_rows` rows of the replay buffer; R_t is
    the observed discounted return to the episode's end (no bootstrap). Returns
    the state and the gradient g (NaN where no update was made).
    """
    agent, buf = state.agent, state.buffer
    window, rows = replay.recent(buf, cfg.beta_window_rows)  # leaves [W, E, ...]
    since = rows >= state.last_beta_row  # [W]
    ended = jnp.any((window.done > 0) & since[:, None])
    due = ((buf.rows - state.last_beta_row) * cfg.num_envs >= cfg.beta_update_every) & ended
    g_t = returns.discounted_returns(window.reward, window.done, agent.hyper.gamma)
    end_row = returns.next_end(window.done, rows, NEVER)
    mask = (end_row != NEVER) & (end_row >= state.last_beta_row) & (rows >= 0)[:, None]
    w, e = window.reward.shape

    def flat(x):
        return x.reshape((w * e,) + x.shape[2:])

    q = networks.critic_apply(agent.critic, flat(window.obs), flat(window.action))
    g, n = losses.beta_gradient(jnp.mean(q, axis=0), flat(g_t), flat(mask))
    apply = due & (n > 0)
    h = agent.hyper
    beta, scale = losses.beta_update(
        agent.beta, agent.beta_scale, g, h.beta_lr, h.beta_normalize, apply
    )
    state = state._replace(
        agent=agent._replace(beta=beta, beta_scale=scale),
        last_beta_row=jnp.where(apply, buf.rows, state.last_beta_row),
        beta_updates=state.beta_updates + apply.astype(jnp.int32),
    )
    return state, jnp.where(apply, g, jnp.nan)


def make_train(cfg, env: envs_lib.Env | None = None) -> Trainer:
    env = env or envs_lib.make_env(cfg.env, cfg.physics)
    n_env, spi, d = cfg.num_envs, cfg.steps_per_iter, cfg.policy_delay
    n_blocks = cfg.transitions_per_iter // d

    def init(key) -> TrainState:
        k_agent, k_env, k_eval, k_key = jax.random.split(key, 4)
        agent = update.init_agent(k_agent, env.obs_size, env.action_size, cfg)
        env_carry = envs_lib.vector_reset(env, k_env, n_env)
        zeros = jnp.zeros((n_env,), jnp.float32)
        sim = jax.vmap(env.sim_state)(env_carry.state) if cfg.store_sim_state else None
        row = Transition(env_carry.obs, jnp.zeros((n_env, env.action_size)), zeros,
                         env_carry.obs, zeros, zeros, sim)
        return TrainState(
            agent=agent,
            buffer=replay.init(row, cfg.buffer_rows),
            env=env_carry,
            eval=ev.slots_init(env, agent.actor, cfg.eval_slots, cfg.eval_episodes, k_eval),
            # Beta waits for episodes that finish after learning starts.
            last_beta_row=jnp.int32(cfg.warmup_iters * spi),
            beta_updates=jnp.int32(0),
            key=k_key,
        )

    def act(state: TrainState, key, warm):
        k_noise, k_rand = jax.random.split(key)
        shape = (n_env, env.action_size)
        actor = state.agent.actor
        if networks.is_stochastic(actor):  # SAC: a ~ pi(.|s), no extra noise
            explore, _ = sac.policy_sample(actor, state.env.obs, k_noise)
        else:
            policy = networks.actor_apply(actor, state.env.obs)
            noise = cfg.expl_noise * jax.random.normal(k_noise, shape)
            explore = jnp.clip(policy + noise, -1, 1)
        random = jax.random.uniform(k_rand, shape, minval=-1.0, maxval=1.0)
        return jnp.where(warm, random, explore)

    def collect(state: TrainState, key, warm, drain):
        """spi env steps of the training envs and the evaluation slots in one
        batched call each. While draining (after the last training chunk) only
        the evaluations advance: training envs and buffer are left as they are."""
        episodes, ret_sum = jnp.float32(0.0), jnp.float32(0.0)
        for k in jax.random.split(key, spi):
            k_act, k_env = jax.random.split(k)
            action = act(state, k_act, warm)
            train_out, eval_out = envs_lib.step_together(
                env,
                [state.env.state, ev.flat_states(state.eval)],
                [action, ev.slots_actions(state.eval)],
            )
            env_carry, tr, finished = envs_lib.auto_reset(
                env, cfg.episode_length, state.env, action, train_out, k_env,
                cfg.store_sim_state,
            )
            buffer = replay.add(state.buffer, tr, skip=drain)
            state = state._replace(
                env=jax.tree_util.tree_map(lambda o, n: jnp.where(drain, o, n), state.env,
                                           env_carry),
                buffer=buffer,
                eval=ev.slots_absorb(state.eval, eval_out, cfg.episode_length),
            )
            live = jnp.where(drain, 0.0, 1.0)
            episodes += live * jnp.sum(tr.done)
            ret_sum += live * jnp.sum(finished)
        return state, episodes, ret_sum

    def learn(agent, buffer, key):
        def block(agent, k):
            k_sample, k_update = jax.random.split(k)
            batch = replay.sample(buffer, k_sample, d * cfg.batch_size)
            batches = jax.tree_util.tree_map(
                lambda x: x.reshape((d, cfg.batch_size) + x.shape[1:]), batch
            )
            return update.update_block(agent, batches, k_update)

        agent, m = jax.lax.scan(block, agent, jax.random.split(key, n_blocks))
        return agent, jax.tree_util.tree_map(jnp.mean, m)

    def no_learn(agent, buffer, key):
        zero = jnp.float32(0.0)
        return agent, {"critic_loss": zero, "q_mean": zero, "actor_loss": zero}

    def iteration(state: TrainState, it):
        key, k_collect, k_learn = jax.random.split(state.key, 3)
        state = state._replace(key=key)
        drain = it >= cfg.num_chunks * cfg.iters_per_chunk
        learning = (it >= cfg.warmup_iters) & ~drain
        state, episodes, ret_sum = collect(state, k_collect, it < cfg.warmup_iters, drain)
        agent, m = jax.lax.cond(learning, learn, no_learn, state.agent, state.buffer, k_learn)
        state = state._replace(agent=agent)
        check = learning & (it % cfg.beta_check_iters == 0)
        # The cond returns only the beta fields, keeping the buffer out of its
        # outputs (the buffer must never be copied per step; see NOTES.md 2).
        def small(s):
            return s.agent.beta, s.agent.beta_scale, s.last_beta_row, s.beta_updates

        def check_beta(s):
            s, g = maybe_update_beta(s, cfg)
            return small(s), g

        (beta, scale, last_row, n_updates), g = jax.lax.cond(
            check, check_beta, lambda s: (small(s), jnp.float32(jnp.nan)), state
        )
        state = state._replace(
            agent=state.agent._replace(beta=beta, beta_scale=scale),
            last_beta_row=last_row,
            beta_updates=n_updates,
        )
        return state, {**m, "learning": learning, "episodes": episodes, "ret_sum": ret_sum,
                       "beta_g": g}

    def train_iterations(state: TrainState, index):
        its = index * cfg.iters_per_chunk + jnp.arange(cfg.iters_per_chunk)
        state, m = jax.lax.scan(iteration, state, its)
        w = m["learning"].astype(jnp.float32)
        wmean = lambda x: jnp.sum(w * x) / jnp.maximum(jnp.sum(w), 1.0)  # noqa: E731
        g_seen = ~jnp.isnan(m["beta_g"])
        last = jnp.argmax(jnp.where(g_seen, jnp.arange(g_seen.size), -1))
        episodes = jnp.sum(m["episodes"])
        finite = jnp.isfinite(m["critic_loss"]) & jnp.isfinite(m["q_mean"])
        return state, ChunkMetrics(
            critic_loss=wmean(m["critic_loss"]),
            actor_loss=wmean(m["actor_loss"]),
            q_mean=wmean(m["q_mean"]),
            beta=state.agent.beta,
            beta_g=jnp.where(jnp.any(g_seen), m["beta_g"][last], jnp.nan),
            alpha=(jnp.exp(state.agent.log_alpha) if networks.is_stochastic(state.agent.actor)
                   else jnp.float32(jnp.nan)),
            beta_updates=state.beta_updates,
            episodes=episodes,
            train_return=jnp.sum(m["ret_sum"]) / jnp.maximum(episodes, 1.0),
            finite=jnp.all(finite & jnp.isfinite(m["actor_loss"])),
        )

    def chunk(state: TrainState, index):
        """Call `index` of 0 .. num_calls - 1: start evaluating the current policy
        (env step index * eval_every) in slot index % K, run one chunk of
        iterations (training while index < num_chunks, else only the evaluations),
        then read out the evaluation started K - 1 calls ago (NaN before any).
        `index` is never batched: one program serves every call."""
        k = cfg.eval_slots
        key, k_eval = jax.random.split(state.key)
        slots = jax.lax.cond(
            index <= cfg.num_chunks,
            lambda s: ev.slots_start(env, s, index % k, state.agent.actor, k_eval),
            lambda s: s,
            state.eval,
        )
        state = state._replace(key=key, eval=slots)
        state, metrics = train_iterations(state, index)
        done = index - (k - 1)
        ret = jnp.where(done >= 0, state.eval.total[done % k], jnp.nan)
        return state, metrics, ret

    def train(key):
        """The whole run in one program: (final state, {"eval_returns":
        [num_chunks + 1, eval_episodes] at env steps 0, eval_every, ...,
        "chunks": ChunkMetrics with leaves [num_chunks]})."""

        def body(state, index):
            state, metrics, ret = chunk(state, index)
            return state, (metrics, ret)

        state, (metrics, rets) = jax.lax.scan(body, init(key), jnp.arange(cfg.num_calls))
        chunks = jax.tree_util.tree_map(lambda x: x[: cfg.num_chunks], metrics)
        return state, {"eval_returns": rets[cfg.eval_slots - 1 :], "chunks": chunks}

    return Trainer(init, chunk, train)
