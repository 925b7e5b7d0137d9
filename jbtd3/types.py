"""Carried state and data: NamedTuples of arrays only (shapes per seed)."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax

Params = Any  # a pytree of arrays


class Transition(NamedTuple):
    """One step of experience; leading dims are whatever the caller batches."""

    obs: jax.Array  # [..., O]
    action: jax.Array  # [..., A]
    reward: jax.Array  # [...]
    next_obs: jax.Array  # [..., O], the true s' (before any reset)
    terminal: jax.Array  # [...], 1.0 only on true termination (no bootstrap)
    done: jax.Array  # [...], 1.0 when the episode ended (termination or time limit)
    # The simulator state behind `obs` (Env.sim_state, e.g. qpos ++ qvel), kept
    # only with store_sim_state=true for the bias probe; None (no leaf) otherwise.
    sim: Any = None  # [..., S]


class Hyper(NamedTuple):
    """Hyperparameters as array leaves, so they can be vmapped over (e.g. beta lr)."""

    gamma: jax.Array  # []
    tau: jax.Array  # []
    policy_noise: jax.Array  # []
    noise_clip: jax.Array  # []
    policy_delay: jax.Array  # [], int32; only used by the standalone update_step
    beta_lr: jax.Array  # []
    beta_normalize: jax.Array  # [], bool: divide g by a running mean of |g|
    actor_weights: jax.Array  # [K], weights of each critic in the actor objective
    target_entropy: jax.Array  # [], SAC's temperature target (-A); unused otherwise


class AgentState(NamedTuple):
    """Networks, targets, optimizers, beta and SAC's temperature: what
    `update_step` advances. One type for every algorithm: a SAC agent has a
    `networks.GaussianActor` and no target actor (`actor_target = ()`); a
    TD3-family agent carries an unused log_alpha and its (scalar) Adam state."""

    actor: Params  # a GaussianActor for SAC (a static flag in the pytree structure)
    critic: Params  # leaves with a leading [K] ensemble axis
    actor_target: Params  # () for SAC
    critic_target: Params
    actor_opt: Any
    critic_opt: Any
    log_alpha: jax.Array  # [], SAC temperature alpha = exp(log_alpha)
    alpha_opt: Any  # Adam state of log_alpha
    beta: jax.Array  # [], in [0, 1]
    beta_scale: jax.Array  # [], running mean of |g| (normalized step); 0 = unset
    updates: jax.Array  # [], int32: critic gradient steps taken
    hyper: Hyper


class ReplayState(NamedTuple):
    """Time-major ring buffer: row r holds the num_envs transitions of one step."""

    data: Transition  # leaves [R, E, ...]
    rows: jax.Array  # [], int32: rows ever added (write position = rows % R)


class EnvCarry(NamedTuple):
    """Vectorized env state for one seed."""

    state: Any  # the env's own state pytree, leaves [E, ...]
    obs: jax.Array  # [E, O]
    t: jax.Array  # [E], int32: steps into the current episode
    ep_return: jax.Array  # [E], undiscounted return so far


class EvalSlots(NamedTuple):
    """K evaluations in flight, each N episodes of a frozen policy snapshot,
    stepped in the same batched env call as the training envs."""

    actor: Params  # leaves [K, ...]: the policy being evaluated in each slot
    state: Any  # env state leaves [K, N, ...]
    obs: jax.Array  # [K, N, O]
    t: jax.Array  # [K], int32: steps taken in the slot's episodes
    alive: jax.Array  # [K, N], bool: not yet terminated
    total: jax.Array  # [K, N]: undiscounted return so far


class TrainState(NamedTuple):
    """Everything that changes during a run, for one seed."""

    agent: AgentState
    buffer: ReplayState
    env: EnvCarry
    eval: EvalSlots
    last_beta_row: jax.Array  # [], int32: buffer rows at the last beta update
    beta_updates: jax.Array  # [], int32
    key: jax.Array


class ChunkMetrics(NamedTuple):
    """Per-chunk means (per seed)."""

    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array  # mean online Q on the training batches
    beta: jax.Array  # beta at the end of the chunk
    beta_g: jax.Array  # last beta gradient g = mean(Q - R)
    alpha: jax.Array  # SAC temperature at the end of the chunk (NaN for other algos)
    beta_updates: jax.Array
    episodes: jax.Array  # training episodes finished in the chunk
    train_return: jax.Array  # mean undiscounted return of those episodes
    finite: jax.Array  # bool: losses and Q stayed finite
