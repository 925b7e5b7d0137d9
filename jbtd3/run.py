"""The CLI: `python -m jbtd3.run env=hopper seeds=10 [key=value ...]`.

Parses overrides, builds one program for all seeds (jit of vmap, seeds sharded
over the devices), loops over chunk calls on the host to print progress, write
metrics and checkpoints, and prints a per-seed table and the Table 1 statistic.
`resume=<folder>` continues a stopped run from its checkpoint.
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

USAGE = """usage: python -m jbtd3.run [key=value ...]
  e.g. python -m jbtd3.run env=hopper seeds=10
       python -m jbtd3.run env=walker2d algo=td3 total_steps=200000 out=runs/w
       python -m jbtd3.run resume=runs/w
Every field of jbtd3.config.Config can be set; see README.md."""
RESUME_KEYS = ("resume", "time_limit", "checkpoint_every")


def fail(msg: str) -> int:
    print(f"jbtd3: error: {msg}", file=sys.stderr)
    return 2


def replay_bytes_per_seed(cfg, obs_size: int, action_size: int) -> int:
    floats_per_transition = 2 * obs_size + action_size + 3
    return cfg.buffer_rows * cfg.num_envs * floats_per_transition * 4


def device_memory_limit():
    import jax

    stats = jax.local_devices()[0].memory_stats() or {}
    return stats.get("bytes_limit")


def train_row(m, s: int) -> dict:
    """Training metrics of seed s for one chunk (JSON-ready)."""
    return {
        "beta": float(m.beta[s]), "beta_updates": int(m.beta_updates[s]),
        "beta_g": float(m.beta_g[s]), "critic_loss": float(m.critic_loss[s]),
        "actor_loss": float(m.actor_loss[s]), "q_mean": float(m.q_mean[s]),
        "train_return": float(m.train_return[s]), "train_episodes": int(m.episodes[s]),
        "alpha": float(m.alpha[s]),  # SAC's temperature; NaN for the TD3 family
    }


def load_config(argv):
    """(cfg, resume folder or None); ConfigError on bad input."""
    from jbtd3 import config, logio

    overrides = config.parse_overrides(argv)
    if not overrides.get("resume"):
        return config.resolve(overrides), None
    folder = Path(overrides["resume"])
    extra = sorted(set(overrides) - set(RESUME_KEYS))
    if extra:
        raise config.ConfigError(f"{extra[0]}: only {', '.join(RESUME_KEYS)} go with resume=")
    if not (folder / "config.json").is_file() or not (folder / "checkpoint").is_dir():
        raise config.ConfigError(f"resume={str(folder)!r}: no run folder with a checkpoint")
    rec = logio.read_json(folder / "config.json")
    keep = {k: v for k, v in overrides.items() if k != "resume"}
    return config.from_record(rec, keep), folder


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help", "help") for a in argv):
        print(USAGE)
        return 0
    from jbtd3 import config, logio

    try:
        cfg, resume = load_config(argv)
    except config.ConfigError as e:
        return fail(str(e))
    folder = resume or Path(cfg.out or time.strftime(f"runs/{cfg.env}-{cfg.algo}-%Y%m%d-%H%M%S"))
    if resume is None and logio.folder_taken(folder):
        return fail(f"out={str(folder)!r} already exists and is not empty; choose another out")

    import jax
    import numpy as np

    from jbtd3 import envs, parallel, stats
    from jbtd3.train import make_train

    parallel.maybe_initialize_distributed()
    try:
        layout = parallel.make_layout(cfg.seeds, parallel.resolve_devices(cfg.devices))
    except ValueError as e:
        return fail(str(e))
    n_dev = 1 if layout.mesh is None else layout.mesh.size
    env = envs.make_env(cfg.env, cfg.physics)
    per_seed = replay_bytes_per_seed(cfg, env.obs_size, env.action_size)
    per_device = per_seed * layout.padded // n_dev
    limit = device_memory_limit()
    if limit is not None and per_device > 0.8 * limit:
        return fail(
            f"replay buffers need {per_device / 2**30:.1f} GiB per device "
            f"({per_seed / 2**20:.0f} MiB per seed x {layout.padded // n_dev} seeds) but a "
            f"device has {limit / 2**30:.1f} GiB; lower seeds or buffer_size, or add devices"
        )
    main_process = jax.process_index() == 0
    if resume is None and main_process:
        folder.mkdir(parents=True, exist_ok=True)
        logio.write_json(folder / "config.json", logio.config_record(cfg))

    device = jax.devices()[0]
    print(
        f"jbtd3: {cfg.algo} on {cfg.env} ({env.obs_size} obs, {env.action_size} act), "
        f"{cfg.seeds} seeds x {cfg.num_chunks * cfg.env_steps_per_chunk:,} steps, "
        f"{cfg.num_envs} envs/seed, on {n_dev} x {device.device_kind}"
        f"{f' ({layout.padded} seeds run, padded)' if layout.padded != cfg.seeds else ''}; replay "
        f"{per_seed / 2**20:.0f} MiB/seed; {'resuming' if resume else 'writing'} {folder}",
        flush=True,
    )
    trainer = make_train(cfg, env)
    t_start = time.perf_counter()
    init, chunk = parallel.programs(trainer, layout)
    state = init(parallel.seed_keys(cfg.seed, layout.padded))
    chunk = chunk.lower(state, np.int32(0)).compile()
    compile_s = time.perf_counter() - t_start
    print(f"jbtd3: compiled in {compile_s:.1f} s", flush=True)

    progress = {"next_call": 0, "pending": {}, "bad_seeds": {}, "call_s": [],
                "compile_s": [compile_s]}
    steps, curves = [], []
    if resume is not None:
        state, progress = logio.load_checkpoint(folder, state)
        progress["compile_s"].append(compile_s)
        steps, curves = logio.read_curves(folder, cfg.seeds)
        if progress["next_call"] >= cfg.num_calls:
            print(f"jbtd3: {folder} is already complete; nothing to resume")
            return 0
        print(f"jbtd3: resuming at call {progress['next_call']} of {cfg.num_calls}", flush=True)

    writer = logio.MetricsWriter(folder, jax.process_index() if jax.process_count() > 1 else None,
                                 tensorboard=cfg.tensorboard)
    mine = parallel.own_seeds(layout)  # this process writes these seeds' rows
    lag = cfg.eval_slots - 1  # calls between an evaluation's start and its result
    pending, bad_seeds = progress["pending"], progress["bad_seeds"]
    last_print, evals_since_ckpt, t_train = 0.0, 0, time.perf_counter()
    interrupted = stopped = False
    latest = {}

    def absorb(c, m, ret):
        """Host work for call c's outputs; returns the evaluated step or None."""
        m, ret = parallel.gather((m, ret))
        m, ret = jax.tree_util.tree_map(lambda x: np.asarray(x)[: cfg.seeds], (m, ret))
        latest["beta"] = m.beta
        if c < cfg.num_chunks:  # call c trained env steps c*E .. (c+1)*E
            rows = [train_row(m, s) for s in range(cfg.seeds)]
            pending[str((c + 1) * cfg.env_steps_per_chunk)] = rows
            for s in np.flatnonzero(~m.finite):
                if str(s) not in bad_seeds:
                    bad_seeds[str(s)] = (c + 1) * cfg.env_steps_per_chunk
                    kept = logio.keep_last_finite(folder) if main_process else None
                    print(f"jbtd3: warning: seed {s} produced non-finite losses or Q values "
                          f"by env step {bad_seeds[str(s)]}; the other seeds go on"
                          + (f"; last finite checkpoint kept in {kept}" if kept else ""),
                          file=sys.stderr, flush=True)
        progress["next_call"] = c + 1
        if c < lag:
            return None
        step = (c - lag) * cfg.env_steps_per_chunk  # the evaluated policy's step
        steps.append(step)
        curves.append(ret.mean(axis=1))
        trained = pending.pop(str(step), None)
        writer.write([{"seed": s, "env_step": step, "eval_return": float(ret[s].mean()),
                       "eval_return_std": float(ret[s].std()),
                       **(trained[s] if trained else {})} for s in mine])
        return step

    def checkpoint():
        jax.block_until_ready(state)
        logio.save_checkpoint(folder, state, progress)

    first_call = progress["next_call"]
    # Ctrl-C: finish the call in flight, checkpoint, write the summary, exit 130.
    # A second Ctrl-C aborts at once.
    sigint = {"seen": False}

    def on_sigint(signum, frame):
        if sigint["seen"]:
            raise KeyboardInterrupt
        sigint["seen"] = True
        print("jbtd3: Ctrl-C: stopping after this chunk (again to abort)", file=sys.stderr)

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        for c in range(first_call, cfg.num_calls):
            t_call = time.perf_counter()
            state, m, ret = chunk(state, np.int32(c))
            step = absorb(c, m, ret)
            progress["call_s"].append(time.perf_counter() - t_call)
            if sigint["seen"]:
                interrupted = True
                print(f"jbtd3: interrupted; checkpointing (resume={folder})", file=sys.stderr)
                break
            if step is None:
                continue
            evals_since_ckpt += 1
            if cfg.checkpoint_every and evals_since_ckpt >= cfg.checkpoint_every:
                checkpoint()
                evals_since_ckpt = 0
            now = time.perf_counter()
            stopped = cfg.time_limit > 0 and now - t_train > cfg.time_limit
            if step > 0 and (now - last_print > 5.0 or c == cfg.num_calls - 1 or stopped):
                last_print = now
                elapsed = now - t_train
                per_call = elapsed / (c + 1 - first_call)
                rate = cfg.env_steps_per_chunk * cfg.seeds / per_call
                beta = float(np.mean(latest["beta"]))
                print(
                    f"step {step:>9,}  eval {curves[-1].mean():9.2f} +- {curves[-1].std():7.2f}"
                    f"  beta {beta:.3f}  {rate:9,.0f} steps/s  "
                    f"eta {per_call * (cfg.num_calls - c - 1):6.0f} s",
                    flush=True,
                )
            if stopped:
                print(f"jbtd3: time_limit={cfg.time_limit:g} s reached; stopping "
                      f"(resume={folder})", flush=True)
                break
    finally:
        signal.signal(signal.SIGINT, previous)
    writer.close()
    checkpoint()
    wall = time.perf_counter() - t_start
    train_s = sum(progress["call_s"])
    curves = np.stack(curves, axis=1)  # [seeds, evals]
    finite_seeds = [s for s in range(cfg.seeds) if str(s) not in bad_seeds]
    summary = stats.summarize(curves)
    if bad_seeds and finite_seeds:  # the table statistic over the seeds that stayed finite
        summary.update({f"{k}_finite_seeds": v for k, v in
                        stats.summarize(curves[finite_seeds]).items() if "table1" in k})
    steps_done = steps[-1] if steps else 0
    summary.update({
        "env": cfg.env, "algo": cfg.algo, "seeds": cfg.seeds, "env_steps_per_seed": steps_done,
        "device": device.device_kind, "devices": n_dev, "seeds_run": layout.padded,
        "jax": jax.__version__, "compile_s": progress["compile_s"], "train_s": train_s,
        "wall_s_this_process": wall,
        "env_steps_per_s_total": steps_done * cfg.seeds / max(train_s, 1e-9),
        "final_beta": np.asarray(parallel.gather(state.agent.beta))[: cfg.seeds].tolist(),
        "non_finite_seeds": bad_seeds, "call_s": progress["call_s"],
        "complete": progress["next_call"] >= cfg.num_calls,
        "interrupted": interrupted, "stopped_by_time_limit": stopped,
        "command": "python -m jbtd3.run " + " ".join(argv),
    })
    if main_process:
        logio.write_json(folder / "summary.json", summary)
    print(f"\n{'seed':>4} {'max eval':>10} {'final eval':>11} {'beta':>7}")
    for s in range(cfg.seeds):
        print(f"{s:>4} {summary['per_seed_max'][s]:10.2f} {summary['per_seed_final'][s]:11.2f} "
              f"{summary['final_beta'][s]:7.3f}")
    print(
        f"\nTable 1 ({cfg.algo}, {cfg.env}, {steps_done:,} steps, {cfg.seeds} seeds): "
        f"max eval return {summary['table1_mean']:.1f} +- {summary['table1_std']:.1f}; "
        f"max of mean curve {summary['max_of_mean']:.1f}; final "
        f"{summary['final_mean']:.1f} +- {summary['final_std']:.1f}"
    )
    print(f"wall {wall:.1f} s (compile {compile_s:.1f} s); results in {folder}")
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
