"""Records shared by several modules: a transition and the parameter-pytree alias.

Every other record lives beside the functions that make and advance it
(ReplayState in replay.py, EvalSlots in evaluate.py, EnvCarry in envs.py,
BetaState in beta.py, the agents in update.py, TrainState in train.py).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np

Params = Any  # a pytree of arrays


def check_shapes(fn: str, sizes: dict | None = None, **named) -> None:
    """ValueError naming `fn` and the argument unless every array has its axes.

    named: name=(array, axes), axes a string of one letter per axis ("KB": [K, B],
    "": a scalar); a letter stands for the same size wherever it appears, bound by
    its first appearance or by `sizes` ({letter: (size, where it comes from)}).
    Checked at trace time (shapes only), so jit and vmap callers see it once."""
    bound = dict(sizes or {})
    for name, (x, axes) in named.items():
        shape = tuple(np.shape(x))
        want = "[" + ", ".join(axes) + "]"
        if len(shape) != len(axes):
            raise ValueError(f"{fn}: {name} has shape {shape}; expected {want}")
        for letter, n in zip(axes, shape):
            size, source = bound.setdefault(letter, (n, name))
            if n != size:
                raise ValueError(f"{fn}: {name} has shape {shape}; expected {want} with "
                                 f"{letter} = {size} (from {source})")


class Transition(NamedTuple):
    """One step of experience; leading dims are whatever the caller batches."""

    obs: jax.Array  # [..., O]
    action: jax.Array  # [..., A]
    reward: jax.Array  # [...]
    next_obs: jax.Array  # [..., O], the true s' (before any reset)
    terminal: jax.Array  # [...], 1.0 only on true termination (no bootstrap)
    done: jax.Array  # [...], 1.0 when the episode ended (termination or time limit)
    # The simulator state behind `obs` (Env.sim_state, e.g. qpos ++ qvel), kept
    # only with store_sim_state=true for the bias probe; None (no leaf) otherwise.
    sim: Any = None  # [..., S]
    # SAC's entropy bonus -alpha log pi(a|s) of the step, kept only for BSAC
    # (algo=sac with a learned beta: its soft returns, beta.soft_returns).
    bonus: Any = None  # [...]
