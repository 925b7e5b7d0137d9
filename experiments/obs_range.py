"""The largest |observation| and |reward| entries of each Brax env under uniform
random actions: the evidence behind `fault_bound`'s default (a training step
beyond it is a simulator fault).

    python experiments/obs_range.py [--envs hopper,walker2d,...] [--batch 64] [--steps 1000]

Each env runs `batch` envs for `steps` steps at its physics preset; an env whose
episode ends restarts from its first state. Prints one line per env: the max
|obs| entry, the max |reward| and the count of non-finite steps (left out of the
maxima).
"""
import sys

import jax
import numpy as np
from rollouts import random_rollout

from jbtd3 import logio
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


def main(argv=None) -> int:
    p = logio.OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", default=",".join(BRAX_ENVS))
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=1000)
    args = p.parse_args(argv)
    names = args.envs.split(",")
    if not set(names) <= set(BRAX_ENVS) or args.batch <= 0 or args.steps <= 0:
        p.error(f"needs --envs from {', '.join(BRAX_ENVS)} (comma list; got {args.envs!r}) "
                "and positive --batch and --steps")
    for name in names:
        max_obs, max_rew, faults = obs_range(name, args.batch, args.steps)
        print(f"{name}: max |obs| {max_obs:.1f}, max |reward| {max_rew:.2f}, "
              f"non-finite steps {faults}", flush=True)
    return 0

if __name__ == "__main__":
    sys.exit(main())
