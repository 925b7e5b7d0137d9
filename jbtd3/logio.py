"""Disk I/O of a run folder (with `run` and `plot`, the only modules touching disk).

A run folder holds:
  config.json    the resolved Config (and derived schedule figures)
  metrics.jsonl  one line per seed per evaluation (metrics.process<k>.jsonl multi-host)
  tb/            TensorBoard scalars per seed
  wandb/         Weights & Biases' local files, wandb_id.txt its run id (wandb=true only)
  checkpoint_last_finite/  the last checkpoint before a seed went non-finite (if one did)
  checkpoint/    the whole train state (orbax) and the host loop's progress.json
  summary.json   per-seed max / final returns, Table 1 statistic, timings
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np


def folder_taken(path: Path) -> bool:
    """A run never writes into an existing non-empty folder (or over a file)."""
    return path.exists() and (not path.is_dir() or any(path.iterdir()))


def write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=_plain) + "\n")
    os.replace(tmp, path)


def _plain(x):
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def config_record(cfg) -> dict:
    rec = dataclasses.asdict(cfg)
    rec["derived"] = {
        "steps_per_iter": cfg.steps_per_iter,
        "iters_per_chunk": cfg.iters_per_chunk,
        "env_steps_per_chunk": cfg.env_steps_per_chunk,
        "num_chunks": cfg.num_chunks,
        "total_env_steps_per_seed": cfg.eval_steps[-1],
        "warmup_iters": cfg.warmup_iters,
        "beta_window_rows": cfg.beta_window_rows,
    }
    return rec


class MetricsWriter:
    """Appends metrics rows as JSON lines, and optionally TensorBoard scalars
    (`tb/seed<k>/<metric>` against env step); flushed after every chunk."""

    def __init__(self, folder: Path, process: int | None = None, tensorboard: bool = False):
        name = "metrics.jsonl" if process is None else f"metrics.process{process}.jsonl"
        self.file = open(folder / name, "a")
        self.tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(folder / "tb"))

    def write(self, rows: list[dict]) -> None:
        for row in rows:
            self.file.write(json.dumps(row, default=_plain) + "\n")
            if self.tb is not None:
                for k, v in scalars([row]).items():
                    self.tb.add_scalar(k, v, row["env_step"])
        self.file.flush()
        if self.tb is not None:
            self.tb.flush()

    def close(self) -> None:
        self.file.close()
        if self.tb is not None:
            self.tb.close()


def scalars(rows: list[dict]) -> dict[str, float]:
    """The finite metrics of metrics rows as `seed<k>/<metric>` scalars (what
    TensorBoard and W&B get; NaN marks 'not measured this chunk')."""
    return {f"seed{row['seed']}/{k}": v for row in rows for k, v in row.items()
            if k not in ("seed", "env_step") and np.isfinite(v)}


WANDB_MISSING = "wandb=true needs the wandb package (pip install wandb)"


def import_wandb():
    """The wandb module, imported only when asked for; ImportError if absent."""
    import wandb

    return wandb


class WandbSink:
    """Weights & Biases: the config at init, one `log` per evaluation step with
    the same scalars as TensorBoard (step = env steps per seed), the summary's
    headline numbers at `finish`. Its files go to <folder>/wandb; the run id is
    kept in <folder>/wandb_id.txt so a resumed run continues the same W&B run."""

    def __init__(self, folder: Path, cfg, name: str = ""):
        wandb = import_wandb()
        id_file = folder / "wandb_id.txt"
        run_id = id_file.read_text().strip() if id_file.is_file() else None
        (folder / "wandb").mkdir(exist_ok=True)
        self.run = wandb.init(
            project=cfg.wandb_project, entity=cfg.wandb_entity or None,
            name=cfg.wandb_name or name or folder.name, config=config_record(cfg),
            dir=str(folder), id=run_id, resume="allow" if run_id else None,
        )
        if run_id is None and getattr(self.run, "id", None):
            id_file.write_text(f"{self.run.id}\n")

    def log(self, rows: list[dict]) -> None:
        """Rows of one evaluation step (any seeds)."""
        if rows:
            self.run.log(scalars(rows), step=int(rows[0]["env_step"]))

    def finish(self, summary: dict | None = None, exit_code: int | None = None) -> None:
        if summary:
            self.run.summary.update({k: v for k, v in summary.items()
                                     if isinstance(v, (int, float)) and not isinstance(v, bool)
                                     and np.isfinite(v)})
        self.run.finish(exit_code=exit_code)


def read_metrics(folder) -> list[dict]:
    return read_metrics_file(Path(folder) / "metrics.jsonl")


def read_json(path) -> dict:
    with open(path) as f:
        return json.load(f)


def save_checkpoint(folder: Path, state, progress: dict) -> None:
    """The whole (vmapped, possibly sharded) train state with orbax, plus the
    host loop's progress, replacing the previous checkpoint only once complete."""
    import shutil

    import orbax.checkpoint as ocp

    final, tmp, old = (folder / n for n in ("checkpoint", "checkpoint.tmp", "checkpoint.old"))
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    ckpt = ocp.StandardCheckpointer()
    ckpt.save((tmp / "state").absolute(), _storable(state))
    ckpt.wait_until_finished()
    write_json(tmp / "progress.json", progress)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)


def keep_last_finite(folder: Path) -> Path | None:
    """Copy the latest checkpoint (written before any seed went non-finite) aside,
    once; returns its path, or None if there is none."""
    import shutil

    src, dst = folder / "checkpoint", folder / "checkpoint_last_finite"
    if not src.is_dir():
        return None
    if not dst.exists():
        shutil.copytree(src, dst)
    return dst


def load_checkpoint(folder: Path, like_state, name: str = "checkpoint") -> tuple[object, dict]:
    """Restore <folder>/<name> (e.g. checkpoint_last_finite) onto the structure,
    shapes and shardings of `like_state`."""
    import jax
    import orbax.checkpoint as ocp

    like = _storable(like_state)
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
    stored = ocp.StandardCheckpointer().restore((folder / name / "state").absolute(), abstract)
    leaves, treedef = jax.tree_util.tree_flatten(like_state)
    leaves = [stored.get(str(i), x) for i, x in enumerate(leaves)]
    return jax.tree_util.tree_unflatten(treedef, leaves), read_json(
        folder / name / "progress.json")


def _storable(state) -> dict:
    """The state's leaves by flat index, without the zero-size ones (MJX states
    hold some; orbax refuses to save them, and they carry no data)."""
    import jax

    leaves = jax.tree_util.tree_leaves(state)
    return {str(i): x for i, x in enumerate(leaves) if x.size > 0}


def read_curves(folder: Path, seeds: int) -> tuple[list[int], list]:
    """Evaluation steps and per-seed mean returns [seeds] already written."""
    by_step: dict[int, dict[int, float]] = {}
    for path in sorted(folder.glob("metrics*.jsonl")):
        for row in read_metrics_file(path):
            by_step.setdefault(row["env_step"], {})[row["seed"]] = row["eval_return"]
    steps = sorted(s for s, v in by_step.items() if len(v) == seeds)
    return steps, [np.array([by_step[s][i] for i in range(seeds)]) for s in steps]


def read_metrics_file(path) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]
