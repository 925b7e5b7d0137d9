"""Deterministic policy evaluation: episodes rolled out in parallel in one scan."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jbtd3 import networks
from jbtd3.envs import Env, sound
from jbtd3.types import Params


class EvalSlots(NamedTuple):
    """K evaluations in flight, each N episodes of a frozen policy snapshot,
    stepped in the same batched env call as the training envs."""

    actor: Params  # leaves [K, ...]: the policy being evaluated in each slot
    state: Any  # env state leaves [K, N, ...]
    obs: jax.Array  # [K, N, O]
    t: jax.Array  # [K], int32: steps taken in the slot's episodes
    alive: jax.Array  # [K, N], bool: not yet terminated
    total: jax.Array  # [K, N]: undiscounted return so far


def evaluate(env: Env, actor, key, n_episodes: int, episode_length: int,
             bound: float = 0.0) -> jax.Array:
    """Undiscounted returns [n_episodes] of the deterministic policy pi(s).

    Every episode runs for at most `episode_length` steps; rewards after an
    episode's termination are masked out (the env keeps stepping, unused). A step
    into a non-finite observation (or, with `bound` > 0, an observation or reward
    entry beyond +-bound) makes the episode's return NaN (`diverged`).
    """
    state, obs = fresh_starts(env, key, n_episodes)

    def body(carry, _):
        state, obs, alive, total = carry
        action = networks.actor_apply(actor, obs)
        state, obs, reward, terminated = jax.vmap(env.step)(state, action)
        total = total + jnp.where(alive, diverged(reward, obs, bound), 0.0)
        alive = alive & (terminated == 0)
        return (state, obs, alive, total), None

    init = (state, obs, jnp.ones((n_episodes,), bool), jnp.zeros((n_episodes,)))
    (_, _, _, total), _ = jax.lax.scan(body, init, None, length=episode_length)
    return total


def diverged(reward, obs, bound: float = 0.0):
    """The reward, NaN where it or the observation it came with ([..., O]) is not
    finite (`envs.sound`): a diverged policy (NaN actions) makes the physics NaN,
    and an env whose termination test compares a NaN never ends, collecting a
    reward that does not depend on the state (inverted_pendulum's 1 per step, a
    perfect 1000). With `bound` > 0 also where an obs entry or the reward is beyond
    +-bound (a blown-up state's reward can be finite and huge: fault_bound)."""
    ok = sound(obs.reshape(obs.shape[: reward.ndim] + (-1,)), reward, bound)
    return jnp.where(ok, reward, jnp.nan)


# ------------------------------------------------------------------ overlapped
# An evaluation episode is up to `episode_length` sequential env steps: run
# apart from training, the paper's 201 evaluations of a 1M-step run would cost
# minutes of serial latency. Instead each evaluation lives in a slot whose envs
# are stepped in the training envs' batched call, one step per training step;
# its result is read `num_slots` chunks later. With the same key and policy it
# gives exactly `evaluate(...)`'s returns.
def slots_init(actor, num_slots: int, n_episodes: int, state, obs) -> EvalSlots:
    """num_slots idle slots of n_episodes envs (none alive). `state` and `obs` (one
    env's, e.g. a training env's first reset) only fill them: `slots_start` gives a
    slot's envs fresh starts before it evaluates, and idle envs count for nothing.
    (No reset of their own: one MJX reset less to compile in the init program.)"""
    fill = lambda x: jnp.broadcast_to(x, (num_slots, n_episodes) + x.shape)  # noqa: E731
    return EvalSlots(
        actor=jax.tree_util.tree_map(lambda x: jnp.stack([x] * num_slots), actor),
        state=jax.tree_util.tree_map(fill, state),
        obs=fill(obs),
        t=jnp.zeros((num_slots,), jnp.int32),
        alive=jnp.zeros((num_slots, n_episodes), bool),
        total=jnp.zeros((num_slots, n_episodes)),
    )


def fresh_starts(env: Env, key, n_episodes: int):
    """The fresh starts (env states, observations; leaves [n_episodes, ...]) of an
    evaluation from `key`: the resets `evaluate(.., key, ..)` begins with."""
    return jax.vmap(env.reset)(jax.random.split(key, n_episodes))


def slots_start(slots: EvalSlots, j, actor, starts) -> EvalSlots:
    """Start evaluating `actor` in slot j from `starts` (fresh_starts' output)."""
    state, obs = starts
    put = lambda store, x: store.at[j].set(x)  # noqa: E731
    return EvalSlots(
        actor=jax.tree_util.tree_map(put, slots.actor, actor),
        state=jax.tree_util.tree_map(put, slots.state, state),
        obs=slots.obs.at[j].set(obs),
        t=slots.t.at[j].set(0),
        alive=slots.alive.at[j].set(True),
        total=slots.total.at[j].set(0.0),
    )


def slots_actions(slots: EvalSlots) -> jax.Array:
    """Deterministic actions of every slot's policy: [K * N, A]."""
    a = jax.vmap(networks.actor_apply)(slots.actor, slots.obs)
    return a.reshape((-1,) + a.shape[2:])


def flat_states(slots: EvalSlots):
    # Explicit sizes: MJX states hold zero-size leaves, which reshape(-1) rejects.
    return jax.tree_util.tree_map(
        lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), slots.state
    )


def slots_absorb(slots: EvalSlots, stepped, episode_length: int,
                 bound: float = 0.0) -> EvalSlots:
    """Take one env step's results (leaves [K * N, ...]) into the slots (`bound`:
    as `evaluate`'s)."""
    k, n = slots.alive.shape
    state, obs, reward, terminated = jax.tree_util.tree_map(
        lambda x: x.reshape((k, n) + x.shape[1:]), stepped
    )
    counting = slots.alive & (slots.t < episode_length)[:, None]
    return EvalSlots(
        actor=slots.actor,
        state=state,
        obs=obs,
        t=slots.t + 1,
        alive=slots.alive & (terminated == 0),
        total=slots.total + jnp.where(counting, diverged(reward, obs, bound), 0.0),
    )
