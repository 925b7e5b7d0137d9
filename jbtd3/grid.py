"""The figure scripts' library (experiments/fig1_bias.py, beta_ablation.py,
beta_step.py): a grid of beta settings x seeds as ONE compiled program, with an
optional bias probe (Fig. 1) between chunks. Host-side like `jbtd3.run`: it parses
the scripts' command lines, prints and writes their results; its programs and
keys come from `jbtd3.parallel` (programs, seed_keys, eval_index), as the CLI's do.

beta and its step size are array leaves of the agent state, so fixed and learned
beta are the same program with different data: the grid is one wider vmap axis.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jbtd3 import bias, config, envs, logio, memory, parallel, stats, train

FIXED_KEYS = ("algo", "beta", "beta_lr", "beta_step")  # the settings set these
# keys of a jbtd3.run run's folder and logs, which a grid (one program, results.json
# in --out) has none of
RUN_ONLY_KEYS = ("out", "resume", "time_limit", "checkpoint_every", "tensorboard",
                 "progress", "wandb", "wandb_project", "wandb_entity")


def parse(argv, description: str, default_out: str, **extra):
    """--out, --envs, --force and the script's own options, then key=value
    overrides. Returns (args, {env: Config}); with --aggregate-only (args,
    {}), args.records holding the results read (load). Bad input exits 2 with
    one line:
    a bad override, a key the settings fix (algo is BTD3's code path, bdqn's on a
    discrete env; beta, beta_lr and beta_step come from the settings), a key of
    jbtd3.run's run folders (RUN_ONLY_KEYS: out=, resume=, time_limit=, ...),
    env= beside --envs, devices=N beyond those present, or a non-empty --out
    without --force (results already written are never mixed with new ones);
    with --aggregate-only, any override, --force or script option, or results
    that load refuses."""
    p = logio.OneLineParser(
        description=description, epilog="Any other argument key=value goes to every run "
        "(e.g. seeds=5 total_steps=100000; python -m jbtd3.run --help lists the keys).")
    p.add_argument("--out", default=default_out, help="the results' folder")
    p.add_argument("--envs", default="", help="comma list; default: env= or hopper "
                   "(with --aggregate-only: every env folder in --out)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.add_argument("--aggregate-only", action="store_true",
                   help="run nothing: rebuild summary.md and the figure from the "
                   "results.json files in --out (of --envs, or all)")
    for name, (kind, default, text) in extra.items():
        p.add_argument(f"--{name.replace('_', '-')}", type=kind, default=default, help=text)
    args, rest = p.parse_known_args(argv)

    def fail(msg):
        print(f"{p.prog}: error: {msg}", file=sys.stderr)
        sys.exit(2)

    args.prog = p.prog
    if args.aggregate_only:
        given = [f"--{n.replace('_', '-')}" for n, (_, default, _) in extra.items()
                 if getattr(args, n) != default] + (["--force"] if args.force else [])
        if rest or given:
            fail(f"--aggregate-only runs nothing: drop {(rest or given)[0]!r}")
        try:
            args.records = load(Path(args.out), args.envs.split(",") if args.envs else [])
        except ValueError as e:
            fail(f"--aggregate-only: {e}")
        return args, {}
    try:
        over = config.parse_overrides(rest)
        fixed = [k for k in FIXED_KEYS if k in over]
        if fixed:
            fail(f"{', '.join(fixed)}: set by this script's settings, not on the command line")
        run_only = [k for k in RUN_ONLY_KEYS if k in over]
        if run_only:
            fail(f"{', '.join(run_only)}: keys of jbtd3.run's run folders, which this script "
                 "does not write (its results go to --out)")
        if args.envs and "env" in over:
            fail("env= and --envs: give the envs once, in --envs")
        names = args.envs.split(",") if args.envs else [over.get("env", "hopper")]
        try:  # their results' folders
            envs.distinct_short_names(names)
        except ValueError as e:
            fail(f"--envs: {e}")
        taken = [e for e in names if envs.short_name(e).endswith((".md", ".png"))]
        if taken:  # (summary.py:md would be a folder where summary.md goes)
            fail(f"--envs: {taken[0]!r}: its results folder {envs.short_name(taken[0])!r} "
                 "could take the name of a file the script writes; rename the factory")
        cfgs = {e: config.resolve({**over, "env": e, **family(e), **extra_overrides(args)})
                for e in names}
        parallel.resolve_devices(next(iter(cfgs.values())).devices)  # devices=N: N present
    except (config.ConfigError, ValueError) as e:
        fail(str(e))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        fail(f"--out {str(out)!r} is a file, not a folder")
    if out.exists() and any(out.iterdir()) and not args.force:
        fail(f"{out} exists and is not empty (use --force to write into it)")
    spec = next(iter(cfgs.values())).compile_cache
    try:  # the programs of a rerun load from JAX's compilation cache (Config.compile_cache)
        logio.use_compile_cache(spec)
    except OSError as e:
        if spec != "auto":
            fail(f"compile_cache={spec!r}: cannot make its folder ({e.strerror or e})")
        print(f"{p.prog}: note: no compilation cache ({e.filename}: {e.strerror or e})",
              file=sys.stderr)
    try:  # made now, so a path that cannot hold results fails before any training
        logio.make_output_folder(out)
    except OSError as e:
        fail(f"--out {str(out)!r}: cannot make or write the folder ({e.strerror or e})")
    args.overrides = over
    return args, cfgs


def config_for(args, env: str, algo: str):
    """The Config of `env` with the command line's overrides and another code path
    `algo` (a figure script that compares algorithms, not only beta settings).
    Raises config.ConfigError."""
    over = {**args.overrides, "env": env, "algo": algo, **extra_overrides(args)}
    return config.resolve_group(over)[0]  # with jbtd3.run's refusals of a whole run


def family(env: str) -> dict:
    """The code path of the settings: btd3 (the default), bdqn on discrete envs
    (your own env's too). Raises ValueError for an own env that does not resolve."""
    return {"algo": "bdqn"} if envs.traits(env).discrete else {}


def extra_overrides(args) -> dict:
    return {"store_sim_state": True} if getattr(args, "probe_every", 0) else {}


def memory_problem(grids) -> str:
    """'' if each of run_grid's programs, `grids` as (cfg, n_settings) pairs of
    n_settings x cfg.seeds members, fits the devices' memory (the check of
    `jbtd3.run`, jbtd3.memory); else the first refusal's text. Asked before any
    grid compiles."""
    for cfg, n_settings in grids:
        layout = parallel.make_layout(n_settings * cfg.seeds,
                                      parallel.resolve_devices(cfg.devices))
        problem = memory.problem(cfg, envs.make_env(cfg.env, cfg.physics), layout.padded,
                                 1 if layout.mesh is None else layout.mesh.size)
        if problem:
            return problem
    return ""


def run_grid(cfg, settings, seeds: int, probe_every: int = 0, probe_pairs: int = 1000,
             probe_horizon: int = 1000, log=print) -> dict:
    """settings: [(name, beta0, beta_lr)] or [(name, beta0, beta_lr, beta_step)]
    (beta_step "literal" | "normalized"; default cfg.beta_step). Members =
    settings x seeds (the same seed keys as `jbtd3.run` for every setting), sharded
    over `cfg.devices` like the CLI's seeds (padded members dropped). Returns numpy
    arrays shaped [S, seeds, ...]: eval [.., evals] (each the mean over the
    evaluation's episodes of finite physics; eval_faults counts the others, as
    jbtd3.run's rows do), beta [.., chunks], and with probe_every > 0 the probe's
    q_mean / q_min / true_return [.., probes] at probe_steps (every probe_every
    chunks and after the last training chunk)."""
    env = envs.make_env(cfg.env, cfg.physics)
    trainer = train.make_train(cfg, env)
    n_set = len(settings)
    members = n_set * seeds
    layout = parallel.make_layout(members, parallel.resolve_devices(cfg.devices))
    pad = layout.padded - members

    def column(values, dtype):  # one value per member, padding repeats the last
        per_member = np.repeat(np.asarray(values), seeds)
        return np.concatenate([per_member, per_member[-1:].repeat(pad)]).astype(dtype)

    beta0 = column([s[1] for s in settings], np.float32)
    lr = column([s[2] for s in settings], np.float32)
    norm = column([(s[3] if len(s) > 3 else cfg.beta_step) == "normalized"
                   for s in settings], bool)
    seed_keys = parallel.seed_keys(cfg.seed, seeds + pad)
    keys = jnp.concatenate([seed_keys[:seeds]] * n_set + [seed_keys[seeds:]])

    def member_init(member):
        key, b, r, nz = member
        s = trainer.init(key)
        hyper = s.agent.hyper._replace(beta_lr=r, beta_normalize=nz)
        return s._replace(agent=s.agent._replace(beta=s.agent.beta._replace(value=b), hyper=hyper))

    t0 = time.perf_counter()
    init, chunk = parallel.programs(trainer._replace(init=member_init), layout)
    state = init((keys, beta0, lr, norm))
    chunk = chunk.lower(state, np.int32(0)).compile()
    probe = None
    if probe_every:
        probe = jax.jit(jax.vmap(train.at_network_precision(  # the critics as trained
            cfg, env, lambda e, s, k: bias.probe(e, s.agent, s.buffer, k, probe_pairs,
                                                 probe_horizon, cfg.fault_bound))))
        probe = probe.lower(state, keys).compile()
    compile_s = time.perf_counter() - t0
    log(f"{cfg.env}: {members} members compiled in {compile_s:.0f} s"
        + (f" ({layout.padded} run on {layout.mesh.size} devices)" if layout.mesh else ""))

    def host(x):  # every member's values, padding dropped
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[:members], parallel.gather(x))

    rets, betas, probes, probe_steps, faults = [], [], [], [], 0
    probe_key = jax.random.PRNGKey(cfg.seed + 7919)
    for c in range(cfg.num_calls):
        state, m, ret = chunk(state, np.int32(c))
        if c < cfg.num_chunks:
            betas.append(host(m.beta))
            if probe is not None and ((c + 1) % probe_every == 0 or c == cfg.num_chunks - 1):
                probe_key, k = jax.random.split(probe_key)
                probes.append(host(probe(state, jax.random.split(k, layout.padded))))
                probe_steps.append(cfg.eval_steps[c + 1])
        if parallel.eval_index(cfg, c) is not None:  # over the finite episodes, as jbtd3.run
            mean, _, n = stats.episode_stats(host(ret))
            rets.append(mean)
            faults += int(n.sum())
        if (c + 1) % max(1, cfg.num_calls // 10) == 0:
            log(f"{cfg.env}: call {c + 1}/{cfg.num_calls}, {time.perf_counter() - t0:.0f} s")
    shape = (n_set, seeds, -1)
    result = {
        "eval": np.stack(rets, 1).reshape(shape),
        "beta": np.stack(betas, 1).reshape(shape),
        "eval_steps": np.array(cfg.eval_steps),
        "compile_s": compile_s,
        "wall_s": time.perf_counter() - t0,
        "members": members,
        "eval_faults": faults,  # evaluation episodes of non-finite physics, left out
    }
    if probes:
        for field in bias.BiasProbe._fields[:3]:
            result[field] = np.stack([getattr(p, field) for p in probes], 1).reshape(shape)
        result["probe_steps"] = np.array(probe_steps)
        # rollouts of non-finite physics, left out of the probes' means
        result["probe_faults"] = int(sum(int(np.sum(p.faulted)) for p in probes))
    return result


def device_kind() -> str:
    return jax.devices()[0].device_kind


def command(script: str, argv) -> str:
    """The command line that made a result, for its summary."""
    return f"python experiments/{script} " + " ".join(sys.argv[1:] if argv is None else argv)


def record(env: str, cfg, res: dict, cmd: str, **extra) -> dict:
    """The header every figure script's results.json shares (a run_grid result),
    with env_steps the last probe's step if there are probes, else the last
    evaluation's; the script fills "settings"."""
    rec = {"env": env, "seeds": cfg.seeds, "num_envs": cfg.num_envs, "device": device_kind(),
           "programs": 1, "members": res["members"], "compile_s": res["compile_s"],
           "wall_s": res["wall_s"], "command": cmd, "eval_steps": res["eval_steps"].tolist(),
           "eval_faults": res.get("eval_faults", 0), **extra, "settings": {}}
    if "probe_steps" in res:
        rec["probe_steps"] = res["probe_steps"].tolist()
        rec["probe_faults"] = res["probe_faults"]
    rec["env_steps"] = last_step(rec)
    return rec


def last_step(rec: dict) -> int | None:
    """A record's env_steps: its last probe's step if it has probes, else its last
    evaluation's; None where it has neither."""
    steps = rec.get("probe_steps") or rec.get("eval_steps")
    return int(steps[-1]) if steps else None


RECORD_KEYS = ("env", "device", "command", "members", "wall_s", "settings")


def load(out: Path, names: list[str]) -> dict:
    """{env: record} of the results.json files in out's env folders: of `names`
    (env names as given to --envs), in that order, or of every folder, by folder
    name. null values (NaN and infinities as written: logio.strict) read back as
    NaN; env_steps, which older results lack, is derived as record() does.
    Raises ValueError (one line) for a name that is no env, a missing, unreadable
    or incomplete file, two folders of one env, or none found."""
    if names:
        try:
            envs.distinct_short_names(names)
        except ValueError as e:
            raise ValueError(f"--envs: {e}") from None
        bad = [n for n in names if envs.short_name(n) in ("", ".", "..")
               or "/" in envs.short_name(n) or "\\" in envs.short_name(n)]
        if bad:
            raise ValueError(f"--envs: {bad[0]!r} is not an env's name")
        files = [out / envs.short_name(e) / "results.json" for e in names]
    else:
        files = sorted(out.glob("*/results.json"))
        if not files:
            raise ValueError(f"no <env>/results.json in {out}")
    records, where = {}, {}
    for f in files:
        try:
            rec = _nan_for_null(logio.read_json(f))
        except (OSError, ValueError) as e:
            raise ValueError(f"{f}: cannot read ({getattr(e, 'strerror', None) or e})") from None
        if isinstance(rec, dict) and "env_steps" not in rec and last_step(rec) is not None:
            rec["env_steps"] = last_step(rec)
        lacks = ([k for k in (*RECORD_KEYS, "env_steps") if k not in rec]
                 if isinstance(rec, dict) else ["a JSON object"])
        if not lacks and not (isinstance(rec["settings"], dict) and rec["settings"]
                              and all(isinstance(v, dict) for v in rec["settings"].values())):
            lacks = ["settings of its own"]
        if lacks:
            raise ValueError(f"{f}: not a figure script's results (no {lacks[0]})")
        env = str(rec["env"])
        if env in where:
            raise ValueError(f"{where[env]} and {f} both hold {env}'s results")
        where[env] = f
        records[env] = rec
    return records


def _nan_for_null(obj):
    if isinstance(obj, dict):
        return {k: _nan_for_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_for_null(v) for v in obj]
    return float("nan") if obj is None else obj


def aggregate(args, script: str, title: str, table, draw, figure: str) -> int:
    """--aggregate-only: summary.md and the figure rebuilt from args.records (parse
    loaded them), `table(records)` the summary's lines; prints the summary. Exit
    status 0, or 2 with one line and nothing written, where a record is not one
    that `script` (e.g. "beta_step.py") made, lacks what its table or figure
    reads, or the folder cannot be written."""
    other = [e for e, r in args.records.items()
             if not str(r["command"]).startswith(f"python experiments/{script} ")]
    if other:
        print(f"{args.prog}: error: --aggregate-only: {args.out}: the results of {other[0]} "
              f"were not made by {script}", file=sys.stderr)
        return 2
    try:
        with warnings.catch_warnings():  # (NaN means of a diverged or empty curve)
            warnings.simplefilter("ignore", RuntimeWarning)
            text = save(Path(args.out), None, args.records, title, table(args.records), draw,
                        figure)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        print(f"{args.prog}: error: --aggregate-only: the results in {args.out} lack what "
              f"{script}'s summary reads (made by another version? {type(e).__name__}: {e})",
              file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{args.prog}: error: --aggregate-only: cannot write into {args.out} "
              f"({e.strerror or e})", file=sys.stderr)
        return 2
    print(text)
    return 0


def save(out: Path, env: str | None, records: dict, title: str, lines: list[str],
         draw, figure: str) -> str:
    """Write records[env] to <out>/<envs.short_name(env)>/results.json (a folder
    inside out, also for env=path/to/file.py:factory; env None: no record is
    written, as with --aggregate-only), then rebuild the figure and <out>/summary.md
    (title, per-env members / steps / wall time, the card and command, each env's
    own where they differ, table `lines`) from every record so far, so a run cut
    short keeps what it finished; the figure first, so a draw that fails leaves the
    summary as it was. Records need device, command, members, env_steps and
    wall_s. Returns the summary."""
    if env is not None:
        folder = out / envs.short_name(env)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "results.json").write_text(logio.dumps(records[env], indent=1) + "\n")
    one = len({(r["device"], r["command"]) for r in records.values()}) == 1
    runs = [f"{e}: {r['members']} members, {r['env_steps']:,} steps, {r['wall_s']:.0f} s"
            + ("" if one else f", on {r['device']}, `{r['command']}`")
            for e, r in records.items()]
    first = next(iter(records.values()))
    text = (f"{title} on {first['device']} ({', '.join(runs)}); `{first['command']}`" if one
            else f"{title} ({'; '.join(runs)})") + "\n\n" + "\n".join(lines) + "\n"
    drawn = out / f".{figure}.part{Path(figure).suffix}"  # the figure first: a failed
    try:                                                 # draw leaves the summary as it was
        draw(records, drawn)
        drawn.replace(out / figure)
    finally:
        drawn.unlink(missing_ok=True)
    (out / "summary.md").write_text(text)
    return text
