"""Figure 4: fixed beta in {0, .25, .5, .75, 1} against learned beta, as ONE
compiled program: beta and its step size are array leaves of the agent state, so
the grid (settings x seeds) is just a wider vmap axis.

    python experiments/beta_ablation.py env=hopper seeds=10 num_envs=16 \
        --out experiments/results/fig4_hopper

Writes results.json (eval curves per setting and seed, beta curves, Table 1
statistics), summary.md and fig4.png under --out.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jbtd3 import config, parallel, stats
from jbtd3.train import make_train

SETTINGS = [("beta=0 (TD3 target)", 0.0, 0.0), ("beta=0.25", 0.25, 0.0), ("beta=0.5", 0.5, 0.0),
            ("beta=0.75", 0.75, 0.0), ("beta=1", 1.0, 0.0), ("learned", 0.5, 0.05)]


def run_grid(cfg, settings, seeds: int):
    trainer = make_train(cfg)
    n = len(settings) * seeds
    beta0 = np.repeat([s[1] for s in settings], seeds).astype(np.float32)
    lr = np.repeat([s[2] for s in settings], seeds).astype(np.float32)
    keys = parallel.seed_keys(cfg.seed, seeds)
    keys = jax.numpy.concatenate([keys] * len(settings))  # same seeds for every setting

    def init(key, b, r):
        s = trainer.init(key)
        agent = s.agent._replace(beta=b, hyper=s.agent.hyper._replace(beta_lr=r))
        return s._replace(agent=agent)

    t0 = time.perf_counter()
    state = jax.jit(jax.vmap(init))(keys, beta0, lr)
    chunk = jax.jit(jax.vmap(trainer.chunk, in_axes=(0, None)), donate_argnums=0)
    chunk = chunk.lower(state, np.int32(0)).compile()
    compile_s = time.perf_counter() - t0
    rets, betas = [], []
    for c in range(cfg.num_calls):
        state, m, ret = chunk(state, np.int32(c))
        if c < cfg.num_chunks:
            betas.append(np.asarray(m.beta))
        if c >= cfg.eval_slots - 1:
            rets.append(np.asarray(ret).mean(-1))
    wall = time.perf_counter() - t0
    shape = (len(settings), seeds, -1)
    return (np.stack(rets, 1).reshape(shape), np.stack(betas, 1).reshape(shape),
            compile_s, wall, n)


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--out", default="experiments/results/fig4")
    args, rest = p.parse_known_args(argv)
    try:
        cfg = config.resolve(config.parse_overrides(rest))
    except config.ConfigError as e:
        print(f"beta_ablation: error: {e}", file=sys.stderr)
        return 2
    rets, betas, compile_s, wall, n = run_grid(cfg, SETTINGS, cfg.seeds)
    steps = np.arange(rets.shape[2]) * cfg.env_steps_per_chunk
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"env": cfg.env, "seeds": cfg.seeds, "env_steps": int(steps[-1]),
              "device": jax.devices()[0].device_kind, "programs": 1, "members": n,
              "compile_s": compile_s, "wall_s": wall, "command": " ".join(sys.argv),
              "settings": {}}
    lines = [f"Fig. 4 ablation, {cfg.env}, {cfg.seeds} seeds x {steps[-1]:,} steps, one "
             f"program of {n} members on {result['device']} ({wall:.0f} s)\n",
             "| setting | max eval (mean +- std) | final | final beta |", "|---|---|---|---|"]
    for (name, _, _), r, b in zip(SETTINGS, rets, betas):
        s = stats.summarize(r)
        result["settings"][name] = {"eval": r.tolist(), "beta": b.tolist(), **s}
        lines.append(f"| {name} | {s['table1_mean']:.1f} +- {s['table1_std']:.1f} | "
                     f"{s['final_mean']:.1f} | {b[:, -1].mean():.3f} |")
    (out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (name, _, _), r in zip(SETTINGS, rets):
        mu, sd = r.mean(0), r.std(0)
        ax.plot(steps, mu, label=name)
        ax.fill_between(steps, mu - sd / 2, mu + sd / 2, alpha=0.2)
    ax.set(xlabel="env steps", ylabel="eval return", title=f"beta ablation: {cfg.env}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig4.png", dpi=120)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
