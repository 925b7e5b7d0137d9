"""BCDQ losses of the TD3 family: pure functions of arrays, (loss, aux) style.

Eq. numbers are those of "Dynamically Balanced Value Estimates for Actor-Critic
Methods"; the beta update (eq. 5) is in beta.py. No optimizer or env code here;
targets are stop-gradient'ed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jbtd3 import networks
from jbtd3.types import Params, Transition, check_shapes


def bcdq_target(reward, discount, next_q, beta):
    """Eq. 4: y_k = r + discount * (beta * q'_k + (1 - beta) * min_j q'_j).

    reward [B], discount [B] (= gamma * (1 - terminal)), next_q [K, B] the target
    critics at (s', a~), beta []. Returns [K, B]: one target per critic.
    beta 0 is TD3's clipped double Q; beta 1 gives each critic its own target.
    """
    check_shapes("bcdq_target", reward=(reward, "B"), discount=(discount, "B"),
                 next_q=(next_q, "KB"), beta=(beta, ""))
    reward, discount, next_q = (jnp.asarray(x) for x in (reward, discount, next_q))
    q_min = jnp.min(next_q, axis=0, keepdims=True)
    mixed = beta * next_q + (1.0 - beta) * q_min
    return reward[None] + discount[None] * mixed


def smoothed_target_action(actor_target: Params, next_obs, key, noise_std, noise_clip):
    """TD3 target policy smoothing: clip(pi'(s') + clip(N(0, std), -c, c), -1, 1)."""
    a = networks.actor_apply(actor_target, next_obs)
    eps = jnp.clip(noise_std * jax.random.normal(key, a.shape), -noise_clip, noise_clip)
    return jnp.clip(a + eps, -1.0, 1.0)


def critic_loss(critic: Params, target_q, batch: Transition):
    """Sum over critics of the mean squared TD error. target_q [K, B].

    Returns (loss, q [K, B]).
    """
    q = networks.critic_apply(critic, batch.obs, batch.action)
    loss = jnp.sum(jnp.mean((q - jax.lax.stop_gradient(target_q)) ** 2, axis=1))
    return loss, q


def actor_loss(actor: Params, critic: Params, obs, weights):
    """-mean_b sum_k w_k Q_k(s, pi(s)): w = [.5, .5] for BTD3 (mean of both
    critics), [1, 0] for TD3 (Q1), [1] for DDPG. Returns (loss, q_pi [K, B])."""
    q = networks.critic_apply(critic, obs, networks.actor_apply(actor, obs))
    return -jnp.mean(jnp.tensordot(weights, q, axes=1)), q
