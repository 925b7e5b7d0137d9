"""Table 1: BTD3, TD3, DDPG, SAC on the paper's envs, one command.

    python experiments/table1.py                       # the full grid, paper protocol
    python experiments/table1.py --envs hopper,walker2d --algos btd3,td3 num_envs=16
    python experiments/table1.py --aggregate-only      # just rebuild the table

Each (env, algo) is one `python -m jbtd3.run` (all seeds vmapped in one program)
writing to <out>/<env>-<algo> (<env> an own env's envs.short_name), except the
algorithms of --together (one code path, e.g. btd3,td3): per env they are ONE
program, `jbtd3.run algo=btd3,td3`, writing <out>/<env>-btd3+td3/<algo> (the same
numbers as separate runs). The default, auto, is btd3,td3 on a GPU or TPU, where the
second algorithm rides in the first one's small kernels, and "" (every cell alone)
on a CPU, where the group was measured slower than two runs (NOTES.md 9). A finished
folder is skipped, a stopped one is resumed (one without a checkpoint, e.g. killed
while it compiled, is one line naming the folder to remove); a Ctrl-C stops the
running cell after its chunk and checkpoint, and the same command goes on from
there. One started with other learning keys than those asked for now
(config.learning_differences) is refused in one line before any cell runs, and no
table is written (never a table of other settings than those asked for).
--aggregate-only rebuilds the table from whatever is there. The table (table1.md,
table1.json) reports per cell the paper's statistic (mean +- std over seeds of each
seed's max evaluation), the TD3 paper's (max over time of the seed-mean curve) and
the final evaluation; the best mean per env is bold. Beside them (Agarwal et al.
2021, jbtd3.stats): the interquartile mean of the max and of the final returns with
95% bootstrap intervals per cell, and P(BTD3 > baseline) per env and over all envs
(seeds resampled within each env), of the final and of the max returns. A cell
stopped short of its total_steps is marked "(stopped)", and its env gets a note of
unequal training; cells of different devices (aggregated from several machines) get a
note naming each one's. From the same run folders: fig3.png (learning curves, mean over
seeds with half-std shading, uniform filter of 15 (narrower for runs of fewer than
120 evaluations: a eighth of their length), every algorithm, a panel per env) and
fig2.png (BTD3's beta, mean over seeds, per env).
"""

from __future__ import annotations

import functools
import glob
import math
import signal
import subprocess
import sys
from pathlib import Path

from jbtd3 import config, logio, plot
from jbtd3 import envs as envs_lib  # (main's local `envs` is the --envs list)

ENVS = ["hopper", "walker2d", "halfcheetah", "ant", "humanoid", "reacher"]
ALGOS = ["btd3", "td3", "ddpg", "sac"]
STOPPED = {128 + signal.SIGINT: "Ctrl-C", 128 + signal.SIGTERM: "SIGTERM",
           128 + signal.SIGHUP: "SIGHUP"}  # call's exit statuses after a signal


def groups(out: Path, env: str) -> dict[str, list[str]]:
    """The group folders of env under out: {folder name: its algorithms}."""
    short = envs_lib.short_name(env)
    found = {g.name: g.name[len(short) + 1:].split("+")
             for g in sorted(out.glob(f"{glob.escape(short)}-*+*")) if g.is_dir()}
    # only names of algorithms after the dash: point-2d.line-btd3+td3 is the own env
    # point-2d.py:line's group, not point's
    return {g: a for g, a in found.items() if all(x in config.ALGOS for x in a)}


def cell_folder(out: Path, env: str, algo: str) -> Path:
    """Where cell (env, algo) lives: <out>/<env>-<algo>, or <algo> inside a group
    folder <out>/<env>-<a>+<b>... that ran it together with others; the first of
    them with a summary, else the first that exists. <env> is envs.short_name(env):
    your own env's folder is inside out as well (env=path/to/file.py:factory)."""
    found = [out / f"{envs_lib.short_name(env)}-{algo}"] + [
        out / g / algo for g, a in groups(out, env).items() if algo in a]
    return next((f for f in found if (f / logio.SUMMARY).is_file()),
                next((f for f in found if f.exists()), found[0]))


@functools.cache
def backend() -> tuple[str, int]:
    """JAX's backend here and its device count (("", 0) if JAX fails): asked once,
    in a short-lived process, so that this one never holds the device (or its
    memory) while the cells run."""
    r = subprocess.run([sys.executable, "-c", "import jax; "
                        "print(jax.default_backend(), jax.device_count())"],
                       capture_output=True, text=True, timeout=600)
    words = r.stdout.split()[-2:] if r.returncode == 0 else []
    return (words[0], int(words[1])) if len(words) == 2 and words[1].isdigit() else ("", 0)


def accelerator() -> bool:
    """Whether JAX here runs on a GPU or TPU (backend)."""
    return backend()[0] not in ("cpu", "")


def cell_runs(folder: Path, algo: str) -> list[Path]:
    """The run folders of a cell folder: itself, or one per algorithm of a group."""
    names = algo.split(",")
    return [folder] if len(names) == 1 else [folder / a for a in names]


def differences(folder: Path, env: str, algo: str, extra: list[str]) -> str:
    """'' when the cell's run folders were started with the config asked for now
    (keys that change what is learned: config.learning_differences), or not yet;
    else the first difference, as 'key=value (asked: value)', or that a folder's
    settings cannot be read back (no readable config.json, or a file)."""
    overrides = config.parse_overrides(extra)
    for f, name in zip(cell_runs(folder, algo), algo.split(",")):
        if not f.exists() or (f.is_dir() and not any(f.iterdir())):
            continue  # not started: nothing to compare
        try:
            ran = config.from_record(logio.read_config(f))
        except (logio.RunFolderError, config.ConfigError, KeyError, TypeError):
            # (results whose settings cannot be read back are not the table asked for)
            return ("settings that cannot be read back (a file where its run folder belongs)"
                    if not f.is_dir() else "settings that cannot be read back (no readable "
                    f"{logio.CONFIG})")
        differ = config.learning_differences(
            config.resolve({**overrides, "env": env, "algo": name}), ran)
        if differ:
            return differ[0]
    return ""


def run_cell(folder: Path, env: str, algo: str, extra: list[str]) -> int:
    """One `jbtd3.run` into folder (algo may be a comma list: one program, one
    subfolder per algorithm); skipped when finished, resumed when stopped; a folder
    without a checkpoint to resume from is one line naming it. Its exit status: 130
    after a Ctrl-C (see call)."""
    done = cell_runs(folder, algo)
    try:
        if all(logio.read_summary(f).get("complete") for f in done):
            return 0
    except logio.RunFolderError:  # not run yet, or stopped before its summary
        pass
    if (folder / "checkpoint").is_dir() or logio.checkpoint_recoverable(folder):
        # (the second: killed while it replaced its checkpoint; the resume mends it)
        keep = [x for x in extra if x.split("=")[0] in config.RESUME_KEYS
                and not x.startswith(("resume=", "total_steps="))]
        cmd = [sys.executable, "-m", "jbtd3.run", f"resume={folder}", *keep]
    else:
        if folder.is_dir() and only_configs(folder):  # killed (-9) while compiling, or
            # compiling now in another process: not removed here, so never a live run's
            print(f"table1.py: error: {folder} holds only the config of a run that left no "
                  "results (killed while it compiled, or still compiling elsewhere): once "
                  "no run uses it, remove that folder to rerun the cell", file=sys.stderr)
            return 1
        if folder.exists():
            print(f"table1.py: error: {folder} holds a stopped run without a checkpoint to "
                  "resume from (killed, or its checkpoint removed): remove that folder to "
                  "rerun the cell", file=sys.stderr)
            return 1
        cmd = [sys.executable, "-m", "jbtd3.run", f"env={env}", f"algo={algo}", *extra,
               f"out={folder}"]
    print("+", " ".join(cmd), flush=True)
    return call(cmd)


def only_configs(folder: Path) -> bool:
    """Whether every file under folder is a config.json (what a new run writes
    before anything else), so that removing it loses no results."""
    return all(p.is_dir() and not p.is_symlink() or p.name == "config.json"
               for p in folder.rglob("*"))


def call(cmd: list[str]) -> int:
    """cmd's exit status, run as a child that this process hands each Ctrl-C
    (SIGINT), SIGTERM and SIGHUP to while it waits: after a Ctrl-C jbtd3.run stops
    after its chunk, keeping a checkpoint (after a second: at once, keeping the
    last). 128 + the signal's number once the child has ended after one (130 for a
    Ctrl-C). subprocess.call would kill the child a quarter second after a Ctrl-C,
    before its checkpoint. The child has a process group of its own, so that a
    Ctrl-C at the terminal (or `timeout`'s signal to the group) reaches it once,
    from here."""
    child = subprocess.Popen(cmd, process_group=0)
    got = []

    def hand_on(signum, frame):
        got.append(signum)
        child.send_signal(signum)

    kinds = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {k: signal.signal(k, hand_on) for k in kinds}
    try:
        code = child.wait()
    finally:
        for k, handler in previous.items():
            signal.signal(k, handler)
    return 128 + got[0] if got else code


def table(out: Path, envs, algos, reps: int = 10_000, seed: int = 0) -> tuple[str, dict]:
    """table1.md and table1.json from the cells' summary.json. Per cell: the paper's
    statistic (best mean per env bold), max-of-mean, final, and the IQM of the max
    and of the final returns with 95% bootstrap intervals; then
    P(BTD3 > baseline) per env and over all envs (seeds resampled within each env
    and algorithm), of the final and of the max returns (jbtd3.stats)."""
    from jbtd3 import stats

    ci = stats.interval_text
    cells, started = {}, set()
    for env in envs:
        for algo in algos:
            folder = cell_folder(out, env, algo)
            if (folder / logio.SUMMARY).is_file():
                cells[(env, algo)] = cell_summary(folder)
            elif folder.exists():  # stopped before its first evaluation (or running)
                started.add((env, algo))
    for c in cells.values():
        diverged_as_nan(c)
        c["iqm"] = stats.reliable(c["per_seed_final"], c["per_seed_max"], reps, seed)
    lines = ["| env | " + " | ".join(algos) + " |", "|---" * (len(algos) + 1) + "|"]
    for env in envs:
        row = [cells.get((env, a)) for a in algos]
        ended = [c for c in row if c and not stopped(c)] or [c for c in row if c]
        means = [headline(c)[0] for c in ended]  # a stopped cell's number is bold only
        best = max(filter(math.isfinite, means), default=None)  # where no cell of the env ended
        texts = []
        for a, c in zip(algos, row):
            if c is None:
                texts.append("no evaluation yet" if (env, a) in started else "not run")
                continue
            mean, std = headline(c)
            t = f"{mean:.1f} +- {std:.1f}"
            t = f"**{t}**" if mean == best else t
            r = c["iqm"]
            used = "" if r["seeds_used"] == c["seeds"] else f" ({r['seeds_used']} finite)"
            texts.append(f"{t}<br>max-of-mean {c['max_of_mean']:.1f}, final "
                         f"{c['final_mean']:.1f}<br>IQM max {ci(r['iqm_max'], 1)}<br>"
                         f"IQM final {ci(r['iqm_final'], 1)}<br>{c['seeds']} seeds{used} x "
                         f"{c['env_steps_per_seed']:,} steps"
                         + (" (stopped)" if stopped(c) else ""))
        lines.append(f"| {env} | " + " | ".join(texts) + " |")
    lines += ["", "Mean +- std over seeds of each seed's max evaluation return (the paper's "
              "statistic); IQM: interquartile mean over seeds with a 95% percentile-bootstrap "
              f"interval ({reps:,} resamples, seed {seed})."]
    lines += [f"\nNote: {n}" for n in unequal(cells, envs, algos) + devices(cells)]
    data = {f"{e}-{a}": c for (e, a), c in cells.items()}
    poi = improvement(cells, envs, algos, reps, seed)
    if poi:
        base = list(poi["over"])
        lines += ["", "P(BTD3 > baseline): P(X > Y) + 0.5 P(X = Y) for a seed X of BTD3 and Y "
                  "of the baseline, of the final (and the max) returns, 95% interval, a "
                  "diverged seed ranked below every finite one; 'all envs': the mean over "
                  "envs, seeds resampled within each env.", "",
                  "| env | " + " | ".join(base) + " |", "|---" * (len(base) + 1) + "|"]
        for env in [*envs, "all envs"]:
            key = "all_envs" if env == "all envs" else env
            texts = [(f"{ci(d['final'], 2)}<br>(max {ci(d['max'], 2)})" if d else "")
                     for d in (poi["over"][b].get(key) for b in base)]
            if any(texts):
                lines.append(f"| {env} | " + " | ".join(texts) + " |")
        data["probability_of_improvement"] = poi
    return "\n".join(lines) + "\n", data


def cell_summary(folder: Path) -> dict:
    """A cell's summary.json; RunFolderError where it lacks what the table reads (the
    per-seed max and final returns, one number per seed, and its step count)."""
    c = dict(logio.read_summary(folder))
    seeds = c.get("seeds")
    if not (isinstance(seeds, int) and seeds > 0 and all(
            isinstance(c.get(k), list) and len(c[k]) == seeds
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in c[k])
            for k in ("per_seed_max", "per_seed_final"))
            and isinstance(c.get("env_steps_per_seed"), int)):
        raise logio.RunFolderError(f"{folder / logio.SUMMARY}: not a run's summary (it "
                                   "needs seeds, per_seed_max, per_seed_final and "
                                   "env_steps_per_seed)")
    return c


def headline(summary: dict) -> tuple[float, float]:
    """A cell's paper statistic (mean, population std) over the seeds whose max is
    finite, as its IQM: every seed, or the others where some diverged (NaN from
    diverged_as_nan; the run's table1_*_finite_seeds) or, in a cell run before
    jbtd3 left an episode of non-finite physics out of its evaluation's mean, one of
    its evaluations came back NaN. NaN where none is finite."""
    from jbtd3 import stats

    x = stats.finite(summary["per_seed_max"])
    return (float(x.mean()), float(x.std())) if len(x) else (math.nan, math.nan)


def diverged_as_nan(summary: dict) -> None:
    """NaN, in a cell's per_seed_max and per_seed_final, for each seed the run named
    in non_finite_seeds (its losses or parameters diverged, whatever its returns)."""
    for s in logio.diverged_seeds(summary):
        for k in ("per_seed_max", "per_seed_final"):
            if s < len(summary[k]):
                summary[k][s] = float("nan")


def unequal(cells: dict, envs, algos) -> list[str]:
    """A line per env whose cells trained unequally: a cell stopped before its
    total_steps (time_limit, Ctrl-C), or cells of different env steps per seed."""
    notes = []
    for env in envs:
        row = {a: cells[(env, a)] for a in algos if (env, a) in cells}
        steps = {c["env_steps_per_seed"] for c in row.values()}
        if any(map(stopped, row.values())) or len(steps) > 1:
            reached = ", ".join(f"{a} {c['env_steps_per_seed']:,}"
                                + (" (stopped)" if stopped(c) else "")
                                for a, c in row.items())
            notes.append(f"{env}: unequal training, env steps per seed: {reached}; its "
                         "numbers and P(BTD3 > baseline) do not compare like with like "
                         "(the same command resumes a stopped cell).")
    return notes


def devices(cells: dict) -> list[str]:
    """One line where the cells ran on different kinds of device (cells aggregated
    from several machines' runs), naming each device's cells; none otherwise."""
    by = {}
    for (env, algo), c in cells.items():
        by.setdefault(c.get("device") or "an unnamed device", []).append(f"{env} {algo}")
    if len(by) < 2:
        return []
    named = "; ".join(f"{d}: {', '.join(v)}" for d, v in sorted(by.items()))
    return [f"the cells ran on different devices ({named}); returns compare, wall times "
            "do not."]


def stopped(summary: dict) -> bool:
    """Whether a cell's run stopped before its total_steps (a summary of before
    the "complete" record counts as ended)."""
    return summary.get("complete") is False


def improvement(cells: dict, envs, algos, reps: int, seed: int) -> dict:
    """{"over": {baseline: {env: {"final", "max"}, "all_envs": ...}}, "bootstrap"} of
    BTD3 over each other algorithm, on the envs where both ran, a diverged seed
    ranked below every finite one (empty without a BTD3 cell)."""
    from jbtd3 import stats

    over = {}
    for b in algos:
        if b == "btd3":
            continue
        both = [e for e in envs if (e, "btd3") in cells and (e, b) in cells]
        if not both:
            continue
        res = {}
        for kind in ("final", "max"):
            xs = [stats.lowest_for_diverged(cells[(e, "btd3")][f"per_seed_{kind}"])
                  for e in both]
            ys = [stats.lowest_for_diverged(cells[(e, b)][f"per_seed_{kind}"]) for e in both]
            keep = [k for k, (x, y) in enumerate(zip(xs, ys)) if x.size and y.size]
            for k in keep:
                res.setdefault(both[k], {})[kind] = stats.improvement_with_ci(
                    xs[k], ys[k], reps, seed)
            if len(keep) > 1:
                res.setdefault("all_envs", {})[kind] = stats.improvement_with_ci(
                    [xs[k] for k in keep], [ys[k] for k in keep], reps, seed)
                res["all_envs"]["envs"] = [both[k] for k in keep]
        over[b] = res
    if not over:
        return {}
    return {"over": over, "bootstrap": {"reps": reps, "seed": seed, "level": stats.LEVEL,
                                        "method": "percentile", "stratified_by": "env"}}


def figures(out: Path, envs, algos, width: int = 15) -> list[Path]:
    """fig3.png (returns) and fig2.png (BTD3 beta) from the cells that have evaluations."""
    plt = plot.pyplot()

    runs = {}
    for e in envs:
        for a in algos:
            folder = cell_folder(out, e, a)
            if not folder.exists():
                continue
            try:  # e.g. a cell stopped before its first evaluation: no rows yet
                runs[(e, a)] = plot.load_run(folder)
            except plot.PlotError as err:
                print(f"table1.py: note: the figures leave out {err}", file=sys.stderr)
    envs = [e for e in envs if any((e, a) in runs for a in algos)]
    if not envs:
        return []
    written = []
    fig3, ax3 = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.6), squeeze=False)
    fig2, ax2 = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.2), squeeze=False)
    for j, env in enumerate(envs):
        widths = []
        for algo in algos:
            run = runs.get((env, algo))
            if run is None:
                continue
            mean, std = plot.seed_stats(plot.finite_values(run, "eval_return"))
            n = min(width, max(1, len(mean) // 8))  # short runs: a narrower window,
            n -= n % 2 == 0  # odd: centred (an even window lags half an evaluation)
            widths.append(n)
            mean, std = plot.smooth(mean, n), plot.smooth(std, n)
            (line,) = ax3[0][j].plot(run["steps"], mean, label=algo)
            ax3[0][j].fill_between(run["steps"], mean - std / 2, mean + std / 2,
                                   color=line.get_color(), alpha=0.2)
            beta = run["metrics"].get("beta")
            if algo == "btd3" and beta is not None:
                b, bs = plot.seed_stats(plot.finite_values(run, "beta"))
                ax2[0][j].plot(run["steps"], b, color="C0")
                ax2[0][j].fill_between(run["steps"], b - bs / 2, b + bs / 2, alpha=0.2)
        name = envs_lib.short_name(env)  # (a file's env: not its whole path)
        n = "-".join(map(str, sorted({min(widths), max(widths)})))  # cells of unequal length
        ax3[0][j].set(title=f"{name} (uniform filter {n})", xlabel="env steps",
                      ylabel="eval return")
        ax2[0][j].set(title=f"{name}: BTD3 beta", xlabel="env steps", ylim=(-0.02, 1.02))
        ax3[0][j].grid(alpha=0.3)
        ax2[0][j].grid(alpha=0.3)
    ax3[0][0].legend(fontsize=8)
    for fig, name in ((fig3, "fig3.png"), (fig2, "fig2.png")):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(out / name)
    return written


def plan(out: Path, env: str, algos: list[str], together: list[str]) -> list[tuple[str, str]]:
    """The cells of env to run, as (folder name, algorithm or comma list): group
    folders already there are finished or resumed as they are, whatever --together
    says now; then a new group, unless one of its cells was started alone (then all
    alone); then the other cells alone."""
    cells = [(g, ",".join(a)) for g, a in groups(out, env).items() if set(a) & set(algos)]
    done = {a for _, names in cells for a in names.split(",")}
    group = [a for a in together if a not in done]
    short = envs_lib.short_name(env)
    if len(group) < 2 or any((out / f"{short}-{a}").exists() for a in group):
        group = []
    if group:
        cells.append((f"{short}-{'+'.join(group)}", ",".join(group)))
    return cells + [(f"{short}-{a}", a) for a in algos if a not in done and a not in group]


def check(envs, algos, together: str, extra: list[str], cells: bool = True) -> None:
    """ConfigError (one line) for an env, algorithm, --together name or jbtd3.run
    key that a cell would refuse, before any cell runs; without `cells`
    (--aggregate-only) only the names (nothing is built: an own env is not
    imported to read its summaries)."""
    twice = sorted({n for n in algos if algos.count(n) > 1})
    if twice:
        raise config.ConfigError(f"--algos: {twice[0]!r} given twice")
    try:  # their folders' names: an env twice, or two own envs of one short name
        envs_lib.distinct_short_names(envs)
    except ValueError as e:
        raise config.ConfigError(f"--envs: {e}") from None
    overrides = config.parse_overrides(extra)  # (a typo, also with --aggregate-only)
    if not cells:
        for env in envs:
            for algo in algos:
                config.check_names(env, algo)
        return
    unknown = [a for a in together.split(",") if a and a not in config.ALGOS]
    if together != "auto" and unknown:
        raise config.ConfigError(f"--together {together!r}: unknown algorithm "
                                 f"{unknown[0]!r} (allowed: auto, '' or names of "
                                 f"{', '.join(config.ALGOS)})")
    for key in ("env", "algo", "out", "resume"):
        if key in overrides:
            raise config.ConfigError(f"{key}= is set by table1.py (use --envs, --algos, --out)")
    group = [a for a in together.split(",") if a in algos] if together != "auto" else []
    for env in envs:  # as jbtd3.run would resolve each cell (refusals of a whole run too)
        for algo in algos + ([",".join(group)] if len(group) > 1 else []):
            config.resolve_group({**overrides, "env": env, "algo": algo})


def main(argv=None) -> int:
    p = logio.OneLineParser(
        description="Table 1 (and figures 2, 3) from one jbtd3.run per cell; any other "
                    "argument key=value goes to every cell's jbtd3.run (e.g. seeds=5 "
                    "num_envs=16; python -m jbtd3.run --help lists the keys).")
    p.add_argument("--envs", default=",".join(ENVS), help="comma-separated envs")
    p.add_argument("--algos", default=",".join(ALGOS), help="comma-separated algorithms")
    p.add_argument("--out", default="experiments/results/table1",
                   help="the folder of the cells, table1.md/json and the figures")
    p.add_argument("--together", default="auto",
                   help="algorithms run as one program per env ('' for none; auto: "
                        "btd3,td3 on a GPU or TPU, none on a CPU)")
    p.add_argument("--aggregate-only", action="store_true",
                   help="run nothing: rebuild the table and figures from the cells there")
    args, extra = p.parse_known_args(argv)
    envs, algos, out = args.envs.split(","), args.algos.split(","), Path(args.out)
    try:
        check(envs, algos, args.together, extra, cells=not args.aggregate_only)
    except config.ConfigError as e:
        print(f"table1.py: error: {e}", file=sys.stderr)
        return 2
    if args.aggregate_only and not any(cell_folder(out, e, a).exists()
                                       for e in envs for a in algos):
        print(f"table1.py: error: --aggregate-only: no cells of these envs and algorithms "
              f"under {out}", file=sys.stderr)
        return 2
    devices = config.parse_overrides(extra).get("devices", "auto")
    if not args.aggregate_only and devices != "auto":  # (a number: config checked that)
        present = backend()[1]
        if present and not 1 <= int(devices) <= present:
            print(f"table1.py: error: devices={devices}: must be between 1 and {present} "
                  "(devices present)", file=sys.stderr)
            return 2
    try:  # a folder that cannot take the cells and the table fails before any cell runs
        logio.make_output_folder(out)
    except OSError as e:
        print(f"table1.py: error: --out {str(out)!r}: not a folder that can be made "
              f"or written ({e.strerror or e})", file=sys.stderr)
        return 2
    failed = []
    if not args.aggregate_only:
        if args.together == "auto":
            args.together = "btd3,td3" if accelerator() else ""
        together = [a for a in args.together.split(",") if a in algos]
        cells = [(env, name, algo) for env in envs
                 for name, algo in plan(out, env, algos, together)]
        for env, name, algo in cells:  # all checked before any runs
            differ = differences(out / name, env, algo, extra)
            if differ:
                print(f"table1.py: error: {out / name} was run with {differ}; its results "
                      "are not the table asked for: use another --out, or remove that "
                      "folder to rerun it", file=sys.stderr)
                return 2
        for env, name, algo in cells:
            code = run_cell(out / name, env, algo, extra)
            if code in STOPPED:
                print(f"table1.py: stopped by {STOPPED[code]} in {out / name} (it keeps "
                      "its last checkpoint, if it had one); the same command goes on from "
                      "there", file=sys.stderr)
                return code
            if code != 0:
                failed.append(name)
    try:
        md, data = table(out, envs, algos)
    except logio.RunFolderError as e:  # a cell's summary.json damaged
        print(f"table1.py: error: {e}", file=sys.stderr)
        return 2
    try:
        (out / "table1.md").write_text(md)
        (out / "table1.json").write_text(logio.dumps(data, indent=1) + "\n")
        figures(out, envs, algos)
    except OSError as e:  # e.g. the folder made read-only or the disk full since the check
        print(md)
        print(f"table1.py: error: cannot write the table or figures in {str(out)!r} "
              f"({e.strerror or e}); the cells are kept: rerun with --aggregate-only",
              file=sys.stderr)
        return 1
    print(md)
    if failed:
        print(f"table1: failed cells: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
