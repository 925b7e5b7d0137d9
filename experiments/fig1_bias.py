"""Figure 1: value bias over training. DDPG-style (beta=1), TD3 (beta=0) and BTD3
(learned beta) are one compiled program per env (jbtd3/grid.py); every
--probe-every chunks, --pairs (s, a) pairs per member are drawn from the replay
buffer and their critic estimates (mean of the critics, and their min) are
compared with the discounted return of rolling the current policy out from the
pair's stored simulator state (jbtd3/bias.py).

    python experiments/fig1_bias.py --envs hopper,walker2d,halfcheetah seeds=5 \
        num_envs=16 --out experiments/results/fig1

Writes <out>/<env>/results.json (<env>: your own env's short name, e.g.
my_env.line), <out>/summary.md and <out>/fig1.png, rebuilt after each env
(--aggregate-only rebuilds those two from the results.json files in --out). A probe
also runs after the last training chunk, so the last column of the summary is the
end of training. algo is BTD3's code path (the settings give beta); SAC's soft Q
would not compare with these returns. On a discrete env (cartpole, acrobot,
*_minatar) it is bdqn's: beta=1, 0 and learned, and two more programs run the
one-net baselines dqn (max target) and ddqn (online argmax), the over-estimating end
the question "does bdqn sit between?" needs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from jbtd3 import config, envs, grid, plot

SETTINGS = [("DDPG-style (beta=1)", 1.0, 0.0), ("TD3 (beta=0)", 0.0, 0.0),
            ("BTD3 (learned beta)", 0.5, 0.05)]
# Discrete envs (cartpole, acrobot, MinAtar) run bdqn's code path: two Q nets, a*
# from their online mean; beta=1 is each net on its own target (double DQN with
# two nets), beta=0 clipped double DQN.
DISCRETE_SETTINGS = [("own target (beta=1)", 1.0, 0.0), ("CDQN (beta=0)", 0.0, 0.0),
                     ("BDQN (learned beta)", 0.5, 0.05)]
# ... and the one-net baselines, each its own program (beta plays no role there).
DISCRETE_BASELINES = [("dqn", [("DQN (one net, max)", 1.0, 0.0)]),
                      ("ddqn", [("DDQN (one net, online argmax)", 1.0, 0.0)])]

TITLE = "Fig. 1 bias probe"
HEADER = ["| env | setting | final estimate (mean of critics) | min of critics | true return "
          "| bias (mean - true) |", "|---" * 6 + "|"]


def groups(args, env, cfg):
    """[(Config, settings)]: one compiled program each. Raises config.ConfigError."""
    if cfg.algo not in config.DISCRETE_ALGOS:
        return [(cfg, SETTINGS)]
    return [(grid.config_for(args, env, algo), settings)
            for algo, settings in DISCRETE_BASELINES] + [(cfg, DISCRETE_SETTINGS)]


def main(argv=None) -> int:
    args, cfgs = grid.parse(
        argv, "Fig. 1 value-bias probe", "experiments/results/fig1",
        probe_every=(int, 4, "chunks between probes (a chunk is eval_every env steps)"),
        pairs=(int, 1000, "(s, a) pairs per member and probe"),
        horizon=(int, 1000, "rollout steps (gamma**horizon of the tail is left out)"))
    if args.aggregate_only:
        return grid.aggregate(args, "fig1_bias.py", TITLE, table, draw, "fig1.png")
    if args.probe_every <= 0 or not 0 < args.pairs <= 100_000 or args.horizon <= 0:
        print("fig1_bias.py: error: --probe-every, --pairs and --horizon must be positive, "
              "--pairs at most 100,000 (each pair is an env rolled out --horizon steps)",
              file=sys.stderr)
        return 2
    try:
        plan = {env: groups(args, env, cfg) for env, cfg in cfgs.items()}
        problem = grid.memory_problem((c, len(s)) for progs in plan.values()
                                      for c, s in progs)
        if problem:  # before any grid compiles
            raise config.ConfigError(problem)
    except config.ConfigError as e:
        print(f"fig1_bias.py: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    command = grid.command("fig1_bias.py", argv)
    records = {}
    for env, progs in plan.items():
        rec = None
        for cfg, settings in progs:
            res = grid.run_grid(cfg, settings, cfg.seeds, args.probe_every, args.pairs,
                                args.horizon)
            if rec is None:
                rec = grid.record(env, cfg, res, command, pairs=args.pairs, horizon=args.horizon)
                rec.update(programs=0, members=0, compile_s=0.0, wall_s=0.0)
            rec["programs"] += 1
            for k in ("members", "compile_s", "wall_s"):
                rec[k] += res[k]
            for i, (name, _, _) in enumerate(settings):
                s = {k: res[k][i].tolist() for k in ("q_mean", "q_min", "true_return")}
                s["eval"] = res["eval"][i].tolist()
                s["algo"] = cfg.algo
                rec["settings"][name] = s
        records[env] = rec
        text = grid.save(out, env, records, TITLE, table(records), draw, "fig1.png")
    print(text)
    return 0


def table(records: dict) -> list[str]:
    """The summary's table: each setting's estimates and true return at the last
    probe (the end of training), from the records alone (--aggregate-only rebuilds
    it from results.json)."""
    lines = list(HEADER)
    for env, rec in records.items():
        for name, s in rec["settings"].items():
            qm, qn, tr = (np.asarray(s[k], float)[:, -1].mean()
                          for k in ("q_mean", "q_min", "true_return"))
            lines.append(f"| {env} | {name} | {qm:.1f} | {qn:.1f} | {tr:.1f} | {qm - tr:+.1f} |")
    return lines


def draw(records: dict, path: Path) -> None:
    """Top: estimate (mean of critics) and true return; bottom: their difference,
    with the min-of-critics estimate's dashed."""
    plt = plot.pyplot()

    fig, axes = plt.subplots(2, len(records), figsize=(5 * len(records), 7), squeeze=False)
    for j, (env, rec) in enumerate(records.items()):
        steps = np.array(rec["probe_steps"])
        top, low = axes[0][j], axes[1][j]
        for name, s in rec["settings"].items():
            est, true = np.asarray(s["q_mean"], float), np.asarray(s["true_return"], float)
            (line,) = top.plot(steps, est.mean(0), label=f"{name}: estimate")
            top.plot(steps, true.mean(0), ls=":", color=line.get_color(), label=f"{name}: true")
            bias = est - true
            low.plot(steps, bias.mean(0), color=line.get_color(), label=f"{name}: mean of critics")
            low.fill_between(steps, bias.mean(0) - bias.std(0) / 2, bias.mean(0) + bias.std(0) / 2,
                             color=line.get_color(), alpha=0.15)
            low.plot(steps, (np.asarray(s["q_min"], float) - true).mean(0), ls="--",
                     color=line.get_color(), label=f"{name}: min of critics")
        low.axhline(0.0, color="k", lw=0.8)
        top.set(ylabel="value", title=f"{envs.short_name(env)}: critic estimate vs true return")
        low.set(xlabel="env steps", ylabel="estimate - true (mean +- std/2 over seeds)")
        for ax in (top, low):
            ax.grid(alpha=0.3)
            ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k")
    axes[0][0].legend(fontsize=7)
    axes[1][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
