"""Figure 4: fixed beta in {0, .25, .5, .75, 1} against learned beta, each env ONE
compiled program of (6 settings x seeds) members (jbtd3/grid.py).

    python experiments/beta_ablation.py --envs hopper,walker2d,halfcheetah,ant \
        seeds=10 num_envs=16 --out experiments/results/fig4

On a discrete env (cartpole, acrobot, *_minatar) the members run bdqn's code
path, beta=0 being clipped double DQN.

Writes per env <out>/<env>/results.json (<env>: your own env's short name, e.g.
my_env.line; eval and beta curves per setting and seed, Table 1 statistics, compile
and wall time, card), and <out>/fig4.png (one panel per env) with <out>/summary.md,
both rebuilt after each env finishes; --aggregate-only rebuilds those two from
the results.json files in --out, running nothing.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from jbtd3 import config, envs, grid, plot, stats

SETTINGS = [("beta=0 (TD3 target)", 0.0, 0.0), ("beta=0.25", 0.25, 0.0), ("beta=0.5", 0.5, 0.0),
            ("beta=0.75", 0.75, 0.0), ("beta=1", 1.0, 0.0), ("learned", 0.5, 0.05)]
# A discrete env runs bdqn's code path (grid.family): beta=0 is clipped double DQN.
DISCRETE_SETTINGS = [("beta=0 (CDQN target)", 0.0, 0.0)] + SETTINGS[1:]


HEADER = ["| env | setting | max eval (mean +- std) | max of mean | final | final beta |",
          "|---" * 6 + "|"]


def table(records: dict) -> list[str]:
    """The summary's table, from the records alone (--aggregate-only rebuilds it
    from results.json)."""
    return HEADER + [
        f"| {env} | {name} | {s['table1_mean']:.1f} +- {s['table1_std']:.1f} | "
        f"{s['max_of_mean']:.1f} | {s['final_mean']:.1f} | "
        f"{np.asarray(s['beta'], float)[:, -1].mean():.3f} |"
        for env, rec in records.items() for name, s in rec["settings"].items()]


def main(argv=None) -> int:
    args, cfgs = grid.parse(argv, "Fig. 4 beta ablation", "experiments/results/fig4")
    if args.aggregate_only:
        return grid.aggregate(args, "beta_ablation.py", "Fig. 4 ablation", table, draw,
                              "fig4.png")
    grids = {env: (cfg, DISCRETE_SETTINGS if cfg.algo in config.DISCRETE_ALGOS else SETTINGS)
             for env, cfg in cfgs.items()}
    problem = grid.memory_problem((c, len(s)) for c, s in grids.values())
    if problem:  # before any grid compiles
        print(f"beta_ablation.py: error: {problem}", file=sys.stderr)
        return 2
    out = Path(args.out)
    command = grid.command("beta_ablation.py", argv)
    records = {}
    for env, (cfg, settings) in grids.items():
        res = grid.run_grid(cfg, settings, cfg.seeds)
        rec = grid.record(env, cfg, res, command)
        for i, (name, _, _) in enumerate(settings):
            rec["settings"][name] = {"eval": res["eval"][i].tolist(),
                                     "beta": res["beta"][i].tolist(),
                                     **stats.summarize(res["eval"][i])}
        records[env] = rec
        text = grid.save(out, env, records, "Fig. 4 ablation", table(records), draw, "fig4.png")
    print(text)
    return 0


def draw(records: dict, path: Path) -> None:
    plt = plot.pyplot()

    fig, axes = plt.subplots(1, len(records), figsize=(5 * len(records), 4), squeeze=False)
    for ax, (env, rec) in zip(axes[0], records.items()):
        steps = np.array(rec["eval_steps"])
        for name, s in rec["settings"].items():
            r = np.asarray(s["eval"], float)
            mu, sd = r.mean(0), r.std(0)
            ax.plot(steps, mu, label=name, lw=2 if name == "learned" else 1.2)
            ax.fill_between(steps, mu - sd / 2, mu + sd / 2, alpha=0.15)
        ax.set(xlabel="env steps", ylabel="eval return",
               title=f"{envs.short_name(env)} ({rec['seeds']} seeds, mean +- std/2)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
