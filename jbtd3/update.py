"""Gradient steps of the three algorithm families, each chosen once, as data.

An `Algorithm` record holds an algorithm family's functions: how it makes its
agent, how it explores, its critic step and its actor step. `algorithm(cfg)`
picks one when the trainer is made:

- TD3 family (btd3, td3, ddpg): `TD3Agent`, deterministic actor with a target
  actor; BCDQ critic targets (eq. 4) from the smoothed target action; the actor
  ascends a weighted mean of the critics (`hyper.actor_weights`); Polyak targets.
- SAC: `SACAgent`, tanh-Gaussian actor, no target actor; soft BCDQ targets with
  a' ~ pi(.|s'); the actor step also moves the temperature and the target
  critics.
- DQN family (dqn, ddqn, cdqn, bdqn; discrete actions): `DQNAgent`, Q nets only
  (dqn.py's targets, epsilon-greedy exploration); its "actor step" is the target
  update (a hard copy every target_every steps, or Polyak).

All hyperparameters live in `agent.hyper` and the learning rates in the
optimizer states (optax.inject_hyperparams), and beta in `agent.beta` (beta.py's
BetaState), so the public `update_step(agent, batch, key)` needs no config: it
finds the algorithm from the agent's type (static) and jits / vmaps as it is.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from jbtd3 import beta as beta_lib
from jbtd3 import config, dqn, losses, networks, sac
from jbtd3.types import Params, Transition, check_shapes


def _adam(lr):
    return optax.inject_hyperparams(optax.adam)(learning_rate=lr)


def _flat_adam_of(learning_rate):
    return optax.flatten(optax.adam(learning_rate))


def _flat_adam(lr):
    """Adam on one flat vector per network (`optimizer=adam_flat`): the same
    arithmetic in fewer, larger kernels (NOTES.md 10); the rounding differs from
    per-leaf Adam, so runs are not byte-identical to `optimizer=adam`'s."""
    return optax.inject_hyperparams(_flat_adam_of)(learning_rate=lr)


def _rmsprop(lr):
    """Centered RMSProp with momentum as DQN (Mnih et al. 2015) and MinAtar's DQN
    (Young & Tian 2019) use it, PyTorch's form: eps added outside the square root."""
    return optax.inject_hyperparams(optax.rmsprop)(
        learning_rate=lr, decay=0.95, eps=0.01, centered=True, momentum=0.95,
        eps_in_sqrt=False)


class RMSPropState(NamedTuple):
    """An optimizer state of `_rmsprop`; its type (static pytree structure) tells
    `opt_step` which transform to apply, as GaussianActor tells the policy."""

    inner: Any


class FlatAdamState(NamedTuple):
    """An optimizer state of `_flat_adam` (its type tells `opt_step`, as above)."""

    inner: Any


# The update reads the learning rate from the optimizer state, so one transform
# object per optimizer serves every lr.
_OPT = _adam(0.0)
_RMS = _rmsprop(0.0)
_FLAT = _flat_adam(0.0)


def opt_init(cfg, params):
    """The state of cfg.optimizer at cfg.lr: Adam, `_rmsprop` wrapped in
    RMSPropState, or `_flat_adam` wrapped in FlatAdamState."""
    if cfg.optimizer == "rmsprop":
        return RMSPropState(_rmsprop(cfg.lr).init(params))
    if cfg.optimizer == "adam_flat":
        return FlatAdamState(_flat_adam(cfg.lr).init(params))
    return _adam(cfg.lr).init(params)


def opt_step(loss_fn: Callable, params, opt_state, *args):
    """One optimizer step (Adam, or RMSProp for an RMSPropState) on
    `loss_fn(params, *args) -> (loss, aux)`.

    Returns (params, opt_state, loss, aux)."""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
    if isinstance(opt_state, RMSPropState):
        upd, inner = _RMS.update(grads, opt_state.inner, params)
        opt_state = RMSPropState(inner)
    elif isinstance(opt_state, FlatAdamState):
        upd, inner = _FLAT.update(grads, opt_state.inner, params)
        opt_state = FlatAdamState(inner)
    else:
        upd, opt_state = _OPT.update(grads, opt_state, params)
    return optax.apply_updates(params, upd), opt_state, loss, aux


# ------------------------------------------------------------------ records
class TD3Hyper(NamedTuple):
    """Hyperparameters as array leaves, so they can be vmapped over (e.g. beta lr)."""

    gamma: jax.Array  # []
    tau: jax.Array  # []
    policy_noise: jax.Array  # []
    noise_clip: jax.Array  # []
    policy_delay: jax.Array  # [], int32; only used by the standalone update_step
    beta_lr: jax.Array  # []
    beta_normalize: jax.Array  # [], bool: divide g by a running mean of |g|
    actor_weights: jax.Array  # [K], weights of each critic in the actor objective


class SACHyper(NamedTuple):
    gamma: jax.Array  # []
    tau: jax.Array  # []
    policy_delay: jax.Array  # [], int32: 1 (an actor step with every critic step)
    beta_lr: jax.Array  # []
    beta_normalize: jax.Array  # [], bool
    target_entropy: jax.Array  # [], the temperature's target: -|A|


class TD3Agent(NamedTuple):
    """What `update_step` advances for btd3 / td3 / ddpg."""

    actor: Params
    critic: Params  # leaves with a leading [K] ensemble axis
    actor_target: Params
    critic_target: Params
    actor_opt: Any
    critic_opt: Any
    beta: beta_lib.BetaState
    updates: jax.Array  # [], int32: critic gradient steps taken
    hyper: TD3Hyper


class SACAgent(NamedTuple):
    """What `update_step` advances for SAC / BSAC (no target actor)."""

    actor: networks.GaussianActor
    critic: Params  # [K, ...]
    critic_target: Params
    actor_opt: Any
    critic_opt: Any
    log_alpha: jax.Array  # [], temperature alpha = exp(log_alpha)
    alpha_opt: Any  # Adam state of log_alpha
    beta: beta_lib.BetaState
    updates: jax.Array  # [], int32: critic gradient steps taken
    hyper: SACHyper


class Algorithm(NamedTuple):
    """An algorithm family's functions (all pure, all jit / vmap as they are)."""

    init: Callable  # (key, obs_size, action_size, cfg) -> agent
    explore: Callable  # (agent, obs [E, O], key, noise_std) -> (action [E, A], bonus)
    #                    bonus: SAC's -alpha log pi(a|s) [E]; None for the TD3 family
    critic_step: Callable  # (agent, batch [B], key) -> (agent, metrics)
    actor_step: Callable  # (agent, obs [B, O], key) -> (agent, metrics); targets too
    alpha: Callable  # agent -> [] temperature (NaN for the TD3 family)
    # (agent, batches [d, B], keys [d]) -> targets [d, K, B] of a block's d critic steps
    # in one pass, where they depend only on what the block's critic steps leave
    # unchanged (target nets, beta); None: each critic step makes its own
    block_targets: Callable | None = None


def _beta_init(cfg) -> beta_lib.BetaState:
    # Beta waits for episodes that finish after learning starts.
    return beta_lib.init(cfg.beta, cfg.warmup_iters * cfg.steps_per_iter)


# ------------------------------------------------------------------ TD3 family
def td3_init(key, obs_size: int, action_size: int, cfg, grid=None) -> TD3Agent:
    """Fresh networks (targets = copies), optimizer states (cfg.optimizer) at cfg.lr and beta."""
    ka, kc = jax.random.split(key)
    actor = networks.actor_init(ka, obs_size, action_size, cfg.hidden)
    critic = networks.critic_init(kc, obs_size, action_size, cfg.hidden, cfg.n_critics)
    k = cfg.n_critics
    weights = [1.0] + [0.0] * (k - 1) if cfg.actor_q == "first" else [1.0 / k] * k
    hyper = TD3Hyper(
        gamma=jnp.float32(cfg.gamma),
        tau=jnp.float32(cfg.tau),
        policy_noise=jnp.float32(cfg.policy_noise),
        noise_clip=jnp.float32(cfg.noise_clip),
        policy_delay=jnp.int32(cfg.policy_delay),
        beta_lr=jnp.float32(cfg.beta_lr),
        beta_normalize=jnp.bool_(cfg.beta_step == "normalized"),
        actor_weights=jnp.asarray(weights, jnp.float32),
    )
    return TD3Agent(
        actor=actor,
        critic=critic,
        actor_target=actor,
        critic_target=critic,
        actor_opt=opt_init(cfg, actor),
        critic_opt=opt_init(cfg, critic),
        beta=_beta_init(cfg),
        updates=jnp.int32(0),
        hyper=hyper,
    )


def td3_explore(agent: TD3Agent, obs, key, noise_std):
    """pi(s) + N(0, noise_std), clipped to [-1, 1]."""
    policy = networks.actor_apply(agent.actor, obs)
    noise = noise_std * jax.random.normal(key, policy.shape)
    return jnp.clip(policy + noise, -1, 1), None


def _fit_critic(agent, batch: Transition, target):
    """One optimizer step of the critics towards target [K, B]."""
    critic, opt, loss, q = opt_step(losses.critic_loss, agent.critic, agent.critic_opt,
                                     target, batch)
    agent = agent._replace(critic=critic, critic_opt=opt, updates=agent.updates + 1)
    return agent, {"critic_loss": loss, "q_mean": jnp.mean(q)}


def td3_target(agent: TD3Agent, batch: Transition, key) -> jax.Array:
    """The eq. 4 targets [K, B] of one critic step, from the target networks and
    the smoothed target action (noise drawn with `key`)."""
    h = agent.hyper
    next_a = losses.smoothed_target_action(
        agent.actor_target, batch.next_obs, key, h.policy_noise, h.noise_clip
    )
    next_q = networks.critic_apply(agent.critic_target, batch.next_obs, next_a)
    discount = h.gamma * (1.0 - batch.terminal)
    return losses.bcdq_target(batch.reward, discount, next_q, agent.beta.value)


def critic_step(agent: TD3Agent, batch: Transition, key) -> tuple[TD3Agent, dict]:
    """One BCDQ critic gradient step (eq. 4 targets from the target networks)."""
    return _fit_critic(agent, batch, td3_target(agent, batch, key))


def td3_block_targets(agent: TD3Agent, batches: Transition, keys) -> jax.Array:
    """The eq. 4 targets [d, K, B] of a block's d critic steps in one pass: they read
    only the target nets and beta, which the critic steps do not change (the
    actor/target step closes the block). `td3_target` vmapped over the steps (so
    step i's target with key keys[i], the same noise draws): one batched forward of
    d x B rows instead of d forwards of B (fewer, larger kernels; NOTES.md 8)."""
    return jax.vmap(td3_target, in_axes=(None, 0, 0))(agent, batches, keys)


def actor_step(agent: TD3Agent, obs, key=None) -> tuple[TD3Agent, dict]:
    """One actor step on the critics' weighted mean, then Polyak target updates
    (`key` unused: the TD3 actor step is deterministic)."""
    h = agent.hyper
    actor, opt, loss, _ = opt_step(losses.actor_loss, agent.actor, agent.actor_opt,
                                    agent.critic, obs, h.actor_weights)
    agent = agent._replace(
        actor=actor,
        actor_opt=opt,
        actor_target=optax.incremental_update(actor, agent.actor_target, h.tau),
        critic_target=optax.incremental_update(agent.critic, agent.critic_target, h.tau),
    )
    return agent, {"actor_loss": loss}


TD3_FAMILY = Algorithm(td3_init, td3_explore, critic_step, actor_step,
                       lambda agent: jnp.float32(jnp.nan), td3_block_targets)


# ------------------------------------------------------------------ SAC
def sac_init(key, obs_size: int, action_size: int, cfg, grid=None) -> SACAgent:
    """Fresh networks, Adam states at cfg.lr (actor, critics and temperature),
    log_alpha = log(cfg.alpha), target entropy -|A|, beta."""
    ka, kc = jax.random.split(key)
    actor = networks.actor_init(ka, obs_size, action_size, cfg.hidden, stochastic=True)
    critic = networks.critic_init(kc, obs_size, action_size, cfg.hidden, cfg.n_critics)
    log_alpha = jnp.float32(math.log(cfg.alpha))
    hyper = SACHyper(
        gamma=jnp.float32(cfg.gamma),
        tau=jnp.float32(cfg.tau),
        policy_delay=jnp.int32(cfg.policy_delay),
        beta_lr=jnp.float32(cfg.beta_lr),
        beta_normalize=jnp.bool_(cfg.beta_step == "normalized"),
        target_entropy=jnp.float32(-action_size),
    )
    return SACAgent(
        actor=actor,
        critic=critic,
        critic_target=critic,
        actor_opt=opt_init(cfg, actor),
        critic_opt=opt_init(cfg, critic),
        log_alpha=log_alpha,
        alpha_opt=opt_init(cfg, log_alpha),
        beta=_beta_init(cfg),
        updates=jnp.int32(0),
        hyper=hyper,
    )


def sac_explore(agent: SACAgent, obs, key, noise_std=None):
    """a ~ pi(.|s) (no extra noise) and its entropy bonus -alpha log pi(a|s) [E]."""
    a, log_prob = sac.policy_sample(agent.actor, obs, key)
    return a, -jnp.exp(agent.log_alpha) * log_prob


def sac_critic_step(agent: SACAgent, batch: Transition, key) -> tuple[SACAgent, dict]:
    """One soft critic step: targets of eq. 4's mixing minus alpha log pi(a'|s'),
    a' ~ pi(.|s') from the current actor (first half of split(key)), q' from
    the target critics."""
    h = agent.hyper
    k_critic, _ = jax.random.split(key)
    next_a, next_log_prob = sac.policy_sample(agent.actor, batch.next_obs, k_critic)
    next_q = networks.critic_apply(agent.critic_target, batch.next_obs, next_a)
    discount = h.gamma * (1.0 - batch.terminal)
    target = sac.sac_critic_target(batch.reward, discount, next_q, next_log_prob,
                                   jnp.exp(agent.log_alpha), agent.beta.value)
    return _fit_critic(agent, batch, target)


def sac_actor_step(agent: SACAgent, obs, key) -> tuple[SACAgent, dict]:
    """One SAC actor step (alpha log pi - min_k Q_k, reparameterized with the
    second half of split(key)), one temperature step on the same samples'
    log pi, then Polyak target critics."""
    h = agent.hyper
    _, k_actor = jax.random.split(key)
    actor, opt, loss, log_prob = opt_step(sac.sac_actor_loss, agent.actor, agent.actor_opt,
                                           agent.critic, obs, jnp.exp(agent.log_alpha), k_actor)
    log_alpha, alpha_opt, _, _ = opt_step(
        lambda la: (sac.temperature_loss(la, log_prob, h.target_entropy), None),
        agent.log_alpha, agent.alpha_opt)
    agent = agent._replace(
        actor=actor,
        actor_opt=opt,
        log_alpha=log_alpha,
        alpha_opt=alpha_opt,
        critic_target=optax.incremental_update(agent.critic, agent.critic_target, h.tau),
    )
    return agent, {"actor_loss": loss}


SAC = Algorithm(sac_init, sac_explore, sac_critic_step, sac_actor_step,
                lambda agent: jnp.exp(agent.log_alpha))


# ------------------------------------------------------------------ discrete (issue 13)
class DQNHyper(NamedTuple):
    gamma: jax.Array  # []
    tau: jax.Array  # [], Polyak rate (target_update=polyak)
    policy_delay: jax.Array  # [], int32: 1 (a "actor step" is the target update)
    beta_lr: jax.Array  # []
    beta_normalize: jax.Array  # [], bool
    double: jax.Array  # [], bool: a* from the online nets' mean (ddqn, cdqn, bdqn)
    huber: jax.Array  # [], bool: Huber TD loss (else squared error)
    hard: jax.Array  # [], bool: hard target copies (else Polyak)
    target_every: jax.Array  # [], int32: gradient steps between hard copies
    eps_start: jax.Array  # []
    eps_end: jax.Array  # []
    eps_decay: jax.Array  # [], env steps of the linear decay
    step0: jax.Array  # [], int32: env steps per seed before learning starts
    train_frequency: jax.Array  # [], int32: env steps per gradient step after step0


class DQNAgent(NamedTuple):
    """What `update_step` advances for dqn / ddqn / cdqn / bdqn: K Q nets
    (`critic`, a networks.QEnsemble) and their targets; the policy is greedy in
    the nets' mean (`actor`, for evaluation)."""

    critic: networks.QEnsemble  # [K, ...]
    critic_target: networks.QEnsemble
    critic_opt: Any
    beta: beta_lib.BetaState
    updates: jax.Array  # [], int32: gradient steps taken
    hyper: DQNHyper

    @property
    def actor(self) -> networks.QPolicy:
        return networks.QPolicy(self.critic.layers)


def dqn_init(key, obs_size: int, n_actions: int, cfg, grid=None) -> DQNAgent:
    """K fresh Q nets (targets = copies), cfg.optimizer at cfg.lr, beta; with
    cfg.conv, a conv torso over the env's `grid` (H, W, C) observations."""
    q = networks.q_init(key, obs_size, n_actions, cfg.hidden, cfg.n_critics,
                        grid=grid, conv=cfg.conv)
    hyper = DQNHyper(
        gamma=jnp.float32(cfg.gamma),
        tau=jnp.float32(cfg.tau),
        policy_delay=jnp.int32(1),
        beta_lr=jnp.float32(cfg.beta_lr),
        beta_normalize=jnp.bool_(cfg.beta_step == "normalized"),
        double=jnp.bool_(cfg.algo != "dqn"),
        huber=jnp.bool_(cfg.loss == "huber"),
        hard=jnp.bool_(cfg.target_update == "hard"),
        target_every=jnp.int32(cfg.target_every),
        eps_start=jnp.float32(cfg.eps_start),
        eps_end=jnp.float32(cfg.eps_end),
        eps_decay=jnp.float32(cfg.eps_decay_steps),
        step0=jnp.int32(cfg.warmup_iters * cfg.transitions_per_iter),
        train_frequency=jnp.int32(cfg.train_frequency),
    )
    return DQNAgent(q, q, opt_init(cfg, q), _beta_init(cfg), jnp.int32(0), hyper)


def dqn_explore(agent: DQNAgent, obs, key, noise_std=None):
    """Epsilon-greedy one-hot actions [E, A]; epsilon decays linearly with the
    env step, read as step0 + updates * train_frequency (one gradient step per
    train_frequency env steps). A round of gradient steps runs every
    train_frequency-th iteration, so between rounds this leads the true env step by
    at most (train_frequency - 1) iterations' transitions (CleanRL's protocol: 9
    steps of a 250k-step decay); it is exact on each round's own iteration."""
    h = agent.hyper
    eps = dqn.epsilon(h.step0 + agent.updates * h.train_frequency, h.eps_start, h.eps_end,
                      h.eps_decay)
    return dqn.epsilon_greedy(agent.critic, obs, key, eps), None


def dqn_critic_step(agent: DQNAgent, batch: Transition, key=None) -> tuple[DQNAgent, dict]:
    """One optimizer step of the Q nets towards dqn.discrete_target (target nets at
    s', a* by the algo's rule, BCDQ mix with agent.beta)."""
    h = agent.hyper
    next_online = networks.q_values(agent.critic, batch.next_obs)
    next_target = networks.q_values(agent.critic_target, batch.next_obs)
    discount = h.gamma * (1.0 - batch.terminal)
    target = dqn.discrete_target(batch.reward, discount, next_online, next_target,
                                 agent.beta.value, h.double)
    critic, opt, loss, q = opt_step(dqn.q_loss, agent.critic, agent.critic_opt, target,
                                     batch.obs, batch.action, h.huber)
    agent = agent._replace(critic=critic, critic_opt=opt, updates=agent.updates + 1)
    return agent, {"critic_loss": loss, "q_mean": jnp.mean(q)}


def dqn_target_step(agent: DQNAgent, obs=None, key=None) -> tuple[DQNAgent, dict]:
    """The family's "actor step": the target update only, a hard copy every
    target_every gradient steps or a Polyak step of rate tau."""
    h = agent.hyper
    due = agent.updates % h.target_every == 0
    polyak = optax.incremental_update(agent.critic, agent.critic_target, h.tau)
    hard = jax.tree_util.tree_map(lambda o, t: jnp.where(due, o, t), agent.critic,
                                  agent.critic_target)
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(h.hard, a, b), hard, polyak)
    return agent._replace(critic_target=new), {"actor_loss": jnp.float32(0.0)}


DQN_FAMILY = Algorithm(dqn_init, dqn_explore, dqn_critic_step, dqn_target_step,
                       lambda agent: jnp.float32(jnp.nan))


# ------------------------------------------------------------------ choice
def algorithm(cfg) -> Algorithm:
    """The algorithm family of `cfg.algo` (ConfigError for a name of none)."""
    if cfg.algo not in config.ALGOS:
        raise config.ConfigError(f"algo={cfg.algo!r}: unknown; allowed: "
                                 f"{', '.join(config.ALGOS)}")
    if cfg.algo in config.DISCRETE_ALGOS:
        return DQN_FAMILY
    return SAC if cfg.algo == "sac" else TD3_FAMILY


def algorithm_of(agent) -> Algorithm:
    """The algorithm family of an agent (its type: static under jit / vmap)."""
    if isinstance(agent, DQNAgent):
        return DQN_FAMILY
    return SAC if isinstance(agent, SACAgent) else TD3_FAMILY


def init_agent(key, obs_size: int, action_size: int, cfg, grid=None):
    """A fresh agent of cfg's algorithm for one seed (`grid`: the env's (H, W, C)
    observation shape, for cfg.conv). ConfigError for a cfg that is not a
    resolved one's (config.validate: e.g. a Config(...) not built by resolve)."""
    config.validate(cfg)
    return algorithm(cfg).init(key, obs_size, action_size, cfg, grid)


def io_sizes(agent) -> tuple[int, int]:
    """(obs size, action size) that the agent's networks take: the actor's input
    and the critics' (obs ++ action) input; for Q nets, their input (a conv
    torso's square H x H x C grid) and their outputs (one per action)."""
    if isinstance(agent.critic, networks.QEnsemble):
        layers = agent.critic.layers
        if "conv_w" in layers[0]:  # (H - 2)^2 F inputs of the first dense layer
            c, f = layers[0]["conv_w"].shape[-2:]
            side = math.isqrt(layers[1]["w"].shape[-2] // f) + 2
            return side * side * c, layers[-1]["w"].shape[-1]
        return layers[0]["w"].shape[-2], layers[-1]["w"].shape[-1]
    actor = agent.actor.layers if networks.is_stochastic(agent.actor) else agent.actor
    obs = actor[0]["w"].shape[-2]
    return obs, agent.critic[0]["w"].shape[-2] - obs


def _check_batch(fn: str, agent, batch: Transition, lead: str) -> None:
    """ValueError naming the field unless batch has leading axes `lead` ("B", or
    "DB" for a block) and the widths the agent's networks take."""
    obs, act = io_sizes(agent)
    nets = "the agent's networks"
    check_shapes(fn, {"O": (obs, nets), "A": (act, nets)},
                 **{f"batch.{name}": (getattr(batch, name), lead + extra) for name, extra in
                    (("obs", "O"), ("action", "A"), ("reward", ""), ("next_obs", "O"),
                     ("terminal", ""))})


def update_step(agent, batch: Transition, key) -> tuple[Any, dict]:
    """One gradient step on a batch [B]: a critic step and, every
    `policy_delay`-th call, an actor + target step (lax.cond); the steps of the
    agent's algorithm (SAC's policy_delay is 1: an actor step on every call)."""
    _check_batch("update_step", agent, batch, "B")
    algo = algorithm_of(agent)
    agent, metrics = algo.critic_step(agent, batch, key)
    do_actor = agent.updates % agent.hyper.policy_delay == 0

    def with_actor(a):
        return algo.actor_step(a, batch.obs, key)

    def without(a):
        return a, {"actor_loss": jnp.float32(0.0)}

    agent, actor_metrics = jax.lax.cond(do_actor, with_actor, without, agent)
    return agent, {**metrics, **actor_metrics}


def update_block(agent, batches: Transition, key, algo: Algorithm | None = None):
    """`d` critic steps then one actor + target step, d = batches' leading axis
    (the policy delay as loop structure: no per-seed cond that runs both sides).
    Equal to `d` calls of `update_step` with keys fold_in(key, i). `algo`: the
    trainer's record (default: the agent's, `algorithm_of`)."""
    _check_batch("update_block", agent, batches, "DB")
    algo = algo or algorithm_of(agent)
    d = batches.reward.shape[0]
    keys = [jax.random.fold_in(key, i) for i in range(d)]
    targets = (algo.block_targets(agent, batches, jnp.stack(keys))
               if algo.block_targets is not None and d > 1 else None)
    metrics = []
    for i, k in enumerate(keys):
        batch = jax.tree_util.tree_map(lambda x: x[i], batches)
        if targets is None:
            agent, m = algo.critic_step(agent, batch, k)
        else:
            agent, m = _fit_critic(agent, batch, targets[i])
        metrics.append(m)
    agent, am = algo.actor_step(agent, batch.obs, k)
    mean = jax.tree_util.tree_map(lambda *x: jnp.mean(jnp.stack(x)), *metrics)
    return agent, {**mean, **am}
