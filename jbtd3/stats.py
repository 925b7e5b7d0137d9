"""Reporting statistics over seeds (SPEC.md section 3), on host numpy arrays."""

from __future__ import annotations

import numpy as np


def summarize(curves) -> dict:
    """curves: [seeds, evaluations] mean eval return of each seed at each eval.

    table1: mean +- std over seeds of each seed's max (the paper's "average of
    the max"); max_of_mean: max over time of the seed-mean curve (TD3 paper);
    final: mean +- std of the last evaluation. std is the population std.
    """
    c = np.asarray(curves, dtype=np.float64)
    per_seed_max = c.max(axis=1)
    return {
        "per_seed_max": per_seed_max.tolist(),
        "per_seed_final": c[:, -1].tolist(),
        "table1_mean": float(per_seed_max.mean()),
        "table1_std": float(per_seed_max.std()),
        "max_of_mean": float(c.mean(axis=0).max()),
        "final_mean": float(c[:, -1].mean()),
        "final_std": float(c[:, -1].std()),
    }
