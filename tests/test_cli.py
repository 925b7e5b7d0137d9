import json
import os
from pathlib import Path

import numpy as np
import pytest
from helpers import cli

from jbtd3 import ConfigError, parse_overrides, resolve


@pytest.mark.parametrize("args,needle", [
    (["env=breakout"], "env='breakout'"),
    (["env=cartpole"], "algo='btd3' does not fit env='cartpole'"),
    (["colour=red"], "unknown key 'colour'"),
    (["seeds=three"], "seeds='three': expected int"),
    (["seeds=0"], "seeds=0: must be positive"),
    (["lr=inf"], "lr=inf: must be a finite number"),
    (["resume="], "resume= needs a run folder"),
    (["num_envs=-2"], "num_envs=-2: must be positive"),
    (["total_steps=1.5"], "expected int"),
    (["batch_size=5000", "buffer_size=4000"], "batch_size=5000 is larger than buffer_size"),
    (["buffer_size=2000"], "buffer_size=2000: must hold the beta window of 3100 transitions"),
    (["algo=ppo"], "algo='ppo'"),
    (["seeds"], "expected key=value"),
    (["beta=1.5"], "beta=1.5"),
    (["progress=fancy"], "progress='fancy': allowed: auto, bar, lines, off"),
    (["episode_length=0"], "episode_length=0: must be positive"),
    (["hidden=abc"], "hidden='abc': expected layer sizes, e.g. 400,300"),
    (["seeds=2", "seeds=3"], "seeds given twice (seeds=2 and seeds=3)"),
    (["compile_cache=none"], "compile_cache='none': write compile_cache=off for no cache"),
    (["compile_cache=False"], "compile_cache='False': write compile_cache=off"),
    (["compile_cache=Off"], "compile_cache='Off': write compile_cache=off"),
    (["seeds=1e400"], "seeds='1e400': expected int"),
    (["hidden=-64"], "hidden='-64': expected layer sizes"),
    (["total_steps=1e12"], "total_steps=1000000000000: too large (at most 2,147,483,647)"),
    (["buffer_size=1e11"], "buffer_size=100000000000: too large"),
    (["env=cartpole", "algo=bdqn", "eps_decay_steps=0"], "eps_decay_steps=0: must be positive"),
    # refused before anything is allocated or created: replay of 1,000 seeds x 2e9 rows
    (["env=point", "seeds=1000", "buffer_size=2e9"], "replay buffers and env states need"),
])
def test_bad_input_one_line_exit_2_no_folder(tmp_path, args, needle):
    out = tmp_path / "run"
    r = cli(*args, f"out={out}")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


@pytest.mark.parametrize("trained", [False, True])
def test_out_of_memory_is_one_line_and_leaves_no_half_folder(tmp_path, monkeypatch, capsys,
                                                            trained):
    """An allocation beyond the up-front estimate fails in XLA: one line, exit 2; a new
    run that wrote no metrics leaves no folder (its out= can be used again)."""
    from jbtd3 import run

    out = tmp_path / "run"

    def oom(cfgs, argv, resume, folder, *rest):
        if trained:
            (folder / "metrics.jsonl").write_text('{"seed": 0, "env_step": 0}\n')
        raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 78400011792 bytes.\n"
                           "more detail")

    monkeypatch.setattr(run, "run_training", oom)
    assert run.main(["env=point", "seeds=1", f"out={out}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "out of memory (RESOURCE_EXHAUSTED" in err[0], err
    assert out.exists() == trained  # kept where the run had written metrics
    if trained:
        assert "keeps what the run wrote" in err[0]


def test_out_that_cannot_be_made_one_line(tmp_path):
    (tmp_path / "afile").write_text("x")
    r = cli("env=point", f"out={tmp_path / 'afile' / 'run'}")
    assert r.returncode == 2 and "cannot make the folder" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and (tmp_path / "afile").read_text() == "x"
    r = cli("env=point", f"out={tmp_path / 'afile'}")  # out= an existing file
    assert r.returncode == 2 and "is a file; choose another out" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and (tmp_path / "afile").read_text() == "x"


def test_folder_that_cannot_be_written_one_line(tmp_path, monkeypatch, capsys):
    """A folder made read-only or a full disk: one line, exit 2; an empty out= folder
    is kept empty, and a run that has written keeps what it wrote."""
    from test_nan import FAST

    from jbtd3 import logio, run

    out = tmp_path / "empty"
    out.mkdir()

    def denied(folder, *args, **kw):
        (folder / "config.json.tmp").write_text("half")
        raise PermissionError(13, "Permission denied", str(folder / "config.json.tmp"))

    with monkeypatch.context() as m:
        m.setattr(logio, "write_config", denied)
        assert run.main(["env=point", f"out={out}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"jbtd3: error: out={str(out)!r}: cannot write in it (Permission denied)"]
    assert out.is_dir() and not list(out.iterdir())

    def full(self, rows):
        raise OSError(28, "No space left on device", str(self.file.name))

    monkeypatch.setattr(logio.MetricsWriter, "write", full)
    run_dir = tmp_path / "run"
    assert run.main([*FAST, f"out={run_dir}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"jbtd3: error: cannot write {run_dir / 'metrics.jsonl'} (No space left on "
                   f"device); {run_dir} keeps what was written before"]
    assert (run_dir / "config.json").is_file() and (run_dir / "checkpoint").is_dir()


def test_ctrl_c_in_process_raises_after_the_clean_up(tmp_path, monkeypatch, capsys):
    """run.main called in-process (a notebook): a Ctrl-C before training removes the
    new folder and says so as from the command line, then raises KeyboardInterrupt
    instead of ending the process; the caller's SIGINT handler is back."""
    import signal

    from jbtd3 import run

    def compile_interrupted(*args):
        os.kill(os.getpid(), signal.SIGINT)
        raise AssertionError("the handler should have raised")

    monkeypatch.setattr(run, "compile_programs", compile_interrupted)
    before = signal.getsignal(signal.SIGINT)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run.main(["env=point", f"out={out}"])
    assert capsys.readouterr().err.strip().splitlines() == [
        f"jbtd3: interrupted before training started; removed {out}"]
    assert not out.exists() and signal.getsignal(signal.SIGINT) is before


def test_existing_folder_is_not_overwritten(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    r = cli("env=point", f"out={out}")
    assert r.returncode == 2 and "already exists" in r.stderr
    assert (out / "keep.txt").read_text() == "precious"
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_a_quoted_tilde_in_out_and_resume_is_the_home_folder(tmp_path):
    home, cwd = tmp_path / "home", tmp_path / "cwd"
    (home / "run").mkdir(parents=True)
    (home / "run" / "keep.txt").write_text("precious")
    cwd.mkdir()
    r = cli("env=point", "out=~/run", env={"HOME": str(home)}, cwd=cwd)
    assert r.returncode == 2 and str(home / "run") in r.stderr and "already exists" in r.stderr
    r = cli("resume=~/run", env={"HOME": str(home)}, cwd=cwd)
    assert r.returncode == 2 and str(home / "run") in r.stderr
    assert list(cwd.iterdir()) == []  # no literal "~" folder


def test_folder_keys_read_a_leading_tilde_as_the_home_folder(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    got = parse_overrides(["out=~/o", "resume=~/r", "compile_cache=~/c", "env=point"])
    assert got == {"out": str(tmp_path / "o"), "resume": str(tmp_path / "r"),
                   "compile_cache": str(tmp_path / "c"), "env": "point"}
    assert parse_overrides(["compile_cache=auto"]) == {"compile_cache": "auto"}


def test_tiny_run_writes_config_metrics_summary(tmp_path):
    out = tmp_path / "run"
    r = cli("env=point", "seeds=2", "total_steps=2000", "eval_every=1000", "warmup_steps=500",
            f"out={out}")
    assert r.returncode == 0, r.stderr
    assert "Table 1" in r.stdout
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env"] == "point" and cfg["seeds"] == 2
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert sorted({(r["seed"], r["env_step"]) for r in rows}) == [
        (s, t) for s in (0, 1) for t in (0, 1000, 2000)]
    assert all("beta" in r and "critic_loss" in r and "q_mean" in r
               for r in rows if r["env_step"] > 0)
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["per_seed_max"]) == 2
    assert (out / "checkpoint" / "progress.json").is_file()
    events = list((out / "tb").glob("events.out.tfevents*"))
    assert len(events) == 1 and events[0].stat().st_size > 500  # TensorBoard scalars
    for s in (0, 1):
        mine = [r["eval_return"] for r in rows if r["seed"] == s]
        assert summary["per_seed_max"][s] == pytest.approx(max(mine))


def test_presets_and_precedence():
    h = resolve({"env": "humanoid"})
    assert (h.lr, h.total_steps, h.seeds, h.warmup_steps) == (1e-4, 2_000_000, 5, 10_000)
    c = resolve({"env": "halfcheetah", "warmup_steps": 123, "batch_size": 100})
    assert c.warmup_steps == 123 and c.hidden == (400, 300)
    assert resolve(parse_overrides(["arch=td3"])).hidden == (256, 256)
    assert resolve(parse_overrides(["hidden=64,32"])).hidden == (64, 32)
    d = resolve({"algo": "ddpg"})
    assert d.n_critics == 1 and d.policy_delay == 1 and d.policy_noise == 0.0
    with pytest.raises(ConfigError):
        resolve({"beta_step": "sometimes"})


# ------------------------------------------------------------------ --help, key typos
def test_help_is_a_reference_of_every_field(capsys):
    import dataclasses

    from jbtd3 import config
    from jbtd3 import run as run_mod

    assert run_mod.main(["--help"]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    for f in dataclasses.fields(config.Config):
        head = [x for x in lines if x.startswith(f"  {f.name}: ")]
        assert len(head) == 1, f.name
    line = {x.split(":")[0].strip(): x for x in lines if x.startswith("  ") and ": " in x}
    assert line["env"].startswith("  env: str = hopper  {hopper, walker2d")
    assert "pendulum, cartpole, acrobot, breakout_minatar, asterix_minatar, " in line["env"]
    assert line["seeds"] == "  seeds: int = 10  [env: humanoid 5]  {> 0}"
    assert ("[arch: paper 400,300, td3 256,256, tiny 64,64, sac 256,256, dqn 120,84, minatar 128]"
            in line["hidden"])
    assert "algo: btd3 0.5, td3 0.0, ddpg 1.0, sac 0.0" in line["beta"]
    assert line["progress"].endswith("{auto, bar, lines, off}")
    assert line["gamma"].endswith("{(0.0, 1.0]}")
    assert "(set by algo; not a key)" in line["n_critics"]
    assert line["matmul_precision"].endswith("{default, float32, bf16}")
    # constraints between keys, read from validate (warmup_steps=0 is refused)
    assert line["warmup_steps"].endswith("{>= batch_size}")
    assert line["batch_size"].endswith("{> 0, <= buffer_size}")
    assert line["eps_decay_steps"].endswith("{> 0}")
    # the docstring under each field, as one wrapped paragraph
    i = lines.index(line["tau"])
    assert lines[i + 1].strip() == "Target network Polyak rate."
    # the README's excerpt is what --help prints
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    excerpt = readme.split("constraint, and under it the field's docstring. For example:")[1]
    excerpt = excerpt.split("```")[1].strip("\n").splitlines()
    assert len(excerpt) == 6 and all(x in lines for x in excerpt), excerpt


def test_help_docs_come_from_the_source():
    from jbtd3 import cli_help, config

    docs = cli_help.field_docs()
    assert set(docs) == {f for f in config._FIELDS}
    assert docs["gamma"] == "Discount."
    assert docs["num_envs"].startswith("Envs per seed; each iteration collects num_envs")
    assert cli_help.validated_choices()["physics"] == ("fast", "accurate")
    assert cli_help.presets("warmup_steps") == (
        "env: halfcheetah 10,000, ant 10,000, humanoid 10,000, cartpole 10,000, "
        "acrobot 10,000, breakout_minatar 5000, asterix_minatar 5000, "
        "space_invaders_minatar 5000, freeway_minatar 5000")
    assert cli_help.allowed("tensorboard", "bool") == "{true, false}"
    # a docstring over several source lines is one line, single spaces
    assert docs["num_envs"] == ("Envs per seed; each iteration collects num_envs x "
                                "steps_per_iter transitions then does as many gradient "
                                "steps (UTD 1).")
    assert all("\n" not in d and "  " not in d for d in docs.values())


def test_help_shows_values_as_they_are_typed():
    from jbtd3 import cli_help

    assert [cli_help.show(v) for v in (True, False, "", "x", (400, 300), 5000, 10_000,
                                       -12_345, 0.5)] == [
        "true", "false", '""', "x", "400,300", "5000", "10,000", "-12,345", "0.5"]
    line = {x.split(":")[0].strip(): x for x in cli_help.help_text().splitlines()
            if x.startswith("  ") and ": " in x}
    assert line["out"].startswith('  out: str = ""')
    assert line["tensorboard"] == "  tensorboard: bool = true  {true, false}"


@pytest.mark.parametrize("typo,key", [("total_step", "total_steps"), ("num_env", "num_envs"),
                                      ("seed_s", "seeds"), ("batchsize", "batch_size"),
                                      ("warmup", "warmup_steps"), ("evel_every", "eval_every"),
                                      ("ENV", "env")])
def test_typo_suggests_the_closest_key(capsys, typo, key):
    from jbtd3 import run as run_mod

    assert run_mod.main([f"{typo}=3"]) == 2
    err = capsys.readouterr().err
    norm = typo.replace("-", "_")
    assert err == f"jbtd3: error: unknown key {norm!r}; did you mean {key!r}?\n"


def test_unknown_key_far_from_all_points_to_help(capsys):
    from jbtd3 import run as run_mod

    assert run_mod.main(["zzzz=1"]) == 2
    assert capsys.readouterr().err == (
        "jbtd3: error: unknown key 'zzzz'; python -m jbtd3.run --help lists the keys\n")


def test_resolve_reads_a_library_callers_dict_as_the_command_line():
    """resolve() (the library's entry) refuses what the CLI refuses, with the CLI's
    messages, and reads strings as the CLI does."""
    import numpy as np

    with pytest.raises(ConfigError, match=r"^unknown key 'total_step'; did you mean "
                                          r"'total_steps'\?$"):
        resolve({"total_step": 3})
    for bad, msg in [({"seeds": "abc"}, "seeds='abc': expected int"),
                     ({"seeds": 2.5}, "seeds=2.5: expected int"),
                     ({"seeds": True}, "seeds=True: expected int"),
                     ({"gamma": [0.9]}, "gamma=[0.9]: expected float"),
                     ({"hidden": "4x4"}, "hidden='4x4': expected layer sizes, e.g. 400,300"),
                     ({"hidden": [4.5]}, "hidden=[4.5]: expected layer sizes, e.g. (400, 300)"),
                     ({"env": "point", "algo": "btd3,td3"}, "algo='btd3,td3': unknown")]:
        with pytest.raises(ConfigError) as e:
            resolve(bad)
        assert str(e.value).startswith(msg), (bad, str(e.value))
    same = resolve({"env": "point", "seeds": 3, "gamma": 0.9, "hidden": (8, 8)})
    assert resolve({"env": "point", "seeds": "3", "gamma": "0.9", "hidden": "8,8"}) == same
    assert resolve({"env": "point", "seeds": np.int64(3), "gamma": np.float32(0.9),
                    "hidden": [8, 8]}).seeds == 3


# ------------------------------------------------------------------ host-loop units
def test_non_finite_bookkeeping():
    import numpy as np

    from jbtd3.run import NonFinite

    bad = {}
    nf = NonFinite(bad)
    assert nf.record(np.array([True, True, True]), 500) == []
    assert nf.record(np.array([True, False, True]), 1000) == [1]
    assert nf.record(np.array([False, False, True]), 1500) == [0]  # 1 is not new
    assert bad == {"1": 1000, "0": 1500}
    assert nf.finite(3) == [2] and nf.shown(3) == [2]
    nf.record(np.array([True, True, False]), 2000)
    assert nf.finite(3) == [] and nf.shown(3) == [0, 1, 2]


def test_one_sigterm_twice_stops_once_and_a_second_ctrl_c_leaves():
    """A cluster's SIGTERM may reach a run twice (itself and its process group):
    the second is not the 'again to abort' of a Ctrl-C; a Ctrl-C after it is."""
    import signal

    from jbtd3.run import Interrupts

    stop = Interrupts()
    said = []
    stop.warn = said.append
    stop.training = True
    stop(signal.SIGTERM, None)
    assert stop.stop and stop.code == 143
    assert said == ["jbtd3: SIGTERM: stopping after this chunk (again to abort)"]
    stop(signal.SIGTERM, None)  # ignored
    with pytest.raises(KeyboardInterrupt):
        stop(signal.SIGINT, None)
    assert stop.code == 143


def test_build_summary_and_completion():
    import numpy as np

    from jbtd3.run import build_summary, is_complete

    cfg = resolve({"env": "point", "seeds": 3, "total_steps": 1000, "eval_every": 500,
                   "warmup_steps": 300})
    assert cfg.num_chunks == 2
    curves = [np.array([1.0, 2.0, 3.0]), np.array([4.0, np.nan, 0.0]),
              np.array([2.0, np.nan, 5.0])]
    s = build_summary(cfg, [0, 500, 1000], curves, {"1": 500}, device="cpu")
    assert s["per_seed_max"][0] == 4.0 and s["per_seed_final"][2] == 5.0
    assert s["table1_mean_finite_seeds"] == pytest.approx(np.mean([4.0, 5.0]))
    assert s["table1_std_finite_seeds"] == pytest.approx(np.std([4.0, 5.0]))
    assert s["complete"] and s["env_steps_per_seed"] == 1000 and s["device"] == "cpu"
    assert not build_summary(cfg, [0, 500], curves[:2], {})["complete"]
    assert "table1_mean_finite_seeds" not in build_summary(cfg, [0], curves[:1], {})
    # seed 2 found non-finite by env step 1000, its evaluation there finite (a NaN
    # policy in an env that never ends, collecting a reward): NaN from that step on
    rows = [np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]), np.array([2.0, 1.0, 9.0])]
    s = build_summary(cfg, [0, 500, 1000], rows, {"2": 1000})  # seed 2: 3, 6, 9
    assert np.isnan(s["per_seed_final"][2]) and np.isnan(s["per_seed_max"][2])
    assert s["per_seed_max"][:2] == [4.0, 5.0] and s["per_seed_final"][:2] == [2.0, 1.0]
    assert np.isnan(s["table1_mean"]) and s["table1_mean_finite_seeds"] == 4.5
    assert s["eval_faults"] == {}
    # eval_faults: a diverged seed's from its step on are its NaN actions', left out
    faults = {"0": {"500": 1}, "2": {"500": 2, "1000": 10}}
    s = build_summary(cfg, [0, 500, 1000], rows, {"2": 1000}, faults=faults)
    assert s["eval_faults"] == {"0": {"500": 1}, "2": {"500": 2}}
    assert build_summary(cfg, [0, 500, 1000], rows, {"2": 500},
                         faults=faults)["eval_faults"] == {"0": {"500": 1}}
    # complete: every training call made and all num_chunks + 1 evaluations written
    assert is_complete(cfg, 2, 3) and is_complete(cfg, 4, 3)
    assert not is_complete(cfg, 2, 2) and not is_complete(cfg, 1, 3)


def test_compile_cache_folder_off_and_bad_path(tmp_path):
    """compile_cache=DIR: the compiled programs land in DIR and a rerun of the same
    program (another seed) reads them back with the same results as without a
    cache; off writes nothing; a folder that cannot be made is one line, exit 2.
    Every program is cached (JAX's 1 s floor set to 0): otherwise a small one that
    compiles in under 1 s in the first run and over it in the second, on a loaded
    machine, is a new entry that was never missing from a read."""
    cache, blocker = tmp_path / "cache", tmp_path / "file"
    base = ["env=point", "seeds=2", "total_steps=1000", "eval_every=500", "warmup_steps=500",
            "progress=off", "tensorboard=false"]
    every = {"JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    assert cli(*base, f"compile_cache={cache}", f"out={tmp_path / 'a'}",
               env=every).returncode == 0
    entries = sorted(p.name for p in cache.iterdir())
    assert any(n.startswith("jit_chunk-") for n in entries), entries
    r = cli(*base, "seed=1", f"compile_cache={cache}", f"out={tmp_path / 'b'}", env=every)
    assert r.returncode == 0 and f"XLA compilation cache: {cache}" in r.stdout
    assert sorted(p.name for p in cache.iterdir()) == entries  # nothing new: all read back
    r = cli(*base, "compile_cache=off", f"out={tmp_path / 'c'}")
    assert r.returncode == 0 and "compilation cache" not in r.stdout
    rows = {n: (tmp_path / n / "metrics.jsonl").read_text() for n in "abc"}
    assert rows["a"] == rows["c"] != rows["b"]
    blocker.write_text("not a folder")
    r = cli(*base, f"compile_cache={blocker / 'x'}", f"out={tmp_path / 'd'}")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "compile_cache=" in lines[0] and "cannot make" in lines[0]
    assert not (tmp_path / "d").exists()
    # the default folder is a convenience: where it cannot be made, the run goes on
    r = cli(*base, f"out={tmp_path / 'e'}", env={"HOME": str(blocker)},
            unset=["JAX_COMPILATION_CACHE_DIR"])
    assert r.returncode == 0 and "note: no compilation cache" in r.stderr, r.stderr
    assert (tmp_path / "e" / "metrics.jsonl").read_text() == rows["a"]


def test_learning_differences_ignore_bookkeeping_keys():
    from jbtd3 import config

    asked = resolve({"env": "point", "seeds": 3})
    same = resolve({"env": "point", "seeds": 3, "progress": "off", "time_limit": 5.0,
                    "checkpoint_every": 0, "out": "x", "tensorboard": False})
    assert config.learning_differences(asked, same) == []
    assert config.learning_differences(asked, resolve({"env": "point"})) == [
        "seeds=10 (asked: 3)"]
    assert parse_overrides(["seeds=2", "seeds=2"]) == {"seeds": 2}  # the same twice: fine


def test_env_states_in_the_memory_estimate():
    """Every env state a seed holds counts, at the bytes of a real reset state."""
    import jax

    from jbtd3 import envs
    from jbtd3.memory import env_state_bytes_per_seed

    env = envs.make_env("point")
    one = sum(x.nbytes for x in jax.tree_util.tree_leaves(env.reset(jax.random.PRNGKey(0))))
    cfg = resolve({"env": "point", "num_envs": 3, "eval_episodes": 2})
    assert env_state_bytes_per_seed(cfg, env) == (3 + cfg.eval_slots * 2) * one
    pooled = resolve({"env": "point", "num_envs": 3, "eval_episodes": 2, "reset_pool": 7,
                      "beta_pairs": "greedy", "beta_envs": 5})
    assert env_state_bytes_per_seed(pooled, env) == (3 + 7 + 5 + pooled.eval_slots * 2) * one


def test_progress_lines_show_beta_at_the_evaluated_step(tmp_path, capsys, monkeypatch):
    """An evaluation is read out a call after its step; its line's beta is the
    beta of that step (metrics.jsonl), not of the chunk that just finished."""
    from jbtd3 import logio, progress, run

    monkeypatch.setattr(progress.Reporter, "LINE_EVERY_S", -1.0)  # every evaluation a line
    out = tmp_path / "run"
    assert run.main(["env=point", "seeds=2", "total_steps=3000", "eval_every=500",
                     "warmup_steps=500", "progress=lines", "tensorboard=false",
                     f"out={out}"]) == 0
    lines = [x.split() for x in capsys.readouterr().out.splitlines() if x.startswith("step ")]
    rows = logio.read_metrics(out)
    beta = {t: np.mean([r["beta"] for r in rows if r["env_step"] == t])
            for t in {r["env_step"] for r in rows if r["env_step"] > 0}}
    shown = {int(x[1].replace(",", "")): float(x[x.index("beta") + 1]) for x in lines}
    assert sorted(shown) == sorted(beta) == [500 * k for k in range(1, 7)]
    for t, b in shown.items():
        assert b == pytest.approx(beta[t], abs=5e-4), t
    # beta moved between evaluations, so the chunk's beta would differ
    assert any(abs(beta[t] - beta[t + 500]) > 1e-3 for t in beta if t + 500 in beta)


def test_runs_of_one_second_get_folders_of_their_own(tmp_path, monkeypatch, capsys):
    """Two runs started in the same second would share the default name: the later
    one writes in <name>-2 (then -3, ...), and the first run's folder is untouched.
    An out= that another run took after the up-front check is refused in one line."""
    from test_nan import FAST

    from jbtd3 import logio, run

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(run.time, "strftime", lambda fmt: fmt.replace("%Y%m%d-%H%M%S", "now"))
    first = tmp_path / "runs" / "point-btd3-now"
    first.mkdir(parents=True)
    (first / "config.json").write_text("{}")  # an earlier run of this second
    monkeypatch.setattr(run, "run_training", lambda *a: (0, {}))
    assert run.main(FAST) == 0
    assert "writing runs/point-btd3-now-2" in capsys.readouterr().out
    assert (first / "config.json").read_text() == "{}"
    assert (tmp_path / "runs" / "point-btd3-now-2" / "config.json").is_file()

    taken = tmp_path / "taken"
    real = logio.claim_folder
    monkeypatch.setattr(logio, "claim_folder",  # another run claims it first
                        lambda f: (f / "config.json").write_text("{}") and real(f))
    assert run.main([*FAST, f"out={taken}"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"jbtd3: error: out={str(taken)!r} already exists and is not empty; choose another out"]
    assert (taken / "config.json").read_text() == "{}"


def test_ctrl_c_just_after_the_claim_removes_the_claimed_folder(tmp_path, monkeypatch, capsys):
    """A Ctrl-C between the folder's claim (its empty config.json) and the config
    written waits for the claim, then removes the new folder: nothing is left that
    would block out= or look like a damaged run."""
    import signal

    from jbtd3 import logio, run

    real = logio.claim_folder

    def claim_then_ctrl_c(folder):
        took = real(folder)
        os.kill(os.getpid(), signal.SIGINT)
        return took

    monkeypatch.setattr(logio, "claim_folder", claim_then_ctrl_c)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        run.main(["env=point", f"out={out}"])
    assert capsys.readouterr().err.strip().splitlines() == [
        f"jbtd3: interrupted before training started; removed {out}"]
    assert not out.exists()


def test_an_evaluation_episode_of_nan_physics_is_left_out_and_counted(tmp_path, capsys,
                                                                      monkeypatch):
    """A simulator fault in one evaluation episode of a finite policy (seen on
    halfcheetah under physics=fast): that evaluation averages the other episodes,
    its row counts the fault, the summary names it, a warning says so, and the
    seed's max and the table statistic stay finite."""
    from jbtd3 import logio, run

    real = run.compile_programs
    calls = {"clean": None}

    def faulty(cfgs, env, layout):
        state, chunk, agent_finite = real(cfgs, env, layout)

        def chunk_with_fault(state, c):
            state, m, ret = chunk(state, c)
            if int(c) == 2:  # the evaluation this call reads out: seed 1's episode 0 NaN
                calls["clean"] = np.asarray(ret)[1].copy()
                ret = np.asarray(ret).copy()
                ret[1, 0] = np.nan
            return state, m, ret
        return state, chunk_with_fault, agent_finite

    monkeypatch.setattr(run, "compile_programs", faulty)
    out = tmp_path / "run"
    assert run.main(["env=point", "seeds=2", "total_steps=2000", "eval_every=500",
                     "warmup_steps=500", "eval_episodes=4", "tensorboard=false",
                     f"out={out}"]) == 0
    captured = capsys.readouterr()
    rows = logio.read_metrics(out)
    hit = [r for r in rows if r["eval_faults"]]
    assert len(hit) == 1 and hit[0]["seed"] == 1 and hit[0]["eval_faults"] == 1
    assert hit[0]["eval_return"] == pytest.approx(calls["clean"][1:].mean())
    assert hit[0]["eval_return_std"] == pytest.approx(calls["clean"][1:].std())
    assert all(r["eval_faults"] == 0 for r in rows if r is not hit[0])
    step = hit[0]["env_step"]
    summary = logio.read_summary(out)
    assert summary["eval_faults"] == {"1": {str(step): 1}}
    assert summary["non_finite_seeds"] == {}
    assert all(np.isfinite(summary["per_seed_max"])) and np.isfinite(summary["table1_mean"])
    assert f"seed 1's evaluation at env step {step:,}: 1 of 4 episodes" in captured.err
    assert ("1 evaluation episode stepped into non-finite physics or beyond +-fault_bound "
            "(seed 1: env step") in captured.out
