"""Disk I/O of a run folder: config, per-seed metrics (JSON lines), summary.

The only module besides `run` that touches disk. A run folder holds:
  config.json    the resolved Config (and derived schedule figures)
  metrics.jsonl  one line per seed per evaluation
  summary.json   per-seed max / final returns, Table 1 statistic, timings
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np


class RunFolderError(ValueError):
    pass


def claim_folder(path: str) -> Path:
    """Create a new run folder; refuse one that already holds files."""
    p = Path(path)
    if p.exists() and (not p.is_dir() or any(p.iterdir())):
        raise RunFolderError(f"out={path!r} already exists and is not empty; choose another out")
    p.mkdir(parents=True, exist_ok=True)
    return p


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
        "total_env_steps_per_seed": cfg.num_chunks * cfg.env_steps_per_chunk,
        "warmup_iters": cfg.warmup_iters,
        "beta_window_rows": cfg.beta_window_rows,
    }
    return rec


class MetricsWriter:
    """Appends metrics rows as JSON lines; flushed after every chunk."""

    def __init__(self, folder: Path, process: int | None = None):
        name = "metrics.jsonl" if process is None else f"metrics.process{process}.jsonl"
        self.file = open(folder / name, "a")

    def write(self, rows: list[dict]) -> None:
        for row in rows:
            self.file.write(json.dumps(row, default=_plain) + "\n")
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def read_metrics(folder) -> list[dict]:
    with open(Path(folder) / "metrics.jsonl") as f:
        return [json.loads(line) for line in f if line.strip()]
