"""What a program's replay buffers and env states take per seed, against what one
device may hold: the up-front check of `jbtd3.run` and of the grid scripts (a
refusal in one line instead of an out-of-memory error after the compile)."""

from __future__ import annotations

from jbtd3 import logio


def replay_bytes_per_seed(cfg, env) -> int:
    plain = 2 * env.obs_size + env.action_size + 3  # floats of a transition without sim state
    floats_per_transition = plain
    if cfg.store_sim_state:
        import jax

        state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))[0]
        floats_per_transition += jax.eval_shape(env.sim_state, state).shape[-1]
    floats = cfg.buffer_rows * cfg.num_envs * floats_per_transition
    if cfg.beta_pairs == "greedy":  # the greedy envs' ring (train.Probe), no sim state
        floats += cfg.beta_window_rows * cfg.beta_envs * plain
    return floats * 4


def env_state_bytes_per_seed(cfg, env) -> int:
    """The env states one seed holds besides its replay buffer: the training envs,
    the reset pool, the evaluation episodes in flight and the greedy envs."""
    import jax
    import numpy as np

    one = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    per_env = sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree_util.tree_leaves(one))
    count = (cfg.num_envs + cfg.reset_pool + cfg.eval_slots * cfg.eval_episodes
             + (cfg.beta_envs if cfg.beta_pairs == "greedy" else 0))
    return count * per_env


def device_memory_limit() -> tuple[int | None, str]:
    """(bytes one device may hold, what that is): the accelerator's own limit, or
    on a CPU the host's memory (its cgroup limit where lower)."""
    import os

    import jax

    stats = jax.local_devices()[0].memory_stats() or {}
    if stats.get("bytes_limit") or jax.default_backend() != "cpu":
        return stats.get("bytes_limit"), "a device has"
    try:
        limit = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return None, ""
    cgroup = logio.cgroup_memory_max()
    if cgroup is not None:
        limit = min(limit, cgroup)
    return limit, "the host has"


def problem(cfg, env, padded: int, n_dev: int, group: bool = False) -> str:
    """'' if `padded` members of cfg's program (`group`: members of several
    algorithms) fit `n_dev` devices' memory at 80%; else the refusal's text."""
    per_seed = replay_bytes_per_seed(cfg, env)
    states = env_state_bytes_per_seed(cfg, env)
    per_device = (per_seed + states) * padded // n_dev
    limit, holder = device_memory_limit()
    if limit is None or per_device <= 0.8 * limit:
        return ""
    return (f"replay buffers and env states need {per_device / 2**30:.1f} GiB per device "
            f"({per_seed / 2**20:.0f} + {states / 2**20:.0f} MiB per seed x "
            f"{padded // n_dev} seed{'s' * (padded // n_dev != 1)}"
            f"{' of all algorithms' if group else ''}) "
            f"but {holder} {limit / 2**30:.1f} GiB; lower seeds, buffer_size, eval_episodes "
            "or reset_pool, or add devices")
