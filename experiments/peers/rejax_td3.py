"""Peer timing: rejax 0.1.3's TD3 with its tuned brax/hopper settings, on MJX hopper.

    python experiments/peers/rejax_td3.py --seeds 1,10 --steps 65536 --out rejax.json

The settings are those of rejax's configs/brax/hopper.yaml (td3 entry), written out here
because the wheel does not ship its configs; only the backend is set to MJX so that the
simulator is the one jbtd3 uses. Each seed count compiles its own program (vmapped over
seeds, as rejax's README shows); compile and run are timed apart. Run time includes rejax's
own evaluations (128 envs, at eval_freq). Needs: rejax==0.1.3 gymnax==0.0.9 distrax tfp.
"""

from __future__ import annotations

import sys
import time

import jax
import numpy as np

TUNED_HOPPER_TD3 = dict(
    env="brax/hopper",
    env_params=dict(backend="mjx"),
    actor_kwargs=dict(activation="tanh"),
    critic_kwargs=dict(activation="tanh"),
    num_envs=128,
    buffer_size=1048576,
    fill_buffer=8192,
    batch_size=256,
    learning_rate=0.00018789279685460533,
    num_epochs=128,
    gamma=0.995,
    polyak=0.95,
    max_grad_norm=2,
    exploration_noise=0.5,
    target_noise=0.8,
    target_noise_clip=0.5,
    policy_delay=3,
    normalize_observations=True,
)


def import_rejax():
    """rejax, with gymnax's plotting-only imports (seaborn, used by its Pong renderer)
    stubbed where absent: the GPU machine has no seaborn/pandas, and TD3 never draws."""
    import importlib.util
    import types

    for name in ("seaborn",):
        if importlib.util.find_spec(name) is None:
            sys.modules[name] = types.ModuleType(name)
    import rejax

    return rejax


def bench(seeds: int, steps: int, eval_freq: int) -> dict:
    rejax = import_rejax()

    algo = rejax.TD3.create(**TUNED_HOPPER_TD3, total_timesteps=steps, eval_freq=eval_freq)
    train = jax.jit(jax.vmap(algo.train))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    t0 = time.perf_counter()
    compiled = train.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ts, evaluation = compiled(keys)
    jax.block_until_ready(evaluation)
    run_s = time.perf_counter() - t0
    lengths, returns = evaluation
    final = np.asarray(returns)[:, -1].mean(axis=-1)
    return {"seeds": seeds, "steps": steps, "eval_freq": eval_freq, "compile_s": compile_s,
            "run_s": run_s, "env_steps_per_s_per_seed": steps / run_s,
            "env_steps_per_s_total": steps * seeds / run_s,
            "est_1M_steps_s": 1e6 / (steps / run_s),
            "final_eval_return_per_seed": final.tolist()}


def counts(text: str, name: str) -> list[int]:
    """A comma list of positive counts, or ValueError naming the option."""
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        values = []
    if not values or min(values) <= 0:
        raise ValueError(f"{name} {text!r}: expected positive counts, comma-separated")
    return values


def main(argv=None) -> int:
    from jbtd3 import logio

    p = logio.OneLineParser()
    p.add_argument("--seeds", default="1,10")
    p.add_argument("--steps", default="65536", help="env steps per seed count, comma list or one")
    p.add_argument("--eval-freq", type=int, default=32768)
    p.add_argument("--out", default="", help="a .json file for the rows")
    p.add_argument("--force", action="store_true", help="replace an --out file already there")
    a = p.parse_args(argv)
    try:
        seeds, steps = counts(a.seeds, "--seeds"), counts(a.steps, "--steps")
        counts(str(a.eval_freq), "--eval-freq")
        steps = steps * len(seeds) if len(steps) == 1 else steps
        if len(steps) != len(seeds):
            raise ValueError("--steps needs one value or one per seed count")
        problem = a.out and logio.out_file_problem(a.out, ".json", a.force)
        if problem:
            raise ValueError(problem)
        import_rejax()
    except ImportError as e:
        print(f"rejax_td3: error: {e.name or e}: not installed (needs rejax==0.1.3 "
              "gymnax==0.0.9 distrax tfp)", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"rejax_td3: error: {e}", file=sys.stderr)
        return 2
    dev = jax.devices()[0].device_kind
    rows = []
    for s, n in zip(seeds, steps):
        r = bench(s, n, a.eval_freq)
        rows.append(r)
        print(f"{dev} rejax td3 hopper seeds={s}: compile {r['compile_s']:.1f} s, "
              f"{r['env_steps_per_s_per_seed']:,.0f} steps/s per seed, "
              f"{r['env_steps_per_s_total']:,.0f} total, 1M steps in {r['est_1M_steps_s']:.0f} s",
              flush=True)
        if a.out:  # rewrite after each row: a time-out keeps what ran
            with open(a.out, "w") as f:
                f.write(logio.dumps({"device": dev, "jax": jax.__version__,
                                     "command": " ".join(sys.argv),
                                     "config": TUNED_HOPPER_TD3, "rows": rows}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
