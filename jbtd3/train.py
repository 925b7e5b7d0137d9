"""The training loop: `make_train(cfg)` -> programs over one seed's TrainState.

One iteration (static shapes, no per-seed conds):
  1. `steps_per_iter` vectorized env steps of `num_envs` envs (random actions in
     the warm-up phase, pi(s) + N(0, expl_noise) after), stored in the ring buffer;
  2. as many gradient steps as transitions collected (UTD 1), as blocks of
     `policy_delay` critic steps + 1 actor/target step;
  3. every `beta_check_iters` iterations, the beta update of eq. 5 if due.
The phase predicates depend on the iteration number only, which is the same for
every seed and is never batched, so under `vmap` each `lax.cond` stays a real
branch. A chunk = `iters_per_chunk` iterations (eval_every env steps) + one
deterministic evaluation; `train(key)` scans over chunks 0..num_chunks, chunk 0
being the evaluation of the initial policy.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jbtd3 import envs as envs_lib
from jbtd3 import losses, networks, replay, returns, update
from jbtd3.evaluate import evaluate
from jbtd3.types import ChunkMetrics, TrainState, Transition

NEVER = jnp.iinfo(jnp.int32).max


class Trainer(NamedTuple):
    init: Callable  # key -> TrainState
    evaluate: Callable  # TrainState -> (TrainState, returns [eval_episodes])
    chunk: Callable  # (TrainState, index) -> (TrainState, ChunkMetrics, returns)
    train: Callable  # key -> (TrainState, metrics), the whole run in one program


def make_train(cfg, env: envs_lib.Env | None = None) -> Trainer:
    env = env or envs_lib.make_env(cfg.env, cfg.physics)
    n_env, spi, d = cfg.num_envs, cfg.steps_per_iter, cfg.policy_delay
    n_blocks = cfg.transitions_per_iter // d

    def init(key) -> TrainState:
        k_agent, k_env, k_key = jax.random.split(key, 3)
        agent = update.init_agent(k_agent, env.obs_size, env.action_size, cfg)
        env_carry = envs_lib.vector_reset(env, k_env, n_env)
        zeros = jnp.zeros((n_env,), jnp.float32)
        row = Transition(env_carry.obs, jnp.zeros((n_env, env.action_size)), zeros,
                         env_carry.obs, zeros, zeros)
        return TrainState(
            agent=agent,
            buffer=replay.init(row, cfg.buffer_rows),
            env=env_carry,
            # Beta waits for episodes that finish after learning starts.
            last_beta_row=jnp.int32(cfg.warmup_iters * spi),
            beta_updates=jnp.int32(0),
            key=k_key,
        )

    def act(state: TrainState, key, warm):
        k_noise, k_rand = jax.random.split(key)
        shape = (n_env, env.action_size)
        policy = networks.actor_apply(state.agent.actor, state.env.obs)
        noisy = jnp.clip(policy + cfg.expl_noise * jax.random.normal(k_noise, shape), -1, 1)
        random = jax.random.uniform(k_rand, shape, minval=-1.0, maxval=1.0)
        return jnp.where(warm, random, noisy)

    def collect(state: TrainState, key, warm):
        episodes, ret_sum = jnp.float32(0.0), jnp.float32(0.0)
        for k in jax.random.split(key, spi):
            k_act, k_env = jax.random.split(k)
            action = act(state, k_act, warm)
            env_carry, tr, finished = envs_lib.vector_step(
                env, cfg.episode_length, state.env, action, k_env
            )
            state = state._replace(env=env_carry, buffer=replay.add(state.buffer, tr))
            episodes += jnp.sum(tr.done)
            ret_sum += jnp.sum(finished)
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

    def beta_check(state: TrainState):
        """Eq. 5 over all pairs of episodes finished since the last update, if at
        least `beta_update_every` env steps passed and one episode ended."""
        agent, buf = state.agent, state.buffer
        window, rows = replay.recent(buf, cfg.beta_window_rows)  # [W, E]
        since = rows >= state.last_beta_row  # [W]
        ended = jnp.any((window.done > 0) & since[:, None])
        due = ((buf.rows - state.last_beta_row) * n_env >= cfg.beta_update_every) & ended
        g_t = returns.discounted_returns(window.reward, window.done, agent.hyper.gamma)
        end_row = returns.next_end(window.done, rows, NEVER)
        mask = (end_row != NEVER) & (end_row >= state.last_beta_row) & (rows >= 0)[:, None]
        flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
        q = networks.critic_apply(agent.critic, flat(window.obs), flat(window.action))
        g, n = losses.beta_gradient(jnp.mean(q, axis=0), flat(g_t), flat(mask))
        apply = due & (n > 0)
        beta, scale = losses.beta_update(
            agent.beta, agent.beta_scale, g, agent.hyper.beta_lr, agent.hyper.beta_normalize, apply
        )
        return state._replace(
            agent=agent._replace(beta=beta, beta_scale=scale),
            last_beta_row=jnp.where(apply, buf.rows, state.last_beta_row),
            beta_updates=state.beta_updates + apply.astype(jnp.int32),
        ), jnp.where(apply, g, jnp.nan)

    def iteration(state: TrainState, it):
        key, k_collect, k_learn = jax.random.split(state.key, 3)
        state = state._replace(key=key)
        learning = it >= cfg.warmup_iters
        state, episodes, ret_sum = collect(state, k_collect, ~learning)
        agent, m = jax.lax.cond(learning, learn, no_learn, state.agent, state.buffer, k_learn)
        state = state._replace(agent=agent)
        check = learning & (it % cfg.beta_check_iters == 0)
        state, g = jax.lax.cond(check, beta_check, lambda s: (s, jnp.float32(jnp.nan)), state)
        return state, {**m, "learning": learning, "episodes": episodes, "ret_sum": ret_sum,
                       "beta_g": g}

    def evaluate_state(state: TrainState):
        key, k_eval = jax.random.split(state.key)
        ret = evaluate(env, state.agent.actor, k_eval, cfg.eval_episodes, cfg.episode_length)
        return state._replace(key=key), ret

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
            beta_updates=state.beta_updates,
            episodes=episodes,
            train_return=jnp.sum(m["ret_sum"]) / jnp.maximum(episodes, 1.0),
            finite=jnp.all(finite & jnp.isfinite(m["actor_loss"])),
        )

    def no_train(state: TrainState, index):
        nan = jnp.float32(jnp.nan)
        return state, ChunkMetrics(nan, nan, nan, state.agent.beta, nan, state.beta_updates,
                                   jnp.float32(0.0), nan, jnp.bool_(True))

    def chunk(state: TrainState, index):
        """index 0: evaluate the initial policy; index c > 0: train chunk c - 1
        (env steps (c-1)*eval_every ... c*eval_every), then evaluate. One program
        for both: `index` is never batched, so the cond is a real branch."""
        state, metrics = jax.lax.cond(index > 0, train_iterations, no_train, state, index - 1)
        state, ret = evaluate_state(state)
        return state, metrics, ret

    def train(key):
        def body(state, index):
            state, metrics, ret = chunk(state, index)
            return state, (metrics, ret)

        indices = jnp.arange(cfg.num_chunks + 1)
        state, (metrics, rets) = jax.lax.scan(body, init(key), indices)
        return state, {"eval_returns": rets, "chunks": metrics}

    return Trainer(init, evaluate_state, chunk, train)
