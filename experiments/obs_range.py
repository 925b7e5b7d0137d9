"""The largest |observation| and |reward| entries of each Brax env under uniform
random actions: the evidence behind `fault_bound`'s default (a training step
beyond it is a simulator fault).

    python experiments/obs_range.py [--envs hopper,walker2d,...] [--batch 64] [--steps 1000]

Each env runs `batch` envs for `steps` steps at its physics preset; an env whose
episode ends restarts from its first state. Prints one line per env: the max
|obs| entry, the max |reward| and the count of non-finite steps (left out of the
maxima).
"""
import argparse

import jax
import jax.numpy as jnp

from jbtd3.envs import BRAX_ENVS, make_env


def obs_range(name: str, batch: int, steps: int, physics: str = "fast"):
    env = make_env(name, physics)
    start, _ = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))

    def restart(done, fresh, old):
        return jnp.where(done.reshape((-1,) + (1,) * (old.ndim - 1)) > 0, fresh, old)

    @jax.jit
    def run(key):
        def body(c, k):
            state, max_obs, max_rew, faults = c
            a = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
            state, obs, rew, done = jax.vmap(env.step)(state, a)
            ok = jnp.all(jnp.isfinite(obs), -1) & jnp.isfinite(rew)
            max_obs = jnp.maximum(max_obs, jnp.max(jnp.where(ok[:, None], jnp.abs(obs), 0.0)))
            max_rew = jnp.maximum(max_rew, jnp.max(jnp.where(ok, jnp.abs(rew), 0.0)))
            state = jax.tree_util.tree_map(lambda f, o: restart(done, f, o), start, state)
            return (state, max_obs, max_rew, faults + jnp.sum(~ok)), None

        init = (start, jnp.float32(0.0), jnp.float32(0.0), jnp.int32(0))
        (_, max_obs, max_rew, faults), _ = jax.lax.scan(body, init, jax.random.split(key, steps))
        return max_obs, max_rew, faults

    return [x.item() for x in run(jax.random.PRNGKey(1))]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", default=",".join(BRAX_ENVS))
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=1000)
    args = p.parse_args()
    for name in args.envs.split(","):
        max_obs, max_rew, faults = obs_range(name, args.batch, args.steps)
        print(f"{name}: max |obs| {max_obs:.1f}, max |reward| {max_rew:.2f}, "
              f"non-finite steps {faults}", flush=True)


if __name__ == "__main__":
    main()
