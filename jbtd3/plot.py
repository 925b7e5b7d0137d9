"""Figures from run folders: `python -m jbtd3.plot RUN [RUN ...] [--out DIR] [--smooth N]
[--band std|half-std]`.

Writes returns.png (eval return), beta.png and q_estimate.png (critic estimate on training
batches), each the mean over seeds +- one std over seeds (population std, ddof=0; NaN values
are skipped), one line per run, and plot_data.json with the plotted arrays. Only the env steps
that every seed has reached are used, so a partial run plots fine. --smooth N applies a moving
average of width N to the return curves (mean and std), like the paper's Fig. 3;
--band half-std shades mean +- std / 2, as that figure does (`--smooth 15 --band half-std`).
A folder's figures and plot_data.json are replaced only where they are a previous plot's
(its plot_data.json there) or with --force. Runs of different tasks (env, episode length,
physics) are drawn with a note.
"""

from __future__ import annotations

import argparse
import json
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


class PlotError(ValueError):
    pass


def load_run(folder) -> dict:
    """Read a run folder: {"steps": [E], "seeds": [S], "metrics": {key: [S, E]}, "config"}.

    Keeps the env steps all seeds share; a key missing from a row (e.g. beta at step 0) is NaN.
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
        ev = logio.read_evals(folder)
        config = logio.read_config(folder) if (folder / logio.CONFIG).is_file() else {}
    except logio.RunFolderError as e:
        raise PlotError(str(e)) from None
    if not len(ev.seeds):
        raise PlotError(f"{str(folder)!r}: metrics.jsonl has no rows")
    if not len(ev.steps):
        raise PlotError(f"{str(folder)!r}: the seeds share no env step")
    return {"steps": ev.steps, "seeds": ev.seeds, "metrics": ev.metrics,
            "config": config, "folder": folder}


def seed_stats(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over seeds (axis 0) of [seeds, evals], ignoring NaN; all-NaN gives NaN."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=0), np.nanstd(values, axis=0)


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Moving average of width n (edges repeat the end values, as uniform_filter1d with
    mode="nearest"); NaN entries are left out of each window's average."""
    x = np.asarray(x, dtype=float)
    if n <= 1 or x.size == 0:
        return x.copy()
    ok = np.isfinite(x)
    total, count = _uniform(np.where(ok, x, 0.0), n), _uniform(ok.astype(float), n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 1e-9, total / np.maximum(count, 1e-300), np.nan)


def _uniform(x: np.ndarray, n: int) -> np.ndarray:
    return uniform_filter1d(x, size=n, mode="nearest")


def run_label(run: dict) -> str:
    cfg = run["config"]
    if "algo" not in cfg or "env" not in cfg:
        return run["folder"].name
    label = f"{cfg['algo']} {cfg['env']}"
    if cfg.get("beta_lr") == 0 and cfg.get("beta") is not None:
        label += f" beta={cfg['beta']:g}"
    return label


def curves(runs: list[dict], n: int = 1) -> list[dict]:
    """Per run: label, steps and {metric: (mean, std)}; return curves smoothed with width n."""
    labels = [run_label(r) for r in runs]
    out = []
    for run, label in zip(runs, labels):
        if labels.count(label) > 1:
            label = f"{label} ({run['folder'].name})"
        stats = {}
        for key in FIGURES:
            vals = run["metrics"].get(key, np.full((len(run["seeds"]), len(run["steps"])), np.nan))
            mean, std = seed_stats(vals)
            if key == "eval_return":
                mean, std = smooth(mean, n), smooth(std, n)
            stats[key] = (mean, std)
        out.append({"label": label, "folder": str(run["folder"]), "seeds": len(run["seeds"]),
                    "steps": run["steps"], "stats": stats})
    return out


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
         "steps": np.asarray(d["steps"]).tolist(),
         **{k: {"mean": m, "std": s} for k, (m, s) in d["stats"].items()}}
        for d in data]}
    logio.write_json(out / DATA, record, indent=1)  # first: it marks the figures as a plot's
    written = []
    for key, (fname, ylabel, title) in FIGURES.items():
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for d in data:
            mean, std = d["stats"][key]
            (line,) = ax.plot(d["steps"], mean, label=f"{d['label']} ({d['seeds']} seeds)")
            ax.fill_between(d["steps"], mean - factor * std, mean + factor * std,
                            color=line.get_color(), alpha=0.2)
        ax.set_xlabel("env step")
        ax.set_ylabel(ylabel)
        ax.set_title(title + (f" (moving average {n})" if key == "eval_return" and n > 1 else "")
                     + f", mean +- {band_label} over seeds")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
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
        if args.smooth < 1:
            raise PlotError(f"--smooth {args.smooth}: must be at least 1")
        runs = [load_run(f) for f in args.runs]
        out = Path(args.out or args.runs[0])
        if out.exists() and not out.is_dir():
            raise PlotError(f"--out {str(out)!r} is not a folder")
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
        written = draw(curves(runs, args.smooth), out, args.smooth, args.band)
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
