"""Seeds sharded over devices: a 1-D mesh over the seed axis of the train state.

Every seed's computation is independent, so sharding the leading (seed) axis of
every state leaf over a `Mesh(devices, ("seed",))` splits the vmapped program
into per-device pieces with no communication. The number of seeds is padded up
to a multiple of the device count with extra seeds (keys fold_in(base, i) for
i >= seeds) whose results are dropped: seed i gets the same key, hence the same
result, on any number of devices.

Multi-host: `maybe_initialize_distributed()` calls `jax.distributed.initialize()`
when JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID are set; the
mesh then spans every process's devices, and each process owns the seeds that
live on its local devices.
"""

from __future__ import annotations

import concurrent.futures
import os
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


class Layout(NamedTuple):
    mesh: Mesh | None  # None: one device, no sharding
    seeds: int  # seeds asked for
    padded: int  # seeds run (a multiple of the device count)


def maybe_initialize_distributed() -> bool:
    keys = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
    if not all(k in os.environ for k in keys):
        return False
    jax.distributed.initialize(
        coordinator_address=os.environ["JAX_COORDINATOR_ADDRESS"],
        num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
        process_id=int(os.environ["JAX_PROCESS_ID"]),
    )
    return True


def resolve_devices(spec: str) -> int:
    """'auto' -> all devices (every process's); 'N' -> N, checked against them."""
    available = jax.device_count()
    if spec == "auto":
        return available
    n = int(spec)
    if not 1 <= n <= available:
        raise ValueError(f"devices={spec}: must be between 1 and {available} (devices present)")
    return n


def make_layout(seeds: int, n_devices: int) -> Layout:
    if n_devices == 1:
        return Layout(None, seeds, seeds)
    mesh = Mesh(np.asarray(jax.devices()[:n_devices]), ("seed",))
    padded = -(-seeds // n_devices) * n_devices
    return Layout(mesh, seeds, padded)


def seed_keys(base_seed: int, n: int) -> jax.Array:
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(base_seed), i))(
        np.arange(n)
    )


def member_inputs(cfgs, layout: Layout):
    """The input of `programs`' init, one per member: the seed keys of a run of
    cfgs[0] (one Config), or for a group (train.make_group_train: members are
    algorithms x seeds, algorithm-major) (keys, algorithm index). Seed s of every
    algorithm gets the key of seed s of a run of that algorithm alone; padding
    members repeat the last algorithm with the keys of seeds >= seeds."""
    seeds = cfgs[0].seeds
    keys = seed_keys(cfgs[0].seed, seeds + layout.padded - layout.seeds)
    if len(cfgs) == 1:
        return keys
    pad = layout.padded - layout.seeds
    keys = jnp.concatenate([keys[:seeds]] * len(cfgs) + [keys[seeds:]])
    index = np.concatenate([np.repeat(np.arange(len(cfgs)), seeds),
                            np.full(pad, len(cfgs) - 1)]).astype(np.int32)
    return keys, jnp.asarray(index)


class Chunk(NamedTuple):
    """The chunk call as two programs: `starts` (TrainState.key -> the fresh starts
    of the evaluation the call begins: MJX resets) and `run` ((state, index,
    starts) -> the chunk, state donated). Apart, the chunk's program holds no
    reset for them: its XLA compile -25% on a CPU (NOTES.md 23). Called
    as one function, and lowered and compiled as one (`lower(...).compile()`,
    the two compiled concurrently); the numbers are trainer.chunk's."""

    starts: Any
    run: Any

    def __call__(self, state, index):
        return self.run(state, index, self.starts(state.key))

    def lower(self, state, index) -> "Chunk":
        starts = self.starts.lower(state.key)
        return Chunk(starts, self.run.lower(state, index, starts.out_info))

    def compile(self, times: dict | None = None) -> "Chunk":
        """(of a lowered Chunk) XLA compiles both, the small one in a thread;
        `times` (a dict) gets each one's seconds ("starts_xla_s", "run_xla_s")."""
        times = {} if times is None else times

        def timed(name, lowered):
            t = time.perf_counter()
            done = lowered.compile()
            times[name] = time.perf_counter() - t
            return done

        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            starts = pool.submit(timed, "starts_xla_s", self.starts)
            run = timed("run_xla_s", self.run)
            return Chunk(starts.result(), run)

    def as_text(self) -> str:
        """(of a compiled Chunk) the optimized HLO of `run`, the chunk's loop."""
        return self.run.as_text()


def programs(trainer, layout: Layout):
    """jit(vmap(init)) and the chunk (a Chunk of jit(vmap(eval_starts)) and the
    seed-batched chunk) with the seed axis sharded over the mesh."""
    init = jax.vmap(trainer.init)
    starts = jax.vmap(trainer.eval_starts)
    chunk = trainer.seeds_chunk  # vmap(trainer.chunk), its loop body batched once
    if layout.mesh is None:
        return jax.jit(init), Chunk(jax.jit(starts), jax.jit(chunk, donate_argnums=0))
    by_seed = NamedSharding(layout.mesh, PartitionSpec("seed"))
    replicated = NamedSharding(layout.mesh, PartitionSpec())
    return (
        jax.jit(init, in_shardings=by_seed, out_shardings=by_seed),
        Chunk(
            jax.jit(starts, in_shardings=by_seed, out_shardings=by_seed),
            jax.jit(
                chunk,
                in_shardings=(by_seed, replicated, by_seed),
                out_shardings=by_seed,
                donate_argnums=0,
            ),
        ),
    )


def eval_index(cfg, call: int) -> int | None:
    """The evaluation whose result chunk call `call` returns: evaluation e (of the
    policy after e training chunks) starts at call e and is read out
    `cfg.eval_slots - 1` calls later; None for the calls before the first result.
    Every host loop (run, grid, bench) maps calls to evaluations through this."""
    e = call - (cfg.eval_slots - 1)
    return e if e >= 0 else None


def gather(x):
    """A seed-sharded pytree as host numpy arrays holding every seed (across
    processes on a multi-host mesh)."""
    if jax.process_count() == 1:
        return jax.device_get(x)
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(x, tiled=True)


def own_seeds(layout: Layout) -> list[int]:
    """Seeds whose state lives on this process's devices (padding excluded)."""
    if layout.mesh is None or jax.process_count() == 1:
        return list(range(layout.seeds))
    per_device = layout.padded // layout.mesh.size
    mine = []
    for pos, d in enumerate(layout.mesh.devices.flat):
        if d.process_index == jax.process_index():
            mine += range(pos * per_device, (pos + 1) * per_device)
    return [s for s in mine if s < layout.seeds]
