"""Shared test fixtures: an agent and a random batch on the point env's shapes; the
CLI in a subprocess on the CPU, a run folder's metrics rows in a fixed order, and a
group run's folders around a checkpoint of known actors."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jbtd3 import logio, resolve
from jbtd3.types import Transition
from jbtd3.update import init_agent


def agent_and_batch(algo="btd3", B=32, **over):
    cfg = resolve({"env": "point", "algo": algo, "batch_size": B, "warmup_steps": B, **over})
    agent = init_agent(jax.random.PRNGKey(0), 4, 2, cfg)
    k = jax.random.split(jax.random.PRNGKey(1), 6)
    batch = Transition(
        obs=jax.random.normal(k[0], (B, 4)),
        action=jax.random.uniform(k[1], (B, 2), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (B,)),
        next_obs=jax.random.normal(k[3], (B, 4)),
        terminal=jax.random.bernoulli(k[4], 0.2, (B,)).astype(jnp.float32),
        done=jnp.zeros((B,)),
    )
    return cfg, agent, batch


def cli(*args, module="jbtd3.run", env=None, unset=(), timeout=600, cwd=None):
    """`python -m MODULE ARGS` on the CPU (stdout, stderr captured) in folder cwd;
    env: extra environment variables, unset: ones to remove."""
    full = {**os.environ, "JAX_PLATFORMS": "cpu", **(env or {})}
    for name in unset:
        full.pop(name, None)
    return subprocess.run([sys.executable, "-m", module, *map(str, args)],
                          capture_output=True, text=True, env=full, timeout=timeout,
                          cwd=cwd)


def with_keys(base: list[str], *over: str) -> list[str]:
    """base's key=value arguments with those of `over` replacing the same keys (the
    CLI refuses a key given twice), the others appended."""
    keys = {o.split("=")[0] for o in over}
    return [a for a in base if a.split("=")[0] not in keys] + list(over)


def sorted_rows(folder) -> list[dict]:
    """The folder's metrics rows ordered by (seed, env step)."""
    return sorted(logio.read_metrics(folder), key=lambda r: (r["seed"], r["env_step"]))


def fake_group_run(folder, cfgs: dict, env, hidden=(64, 64)):
    """A group run's folders (algo=<a>,<b>: <folder>/<algo> with their configs, the
    checkpoint in <folder>) around a zero state whose actors are random and known;
    returns those actors, [members, ...] (algorithm-major)."""
    from jbtd3 import networks
    from jbtd3.train import make_train

    names, seeds = list(cfgs), next(iter(cfgs.values())).seeds
    keys = jax.random.split(jax.random.PRNGKey(0), len(names) * seeds)
    abstract = jax.eval_shape(jax.vmap(make_train(cfgs[names[0]], env).init), keys)
    state = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), abstract)
    actors = jax.vmap(lambda k: networks.actor_init(k, env.obs_size, env.action_size, hidden))(
        jax.random.split(jax.random.PRNGKey(3), len(names) * seeds))
    state = state._replace(agent=state.agent._replace(actor=actors))
    folder.mkdir()
    logio.write_config(folder, cfgs[names[0]], group=names)
    logio.save_checkpoint(folder, state, {"next_call": 1})
    for a, c in cfgs.items():
        (folder / a).mkdir()
        logio.write_config(folder / a, c, group=names)
    return actors


def shifted(params, scale=0.1, seed=0):
    """params + scale * N(0, 1) draws of numpy's generator `seed`: the same shapes,
    different values, the same on every call."""
    rng = np.random.default_rng(seed)
    return jax.tree_util.tree_map(
        lambda x: x + jnp.asarray(scale * rng.standard_normal(x.shape), x.dtype), params)


def with_distinct_targets(agent, scale=0.1):
    """The agent with its target nets moved off the online ones (`shifted`): a
    fresh agent's targets are copies, so reading the online nets instead of the
    targets (or mixing them the wrong way round) would go unseen."""
    over = {"critic_target": shifted(agent.critic_target, scale, seed=11)}
    if hasattr(agent, "actor_target"):
        over["actor_target"] = shifted(agent.actor_target, scale, seed=12)
    return agent._replace(**over)
