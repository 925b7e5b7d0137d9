"""The beta controller: the paper's contribution, readable in one file.

"Dynamically Balanced Value Estimates for Actor-Critic Methods" replaces TD3's
clipped double-Q target by a balanced one (eq. 4, `losses.bcdq_target`):

    y_k = r + gamma * (beta * Q'_k(s', a') + (1 - beta) * min_j Q'_j(s', a')),

beta = 0 being TD3's pessimistic min and beta = 1 each critic's own target. beta
is learned from the observed bias of the critics (eq. 5): over the (s_t, a_t)
pairs of the episodes finished since the last update,

    g = mean_t (Q(s_t, a_t) - R_t),      beta <- clip(beta - lr * g, 0, 1),

with Q the mean of the online critics and R_t the observed discounted return to
the episode's end (no bootstrap; `beta_returns=bootstrap` adds, where a time
limit cut the episode, the discounted critics' value of its final state:
`truncation_values`; `beta_pairs=greedy` takes the pairs of extra envs that
follow the greedy policy, whose values the critics estimate). Over-estimation
(g > 0) lowers beta, moving the targets towards the min. The paper updates
"every time the sum over all time steps in the episodes since the last update
exceeds a fixed threshold" (the max episode length): here an update fires when the pairs of episodes
finished since the last update number at least `beta_update_every`, tested
every `beta_check_iters` iterations (train.py); the episodes found are cut
into updates in the order they ended, as the paper's rule fires, so that the
episodes of several envs per seed do not merge several updates into one (`beta_steps=per_threshold`,
`threshold_updates`). For BSAC (algo=sac, learned
beta) the critics estimate soft values, so R_t is the soft return (below).

A fixed beta (beta_lr = 0: TD3, DDPG, fixed-beta ablations) is never updated:
the trainer leaves the update out of the program when cfg.beta_lr is 0, and
where beta_lr is a traced leaf (a vmapped grid of settings) `beta_update`
keeps beta as it was, so a NaN g cannot leak into a fixed beta.

The controller's state is one record, `BetaState`, carried in the agent
(`agent.beta`): the critic target reads `agent.beta.value`, so
`update.update_step(agent, batch, key)` needs nothing else. Its step size and
step rule are array leaves of `agent.hyper` (beta_lr, beta_normalize) so that a
grid of beta settings is one vmapped program (experiments/grid.py).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jbtd3 import networks, replay, returns
from jbtd3.types import check_shapes


class BetaState(NamedTuple):
    """The beta controller of one seed."""

    value: jax.Array  # [], beta in [0, 1]: the mixing weight of eq. 4
    scale: jax.Array  # [], running mean of |g| (normalized step); 0 = unset
    last_row: jax.Array  # [], int32: buffer rows at the last update (at first:
    #                      the row where learning starts)
    updates: jax.Array  # [], int32: updates made


def init(beta0: float, start_row: int = 0) -> BetaState:
    """beta = beta0; the first update counts episodes ending at or after `start_row`."""
    return BetaState(jnp.float32(beta0), jnp.float32(0.0), jnp.int32(start_row), jnp.int32(0))


def beta_gradient(q_mean, ret, mask):
    """Eq. 5's gradient: g = mean over masked pairs of (Q(s_t, a_t) - R_t).

    q_mean: mean of the online critics; ret: observed discounted returns; mask:
    1 for the pairs of finished episodes. Returns (g, number of pairs).
    """
    axes = "WXYZ"[: jnp.ndim(q_mean)]  # any shape, the same for all three
    check_shapes("beta_gradient", q_mean=(q_mean, axes), ret=(ret, axes), mask=(mask, axes))
    q_mean, ret = jnp.asarray(q_mean), jnp.asarray(ret)  # (lists too, as elsewhere)
    mask = jnp.asarray(mask, jnp.float32)
    n = jnp.sum(mask)
    g = jnp.sum(mask * (q_mean - ret)) / jnp.maximum(n, 1.0)
    return g, n


def beta_update(beta, scale, g, lr, normalize, apply=True):
    """Eq. 5's step: beta <- clip(beta - lr * step, 0, 1), step = g (the paper's
    literal rule) or g / running mean |g| (normalized; docs/algorithm.md 4.2).

    Returns (beta, scale); unchanged where `apply` is false or lr is 0 (then
    even a NaN g leaves them as they were).
    """
    apply = apply & (lr > 0)
    new_scale = jnp.where(scale > 0, 0.9 * scale + 0.1 * jnp.abs(g), jnp.abs(g))
    step = jnp.where(normalize, g / jnp.maximum(new_scale, 1e-8), g)
    new_beta = jnp.clip(beta - lr * step, 0.0, 1.0)
    return jnp.where(apply, new_beta, beta), jnp.where(apply, new_scale, scale)


def soft_returns(reward, bonus, done, gamma):
    """BSAC's R_t: the observed soft return of the soft critic target
    y = r + gamma (mix(q') - alpha log pi(a'|s')), i.e.

        R_t = r_t + sum_{k>=1} gamma^k (r_{t+k} + b_{t+k}),   b = -alpha log pi(a|s),

    summed to the episode's end. It is the discounted return of r + b less the
    step's own bonus: R_t = D_t - b_t with D = discounted_returns(r + b).
    reward, bonus, done: [T] or [T, N], time first."""
    return returns.discounted_returns(reward + bonus, done, gamma) - bonus


def episode_ends(done):
    """[W, E] int32: for each pair of the window (done [W, E]), the window index of
    the row its episode ended on; W where the episode is still running."""
    w = done.shape[0]
    return returns.next_end(done, jnp.arange(w, dtype=jnp.int32), w)


def pair_mask(end, rows, last_row):
    """Eq. 5's pairs, [W, E] bool: those of the episodes that ended at or after row
    `last_row` (all their steps, also those before it). end [W, E]: `episode_ends`
    of the window's rows `rows` [W] (negative where nothing was written yet)."""
    w = rows.shape[0]
    end_row = rows[jnp.minimum(end, w - 1)]
    return (end < w) & (end_row >= last_row) & (rows >= 0)[:, None]


def maybe_update(agent, buffer: replay.ReplayState, cfg) -> tuple[BetaState, jax.Array]:
    """Eq. 5 over the pairs of the episodes finished since the last update, if
    they are at least `cfg.beta_update_every` pairs (else nothing changes): one
    step over all of them (`beta_steps=per_check`), or one per threshold's
    worth of episodes in the order they ended (`per_threshold`,
    `threshold_updates`).

    Pairs come from the last `cfg.beta_window_rows` rows of `buffer`, which hold
    every such pair (config.Config.beta_window_rows): the replay buffer, or with
    beta_pairs=greedy the greedy envs' ring (train.Probe). R_t is the
    observed discounted return to the episode's end (no bootstrap); the soft
    return where the buffer stores SAC's entropy bonus (`Transition.bonus`).
    Returns the agent's new BetaState and g (NaN where no update was made).
    """
    b, h = agent.beta, agent.hyper
    window, rows = replay.recent(buffer, cfg.beta_window_rows)  # leaves [W, E, ...]
    w, e = window.reward.shape

    def flat(x):
        return x.reshape((w * e,) + x.shape[2:])

    reward = window.reward
    if cfg.beta_returns == "bootstrap":
        reward = reward + h.gamma * truncation_values(agent, window, flat)
    if window.bonus is None:
        r_t = returns.discounted_returns(reward, window.done, h.gamma)
    else:
        r_t = soft_returns(reward, window.bonus, window.done, h.gamma)
    end = episode_ends(window.done)
    mask = pair_mask(end, rows, b.last_row)

    q = networks.critic_apply(agent.critic, flat(window.obs), flat(window.action))
    q_mean = jnp.mean(q, axis=0)
    if cfg.beta_steps == "per_check":
        g, n = beta_gradient(q_mean, flat(r_t), flat(mask))
        apply = (n >= cfg.beta_update_every) & (h.beta_lr > 0)
        value, scale = beta_update(b.value, b.scale, g, h.beta_lr, h.beta_normalize, apply)
        new = BetaState(value, scale, jnp.where(apply, buffer.rows, b.last_row),
                        b.updates + apply.astype(jnp.int32))
        return new, jnp.where(apply, g, jnp.nan)
    return threshold_updates(b, h, q_mean, flat(r_t), end, rows, flat(mask),
                             cfg.beta_update_every)


def threshold_updates(b: BetaState, hyper, q_mean, ret, end, rows, mask, threshold: int):
    """Eq. 5 as the paper schedules it, at any number of envs
    (`beta_steps=per_threshold`): an update each time the pairs of the episodes
    finished since the last one reach `threshold`, over exactly those episodes.

    The finished episodes are walked in the order they ended (by end row, then
    env): update j takes those after update j - 1's, up to the one where their
    pairs reach the threshold, and steps from the beta update j - 1 left. The
    check's last update also takes the other episodes that ended on its row;
    later episodes wait for a later check (last_row is set just past that row).
    A check finds up to (beta_check_every + episode length) x E / threshold
    updates' worth: about one for one env checked more often than its episodes
    end, many for many envs. All updates of one check use its critics.

    q_mean, ret [W E]: Q and R of the window's pairs (flattened as [W, E]); end
    [W, E]: `episode_ends`; rows [W]: the window's buffer rows; mask [W E]: the
    finished pairs since b.last_row. Returns (BetaState, g): g the mean of Q - R
    over the pairs used (NaN where no update was made)."""
    w, e = end.shape
    # each pair's episode as one index in end order: end row * E + env; w * E
    # (past every episode) for pairs eq. 5 does not read (yet)
    episode = (end * e + jnp.arange(e, dtype=jnp.int32)).reshape(-1)
    episode = jnp.where(mask, episode, w * e)
    # [W E]: pairs of the episodes up to each one (exact int32 counts)
    cum = jnp.cumsum(jax.ops.segment_sum(mask.astype(jnp.int32), episode, num_segments=w * e))
    total = cum[-1]

    def due(carry):
        return (hyper.beta_lr > 0) & (total - carry[2] >= threshold)

    def update(carry):
        j, last, base, value, scale = carry
        upto = jnp.searchsorted(cum, base + threshold, side="left").astype(jnp.int32)
        final = total - cum[upto] < threshold  # no update follows: take the whole row
        upto = jnp.where(final, (upto // e) * e + e - 1, upto)
        g, _ = beta_gradient(q_mean, ret, (episode > last) & (episode <= upto))
        value, scale = beta_update(value, scale, g, hyper.beta_lr, hyper.beta_normalize)
        return j + 1, upto, cum[upto], value, scale

    start = (jnp.int32(0), jnp.int32(-1), jnp.int32(0), b.value, b.scale)
    k, last, _, value, scale = jax.lax.while_loop(due, update, start)
    g, _ = beta_gradient(q_mean, ret, episode <= last)
    last_row = jnp.where(k > 0, rows[jnp.maximum(last, 0) // e] + 1, b.last_row)
    return BetaState(value, scale, last_row, b.updates + k), jnp.where(k > 0, g, jnp.nan)


def truncation_values(agent, window, flat):
    """[W, E]: where an episode was cut by the time limit (done, not terminal),
    the critics' mean value of its final state, V(s') = mean_k Q_k(s', pi(s'))
    (pi: the deterministic policy; the greedy one for Q nets); 0 elsewhere.
    With it R_t bootstraps at time limits as the critic targets do
    (cfg.beta_returns = bootstrap), instead of being cut there."""
    w, e = window.reward.shape
    nxt = flat(window.next_obs)
    v = jnp.mean(networks.critic_apply(agent.critic, nxt, networks.actor_apply(agent.actor, nxt)),
                 axis=0).reshape(w, e)
    cut = (window.done > 0) & (window.terminal <= 0)
    return jnp.where(cut, v, 0.0)
