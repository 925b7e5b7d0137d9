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
RESUME_KEYS = ("resume", "time_limit", "checkpoint_every", "progress")


def fail(msg: str) -> int:
    print(f"jbtd3: error: {msg}", file=sys.stderr)
    return 2


def replay_bytes_per_seed(cfg, env) -> int:
    floats_per_transition = 2 * env.obs_size + env.action_size + 3
    if cfg.store_sim_state:
        import jax

        state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))[0]
        floats_per_transition += jax.eval_shape(env.sim_state, state).shape[-1]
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


def finite_per_seed(tree):
    """[seeds] bool: every floating-point leaf of each seed's slice is finite."""
    import jax
    import jax.numpy as jnp

    ok = [jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1)
          for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(ok), axis=0)


def clock(seconds: float) -> str:
    seconds = max(0, round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class Reporter:
    """Per-chunk progress as a rich bar, plain lines or nothing (`progress=`), and
    the messages printed while training, so that a live bar is never garbled:
    while it is shown, warnings go through its console, above the bar."""

    def __init__(self, mode: str, total_steps: int, done_steps: int):
        if mode == "auto":
            isatty = getattr(sys.stdout, "isatty", None)
            mode = "bar" if isatty is not None and isatty() else "lines"
        self.mode, self.bar, self.last_line, self.eval = mode, None, 0.0, "eval -"
        self.total, self.t0 = total_steps, time.perf_counter()
        if mode != "bar":
            return
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn
        from rich.text import Text

        class Bar(Progress):  # the bar line, and under it a line of statistics
            stats = ""

            def get_renderables(self):
                yield self.make_tasks_table(self.tasks)
                yield Text(self.stats)

        # progress=bar draws even into a file or a pipe; auto only on a terminal.
        # Redrawn once per chunk (and when a message is printed above it).
        self.bar = Bar(BarColumn(bar_width=24), TextColumn("{task.fields[info]}"),
                       console=Console(file=sys.stdout, force_terminal=True),
                       auto_refresh=False)
        self.task = self.bar.add_task("train", total=total_steps, completed=done_steps,
                                      info=f"{done_steps:,}/{total_steps:,} steps")
        self.bar.stats = "eval -  beta -"
        self.bar.start()

    def chunk(self, done_steps: int, rate: float, eta_s: float, evaluation, beta: float,
              last: bool) -> None:
        """After every chunk call; `evaluation`: (step, mean, std) of the latest
        evaluation over the finite seeds, or None (lines are printed only then)."""
        if self.bar is not None:
            if evaluation is not None:
                step, mean, std = evaluation
                self.eval = f"eval {mean:.2f} +- {std:.2f} (step {step:,})"
            self.bar.stats = (f"{self.eval}  beta {beta:.3f}  "
                              f"elapsed {clock(time.perf_counter() - self.t0)}")
            self.bar.update(self.task, completed=done_steps,
                            info=f"{done_steps:,}/{self.total:,} steps  {rate:,.0f} steps/s  "
                                 f"eta {clock(eta_s)}")
            self.bar.refresh()
            return
        now = time.perf_counter()
        if (self.mode != "lines" or evaluation is None or evaluation[0] == 0
                or not (now - self.last_line > 5.0 or last)):
            return
        self.last_line = now
        step, mean, std = evaluation
        print(f"step {step:>9,}  eval {mean:9.2f} +- {std:7.2f}  beta {beta:.3f}  "
              f"{rate:9,.0f} steps/s  eta {eta_s:6.0f} s", flush=True)

    def warn(self, msg: str) -> None:
        """A warning: on stderr, or above the bar while it is shown."""
        if self.bar is not None:
            self.bar.console.print(msg, markup=False, highlight=False, soft_wrap=True)
        else:
            print(msg, file=sys.stderr, flush=True)

    def note(self, msg: str) -> None:
        if self.bar is not None:
            self.bar.console.print(msg, markup=False, highlight=False, soft_wrap=True)
        else:
            print(msg, flush=True)

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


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
    if cfg.wandb:
        try:
            logio.import_wandb()
        except ImportError:
            return fail(logio.WANDB_MISSING)

    import jax

    from jbtd3 import envs, parallel

    parallel.maybe_initialize_distributed()
    try:
        layout = parallel.make_layout(cfg.seeds, parallel.resolve_devices(cfg.devices))
    except ValueError as e:
        return fail(str(e))
    n_dev = 1 if layout.mesh is None else layout.mesh.size
    env = envs.make_env(cfg.env, cfg.physics)
    per_seed = replay_bytes_per_seed(cfg, env)
    per_device = per_seed * layout.padded // n_dev
    limit = device_memory_limit()
    if limit is not None and per_device > 0.8 * limit:
        return fail(
            f"replay buffers need {per_device / 2**30:.1f} GiB per device "
            f"({per_seed / 2**20:.0f} MiB per seed x {layout.padded // n_dev} seeds) but a "
            f"device has {limit / 2**30:.1f} GiB; lower seeds or buffer_size, or add devices"
        )
    main_process = jax.process_index() == 0
    existed = folder.exists()
    if resume is None and main_process:
        folder.mkdir(parents=True, exist_ok=True)
        logio.write_json(folder / "config.json", logio.config_record(cfg))

    print(
        f"jbtd3: {cfg.algo} on {cfg.env} ({env.obs_size} obs, {env.action_size} act), "
        f"{cfg.seeds} seeds x {cfg.eval_steps[-1]:,} steps, "
        f"{cfg.num_envs} envs/seed, on {n_dev} x {jax.devices()[0].device_kind}"
        f"{f' ({layout.padded} seeds run, padded)' if layout.padded != cfg.seeds else ''}; replay "
        f"{per_seed / 2**20:.0f} MiB/seed; {'resuming' if resume else 'writing'} {folder}",
        flush=True,
    )
    sink = None
    if cfg.wandb and main_process:  # only process 0 logs to W&B
        try:
            sink = logio.WandbSink(folder, cfg)
        except Exception as e:  # bad project/entity, no login in online mode, ...
            if resume is None:  # leave nothing behind, as for other bad input
                import shutil

                shutil.rmtree(folder, ignore_errors=True)
                if existed:
                    folder.mkdir()
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            return fail(f"wandb.init failed: {first}")
    try:
        code, summary = run_training(cfg, argv, folder, resume, env, layout, main_process, sink)
    except BaseException:
        if sink is not None:
            sink.finish(exit_code=1)
        raise
    if sink is not None:  # a Ctrl-C stop (130) shows as such in W&B
        sink.finish(summary, exit_code=code or None)
    return code


def run_training(cfg, argv, folder, resume, env, layout, main_process,
                 sink) -> tuple[int, dict]:
    """Compile, loop over the chunk calls, write metrics, checkpoints and the
    summary; (exit code, summary)."""
    import jax
    import numpy as np

    from jbtd3 import logio, parallel, stats
    from jbtd3.train import make_train

    n_dev = 1 if layout.mesh is None else layout.mesh.size
    device = jax.devices()[0]
    trainer = make_train(cfg, env)
    t_start = time.perf_counter()
    init, chunk = parallel.programs(trainer, layout)
    state = init(parallel.seed_keys(cfg.seed, layout.padded))
    chunk = chunk.lower(state, np.int32(0)).compile()
    agent_finite = jax.jit(finite_per_seed)  # [seeds] bool, after every chunk
    agent_finite(state.agent).block_until_ready()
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
            return 0, {}
        print(f"jbtd3: resuming at call {progress['next_call']} of {cfg.num_calls}", flush=True)

    def checkpoint():
        jax.block_until_ready(state)
        logio.save_checkpoint(folder, state, progress)

    if resume is None:
        checkpoint()  # the initial state: a finite checkpoint exists from the start

    writer = logio.MetricsWriter(folder, jax.process_index() if jax.process_count() > 1 else None,
                                 tensorboard=cfg.tensorboard)
    mine = parallel.own_seeds(layout)  # this process writes these seeds' rows
    lag = cfg.eval_slots - 1  # calls between an evaluation's start and its result
    pending, bad_seeds = progress["pending"], progress["bad_seeds"]
    evals_since_ckpt, t_train = 0, time.perf_counter()
    interrupted = stopped = False
    latest = {}
    first_call = progress["next_call"]

    def steps_trained(calls: int) -> int:
        return cfg.eval_steps[min(calls, cfg.num_chunks)]

    report = Reporter(cfg.progress, steps_trained(cfg.num_calls), steps_trained(first_call))

    def absorb(c, m, ret, ok):
        """Host work for call c's outputs; returns the evaluated step or None."""
        m, ret, ok = parallel.gather((m, ret, ok))
        m, ret, ok = jax.tree_util.tree_map(lambda x: np.asarray(x)[: cfg.seeds], (m, ret, ok))
        latest["beta"] = m.beta
        if c < cfg.num_chunks:  # call c trained env steps eval_steps[c] .. [c + 1]
            rows = [train_row(m, s) for s in range(cfg.seeds)]
            pending[str(cfg.eval_steps[c + 1])] = rows
            # Losses and Q during the chunk, and the parameters it ended with.
            for s in np.flatnonzero(~(m.finite & ok)):
                if str(s) not in bad_seeds:
                    bad_seeds[str(s)] = cfg.eval_steps[c + 1]
                    kept = logio.keep_last_finite(folder) if main_process else None
                    at = (steps_trained(logio.read_json(kept / "progress.json")["next_call"])
                          if kept else None)
                    report.warn(
                        f"jbtd3: warning: seed {s} produced non-finite losses, Q values or "
                        f"parameters by env step {bad_seeds[str(s)]}; the other seeds go on"
                        + (f"; last finite checkpoint (env step {at}) kept in {kept}"
                           if kept else ""))
        progress["next_call"] = c + 1
        if c < lag:
            return None
        step = cfg.eval_steps[c - lag]  # the evaluated policy's step
        steps.append(step)
        curves.append(ret.mean(axis=1))
        trained = pending.pop(str(step), None)
        rows = [{"seed": s, "env_step": step, "eval_return": float(ret[s].mean()),
                 "eval_return_std": float(ret[s].std()), **(trained[s] if trained else {})}
                for s in range(cfg.seeds)]
        writer.write([rows[s] for s in mine])
        if sink is not None:
            sink.log(rows)
        return step

    # Ctrl-C: finish the call in flight, checkpoint, write the summary, exit 130.
    # A second Ctrl-C aborts at once.
    sigint = {"seen": False}

    def on_sigint(signum, frame):
        if sigint["seen"]:
            raise KeyboardInterrupt
        sigint["seen"] = True
        report.warn("jbtd3: Ctrl-C: stopping after this chunk (again to abort)")

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        for c in range(first_call, cfg.num_calls):
            t_call = time.perf_counter()
            state, m, ret = chunk(state, np.int32(c))
            step = absorb(c, m, ret, agent_finite(state.agent))
            progress["call_s"].append(time.perf_counter() - t_call)
            if sigint["seen"]:
                interrupted = True
                report.warn(f"jbtd3: interrupted; checkpointing (resume={folder})")
                break
            if step is not None:
                evals_since_ckpt += 1
                if cfg.checkpoint_every and evals_since_ckpt >= cfg.checkpoint_every:
                    checkpoint()
                    evals_since_ckpt = 0
            now = time.perf_counter()
            stopped = cfg.time_limit > 0 and now - t_train > cfg.time_limit
            per_call = (now - t_train) / (c + 1 - first_call)
            good = [s for s in range(cfg.seeds) if str(s) not in bad_seeds] or list(range(
                cfg.seeds))  # progress shows the seeds that stayed finite
            report.chunk(
                steps_trained(c + 1), cfg.env_steps_per_chunk * cfg.seeds / per_call,
                per_call * (cfg.num_calls - c - 1),
                None if step is None else (step, curves[-1][good].mean(), curves[-1][good].std()),
                float(np.mean(latest["beta"][good])), last=c == cfg.num_calls - 1 or stopped)
            if stopped:
                report.note(f"jbtd3: time_limit={cfg.time_limit:g} s reached; stopping "
                            f"(resume={folder})")
                break
    finally:
        signal.signal(signal.SIGINT, previous)
        report.stop()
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
        "final_beta": np.asarray(parallel.gather(state.agent.beta.value))[: cfg.seeds].tolist(),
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
              f"{summary['final_beta'][s]:7.3f}"
              + (f"  non-finite by env step {bad_seeds[str(s)]}" if str(s) in bad_seeds else ""))
    print(
        f"\nTable 1 ({cfg.algo}, {cfg.env}, {steps_done:,} steps, {cfg.seeds} seeds): "
        f"max eval return {summary['table1_mean']:.1f} +- {summary['table1_std']:.1f}; "
        f"max of mean curve {summary['max_of_mean']:.1f}; final "
        f"{summary['final_mean']:.1f} +- {summary['final_std']:.1f}"
    )
    if bad_seeds and finite_seeds:
        print(f"  over the {len(finite_seeds)} finite seeds: max eval return "
              f"{summary['table1_mean_finite_seeds']:.1f} +- "
              f"{summary['table1_std_finite_seeds']:.1f}")
    print(f"wall {wall:.1f} s (compile {compile_s:.1f} s); results in {folder}")
    return (130 if interrupted else 0), summary


if __name__ == "__main__":
    sys.exit(main())
