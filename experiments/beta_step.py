"""The paper's literal beta step against the normalized one (docs/algorithm.md 4.2),
both learned, as ONE compiled program per env (jbtd3/grid.py): which keeps
beta off the bounds, and which learns better.

    python experiments/beta_step.py --envs hopper,walker2d seeds=10 num_envs=16 \
        --out experiments/results/beta_step

Writes <out>/<env>/results.json (<env>: your own env's short name, e.g.
my_env.line), <out>/summary.md and <out>/beta_step.png (beta and eval return over
training, one column per env), rebuilt after each env; --aggregate-only
rebuilds those two from the results.json files in --out, running nothing. "Time
at a bound" counts chunk ends from each seed's first beta update on. Per env,
P(normalized > literal) of the final and of the max returns with 95% bootstrap
intervals (jbtd3.stats).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from jbtd3 import envs, grid, plot, stats

SETTINGS = [("literal step", 0.5, 0.05, "literal"), ("normalized step", 0.5, 0.05, "normalized")]


def at_bounds(beta: np.ndarray, start: float = 0.5, tol: float = 1e-3) -> float:
    """Fraction of chunk ends with beta within tol of 0 or 1, over [seeds, chunks],
    counting each seed from its first chunk whose beta has left `start` (warm-up
    and the chunks before the first beta update are left out)."""
    hits, total = 0, 0
    for b in np.asarray(beta):
        moved = np.flatnonzero(np.abs(b - start) > 1e-6)
        if moved.size:
            b = b[moved[0]:]
            hits += int(np.sum((b <= tol) | (b >= 1 - tol)))
            total += b.size
    return hits / max(total, 1)


IMPROVEMENT = ("P(X > Y): P(x > y) + 0.5 P(x = y) for a seed x of setting X and y of Y "
               "(jbtd3.stats), 95% bootstrap interval over seeds.")


def improvement(a: dict, b: dict) -> dict:
    """{"final", "max"}: P(a seed of setting a > one of b) of the final and of the max
    eval returns, each {"value", "low", "high"} (jbtd3.stats); a diverged seed (NaN,
    or null as JSON writes it) ranks below every finite one, as in table1 and compare."""
    return {k: stats.improvement_with_ci(stats.lowest_for_diverged(_floats(a[f"per_seed_{k}"])),
                                         stats.lowest_for_diverged(_floats(b[f"per_seed_{k}"])))
            for k in ("final", "max")}


HEADER = ["| env | beta step | time at a bound | final beta (mean +- std) | max eval "
          "(mean +- std) | final eval (mean +- std) |", "|---" * 6 + "|"]


def table(records: dict) -> list[str]:
    """The summary's table and notes, from the records alone (--aggregate-only
    rebuilds them from results.json); P(normalized > literal) as the record holds
    it, computed where it lacks it."""
    lines, notes = list(HEADER), []
    for env, rec in records.items():
        for name, s in rec["settings"].items():
            b = np.asarray(s["beta"], float)
            lines.append(f"| {env} | {name} | {s['at_bounds']:.0%} | {b[:, -1].mean():.3f} +- "
                         f"{b[:, -1].std():.3f} | {s['table1_mean']:.1f} +- "
                         f"{s['table1_std']:.1f} | {s['final_mean']:.1f} +- "
                         f"{s['final_std']:.1f} |")
        p = rec.get("normalized_over_literal") or improvement(  # (older results lack it)
            rec["settings"]["normalized step"], rec["settings"]["literal step"])
        notes.append(f"{env}: P(normalized > literal step), final / max returns: "
                     + " / ".join(stats.interval_text(p[k], 2) for k in ("final", "max")))
    return lines + ["", *notes, "", IMPROVEMENT]


def _floats(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], float)


def main(argv=None) -> int:
    args, cfgs = grid.parse(argv, "literal vs normalized beta step",
                            "experiments/results/beta_step")
    if args.aggregate_only:
        return grid.aggregate(args, "beta_step.py", "Beta step", table, draw, "beta_step.png")
    problem = grid.memory_problem((c, len(SETTINGS)) for c in cfgs.values())
    if problem:  # before any grid compiles
        print(f"beta_step.py: error: {problem}", file=sys.stderr)
        return 2
    out = Path(args.out)
    command = grid.command("beta_step.py", argv)
    records = {}
    for env, cfg in cfgs.items():
        res = grid.run_grid(cfg, SETTINGS, cfg.seeds)
        rec = grid.record(env, cfg, res, command)
        for i, (name, *_) in enumerate(SETTINGS):
            b = res["beta"][i]
            rec["settings"][name] = {"eval": res["eval"][i].tolist(), "beta": b.tolist(),
                                     "at_bounds": at_bounds(b), **stats.summarize(res["eval"][i])}
        rec["normalized_over_literal"] = improvement(rec["settings"]["normalized step"],
                                                     rec["settings"]["literal step"])
        records[env] = rec
        text = grid.save(out, env, records, "Beta step", table(records), draw, "beta_step.png")
    print(text)
    return 0


def draw(records: dict, path: Path) -> None:
    plt = plot.pyplot()

    fig, axes = plt.subplots(2, len(records), figsize=(5 * len(records), 7), squeeze=False)
    for j, (env, rec) in enumerate(records.items()):
        steps = np.array(rec["eval_steps"])
        for name, s in rec["settings"].items():
            b, r = np.asarray(s["beta"], float), np.asarray(s["eval"], float)
            chunk_steps = steps[1:1 + b.shape[1]]
            axes[0][j].plot(chunk_steps, b.mean(0), label=name)
            axes[0][j].fill_between(chunk_steps, b.mean(0) - b.std(0) / 2,
                                    b.mean(0) + b.std(0) / 2, alpha=0.2)
            axes[1][j].plot(steps, r.mean(0), label=name)
            axes[1][j].fill_between(steps, r.mean(0) - r.std(0) / 2, r.mean(0) + r.std(0) / 2,
                                    alpha=0.2)
        axes[0][j].set(title=f"{envs.short_name(env)}: beta", ylim=(-0.02, 1.02))
        axes[1][j].set(title=f"{envs.short_name(env)}: eval return", xlabel="env steps")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
