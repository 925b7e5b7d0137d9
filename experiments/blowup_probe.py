"""What a simulator blow-up looks like in the steps before it: a Brax env with its
timestep scaled up (to make blow-ups common), uniform random actions, and for
each env that reaches a non-finite observation, the reward of that step and the
max |obs| and reward of the 3 steps before. The evidence behind a fault's stored
reward being 0 and behind `fault_bound`'s default.

    python experiments/blowup_probe.py [--env halfcheetah] [--timestep-scale 4]
        [--batch 64] [--steps 300]
"""
import sys

import jax
import numpy as np
from rollouts import random_rollout

from jbtd3 import logio
from jbtd3.envs import BRAX_ENVS, FAST_PHYSICS, from_brax, raw_brax_env


def main(argv=None) -> int:
    p = logio.OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="halfcheetah")
    p.add_argument("--timestep-scale", type=float, default=4.0)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--show", type=int, default=12, help="envs to list")
    args = p.parse_args(argv)
    if (args.env not in BRAX_ENVS or args.batch <= 0 or args.steps <= 0 or args.show < 0
            or not 0 < args.timestep_scale < float("inf")):
        p.error(f"needs --env from {', '.join(BRAX_ENVS)}, positive --batch, --steps and "
                "(finite) --timestep-scale, and --show >= 0")
    raw = raw_brax_env(args.env)
    sys_ = raw.unwrapped.sys
    raw.unwrapped.sys = sys_.tree_replace(
        {**FAST_PHYSICS.get(args.env, {}), "opt.timestep": sys_.opt.timestep * args.timestep_scale})
    env = from_brax(raw, args.env)
    n = args.batch
    max_obs, finite, reward = random_rollout(env, n, args.steps, jax.random.PRNGKey(0),
                                             jax.random.PRNGKey(1))
    bad = np.flatnonzero(~finite.all(0))
    print(f"{args.env}, timestep x{args.timestep_scale:g}: {len(bad)} of {n} envs reached a "
          f"non-finite observation within {args.steps} steps (episodes not reset)")
    for e in bad[:args.show]:
        t = int(np.flatnonzero(~finite[:, e])[0])
        before = ", ".join(f"{max_obs[s, e]:.3g} / {reward[s, e]:.3g}"
                           for s in range(max(0, t - 3), t))
        print(f"env {e}: step {t}: reward {float(reward[t, e]):.3g}; the 3 steps before, "
              f"max |obs| / reward: {before}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
