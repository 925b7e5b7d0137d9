"""Throughput benchmark: compile time, steady-state env steps/s and gradient
updates/s, per seed and in total, for several seed counts
(on the devices `jbtd3.run` would use).

    python experiments/bench.py env=hopper arch=td3 num_envs=16 --seeds 1,10,100 \
        --chunks 3 --out bench.json

Any key=value is a Config override; `algo=btd3,td3` times the program of several
algorithms (members = algorithms x seeds, as `jbtd3.run` runs them; the rates count
every member's env steps). Each seed count compiles its own program, built as
`jbtd3.run` builds it (`parallel.programs`, seeds sharded over `devices=`, keys from
`parallel.seed_keys`, so seed i is the CLI's seed i); the first chunk call is
excluded from the timing, then `--chunks` training chunks are timed, and the rate is
the median of all but the first of them (it holds the warm-up steps, without
updates; with --chunks 1 that one alone). Writes JSON and a Markdown table (`--out
X.json` and `X.md`; `--force` replaces them). `--dump DIR` also writes, per seed
count, the compiled chunk's optimized HLO (`chunk_s{N}.hlo.txt.gz`) and a profile of
one more chunk call (`profile_s{N}/`, with a Perfetto `*.trace.json.gz`), untimed;
`experiments/kernels.py DIR` splits that chunk's device time by source op.
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import os
import sys
import time
from pathlib import Path

import jax
import kernels
import numpy as np

from jbtd3 import config, logio, parallel
from jbtd3.train import make_train


def hlo_stats(text: str, top: int = 6) -> dict:
    """Launch-sized ops per computation of an optimized HLO module: fusions,
    custom calls (cuBLAS gemms) and other non-trivial top-level instructions,
    for the `top` computations with the most (the loop bodies). A rough count of
    kernels per iteration, for the command-buffer prediction. (The HLO text is
    parsed by kernels.parse_hlo.)"""
    trivial = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast",
               "after-all", "partition-id", "replica-id"}
    table = kernels.parse_hlo(text)
    comps = {comp: {"fusion": 0, "custom-call": 0, "other": 0} for comp, _, _ in table.values()}
    for comp, opcode, _ in table.values():
        if opcode not in trivial:
            comps[comp][opcode if opcode in ("fusion", "custom-call") else "other"] += 1
    fused = {n for n in comps if "fused" in n}  # fusion bodies, not launches
    ranked = sorted(((sum(c.values()), n, c) for n, c in comps.items() if n not in fused),
                    reverse=True)[:top]
    return {"computations": len(comps),
            "top": [{"name": n, "ops": t, **c} for t, n, c in ranked]}


def init_at_o0(init_low, inputs, state) -> dict:
    """The init program compiled again without XLA's backend optimizations (it
    runs once, so its speed matters little): its XLA and run times, and how far
    its state is from the optimized program's (NOTES.md 22)."""
    t0 = time.perf_counter()
    fast = init_low.compile(compiler_options={"xla_backend_optimization_level": 0})
    t1 = time.perf_counter()
    other = fast(inputs)
    jax.block_until_ready(other)
    t2 = time.perf_counter()
    diffs = [float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))
             for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(other))
             if np.asarray(a).size and np.issubdtype(np.asarray(a).dtype, np.floating)]
    return {"init_o0_xla_s": t1 - t0, "init_o0_run_s": t2 - t1,
            "init_o0_max_abs_diff": max(diffs, default=0.0)}


def bench_one(cfgs, seeds: int, chunks: int, hlo_wanted: bool = False, dump: str = "",
              overlap: bool = False, init_o0: bool = False) -> dict:
    """cfgs: one Config per algorithm of the program (config.resolve_group).
    overlap: trace and compile the chunk program in a second thread (from the init
    state's abstract shapes) while the init program compiles and runs, instead of
    after it (an experiment on the first compile, NOTES.md 13; lower_s and
    xla_compile_s are then the chunk's in that thread, from t0).
    init_o0: also compile the init program, which runs once, without XLA's backend
    optimizations, after the timed compile (an experiment on the first compile,
    NOTES.md 22: `init_at_o0`)."""
    # One algorithm uses only what every version of the package has, so this script
    # also times the baseline packages of older commits (experiments/gpu/make_base.sh).
    cfgs = [dataclasses.replace(c, seeds=seeds) for c in cfgs]
    members = len(cfgs) * seeds
    if len(cfgs) == 1:
        cfg = cfgs[0]
        trainer = make_train(cfg)
    else:
        from jbtd3.train import make_group_train

        cfg = config.program_config(cfgs)
        trainer = make_group_train(cfgs)
    layout = parallel.make_layout(members, parallel.resolve_devices(cfg.devices))
    t0 = time.perf_counter()
    init, chunk = parallel.programs(trainer, layout)
    inputs = (parallel.seed_keys(cfg.seed, layout.padded) if len(cfgs) == 1
              else parallel.member_inputs(cfgs, layout))
    # the init program's own split: trace and lower, XLA, run (init_s is their sum)
    i0 = time.perf_counter()
    init_low = init.lower(inputs)
    i1 = time.perf_counter()
    init = init_low.compile()
    i2 = time.perf_counter()
    init_split = {"init_lower_s": i1 - i0, "init_xla_s": i2 - i1}
    split = {}  # starts_xla_s, run_xla_s: the two programs of a parallel.Chunk
    if overlap:
        import concurrent.futures

        abstract = init_low.out_info  # the init state's shapes, dtypes and shardings
        marks = {}

        def build():
            marks["start"] = time.perf_counter()
            low = chunk.lower(abstract, np.int32(0))
            marks["lowered"] = time.perf_counter()
            done = low.compile()
            marks["compiled"] = time.perf_counter()
            return done

        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            future = pool.submit(build)
            state = init(inputs)
            jax.block_until_ready(state)
            t1 = time.perf_counter()
            chunk = future.result()
        t3 = time.perf_counter()
        lower_s, xla_s = (marks["lowered"] - marks["start"],
                          marks["compiled"] - marks["lowered"])
    else:
        state = init(inputs)
        jax.block_until_ready(state)
        t1 = time.perf_counter()
        lowered = chunk.lower(state, np.int32(0))
        t2 = time.perf_counter()
        # parallel.Chunk (NOTES 23): the chunk's and its evaluation starts' XLA
        # compiles apart; older packages (.base) compile one program
        two = isinstance(lowered, getattr(parallel, "Chunk", ()))
        chunk = lowered.compile(split) if two else lowered.compile()
        t3 = time.perf_counter()
        lower_s, xla_s = t2 - t1, t3 - t2
    compile_s = t3 - t0
    if init_o0:
        init_split.update(init_at_o0(init_low, inputs, state))
    text = (chunk.as_text() or "") if hlo_wanted or dump else ""
    hlo = hlo_stats(text) if hlo_wanted else {}
    if dump:
        os.makedirs(dump, exist_ok=True)
        with gzip.open(os.path.join(dump, f"chunk_s{seeds}.hlo.txt.gz"), "wt") as f:
            f.write(text)
    state, _, ret = chunk(state, np.int32(0))
    jax.block_until_ready(ret)
    times = []
    for c in range(1, chunks + 1):
        t = time.perf_counter()
        state, m, ret = chunk(state, np.int32(c))
        jax.block_until_ready(ret)
        times.append(time.perf_counter() - t)
    if dump:  # one more learning chunk, profiled (not timed: tracing slows it)
        with jax.profiler.trace(os.path.join(dump, f"profile_s{seeds}"),
                                create_perfetto_trace=True):
            state, m, ret = chunk(state, np.int32(chunks + 1))
            jax.block_until_ready(ret)
    # chunk 1 contains the warm-up: report the median of the learning chunks
    dt = float(np.median(times[1:] if len(times) > 1 else times))
    steps = cfg.env_steps_per_chunk
    return {
        "seeds": seeds, "algos": [c.algo for c in cfgs], "members": members, "overlap": overlap,
        "compile_s": compile_s, "init_s": t1 - t0, **init_split,
        "init_run_s": t1 - i2, "lower_s": lower_s,
        "xla_compile_s": xla_s, **split, "chunk_s": times,
        "env_steps_per_s_per_seed": steps / dt, "env_steps_per_s_total": steps * members / dt,
        "updates_per_s_total": steps * members / dt,  # UTD 1: one update per env step
        "us_per_update_step": dt / steps * 1e6,
        "est_1M_steps_s": 1e6 / (steps / dt),
        "finite": bool(np.all(np.asarray(parallel.gather(m.finite))[:members])),
        "devices": 1 if layout.mesh is None else layout.mesh.size, "seeds_run": layout.padded,
        "hlo": hlo,
    }


def seed_counts(text: str) -> list[int]:
    """'1,10,100' -> [1, 10, 100]; argparse reports anything else in one line."""
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        counts = []
    if not counts or min(counts) <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive counts like 1,10,100")
    return counts


def dump_problem(dump: str, seeds: list[int], force: bool) -> str:
    """Why --dump cannot take this run's files ('' if it can): a path that is not a
    folder, or one holding a dump of these seed counts already (kept unless --force)."""
    if not dump:
        return ""
    if os.path.exists(dump) and not os.path.isdir(dump):
        return f"--dump {dump!r}: not a folder"
    try:  # (made now: a folder it cannot make or write would fail after the compile)
        logio.make_output_folder(Path(dump))
    except OSError as e:
        return f"--dump {dump!r}: not a folder that can be made or written ({e.strerror or e})"
    taken = [n for s in seeds for n in (f"chunk_s{s}.hlo.txt.gz", f"profile_s{s}")
             if os.path.exists(os.path.join(dump, n))]
    if taken and not force:
        return f"--dump {dump!r} holds {taken[0]} already (use --force to replace it)"
    return ""


def positive_int(text: str) -> int:
    if not text.isdigit() or int(text) <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive count")
    return int(text)


def main(argv=None) -> int:
    p = logio.OneLineParser()
    p.add_argument("--seeds", default="1,10", type=seed_counts,
                   help="comma list of positive seed counts")
    p.add_argument("--chunks", type=positive_int, default=3)
    p.add_argument("--out", default="",
                   help="a .json file for the rows (and a .md table beside it)")
    p.add_argument("--force", action="store_true",
                   help="replace an --out file (or a --dump of the same seeds) already there")
    p.add_argument("--overlap", action="store_true",
                   help="compile the chunk program while the init program compiles and runs")
    p.add_argument("--init-o0", action="store_true",
                   help="also time the init program compiled without XLA's backend optimizations")
    p.add_argument("--hlo", action="store_true",
                   help="count launch-sized ops per computation of the compiled chunk")
    p.add_argument("--dump", default="",
                   help="folder for the optimized HLO and a profile of one chunk call")
    args, rest = p.parse_known_args(argv)
    try:
        over = config.parse_overrides(rest)
        cfgs = (config.resolve_group(over) if "," in str(over.get("algo", ""))
                else [config.resolve(over)])
        parallel.resolve_devices(cfgs[0].devices)
        for n in args.seeds:  # each row's config (e.g. a seed count too large), up front
            (config.resolve_group if len(cfgs) > 1 else config.resolve)({**over, "seeds": n})
        problem = (args.out and logio.out_file_problem(args.out, ".json", args.force,
                                                       beside=(".md",))) or dump_problem(
            args.dump, args.seeds, args.force)
        if problem:  # before the compiles and timings it would lose
            raise ValueError(problem)
    except (config.ConfigError, ValueError) as e:
        print(f"bench.py: error: {e}", file=sys.stderr)
        return 2
    dev = jax.devices()[0].device_kind
    rows = []
    cfg = cfgs[0] if len(cfgs) == 1 else config.program_config(cfgs)
    for s in args.seeds:
        r = bench_one(cfgs, s, args.chunks, args.hlo, args.dump, args.overlap, args.init_o0)
        rows.append(r)
        print(f"{dev} {cfg.env} {','.join(r['algos'])} arch={cfg.arch} "
              f"num_envs={cfg.num_envs} seeds={s:4d}: "
              f"compile {r['compile_s']:5.1f} s, {r['env_steps_per_s_per_seed']:9,.0f} steps/s "
              f"per seed, {r['env_steps_per_s_total']:10,.0f} total, "
              f"{r['us_per_update_step']:6.1f} us/step, 1M steps in {r['est_1M_steps_s']:5.0f} s "
              f"(init {r['init_s']:.1f} s: XLA {r['init_xla_s']:.1f} s; chunk trace "
              f"{r['lower_s']:.1f} s, XLA {r['xla_compile_s']:.1f} s)",
              flush=True)
    result = {"device": dev, "jax": jax.__version__, "command": " ".join(sys.argv),
              "xla_flags": os.environ.get("XLA_FLAGS", ""),
              # the package timed: this tree's, or an older commit's (.base/NAME)
              "package": os.path.dirname(os.path.abspath(parallel.__file__)),
              # the seed counts are the rows' (--seeds), not the config's default
              "config": {**vars(cfg), "seeds": list(args.seeds)}, "rows": rows}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2, default=str)
        md = ["| seeds | compile s | env steps/s per seed | total | us/step | 1M steps s |",
              "|---|---|---|---|---|---|"]
        md += [f"| {r['seeds']} | {r['compile_s']:.1f} | {r['env_steps_per_s_per_seed']:,.0f} | "
               f"{r['env_steps_per_s_total']:,.0f} | {r['us_per_update_step']:.1f} | "
               f"{r['est_1M_steps_s']:.0f} |" for r in rows]
        with open(args.out[:-len(".json")] + ".md", "w") as f:
            head = f"{dev}, jax {jax.__version__}: `{' '.join(sys.argv)}`\n\n"
            f.write(head + "\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
