"""Environments: one small protocol, a Brax/MJX adapter, tiny pure-JAX envs, and
the vectorized auto-reset step that keeps the true s' and draws fresh resets.

An `Env` is a pair of pure functions over a single (unbatched) env:
    reset(key) -> (state, obs [O])
    step(state, action [A]) -> (state, obs [O], reward [], terminated [])
    sim_state(state) -> sim [S]         the simulator state as one flat array
    restore(sim [S]) -> (state, obs [O]) rebuild a state from it (bias probe)
Time limits are not the env's business: `auto_reset` counts steps and marks
truncation separately from termination (truncation bootstraps, docs/algorithm.md 4.4).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import importlib.util
import operator
import os
import zlib
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jbtd3.types import Transition

BRAX_ENVS = (
    "hopper",
    "walker2d",
    "halfcheetah",
    "ant",
    "humanoid",
    "reacher",
    "inverted_pendulum",
    "inverted_double_pendulum",
)
# MJX solver settings: "fast" per env; "accurate" keeps Brax's defaults.
# hopper: iterations 1, ls 4 (6x faster on an H100); walker2d and halfcheetah need
# iterations 2, ls 8 (at 1/4: walker2d blew up in 9 of 512 envs of random actions on
# the CPU, halfcheetah gave NaN with 4096 envs); ant/humanoid: Brax already uses
# Newton with 1 iteration, 4 line-search steps. Checks: docs/algorithm.md 5.
FAST_PHYSICS = {
    "hopper": {"opt.iterations": 1, "opt.ls_iterations": 4},
    "walker2d": {"opt.iterations": 2, "opt.ls_iterations": 8},
    "halfcheetah": {"opt.iterations": 2, "opt.ls_iterations": 8},
}


class EnvCarry(NamedTuple):
    """Vectorized env state for one seed."""

    state: Any  # the env's own state pytree, leaves [E, ...]
    obs: jax.Array  # [E, O]
    t: jax.Array  # [E], int32: steps into the current episode
    ep_return: jax.Array  # [E], undiscounted return so far
    # (state, obs) with leaves [P, ...]: reset states drawn once (cfg.reset_pool),
    # from which finished episodes restart; None: a fresh env.reset each time.
    pool: Any = None


class Env(NamedTuple):
    name: str
    obs_size: int
    action_size: int
    reset: Callable[[jax.Array], tuple[Any, jax.Array]]
    step: Callable[[Any, jax.Array], tuple[Any, jax.Array, jax.Array, jax.Array]]
    sim_state: Callable[[Any], jax.Array] | None = None  # None: no bias probe
    restore: Callable[[jax.Array], tuple[Any, jax.Array]] | None = None
    # Discrete envs take a vector of `action_size` scores and play its argmax
    # (gymnax_env); action_size is then the number of actions.
    discrete: bool = False
    # (H, W, C) where the flat obs [H*W*C] is an image (MinAtar), for a conv torso.
    grid: tuple[int, int, int] | None = None
    # MJX's constraint solver as set (physics preset), as (name, value) pairs of
    # iterations and ls_iterations (a tuple: an Env is hashable, a cache key)
    solver: tuple[tuple[str, int], ...] | None = None
    # The state carries a PRNG key that step splits (gymnax): restarts from a reset
    # pool would replay one random stream, so reset_pool is refused.
    keyed: bool = False
    # The Brax env adapted (from_brax): jbtd3.render draws its System (MuJoCo model)
    brax: Any = None


def make_env(name: str, physics: str = "fast") -> Env:
    """The env `name`: a built-in one at the physics preset, or the user's own
    (`module:factory`, custom_env; its own physics settings are kept)."""
    if is_custom(name):
        return custom_env(name)
    if name in TOY_ENVS:
        return TOY_ENVS[name]()
    if name in BRAX_ENVS:
        return brax_env(name, physics)
    if name in GYMNAX_ENVS:
        return gymnax_env(name)
    raise ValueError(f"env={name!r}: unknown; allowed: "
                     f"{', '.join((*BRAX_ENVS, *TOY_ENVS, *GYMNAX_ENVS))}")


# --------------------------------------------------------------------- Brax / MJX
# What importing mujoco.mjx prints on stdout where MuJoCo Warp (an optional GPU
# backend, not used here) is not installed.
_WARP_NOTES = ("Failed to import warp:", "Failed to import mujoco_warp:")


@contextlib.contextmanager
def brax_notes_filtered():
    """Importing mujoco.mjx (brax) inside passes on what it prints on stdout except
    MuJoCo Warp's import failures, and quiets absl's logging below errors and
    Brax's note that it is not maintained (a warning at every model load)."""
    import io
    import logging
    import sys
    import warnings

    logging.getLogger("absl").setLevel(logging.ERROR)
    printed = io.StringIO()
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(printed):
            warnings.filterwarnings("ignore", message="Brax System, piplines")
            yield
    finally:
        other = [x for x in printed.getvalue().splitlines() if not x.startswith(_WARP_NOTES)]
        if other:
            sys.stdout.write("\n".join(other) + "\n")


def raw_brax_env(name: str):
    """Brax's env `name` on the MJX backend, unwrapped, made without the notes of
    parts it does not use (absl's and Python's warnings, MuJoCo Warp's import
    failures); anything else the import prints is passed on."""
    import warnings

    with warnings.catch_warnings(), brax_notes_filtered():
        warnings.simplefilter("ignore")
        from brax import envs as brax_envs

        return brax_envs.get_environment(name, backend="mjx")


def brax_env(name: str, physics: str = "fast", solver: dict | None = None) -> Env:
    """Brax's env `name` as an Env, at the physics preset. `solver` ({"iterations",
    "ls_iterations"}) replaces the preset's settings (to check a candidate preset)."""
    env = raw_brax_env(name)
    settings = ({f"opt.{k}": v for k, v in solver.items()} if solver is not None else
                FAST_PHYSICS.get(name) if physics == "fast" else None)
    if settings:
        env.unwrapped.sys = env.unwrapped.sys.tree_replace(settings)
    return from_brax(env, name)


def from_brax(env, name: str) -> Env:
    """A Brax env (any `brax.envs.Env`) as an Env. It must be unwrapped: Brax's
    AutoResetWrapper would replace the terminal observation and reuse the first
    reset state, and auto_reset keeps the time limit. The bias probe's
    sim_state / restore need a pipeline env with generalized coordinates (MJX's
    q / qd); other envs get none."""
    if env.unwrapped is not env:
        raise ValueError(f"a wrapped Brax env ({type(env).__name__}); pass the "
                         "unwrapped env: jbtd3 keeps the time limit and the auto-reset "
                         "itself (an auto-reset wrapper would replace s' at episode ends)")

    # One jit object: the chunk resets finished training envs and the evaluation
    # slots' envs (batches of other sizes); the MJX reset is traced from Python once
    # and only batched again (a nested jit's trace is cached; XLA inlines the call).
    @jax.jit
    def reset(key):
        s = env.reset(key)
        return s, s.obs

    def step(s, action):
        s = env.step(s, action)
        return s, s.obs, s.reward, s.done

    # through the jit object: its trace is cached for the training program's resets
    # and check_env's
    template = jax.eval_shape(reset, jax.random.PRNGKey(0))[0]
    if not isinstance(template.obs, jax.ShapeDtypeStruct) or template.obs.ndim != 1:
        raise ValueError(f"the Brax env's obs is {_shape_text(template.obs)}; "
                         "jbtd3 needs one flat vector [O]")
    sim_state = restore = None
    pipeline = getattr(template, "pipeline_state", None)
    if (hasattr(env, "pipeline_init") and hasattr(env, "_get_obs")
            and hasattr(pipeline, "q") and hasattr(pipeline, "qd")):
        nq = pipeline.q.shape[-1]

        def sim_state(s):
            return jnp.concatenate([s.pipeline_state.q, s.pipeline_state.qd])

        def restore(sim):
            """qpos/qvel -> a Brax State: positions, velocities and everything
            mj_forward derives from them are exact; the solver's warm start is not
            kept (it is a starting guess, so only solver-tolerance differences
            follow). Where an obs reads body positions (hopper's height), the
            restored obs is the exact one; after a step Brax's lags q by one
            physics substep."""
            ps = env.pipeline_init(sim[:nq], sim[nq:])
            obs = _brax_obs(env, ps)
            zero = jnp.zeros_like(template.reward)
            metrics = jax.tree_util.tree_map(jnp.zeros_like, template.metrics)
            info = jax.tree_util.tree_map(jnp.zeros_like, template.info)
            return template.__class__(ps, obs, zero, zero, metrics, info), obs

    # env.observation_size would run an un-jitted MJX reset (~30 s on a CPU)
    obs_size = template.obs.shape[-1]
    opt = getattr(getattr(env, "sys", None), "opt", None)
    solver = ((("iterations", int(opt.iterations)), ("ls_iterations", int(opt.ls_iterations)))
              if hasattr(opt, "iterations") and hasattr(opt, "ls_iterations") else None)
    return Env(name, obs_size, int(env.action_size), reset, step, sim_state, restore,
               solver=solver, brax=env)


def _brax_obs(env, pipeline_state):
    """The env's own observation of a pipeline state (humanoid's also takes the
    last action, zero after a reset)."""
    import inspect

    if len(inspect.signature(env._get_obs).parameters) == 2:
        return env._get_obs(pipeline_state, jnp.zeros(env.action_size))
    return env._get_obs(pipeline_state)


# --------------------------------------------------------------------- gymnax (discrete)
GYMNAX_ENVS = {"cartpole": "CartPole-v1", "acrobot": "Acrobot-v1",
               "breakout_minatar": "Breakout-MinAtar", "asterix_minatar": "Asterix-MinAtar",
               "space_invaders_minatar": "SpaceInvaders-MinAtar",
               "freeway_minatar": "Freeway-MinAtar"}
DISCRETE_ENVS = tuple(GYMNAX_ENVS)
# Envs whose observations are 10x10xC grids (flattened; Env.grid gives the shape).
GRID_ENVS = tuple(n for n in GYMNAX_ENVS if n.endswith("_minatar"))


def gymnax_env(name: str) -> Env:
    """A gymnax classic-control or MinAtar env through its `step_env` (no auto-reset) with
    the time limit taken out of gymnax's hands (max_steps_in_episode set out of
    reach), so that `terminated` is the true termination only
    (`is_terminated`) and `auto_reset` truncates at cfg.episode_length
    (bootstrapping) while keeping the true final observation.

    The state is (gymnax state, key): step_env takes a key (used by acrobot's
    torque noise when set, and MinAtar's randomness), split at every step.
    Actions are score vectors of length n_actions; the env plays their argmax.
    MinAtar's [10, 10, C] observations are flattened to [100 C] float32 (Env.grid
    keeps the shape for a conv torso). Freeway never terminates: its 2500-frame
    clock is a time limit here (cfg.episode_length), so it bootstraps.

    sim_state / restore (the Fig. 1 bias probe) write and rebuild the whole
    state, key included, so a restored state steps exactly as the original."""
    import gymnax

    genv, params = gymnax.make(GYMNAX_ENVS[name])
    return from_gymnax(genv, params, name)


def from_gymnax(genv, params, name: str) -> Env:
    """A gymnax env with a discrete action space and its params as an Env (gymnax_env
    says how)."""
    space = genv.action_space(params)
    if not hasattr(space, "n"):
        raise ValueError(f"the gymnax env's actions are {type(space).__name__}, "
                         "not Discrete; write it as a jbtd3 Env (actions in [-1, 1])")
    if hasattr(params, "max_steps_in_episode"):
        params = params.replace(max_steps_in_episode=2**30)
    n_actions = int(genv.num_actions)

    def flat(obs):
        return obs.reshape(-1).astype(jnp.float32)

    def reset(key):
        k_reset, k_next = jax.random.split(key)
        obs, s = genv.reset_env(k_reset, params)
        return (s, k_next), flat(obs)

    def step(state, action):
        s, key = state
        key, k_step = jax.random.split(key)
        obs, s, reward, _, _ = genv.step_env(k_step, s, jnp.argmax(action, axis=-1), params)
        terminated = genv.is_terminated(s, params).astype(jnp.float32)
        return (s, key), flat(obs), jnp.asarray(reward, jnp.float32), terminated

    template = jax.eval_shape(reset, jax.random.PRNGKey(0))[0]
    leaves, treedef = jax.tree_util.tree_flatten(template)

    def sim_state(state):
        """Every leaf of (gymnax state, key) as exact float32 values, concatenated:
        ints and bools by value (game states are small integers), the key's
        uint32 words as 16-bit halves."""
        parts = []
        for x in jax.tree_util.tree_leaves(state):
            x = jnp.ravel(x)
            if x.dtype == jnp.uint32:
                x = jnp.concatenate([x >> 16, x & 0xFFFF])
            parts.append(x.astype(jnp.float32))
        return jnp.concatenate(parts)

    def restore(sim):
        out, i = [], 0
        for leaf in leaves:
            n = int(np.prod(leaf.shape))
            if leaf.dtype == jnp.uint32:
                hi, lo = sim[i:i + n], sim[i + n:i + 2 * n]
                x = (hi.astype(jnp.uint32) << 16) | lo.astype(jnp.uint32)
                i += 2 * n
            else:
                x = sim[i:i + n]
                x = (x > 0.5) if leaf.dtype == jnp.bool_ else x.astype(leaf.dtype)
                i += n
            out.append(x.reshape(leaf.shape))
        state = jax.tree_util.tree_unflatten(treedef, out)
        return state, flat(genv.get_obs(state[0], params))

    shape = genv.observation_space(params).shape
    grid = tuple(int(d) for d in shape) if len(shape) == 3 else None
    obs_size = int(np.prod(shape))
    return Env(name, obs_size, n_actions, reset, step, sim_state, restore, discrete=True,
               grid=grid, keyed=True)


# --------------------------------------------------------------------- toy envs
def point_env() -> Env:
    """2-D point reaching a random goal; terminates within 0.1 of it.

    obs = [pos, goal]; pos += 0.1 * action; reward = -distance after the move.
    Random actions score about -40 over 50 steps; a good policy about -4.
    """

    def reset(key):
        pos, goal = jax.random.uniform(key, (2, 2), minval=-1.0, maxval=1.0)
        state = (pos, goal)
        return state, jnp.concatenate([pos, goal])

    def step(state, action):
        pos, goal = state
        pos = jnp.clip(pos + 0.1 * jnp.clip(action, -1.0, 1.0), -1.5, 1.5)
        dist = jnp.linalg.norm(pos - goal)
        terminated = (dist < 0.1).astype(jnp.float32)
        return (pos, goal), jnp.concatenate([pos, goal]), -dist, terminated

    def restore(sim):
        return (sim[:2], sim[2:]), sim

    return Env("point", 4, 2, reset, step, lambda s: jnp.concatenate(s), restore)


def pendulum_env() -> Env:
    """Gym's Pendulum-v1 dynamics (torque = 2 * action); never terminates."""
    g, m, length, dt, max_speed = 10.0, 1.0, 1.0, 0.05, 8.0

    def obs_of(th, thdot):
        return jnp.stack([jnp.cos(th), jnp.sin(th), thdot])

    def reset(key):
        th, thdot = jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0) * jnp.array(
            [jnp.pi, 1.0]
        )
        return (th, thdot), obs_of(th, thdot)

    def step(state, action):
        th, thdot = state
        u = 2.0 * jnp.clip(action[0], -1.0, 1.0)
        angle = (th + jnp.pi) % (2 * jnp.pi) - jnp.pi
        cost = angle**2 + 0.1 * thdot**2 + 0.001 * u**2
        thdot = thdot + (3 * g / (2 * length) * jnp.sin(th) + 3.0 / (m * length**2) * u) * dt
        thdot = jnp.clip(thdot, -max_speed, max_speed)
        th = th + thdot * dt
        return (th, thdot), obs_of(th, thdot), -cost, jnp.float32(0.0)

    def restore(sim):
        return (sim[0], sim[1]), obs_of(sim[0], sim[1])

    return Env("pendulum", 3, 1, reset, step, lambda s: jnp.stack(s), restore)


# The pure-JAX envs by name (config.ENVS lists these and BRAX_ENVS).
TOY_ENVS = {"point": point_env, "pendulum": pendulum_env}


# --------------------------------------------------------------------- vectorized
def _select(mask, a, b):
    """Per-env where over a pytree: mask [E] broadcast against leaves [E, ...]."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y),
        a,
        b,
    )


def vector_reset(env: Env, key: jax.Array, num_envs: int, pool_size: int = 0) -> EnvCarry:
    """num_envs fresh envs; with pool_size P > 0 also P reset states (fresh noise
    each) that `auto_reset` then restarts finished episodes from."""
    pool = None
    if pool_size:
        key, k_pool = jax.random.split(key)
        pool = jax.vmap(env.reset)(jax.random.split(k_pool, pool_size))
    state, obs = jax.vmap(env.reset)(jax.random.split(key, num_envs))
    zeros = jnp.zeros((num_envs,), jnp.float32)
    return EnvCarry(state, obs, jnp.zeros((num_envs,), jnp.int32), zeros, pool)


def sound(obs, reward, bound: float = 0.0):
    """True where an env step's observation [..., O] and reward [...] are finite
    and, with `bound` > 0, every entry within +-bound: not a simulator fault (the
    one test of training steps, evaluation episodes and the bias probe)."""
    ok = jnp.all(jnp.isfinite(obs), axis=-1) & jnp.isfinite(reward)
    if bound > 0:  # (NaN compares False: these only narrow ok)
        ok &= jnp.all(jnp.abs(obs) <= bound, axis=-1) & (jnp.abs(reward) <= bound)
    return ok


def auto_reset(env: Env, episode_length: int, carry: EnvCarry, action, stepped, key,
               store_sim: bool = False, bound: float = 0.0):
    """Turn E raw env steps `stepped` = (state, obs, reward, terminated) into
    transitions, resetting finished envs with fresh noise (or from the carry's
    pool of reset states, `vector_reset(pool_size=)`). With `store_sim` the
    transitions carry the simulator state behind their obs (Transition.sim).

    A step whose observation or reward is non-finite, or (with `bound` > 0) has an
    entry beyond +-bound (the simulator blew up: a fault, not an outcome of the
    policy) ends its episode there as a truncation, and its transition keeps
    s' = s and a reward of 0 (a blown-up state's reward may be finite but huge:
    halfcheetah's is the x displacement over dt), so that nothing from the
    blow-up reaches a replay buffer; its env restarts.

    Returns the new carry, the E transitions (with the true s' and separate
    termination / episode-end flags), the finished episodes' returns [E] (0 where
    the episode goes on or faulted) and the faulted steps [E] (bool).
    """
    state, next_obs, reward, terminated = stepped
    fault = ~sound(next_obs, reward, bound)  # (obs [E, O])
    next_obs = jnp.where(fault[:, None], carry.obs, next_obs)
    reward = jnp.where(fault, 0.0, reward)
    t = carry.t + 1
    # (an env's health test on a NaN state may read it as a fall: not a termination)
    terminated = jnp.where(fault, 0.0, terminated.astype(jnp.float32))
    done = jnp.maximum(terminated, ((t >= episode_length) | fault).astype(jnp.float32))
    ep_return = carry.ep_return + reward
    if carry.pool is None:
        fresh_state, fresh_obs = jax.vmap(env.reset)(jax.random.split(key, action.shape[0]))
    else:  # uniform draws from the pool: no env.reset in the step
        size = jax.tree_util.tree_leaves(carry.pool)[0].shape[0]
        idx = jax.random.randint(key, (action.shape[0],), 0, size)
        fresh_state, fresh_obs = jax.tree_util.tree_map(lambda x: x[idx], carry.pool)
    is_done = done > 0
    new = EnvCarry(
        state=_select(is_done, fresh_state, state),
        obs=jnp.where(is_done[:, None], fresh_obs, next_obs),
        t=jnp.where(is_done, 0, t),
        ep_return=jnp.where(is_done, 0.0, ep_return),
        pool=carry.pool,
    )
    sim = jax.vmap(env.sim_state)(carry.state) if store_sim else None
    tr = Transition(carry.obs, action, reward, next_obs, terminated, done, sim)
    return new, tr, jnp.where(is_done & ~fault, ep_return, 0.0), fault


def step_together(env: Env, states, actions):
    """One vmapped env.step over several batches of envs (leaves [n_i, ...]),
    so that they cost one batched call; returns one result tuple per batch."""
    sizes = [a.shape[0] for a in actions]
    state = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *states)
    out = jax.vmap(env.step)(state, jnp.concatenate(actions))
    bounds = [sum(sizes[:i]) for i in range(len(sizes) + 1)]
    return [
        jax.tree_util.tree_map(lambda x, lo=lo, hi=hi: x[lo:hi], out)
        for lo, hi in zip(bounds[:-1], bounds[1:])
    ]


# --------------------------------------------------------------------- your own env
def is_custom(name: str) -> bool:
    """env=module:factory or env=path/to/file.py:factory: the user's own env."""
    return ":" in name


def spec_parts(spec: str) -> tuple[str, str, bool]:
    """`where:attr` -> (where, attr, whether where is a .py file rather than a module)."""
    where, _, attr = spec.rpartition(":")
    return where, attr, where.endswith(".py")


def not_built_here(spec, error: Exception, verb: str) -> str:
    """'' unless `error` (resolving a run's config.json for a later command: resume,
    render) is the run's own env `spec` failing to build here; then the line that
    says so and where to `verb` from."""
    if not (isinstance(spec, str) and is_custom(spec) and str(error).startswith(f"env={spec!r}")):
        return ""
    module = "" if spec_parts(spec)[2] else ", or put its module on PYTHONPATH"
    return (f"the run's own env does not build here: {error} ({verb} from the folder the "
            f"run started in{module})")


def source_file(spec: str) -> str | None:
    """The file of the user's own env `spec` (built before: its module imported),
    the absolute path of a path/to/file.py spec or the module's __file__; None for
    a built-in env or a module without a file."""
    if not is_custom(spec):
        return None
    where, _, is_file = spec_parts(spec)
    if is_file:
        return os.path.abspath(where)
    import sys

    path = getattr(sys.modules.get(where), "__file__", None)
    return os.path.abspath(path) if path else None


def short_name(name: str) -> str:
    """A name for folders and labels: `pkg.mod:make` -> pkg.mod.make,
    `envs/my_env.py:make` -> my_env.make; a built-in env's own name."""
    if not is_custom(name):
        return name
    where, attr, is_file = spec_parts(name)
    if is_file:
        where = os.path.splitext(os.path.basename(where))[0]
    return f"{where}.{attr}"


def distinct_short_names(names) -> None:
    """ValueError (one line) where two of `names` are the same env or share a
    short_name, the folder their results go to (a/env.py:make and b/env.py:make)."""
    seen = {}
    for n in names:
        if n in seen.values():
            raise ValueError(f"{n!r} given twice")
        other = seen.setdefault(short_name(n), n)
        if other != n:
            raise ValueError(f"{other!r} and {n!r} would share the results folder "
                             f"{short_name(n)!r}: give one at a time (or rename a factory)")


class Traits(NamedTuple):
    """What the config's checks need to know of an env."""

    discrete: bool  # actions are scores whose argmax is played (the dqn family)
    grid: bool  # observations are images (Env.grid): conv= applies
    probe: bool  # sim_state and restore: store_sim_state / the bias probe apply
    keyed: bool  # the state carries a PRNG key (Env.keyed): reset_pool does not apply


def traits(name: str) -> Traits:
    """The Traits of env `name`: a built-in env's from the tables, the user's own
    from its Env (built once)."""
    if is_custom(name):
        env = custom_env(name)
        return Traits(env.discrete, env.grid is not None,
                      env.sim_state is not None and env.restore is not None, env.keyed)
    return Traits(name in DISCRETE_ENVS, name in GRID_ENVS, True, name in GYMNAX_ENVS)


def custom_env(spec: str) -> Env:
    """The env of `module:factory` (a module on the Python path, as `import` finds
    it; the current folder is searched too) or `path/to/file.py:factory` (its
    folder is put on the path, so it may import its neighbours). `factory` is called with no
    arguments (an object that is not callable is taken as is) and gives one of:
      - an Env (this module's protocol: pure reset / step of one env, actions in
        [-1, 1], or score vectors whose argmax is played where discrete=True);
      - a Brax env, unwrapped (from_brax), with its own physics settings;
      - a gymnax env with discrete actions, or its (env, params) pair (from_gymnax).
    The result is checked by tracing one reset and one step (check_env). Any
    failure is a one-line ValueError naming the spec. Built once per process and
    file version (a file's absolute path and modification time)."""
    where, attr, is_file = spec_parts(spec)
    if not where or not attr.isidentifier():
        raise ValueError(f"env={spec!r}: expected module:factory or path/to/file.py:factory")
    if is_file:
        if not os.path.isfile(where):
            raise ValueError(f"env={spec!r}: no file {where!r}")
        path = os.path.abspath(where)
        return _custom_env(spec, path, os.stat(path).st_mtime_ns)
    return _custom_env(spec, None, None)


def _first_line(e: BaseException, typed: bool = True) -> str:
    """An exception as one line: its type (unless not `typed`) and the first line of
    its message (JAX's tracer errors add paragraphs and links)."""
    text = (str(e).strip().splitlines() or [""])[0]
    if not typed:
        return text
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


@functools.lru_cache(maxsize=None)
def _custom_env(spec: str, path: str | None, version: int | None) -> Env:
    """custom_env, built: `path` the file's absolute path (None: a module name)."""
    import sys

    where, attr, _ = spec_parts(spec)
    folder = os.path.dirname(path) if path else os.getcwd()
    if folder not in sys.path and not (path is None and "" in sys.path):
        sys.path.append(folder)  # (last: the caller's own modules keep their names)
    try:
        with brax_notes_filtered():
            if path:
                stem = os.path.splitext(os.path.basename(path))[0]
                name = f"jbtd3_user_env_{stem}_{zlib.crc32(path.encode()):08x}"
                found = importlib.util.spec_from_file_location(name, path)
                module = importlib.util.module_from_spec(found)
                sys.modules[name] = module  # (dataclasses look their module up)
                found.loader.exec_module(module)
            else:
                module = importlib.import_module(where)
    except (Exception, SystemExit) as e:  # the user's module: whatever importing it raises
        raise ValueError(f"env={spec!r}: importing {where} failed ({_first_line(e)})") from None
    if not hasattr(module, attr):
        raise ValueError(f"env={spec!r}: {where} has no {attr!r}")
    factory = getattr(module, attr)
    try:
        with brax_notes_filtered():
            made = factory() if callable(factory) else factory
            env = _adapt(made, short_name(spec))
            check_env(env)
    except ValueError as e:
        raise ValueError(f"env={spec!r}: {_first_line(e, typed=False)}") from None
    except (Exception, SystemExit) as e:  # the user's factory or env functions
        raise ValueError(f"env={spec!r}: {_first_line(e)}") from None
    return env


def _adapt(made, name: str) -> Env:
    """A factory's result as an Env (custom_env lists what it may be)."""
    if isinstance(made, Env):
        if _is_count(made.obs_size) and _is_count(made.action_size):  # (numpy ints too)
            made = made._replace(obs_size=operator.index(made.obs_size),
                                 action_size=operator.index(made.action_size))
        return made
    genv = made[0] if isinstance(made, tuple) and len(made) == 2 else made
    if hasattr(genv, "step_env") and hasattr(genv, "_env"):
        raise ValueError(f"a gymnax wrapper ({type(genv).__name__}); pass the env itself: "
                         "jbtd3 steps it through step_env, which a wrapper passes to the "
                         "inner env unchanged")
    if isinstance(made, tuple) and len(made) == 2 and hasattr(made[0], "step_env"):
        return from_gymnax(made[0], made[1], name)
    if hasattr(made, "step_env") and hasattr(made, "default_params"):
        return from_gymnax(made, made.default_params, name)
    if hasattr(made, "unwrapped") and hasattr(made, "action_size") and hasattr(made, "reset"):
        return from_brax(made, name)
    raise ValueError(f"the factory gave a value of type {type(made).__name__}; expected a "
                     "jbtd3.envs.Env, a Brax env or a gymnax env (or its (env, params) pair)")


def _shape_text(x) -> str:
    """How a traced value looks, for the errors of check_env."""
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        return f"shape {tuple(x.shape)} {x.dtype}"
    return type(x).__name__


def _same_tree(a, b) -> bool:
    """Two traced pytrees of one structure, shapes and dtypes."""
    return (jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b) and all(
        x.shape == y.shape and x.dtype == y.dtype
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b))))


def _count_text(out) -> str:
    return f"{len(out)} values" if isinstance(out, tuple) else f"a {type(out).__name__}"


def _is_count(x) -> bool:
    try:
        return operator.index(x) > 0 and not isinstance(x, bool)
    except TypeError:
        return False


def check_env(env: Env) -> None:
    """Trace one reset and one step of `env` (jax.eval_shape: nothing runs) and check
    what the trainer relies on: obs a vector [obs_size], reward and
    terminated scalars, a step that keeps the state's structure; a grid that
    fits obs_size. ValueError, one line, naming what differs."""
    if not (_is_count(env.obs_size) and _is_count(env.action_size)):
        raise ValueError(f"obs_size={env.obs_size!r}, action_size={env.action_size!r}: "
                         "need positive ints")
    out = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(f"reset returns {_count_text(out)}; expected (state, obs)")
    state, obs = out
    if getattr(obs, "shape", None) != (env.obs_size,):
        raise ValueError(f"reset's obs has {_shape_text(obs)}; expected [{env.obs_size}] "
                         "(obs_size)")
    action = jax.ShapeDtypeStruct((env.action_size,), jnp.float32)
    out = jax.eval_shape(env.step, state, action)
    if not (isinstance(out, tuple) and len(out) == 4):
        raise ValueError(f"step returns {_count_text(out)}; expected "
                         "(state, obs, reward, terminated)")
    state2, obs2, reward, terminated = out
    for what, x, shape in (("obs", obs2, (env.obs_size,)), ("reward", reward, ()),
                           ("terminated", terminated, ())):
        if getattr(x, "shape", None) != shape:
            raise ValueError(f"step's {what} has {_shape_text(x)}; expected "
                             f"{'a scalar' if shape == () else list(shape)}")
    if obs2.dtype != obs.dtype:
        raise ValueError(f"step's obs is {obs2.dtype}, reset's {obs.dtype}: they must match "
                         "(the obs is carried through a loop)")
    if not _same_tree(state, state2):
        raise ValueError("step returns a state of another structure, shape or dtype "
                         "than reset's (the envs' state is carried through a loop)")
    if env.sim_state is not None and env.restore is not None:
        sim = jax.eval_shape(env.sim_state, state)
        if getattr(sim, "ndim", None) != 1:
            raise ValueError(f"sim_state gives {_shape_text(sim)}; expected one flat vector [S]")
        out = jax.eval_shape(env.restore, sim)
        if not (isinstance(out, tuple) and len(out) == 2):
            raise ValueError(f"restore returns {_count_text(out)}; expected (state, obs)")
        if not _same_tree(state, out[0]) or getattr(out[1], "shape", None) != obs.shape:
            raise ValueError("restore gives a state or obs of another structure, shape or "
                             "dtype than reset's")
    if env.grid is not None and int(np.prod(env.grid)) != env.obs_size:
        raise ValueError(f"grid={env.grid} does not hold obs_size={env.obs_size}")
