import json
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
from helpers import cli, sorted_rows, with_keys

from jbtd3 import config, logio, resolve
from jbtd3.train import make_train

ARGS = ["env=point", "seeds=2", "total_steps=4000", "eval_every=500", "checkpoint_every=3",
        "warmup_steps=500"]



def final_state(folder):
    rec = logio.read_json(folder / "config.json")
    keys = ("env", "seeds", "total_steps", "eval_every", "warmup_steps", "buffer_size")
    cfg = resolve({k: rec[k] for k in keys})
    like = jax.jit(jax.vmap(make_train(cfg).init))(jax.random.split(jax.random.PRNGKey(0), 2))
    state, progress = logio.load_checkpoint(folder, like)
    return state, progress


def same_runs(a, b):
    rows_a, rows_b = sorted_rows(a), sorted_rows(b)
    assert json.dumps(rows_a) == json.dumps(rows_b)
    sa, pa = final_state(a)
    sb, pb = final_state(b)
    assert pa["next_call"] == pb["next_call"]
    for x, y in zip(jax.tree_util.tree_leaves(sa), jax.tree_util.tree_leaves(sb)):
        np.testing.assert_array_equal(x, y)


def test_stopped_and_resumed_equals_straight(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert cli(*ARGS, f"out={straight}").returncode == 0
    r = cli(*ARGS, "time_limit=0.001", f"out={split}")
    assert r.returncode == 0 and "time_limit" in r.stdout
    assert "steps (stopped), 2 seeds): max eval return" in r.stdout
    assert len(logio.read_metrics(split)) < len(logio.read_metrics(straight))
    # its rate counts the steps its calls trained, not its last evaluation's step
    s, cfg = logio.read_summary(split), config.from_record(logio.read_config(split))
    trained = cfg.eval_steps[min(len(s["call_s"]), cfg.num_chunks)]
    assert trained > s["env_steps_per_seed"]
    assert s["env_steps_per_s_total"] == pytest.approx(trained * cfg.seeds / sum(s["call_s"]))
    r = cli(f"resume={split}")
    assert r.returncode == 0, r.stderr
    assert "resuming at call" in r.stdout
    same_runs(straight, split)
    # a finished run has nothing to resume: said from disk, before any compile
    r = cli(f"resume={split}")
    assert r.returncode == 0 and "already complete" in r.stdout
    assert "compiled in" not in r.stdout
    # one killed after its last evaluation, before its summary: resuming writes the summary
    (split / "summary.json").unlink()
    r = cli(f"resume={split}")
    assert r.returncode == 0 and "has no summary" in r.stdout, r.stderr
    a, b = logio.read_summary(straight), logio.read_summary(split)
    for k in ("per_seed_max", "per_seed_final", "table1_mean", "final_beta", "complete",
              "env_steps_per_seed"):
        assert a[k] == b[k], k
    same_runs(straight, split)  # metrics and checkpoint untouched
    # killed while writing its last evaluation: one row cut mid-line, the other missing;
    # the resume removes the cut line and writes each missing row once
    metrics = split / "metrics.jsonl"
    lines = metrics.read_text().splitlines()
    metrics.write_text("\n".join(lines[:-2]) + "\n" + lines[-2][:40])
    (split / "summary.json").unlink()
    r = cli(f"resume={split}")
    assert r.returncode == 0, r.stderr
    assert metrics.read_text().count("\n") == len(lines)
    same_runs(straight, split)
    assert logio.read_summary(split)["per_seed_max"] == a["per_seed_max"]


def test_stopped_before_the_first_evaluation_resumes(tmp_path):
    """Evaluations 20 steps apart of 50-step episodes finish 2 calls after they start:
    a stop after the first call has no evaluation, so no summary, and resumes."""
    args = ["env=point", "seeds=2", "total_steps=600", "eval_every=20", "warmup_steps=200",
            "buffer_size=20000", "progress=off"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert cli(*args, f"out={straight}").returncode == 0
    r = cli(*args, "time_limit=1e-9", f"out={split}")
    assert r.returncode == 0, r.stderr
    assert "stopped before the first evaluation finished: no summary yet" in r.stdout
    assert not (split / "summary.json").exists() and not logio.read_metrics(split)
    r = cli(f"resume={split}")
    assert r.returncode == 0, r.stderr
    same_runs(straight, split)
    assert logio.read_summary(split)["per_seed_max"] == logio.read_summary(straight)["per_seed_max"]


def interrupt(args, after: str, times: int = 1, wait: float = 0.5, sig=signal.SIGINT):
    """Start the CLI, read its output up to a line starting with `after`, wait
    `wait` s, then send `times` Ctrl-Cs (or `sig`) 0.2 s apart; (returncode, stderr)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([sys.executable, "-m", "jbtd3.run", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    for line in p.stdout:
        if line.startswith(after):
            break
    for i in range(times):
        time.sleep(0.2 if i else wait)
        p.send_signal(sig)
    _, err = p.communicate(timeout=300)
    return p.returncode, err


@pytest.mark.parametrize("sig,code,said", [(signal.SIGINT, 130, "Ctrl-C"),
                                            (signal.SIGTERM, 143, "SIGTERM")])
def test_ctrl_c_checkpoints_and_resumes(tmp_path, sig, code, said):
    """Ctrl-C, or SIGTERM (a cluster's preemption or time limit): the run stops after
    its chunk, checkpoints and writes its summary, exit 128 + the signal, and
    resumes to the straight run."""
    straight, cut = tmp_path / "straight", tmp_path / "cut"
    assert cli(*with_keys(ARGS, "total_steps=30000"), f"out={straight}").returncode == 0
    rc, err = interrupt([*with_keys(ARGS, "total_steps=30000"), f"out={cut}"], "step", sig=sig)
    assert rc == code, err
    assert f"jbtd3: {said}: stopping after this chunk" in err
    assert "interrupted" in err and "Traceback" not in err
    summary = json.loads((cut / "summary.json").read_text())
    assert summary["interrupted"] and not summary["complete"]
    r = cli(f"resume={cut}")
    assert r.returncode == 0, r.stderr
    same_runs(straight, cut)


def test_a_folder_in_training_is_not_resumed_by_another_process(tmp_path):
    """While a run trains (from its claim of the folder to its end) and while a
    resume of it trains, resume= of that folder in another process is refused in one
    line before any compile, and nothing in the folder changes; once it ended, the
    resume goes ahead. (Two resumes at once wrote every row twice, and one died in
    orbax tracebacks.)"""
    run = tmp_path / "run"
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}
    for first in ([*with_keys(ARGS, "total_steps=200000"), f"out={run}"],
                  [f"resume={run}", "total_steps=400000"]):
        p = subprocess.Popen([sys.executable, "-m", "jbtd3.run", *first],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        for line in p.stdout:
            if line.startswith("step"):  # training, a checkpoint written
                break
        config = (run / "config.json").read_bytes()
        r = cli(f"resume={run}", "total_steps=500000")
        assert (run / "config.json").read_bytes() == config  # not extended
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=300)
        assert r.returncode == 2 and "compiled in" not in r.stdout, r.stderr
        assert r.stderr.strip().splitlines() == [
            f"jbtd3: error: resume={str(run)!r}: another jbtd3 process is training in it; "
            "wait for it to end (or stop it), then resume"]
    r = cli(f"resume={run}", "time_limit=0.001")
    assert r.returncode == 0 and "resuming at call" in r.stdout, r.stderr
    rows = [(r["seed"], r["env_step"]) for r in logio.read_metrics(run)]
    assert len(rows) == len(set(rows))  # each evaluation written once


def test_ctrl_c_while_compiling_and_twice_while_training(tmp_path):
    """Ctrl-C before training (here: while XLA compiles, no compilation cache) leaves
    nothing behind; a second Ctrl-C in training leaves at once with the last
    checkpoint kept. One line each, exit 130, no traceback."""
    new = tmp_path / "new"
    rc, err = interrupt([*ARGS, "compile_cache=off", f"out={new}"], "jbtd3: btd3 on point",
                        wait=0)
    assert rc == 130 and "Traceback" not in err, err
    assert err.strip().splitlines() == [f"jbtd3: interrupted before training started; "
                                        f"removed {new}"]
    assert not new.exists()

    run = tmp_path / "run"
    rc, err = interrupt([*with_keys(ARGS, "total_steps=30000"), f"out={run}"], "step", 2)
    assert rc == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == (f"jbtd3: interrupted; {run} keeps its last "
                                            f"checkpoint (resume={run})")
    r = cli(f"resume={run}", "time_limit=0.001")
    assert r.returncode == 0 and "resuming at call" in r.stdout, r.stderr


def test_resume_errors(tmp_path):
    r = cli(f"resume={tmp_path / 'nothing'}")
    assert r.returncode == 2 and "no run folder with a checkpoint" in r.stderr
    r = cli(f"resume={tmp_path}", "seeds=3")
    assert r.returncode == 2 and "no run folder with a checkpoint" in r.stderr


def test_checkpoint_of_another_state_is_refused_and_the_folder_kept(tmp_path):
    """A checkpoint whose train state does not fit the program (an older version's
    optimizer state, say): one line, exit 2, config.json not rewritten."""
    run = tmp_path / "run"
    assert cli(*EXT, "total_steps=300", f"out={run}").returncode == 0
    progress = logio.read_json(run / "checkpoint" / "progress.json")
    logio.save_checkpoint(run, {"other": np.ones(3, np.float32)}, progress)
    before = (run / "config.json").read_text()
    r = cli(f"resume={run}", "total_steps=600", "progress=off")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "does not fit this program" in lines[0], r.stderr
    assert (run / "config.json").read_text() == before


# eval_every 30 < the 50-step episodes: 2 evaluations in flight (eval_slots 2), so
# a finished run's last 2 calls only finish evaluations.
EXT = ["env=point", "seeds=2", "eval_every=30", "warmup_steps=300", "buffer_size=5000",
       "tensorboard=false", "progress=off"]


def test_extended_run_equals_straight_run(tmp_path):
    """600 steps, then resume= total_steps=1200: the metrics and final state of a
    straight 1200-step run, bitwise (the checkpoint is the state right after the
    last training chunk; the drain's evaluations already written are skipped)."""
    assert resolve({"env": "point", "eval_every": 30}).eval_slots == 2
    straight, ext = tmp_path / "straight", tmp_path / "ext"
    assert cli(*EXT, "total_steps=1200", f"out={straight}").returncode == 0
    assert cli(*EXT, "total_steps=600", f"out={ext}").returncode == 0
    short = logio.read_metrics(ext)
    assert max(r["env_step"] for r in short) == 600
    r = cli(f"resume={ext}", "total_steps=1200", "progress=off")
    assert r.returncode == 0, r.stderr
    assert "extending to 1,200 steps" in r.stdout and "resuming at call 20 of 42" in r.stdout
    assert logio.read_metrics(ext)[: len(short)] == short  # appended, nothing rewritten
    same_runs(straight, ext)
    cfg = logio.read_json(ext / "config.json")
    assert cfg["total_steps"] == 1200 and cfg["extended_from"] == [600]
    assert json.loads((ext / "summary.json").read_text())["complete"]
    r = cli(f"resume={ext}")
    assert r.returncode == 0 and "already complete" in r.stdout


def test_extend_refusals(tmp_path):
    run = tmp_path / "run"
    assert cli(*EXT, "total_steps=300", f"out={run}").returncode == 0
    for args, needle in [
        (["total_steps=200"], "total_steps=200: the run has trained 300 env steps"),
        (["seeds=3"], "seeds: only resume, total_steps, time_limit, checkpoint_every, "
                      "progress, compile_cache go with resume= (the run has seeds=2)"),
        (["total_steps=600", "eval_every=60"], "eval_every: only resume"),
        (["total_steps=620"], "total_steps=620: an extension must end on the run's "
                              "evaluation schedule (a multiple of eval_every=30)"),
    ]:
        r = cli(f"resume={run}", *args)
        assert r.returncode == 2 and r.stderr.strip() == f"jbtd3: error: {needle}" or (
            needle in r.stderr and len(r.stderr.strip().splitlines()) == 1), r.stderr
    # a key at its recorded value is no change; the same total is nothing to do
    r = cli(f"resume={run}", "seeds=2", "total_steps=300")
    assert r.returncode == 0 and "already complete" in r.stdout


@pytest.mark.slow
def test_mjx_state_round_trip(tmp_path):
    """MJX states hold zero-size arrays, which orbax refuses: they are left out
    of the checkpoint and rebuilt from the target structure."""
    cfg = resolve({"env": "hopper", "seeds": 1, "buffer_size": 5000, "warmup_steps": 1000})
    state = jax.jit(make_train(cfg).init)(jax.random.PRNGKey(3))
    assert any(x.size == 0 for x in jax.tree_util.tree_leaves(state))
    logio.save_checkpoint(tmp_path, state, {"next_call": 1})
    like = jax.jit(make_train(cfg).init)(jax.random.PRNGKey(4))
    back, progress = logio.load_checkpoint(tmp_path, like)
    assert progress == {"next_call": 1}
    for x, y in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(back)):
        np.testing.assert_array_equal(x, y)


def test_extend_a_checkpoint_written_after_the_drain(tmp_path):
    """An older version checkpointed after the final evaluation calls: extending
    such a run goes on from the same networks and buffers (one note, different
    random stream); every evaluation is in metrics.jsonl exactly once."""
    run = tmp_path / "old"
    assert cli(*EXT, "total_steps=600", f"out={run}").returncode == 0
    cfg = resolve({"env": "point", "seeds": 2, "eval_every": 30, "warmup_steps": 300,
                   "buffer_size": 5000, "total_steps": 600})
    from jbtd3 import parallel

    init, chunk = parallel.programs(make_train(cfg), parallel.make_layout(2, 1))
    state, progress = logio.load_checkpoint(run, init(parallel.seed_keys(0, 2)))
    assert progress["next_call"] == cfg.num_chunks  # the new format: right after training
    for c in range(cfg.num_chunks, cfg.num_calls):  # the old format: after the drain
        state, _, _ = chunk(state, np.int32(c))
    logio.save_checkpoint(run, state, {**progress, "next_call": cfg.num_calls})
    before = logio.read_metrics(run)
    r = cli(f"resume={run}", "total_steps=900", "progress=off")
    assert r.returncode == 0, r.stderr
    assert "random stream that differs" in r.stdout and "resuming at call 20 of 32" in r.stdout
    rows = logio.read_metrics(run)
    assert rows[: len(before)] == before
    assert sorted((x["seed"], x["env_step"]) for x in rows) == [
        (s, t) for s in (0, 1) for t in range(0, 901, 30)]
    assert all(np.isfinite(x["critic_loss"]) for x in rows if x["env_step"] > 600)


def test_resume_of_a_run_older_than_a_key(tmp_path):
    """A config.json written before a key existed: passing that key at its default
    with resume= is accepted (the run used the default), another value is refused."""
    run = tmp_path / "run"
    assert cli(*EXT, "total_steps=300", f"out={run}").returncode == 0
    rec = json.loads((run / "config.json").read_text())
    for key in ("reset_pool", "beta_returns", "conv", "optimizer"):
        rec.pop(key)
    (run / "config.json").write_text(json.dumps(rec))
    r = cli(f"resume={run}", "reset_pool=3")
    assert r.returncode == 2 and "(the run has reset_pool=0)" in r.stderr
    r = cli(f"resume={run}", "total_steps=360", "reset_pool=0", "beta_returns=observed",
            "optimizer=adam", "progress=off")
    assert r.returncode == 0, r.stderr
    assert max(x["env_step"] for x in logio.read_metrics(run)) == 360


def test_damaged_checkpoint_one_line_and_folder_kept(tmp_path):
    import shutil

    run = tmp_path / "run"
    assert cli(*with_keys(ARGS, "total_steps=2000"), f"out={run}").returncode == 0
    config_before = (run / "config.json").read_bytes()
    for damage in ("state", "progress"):
        bad = tmp_path / damage
        shutil.copytree(run, bad)
        if damage == "state":  # the arrays' data gone, the metadata left
            shutil.rmtree(bad / "checkpoint" / "state" / "d")
        else:
            (bad / "checkpoint" / "progress.json").write_text("{not json")
        r = cli(f"resume={bad}", "total_steps=3000")
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert "checkpoint" in lines[0] and "Traceback" not in r.stderr
        assert (bad / "config.json").read_bytes() == config_before  # not extended
        if damage == "progress":  # read before the compile
            assert "compiled in" not in r.stdout and "progress.json" in lines[0]
    swap = tmp_path / "swap"  # killed between save_checkpoint's two renames
    shutil.copytree(run, swap)
    (swap / "checkpoint").rename(swap / "checkpoint.tmp")
    shutil.copytree(swap / "checkpoint.tmp", swap / "checkpoint.old")
    r = cli(f"resume={swap}")
    assert r.returncode == 0 and "already complete" in r.stdout, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"jbtd3: note: {swap} was stopped while it replaced its checkpoint; the new one, "
        "complete (checkpoint.tmp), is now in its place"]
    assert sorted(p.name for p in swap.glob("checkpoint*")) == ["checkpoint"]
    typed = tmp_path / "typed"  # progress.json of the wrong types: named before a compile
    shutil.copytree(run, typed)
    record = json.loads((typed / "checkpoint" / "progress.json").read_text())
    for field, value, needle in (("next_call", "x", "next_call='x' is not a call index"),
                                 ("bad_seeds", [1], "bad_seeds=[1] is not a mapping"),
                                 ("call_s", "1", "call_s is not a list of seconds")):
        (typed / "checkpoint" / "progress.json").write_text(json.dumps({**record,
                                                                        field: value}))
        for extra in ([], ["total_steps=3000"]):
            r = cli(f"resume={typed}", *extra)
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], r.stderr
            assert "compiled in" not in r.stdout
    stateless = tmp_path / "stateless"  # checkpoint/ without its state/: before a compile
    shutil.copytree(run, stateless)
    shutil.rmtree(stateless / "checkpoint" / "state")
    r = cli(f"resume={stateless}")
    assert r.returncode == 2 and "compiled in" not in r.stdout
    assert r.stderr.strip().splitlines() == [
        f"jbtd3: error: resume={str(stateless)!r}: no run folder with a checkpoint (its "
        "checkpoint/ holds no train state: damaged)"]
    empty = tmp_path / "no_progress"  # a checkpoint folder without progress.json
    shutil.copytree(run, empty)
    (empty / "checkpoint" / "progress.json").unlink()
    r = cli(f"resume={empty}")
    assert r.returncode == 2 and "compiled in" not in r.stdout
    assert r.stderr.strip().splitlines() == [
        f"jbtd3: error: {str(empty / 'checkpoint')!r}: an incomplete or damaged checkpoint "
        "(no progress.json)"]
    for key, value, needle in (("hidden", None, "KeyError"), ("seeds", "x", "TypeError"),
                               ("env", "nope", "env='nope': unknown")):
        bad = tmp_path / f"config_{key}"
        shutil.copytree(run, bad)
        rec = json.loads(config_before)
        if value is None:
            del rec[key]
        else:
            rec[key] = value
        (bad / "config.json").write_text(json.dumps(rec))
        before = (bad / "metrics.jsonl").read_bytes()
        r = cli(f"resume={bad}")
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert "its config.json is damaged" in lines[0] and needle in lines[0], lines[0]
        assert (bad / "metrics.jsonl").read_bytes() == before


def test_resume_under_other_solver_settings_warns(tmp_path, monkeypatch, capsys):
    """config.json records the env's MJX solver; a resume whose env steps with other
    settings (a preset changed between versions) says so."""
    from jbtd3 import envs, run

    make = envs.make_env
    solver = {"iterations": 1, "ls_iterations": 4}
    monkeypatch.setattr(envs, "make_env",
                        lambda *a: make(*a)._replace(solver=tuple(solver.items())))
    out = tmp_path / "run"
    assert run.main([*ARGS, "time_limit=0.001", "progress=off", "tensorboard=false",
                     f"out={out}"]) == 0
    assert logio.read_config(out)["solver"] == solver
    solver["iterations"] = 2
    assert run.main([f"resume={out}"]) == 0
    err = capsys.readouterr().err
    assert "MJX solver {'iterations': 1, 'ls_iterations': 4}; this version's is " \
           "{'iterations': 2, 'ls_iterations': 4}" in err
    assert logio.read_config(out)["solver"] == {"iterations": 1, "ls_iterations": 4}
