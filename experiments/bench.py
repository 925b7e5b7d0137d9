"""Throughput benchmark: compile time, steady-state env steps/s and gradient
updates/s, per seed and in total, for several seed counts
(on the devices `jbtd3.run` would use).

    python experiments/bench.py env=hopper arch=td3 num_envs=16 --seeds 1,10,100 \
        --chunks 3 --out bench.json

Any key=value is a Config override. Each seed count compiles its own program,
built as `jbtd3.run` builds it (`parallel.programs`, seeds sharded over
`devices=`, keys from `parallel.seed_keys`, so seed i is the CLI's seed i); the
first chunk call is excluded from the timing, then `--chunks` training chunks are
timed. Writes JSON and a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import numpy as np

from jbtd3 import config, parallel
from jbtd3.train import make_train


def bench_one(cfg, seeds: int, chunks: int) -> dict:
    trainer = make_train(cfg)
    layout = parallel.make_layout(seeds, parallel.resolve_devices(cfg.devices))
    t0 = time.perf_counter()
    init, chunk = parallel.programs(trainer, layout)
    state = init(parallel.seed_keys(cfg.seed, layout.padded))
    chunk = chunk.lower(state, np.int32(0)).compile()
    compile_s = time.perf_counter() - t0
    state, _, ret = chunk(state, np.int32(0))
    jax.block_until_ready(ret)
    times = []
    for c in range(1, chunks + 1):
        t = time.perf_counter()
        state, m, ret = chunk(state, np.int32(c))
        jax.block_until_ready(ret)
        times.append(time.perf_counter() - t)
    # chunk 1 contains the warm-up: report the median of the learning chunks
    dt = float(np.median(times[1:] if len(times) > 1 else times))
    steps = cfg.env_steps_per_chunk
    return {
        "seeds": seeds, "compile_s": compile_s, "chunk_s": times,
        "env_steps_per_s_per_seed": steps / dt, "env_steps_per_s_total": steps * seeds / dt,
        "updates_per_s_total": steps * seeds / dt,  # UTD 1: one update per env step
        "us_per_update_step": dt / steps * 1e6,
        "est_1M_steps_s": 1e6 / (steps / dt),
        "finite": bool(np.all(np.asarray(parallel.gather(m.finite))[:seeds])),
        "devices": 1 if layout.mesh is None else layout.mesh.size, "seeds_run": layout.padded,
    }


def seed_counts(text: str) -> list[int]:
    """'1,10,100' -> [1, 10, 100]; argparse reports anything else in one line."""
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        counts = []
    if not counts or min(counts) <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive counts like 1,10,100")
    return counts


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", default="1,10", type=seed_counts,
                   help="comma list of positive seed counts")
    p.add_argument("--chunks", type=int, default=3)
    p.add_argument("--out", default="")
    args, rest = p.parse_known_args(argv)
    try:
        cfg = config.resolve(config.parse_overrides(rest))
        parallel.resolve_devices(cfg.devices)
    except (config.ConfigError, ValueError) as e:
        print(f"bench: error: {e}", file=sys.stderr)
        return 2
    dev = jax.devices()[0].device_kind
    rows = []
    for s in args.seeds:
        r = bench_one(cfg, s, args.chunks)
        rows.append(r)
        print(f"{dev} {cfg.env} {cfg.algo} arch={cfg.arch} num_envs={cfg.num_envs} seeds={s:4d}: "
              f"compile {r['compile_s']:5.1f} s, {r['env_steps_per_s_per_seed']:9,.0f} steps/s "
              f"per seed, {r['env_steps_per_s_total']:10,.0f} total, "
              f"{r['us_per_update_step']:6.1f} us/step, 1M steps in {r['est_1M_steps_s']:5.0f} s",
              flush=True)
    result = {"device": dev, "jax": jax.__version__, "command": " ".join(sys.argv),
              "config": {k: v for k, v in vars(cfg).items()}, "rows": rows}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2, default=str)
        md = ["| seeds | compile s | env steps/s per seed | total | us/step | 1M steps s |",
              "|---|---|---|---|---|---|"]
        md += [f"| {r['seeds']} | {r['compile_s']:.1f} | {r['env_steps_per_s_per_seed']:,.0f} | "
               f"{r['env_steps_per_s_total']:,.0f} | {r['us_per_update_step']:.1f} | "
               f"{r['est_1M_steps_s']:.0f} |" for r in rows]
        with open(args.out.replace(".json", ".md"), "w") as f:
            head = f"{dev}, jax {jax.__version__}: `{' '.join(sys.argv)}`\n\n"
            f.write(head + "\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
