"""Gradient steps: critic (BCDQ), actor + targets, and the pure `update_step`.

All hyperparameters live in `AgentState.hyper` and the learning rates in the
optimizer states (optax.inject_hyperparams), so `update_step(agent, batch, key)`
needs no config and jits / vmaps as it is. A SAC agent (its actor a
`networks.GaussianActor`, a static property of the pytree) takes the SAC steps
instead: soft critic targets with a' ~ pi(.|s'), and an actor step that also
updates the temperature and the target critics (there is no target actor).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import optax

from jbtd3 import losses, networks, sac
from jbtd3.types import AgentState, Hyper, Transition


def _adam(lr):
    return optax.inject_hyperparams(optax.adam)(learning_rate=lr)


# The update reads the learning rate from the optimizer state, so one transform
# object serves every lr.
_OPT = _adam(0.0)


def init_agent(key, obs_size: int, action_size: int, cfg) -> AgentState:
    """Fresh networks (targets = copies), Adam states, beta and the temperature
    (used by SAC only: log_alpha = log(cfg.alpha), Adam at cfg.lr) for one seed."""
    ka, kc = jax.random.split(key)
    stochastic = cfg.algo == "sac"
    actor = networks.actor_init(ka, obs_size, action_size, cfg.hidden, stochastic)
    critic = networks.critic_init(kc, obs_size, action_size, cfg.hidden, cfg.n_critics)
    k = cfg.n_critics
    weights = [1.0] + [0.0] * (k - 1) if cfg.actor_q == "first" else [1.0 / k] * k
    hyper = Hyper(
        gamma=jnp.float32(cfg.gamma),
        tau=jnp.float32(cfg.tau),
        policy_noise=jnp.float32(cfg.policy_noise),
        noise_clip=jnp.float32(cfg.noise_clip),
        policy_delay=jnp.int32(cfg.policy_delay),
        beta_lr=jnp.float32(cfg.beta_lr),
        beta_normalize=jnp.bool_(cfg.beta_step == "normalized"),
        actor_weights=jnp.asarray(weights, jnp.float32),
        target_entropy=jnp.float32(-action_size),
    )
    log_alpha = jnp.float32(math.log(cfg.alpha))
    return AgentState(
        actor=actor,
        critic=critic,
        actor_target=() if stochastic else actor,
        critic_target=critic,
        actor_opt=_adam(cfg.lr).init(actor),
        critic_opt=_adam(cfg.lr).init(critic),
        log_alpha=log_alpha,
        alpha_opt=_adam(cfg.lr).init(log_alpha),
        beta=jnp.float32(cfg.beta),
        beta_scale=jnp.float32(0.0),
        updates=jnp.int32(0),
        hyper=hyper,
    )


def critic_step(agent: AgentState, batch: Transition, key) -> tuple[AgentState, dict]:
    """One BCDQ critic gradient step (eq. 4 targets from the target networks)."""
    h = agent.hyper
    next_a = losses.smoothed_target_action(
        agent.actor_target, batch.next_obs, key, h.policy_noise, h.noise_clip
    )
    next_q = networks.critic_apply(agent.critic_target, batch.next_obs, next_a)
    discount = h.gamma * (1.0 - batch.terminal)
    target = losses.bcdq_target(batch.reward, discount, next_q, agent.beta)
    return _fit_critic(agent, batch, target)


def _fit_critic(agent: AgentState, batch: Transition, target) -> tuple[AgentState, dict]:
    """One Adam step of the critics towards target [K, B]."""
    (loss, q), grads = jax.value_and_grad(losses.critic_loss, has_aux=True)(
        agent.critic, target, batch
    )
    upd, opt = _OPT.update(grads, agent.critic_opt, agent.critic)
    agent = agent._replace(
        critic=optax.apply_updates(agent.critic, upd),
        critic_opt=opt,
        updates=agent.updates + 1,
    )
    return agent, {"critic_loss": loss, "q_mean": jnp.mean(q)}


def actor_step(agent: AgentState, obs) -> tuple[AgentState, dict]:
    """One actor step on the critics' weighted mean, then Polyak target updates."""
    h = agent.hyper
    (loss, _), grads = jax.value_and_grad(losses.actor_loss, has_aux=True)(
        agent.actor, agent.critic, obs, h.actor_weights
    )
    upd, opt = _OPT.update(grads, agent.actor_opt, agent.actor)
    actor = optax.apply_updates(agent.actor, upd)
    agent = agent._replace(
        actor=actor,
        actor_opt=opt,
        actor_target=optax.incremental_update(actor, agent.actor_target, h.tau),
        critic_target=optax.incremental_update(agent.critic, agent.critic_target, h.tau),
    )
    return agent, {"actor_loss": loss}


def sac_critic_step(agent: AgentState, batch: Transition, key) -> tuple[AgentState, dict]:
    """One soft critic step: targets of eq. 4's mixing minus alpha log pi(a'|s'),
    a' ~ pi(.|s') from the current actor, q' from the target critics."""
    h = agent.hyper
    next_a, next_log_prob = sac.policy_sample(agent.actor, batch.next_obs, key)
    next_q = networks.critic_apply(agent.critic_target, batch.next_obs, next_a)
    discount = h.gamma * (1.0 - batch.terminal)
    target = sac.sac_critic_target(
        batch.reward, discount, next_q, next_log_prob, jnp.exp(agent.log_alpha), agent.beta
    )
    return _fit_critic(agent, batch, target)


def sac_actor_step(agent: AgentState, obs, key) -> tuple[AgentState, dict]:
    """One SAC actor step (alpha log pi - min_k Q_k, reparameterized), one
    temperature step on the same samples' log pi, then Polyak target critics."""
    h = agent.hyper
    (loss, log_prob), grads = jax.value_and_grad(sac.sac_actor_loss, has_aux=True)(
        agent.actor, agent.critic, obs, jnp.exp(agent.log_alpha), key
    )
    upd, opt = _OPT.update(grads, agent.actor_opt, agent.actor)
    alpha_grad = jax.grad(sac.temperature_loss)(agent.log_alpha, log_prob, h.target_entropy)
    alpha_upd, alpha_opt = _OPT.update(alpha_grad, agent.alpha_opt, agent.log_alpha)
    agent = agent._replace(
        actor=optax.apply_updates(agent.actor, upd),
        actor_opt=opt,
        log_alpha=optax.apply_updates(agent.log_alpha, alpha_upd),
        alpha_opt=alpha_opt,
        critic_target=optax.incremental_update(agent.critic, agent.critic_target, h.tau),
    )
    return agent, {"actor_loss": loss}


def _steps(agent: AgentState, key):
    """(critic step, its key, actor step of (agent, obs)) for the agent's algorithm;
    a SAC agent splits the key between its critic and actor steps."""
    if networks.is_stochastic(agent.actor):
        k_critic, k_actor = jax.random.split(key)
        return sac_critic_step, k_critic, lambda a, obs: sac_actor_step(a, obs, k_actor)
    return critic_step, key, actor_step


def update_step(agent: AgentState, batch: Transition, key) -> tuple[AgentState, dict]:
    """One gradient step on a batch [B]: a critic step, and every
    `policy_delay`-th call an actor + target step (lax.cond); SAC's steps for a
    SAC agent (its policy_delay is 1)."""
    critic, k_critic, actor = _steps(agent, key)
    agent, metrics = critic(agent, batch, k_critic)
    do_actor = agent.updates % agent.hyper.policy_delay == 0

    def with_actor(a):
        return actor(a, batch.obs)

    def without(a):
        return a, {"actor_loss": jnp.float32(0.0)}

    agent, actor_metrics = jax.lax.cond(do_actor, with_actor, without, agent)
    return agent, {**metrics, **actor_metrics}


def update_block(agent: AgentState, batches: Transition, key) -> tuple[AgentState, dict]:
    """`d` critic steps then one actor + target step, d = batches' leading axis
    (the policy delay as loop structure: no per-seed cond that runs both sides).
    Equal to `d` calls of `update_step` with the same keys."""
    d = batches.reward.shape[0]
    metrics = []
    for i in range(d):
        batch = jax.tree_util.tree_map(lambda x: x[i], batches)
        critic, k_critic, actor = _steps(agent, jax.random.fold_in(key, i))
        agent, m = critic(agent, batch, k_critic)
        metrics.append(m)
    agent, am = actor(agent, batch.obs)
    mean = jax.tree_util.tree_map(lambda *x: jnp.mean(jnp.stack(x)), *metrics)
    return agent, {**mean, **am}
