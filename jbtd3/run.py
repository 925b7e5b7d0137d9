"""The CLI: `python -m jbtd3.run env=hopper seeds=10 [key=value ...]`.

Parses overrides, builds one program for all seeds (jit of vmap), loops over
chunks on the host to print progress and write metrics, and prints a per-seed
table and the Table 1 statistic at the end.
"""

from __future__ import annotations

import sys
import time

USAGE = """usage: python -m jbtd3.run [key=value ...]
  e.g. python -m jbtd3.run env=hopper seeds=10
       python -m jbtd3.run env=walker2d algo=td3 total_steps=200000 out=runs/w
Every field of jbtd3.config.Config can be set; see README.md."""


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


def _row(m, ret, s: int, step: int) -> dict:
    row = {"seed": s, "env_step": step, "eval_return": float(ret[s].mean()),
           "eval_return_std": float(ret[s].std())}
    if m is not None:
        row.update({
            "beta": float(m.beta[s]), "beta_updates": int(m.beta_updates[s]),
            "beta_g": float(m.beta_g[s]), "critic_loss": float(m.critic_loss[s]),
            "actor_loss": float(m.actor_loss[s]), "q_mean": float(m.q_mean[s]),
            "train_return": float(m.train_return[s]), "train_episodes": int(m.episodes[s]),
        })
    return row


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help", "help") for a in argv):
        print(USAGE)
        return 0
    from jbtd3 import config

    try:
        cfg = config.resolve(config.parse_overrides(argv))
    except config.ConfigError as e:
        return fail(str(e))

    from jbtd3 import logio

    out = cfg.out or time.strftime(f"runs/{cfg.env}-{cfg.algo}-%Y%m%d-%H%M%S")
    from pathlib import Path

    if cfg.out and Path(out).exists() and (not Path(out).is_dir() or any(Path(out).iterdir())):
        return fail(f"out={out!r} already exists and is not empty; choose another out")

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
    try:
        folder = logio.claim_folder(out) if main_process else Path(out)
    except logio.RunFolderError as e:
        return fail(str(e))
    if main_process:
        logio.write_json(folder / "config.json", logio.config_record(cfg))

    device = jax.devices()[0]
    print(
        f"jbtd3: {cfg.algo} on {cfg.env} ({env.obs_size} obs, {env.action_size} act), "
        f"{cfg.seeds} seeds x {cfg.num_chunks * cfg.env_steps_per_chunk:,} steps, "
        f"{cfg.num_envs} envs/seed, on {n_dev} x {device.device_kind}"
        f"{f' ({layout.padded} seeds run, padded)' if layout.padded != cfg.seeds else ''}; replay "
        f"{per_seed / 2**20:.0f} MiB/seed; writing {folder}",
        flush=True,
    )
    trainer = make_train(cfg, env)
    keys = parallel.seed_keys(cfg.seed, layout.padded)
    t_start = time.perf_counter()
    init, chunk = parallel.programs(trainer, layout)
    state = init(keys)
    chunk = chunk.lower(state, np.int32(0)).compile()
    compile_s = time.perf_counter() - t_start
    print(f"jbtd3: compiled in {compile_s:.1f} s", flush=True)

    writer = logio.MetricsWriter(folder, jax.process_index() if jax.process_count() > 1 else None)
    mine = parallel.own_seeds(layout)  # this process writes these seeds' rows
    curves, pending, last_print, bad_seeds, call_s = [], {}, 0.0, {}, []
    lag = cfg.eval_slots - 1  # calls between an evaluation's start and its result
    t_train = time.perf_counter()
    interrupted = stopped = False
    try:
        for c in range(cfg.num_calls):
            state, m, ret = chunk(state, np.int32(c))
            m, ret = parallel.gather((m, ret))
            m, ret = jax.tree_util.tree_map(lambda x: np.asarray(x)[: cfg.seeds], (m, ret))
            call_s.append(time.perf_counter() - t_train - sum(call_s))
            if c < cfg.num_chunks:  # chunk c trained env steps c*E .. (c+1)*E
                pending[(c + 1) * cfg.env_steps_per_chunk] = m
                for s in np.flatnonzero(~m.finite):
                    if s not in bad_seeds:
                        bad_seeds[int(s)] = (c + 1) * cfg.env_steps_per_chunk
                        print(f"jbtd3: warning: seed {s} produced non-finite losses or Q "
                              f"values by env step {bad_seeds[s]}", file=sys.stderr, flush=True)
            if c < lag:
                continue
            step = (c - lag) * cfg.env_steps_per_chunk  # the evaluated policy's step
            curves.append(ret.mean(axis=1))
            mstep = pending.pop(step, None)
            writer.write([_row(mstep, ret, s, step) for s in mine])
            now = time.perf_counter()
            stop = cfg.time_limit > 0 and now - t_train > cfg.time_limit
            if step > 0 and (now - last_print > 5.0 or c == cfg.num_calls - 1 or stop):
                last_print = now
                elapsed = now - t_train
                eta = elapsed / (c + 1) * (cfg.num_calls - c - 1)
                beta = f"beta {mstep.beta.mean():.3f}  q {np.nanmean(mstep.q_mean):8.2f}  "
                print(
                    f"step {step:>9,}  eval {curves[-1].mean():9.2f} +- {curves[-1].std():7.2f}"
                    f"  {beta}{step * cfg.seeds / elapsed:9,.0f} steps/s  eta {eta:6.0f} s",
                    flush=True,
                )
            if stop:
                stopped = True
                print(f"jbtd3: time_limit={cfg.time_limit:g} s reached; stopping", flush=True)
                break
    except KeyboardInterrupt:
        interrupted = True
        print("jbtd3: interrupted; writing what was done", file=sys.stderr)
    writer.close()
    jax.block_until_ready(state)
    wall = time.perf_counter() - t_start
    train_s = time.perf_counter() - t_train
    curves = np.stack(curves, axis=1)  # [seeds, evals]
    summary = stats.summarize(curves)
    steps_done = max(curves.shape[1] - 1, 0) * cfg.env_steps_per_chunk
    summary.update({
        "env": cfg.env, "algo": cfg.algo, "seeds": cfg.seeds, "env_steps_per_seed": steps_done,
        "device": device.device_kind, "jax": jax.__version__, "compile_s": compile_s,
        "train_s": train_s, "wall_s": wall,
        "env_steps_per_s_total": steps_done * cfg.seeds / max(train_s, 1e-9),
        "final_beta": np.asarray(parallel.gather(state.agent.beta))[: cfg.seeds].tolist(),
        "devices": n_dev, "seeds_run": layout.padded,
        "non_finite_seeds": {str(k): v for k, v in bad_seeds.items()},
        "call_s": call_s, "interrupted": interrupted, "stopped_by_time_limit": stopped,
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
