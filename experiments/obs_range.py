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
import numpy as np
from rollouts import random_rollout

from jbtd3.envs import BRAX_ENVS, make_env


def obs_range(name: str, batch: int, steps: int, physics: str = "fast"):
    """The max |obs| entry and |reward| over the steps that stayed finite, and the
    count of the others."""
    env = make_env(name, physics)
    max_obs, finite, reward = random_rollout(env, batch, steps, jax.random.PRNGKey(0),
                                             jax.random.PRNGKey(1), restart=True)
    ok = finite & np.isfinite(reward)
    return [float(np.max(np.where(ok, max_obs, 0.0))),
            float(np.max(np.where(ok, np.abs(reward), 0.0))), int(np.sum(~ok))]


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
