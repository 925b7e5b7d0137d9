"""The value-bias probe of Fig. 1: critic estimates against true discounted returns.

Sample (s, a) pairs from the replay buffer (stored with their simulator state,
`store_sim_state=true`), rebuild each env state from it, take the stored action
(its stored reward counts for that step), then follow the current deterministic
policy and sum discounted rewards until the env terminates or `horizon` steps
pass. All pairs roll out in one vmapped
scan. The critics' estimates of the same pairs are reported both ways: the mean
of the critics (what BTD3's actor maximizes) and their min (TD3's convention).

Time limits are ignored on purpose: the critics bootstrap through truncation
(docs/algorithm.md 4.4), so they estimate the untruncated discounted return; `horizon`
only bounds the sum (gamma**horizon of the tail is left out).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jbtd3 import networks, replay
from jbtd3.envs import Env
from jbtd3.evaluate import diverged
from jbtd3.replay import ReplayState


class BiasProbe(NamedTuple):
    """Means over the probed pairs."""

    q_mean: jax.Array  # [], mean over pairs of the critics' mean estimate
    q_min: jax.Array  # [], ... of the min over critics
    true_return: jax.Array  # [], ... of the rolled-out discounted return
    pairs: jax.Array  # [], int32: pairs counted (0 when the buffer is empty)
    faulted: jax.Array  # [], int32: pairs left out, their rollout non-finite (the
    # simulator's fault: a finite policy's rollout that stepped into NaN physics)


def true_returns(env: Env, actor, sim, action, reward, terminal, gamma,
                 horizon: int, bound: float = 0.0) -> jax.Array:
    """Discounted return of taking `action` [N, A] in the states `sim` [N, S], then
    the deterministic policy `actor`, for at most `horizon` steps: [N].

    The first step's `reward` and `terminal` [N] are the stored ones: Brax's
    forward rewards read body positions, which after a training step lag q by one
    physics substep but are exact in a restored state, so re-computing that one
    reward would differ from the one the critics learned from. The next state is
    the restored state stepped (the dynamics read only q and qd). After an
    episode terminates its rewards are masked with `where`, so a fallen body's
    later (possibly non-finite) physics cannot leak into the sum. A live step into
    a non-finite observation (or, with `bound` > 0, an observation or reward entry
    beyond +-bound: `evaluate.diverged`) makes the return NaN."""
    if env.restore is None:
        raise ValueError(f"env {env.name!r} cannot rebuild a state (no restore)")
    state, _ = jax.vmap(env.restore)(sim)
    state, obs, _, _ = jax.vmap(env.step)(state, action)
    alive = terminal <= 0

    def step(carry, _):
        state, obs, ret, alive, disc = carry
        a = networks.actor_apply(actor, obs)
        state, obs, r, term = jax.vmap(env.step)(state, a)
        ret = ret + jnp.where(alive, disc * diverged(r, obs, bound), 0.0)
        return (state, obs, ret, alive & (term <= 0), disc * gamma), None

    # (the stored first step's s', stepped again, passes the same test)
    first = jnp.where(alive, diverged(reward.astype(jnp.float32), obs, bound), reward)
    init = (state, obs, first, alive, jnp.float32(gamma))
    (_, _, ret, _, _), _ = jax.lax.scan(step, init, None, length=horizon - 1)
    return ret


def probe(env: Env, agent, buffer: ReplayState, key, pairs: int, horizon: int,
          bound: float = 0.0) -> BiasProbe:
    """Fig. 1's measurement for one seed: `pairs` uniform draws from the buffer. A
    draw whose rollout turns non-finite (the simulator blew up while the episode
    was alive; with `bound` > 0, or stepped beyond +-bound: fault_bound) is left out
    of all three means and counted in `faulted`; if every draw is, the means are NaN."""
    if buffer.data.sim is None:
        raise ValueError("the bias probe needs store_sim_state=true")
    batch = replay.sample(buffer, key, pairs)
    q = networks.critic_apply(agent.critic, batch.obs, batch.action)  # [K, N]
    true = true_returns(env, agent.actor, batch.sim, batch.action, batch.reward,
                        batch.terminal, agent.hyper.gamma, horizon, bound)
    filled = buffer.rows > 0
    ok = jnp.isfinite(true)
    n = jnp.sum(ok)

    def mean(x):
        m = jnp.where(n > 0, jnp.sum(jnp.where(ok, x, 0.0)) / jnp.maximum(n, 1), jnp.nan)
        return jnp.where(filled, m, 0.0)

    return BiasProbe(
        q_mean=mean(q.mean(0)),
        q_min=mean(q.min(0)),
        true_return=mean(true),
        pairs=jnp.where(filled, n, 0).astype(jnp.int32),
        faulted=jnp.where(filled, pairs - n, 0).astype(jnp.int32),
    )
