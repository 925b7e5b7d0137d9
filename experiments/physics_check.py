"""Validate a `physics=fast` solver preset: re-evaluate a run's trained policies
with Brax's default ("accurate") MJX solver and compare returns; also roll out
random actions at a large batch and check that states stay finite. A policy's
return per seed is the mean over its episodes of finite physics; `faults_<solver>`
counts the others (an episode of a finite policy that steps into NaN is the solver's
fault, docs/algorithm.md 3). Each part is
printed and written to --out as it is measured (`"complete": false` until the last),
so a check cut short keeps the parts it finished, the policies' returns first.

    python experiments/physics_check.py RUN_FOLDER [--batch 4096] [--out check.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from rollouts import random_rollout

from jbtd3 import config, envs, logio, stats
from jbtd3.evaluate import evaluate
from jbtd3.train import at_network_precision, make_train

EPISODES = 10  # evaluation episodes per seed and solver


def random_rollout_finite(env, batch: int, steps: int, key, bound: float) -> dict:
    """`steps` uniform random actions in `batch` envs (no resets): whether every
    observation stayed finite, the mean reward, and the envs that reached a
    simulator fault at any step: an observation or reward not finite or, with
    `bound` > 0, an entry beyond +-bound (`envs.sound`, the test of training)."""
    max_obs, finite, reward = random_rollout(env, batch, steps, key, key)
    # (a step's max |obs| entry is finite and within the bound iff all its entries are)
    faulted = ~np.asarray(envs.sound(max_obs[..., None], reward, bound))
    return {"batch": batch, "steps": steps, "all_finite": bool(finite.all()),
            "mean_reward": float(np.nanmean(reward.mean(1))), "fault_bound": bound,
            "envs_blown_up": int(np.sum(faulted.any(0)))}


def _measured(result: dict, out: str, part: str, brief: str) -> None:
    """One line per part as it is measured, and the JSON so far (`"complete": false`
    until the last part) in `out`, so a check cut by a time limit keeps what it did."""
    print(f"physics_check.py: {part}: {brief}", flush=True)
    if out:
        logio.write_json(Path(out), result, indent=1)


def main(argv=None) -> int:
    p = logio.OneLineParser()
    p.add_argument("run")
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--out", default="", help="a .json file for the result")
    p.add_argument("--force", action="store_true", help="replace an --out file already there")
    args = p.parse_args(argv)
    folder = Path(args.run)
    problem = (args.out and logio.out_file_problem(args.out, ".json", args.force)) or (
        "" if args.batch > 0 and args.steps > 0
        else "--batch and --steps: expected positive counts")
    if problem:  # before the minutes of rollouts
        print(f"physics_check.py: error: {problem}", file=sys.stderr)
        return 2
    try:
        cfg = config.from_record(logio.read_config(folder))
        if cfg.env not in config.BRAX_ENVS:
            raise logio.RunFolderError(f"{str(folder)!r}: env={cfg.env!r} has no MJX physics "
                                       "presets to compare (Brax envs only)")
        hint = logio.group_folder_hint(folder)
        if hint:
            raise logio.RunFolderError(hint)
        abstract = jax.eval_shape(make_train(cfg).init, jax.random.PRNGKey(0))
        actors = logio.load_actors(folder, abstract, cfg.seeds)  # a group's algorithm too
    except (logio.RunFolderError, config.ConfigError) as e:
        print(f"physics_check.py: error: {e}", file=sys.stderr)
        return 2
    result = {"run": str(folder), "env": cfg.env, "device": jax.devices()[0].device_kind,
              "complete": False}
    keys = jax.random.split(jax.random.PRNGKey(123), cfg.seeds)
    solvers = {physics: envs.make_env(cfg.env, physics) for physics in ("fast", "accurate")}
    for physics, env in solvers.items():  # the policies first: what the check is for
        ev = jax.jit(jax.vmap(at_network_precision(  # the policy's matmuls as it trained
            cfg, env, lambda e, a, k: evaluate(e, a, k, EPISODES, cfg.episode_length,
                                              cfg.fault_bound))))
        result[f"solver_{physics}"] = dict(env.solver)
        # per seed: the mean over its episodes of finite physics, and how many were not
        mean, _, faults = stats.episode_stats(np.asarray(ev(actors, keys)))
        result[f"returns_{physics}"], result[f"faults_{physics}"] = mean.tolist(), faults.tolist()
        _measured(result, args.out, f"returns_{physics}",
                  f"mean {np.mean(mean):.1f}, {int(faults.sum())} of {faults.size * EPISODES} "
                  f"episodes into non-finite physics (or beyond fault_bound)")
    f, a = np.array(result["returns_fast"]), np.array(result["returns_accurate"])
    result["mean_abs_diff"] = float(np.abs(f - a).mean())
    result["rel_diff_of_means"] = float(abs(f.mean() - a.mean()) / max(abs(a.mean()), 1e-9))
    for physics, env in solvers.items():
        r = result[f"random_{physics}"] = random_rollout_finite(
            env, args.batch, args.steps, jax.random.PRNGKey(7), cfg.fault_bound)
        _measured(result, args.out, f"random_{physics}",
                  f"all finite {r['all_finite']}, {r['envs_blown_up']} envs blown up "
                  f"(fault_bound {r['fault_bound']:g})")
    result["complete"] = True
    text = logio.dumps(result, indent=1)  # (strict JSON: a NaN is written null)
    print(text)
    if args.out:
        logio.write_json(Path(args.out), result, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
