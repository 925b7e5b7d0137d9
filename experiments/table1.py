"""Table 1: BTD3, TD3, DDPG, SAC on the paper's envs, one command.

    python experiments/table1.py                       # the full grid, paper protocol
    python experiments/table1.py --envs hopper,walker2d --algos btd3,td3 num_envs=16
    python experiments/table1.py --aggregate-only      # just rebuild the table

Each (env, algo) is one `python -m jbtd3.run` (all seeds vmapped in one program)
writing to <out>/<env>-<algo>; a finished folder is skipped, a stopped one is
resumed. The table (table1.md, table1.json) reports per cell the paper's
statistic (mean +- std over seeds of each seed's max evaluation), the TD3
paper's (max over time of the seed-mean curve) and the final evaluation; the
best mean per env is bold.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ENVS = ["hopper", "walker2d", "halfcheetah", "ant", "humanoid", "reacher"]
ALGOS = ["btd3", "td3", "ddpg", "sac"]


def run_cell(folder: Path, env: str, algo: str, extra: list[str]) -> int:
    summary = folder / "summary.json"
    if summary.is_file() and json.loads(summary.read_text()).get("complete"):
        return 0
    if (folder / "checkpoint").is_dir():
        cmd = [sys.executable, "-m", "jbtd3.run", f"resume={folder}"]
    else:
        cmd = [sys.executable, "-m", "jbtd3.run", f"env={env}", f"algo={algo}", *extra,
               f"out={folder}"]
    print("+", " ".join(cmd), flush=True)
    return subprocess.call(cmd)


def table(out: Path, envs, algos) -> tuple[str, dict]:
    cells = {}
    for env in envs:
        for algo in algos:
            s = out / f"{env}-{algo}" / "summary.json"
            if s.is_file():
                cells[(env, algo)] = json.loads(s.read_text())
    lines = ["| env | " + " | ".join(algos) + " |", "|---" * (len(algos) + 1) + "|"]
    for env in envs:
        row = [cells.get((env, a)) for a in algos]
        best = max((c["table1_mean"] for c in row if c), default=None)
        texts = []
        for c in row:
            if c is None:
                texts.append("not run")
                continue
            t = f"{c['table1_mean']:.1f} +- {c['table1_std']:.1f}"
            t = f"**{t}**" if c["table1_mean"] == best else t
            texts.append(f"{t}<br>max-of-mean {c['max_of_mean']:.1f}, final "
                         f"{c['final_mean']:.1f}<br>{c['seeds']} seeds x "
                         f"{c['env_steps_per_seed']:,} steps")
        lines.append(f"| {env} | " + " | ".join(texts) + " |")
    data = {f"{e}-{a}": c for (e, a), c in cells.items()}
    return "\n".join(lines) + "\n", data


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--envs", default=",".join(ENVS))
    p.add_argument("--algos", default=",".join(ALGOS))
    p.add_argument("--out", default="experiments/results/table1")
    p.add_argument("--aggregate-only", action="store_true")
    args, extra = p.parse_known_args(argv)
    envs, algos, out = args.envs.split(","), args.algos.split(","), Path(args.out)
    failed = []
    if not args.aggregate_only:
        for env in envs:
            for algo in algos:
                if run_cell(out / f"{env}-{algo}", env, algo, extra) != 0:
                    failed.append(f"{env}-{algo}")
    md, data = table(out, envs, algos)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table1.md").write_text(md)
    (out / "table1.json").write_text(json.dumps(data, indent=1) + "\n")
    print(md)
    if failed:
        print(f"table1: failed cells: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
