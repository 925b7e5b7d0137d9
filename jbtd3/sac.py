"""SAC losses: tanh-Gaussian policy, soft (balanced) target, actor and temperature.

Pure functions of arrays in losses.py's style; no optimizer code here. The
policy is a = tanh(u), u ~ N(mean, std^2) per action dimension, with mean and
log_std from `networks.gaussian_apply`. The soft target reuses eq. 4's mixing
(`losses.bcdq_target`), so beta = 0 is SAC's clipped double Q and a learned
beta gives BSAC through the same beta update as BTD3.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jbtd3 import losses, networks
from jbtd3.types import Params

_LOG_2 = math.log(2.0)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def tanh_log_det(u):
    """log |d tanh(u) / du| = log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)),
    elementwise [...] -> [...]; finite for any u (1 - tanh^2 underflows at |u| ~ 9)."""
    return 2.0 * (_LOG_2 - u - jax.nn.softplus(-2.0 * u))


def _log_prob(u, z, log_std):
    """Sum over the last axis of log N(u; mean, std) - log |tanh'(u)|, given the
    standardized z = (u - mean) / std. [..., A] -> [...]."""
    normal = -0.5 * z**2 - log_std - _LOG_SQRT_2PI
    return jnp.sum(normal - tanh_log_det(u), axis=-1)


def tanh_gaussian_log_prob(u, mean, log_std):
    """log pi(a) of the action a = tanh(u) (change of variables), from the pre-tanh
    value u. u, mean, log_std [..., A] -> [...]."""
    return _log_prob(u, (u - mean) * jnp.exp(-log_std), log_std)


def tanh_gaussian_sample(mean, log_std, key):
    """Reparameterized sample a = tanh(mean + std * eps), eps ~ N(0, I).

    mean, log_std [..., A] -> (a [..., A], log pi(a) [...]); differentiable in
    mean and log_std.
    """
    eps = jax.random.normal(key, mean.shape)
    u = mean + jnp.exp(log_std) * eps
    return jnp.tanh(u), _log_prob(u, eps, log_std)


def policy_sample(actor: networks.GaussianActor, obs, key):
    """a ~ pi(.|s) and log pi(a|s): obs [B, O] -> (a [B, A], log_prob [B])."""
    mean, log_std = networks.gaussian_apply(actor, obs)
    return tanh_gaussian_sample(mean, log_std, key)


def sac_critic_target(reward, discount, next_q, next_log_prob, alpha, beta):
    """y_k = r + discount * (beta q'_k + (1 - beta) min_j q'_j - alpha log pi(a'|s')).

    reward, discount, next_log_prob [B]; next_q [K, B] the target critics at
    (s', a'), a' ~ pi(.|s'); alpha, beta []. Returns [K, B]. The entropy term is
    the same for every critic, so it commutes with eq. 4's min and mixing.
    """
    return losses.bcdq_target(reward, discount, next_q - alpha * next_log_prob[None], beta)


def sac_actor_loss(actor: Params, critic: Params, obs, alpha, key):
    """mean_b(alpha log pi(a|s) - min_k Q_k(s, a)), a ~ pi(.|s) reparameterized.

    obs [B, O]; alpha [] is a constant here. Returns (loss, log_prob [B]).
    """
    a, log_prob = policy_sample(actor, obs, key)
    q = networks.critic_apply(critic, obs, a)  # [K, B]
    return jnp.mean(alpha * log_prob - jnp.min(q, axis=0)), log_prob


def temperature_loss(log_alpha, log_prob, target_entropy):
    """-log_alpha * mean(log pi + target_entropy), log_prob [B] held fixed.

    Its gradient -mean(log pi + target) is negative when the policy's entropy
    -mean(log pi) is below the target, so a descent step raises alpha.
    """
    return -log_alpha * jnp.mean(jax.lax.stop_gradient(log_prob) + target_entropy)
