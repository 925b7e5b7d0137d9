"""`python -m jbtd3.compare RUN_A RUN_B [--json] [--reps N] [--seed S]`: two runs of one env.

Prints, for each run, the paper's statistic (mean +- std over seeds of each seed's
max evaluation return, and the final evaluation), the interquartile mean (IQM) of
the max and of the final returns with 95% bootstrap intervals, and the probability
of improvement P(A > B) = P(X > Y) + 0.5 P(X = Y) for a seed X of A and a seed Y of
B, of the max and of the final returns, with its interval (Agarwal et al. 2021;
jbtd3.stats). The returns are the seed-mean evaluation returns in metrics*.jsonl at
the env steps every seed of the run reached (as in summary.json; the output names
seeds whose rows end early). A diverged seed (named in summary.json's
non_finite_seeds, or a non-finite evaluation in a row that did not train finitely) is
left out of the paper's statistic and the IQM and ranked below every finite seed in
P(A > B); so is a seed with a non-finite evaluation whose row trained finitely (a
simulator fault, logio.classify_evals), which the output names as such; seeds of
config.json with no rows in the metrics files are left out, and so are rows of seeds
beyond config.json's seeds (a folder's files joined from another run?); the output says
so. Percentile bootstrap
with --reps resamples (default 10000) from --seed (default 0), each run's seeds
resampled on their own. Bad input (a missing or non-run folder, runs of different
envs or episode lengths, no evaluation) gets one line on stderr and exit status 2;
runs of one env under other physics (physics=, or MJX solver settings of another
version) are compared with a note.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from jbtd3 import logio, stats

MAX_REPS = 1_000_000
USAGE = "python -m jbtd3.compare RUN_A RUN_B [--json] [--reps N] [--seed S]"


class CompareError(ValueError):
    pass


def load(folder) -> dict:
    """A run folder's env, algo and evaluation curves [seeds, evals] (logio)."""
    folder = Path(folder)
    hint = logio.group_folder_hint(folder)
    if hint:
        raise CompareError(hint)
    try:
        cfg = logio.read_config(folder)
        rows = logio.read_metrics(folder)
    except logio.RunFolderError as e:
        raise CompareError(str(e)) from None
    if "env" not in cfg or "algo" not in cfg:
        raise CompareError(f"{folder / logio.CONFIG}: no env or algo: not a jbtd3 run")
    rows, extra = logio.config_seed_rows(rows, cfg)
    ev = logio.eval_table(rows)
    if "eval_return" not in ev.metrics or not len(ev.steps):
        raise CompareError(f"{str(folder)!r}: no evaluation that every seed reached "
                           "(metrics*.jsonl)")
    n = logio.config_seeds(cfg)
    missing = sorted(set(range(n)) - set(ev.seeds.tolist())) if n is not None else []
    summary = logio.summary_if_readable(folder)
    diverged, faulted = logio.classify_evals(rows, summary, ev.steps)
    return {"folder": str(folder), "env": cfg["env"], "algo": cfg["algo"], "config": cfg,
            "curves": ev.metrics["eval_return"], "env_steps": int(ev.steps[-1]),
            "missing_seeds": missing, "extra_seeds": extra,
            "cut_short": logio.seeds_cut_short(ev),
            "seed_ids": ev.seeds.tolist(),
            "flagged_seeds": sorted(logio.diverged_seeds(summary or {})),
            "faulted_seeds": sorted(s for s in faulted if s not in diverged),
            "ended": None if summary is None else summary.get("complete", True)}


def run_record(run: dict, reps: int, seed: int) -> dict:
    """One run's statistics: the paper's and the IQM over the seeds that did not
    diverge; per-seed max and final returns of every seed (NaN: diverged)."""
    c = np.asarray(run["curves"], dtype=np.float64)
    ids = run.get("seed_ids", list(range(len(c))))
    flagged = set(run.get("flagged_seeds", []))
    ok = np.isfinite(c).all(axis=1) & np.array([s not in flagged for s in ids], dtype=bool)
    rec = {k: run[k] for k in ("folder", "env", "algo", "env_steps")}
    rec["missing_seeds"] = run.get("missing_seeds", [])
    rec["extra_seeds"] = run.get("extra_seeds", [])
    faulted = set(run.get("faulted_seeds", []))  # non-finite: simulator faults only
    out = [int(s) for s, good in zip(ids, ok) if not good]
    rec.update(seeds=len(c), seeds_used=int(ok.sum()),
               diverged_seeds=[s for s in out if s not in faulted],
               faulted_seeds=[s for s in out if s in faulted])
    if not ok.any():
        raise CompareError(f"{run['folder']!r}: no seed has finite returns")
    s = stats.summarize(c[ok])
    rec["paper"] = {k: s[k] for k in ("table1_mean", "table1_std", "max_of_mean",
                                      "final_mean", "final_std")}
    for k in ("max", "final"):
        every = np.full(len(c), np.nan)
        every[ok] = s[f"per_seed_{k}"]
        rec[f"per_seed_{k}"] = every.tolist()
    r = stats.reliable(s["per_seed_final"], s["per_seed_max"], reps, seed)
    rec["iqm_max"], rec["iqm_final"] = r["iqm_max"], r["iqm_final"]
    return rec


def compare(a: dict, b: dict, reps: int = stats.REPS, seed: int = 0) -> dict:
    """The comparison record of two loaded runs (see the module doc)."""
    if a["env"] != b["env"]:
        raise CompareError(f"runs of different envs ({a['env']} and {b['env']}): "
                           "compare runs of one env")
    task = logio.task_differences([a.get("config", {}), b.get("config", {})])
    if "episode_length" in task:
        raise CompareError(f"runs of different episode lengths ({task['episode_length']}): "
                           "their returns sum over other horizons; compare runs of one task")
    ra, rb = run_record(a, reps, seed), run_record(b, reps, seed)
    poi = {k: stats.improvement_with_ci(stats.lowest_for_diverged(ra[f"per_seed_{k}"]),
                                        stats.lowest_for_diverged(rb[f"per_seed_{k}"]),
                                        reps, seed)
           for k in ("max", "final")}
    notes = []
    for name, r, run in (("A", ra, a), ("B", rb, b)):
        if r["missing_seeds"]:
            m = r["missing_seeds"]
            notes.append(f"{name}: {_seeds(m)} of "
                         f"{r['seeds'] + len(m)} ha{'ve' if len(m) > 1 else 's'} no rows in "
                         "metrics*.jsonl (a process's metrics file missing?) and "
                         f"{'are' if len(m) > 1 else 'is'} left out")
        if r["extra_seeds"]:
            notes.append(f"{name}: " + logio.extra_seeds_note(
                r["extra_seeds"], r["seeds"] + len(r["missing_seeds"])))
        if r["faulted_seeds"]:
            f = r["faulted_seeds"]
            notes.append(f"{name}: {_seeds(f)} of {r['seeds']} ha{'ve' if len(f) > 1 else 's'} "
                         "a non-finite evaluation with finite training (a simulator fault, "
                         "not a divergence): left out of the mean +- std and the IQM, ranked "
                         "below every finite seed in P(A > B), as a diverged seed")
        bad = r["diverged_seeds"]
        if bad:
            notes.append(f"{name}: {_seeds(bad)} of {r['seeds']} diverged (non-finite returns "
                         "or losses): left out of the mean +- std and the IQM, ranked below "
                         "every finite seed in P(A > B)")
        if run.get("cut_short"):
            notes.append(f"{name}: {run['cut_short']}")
        if run.get("ended") is False:
            notes.append(f"{name}: stopped before its total_steps (summary.json)")
    notes += [f"A and B differ in {k} ({v}): not quite one task" for k, v in task.items()]
    if ra["env_steps"] != rb["env_steps"]:
        notes.append(f"A reached {ra['env_steps']:,} env steps per seed, B {rb['env_steps']:,}: "
                     "unequal training")
    return {"a": ra, "b": rb, "p_a_over_b": poi, "notes": notes,
            "bootstrap": {"reps": reps, "seed": seed, "level": stats.LEVEL,
                          "method": "percentile", "iqm_trim": stats.TRIM}}


def _seeds(ids: list[int]) -> str:
    return f"seed{'s' * (len(ids) > 1)} {', '.join(map(str, ids))}"


def _ci(d: dict) -> str:
    lo, hi = (f"{v:.1f}" if math.isfinite(v) else "n/a" for v in (d["low"], d["high"]))
    return f"{d['value']:.1f} [{lo}, {hi}]"


def _p(d: dict) -> str:
    lo, hi = (f"{v:.2f}" if math.isfinite(v) else "n/a" for v in (d["low"], d["high"]))
    return f"{d['value']:.2f} [{lo}, {hi}]"


def _count(r: dict) -> str:
    n = r["seeds"]
    text = f"{n} seed{'s' * (n != 1)}"
    return text + (f" ({n - r['seeds_used']} diverged)" if r["seeds_used"] < n else "")


def text(rec: dict) -> str:
    a, b = rec["a"], rec["b"]
    lines = [f"{n}: {r['folder']}  {r['algo']} on {r['env']}, {_count(r)}, "
             f"{r['env_steps']:,} env steps per seed" for n, r in (("A", a), ("B", b))]
    rows = [("", "A", "B"),
            ("paper: max eval, mean +- std", *(f"{r['paper']['table1_mean']:.1f} +- "
                                                f"{r['paper']['table1_std']:.1f}" for r in (a, b))),
            ("final eval, mean +- std", *(f"{r['paper']['final_mean']:.1f} +- "
                                          f"{r['paper']['final_std']:.1f}" for r in (a, b))),
            ("IQM of max returns [95% CI]", _ci(a["iqm_max"]), _ci(b["iqm_max"])),
            ("IQM of final returns [95% CI]", _ci(a["iqm_final"]), _ci(b["iqm_final"]))]
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    lines.append("")
    lines += [f"{r[0]:<{w[0]}}  {r[1]:>{w[1]}}  {r[2]:>{w[2]}}".rstrip() for r in rows]
    p = rec["p_a_over_b"]
    bs = rec["bootstrap"]
    lines += ["", f"P(A > B), max returns [95% CI]    {_p(p['max'])}",
              f"P(A > B), final returns [95% CI]  {_p(p['final'])}",
              f"(percentile bootstrap, {bs['reps']:,} resamples of each run's seeds, seed "
              f"{bs['seed']}; P(A > B) = P(X > Y) + 0.5 P(X = Y), X a seed of A, Y of B)"]
    lines += [f"note: {n}" for n in rec["notes"]]
    return "\n".join(lines)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise CompareError(message)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = _Parser(prog="python -m jbtd3.compare", usage=USAGE,
                description="Compare two run folders of one env (jbtd3.stats).")
    p.add_argument("run_a", metavar="RUN_A", help="run folder A (written by jbtd3.run)")
    p.add_argument("run_b", metavar="RUN_B", help="run folder B")
    p.add_argument("--json", action="store_true", help="print the record as JSON")
    p.add_argument("--reps", type=int, default=stats.REPS, help="bootstrap resamples")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the bootstrap")
    try:
        args = p.parse_args(argv)
        if not 10 <= args.reps <= MAX_REPS:
            raise CompareError(f"--reps {args.reps}: must be from 10 to {MAX_REPS:,}")
        if args.seed < 0:
            raise CompareError(f"--seed {args.seed}: must be >= 0")
        rec = compare(load(args.run_a), load(args.run_b), args.reps, args.seed)
    except SystemExit as e:  # --help
        return e.code if isinstance(e.code, int) else 0
    except CompareError as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"jbtd3.compare: error: {msg}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"jbtd3.compare: error: out of memory for --reps {args.reps:,}: pass fewer",
              file=sys.stderr)
        return 2
    print(logio.dumps(rec, indent=1) if args.json else text(rec))
    return 0


if __name__ == "__main__":
    from jbtd3 import logio as _logio

    _logio.cli_exit(main)
