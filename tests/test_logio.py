"""logio's readers and writers of a run folder (the checkpoint ones: test_checkpoint.py)."""

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from jbtd3 import config, logio, resolve


def rows_of(seeds, steps, skip=()):
    return [{"seed": s, "env_step": t, "eval_return": 10.0 * t + s, "beta": 0.5}
            for t in steps for s in range(seeds) if (s, t) not in skip]


def test_eval_table_by_hand():
    rows = rows_of(3, (0, 100, 200), skip={(2, 200)})
    rows.append({"seed": 1, "env_step": 100, "eval_return": -1.0})  # a rewrite replaces
    del rows[0]["beta"]  # a missing key is NaN
    ev = logio.eval_table(rows)
    np.testing.assert_array_equal(ev.steps, [0, 100])  # step 200 lacks seed 2
    np.testing.assert_array_equal(ev.seeds, [0, 1, 2])
    np.testing.assert_array_equal(ev.metrics["eval_return"], [[0, 1000], [1, -1], [2, 1002]])
    beta = ev.metrics["beta"]
    assert np.isnan(beta[0, 0]) and np.isnan(beta[1, 1]) and beta[2, 1] == 0.5
    # seeds=n: the seeds 0..n-1 decide; others are ignored
    np.testing.assert_array_equal(logio.eval_table(rows, 2).steps, [0, 100, 200])
    assert logio.eval_table(rows, 4).steps.size == 0
    empty = logio.eval_table([])
    assert empty.steps.size == 0 and empty.seeds.size == 0 and empty.metrics == {}


def test_metrics_written_and_read_back(tmp_path):
    w = logio.MetricsWriter(tmp_path, process=1)
    w.write(rows_of(2, (0, 1000)))
    w.close()
    w = logio.MetricsWriter(tmp_path, process=0)
    w.write([{"seed": 2, "env_step": 0, "eval_return": float("nan"),
              "q_mean": np.float32("inf"), "beta": np.float32(0.25)}])
    w.close()
    line = (tmp_path / "metrics.process0.jsonl").read_text()
    assert json.loads(line, parse_constant=lambda c: pytest.fail(f"bare {c}")) == {
        "seed": 2, "env_step": 0, "eval_return": None, "q_mean": None, "beta": 0.25}
    with open(tmp_path / "metrics.process0.jsonl", "a") as f:
        f.write('{"seed": 2, "env_st')  # cut by an interrupted write: skipped
    assert [p.name for p in logio.metrics_files(tmp_path)] == [
        "metrics.process0.jsonl", "metrics.process1.jsonl"]
    rows = logio.read_metrics(tmp_path)
    assert len(rows) == 5 and np.isnan(rows[0]["eval_return"])
    steps, curves = logio.read_curves(tmp_path, 2)
    assert steps == [0, 1000]
    np.testing.assert_array_equal(np.stack(curves), [[0, 1], [10000, 10001]])
    assert logio.read_curves(tmp_path / "nothing", 2) == ([], [])
    (tmp_path / "metrics.process0.jsonl").write_text('{"oops\n{"seed": 0, "env_step": 0}\n')
    with pytest.raises(logio.RunFolderError, match="line 1 is not JSON"):
        logio.read_metrics(tmp_path)
    (tmp_path / "metrics.process0.jsonl").write_text('{"seed": 0}\n')
    with pytest.raises(logio.RunFolderError, match="lacks seed or env_step"):
        logio.read_metrics(tmp_path)
    for line, needle in [('{"seed": 0, "env_step": "x"}', "line 2: env_step='x' is not an integer"),
                         ('{"seed": 0.5, "env_step": 0}', "line 2: seed=0.5 is not an integer"),
                         ('{"seed": true, "env_step": 0}', "line 2: seed=True is not an integer"),
                         ('{"seed": 0, "env_step": 0, "eval_return": "bad"}',
                          "line 2: eval_return='bad' is not a number"),
                         ('{"seed": 0, "env_step": 0, "q": [1, "a"]}', "q=[1, 'a'] is not")]:
        (tmp_path / "metrics.process0.jsonl").write_text(
            '{"seed": 0, "env_step": 0, "eval_return": 1.5, "q": [1, null]}\n' + line + "\n")
        with pytest.raises(logio.RunFolderError, match=re.escape(needle)):
            logio.read_metrics(tmp_path)


def test_config_and_summary_round_trip(tmp_path):
    cfg = resolve({"env": "point", "seeds": 3})
    logio.write_config(tmp_path, cfg)
    rec = logio.read_config(tmp_path)
    assert rec["derived"]["num_chunks"] == cfg.num_chunks
    assert config.from_record(rec) == cfg
    older = {k: v for k, v in rec.items() if k != "fault_bound"}  # a run from before the key
    assert config.from_record(older) == dataclasses.replace(cfg, fault_bound=0.0)
    logio.write_summary(tmp_path, {"table1_mean": np.float32(1.5), "per_seed_max": np.ones(2)})
    assert logio.read_summary(tmp_path) == {"table1_mean": 1.5, "per_seed_max": [1.0, 1.0]}


def _no_constants(name):
    raise ValueError(f"{name} is not strict JSON")


def test_summary_is_strict_json_and_reads_back_nan(tmp_path):
    nan, inf = float("nan"), np.float32("inf")
    logio.write_summary(tmp_path, {
        "table1_mean": nan, "per_seed_max": np.array([1.0, nan, -inf]),
        "final_beta": [np.float32(0.5), np.nan], "non_finite_seeds": {"1": 2000},
        "env": "point", "complete": True})
    text = (tmp_path / "summary.json").read_text()
    raw = json.loads(text, parse_constant=_no_constants)  # no bare NaN / Infinity
    assert raw["per_seed_max"] == [1.0, None, None] and raw["table1_mean"] is None
    back = logio.read_summary(tmp_path)
    assert math.isnan(back["table1_mean"])
    assert back["per_seed_max"][0] == 1.0 and all(map(math.isnan, back["per_seed_max"][1:]))
    assert back["final_beta"][0] == 0.5 and math.isnan(back["final_beta"][1])
    assert back["non_finite_seeds"] == {"1": 2000} and back["env"] == "point"
    assert back["complete"] is True


def test_dumps_is_strict_in_nested_records():
    rec = {"a": [{"m": np.array([np.nan, 2.0])}], "b": (np.int64(3), float("-inf"))}
    assert json.loads(logio.dumps(rec, indent=None), parse_constant=_no_constants) == {
        "a": [{"m": [None, 2.0]}], "b": [3, None]}


@pytest.mark.parametrize("case,needle", [
    ("missing", "not a run folder (no such folder)"),
    ("empty", "not a run folder (no config.json)"),
    ("bad", "config.json: unreadable"),
    ("list", "not a JSON object"),
])
def test_config_errors_are_one_line(tmp_path, case, needle):
    folder = tmp_path / "run"
    if case != "missing":
        folder.mkdir()
    if case in ("bad", "list"):
        (folder / "config.json").write_text("{" if case == "bad" else json.dumps([1]))
    with pytest.raises(logio.RunFolderError, match="") as e:
        logio.read_config(folder)
    assert needle in str(e.value) and "\n" not in str(e.value)
    if case == "empty":
        with pytest.raises(logio.RunFolderError, match="no summary"):
            logio.read_summary(folder)


def test_checkpoint_part_reads_one_subtree(tmp_path):
    import jax

    from jbtd3.train import make_train

    cfg = resolve({"env": "point", "seeds": 2, "buffer_size": 2000, "warmup_steps": 100})
    init = make_train(cfg).init
    state = jax.jit(jax.vmap(init))(jax.random.split(jax.random.PRNGKey(0), 2))
    logio.save_checkpoint(tmp_path, state, {"next_call": 1})
    assert logio.has_checkpoint(tmp_path) and not logio.has_checkpoint(tmp_path, "other")
    like = jax.eval_shape(init, jax.random.PRNGKey(0))  # unbatched, abstract
    got = logio.load_checkpoint_part(tmp_path, like, ("agent", "actor"))
    want = state.agent.actor
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert isinstance(a, np.ndarray)
        np.testing.assert_array_equal(a, b)
    with pytest.raises(logio.RunFolderError, match="no checkpoint other/"):
        logio.load_checkpoint_part(tmp_path, like, ("agent", "actor"), name="other")
    with pytest.raises(logio.RunFolderError, match="the train state has no agent.actorr"):
        logio.load_checkpoint_part(tmp_path, like, ("agent", "actorr"))
    # a part without arrays of its own (a DQN agent's actor is a view of its critic)
    with pytest.raises(logio.RunFolderError, match="no stored arrays at empty"):
        logio.load_checkpoint_part(tmp_path, {"empty": {}, "w": like}, ("empty",))


def test_load_actors_of_a_run_and_of_a_group_algorithm(tmp_path):
    """A group's algorithm gets its own members' actors (algorithm-major), read from
    the group folder's checkpoint; a run with more seeds than stored is refused."""
    import jax
    from helpers import fake_group_run

    from jbtd3 import envs
    from jbtd3.train import make_train

    env = envs.make_env("point")
    cfgs = {a: resolve({"env": "point", "seeds": 2, "algo": a}) for a in ("btd3", "td3")}
    actors = fake_group_run(tmp_path / "g", cfgs, env)
    abstract = jax.eval_shape(make_train(cfgs["td3"], env).init, jax.random.PRNGKey(0))
    for algo, first in (("btd3", 0), ("td3", 2)):
        got = logio.load_actors(tmp_path / "g" / algo, abstract, 2)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(actors)):
            np.testing.assert_array_equal(a, np.asarray(b)[first:first + 2])
    got = logio.load_actors(tmp_path / "g", abstract, 4)  # the group's checkpoint: all members
    assert jax.tree_util.tree_leaves(got)[0].shape[0] == 4
    with pytest.raises(logio.RunFolderError, match="not this config's run"):
        logio.load_actors(tmp_path / "g" / "td3", abstract, 3)


def test_check_writable_leaves_nothing_and_raises_where_no_file_can_be_made(tmp_path):
    logio.check_writable(tmp_path)
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "afile").write_text("x")
    for where in (tmp_path / "afile", tmp_path / "missing"):
        with pytest.raises(OSError):
            logio.check_writable(where)
    assert list(tmp_path.iterdir()) == [tmp_path / "afile"]


def test_a_last_row_cut_before_its_newline_is_kept(tmp_path):
    """A write cut just before its newline leaves a whole row: a resumed run keeps
    it (and the rows after it) instead of dropping it as already seen."""
    w = logio.MetricsWriter(tmp_path)
    w.write(rows_of(1, (0, 100)))
    w.close()
    p = tmp_path / "metrics.jsonl"
    p.write_bytes(p.read_bytes()[:-1])  # cut before the last "\n"
    w = logio.MetricsWriter(tmp_path)
    w.write(rows_of(1, (100, 200)))  # the resumed run repeats step 100
    w.close()
    assert [r["env_step"] for r in logio.read_metrics(tmp_path)] == [0, 100, 200]
    assert p.read_text().count("\n") == 3 and p.read_text().endswith("\n")
    with open(p, "a") as f:
        f.write('{"seed": 0, "env_st')  # cut mid-row: removed, then written again
    w = logio.MetricsWriter(tmp_path)
    w.write(rows_of(1, (300,)))
    w.close()
    assert [r["env_step"] for r in logio.read_metrics(tmp_path)] == [0, 100, 200, 300]


def test_metrics_rows_unflushed_are_on_disk_after_each_write(tmp_path):
    w = logio.MetricsWriter(tmp_path)
    w.write(rows_of(2, (0,)))  # no close: a run killed now keeps these rows
    assert len(logio.read_metrics(tmp_path)) == 2
    w.close()


def test_metrics_errors_name_the_files_line_blank_lines_counted(tmp_path):
    (tmp_path / "metrics.jsonl").write_text(
        '\n\n{"seed": 0, "env_step": 0}\n{oops\n{"seed": 0, "env_step": 1}\n')
    with pytest.raises(logio.RunFolderError, match="line 4 is not JSON"):
        logio.read_metrics(tmp_path)
    (tmp_path / "metrics.jsonl").write_text('{"seed": 0, "env_step": 0}\n{oops\n\n\n')
    assert len(logio.read_metrics(tmp_path)) == 1  # the last non-blank line: a cut write


def test_small_helpers_by_hand(tmp_path):
    assert logio.first_line(ValueError("first\nsecond")) == "first"
    assert logio.first_line(ValueError("")) == "ValueError"
    f = tmp_path / "a_file"
    f.write_text("x")
    (tmp_path / "empty").mkdir()
    assert logio.folder_taken(f) and not logio.folder_taken(tmp_path / "empty")
    assert not logio.folder_taken(tmp_path / "missing")
    assert logio.scalars([{"seed": 0, "env_step": 0, "a": 1.0, "b": float("nan")}]) == {
        "seed0/a": 1.0}
    rows = [{"seed": 1, "env_step": 0, "eval_return": 5.0},
            {"seed": 0, "env_step": 0, "eval_return": 3.0}]
    ev = logio.eval_table(rows)  # seeds sorted, whatever the rows' order
    np.testing.assert_array_equal(ev.seeds, [0, 1])
    np.testing.assert_array_equal(ev.metrics["eval_return"], [[3.0], [5.0]])


def test_the_last_finite_checkpoint_is_copied_once(tmp_path):
    assert logio.keep_last_finite(tmp_path) is None
    (tmp_path / "checkpoint").mkdir()
    (tmp_path / "checkpoint" / "a.txt").write_text("1")
    kept = logio.keep_last_finite(tmp_path)
    (tmp_path / "checkpoint" / "a.txt").write_text("2")  # later checkpoints hold NaN
    assert logio.keep_last_finite(tmp_path) == kept
    assert (kept / "a.txt").read_text() == "1"


def test_output_into_a_closed_pipe_ends_quietly_with_status_0():
    """`python -m jbtd3.compare ... | head -1`: the reader stops early; cli_exit ends
    with status 0 and no BrokenPipeError traceback."""
    import subprocess
    import sys

    code = ("from jbtd3 import logio\n"
            "def main():\n    print('x\\n' * 200000)\n    return 0\n"
            "logio.cli_exit(main)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    p.stdout.readline()
    p.stdout.close()  # as head does after its line
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 0 and "Error" not in err, err


def test_claim_folder_lets_one_of_two_runs_take_a_folder(tmp_path):
    """The first claim of an empty folder wins (its config.json made at once); a
    second, or a folder holding anything else, is refused and left as it was."""
    free = tmp_path / "free"
    free.mkdir()
    assert logio.claim_folder(free) and [p.name for p in free.iterdir()] == ["config.json"]
    assert not logio.claim_folder(free)
    used = tmp_path / "used"
    used.mkdir()
    (used / "mine.txt").write_text("x")
    assert not logio.claim_folder(used)
    assert [p.name for p in used.iterdir()] == ["mine.txt"]


def test_task_differences_by_hand():
    """Only what is recorded on every run counts: episode lengths, physics= of an MJX
    env (a toy env's physics= means nothing) and its recorded solver settings."""
    hop = {"env": "hopper", "episode_length": 1000, "physics": "fast",
           "solver": {"iterations": 1}}
    assert logio.task_differences([hop, dict(hop)]) == {}
    assert logio.task_differences([hop, {**hop, "episode_length": 500}]) == {
        "episode_length": "1000 vs 500"}
    assert logio.task_differences([hop, {**hop, "physics": "accurate",
                                         "solver": {"iterations": 4}}]) == {
        "physics": "fast vs accurate"}
    assert logio.task_differences([hop, {**hop, "solver": {"iterations": 2}}]) == {
        "physics": "fast, with the MJX solver settings of two versions"}
    old = {k: v for k, v in hop.items() if k != "solver"}  # a run from before the record
    assert logio.task_differences([hop, old]) == {}
    toy = {"env": "pendulum", "episode_length": 200, "physics": "fast"}
    assert logio.task_differences([toy, {**toy, "physics": "accurate"}]) == {}
    assert logio.task_differences([toy, {"env": "pendulum"}]) == {}


def test_a_checkpoint_swap_cut_by_a_kill_is_recovered(tmp_path):
    """save_checkpoint moves the checkpoint to checkpoint.old, then the complete
    checkpoint.tmp in its place. A kill between the two leaves no checkpoint:
    recover_checkpoint puts checkpoint.tmp in place (not while another process
    holds the folder). A checkpoint.old left by a kill during its removal does not
    stop the next save."""
    import shutil
    import subprocess
    import sys

    state = {"w": np.arange(3.0, dtype=np.float32)}
    logio.save_checkpoint(tmp_path, state, {"next_call": 1})
    logio.save_checkpoint(tmp_path, {"w": np.ones(3, np.float32)}, {"next_call": 2})
    (tmp_path / "checkpoint").rename(tmp_path / "checkpoint.tmp")  # the newer one
    shutil.copytree(tmp_path / "checkpoint.tmp", tmp_path / "checkpoint.old")
    logio.write_json(tmp_path / "checkpoint.old" / "progress.json", {"next_call": 1})
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from jbtd3 import logio; "
         "assert logio.hold_folder(sys.argv[1]); print('held', flush=True); time.sleep(60)",
         str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        assert not logio.recover_checkpoint(tmp_path)  # a live run's: left alone
        assert not (tmp_path / "checkpoint").exists()
    finally:
        holder.kill()
        holder.wait()
    assert logio.recover_checkpoint(tmp_path)
    assert logio.read_progress(tmp_path) == {"next_call": 2}
    assert not (tmp_path / "checkpoint.old").exists() and not (tmp_path / "checkpoint.tmp").exists()
    assert not logio.recover_checkpoint(tmp_path)  # nothing to do
    assert logio.hold_folder(tmp_path)  # the lock was let go
    other = tmp_path / "checkpoint"  # a folder another call holds: kept by keep=
    assert logio.hold_folder(other)
    logio.let_folders_go(keep={str(other.resolve())})
    assert logio.folders_held() == {str(other.resolve())}
    logio.let_folders_go()
    assert logio.folders_held() == set()
    shutil.copytree(tmp_path / "checkpoint", tmp_path / "checkpoint.old")  # a stale one
    logio.save_checkpoint(tmp_path, state, {"next_call": 3})
    assert logio.read_progress(tmp_path) == {"next_call": 3}


def test_diverged_seeds_of_a_summary(tmp_path):
    """The one reader of summary.json's non_finite_seeds (compare, plot, render,
    table1): {seed: env step}; a key that is no seed index is skipped, a step that is
    no number is 0; summary_if_readable: None without a summary or for a damaged one."""
    assert logio.diverged_seeds({"non_finite_seeds": {"1": 500, "x": 3, "-1": 7, "2": None,
                                                      "3": True}}) == {1: 500, 2: 0, 3: 0}
    assert logio.diverged_seeds({}) == {} == logio.diverged_seeds({"non_finite_seeds": [1]})
    assert logio.summary_if_readable(tmp_path) is None
    (tmp_path / "summary.json").write_text('{"complete": tr')
    assert logio.summary_if_readable(tmp_path) is None
    logio.write_summary(tmp_path, {"non_finite_seeds": {"0": 100}})
    assert logio.diverged_seeds(logio.summary_if_readable(tmp_path)) == {0: 100}


def test_config_seed_rows_keeps_the_configured_seeds():
    rows = [{"seed": s, "env_step": 0} for s in (0, 3, 1, 2, 3, -1)]
    kept, extra = logio.config_seed_rows(rows, {"seeds": 2})
    assert [r["seed"] for r in kept] == [0, 1] and extra == [-1, 2, 3]
    for cfg in ({}, {"seeds": True}, {"seeds": "2"}):  # no integer count: every row
        assert logio.config_seed_rows(rows, cfg) == (rows, [])


def test_classify_evals_by_hand():
    nan = float("nan")
    ok = {"critic_loss": 1.0, "actor_loss": -1.0, "q_mean": 2.0}
    bad = {**ok, "q_mean": None}  # null: how a NaN is written
    rows = [
        {"seed": 0, "env_step": 1000, "eval_return": nan, **ok},  # a fault ...
        {"seed": 0, "env_step": 1000, "eval_return": 5.0, **ok},  # ... rewritten finite
        {"seed": 0, "env_step": 2000, "eval_return": None, **ok},  # a fault
        {"seed": 1, "env_step": 1000, "eval_return": nan, **ok},  # a fault before ...
        {"seed": 1, "env_step": 3000, "eval_return": nan, **bad},  # ... a divergence
        {"seed": 1, "env_step": 4000, "eval_return": nan, **ok},  # after it: not a fault
        {"seed": 2, "env_step": 2000, "eval_return": nan, **ok},  # summary: diverged by 2000
        {"seed": 3, "env_step": 0, "eval_return": nan},  # the initial policy's: a fault
        {"seed": 4, "env_step": 5000, "eval_return": nan, **ok},  # a fault at an undrawn step
        {"seed": 5, "env_step": 1000, "eval_return": nan},  # no training values: diverged
        {"seed": 6, "env_step": 0, "eval_return": nan},  # the summary: diverged at 0
    ]
    summary = {"non_finite_seeds": {"2": 2000, "6": 0}}
    assert logio.classify_evals(rows, summary) == (
        {1: 3000, 2: 2000, 5: 1000, 6: 0}, {0: [2000], 1: [1000], 3: [0], 4: [5000]})
    assert logio.classify_evals(rows, summary, steps=[0, 1000, 2000, 3000]) == (
        {1: 3000, 2: 2000, 5: 1000, 6: 0}, {0: [2000], 1: [1000], 3: [0]})
    assert logio.classify_evals(rows, None)[0] == {1: 3000, 5: 1000}
    assert logio.classify_evals(rows, None)[1][2] == [2000]  # no summary: seed 2's a fault
    assert logio.classify_evals(rows, None)[1][6] == [0]
