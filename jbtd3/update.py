"""Gradient steps: critic (BCDQ), actor + targets, and the pure `update_step`.

All hyperparameters live in `AgentState.hyper` and the learning rates in the
optimizer states (optax.inject_hyperparams), so `update_step(agent, batch, key)`
needs no config and jits / vmaps as it is.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from jbtd3 import losses, networks
from jbtd3.types import AgentState, Hyper, Transition


def _adam(lr):
    return optax.inject_hyperparams(optax.adam)(learning_rate=lr)


# The update reads the learning rate from the optimizer state, so one transform
# object serves every lr.
_OPT = _adam(0.0)


def init_agent(key, obs_size: int, action_size: int, cfg) -> AgentState:
    """Fresh networks (targets = copies), Adam states and beta for one seed."""
    ka, kc = jax.random.split(key)
    actor = networks.actor_init(ka, obs_size, action_size, cfg.hidden)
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
    )
    return AgentState(
        actor=actor,
        critic=critic,
        actor_target=actor,
        critic_target=critic,
        actor_opt=_adam(cfg.lr).init(actor),
        critic_opt=_adam(cfg.lr).init(critic),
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


def update_step(agent: AgentState, batch: Transition, key) -> tuple[AgentState, dict]:
    """One gradient step on a batch [B]: a critic step, and every
    `policy_delay`-th call an actor + target step (lax.cond)."""
    agent, metrics = critic_step(agent, batch, key)
    do_actor = agent.updates % agent.hyper.policy_delay == 0

    def with_actor(a):
        return actor_step(a, batch.obs)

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
        agent, m = critic_step(agent, batch, jax.random.fold_in(key, i))
        metrics.append(m)
    agent, am = actor_step(agent, batch.obs)
    mean = jax.tree_util.tree_map(lambda *x: jnp.mean(jnp.stack(x)), *metrics)
    return agent, {**mean, **am}
