"""Discrete-action targets and losses (issue 13): BCDQ for Q-learning.

One target function covers the four discrete algorithms (update.py's DQN
family), as settings:

    a*_k  = argmax_a Q'_k(s', a)                     dqn   (double = False)
    a*    = argmax_a mean_j Q_j(s', a)  (online)     ddqn, cdqn, bdqn (double = True)
    q'_k  = Q'_k(s', a*)                             target nets at a*
    y_k   = r + discount (beta q'_k + (1 - beta) min_j q'_j)     eq. 4 (losses.bcdq_target)

With one net (dqn, ddqn) the min is the net itself, so beta plays no role;
with two, beta = 0 is clipped double DQN (cdqn) and a learned beta (eq. 5,
beta.py) is bdqn. Pure functions of arrays; no optimizer or env code here.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from jbtd3 import losses, networks
from jbtd3.types import check_shapes


def greedy_next_action(next_q_online, next_q_target, double):
    """a* [K, B] (int32): per net argmax of its own target Q (double False,
    DQN's max) or, for every net, argmax of the mean of the online nets (double
    True). next_q_online, next_q_target [K, B, A]; double: [] bool."""
    check_shapes("greedy_next_action", next_q_online=(next_q_online, "KBA"),
                 next_q_target=(next_q_target, "KBA"))
    own = jnp.argmax(next_q_target, axis=-1)  # [K, B]
    online = jnp.argmax(jnp.mean(next_q_online, axis=0), axis=-1)  # [B]
    return jnp.where(double, jnp.broadcast_to(online[None], own.shape), own)


def discrete_target(reward, discount, next_q_online, next_q_target, beta, double):
    """y [K, B] of the discrete family (module docstring).

    reward [B], discount [B] (= gamma (1 - terminal)), next_q_online /
    next_q_target [K, B, A] (online / target nets at s'), beta [], double []
    bool. With double False each net's q'_k is max_a Q'_k(s', a)."""
    check_shapes("discrete_target", reward=(reward, "B"), discount=(discount, "B"),
                 next_q_target=(next_q_target, "KBA"), beta=(beta, ""))
    a_star = greedy_next_action(next_q_online, next_q_target, double)
    q_next = jnp.take_along_axis(next_q_target, a_star[..., None], axis=-1)[..., 0]
    return losses.bcdq_target(reward, discount, q_next, beta)


def q_loss(q_params: networks.QEnsemble, target, obs, action, huber):
    """Sum over nets of the batch mean of the Huber (delta 1; huber True) or
    squared TD error at the taken action (argmax of `action`). target [K, B]
    held constant. Returns (loss, q [K, B])."""
    q = networks.critic_apply(q_params, obs, action)
    err = q - jax.lax.stop_gradient(target)
    per = jnp.where(huber, optax.huber_loss(err, delta=1.0), err**2)
    return jnp.sum(jnp.mean(per, axis=1)), q


def epsilon(step, eps_start, eps_end, decay_steps):
    """Linear decay from eps_start at env step 0 to eps_end at decay_steps, then
    flat."""
    frac = jnp.clip(step / jnp.maximum(decay_steps, 1), 0.0, 1.0)
    return eps_start + frac * (eps_end - eps_start)


def epsilon_greedy(q_params, obs, key, eps):
    """One-hot actions [E, A]: greedy (mean of the nets) with probability 1 - eps,
    else uniform over the A actions. obs [E, O]."""
    check_shapes("epsilon_greedy", obs=(obs, "EO"))
    greedy = networks.greedy_action(q_params, obs)
    n, a = greedy.shape
    k_coin, k_act = jax.random.split(key)
    rand = jax.nn.one_hot(jax.random.randint(k_act, (n,), 0, a), a, dtype=greedy.dtype)
    coin = jax.random.uniform(k_coin, (n,)) < eps
    return jnp.where(coin[:, None], rand, greedy)
