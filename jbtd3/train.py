"""The training loop: `make_train(cfg)` -> programs over one seed's TrainState.

One iteration (static shapes, no per-seed conds):
  1. `steps_per_iter` vectorized env steps of `num_envs` envs (random actions in
     the warm-up phase, pi(s) + N(0, expl_noise) after; SAC samples its policy),
     stored in the ring buffer;
  2. as many gradient steps as transitions collected (UTD 1), as blocks of
     `policy_delay` critic steps + 1 actor/target step (with `train_frequency`
     f > 1 only on every f-th iteration after the warm-up: UTD 1 / f);
  3. every `beta_check_iters` iterations, the beta update of eq. 5 if due
     (beta.py; left out of the program when cfg.beta_lr is 0). With
     beta_pairs=greedy its pairs come from `beta_envs` more envs per seed that
     follow the current greedy policy, stepped in the same batched call, kept in
     a ring of their own (`Probe`) and never in the replay buffer.
The phase predicates depend on the iteration number only, which is the same for
every seed and is never batched, so under `vmap` each `lax.cond` stays a real
branch.

A chunk = the iterations between two evaluations: eval_every env steps, or
the iteration boundary nearest to each multiple of it where one iteration's
env steps do not divide it; each evaluation is labelled with the env steps at
which it was taken (`Config.eval_steps`), and training ends at the boundary
nearest to total_steps. Evaluation
overlaps training: at each chunk's start the current policy is snapshotted into
an evaluation slot whose episodes step in the training envs' batched env call
(evaluate.py); the result is read out `eval_slots` chunks later. After the last
training chunk, `eval_slots` more chunk calls only finish those evaluations.
`train(key)` is the whole run in one scan over chunk calls.
"""

from __future__ import annotations

import itertools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jbtd3 import beta as beta_lib
from jbtd3 import config, networks, replay, update
from jbtd3 import envs as envs_lib
from jbtd3 import evaluate as ev
from jbtd3.types import Transition


class Probe(NamedTuple):
    """beta_pairs=greedy: envs that follow the current greedy / deterministic
    policy, and the ring of their transitions that eq. 5 reads (a row added
    whenever the replay buffer gets one, so row numbers mean the same env step)."""

    env: envs_lib.EnvCarry  # leaves [beta_envs, ...]
    buffer: replay.ReplayState  # cfg.beta_window_rows rows of beta_envs transitions


class TrainState(NamedTuple):
    """Everything that changes during a run, for one seed."""

    agent: Any  # update.TD3Agent, SACAgent or DQNAgent; its `beta` is the beta controller
    buffer: replay.ReplayState
    env: envs_lib.EnvCarry
    eval: ev.EvalSlots
    key: jax.Array
    probe: Probe | None = None  # beta_pairs=greedy only


class ChunkMetrics(NamedTuple):
    """Per-chunk means (per seed)."""

    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array  # mean online Q on the training batches
    beta: jax.Array  # beta at the end of the chunk
    beta_g: jax.Array  # last check's g = mean(Q - R) over the pairs its updates used
    alpha: jax.Array  # SAC temperature at the end of the chunk (NaN for other algos)
    beta_updates: jax.Array
    episodes: jax.Array  # training episodes finished in the chunk
    train_return: jax.Array  # mean undiscounted return of those episodes
    train_faults: jax.Array  # training env steps with a non-finite (or beyond fault_bound)
    # observation or reward (the simulator blew up): each ends its episode, s' = s and
    # reward 0 are stored
    finite: jax.Array  # bool: losses and Q stayed finite
    probe_faults: jax.Array | None = None  # beta_pairs=greedy: the greedy envs' steps
    # with such a fault (each ends that greedy episode the same way); None otherwise


class Trainer(NamedTuple):
    init: Callable  # key -> TrainState
    chunk: Callable  # (TrainState, index[, starts]) -> (TrainState, ChunkMetrics, returns)
    train: Callable  # key -> (TrainState, metrics), the whole run in one program
    seeds_chunk: Callable  # chunk over states with a leading seed axis (= vmap(chunk))
    # TrainState.key -> the `starts` of the evaluation a chunk call begins (its MJX
    # resets, so that they can be a program of their own: NOTES.md 23)
    eval_starts: Callable


def start_keys(key):
    """The keys of a run's fresh start: (agent, envs, unused, the loop's). The third
    is kept so that the others, and every run's numbers, stay those of earlier
    versions."""
    return jax.random.split(key, 4)


def traced_at(fn: Callable | None, precision: str | None) -> Callable | None:
    """`fn` tracing its float32 matmuls at jax.default_matmul_precision(precision)
    (None: JAX's default). The setting is read when a program is traced, so the
    compiled program keeps it; jit's cache tells the two apart."""
    if fn is None:
        return None

    def at(*args):
        with jax.default_matmul_precision(precision):
            return fn(*args)

    return at


# cfg.matmul_precision -> the jax.default_matmul_precision its networks trace at
# (None: JAX's own setting). bf16 is a dot algorithm: bfloat16 operands, float32 sums.
NETWORK_PRECISION = {"default": None, "float32": "float32", "bf16": "BF16_BF16_F32"}


def network_precision(cfg) -> str | None:
    """The jax.default_matmul_precision that cfg's networks trace at (None: JAX's)."""
    return NETWORK_PRECISION[cfg.matmul_precision]


def physics_kept(env: envs_lib.Env, precision: str | None) -> envs_lib.Env:
    """`env` whose functions trace at the matmul precision in force now, also when
    called inside a program traced at `precision` (None: nothing to keep apart)."""
    if precision is None:
        return env
    outer = jax.config.jax_default_matmul_precision
    return env._replace(**{f: traced_at(getattr(env, f), outer)
                           for f in ("reset", "step", "sim_state", "restore")})


def at_network_precision(cfg, env: envs_lib.Env, fn: Callable) -> Callable:
    """`lambda *args: fn(env, *args)` with the networks traced at cfg.matmul_precision
    and env's physics at JAX's setting, as in the trainer's program (for programs
    outside it that run the nets and the env: the bias probe, a re-evaluation)."""
    precision = network_precision(cfg)
    kept = physics_kept(env, precision)
    return traced_at(lambda *args: fn(kept, *args), precision)


def make_train(cfg, env: envs_lib.Env | None = None, init: Callable | None = None) -> Trainer:
    """The run of cfg as pure functions. `init` replaces the fresh start from a key
    (make_group_train's member init); `train` starts from it.

    With cfg.matmul_precision other than default, the three functions trace the
    networks' matmuls at that precision, and the env's functions at the setting
    in force when make_train was called (the physics keeps JAX's setting).
    ConfigError for a cfg that is not a resolved one's (config.validate)."""
    config.validate(cfg)
    precision = network_precision(cfg)
    env = physics_kept(env or envs_lib.make_env(cfg.env, cfg.physics), precision)
    n_env, spi, d = cfg.num_envs, cfg.steps_per_iter, cfg.policy_delay
    n_blocks = cfg.transitions_per_iter // d
    algo = update.algorithm(cfg)
    # A fixed beta (beta_lr 0) is never updated: no check, no cond in the program.
    learn_beta = cfg.beta_lr > 0
    # BSAC's beta compares soft values with soft returns: keep the entropy bonus.
    keep_bonus = learn_beta and cfg.algo == "sac"
    greedy = cfg.beta_pairs == "greedy"

    def example_row(carry: envs_lib.EnvCarry, sim=None, bonus=False) -> Transition:
        """A row of zeros shaped as the transitions of `carry`'s envs (the
        buffers' storage template)."""
        n = carry.obs.shape[0]
        zeros = jnp.zeros((n,), jnp.float32)
        return Transition(carry.obs, jnp.zeros((n, env.action_size)), zeros, carry.obs,
                          zeros, zeros, sim, zeros if bonus else None)

    def probe_init(key) -> Probe:
        # (no reset pool of its own: with reset_pool, finished greedy episodes
        # restart from the training envs' pool, probe_step)
        carry = envs_lib.vector_reset(env, key, cfg.beta_envs)
        return Probe(carry, replay.init(example_row(carry), cfg.beta_window_rows))

    def fresh(key) -> TrainState:
        k_agent, k_env, k_probe, k_key = start_keys(key)
        agent = algo.init(k_agent, env.obs_size, env.action_size, cfg, env.grid)
        env_carry = envs_lib.vector_reset(env, k_env, n_env, cfg.reset_pool)
        sim = jax.vmap(env.sim_state)(env_carry.state) if cfg.store_sim_state else None
        return TrainState(
            agent=agent,
            buffer=replay.init(example_row(env_carry, sim, keep_bonus), cfg.buffer_rows),
            env=env_carry,
            eval=ev.slots_init(agent.actor, cfg.eval_slots, cfg.eval_episodes,
                               jax.tree_util.tree_map(lambda x: x[0], env_carry.state),
                               env_carry.obs[0]),
            key=k_key,
            probe=probe_init(k_probe) if greedy else None,
        )

    init = init or fresh

    def act(state: TrainState, key, warm):
        k_noise, k_rand = jax.random.split(key)
        shape = (n_env, env.action_size)
        explore, bonus = algo.explore(state.agent, state.env.obs, k_noise, cfg.expl_noise)
        random = jax.random.uniform(k_rand, shape, minval=-1.0, maxval=1.0)
        # Warm-up actions are not the policy's: no entropy bonus for them.
        bonus = jnp.where(warm, 0.0, bonus) if keep_bonus else None
        return jnp.where(warm, random, explore), bonus

    def keep_unless(drain, old: envs_lib.EnvCarry, new: envs_lib.EnvCarry):
        # (the reset pool never changes: kept out of the select, which would
        # copy it at every step)
        kept = jax.tree_util.tree_map(lambda o, n: jnp.where(drain, o, n),
                                      old._replace(pool=None), new._replace(pool=None))
        return kept._replace(pool=old.pool)

    def probe_step(probe: Probe, action, stepped, key, drain, pool):
        """(the probe one env step on, its envs' faults [beta_envs] bool)."""
        carry, tr, _, fault = envs_lib.auto_reset(env, cfg.episode_length,
                                                  probe.env._replace(pool=pool), action,
                                                  stepped, key, bound=cfg.fault_bound)
        return Probe(keep_unless(drain, probe.env, carry),  # (pool: the probe's None)
                     replay.add(probe.buffer, tr, skip=drain)), fault

    def collect(state: TrainState, key, warm, drain):
        """spi env steps of the training envs and the evaluation slots (and the
        greedy envs) in one batched call each. While draining (after the last
        training chunk) only the evaluations advance: training envs and buffers
        are left as they are."""
        episodes, ret_sum, faults = jnp.float32(0.0), jnp.float32(0.0), jnp.float32(0.0)
        probe_faults = jnp.float32(0.0) if greedy else None  # (the greedy envs' faults)
        for k in jax.random.split(key, spi):
            k_act, k_env = jax.random.split(k)
            action, bonus = act(state, k_act, warm)
            states = [state.env.state, ev.flat_states(state.eval)]
            actions = [action, ev.slots_actions(state.eval)]
            if greedy:
                probe_action = networks.actor_apply(state.agent.actor, state.probe.env.obs)
                states.append(state.probe.env.state)
                actions.append(probe_action)
            train_out, eval_out, *probe_out = envs_lib.step_together(env, states, actions)
            env_carry, tr, finished, fault = envs_lib.auto_reset(
                env, cfg.episode_length, state.env, action, train_out, k_env,
                cfg.store_sim_state, cfg.fault_bound,
            )
            buffer = replay.add(state.buffer, tr._replace(bonus=bonus), skip=drain)
            state = state._replace(
                env=keep_unless(drain, state.env, env_carry),
                buffer=buffer,
                eval=ev.slots_absorb(state.eval, eval_out, cfg.episode_length, cfg.fault_bound),
            )
            live = jnp.where(drain, 0.0, 1.0)
            if greedy:  # k's third key, its own (k_env's subkeys are the training envs')
                probe, probe_fault = probe_step(
                    state.probe, probe_action, probe_out[0], jax.random.fold_in(k, 2),
                    drain, state.env.pool)
                state = state._replace(probe=probe)
                probe_faults += live * jnp.sum(probe_fault)
            episodes += live * jnp.sum(tr.done * ~fault)  # (a faulted one is no episode)
            ret_sum += live * jnp.sum(finished)
            faults += live * jnp.sum(fault)
        return state, episodes, ret_sum, faults, probe_faults

    def learn(agent, buffer, key):
        # The buffer does not change while the iteration learns, so all its
        # blocks' minibatches are drawn at once (one index draw and one gather
        # per field, not one per block: fewer small kernels; NOTES.md 7).
        k_sample, k_update = jax.random.split(key)
        batch = replay.sample(buffer, k_sample, n_blocks * d * cfg.batch_size)
        batches = jax.tree_util.tree_map(
            lambda x: x.reshape((n_blocks, d, cfg.batch_size) + x.shape[1:]), batch)

        def block(agent, xs):
            b, k = xs
            return update.update_block(agent, b, k, algo)

        agent, m = jax.lax.scan(block, agent, (batches, jax.random.split(k_update, n_blocks)))
        return agent, jax.tree_util.tree_map(jnp.mean, m)

    def no_learn(agent, buffer, key):
        zero = jnp.float32(0.0)
        return agent, {"critic_loss": zero, "q_mean": zero, "actor_loss": zero}

    def iteration(state: TrainState, it):
        key, k_collect, k_learn = jax.random.split(state.key, 3)
        state = state._replace(key=key)
        drain = it >= cfg.total_iters
        trained = (it >= cfg.warmup_iters) & ~drain  # past the warm-up: beta checks run
        # gradient steps on every train_frequency-th iteration only (UTD 1 / f)
        learning = trained if cfg.train_frequency == 1 else (
            trained & ((it - cfg.warmup_iters) % cfg.train_frequency == 0))
        state, episodes, ret_sum, faults, probe_faults = collect(
            state, k_collect, it < cfg.warmup_iters, drain)
        agent, m = jax.lax.cond(learning, learn, no_learn, state.agent, state.buffer, k_learn)
        state = state._replace(agent=agent)
        g = jnp.float32(jnp.nan)
        if learn_beta:
            check = trained & (it % cfg.beta_check_iters == 0)
            # The cond returns only the BetaState, keeping the buffer out of its
            # outputs (the buffer must never be copied per step; see NOTES.md 2).
            beta, g = jax.lax.cond(
                check,
                lambda s: beta_lib.maybe_update(
                    s.agent, s.probe.buffer if greedy else s.buffer, cfg),
                lambda s: (s.agent.beta, jnp.float32(jnp.nan)),
                state,
            )
            state = state._replace(agent=state.agent._replace(beta=beta))
        return state, {**m, "learning": learning, "episodes": episodes, "ret_sum": ret_sum,
                       "faults": faults, "beta_g": g,
                       **({"probe_faults": probe_faults} if greedy else {})}

    # Call c runs chunk_iters[c] iterations from iteration first_iter[c]. Chunks
    # may differ by one iteration (num_envs not dividing eval_every), so the
    # iterations are a loop whose trip count is looked up by the call index:
    # never batched, so under vmap it stays one loop, and the metrics go into
    # [iters_per_chunk] arrays whose unused tail is masked (learning = False).
    lengths = jnp.asarray(cfg.chunk_iters, jnp.int32)
    firsts = jnp.asarray((0,) + tuple(itertools.accumulate(cfg.chunk_iters))[:-1], jnp.int32)

    def eval_starts(key):
        """The fresh starts of the evaluation that a chunk call from a state whose
        key is `key` begins: the resets start_chunk makes when given none."""
        return ev.fresh_starts(env, jax.random.split(key)[1], cfg.eval_episodes)

    def start_chunk(state: TrainState, index, starts=None):
        """Snapshot the current policy into evaluation slot index % K (while
        index <= num_chunks), its episodes from `starts` (eval_starts(state.key);
        None: made here), and split the seed's key."""
        key = jax.random.split(state.key)[0]  # (the other half: eval_starts')
        slots = jax.lax.cond(
            index <= cfg.num_chunks,
            lambda s: ev.slots_start(
                s, index % cfg.eval_slots, state.agent.actor,
                eval_starts(state.key) if starts is None else starts),
            lambda s: s,
            state.eval,
        )
        return state._replace(key=key, eval=slots)

    def end_chunk(state: TrainState, m, index):
        """The chunk's means from its per-iteration metrics m (leaves
        [iters_per_chunk, ...], the unused tail not learning), and the return of
        the evaluation started K - 1 calls ago (NaN before any)."""
        w = m["learning"].astype(jnp.float32)
        wmean = lambda x: jnp.sum(w * x) / jnp.maximum(jnp.sum(w), 1.0)  # noqa: E731
        g_seen = ~jnp.isnan(m["beta_g"])
        last = jnp.argmax(jnp.where(g_seen, jnp.arange(g_seen.size), -1))
        episodes = jnp.sum(m["episodes"])
        finite = jnp.isfinite(m["critic_loss"]) & jnp.isfinite(m["q_mean"])
        metrics = ChunkMetrics(
            critic_loss=wmean(m["critic_loss"]),
            actor_loss=wmean(m["actor_loss"]),
            q_mean=wmean(m["q_mean"]),
            beta=state.agent.beta.value,
            beta_g=jnp.where(jnp.any(g_seen), m["beta_g"][last], jnp.nan),
            alpha=algo.alpha(state.agent),
            beta_updates=state.agent.beta.updates,
            episodes=episodes,
            train_return=jnp.sum(m["ret_sum"]) / jnp.maximum(episodes, 1.0),
            train_faults=jnp.sum(m["faults"]),
            finite=jnp.all(finite & jnp.isfinite(m["actor_loss"])),
            probe_faults=jnp.sum(m["probe_faults"]) if greedy else None,
        )
        done = index - (cfg.eval_slots - 1)
        ret = jnp.where(done >= 0, state.eval.total[done % cfg.eval_slots], jnp.nan)
        return metrics, ret

    def chunk_program(seeds: bool) -> Callable:
        """The chunk of one seed's state (seeds False), or of states with a leading
        seed axis (seeds True: the same as vmap of the former). The batched form
        vmaps the pieces inside the iterations' loop rather than the loop itself:
        vmap of a loop batches its body twice (jax's fixpoint over which carries
        are batched, then the loop), so this traces the body once (NOTES.md 21)."""
        lift = (lambda f, *axes: jax.vmap(f, in_axes=(0,) + axes)) if seeds else (
            lambda f, *axes: f)
        # One trace of the iteration serves both the metrics' shapes and the loop
        # body (a nested jit's trace is cached; XLA inlines the call; NOTES.md 15).
        step = jax.jit(lift(iteration, None))

        def chunk(state: TrainState, index, starts=None):
            """Call `index` of 0 .. num_calls - 1: start evaluating the current
            policy (env step cfg.eval_steps[index]) in slot index % K, run one
            chunk of iterations (training while index < num_chunks, else only the
            evaluations), then read out the evaluation started K - 1 calls ago.
            `index` is never batched: one program serves every call. `starts`:
            eval_starts(state.key), or None to make them here (the same numbers;
            given, the chunk's program holds no MJX reset of its own for them)."""
            state = lift(start_chunk, None, 0)(state, index, starts)
            first, n, size = firsts[index], lengths[index], cfg.iters_per_chunk
            shapes = jax.eval_shape(step, state, first)[1]
            m = {k: jnp.full((size,) + x.shape, jnp.nan if k == "beta_g" else 0, x.dtype)
                 for k, x in shapes.items()}

            def body(j, carry):
                state, m = carry
                state, out = step(state, first + j)
                return state, {k: m[k].at[j].set(out[k]) for k in m}

            state, m = jax.lax.fori_loop(0, n, body, (state, m))
            metrics, ret = lift(end_chunk, 1, None)(state, m, index)
            return state, metrics, ret

        return chunk

    chunk = chunk_program(seeds=False)
    seeds_chunk = chunk_program(seeds=True)

    def train(key):
        """The whole run in one program: (final state, {"eval_returns":
        [num_chunks + 1, eval_episodes] at env steps cfg.eval_steps,
        "chunks": ChunkMetrics with leaves [num_chunks]})."""

        def body(state, index):
            state, metrics, ret = chunk(state, index)
            return state, (metrics, ret)

        state, (metrics, rets) = jax.lax.scan(body, init(key), jnp.arange(cfg.num_calls))
        chunks = jax.tree_util.tree_map(lambda x: x[: cfg.num_chunks], metrics)
        return state, {"eval_returns": rets[cfg.eval_slots - 1 :], "chunks": chunks}

    out = (init, chunk, train, seeds_chunk, eval_starts)
    return Trainer(*(out if precision is None else (traced_at(f, precision) for f in out)))



def make_group_train(cfgs: list, env: envs_lib.Env | None = None) -> Trainer:
    """One program whose members are algorithms x seeds (`algo=btd3,td3`,
    config.resolve_group): the chunk (and train) of config.program_config(cfgs),
    and an init of member (key, index) that starts as a run of cfgs[index] alone
    (inputs: parallel.member_inputs). The configs differ only in config.GROUP_FREE,
    so the states differ only in the agent's array leaves (beta, its step size, the
    actor's critic weights); envs, buffer and evaluation slots are cfgs[0]'s (the
    same for every algorithm: same key, same shapes). The whole-run `train` takes
    the same (key, index) member."""
    from jbtd3 import config

    env = env or envs_lib.make_env(cfgs[0].env, cfgs[0].physics)
    first = make_train(cfgs[0], env).init

    def init(member) -> TrainState:
        key, index = member
        state = first(key)
        k_agent = start_keys(key)[0]  # each algorithm's agent, as its own run makes it
        agents = [update.algorithm(c).init(k_agent, env.obs_size, env.action_size, c, env.grid)
                  for c in cfgs]
        agent = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs)[index], *agents)
        return state._replace(agent=agent)

    return make_train(config.program_config(cfgs), env, init)
