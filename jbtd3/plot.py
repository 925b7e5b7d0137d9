"""Figures from run folders: `python -m jbtd3.plot RUN [RUN ...] [--out DIR] [--smooth N]
[--band std|half-std]`.

Writes returns.png (eval return), beta.png and q_estimate.png (critic estimate on training
batches), each the mean over seeds +- one std over seeds (population std, ddof=0), one line
per run, and plot_data.json with the plotted arrays. Non-finite values (NaN, +-inf) are
missing: a point averages the seeds that have it. A seed is diverged if summary.json's
non_finite_seeds names it or an eval_return of it is non-finite in a row whose training
values (critic_loss, actor_loss, q_mean) are not all finite numbers; its values from that
env step on are left out, the legend counts it ("5 seeds, 1 diverged") and a note names it.
A non-finite eval_return in a row that trained finitely is the simulator's (every episode
of that evaluation stepped into non-finite physics, or, before jbtd3 averaged the finite
episodes, one did): that point alone is missing, and a note names it.
A run without a finite eval_return is left out of returns.png with a note (none at all: an
error). Only the env steps that every seed has reached are used, so a partial run plots fine.
--smooth N (odd: a centred window) applies a moving average of width N to the return curves
(mean and std), like the paper's Fig. 3; --band half-std shades mean +- std / 2, as that
figure does (`--smooth 15 --band half-std`). Labels that coincide get the shortest trailing
part of the folder path that tells them apart. With more than 6 runs the legend is beside
the axes; with more than 10 the colours come from a colormap (line styles vary as well).
A folder's figures and plot_data.json are replaced only where they are a previous plot's
(its plot_data.json there) or with --force. Runs of different tasks (env, episode length,
physics) are drawn with a note.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter1d

from jbtd3 import logio

USAGE = ("python -m jbtd3.plot RUN [RUN ...] [--out DIR] [--smooth N] [--band std|half-std] "
         "[--force]")
DATA = "plot_data.json"
BANDS = {"std": (1.0, "std"), "half-std": (0.5, "std/2")}  # --band -> (factor, label)
FIGURES = {  # metric key -> (file, y label, title)
    "eval_return": ("returns.png", "eval return", "Evaluation return"),
    "beta": ("beta.png", "beta", "beta (eq. 4)"),
    "q_mean": ("q_estimate.png", "mean Q estimate", "Critic estimate on training batches"),
}
LEGEND_INSIDE = 6  # more runs: the legend goes beside the axes
CYCLE = 10  # more runs: colours from a colormap (matplotlib's cycle has 10)


class PlotError(ValueError):
    pass


def load_run(folder) -> dict:
    """Read a run folder: {"steps": [E], "seeds": [S], "metrics": {key: [S, E]}, "config",
    "diverged": {seed: env step}, "faulted": {seed: [env steps]}, "extra_seeds"}.

    Keeps the env steps all seeds share; a key missing from a row (e.g. beta at step 0) is NaN.
    Rows of seeds beyond config.json's `seeds` are left out (their ids: "extra_seeds").
    "diverged" and "faulted" (at the steps kept): logio.classify_evals of the rows and
    summary.json.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise PlotError(f"{str(folder)!r} is not a folder")
    hint = logio.group_folder_hint(folder)
    if hint:
        raise PlotError(hint)
    if not logio.metrics_files(folder):
        raise PlotError(f"{str(folder)!r} has no metrics.jsonl")
    try:
        config = logio.read_config(folder) if (folder / logio.CONFIG).is_file() else {}
        rows, extra = logio.config_seed_rows(logio.read_metrics(folder), config)
        ev = logio.eval_table(rows)
    except logio.RunFolderError as e:
        raise PlotError(str(e)) from None
    if not len(ev.seeds):
        raise PlotError(f"{str(folder)!r}: metrics.jsonl has no rows")
    if not len(ev.steps):
        raise PlotError(f"{str(folder)!r}: the seeds share no env step")
    diverged, faulted = logio.classify_evals(rows, logio.summary_if_readable(folder), ev.steps)
    known = set(ev.seeds.tolist())
    return {"steps": ev.steps, "seeds": ev.seeds, "metrics": ev.metrics,
            "config": config, "folder": folder,
            "diverged": {s: t for s, t in diverged.items() if s in known},
            "faulted": {s: ts for s, ts in faulted.items() if s in known},
            "extra_seeds": extra}


def seed_stats(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over seeds (axis 0) of [seeds, evals], ignoring non-finite values (NaN,
    +-inf); none finite gives NaN."""
    values = np.asarray(values, dtype=float)
    values = np.where(np.isfinite(values), values, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=0), np.nanstd(values, axis=0)


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Moving average of width n (edges repeat the end values, as uniform_filter1d with
    mode="nearest"); NaN entries are left out of each window's average. An even n averages
    [i - n/2, i + n/2 - 1], half an entry behind (the command line takes odd widths only)."""
    x = np.asarray(x, dtype=float)
    if n <= 1 or x.size == 0:
        return x.copy()
    ok = np.isfinite(x)
    total, count = _uniform(np.where(ok, x, 0.0), n), _uniform(ok.astype(float), n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 1e-9, total / np.maximum(count, 1e-300), np.nan)


def _uniform(x: np.ndarray, n: int) -> np.ndarray:
    return uniform_filter1d(x, size=n, mode="nearest")


def seed_count(n: int, diverged: int = 0) -> str:
    """ "1 seed", "5 seeds", "5 seeds, 1 diverged"."""
    return f"{n} seed{'s' * (n != 1)}" + (f", {diverged} diverged" if diverged else "")


def run_label(run: dict) -> str:
    cfg = run["config"]
    if "algo" not in cfg or "env" not in cfg:
        return run["folder"].name
    label = f"{cfg['algo']} {cfg['env']}"
    if cfg.get("beta_lr") == 0 and cfg.get("beta") is not None:
        label += f" beta={cfg['beta']:g}"
    return label


def unique_labels(labels: list[str], folders: list) -> list[str]:
    """Each label that others share gets " (suffix)": the fewest trailing parts of its
    folder's path that no other of those folders ends in ("g1/btd3" vs "g2/btd3"); the same
    folder given again also gets " #2", " #3", ..."""
    parts = [Path(os.path.abspath(f)).parts for f in folders]
    out = list(labels)
    for i, label in enumerate(labels):
        others = [j for j, x in enumerate(labels) if x == label and j != i]
        if not others:
            continue
        apart = [j for j in others if parts[j] != parts[i]]
        k = next(k for k in range(1, len(parts[i]) + 1)
                 if all(parts[j][-k:] != parts[i][-k:] for j in apart))
        out[i] = f"{label} ({'/'.join(parts[i][-k:]).replace('//', '/')})"
        twins = [j for j in others if j < i and parts[j] == parts[i]]
        if twins:
            out[i] += f" #{len(twins) + 1}"
    return out


def finite_values(run: dict, key: str) -> np.ndarray:
    """The run's [seeds, evals] values of `key`: non-finite ones, and a diverged seed's from
    its env step on, NaN (a key the run lacks: all NaN)."""
    shape = (len(run["seeds"]), len(run["steps"]))
    vals = np.asarray(run["metrics"].get(key, np.full(shape, np.nan)), dtype=float).copy()
    vals[~np.isfinite(vals)] = np.nan
    ids = list(np.asarray(run["seeds"]).tolist())
    for seed, step in run.get("diverged", {}).items():
        if seed in ids:
            vals[ids.index(seed), np.asarray(run["steps"]) >= step] = np.nan
    return vals


def curves(runs: list[dict], n: int = 1) -> list[dict]:
    """Per run: label, steps, seeds, diverged ({seed: env step}) and {metric: (mean, std)}
    over finite_values; return curves smoothed with width n. A run dict without "diverged"
    (not from load_run) counts a seed with a non-finite eval_return in its table."""
    labels = unique_labels([run_label(r) for r in runs], [r["folder"] for r in runs])
    out = []
    for run, label in zip(runs, labels):
        if "diverged" not in run:
            ret = np.asarray(run["metrics"].get("eval_return", np.zeros((0, 0))), dtype=float)
            run = {**run, "diverged": {
                int(s): int(np.asarray(run["steps"])[np.flatnonzero(~np.isfinite(row))[0]])
                for s, row in zip(np.asarray(run["seeds"]).tolist(), ret)
                if not np.isfinite(row).all()}}
        stats = {}
        for key in FIGURES:
            mean, std = seed_stats(finite_values(run, key))
            if key == "eval_return":
                mean, std = smooth(mean, n), smooth(std, n)
            stats[key] = (mean, std)
        out.append({"label": label, "folder": str(run["folder"]), "seeds": len(run["seeds"]),
                    "diverged": dict(run["diverged"]), "faulted": dict(run.get("faulted", {})),
                    "steps": run["steps"], "stats": stats})
    return out


def extra_note(run: dict) -> str:
    """The note on rows of seeds beyond the run's config.json ("" if none)."""
    x = run.get("extra_seeds") or []
    return f"{run['folder']}: " + logio.extra_seeds_note(x, run["config"]["seeds"]) if x else ""


def faulted_note(run: dict) -> str:
    """The note on a run's faulted evaluations ("" if none)."""
    bad = run.get("faulted") or {}
    if not bad:
        return ""
    at = [f"seed {s} at env step{'s' * (len(ts) > 1)} "
          + ", ".join(f"{t:,}" for t in ts[:8]) + ", ..." * (len(ts) > 8)
          for s, ts in list(bad.items())[:8]]
    where = "; ".join(at) + "; ..." * (len(bad) > 8)
    return (f"{run['folder']}: non-finite evaluation return with finite training ({where}): "
            "the simulator's, not a divergence; that point averages the other seeds")


def diverged_note(d: dict) -> str:
    """The note on a curve's diverged seeds ("" if none)."""
    bad = d["diverged"]
    if not bad:
        return ""
    ids, steps = list(bad), list(bad.values())
    few = ", ".join(map(str, ids[:8])) + ", ..." * (len(ids) > 8)
    at = sorted(set(steps))
    when = (f"env step {at[0]:,}" if len(at) == 1 else
            "env steps " + ", ".join(f"{t:,}" for t in steps[:8]) + ", ..." * (len(steps) > 8))
    n, one = d["seeds"], len(ids) == 1
    then = (("its" if one else "their") + " curve points after that average the other seeds"
            if len(ids) < n else "the curve ends there" if one else
            "the curve ends where the last of them diverged")
    return f"{d['folder']}: seed{'s' * (not one)} {few} of {n} diverged (from {when}): {then}"


def styles(n: int) -> list[tuple]:
    """(colour, line style) of each of n runs: matplotlib's cycle up to CYCLE runs; then
    tab20 (its dark colours solid, then its light ones dashed), beyond 20 a continuous
    colormap with line styles cycling."""
    if n <= CYCLE:
        return [(f"C{i}", "-") for i in range(n)]
    from matplotlib import colormaps

    if n <= 20:
        tab = colormaps["tab20"]
        return [(tab(2 * i), "-") if i < CYCLE else (tab(2 * (i - CYCLE) + 1), "--")
                for i in range(n)]
    cmap = colormaps["turbo"]
    return [(cmap(x), ("-", "--", ":", "-.")[i % 4])
            for i, x in enumerate(np.linspace(0.03, 0.97, n))]


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no display), imported only
    when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def check_replaceable(out: Path, force: bool) -> None:
    """PlotError unless the files plot writes into `out` are absent or a previous
    plot's (its plot_data.json there, written first) or `force`."""
    if force:
        return
    try:
        record = json.loads((out / DATA).read_text())
        ours = isinstance(record.get("runs"), list) and "smooth" in record  # (older: no band)
    except (OSError, ValueError, AttributeError):
        ours = False
    if ours:
        return
    for name in [DATA, *(f for f, _, _ in FIGURES.values())]:
        if (out / name).exists():
            raise PlotError(f"{out / name} exists and is not a previous plot's; "
                            "pass --force or choose --out")


def different_tasks(runs: list[dict]) -> str:
    """A note's text where the runs are not all of one task, else ""."""
    records = [r["config"] for r in runs if r["config"]]  # (a run without config.json)
    diff = logio.task_differences(records)
    envs = [str(r.get("env")) for r in records]
    if len(set(envs)) > 1 and all("env" in r for r in records):
        diff = {"env": " vs ".join(envs), **diff}
    return "; ".join(f"{k} {v}" for k, v in diff.items())


def draw(data: list[dict], out: Path, n: int, band: str = "std") -> list[Path]:
    plt = pyplot()

    factor, band_label = BANDS[band]
    record = {"smooth": n, "band": band, "runs": [
        {"label": d["label"], "folder": d["folder"], "seeds": d["seeds"],
         "diverged_seeds": {str(k): int(v) for k, v in d["diverged"].items()},
         "faulted_evaluations": {str(k): list(v) for k, v in d.get("faulted", {}).items()},
         "steps": np.asarray(d["steps"]).tolist(),
         **{k: {"mean": m, "std": s} for k, (m, s) in d["stats"].items()}}
        for d in data]}
    logio.write_json(out / DATA, record, indent=1)  # first: it marks the figures as a plot's
    written = []
    style = styles(len(data))  # a run's colour is the same in every figure
    for key, (fname, ylabel, title) in FIGURES.items():
        fig, ax = plt.subplots(figsize=(7, 4.5))
        drawn = 0
        for d, (colour, ls) in zip(data, style):
            mean, std = d["stats"][key]
            if not np.isfinite(mean).any():  # (a run without this metric)
                continue
            label = f"{d['label']} ({seed_count(d['seeds'], len(d['diverged']))})"
            ax.plot(d["steps"], mean, label=label, color=colour, linestyle=ls)
            ax.fill_between(d["steps"], mean - factor * std, mean + factor * std,
                            color=colour, alpha=0.2 if len(data) <= CYCLE else 0.12)
            drawn += 1
        ax.set_xlabel("env step")
        ax.set_ylabel(ylabel)
        ax.set_title(title + (f" (moving average {n})" if key == "eval_return" and n > 1 else "")
                     + f", mean +- {band_label} over seeds")
        ax.grid(True, alpha=0.3)
        if drawn > LEGEND_INSIDE:  # beside the axes: savefig's tight box widens the image
            fig.tight_layout()  # (first: with the legend, it would shrink the axes instead)
            ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                      fontsize="x-small", ncol=-(-drawn // 24))  # 24 entries a column
        else:
            if drawn:
                ax.legend()
            else:
                ax.text(0.5, 0.5, f"no run has a finite {ylabel}", ha="center", va="center",
                        transform=ax.transAxes, color="0.4")
            fig.tight_layout()
        fig.savefig(out / fname, dpi=120, bbox_inches="tight")
        plt.close(fig)
        written.append(out / fname)
    return written + [out / DATA]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise PlotError(message)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = _Parser(prog="python -m jbtd3.plot", usage=USAGE,
                description=" ".join(__doc__.split("\n\n")[0].split()))
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folders (written by jbtd3.run)")
    p.add_argument("--out", help="folder for the figures (default: the first RUN)")
    p.add_argument("--smooth", type=int, default=1, help="moving-average width for returns")
    p.add_argument("--band", default="std", choices=list(BANDS),
                   help="shaded band: mean +- std (default) or +- std/2 (the paper's Fig. 3)")
    p.add_argument("--force", action="store_true",
                   help="replace figure files in --out that a previous plot did not write")
    try:
        args = p.parse_args(argv)
        if not 1 <= args.smooth <= 999_999:
            raise PlotError(f"--smooth {args.smooth}: must be from 1 to 999,999")
        if args.smooth % 2 == 0:  # uniform_filter1d's even window lags by half an evaluation
            raise PlotError(f"--smooth {args.smooth}: must be odd (a centred window): "
                            f"{args.smooth - 1} or {args.smooth + 1}")
        runs = [load_run(f) for f in args.runs]
        data = curves(runs, args.smooth)
        no_returns = [d["folder"] for d in data
                      if not np.isfinite(d["stats"]["eval_return"][0]).any()]
        if len(no_returns) == len(data):
            raise PlotError(("no run has a" if len(data) > 1 else f"{data[0]['folder']!r} has no")
                            + " finite eval_return: nothing to draw")
        out = Path(args.out or args.runs[0])
        if out.exists() and not out.is_dir():
            raise PlotError(f"--out {str(out)!r} is not a folder")
        if not out.exists() and out.suffix.lower() in (".png", ".pdf", ".svg", ".jpg"):
            raise PlotError(f"--out {str(out)!r}: the folder for returns.png, beta.png, "
                            f"q_estimate.png and {DATA}, not an image file's name")
        try:
            logio.make_output_folder(out)
        except OSError as e:
            raise PlotError(f"--out {str(out)!r}: cannot make or write the folder "
                            f"({e.strerror or e})") from None
        check_replaceable(out, args.force)
        differ = different_tasks(runs)
        if differ:
            print(f"jbtd3.plot: note: the runs are of different tasks ({differ})",
                  file=sys.stderr)
        for run in runs:  # a window as wide as the curve flattens it
            if args.smooth > 1 and args.smooth >= len(run["steps"]):
                print(f"jbtd3.plot: note: --smooth {args.smooth} is as wide as the "
                      f"{len(run['steps'])} evaluations of {run['folder']}: its return "
                      "curve is close to flat", file=sys.stderr)
        for run, d in zip(runs, data):
            for note in (extra_note(run), faulted_note(run), diverged_note(d)):
                if note:
                    print(f"jbtd3.plot: note: {note}", file=sys.stderr)
        if no_returns:
            print(f"jbtd3.plot: note: {', '.join(no_returns)}: no finite eval_return, left out "
                  "of returns.png", file=sys.stderr)
        written = draw(data, out, args.smooth, args.band)
    except SystemExit as e:  # --help
        return e.code if isinstance(e.code, int) else 0
    except (PlotError, OSError, KeyError, TypeError, ValueError) as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"jbtd3.plot: error: {msg}", file=sys.stderr)
        return 2
    print("jbtd3.plot: wrote " + ", ".join(str(w) for w in written))
    return 0


if __name__ == "__main__":
    from jbtd3 import logio as _logio

    _logio.cli_exit(main)
