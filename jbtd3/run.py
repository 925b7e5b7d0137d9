"""The CLI: `python -m jbtd3.run env=hopper seeds=10 [key=value ...]`.

Parses overrides, builds one program for all seeds (jit of vmap, seeds sharded
over the devices, `parallel.programs`), loops over chunk calls on the host to
report progress (`progress.Reporter`), write metrics and checkpoints, and prints
a per-seed table and the Table 1 statistic. `resume=<folder>` continues a stopped
run from its checkpoint; `resume=<folder> total_steps=N` extends it to N steps.
`--help` prints every key (`cli_help`).

`algo=btd3,td3`: algorithms of one code path (config.resolve_group) as ONE
program whose members are algorithms x seeds; each algorithm's metrics and
summary go to <out>/<algo>/, an ordinary run folder; the joint checkpoint stays
in <out> (resume=<out> continues all of them).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import NamedTuple


def fail(msg: str) -> int:
    print(f"jbtd3: error: {msg}", file=sys.stderr)
    return 2


class Interrupts:
    """Ctrl-C over a run's life, as the SIGINT handler of `main` (and the SIGTERM
    one: a cluster's preemption or time limit stops the run as a Ctrl-C does, exit
    status 143).

    Before the training loop (imports, compilation, loading a checkpoint) and after
    it (the summaries), Ctrl-C leaves at once with status 130, printing what
    `on_leave()` did (it removes a new run's folder that holds no checkpoint yet).
    In the loop the first Ctrl-C only asks it to stop after the call in flight
    (checkpoint, summary, 130); a second leaves at once, the last checkpoint kept.
    A write under `writes()` (checkpoint, config, summary) is finished first.
    From the command line (`at_once`) leaving is os._exit: a KeyboardInterrupt
    raised inside XLA's compiler or a device transfer unwinds through C++ and can
    end in a segfault. Called in-process (a notebook, a test) it raises
    KeyboardInterrupt after the same clean-up, so the caller's process lives on."""

    def __init__(self, at_once: bool = False):
        self.at_once = at_once
        self.training = False  # the chunk loop runs: the first Ctrl-C stops it
        self.stop = False  # the loop was asked to stop
        self.writing = 0
        self.pending = False
        self.warn = lambda msg: print(msg, file=sys.stderr, flush=True)
        self.on_leave = lambda: "; nothing was written"  # what follows "interrupted"
        self.code = 130  # the exit status: 128 + the first signal's number

    def __call__(self, signum, frame):
        if signum == signal.SIGTERM and (self.stop or self.pending):
            return  # one SIGTERM twice (to the process and its group): the first counts
        if not self.stop and not self.pending:
            self.code = 128 + int(signum or signal.SIGINT)
        if self.training and not self.stop:
            self.stop = True
            name = "SIGTERM" if signum == signal.SIGTERM else "Ctrl-C"
            self.warn(f"jbtd3: {name}: stopping after this chunk (again to abort)")
        elif self.writing:
            self.pending = True
        else:
            self.leave()

    @contextlib.contextmanager
    def writes(self):
        self.writing += 1
        try:
            yield
        finally:
            self.writing -= 1
            if self.pending and not self.writing:
                self.leave()

    def leave(self):
        self.pending = False
        try:
            said = self.on_leave()
        except Exception as e:  # leaving anyway; say what could not be done
            said = f" ({type(e).__name__}: {e})"
        new_line = "\n" if sys.stderr.isatty() else ""  # past a progress bar
        print(f"{new_line}jbtd3: interrupted{said}", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        if not self.at_once:
            self.on_leave = lambda: ""  # done; a later Ctrl-C only interrupts
            raise KeyboardInterrupt
        os._exit(self.code)


def train_row(m, s: int) -> dict:
    """Training metrics of seed s for one chunk (JSON-ready)."""
    return {
        "beta": float(m.beta[s]), "beta_updates": int(m.beta_updates[s]),
        "beta_g": float(m.beta_g[s]), "critic_loss": float(m.critic_loss[s]),
        "actor_loss": float(m.actor_loss[s]), "q_mean": float(m.q_mean[s]),
        "train_return": float(m.train_return[s]), "train_episodes": int(m.episodes[s]),
        "train_faults": int(m.train_faults[s]),
        "alpha": float(m.alpha[s]),  # SAC's temperature; NaN for the TD3 family
    } | ({} if m.probe_faults is None else {"probe_faults": int(m.probe_faults[s])})


def fault_warning(key: str, member: str, n: int, step: int, bound: float) -> str:
    """The warning for a seed's first simulator faults: key train_faults (its
    training envs) or probe_faults (its greedy envs, beta_pairs=greedy)."""
    envs, stored = (("training", "so nothing from the blow-up is stored") if key == "train_faults"
                    else ("greedy-probe (beta_pairs=greedy)",
                          "so nothing from the blow-up reaches beta's pairs"))
    return (f"jbtd3: warning: {member}: {n} {envs} env step{'s' * (n != 1)} by env step "
            f"{step} gave non-finite or out-of-bound (beyond +-fault_bound) observations or "
            f"rewards (a simulator fault; physics=accurate is Brax's solver): each ended its "
            f"episode as a truncation with s' = s and reward 0, {stored}; later ones are "
            f"counted in summary.json's {key} (an env whose healthy values pass "
            f"fault_bound={bound:g} needs a larger one)")


def finite_per_seed(tree):
    """[seeds] bool: every floating-point leaf of each seed's slice is finite."""
    import jax
    import jax.numpy as jnp

    ok = [jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1)
          for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(ok), axis=0)


class Resume(NamedTuple):
    folder: Path
    record: dict  # its config.json
    old: object  # the Config it was started (or last extended) with (a group's program's)
    extended: bool  # total_steps= changes its schedule (Config.eval_steps)


def _same(value, recorded) -> bool:
    def norm(x):
        return list(x) if isinstance(x, (tuple, list)) else x

    return norm(value) == norm(recorded)


def algo_folders(folder: Path, cfgs) -> list[Path]:
    """Where each algorithm of a run writes its metrics and summary: the run
    folder itself, or <folder>/<algo> for each algorithm of a group."""
    return [folder] if len(cfgs) == 1 else [folder / c.algo for c in cfgs]


def group_record(cfgs) -> dict:
    """The fields a group's config.json and summaries carry ({} for one algorithm)."""
    return {} if len(cfgs) == 1 else {"group": [c.algo for c in cfgs]}


def solver_record(env) -> dict:
    """config.json's record of the MJX solver settings a run steps with (what
    physics=fast means may change between versions; Brax envs only)."""
    return {"solver": dict(env.solver)} if env.solver else {}


def env_source_record(spec: str) -> dict:
    """config.json's record of the file that defines the user's own env (its path
    and sha256), so that a resume can tell an edited env; {} for a built-in env."""
    from jbtd3 import envs, logio

    path = envs.source_file(spec)
    if path is None or not os.path.isfile(path):
        return {}
    return {"env_source": {"file": path, "sha256": logio.file_digest(path)}}


def write_configs(folder: Path, cfg, cfgs, **extra):
    """config.json of the run folder (the program's config) and, for a group, of
    each algorithm's folder (its own config)."""
    from jbtd3 import logio

    group = group_record(cfgs)
    logio.write_config(folder, cfg, **group, **extra)
    for c, f in zip(cfgs, algo_folders(folder, cfgs) if group else []):
        f.mkdir(exist_ok=True)
        logio.write_config(f, c, **group, **extra)


def load_config(argv):
    """([cfg per algorithm], Resume or None); ConfigError on bad input. With
    resume=, keys other than config.RESUME_KEYS must keep their recorded values;
    total_steps may not drop below the env steps already trained."""
    from jbtd3 import config, envs, logio

    overrides = config.parse_overrides(argv)
    if "resume" in overrides and not str(overrides["resume"]).strip():
        raise config.ConfigError("resume= needs a run folder: resume=<the out of an earlier run>")
    if not overrides.get("resume"):
        return config.resolve_group(overrides), None
    folder = Path(overrides["resume"])
    home, _ = logio.checkpoint_home(folder)
    if home != folder:
        raise config.ConfigError(f"resume={str(folder)!r}: one algorithm of the group run in "
                                 f"{str(home)!r}; resume the group: resume={home}")
    if (folder / "config.json").is_file() and os.environ.get("JAX_PROCESS_ID", "0") == "0" \
            and logio.recover_checkpoint(folder):
        print(f"jbtd3: note: {folder} was stopped while it replaced its checkpoint; the new "
              "one, complete (checkpoint.tmp), is now in its place", file=sys.stderr)
    if not (folder / "config.json").is_file() or not logio.has_checkpoint(folder):
        lacks = ("" if not folder.is_dir() else
                 " (it has no config.json)" if (folder / "checkpoint").is_dir()
                 and not (folder / "config.json").is_file() else
                 " (its checkpoint/ holds no train state: damaged)"
                 if (folder / "checkpoint").is_dir() else
                 " (it has no checkpoint)" if (folder / "config.json").is_file() else "")
        raise config.ConfigError(f"resume={str(folder)!r}: no run folder with a checkpoint"
                                 + lacks)
    try:
        rec = logio.read_config(folder)
        names = rec.get("group") or [None]
        recs = [rec] if names == [None] else [logio.read_config(folder / n) for n in names]
    except logio.RunFolderError as e:
        raise config.ConfigError(str(e)) from None
    try:
        olds = [config.from_record(r) for r in recs]
    except config.ConfigError as e:
        elsewhere = envs.not_built_here(rec.get("env"), e, "run")
        if elsewhere:
            raise config.ConfigError(f"resume={str(folder)!r}: {elsewhere}") from None
        raise config.ConfigError(f"resume={str(folder)!r}: its config.json is damaged: "
                                 f"{e}") from None
    old = config.program_config(olds)
    # compared with the run's resolved config, so a key newer than the run folder
    # counts at the value the run used (its default)
    recorded = dataclasses.asdict(old)
    if len(olds) > 1:
        recorded["algo"] = ",".join(names)
    changed = sorted(k for k in set(overrides) - set(config.RESUME_KEYS)
                     if not _same(overrides[k], recorded.get(k)))
    if changed:
        keys = ", ".join(config.RESUME_KEYS)
        raise config.ConfigError(f"{changed[0]}: only {keys} go with resume= "
                                 f"(the run has {changed[0]}={recorded.get(changed[0])!r})")
    keep = {k: v for k, v in overrides.items() if k in config.RESUME_KEYS and k != "resume"}
    cfgs = [config.from_record(r, keep) for r in recs]
    cfg = config.program_config(cfgs)
    extended = cfg.eval_steps != old.eval_steps
    if extended:
        try:
            next_call = logio.read_progress(folder)["next_call"]
        except logio.RunFolderError as e:
            raise config.ConfigError(f"resume={str(folder)!r}: its checkpoint has no "
                                     f"readable progress.json ({e})") from None
        done = min(next_call, old.num_chunks)
        trained = old.eval_steps[done]
        if cfg.eval_steps[-1] < trained:
            raise config.ConfigError(
                f"total_steps={cfg.total_steps}: the run has trained {trained:,} env steps "
                f"per seed already; extend it to at least that")
        if cfg.eval_steps[: done + 1] != old.eval_steps[: done + 1]:
            raise config.ConfigError(
                f"total_steps={cfg.total_steps}: the run's last chunk ended at {trained:,} "
                f"env steps, between evaluations every {old.eval_every:,}; only a run that "
                f"ended on that schedule can be extended")
        on_grid = -(-cfg.total_steps // cfg.eval_every) * cfg.eval_every + cfg.eval_every
        if dataclasses.replace(cfg, total_steps=on_grid).eval_steps[: len(cfg.eval_steps)] \
                != cfg.eval_steps:
            raise config.ConfigError(
                f"total_steps={cfg.total_steps}: an extension must end on the run's "
                f"evaluation schedule (a multiple of eval_every={cfg.eval_every:,}), or the "
                f"run could not be extended again")
        if cfg.eval_slots != old.eval_slots:
            raise config.ConfigError(
                f"total_steps={cfg.total_steps}: the longer run would keep {cfg.eval_slots} "
                f"evaluations in flight, this run keeps {old.eval_slots}; it cannot be extended")
    return cfgs, Resume(folder, rec, old, extended)


def main(argv: list[str] | None = None, exit_at_once: bool = False) -> int:
    """The CLI; exit_at_once: a Ctrl-C that leaves ends the process (Interrupts)."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help", "help") for a in argv):
        from jbtd3 import cli_help

        print(cli_help.help_text())
        return 0
    from jbtd3 import logio

    stop = Interrupts(exit_at_once)
    held = logio.folders_held()  # this call lets go of the locks it takes, no others
    if threading.current_thread() is not threading.main_thread():  # no handler there
        try:
            return start(argv, stop)
        finally:
            logio.let_folders_go(keep=held)
    previous = {k: signal.signal(k, stop) for k in (signal.SIGINT, signal.SIGTERM)}
    try:
        return start(argv, stop)
    finally:
        for k, handler in previous.items():
            if handler is not None:  # (None: one installed from C, not restorable)
                signal.signal(k, handler)
        logio.let_folders_go(keep=held)  # (the process's end would; main() in a test goes on)


def start(argv: list[str], stop: Interrupts) -> int:
    """main() under its Ctrl-C handler `stop`."""
    from jbtd3 import config, envs, logio, memory

    try:
        cfgs, resume = load_config(argv)
    except config.ConfigError as e:
        return fail(str(e))
    cfg = config.program_config(cfgs)  # the schedule and the program; cfgs: per algorithm
    label = ",".join(c.algo for c in cfgs)
    folder = resume.folder if resume else Path(cfg.out or time.strftime(
        f"runs/{envs.short_name(cfg.env)}-{label.replace(',', '+')}-%Y%m%d-%H%M%S"))
    named = resume is None and not cfg.out  # a default name: -2, -3, ... if it is taken
    if resume is not None and not os.access(folder, os.W_OK | os.X_OK):
        return fail(f"resume={str(folder)!r}: the folder is not writable")
    if resume is not None:  # from disk, before the minutes of a compile
        try:
            done = finished_on_disk(cfg, cfgs, resume)
        except logio.RunFolderError as e:
            return fail(str(e))
        if done:
            print(f"jbtd3: {folder} is already complete; nothing to resume")
            return 0
    if resume is None and not named and logio.folder_taken(folder):
        what = "is a file" if not folder.is_dir() else "already exists and is not empty"
        return fail(f"out={str(folder)!r} {what}; choose another out")
    if cfg.wandb and len(cfgs) > 1:
        return fail(f"wandb=true with algo={label}: W&B logs one algorithm per run; "
                    "run the algorithms one at a time to log them")
    if cfg.wandb:
        try:
            logio.import_wandb()
        except ImportError:
            return fail(logio.WANDB_MISSING)

    import jax

    from jbtd3 import parallel

    try:
        cache = logio.use_compile_cache(cfg.compile_cache)
    except OSError as e:
        if cfg.compile_cache != "auto":
            return fail(f"compile_cache={cfg.compile_cache!r}: cannot make its folder "
                        f"({e.strerror or e})")
        cache = None  # the default folder is a convenience: run without it
        print(f"jbtd3: note: no compilation cache ({e.filename}: {e.strerror or e}); "
              "compile_cache=DIR names another folder", file=sys.stderr)
    parallel.maybe_initialize_distributed()
    if jax.process_count() > 1 and threading.current_thread() is threading.main_thread():
        # The processes would not agree on the chunk to stop after (a collective
        # checkpoint of one beside a chunk of another: a deadlock); JAX's preemption
        # service may hold SIGTERM anyway. Ctrl-C is the user's, at one terminal.
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if named and jax.process_count() > 1:  # each process would name its own folder
        return fail(f"a run over {jax.process_count()} processes needs out=: one folder "
                    "that every process sees")
    try:
        layout = parallel.make_layout(len(cfgs) * cfg.seeds,
                                      parallel.resolve_devices(cfg.devices))
    except ValueError as e:
        return fail(str(e))
    n_dev = 1 if layout.mesh is None else layout.mesh.size
    env = envs.make_env(cfg.env, cfg.physics)
    problem = memory.problem(cfg, env, layout.padded, n_dev, group=len(cfgs) > 1)
    if problem:
        return fail(problem)
    per_seed = memory.replay_bytes_per_seed(cfg, env)
    main_process = jax.process_index() == 0
    existed = folder.exists()
    group = group_record(cfgs)
    alone = jax.process_count() == 1  # (one process's refusal would hang the others)
    if resume is not None and alone and not logio.hold_folder(folder):
        return fail(f"resume={str(folder)!r}: another jbtd3 process is training in it; "
                    "wait for it to end (or stop it), then resume")
    if resume is None and main_process:
        with stop.writes():  # a Ctrl-C waits for the claim, then left_new_folder cleans up
            folder, existed, error = take_new_folder(folder, named)
            if not error and alone:
                logio.hold_folder(folder)  # (claimed: no other run has it)
                stop.on_leave = lambda: left_new_folder(folder, existed)
        if error:
            return fail(error)
        try:
            with stop.writes():
                write_configs(folder, cfg, cfgs, **solver_record(env),
                              **env_source_record(cfg.env))
        except OSError as e:
            discard_new_folder(folder, existed)
            return fail(f"out={str(folder)!r}: cannot write in it ({e.strerror or e})")
    elif resume is not None:
        stop.on_leave = lambda: f"; {folder} keeps its last checkpoint (resume={folder})"
    source = resume.record.get("env_source") if resume else None
    now = env_source_record(cfg.env).get("env_source") if isinstance(source, dict) else None
    if now and source.get("sha256") != now["sha256"]:
        print(f"jbtd3: warning: {now['file']} has changed since {folder} started (sha256 "
              f"{str(source.get('sha256'))[:12]} then, {now['sha256'][:12]} now), so the resumed "
              "part trains on another env than the one before", file=sys.stderr)
    recorded = resume.record.get("solver") if resume else None
    if recorded and env.solver and recorded != dict(env.solver):
        print(f"jbtd3: warning: {folder} ran physics={cfg.physics} with MJX solver "
              f"{recorded}; this version's is {dict(env.solver)}, so the resumed part is not "
              "the straight run's physics", file=sys.stderr)

    steps = cfg.eval_steps[-1]
    kind = "members" if group else "seeds"
    doing = ("writing" if resume is None else "resuming" if not resume.extended else
             f"extending to {steps:,} steps" if steps > resume.old.eval_steps[-1] else
             f"ending at {steps:,} steps instead of {resume.old.eval_steps[-1]:,}")
    print(
        f"jbtd3: {label} on {cfg.env} ({env.obs_size} obs, {env.action_size} act), "
        f"{cfg.seeds} seed{'s' * (cfg.seeds != 1)} x {steps:,} steps"
        f"{f' x {len(cfgs)} algorithms in one program' if group else ''}, "
        f"{cfg.num_envs} env{'s' * (cfg.num_envs != 1)}/seed, "
        f"on {n_dev} x {jax.devices()[0].device_kind}"
        f"{f' ({layout.padded} {kind} run, padded)' if layout.padded != layout.seeds else ''}"
        f"; replay "
        f"{per_seed / 2**20:.0f} MiB/seed; {doing} {folder}",
        flush=True,
    )
    if cfg.warmup_steps >= steps:
        print(f"jbtd3: note: warmup_steps={cfg.warmup_steps:,} >= total_steps={steps:,}: "
              "no gradient step will run (the policy stays the random warm-up one)",
              file=sys.stderr)
    sink = None
    if cfg.wandb and main_process:  # only process 0 logs to W&B
        try:
            sink = logio.WandbSink(folder, cfg)
        except Exception as e:  # bad project/entity, no login in online mode, ...
            if resume is None:  # leave nothing behind, as for other bad input
                discard_new_folder(folder, existed)
            return fail(f"wandb.init failed: {logio.first_line(e)}")
        left = stop.on_leave

        def finish_wandb() -> str:
            sink.finish(exit_code=stop.code)
            return left()

        stop.on_leave = finish_wandb
    try:
        code, summary = run_training(cfgs, argv, resume, folder, env, layout, main_process,
                                     sink, cache, stop)
    except BaseException as e:
        if sink is not None and not isinstance(e, KeyboardInterrupt):  # (Interrupts did)
            sink.finish(exit_code=1)
        if isinstance(e, OSError) and e.filename:  # a folder made read-only, a full disk
            return fail(f"cannot write {e.filename} ({e.strerror or e}); "
                        f"{folder} keeps what was written before")
        if not (isinstance(e, Exception) and "RESOURCE_EXHAUSTED" in str(e)):
            raise
        # out of memory beyond the estimate (e.g. activations of many evaluation envs)
        trained = any(p.stat().st_size for p in folder.rglob("metrics*.jsonl"))
        if resume is None and main_process and not trained:
            discard_new_folder(folder, existed)
        return fail(f"out of memory ({logio.first_line(e)}); lower seeds, num_envs, "
                    "eval_episodes, buffer_size or reset_pool"
                    + (f"; {folder} keeps what the run wrote" if trained else ""))
    if sink is not None:  # a Ctrl-C stop (130) shows as such in W&B
        sink.finish(summary, exit_code=code or None)
    return code


def take_new_folder(folder: Path, named: bool) -> tuple[Path, bool, str]:
    """(folder, whether it existed, error line or ""): the folder of a new run,
    made and claimed (logio.claim_folder) before anything is written in it. A
    default name (`named`) that a run started in the same second took becomes
    <name>-2, -3, ...; an out= that another run took since the up-front check is
    refused."""
    from jbtd3 import logio

    base = folder
    for n in range(2, 101):
        existed = folder.exists()
        if not (named and existed and not folder.is_dir()):
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                return folder, existed, (f"out={str(folder)!r}: cannot make the folder "
                                         f"({e.strerror or e})")
            try:
                if logio.claim_folder(folder):
                    return folder, existed, ""
            except OSError as e:
                discard_new_folder(folder, existed)
                return folder, existed, (f"out={str(folder)!r}: cannot write in it "
                                         f"({e.strerror or e})")
            if not named:
                return folder, existed, (f"out={str(folder)!r} already exists and is not "
                                         "empty; choose another out")
        folder = base.with_name(f"{base.name}-{n}")
    return folder, existed, f"{base}: it and {base.name}-2 to -99 are taken; give out="


def left_new_folder(folder: Path, existed: bool) -> str:
    """What Ctrl-C leaves of a new run: its folder once it holds a checkpoint,
    else nothing (the folder is removed)."""
    if (folder / "checkpoint").is_dir():
        return f"; {folder} keeps its last checkpoint (resume={folder})"
    discard_new_folder(folder, existed)
    return f" before training started; {'emptied' if existed else 'removed'} {folder}"


def discard_new_folder(folder: Path, existed: bool) -> None:
    """Leave nothing behind a new run that trained nothing (bad input found late)."""
    import shutil

    if not existed:
        shutil.rmtree(folder, ignore_errors=True)
        return
    with contextlib.suppress(OSError):  # (the error that brought us here is the one said)
        for p in folder.iterdir():  # an empty folder given as out=: kept (its mode too), emptied
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)


class NonFinite:
    """Seeds whose losses, Q values or parameters went non-finite, as {str(seed):
    env step when first seen} (the dict is the checkpoint progress's "bad_seeds")."""

    def __init__(self, bad: dict):
        self.bad = bad

    def record(self, finite, step: int) -> list[int]:
        """The seeds not `finite` ([seeds] bool) that were finite before, now
        recorded as failed by env step `step`."""
        import numpy as np

        new = [int(s) for s in np.flatnonzero(~np.asarray(finite)) if str(s) not in self.bad]
        for s in new:
            self.bad[str(s)] = step
        return new

    def finite(self, seeds: int) -> list[int]:
        return [s for s in range(seeds) if str(s) not in self.bad]

    def shown(self, seeds: int) -> list[int]:
        """The seeds progress is reported over: the finite ones (all, if none is)."""
        return self.finite(seeds) or list(range(seeds))


def finished_on_disk(cfg, cfgs, resume) -> bool:
    """Whether a resumed run has nothing left to do (not extended, its checkpoint
    past the last training call, every evaluation and summary written), read from
    progress.json and the metrics files; RunFolderError if the checkpoint's
    progress is missing or damaged."""
    from jbtd3 import logio

    progress = logio.read_progress(resume.folder)
    folders = algo_folders(resume.folder, cfgs)
    if resume.extended:
        return False
    written = min(len(logio.read_curves(f, c.seeds)[0]) for c, f in zip(cfgs, folders))
    return (is_complete(cfg, progress["next_call"], written)
            and all(logio.has_summary(f) for f in folders))


def is_complete(cfg, next_call: int, evaluations_written: int) -> bool:
    """A run is complete once it trained every chunk and its num_chunks + 1
    evaluations are written (its checkpoint holds the state after the last
    training call: the calls after it only finish evaluations)."""
    return next_call >= cfg.num_chunks and evaluations_written >= cfg.num_chunks + 1


def build_summary(cfg, steps: list[int], curves: list, bad_seeds: dict,
                  faults: dict | None = None, **info) -> dict:
    """summary.json's content: the statistics of the per-seed evaluation curves
    ([seeds] arrays, one per step in `steps`), over the seeds that stayed finite
    as well where some did not, then `info` (timings, device, flags). A seed's
    evaluations from the env step its losses or parameters were found non-finite
    count as NaN, whatever the env returned for its policy. eval_faults: `faults`
    ({seed: {env step: episodes}}, logio.read_eval_faults) but a diverged seed's
    from that step on (its NaN actions', not the simulator's)."""
    import numpy as np

    from jbtd3 import stats

    curves = np.stack(curves, axis=1).astype(np.float64)  # [seeds, evals]
    for s, step in bad_seeds.items():
        curves[int(s), np.asarray(steps) >= step] = np.nan
    finite = NonFinite(bad_seeds).finite(cfg.seeds)
    kept = {s: {t: n for t, n in at.items() if s not in bad_seeds or int(t) < bad_seeds[s]}
            for s, at in (faults or {}).items()}
    summary = stats.summarize(curves)
    if bad_seeds and finite:  # the table statistic over the seeds that stayed finite
        summary.update({f"{k}_finite_seeds": v for k, v in
                        stats.summarize(curves[finite]).items() if "table1" in k})
    summary.update({"env": cfg.env, "algo": cfg.algo, "seeds": cfg.seeds,
                    "env_steps_per_seed": steps[-1] if steps else 0,
                    "non_finite_seeds": bad_seeds,
                    "eval_faults": {s: at for s, at in kept.items() if at},
                    "complete": len(steps) >= cfg.num_chunks + 1, **info})
    return summary


def print_summary(cfg, summary: dict, folder, wall: float, compile_s: float) -> None:
    """The per-seed table and the Table 1 line."""
    bad = summary["non_finite_seeds"]
    print(f"\n{'seed':>4} {'max eval':>10} {'final eval':>11} {'beta':>7}")
    for s in range(cfg.seeds):
        print(f"{s:>4} {summary['per_seed_max'][s]:10.2f} {summary['per_seed_final'][s]:11.2f} "
              f"{summary['final_beta'][s]:7.3f}"
              + (f"  non-finite by env step {bad[str(s)]}" if str(s) in bad else ""))
    print(
        f"\nTable 1 ({cfg.algo}, {cfg.env}, {summary['env_steps_per_seed']:,} steps"
        f"{'' if summary.get('complete', True) else ' (stopped)'}, "
        f"{cfg.seeds} seed{'s' * (cfg.seeds != 1)}): max eval return "
        f"{summary['table1_mean']:.1f} +- {summary['table1_std']:.1f}; max of mean curve "
        f"{summary['max_of_mean']:.1f}; final "
        f"{summary['final_mean']:.1f} +- {summary['final_std']:.1f}"
    )
    if "table1_mean_finite_seeds" in summary:
        n = len(NonFinite(bad).finite(cfg.seeds))
        print(f"  over the {n} finite seed{'s' * (n != 1)}: max eval "
              f"return {summary['table1_mean_finite_seeds']:.1f} +- "
              f"{summary['table1_std_finite_seeds']:.1f}")
    for key, steps, hint in (
            ("train_faults", "training env steps", " (physics=accurate is Brax's solver)"),
            ("probe_faults", "greedy-probe env steps (beta_pairs=greedy)", "")):
        counts = summary.get(key) or {}
        if counts:
            print(f"  {steps} with non-finite or out-of-bound (fault_bound) observations or "
                  "rewards: " + ", ".join(f"seed {s} {n}" for s, n in counts.items()) + hint)
    faults = summary.get("eval_faults") or {}
    if faults:
        where = "; ".join(f"seed {s}: env step " + ", ".join(f"{int(t):,}" for t in at)
                          for s, at in faults.items())
        n = sum(sum(at.values()) for at in faults.values())
        print(f"  {n} evaluation episode{'s' * (n != 1)} stepped into non-finite physics "
              f"or beyond +-fault_bound ({where}); each such evaluation averages its other "
              f"episodes "
              f"(physics=accurate is Brax's solver)")
    print(f"wall {wall:.1f} s (compile {compile_s:.1f} s); results in {folder}")


def compile_programs(cfgs, env, layout):
    """(initial state, compiled chunk program, jitted finite_per_seed)."""
    import jax
    import numpy as np

    from jbtd3 import parallel
    from jbtd3.train import make_group_train, make_train

    trainer = make_train(cfgs[0], env) if len(cfgs) == 1 else make_group_train(cfgs, env)
    init, chunk = parallel.programs(trainer, layout)
    state = init(parallel.member_inputs(cfgs, layout))
    chunk = chunk.lower(state, np.int32(0)).compile()
    agent_finite = jax.jit(finite_per_seed)  # [seeds] bool, after every chunk
    agent_finite(state.agent).block_until_ready()
    return state, chunk, agent_finite


def restore(cfgs, resume, like_state):
    """A resumed run's (state, progress, evaluation steps and curves on disk, the
    curves [members] for a group: algorithm-major); progress["saved_at"]: the call
    index of the checkpoint loaded (None if the state is not that checkpoint's)."""
    import numpy as np

    from jbtd3 import config, logio, parallel

    state, progress = logio.load_checkpoint(resume.folder, like_state)
    folders = algo_folders(resume.folder, cfgs)
    parts = [logio.read_curves(f, c.seeds) for c, f in zip(cfgs, folders)]
    # the evaluations the calls before the checkpoint returned: never recomputed
    last = parallel.eval_index(config.program_config(cfgs), progress["next_call"] - 1)
    need = 0 if last is None else last + 1
    for f, p in zip(folders, parts):
        if len(p[0]) < need:
            raise logio.RunFolderError(
                f"{f}: metrics.jsonl holds {len(p[0])} of the {need} evaluations written "
                "before the checkpoint, and those are not recomputed: restore the file "
                "from a copy, or start the run again")
    n = min(len(p[0]) for p in parts)  # evaluations every algorithm has on disk
    steps = parts[0][0][:n]
    curves = [np.concatenate([p[1][j] for p in parts]) for j in range(n)]
    progress["saved_at"] = progress["next_call"]
    if resume.extended and progress["next_call"] > resume.old.num_chunks:
        # Written by an older version after the run's final evaluation calls: the
        # networks, buffers and envs are those right after training, the PRNG key
        # and evaluation slots are not.
        progress["next_call"], progress["saved_at"] = resume.old.num_chunks, None
        print("jbtd3: note: this checkpoint was written after the run's final evaluation "
              "calls: training goes on from the same networks, buffers and envs, with a "
              "random stream that differs from a run made this long at once", flush=True)
    return state, progress, steps, curves


def run_training(cfgs, argv, resume, folder, env, layout, main_process,
                 sink, cache: str | None = None, stop: Interrupts | None = None
                 ) -> tuple[int, dict]:
    """Compile, loop over the chunk calls, write metrics, checkpoints and the
    summaries (one per algorithm); (exit code, the first algorithm's summary).
    Members are algorithms x seeds (algorithm-major; one algorithm: the seeds).

    The checkpoint holds the state after call next_call - 1 and is never written
    during the calls after the last training chunk (they only finish the
    evaluations in flight): a finished run's checkpoint is the state right
    after training, so it can be extended (resume= total_steps=) exactly as if
    it had been run longer. Evaluations already in metrics.jsonl (a call
    repeated after resuming from an earlier checkpoint) are not written again."""
    import jax
    import numpy as np

    from jbtd3 import config, logio, parallel, stats
    from jbtd3.progress import Reporter

    stop = stop or Interrupts()  # (not installed as a handler: a caller's own)
    cfg = config.program_config(cfgs)
    seeds, members = cfg.seeds, layout.seeds  # members: len(cfgs) x seeds
    folders = algo_folders(folder, cfgs)

    def member_name(j: int) -> str:
        return f"seed {j}" if len(cfgs) == 1 else f"{cfgs[j // seeds].algo} seed {j % seeds}"

    n_dev = 1 if layout.mesh is None else layout.mesh.size
    device = jax.devices()[0]
    t_start = time.perf_counter()
    state, chunk, agent_finite = compile_programs(cfgs, env, layout)
    compile_s = time.perf_counter() - t_start
    print(f"jbtd3: compiled in {compile_s:.1f} s"
          + (f" (XLA compilation cache: {cache})" if cache else ""), flush=True)

    progress = {"next_call": 0, "pending": {}, "bad_seeds": {}, "call_s": [],
                "compile_s": [compile_s]}
    steps, curves = [], []
    saved = {"at": None}  # next_call of the checkpoint on disk
    summaries_only = False  # a finished run killed before all its summaries were written
    if resume is not None:
        try:
            state, progress, steps, curves = restore(cfgs, resume, state)
        except logio.RunFolderError as e:  # the folder is left as it was
            print(f"jbtd3: error: {e}", file=sys.stderr)
            return 2, {}
        if resume.extended and main_process:  # the new schedule, once the state loaded
            extended_from = [*resume.record.get("extended_from", []), resume.old.total_steps]
            with stop.writes():
                write_configs(folder, cfg, cfgs, extended_from=extended_from,
                              **{k: resume.record[k] for k in ("solver", "env_source")
                                 if k in resume.record})
        progress["compile_s"].append(compile_s)
        saved["at"] = progress.pop("saved_at")
        if is_complete(cfg, progress["next_call"], len(steps)):
            # (one with every summary written was answered before the compile:
            # start's finished_on_disk)
            missing = [f for f in folders if not logio.has_summary(f)]
            summaries_only = True
            print(f"jbtd3: {folder} finished training but has no summary in "
                  f"{', '.join(map(str, missing))}; writing it from the checkpoint and "
                  "metrics.jsonl", flush=True)
        else:
            print(f"jbtd3: resuming at call {progress['next_call']} of {cfg.num_calls}",
                  flush=True)
    written = len(steps)  # evaluations already in metrics.jsonl

    def checkpoint():
        if saved["at"] != progress["next_call"]:
            jax.block_until_ready(state)
            with stop.writes():
                logio.save_checkpoint(folder, state, progress)
                saved["at"] = progress["next_call"]

    if not summaries_only:
        checkpoint()  # a new run's initial state: a finite checkpoint exists from the start

    process = jax.process_index() if jax.process_count() > 1 else None
    writers = [logio.MetricsWriter(f, process, tensorboard=cfg.tensorboard) for f in folders]
    mine = parallel.own_seeds(layout)  # this process writes these members' rows
    pending, bad = progress["pending"], NonFinite(progress["bad_seeds"])
    evals_since_ckpt, t_train = 0, time.perf_counter()
    interrupted = stopped = False
    latest = {}
    first_call = cfg.num_calls if summaries_only else progress["next_call"]

    def steps_trained(calls: int) -> int:
        return cfg.eval_steps[min(calls, cfg.num_chunks)]

    report = Reporter(cfg.progress, steps_trained(cfg.num_calls), steps_trained(first_call))

    def absorb(c, m, ret, ok):
        """Host work for call c's outputs; returns the evaluated step or None."""
        m, ret, ok = parallel.gather((m, ret, ok))
        m, ret, ok = jax.tree_util.tree_map(lambda x: np.asarray(x)[:members], (m, ret, ok))
        latest["beta"] = m.beta
        if c < cfg.num_chunks:  # call c trained env steps eval_steps[c] .. [c + 1]
            pending[str(cfg.eval_steps[c + 1])] = [train_row(m, s) for s in range(members)]
            for key, counts in (("train_faults", m.train_faults),
                                ("probe_faults", m.probe_faults)):
                if counts is None:  # (probe_faults: beta_pairs=greedy only)
                    continue
                faults = progress.setdefault(key, {})  # {member: env steps}, so far
                for s in np.flatnonzero(counts):
                    n = int(counts[s])
                    # the first for this seed, said once; a diverged policy's NaN actions
                    # make NaN physics too: that seed's own warning is the one that matters
                    if (str(s) not in faults and bool((m.finite & ok)[s])
                            and str(s) not in bad.bad):
                        report.warn(fault_warning(key, member_name(s), n,
                                                  cfg.eval_steps[c + 1], cfg.fault_bound))
                    faults[str(s)] = faults.get(str(s), 0) + n
            # Losses and Q during the chunk, and the parameters it ended with.
            for s in bad.record(m.finite & ok, cfg.eval_steps[c + 1]):
                with stop.writes():
                    kept = logio.keep_last_finite(folder) if main_process else None
                at = (steps_trained(logio.read_json(kept / "progress.json")["next_call"])
                      if kept else None)
                report.warn(
                    f"jbtd3: warning: {member_name(s)} produced non-finite losses, Q values "
                    f"or parameters by env step {cfg.eval_steps[c + 1]}; "
                    + ("the other seeds go on" if len(bad.bad) < members else
                       "no seed is left finite")
                    + (f"; last finite checkpoint (env step {at}) kept in {kept}"
                       if kept else ""))
        progress["next_call"] = c + 1
        e = parallel.eval_index(cfg, c)
        if e is None:
            return None
        step = cfg.eval_steps[e]  # the evaluated policy's step
        trained = pending.pop(str(step), None)
        # the progress shows beta at the evaluated step (step 0: the initial beta)
        latest["eval_beta"] = np.array([r["beta"] for r in trained] if trained else
                                       [cfgs[j // seeds].beta for j in range(members)])
        if e < written:  # already on disk
            return None
        steps.append(step)
        # over the episodes whose physics stayed finite (stats.episode_stats)
        mean, std, faults = stats.episode_stats(ret)
        curves.append(mean)
        rows = [{"seed": s % seeds, "env_step": step, "eval_return": float(mean[s]),
                 "eval_return_std": float(std[s]), "eval_faults": int(faults[s]),
                 **(trained[s] if trained else {})} for s in range(members)]
        for s in np.flatnonzero(faults):
            if str(s) not in bad.bad:  # (a diverged seed's are its NaN actions')
                report.warn(
                    f"jbtd3: warning: {member_name(s)}'s evaluation at env step {step:,}: "
                    f"{faults[s]} of {ret.shape[1]} episodes stepped into non-finite "
                    f"physics or beyond +-fault_bound={cfg.fault_bound:g} (a simulator "
                    f"fault; physics=accurate is Brax's solver); "
                    + (f"its return averages the other {ret.shape[1] - faults[s]}"
                       if faults[s] < ret.shape[1] else "its return is NaN"))
        for a, writer in enumerate(writers):
            writer.write([rows[s] for s in mine if s // seeds == a])
        if sink is not None:
            sink.log(rows)
        return step

    # Ctrl-C (Interrupts): finish the call in flight, checkpoint, write the summary,
    # exit 130. A second Ctrl-C leaves at once, the last checkpoint kept.
    stop.warn, stop.training = report.warn, True
    try:
        for c in range(first_call, cfg.num_calls):
            t_call = time.perf_counter()
            state, m, ret = chunk(state, np.int32(c))
            step = absorb(c, m, ret, agent_finite(state.agent))
            progress["call_s"].append(time.perf_counter() - t_call)
            if stop.stop:
                interrupted = True
                report.warn(f"jbtd3: interrupted; checkpointing (resume={folder})")
                break
            evals_since_ckpt += step is not None
            if progress["next_call"] == cfg.num_chunks or (  # training done, or periodic
                    progress["next_call"] < cfg.num_chunks and cfg.checkpoint_every
                    and evals_since_ckpt >= cfg.checkpoint_every):
                checkpoint()
                evals_since_ckpt = 0
            now = time.perf_counter()
            stopped = cfg.time_limit > 0 and now - t_train > cfg.time_limit
            # the rate: env steps these calls trained (Config.eval_steps) over their
            # time; the ETA: training steps left at that rate, plus each
            # evaluation-only call left at the mean call time (an upper bound)
            elapsed = now - t_train
            done = steps_trained(c + 1) - steps_trained(first_call)
            # (None while only evaluation calls ran: a resume after training)
            rate = done * members / max(elapsed, 1e-9) if done else None
            per_call = elapsed / (c + 1 - first_call)
            left_steps = steps_trained(cfg.num_calls) - steps_trained(c + 1)
            left_drain = cfg.num_calls - max(c + 1, cfg.num_chunks)
            eta = (left_steps * members / rate if rate else 0.0) + per_call * left_drain
            good = bad.shown(members)
            # beta: over the members that learn it (a group's td3 holds a fixed 0)
            learners = [j for j in good if cfgs[j // seeds].beta_lr > 0] or good
            report.chunk(
                steps_trained(c + 1), rate, eta,
                None if step is None else (step, curves[-1][good].mean(), curves[-1][good].std()),
                float(np.mean(latest.get("eval_beta", latest["beta"])[learners])),
                last=c == cfg.num_calls - 1 or stopped)
            if stopped:
                report.note(f"jbtd3: time_limit={cfg.time_limit:g} s reached; stopping "
                            f"(resume={folder})")
                break
    finally:
        stop.training = False  # from here a Ctrl-C leaves at once (resume= finishes)
        report.stop()
    for writer in writers:
        writer.close()
    if progress["next_call"] <= cfg.num_chunks:  # else: saved right after training
        checkpoint()
    if not steps:  # stopped before any evaluation was read out (it runs K - 1 calls)
        print(f"jbtd3: stopped before the first evaluation finished: no summary yet "
              f"(resume={folder})")
        return (stop.code if interrupted else 0), {}
    wall = time.perf_counter() - t_start
    train_s = sum(progress["call_s"])
    # the rate: the env steps those calls trained over their time (a stopped run has
    # trained chunks whose evaluations were still in flight: steps[-1] would undercount)
    steps_done = steps_trained(progress["next_call"])
    final_beta = np.asarray(parallel.gather(state.agent.beta.value))[:members]
    group = group_record(cfgs)
    if group:
        group["group_folder"] = ".."
    summaries = []
    for a, (c, f) in enumerate(zip(cfgs, folders)):
        if summaries_only and logio.has_summary(f):  # written before the kill: kept
            summaries.append(logio.read_summary(f))
            continue
        own = range(a * seeds, (a + 1) * seeds)  # this algorithm's members
        bad_own, faults_own, probe_own = (
            {str(int(k) - own.start): v for k, v in d.items() if int(k) in own}
            for d in (progress["bad_seeds"], progress.get("train_faults", {}),
                      progress.get("probe_faults", {})))
        summary = build_summary(
            c, steps, [x[own.start:own.stop] for x in curves], bad_own,
            faults=logio.read_eval_faults(f, c.seeds), train_faults=faults_own,
            **({"probe_faults": probe_own} if c.beta_pairs == "greedy" else {}),
            device=device.device_kind, devices=n_dev, seeds_run=layout.padded,
            jax=jax.__version__, compile_s=progress["compile_s"], train_s=train_s,
            wall_s_this_process=wall,
            env_steps_per_s_total=steps_done * members / max(train_s, 1e-9),
            final_beta=final_beta[own.start:own.stop].tolist(), call_s=progress["call_s"],
            interrupted=interrupted, stopped_by_time_limit=stopped, **group,
            command="python -m jbtd3.run " + " ".join(argv))
        if main_process:
            with stop.writes():
                logio.write_summary(f, summary)
        print_summary(c, summary, f, wall, compile_s)
        summaries.append(summary)
    return (stop.code if interrupted else 0), summaries[0]


if __name__ == "__main__":
    from jbtd3 import logio as _logio

    _logio.cli_exit(lambda: main(exit_at_once=True))
