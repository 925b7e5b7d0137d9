"""Candidate MJX solver settings for a `physics=fast` preset: random actions in many
envs per setting (physics_check.random_rollout_finite; no trained policy needed),
counting the envs that reach a simulator fault (non-finite, or an entry beyond
--fault-bound, as in training).

    python experiments/solver_probe.py ENV --solver 1/4 --solver 2/8 [--batch 512]
        [--steps 1000] [--fault-bound 1e3] [--out probe.json]

A setting is ITERATIONS/LS_ITERATIONS; `accurate` is Brax's own.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import jax
from physics_check import random_rollout_finite

from jbtd3 import config, envs, logio


def main(argv=None) -> int:
    p = logio.OneLineParser()
    p.add_argument("env")
    p.add_argument("--solver", action="append", required=True,
                   help="ITERATIONS/LS_ITERATIONS, or accurate (repeatable)")
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--fault-bound", type=float, default=config.Config.fault_bound,
                   help="an |obs| or |reward| entry beyond it is a fault, as in training "
                   "(0: non-finite ones only)")
    p.add_argument("--out", default="", help="a .json file for the rows")
    p.add_argument("--force", action="store_true", help="replace an --out file already there")
    args = p.parse_args(argv)
    problem = args.out and logio.out_file_problem(args.out, ".json", args.force)
    if problem:  # before the minutes of rollouts
        print(f"solver_probe.py: error: {problem}", file=sys.stderr)
        return 2
    bad = [s for s in args.solver if s != "accurate" and not (
        re.fullmatch(r"[1-9]\d{0,3}/[1-9]\d{0,3}", s))]
    problem = (
        f"{args.env!r}: needs a Brax env ({', '.join(config.BRAX_ENVS)})"
        if args.env not in config.BRAX_ENVS
        else f"--solver {bad[0]!r}: expected ITERATIONS/LS_ITERATIONS (1 to 9999 each) or "
        "accurate" if bad
        else "--batch and --steps: expected positive counts" if args.batch <= 0 or args.steps <= 0
        else f"--fault-bound {args.fault_bound:g}: expected a number >= 0"
        if not args.fault_bound >= 0 else "")
    if problem:
        print(f"solver_probe.py: error: {problem}", file=sys.stderr)
        return 2
    rows = []
    for s in args.solver:
        solver = None if s == "accurate" else dict(zip(("iterations", "ls_iterations"),
                                                       map(int, s.split("/"))))
        env = envs.brax_env(args.env, "accurate", solver)
        row = {"solver": dict(env.solver), **random_rollout_finite(
            env, args.batch, args.steps, jax.random.PRNGKey(7), args.fault_bound)}
        print(logio.dumps(row, indent=None), flush=True)
        rows.append(row)
    result = {"env": args.env, "device": jax.devices()[0].device_kind,
              "command": "python experiments/solver_probe.py "
              + " ".join(sys.argv[1:] if argv is None else argv),
              "rows": rows}
    if args.out:
        Path(args.out).write_text(logio.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
