"""The figure scripts end to end on the toy envs (tiny budgets), and their refusals."""

import json
import os
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import jbtd3
from jbtd3 import logio

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import bench  # noqa: E402
import beta_ablation  # noqa: E402
import beta_step  # noqa: E402
import fig1_bias as bias_script  # noqa: E402

TINY = ["total_steps=2000", "eval_every=1000", "warmup_steps=300", "seeds=2"]


def test_bias_script_probes_at_the_end_of_training(tmp_path):
    out = tmp_path / "fig1"
    # probe-every 5 > the 2 chunks: the probe after the last chunk still runs
    assert bias_script.main(["--envs", "point", *TINY, "--probe-every", "5", "--pairs", "16",
                             "--horizon", "10", "--out", str(out)]) == 0
    rec = json.loads((out / "point" / "results.json").read_text())
    assert rec["probe_steps"] == [2000]
    for s in rec["settings"].values():
        assert np.array(s["true_return"]).shape == (2, 1)
        assert np.isfinite(s["q_mean"]).all() and np.isfinite(s["true_return"]).all()
    rows = [x for x in (out / "summary.md").read_text().splitlines() if x.startswith("| point")]
    assert len(rows) == 3
    assert (out / "fig1.png").stat().st_size > 0


def test_beta_ablation_two_envs_one_table(tmp_path):
    out = tmp_path / "fig4"
    assert beta_ablation.main(["--envs", "point,pendulum", *TINY, "--out", str(out)]) == 0
    text = (out / "summary.md").read_text()
    for env in ("point", "pendulum"):
        assert sum(x.startswith(f"| {env} |") for x in text.splitlines()) == 6
        rec = json.loads((out / env / "results.json").read_text())
        learned = np.array(rec["settings"]["learned"]["beta"])
        fixed = np.array(rec["settings"]["beta=0.25"]["beta"])
        assert np.all(fixed == 0.25)  # fixed settings stay put in the same program
        assert learned.shape == fixed.shape
    assert (out / "fig4.png").is_file()


def test_figure_scripts_run_bdqn_settings_on_a_discrete_env(tmp_path):
    """Fig. 1 and Fig. 4 on cartpole: the members run bdqn's path (two Q nets),
    named by the discrete settings; the bias probe restores gymnax states."""
    small = ["total_steps=1500", "eval_every=750", "warmup_steps=300", "seeds=2",
             "eval_episodes=2", "buffer_size=2000", "hidden=16,16"]
    out = tmp_path / "fig1"
    assert bias_script.main(["--envs", "cartpole", *small, "--probe-every", "1", "--pairs", "32",
                             "--horizon", "50", "--out", str(out)]) == 0
    rec = json.loads((out / "cartpole" / "results.json").read_text())
    baselines = [n for _, group in bias_script.DISCRETE_BASELINES for n, _, _ in group]
    assert list(rec["settings"]) == baselines + [n for n, _, _ in bias_script.DISCRETE_SETTINGS]
    assert [s["algo"] for s in rec["settings"].values()] == ["dqn", "ddqn"] + ["bdqn"] * 3
    assert rec["programs"] == 3 and rec["members"] == 10
    one_net = rec["settings"][baselines[0]]
    assert one_net["q_mean"] == one_net["q_min"]  # one net: its mean is its min
    assert rec["probe_steps"] == [750, 1500]
    for s in rec["settings"].values():
        true = np.array(s["true_return"])
        # cartpole pays 1 per step: a discounted return of 1 to 50 steps
        assert np.all((true >= 1.0) & (true <= (1 - 0.99**50) / 0.01 + 1e-4))
    out4 = tmp_path / "fig4"
    assert beta_ablation.main(["--envs", "cartpole", *small, "--out", str(out4)]) == 0
    rec = json.loads((out4 / "cartpole" / "results.json").read_text())
    assert list(rec["settings"])[0] == "beta=0 (CDQN target)"
    assert np.array(rec["settings"]["beta=0.25"]["beta"]).max() == 0.25


def test_beta_step_script(tmp_path):
    out = tmp_path / "bs"
    assert beta_step.main(["--envs", "point", *TINY, "--out", str(out)]) == 0
    rec = json.loads((out / "point" / "results.json").read_text())
    assert set(rec["settings"]) == {"literal step", "normalized step"}
    assert (out / "beta_step.png").is_file()
    lit, nor = (rec["settings"][k] for k in ("literal step", "normalized step"))
    hand = np.mean([(a > b) + 0.5 * (a == b) for a in nor["per_seed_final"]
                    for b in lit["per_seed_final"]])
    p = rec["normalized_over_literal"]["final"]
    assert p["value"] == pytest.approx(hand) and p["low"] <= p["value"] <= p["high"]
    text = (out / "summary.md").read_text()
    assert f"point: P(normalized > literal step), final / max returns: {p['value']:.2f} [" in text
    assert f"{lit['final_mean']:.1f} +- {lit['final_std']:.1f} |" in text


@pytest.mark.parametrize("script, fig, extra", [
    (beta_step, "beta_step.png", []),
    (beta_ablation, "fig4.png", []),
    (bias_script, "fig1.png", ["--probe-every", "1", "--pairs", "8", "--horizon", "5"])])
def test_aggregate_only_rebuilds_the_summary_from_results(tmp_path, capsys, script, fig, extra):
    """--aggregate-only: the summary and figure of two envs' results.json, as the
    run wrote them, with nothing run; key=value overrides, or another script's
    results, are one line and exit 2 with nothing written."""
    out = tmp_path / "o"
    assert script.main(["--envs", "point,pendulum", *TINY, *extra, "--out", str(out)]) == 0
    text = (out / "summary.md").read_text()
    (out / "summary.md").unlink()
    (out / fig).unlink()
    capsys.readouterr()
    assert script.main(["--aggregate-only", "--out", str(out)]) == 0
    rebuilt = (out / "summary.md").read_text()
    assert capsys.readouterr().out.strip() == rebuilt.strip() and (out / fig).is_file()
    head = rebuilt.splitlines()[0]  # (all envs, by folder name: pendulum first)
    assert head.index("pendulum: ") < head.index("point: ")
    assert sorted(rebuilt.splitlines()[1:]) == sorted(text.splitlines()[1:])
    assert script.main(["--aggregate-only", "--envs", "point,pendulum", "--out", str(out)]) == 0
    assert (out / "summary.md").read_text() == text  # --envs: in that order, as run
    with pytest.raises(SystemExit) as e:
        script.main(["--aggregate-only", "--out", str(out), "seeds=3"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and err.endswith("error: --aggregate-only runs nothing: drop "
                                              "'seeds=3'") and len(err.splitlines()) == 1, err
    other = beta_ablation if script is not beta_ablation else beta_step
    assert other.main(["--aggregate-only", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"were not made by {other.__name__}.py" in err and len(err.splitlines()) == 1, err
    assert (out / "summary.md").read_text() == text
    with pytest.raises(SystemExit) as e:
        script.main(["--aggregate-only", "--out", str(tmp_path / "none")])
    assert e.value.code == 2 and "no <env>/results.json in" in capsys.readouterr().err


def test_aggregate_only_reads_diverged_seeds_and_refuses_what_it_cannot_use(tmp_path, capsys):
    """A diverged seed's nulls read back as NaN (the summary says nan, the seed ranks
    lowest); script options, --force, a name that is no env, two folders of one env
    and a record lacking its table's keys are one line each, exit 2, and leave
    summary.md as it was; a figure that cannot be drawn leaves it too."""
    out = tmp_path / "o"
    assert beta_step.main(["--envs", "point", *TINY, "--out", str(out)]) == 0
    f = out / "point" / "results.json"
    rec = json.loads(f.read_text())
    lit = rec["settings"]["literal step"]
    lit["eval"][0][-1] = None
    lit["per_seed_final"][0] = lit["table1_mean"] = None
    f.write_text(json.dumps(rec))
    capsys.readouterr()
    assert beta_step.main(["--aggregate-only", "--out", str(out)]) == 0
    text = (out / "summary.md").read_text()
    assert "| point | literal step |" in text and " nan +- " in text
    assert capsys.readouterr().err == ""

    def refused(argv, msg, code=2):
        try:
            got = beta_step.main(["--aggregate-only", "--out", str(out), *argv])
        except SystemExit as e:
            got = e.code
        err = capsys.readouterr().err.strip()
        assert got == code and msg in err and len(err.splitlines()) == 1, err
        assert (out / "summary.md").read_text() == text

    refused(["--force"], "--aggregate-only runs nothing: drop '--force'")
    refused(["--envs", "../o/point"], "--envs: '../o/point' is not an env's name")
    refused(["--envs", "point,point"], "--envs: 'point' given twice")
    (out / "copy").mkdir()
    (out / "copy" / "results.json").write_text(f.read_text())
    refused([], "both hold point's results")
    (out / "copy" / "results.json").unlink()
    (out / "beta_step.png").unlink()
    (out / "beta_step.png").mkdir()  # the figure cannot be written
    refused([], "cannot write into")
    assert not list(out.glob(".*part*"))
    (out / "beta_step.png").rmdir()
    del rec["settings"]["normalized step"]["at_bounds"]
    f.write_text(json.dumps(rec))
    refused([], "lack what beta_step.py's summary reads")
    f.write_text(json.dumps({**rec, "settings": "x"}))
    refused([], "not a figure script's results (no settings of its own)")
    with pytest.raises(SystemExit) as e:
        bias_script.main(["--aggregate-only", "--out", str(out), "--pairs", "3"])
    assert e.value.code == 2 and "drop '--pairs'" in capsys.readouterr().err


def test_improvement_of_one_setting_over_another_by_hand():
    a = {"per_seed_final": [3.0, 1.0], "per_seed_max": [5.0, 5.0]}
    b = {"per_seed_final": [2.0, 2.0], "per_seed_max": [5.0, 4.0]}
    p = beta_step.improvement(a, b)
    assert p["final"]["value"] == pytest.approx(0.5)  # (1 + 1 + 0 + 0) / 4
    assert p["max"]["value"] == pytest.approx(0.75)   # (0.5 + 1 + 0.5 + 1) / 4
    a["per_seed_final"] = [float("nan"), None]  # diverged seeds rank below every finite one
    assert beta_step.improvement(a, b)["final"]["value"] == 0.0
    assert beta_step.improvement(b, a)["final"]["value"] == 1.0


def test_at_bounds_counts_from_the_first_update():
    beta = np.array([[0.5, 0.5, 0.0, 0.0, 0.3],    # from index 2: 2 of 3 at a bound
                     [0.5, 1.0, 0.7, 0.2, 1.0]])   # from index 1: 2 of 4
    assert beta_step.at_bounds(beta) == pytest.approx(4 / 7)
    assert beta_step.at_bounds(np.full((2, 3), 0.5)) == 0.0


@pytest.mark.parametrize("args, msg", [
    (["algo=td3"], "algo: set by this script's settings"),
    (["beta=0.3", "beta_lr=0"], "beta, beta_lr: set by this script's settings"),
    (["total_steps=-1"], "total_steps=-1"),
    (["devices=999"], "devices=999: must be between 1 and "),
    (["out=elsewhere"], "out: keys of jbtd3.run's run folders, which this script does not"),
    (["time_limit=60", "wandb=true"], "time_limit, wandb: keys of jbtd3.run's run folders"),
    (["env=pendulum"], "env= and --envs: give the envs once, in --envs"),
])
def test_scripts_refuse_bad_input_in_one_line(tmp_path, capsys, args, msg):
    with pytest.raises(SystemExit) as e:
        beta_ablation.main(["--envs", "point", *args, "--out", str(tmp_path / "x")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1


def test_scripts_never_write_into_a_non_empty_folder(tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "results.json").write_text("{}")
    with pytest.raises(SystemExit) as e:
        bias_script.main(["--envs", "point", *TINY, "--out", str(out)])
    assert e.value.code == 2 and "--force" in capsys.readouterr().err
    assert (out / "results.json").read_text() == "{}"
    afile = tmp_path / "afile"  # a file as --out: refused before training, even with --force
    afile.write_text("x")
    for where, needle in ((afile, "is a file, not a folder"),
                          (afile / "sub", "cannot make or write the folder")):
        with pytest.raises(SystemExit) as e:
            bias_script.main(["--envs", "point", *TINY, "--out", str(where), "--force"])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and needle in err and len(err.splitlines()) == 1, err
    assert afile.read_text() == "x"


def test_bench_keeps_its_output_format(tmp_path):
    """experiments/gpu/stage1.sh reads bench's JSON and Markdown."""
    out = tmp_path / "bench.json"
    assert bench.main(["env=point", "warmup_steps=300", "eval_every=500", "--seeds", "2",
                       "--chunks", "2", "--hlo", "--init-o0", "--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert set(rec) == {"device", "jax", "command", "xla_flags", "package", "config", "rows"}
    assert rec["package"] == os.path.dirname(os.path.abspath(jbtd3.__file__))
    (row,) = rec["rows"]
    assert row["seeds"] == 2 and row["finite"] and len(row["chunk_s"]) == 2
    assert rec["config"]["seeds"] == [2] and rec["config"]["env"] == "point"
    assert {"compile_s", "lower_s", "xla_compile_s", "env_steps_per_s_per_seed",
            "env_steps_per_s_total", "updates_per_s_total", "us_per_update_step",
            "est_1M_steps_s"} <= set(row)
    assert row["lower_s"] + row["xla_compile_s"] <= row["compile_s"]
    # the chunk and its evaluation starts compile side by side (parallel.Chunk)
    assert 0 < row["starts_xla_s"] <= row["xla_compile_s"]
    assert 0 < row["run_xla_s"] <= row["xla_compile_s"]
    init_parts = row["init_lower_s"] + row["init_xla_s"] + row["init_run_s"]
    assert 0 < init_parts <= row["init_s"] <= row["compile_s"]
    # --init-o0: the unoptimized init's XLA and run times and its distance (the same
    # program: within float rounding)
    assert row["init_o0_xla_s"] > 0 and row["init_o0_run_s"] > 0
    assert 0 <= row["init_o0_max_abs_diff"] < 1e-3
    # --hlo: the loop bodies are the computations with the most launch-sized ops
    top = row["hlo"]["top"]
    assert top and top[0]["ops"] >= top[-1]["ops"] > 0
    assert top[0]["ops"] == top[0]["fusion"] + top[0]["custom-call"] + top[0]["other"]
    md = (tmp_path / "bench.md").read_text().splitlines()
    assert md[2].startswith("| seeds | compile s |") and md[4].startswith("| 2 | ")


def test_bench_overlap_compiles_the_chunk_beside_the_init(tmp_path):
    out = tmp_path / "bench.json"
    assert bench.main(["env=point", "warmup_steps=300", "eval_every=500", "--seeds", "1",
                       "--chunks", "1", "--overlap", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["overlap"] and row["finite"] and row["xla_compile_s"] > 0


HLO = "\n".join([
    "HloModule m",
    "",
    "%body.1 (p: f32[2]) -> f32[2] {",
    "  %p = f32[2] parameter(0)",
    '  %loop_add_fusion.3 = f32[2] fusion(%p), kind=kLoop, calls=%f, '
    'metadata={op_name="jit(chunk)/adam/add"}',
    '  %custom-call.7 = f32[2] custom-call(%p), custom_call_target="__cublas$gemm", '
    'metadata={op_name="jit(chunk)/transpose(jvp(critic))/dot_general"}',
    "  ROOT %t = f32[2] tuple(%loop_add_fusion.3)",
    "}",
    "",
    "ENTRY %main.9 (a: f32[2]) -> f32[2] {",
    "  %a = f32[2] parameter(0)",
    "  %while.2 = f32[2] while(%a), condition=%c, body=%body.1",
    '  ROOT %gather_fusion.5 = f32[2] fusion(%while.2), kind=kLoop, '
    'metadata={op_name="jit(chunk)/sample/gather"}',
    "}",
])


def test_kernels_split_joins_gpu_events_to_hlo_instructions():
    """A hand-made HLO module and GPU-style trace: kernels named with '_' for the
    instruction's last '.', or by args.hlo_op; host events and the while's own
    event are not counted."""
    import kernels

    table = kernels.parse_hlo(HLO)
    assert table["loop_add_fusion.3"][:2] == ("body.1", "fusion")
    assert table["gather_fusion.5"][0] == "main.9"
    trace = {"traceEvents": [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
        {"ph": "M", "name": "process_name", "pid": 2, "args": {"name": "/device:GPU:0"}},
        {"ph": "X", "pid": 1, "name": "loop_add_fusion_3", "dur": 100.0},  # host: ignored
        {"ph": "X", "pid": 2, "name": "loop_add_fusion_3", "dur": 2.0},
        {"ph": "X", "pid": 2, "name": "loop_add_fusion_3", "dur": 3.0},
        {"ph": "X", "pid": 2, "name": "sm90_xmma_gemm", "dur": 7.0,
         "args": {"hlo_op": "custom-call.7"}},
        {"ph": "X", "pid": 2, "name": "gather_fusion_5", "dur": 11.0},
        {"ph": "X", "pid": 2, "name": "while_2", "dur": 50.0},  # container: not counted
    ]}
    unknown = {"ph": "X", "pid": 2, "name": "cutlass_kernel", "dur": 4.0}
    assert kernels.split(kernels.device_events({"traceEvents": trace["traceEvents"] + [unknown]}),
                         table)["unmatched_top"] == {"cutlass_kernel": [4.0, 1]}
    res = kernels.split(kernels.device_events(trace), table)
    assert res["computations"] == {"body.1": [12.0, 3], "main.9": [11.0, 1]}
    assert res["buckets"] == {"optimizer + Polyak (add/mul/div/sqrt)": [5.0, 2],
                              "matmul": [7.0, 1], "replay gather": [11.0, 1]}
    assert res["unmatched_us"] == 0.0


def test_bench_dump_feeds_the_kernel_split(tmp_path):
    import kernels

    d = tmp_path / "dump"
    assert bench.main(["env=point", "warmup_steps=300", "eval_every=500", "--seeds", "1",
                       "--chunks", "1", "--dump", str(d)]) == 0
    assert (d / "chunk_s1.hlo.txt.gz").is_file()
    out = tmp_path / "k.md"
    assert kernels.main([str(d), "--out", str(out)]) == 0
    res = json.loads(out.with_suffix(".json").read_text())
    assert res["events"] > 0
    total = sum(v[0] for v in res["computations"].values())
    assert total > 0 and abs(sum(v[0] for v in res["buckets"].values()) - total) < 1e-6 * total
    assert kernels.main([str(tmp_path)]) == 2  # no dump there: one-line error


@pytest.mark.parametrize("args,msg", [
    (["--envs", "pendulm"], "env='pendulm': unknown"),
    (["--algos", "btd4"], "algo='btd4': unknown"),
    (["--bogus"], "'--bogus': expected key=value"),
    (["--together", "xyz"], "unknown algorithm 'xyz'"),
    (["seeds=0"], "seeds=0: must be positive"),
    (["out=elsewhere"], "out= is set by table1.py"),
    (["--algos", "btd3,td3", "beta_pairs=greedy"], "beta_pairs=greedy with a fixed beta "
                                                   "(algo=td3, beta_lr=0)"),
    (["--algos", "btd3,ddpg", "--together", "btd3,ddpg"], "btd3 and ddpg cannot share one "
                                                          "program"),
    (["--algos", "btd3,td3,btd3"], "--algos: 'btd3' given twice"),
    (["--envs", "pendulum,pendulum"], "--envs: 'pendulum' given twice"),
    (["devices=999"], "devices=999: must be between 1 and "),
])
def test_table1_refuses_bad_input_before_any_cell(tmp_path, capsys, args, msg):
    import table1

    assert table1.main(["--envs", "pendulum", "--algos", "btd3", "--out",
                        str(tmp_path / "t"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0], err
    assert not (tmp_path / "t").exists()


def test_table1_out_a_file_and_a_damaged_summary_are_one_line(tmp_path, capsys):
    import table1

    afile = tmp_path / "afile"
    afile.write_text("x")
    assert table1.main(["--envs", "point", "--algos", "btd3", "--out", str(afile)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a folder that can be made" in err[0], err
    assert afile.read_text() == "x"
    cell = tmp_path / "t" / "point-btd3"
    cell.mkdir(parents=True)
    (cell / "summary.json").write_text("{")
    assert table1.main(["--envs", "point", "--algos", "btd3", "--out", str(tmp_path / "t"),
                        "--aggregate-only"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "summary.json: unreadable" in err[0], err
    assert not (tmp_path / "t" / "table1.md").exists()
    (cell / "summary.json").write_text('{"a": 1}')  # readable, but not a run's summary
    assert table1.main(["--envs", "point", "--algos", "btd3", "--out", str(tmp_path / "t"),
                        "--aggregate-only"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "summary.json: not a run's summary" in err[0], err
    assert not (tmp_path / "t" / "table1.md").exists()


def test_table1_refuses_a_cell_whose_settings_cannot_be_read_back(tmp_path, capsys,
                                                                  monkeypatch):
    """A finished cell without a readable config.json (deleted, emptied), or a file
    where its folder belongs, is refused before any cell runs: its results may be of
    other settings than those asked for, so never a table of them with exit 0."""
    import table1

    def trains(*a, **k):
        raise AssertionError("ran a cell")

    monkeypatch.setattr(table1, "run_cell", trains)
    out = tmp_path / "t"
    args = ["--envs", "point", "--algos", "btd3", "--out", str(out), "seeds=2"]
    cell = out / "point-btd3"
    for config in (None, ""):
        cell.mkdir(parents=True, exist_ok=True)
        (cell / "summary.json").write_text('{"complete": true}')
        if config is not None:
            (cell / "config.json").write_text(config)
        assert table1.main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "point-btd3 was run with settings that cannot be read back " \
            "(no readable config.json)" in err[0], err
    shutil.rmtree(cell)
    cell.write_text("x")
    assert table1.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "(a file where its run folder belongs)" in err[0], err
    assert cell.read_text() == "x" and not (out / "table1.md").exists()
    cell.unlink()
    cell.mkdir()  # an empty folder: not started, so nothing to refuse
    assert table1.differences(cell, "point", "btd3", ["seeds=2"]) == ""


def _read_only(folder, *args):
    raise PermissionError(13, "Permission denied", str(folder))


def test_an_out_that_cannot_be_written_fails_before_any_training(tmp_path, capsys,
                                                                  monkeypatch):
    """A read-only --out (simulated: root writes anywhere) is one line, exit 2, and
    no run: the figure scripts, table1.py and bench.py check before they train."""
    import table1

    def trains(*a, **k):
        raise AssertionError("trained before the check")

    monkeypatch.setattr(logio, "check_writable", _read_only)
    monkeypatch.setattr(table1, "run_cell", trains)
    monkeypatch.setattr(bench, "bench_one", trains)
    out = tmp_path / "ro"
    with pytest.raises(SystemExit) as e:
        beta_step.main(["--envs", "point", *TINY, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "Permission denied" in err[0], err
    assert table1.main(["--envs", "point", "--algos", "btd3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"table1.py: error: --out {str(out)!r}: not a folder that can be made or "
                   "written (Permission denied)"]
    assert bench.main(["env=point", "--out", str(tmp_path / "b.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write there (Permission denied)" in err[0], err
    taken = tmp_path / "taken.json"  # an earlier result: kept unless --force
    taken.write_text("{}")
    assert bench.main(["env=point", "--out", str(taken)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"bench.py: error: --out {str(taken)!r} exists (use --force to replace it)"]
    assert taken.read_text() == "{}"


def test_table1_resumes_a_stopped_cell_with_the_resume_keys(tmp_path, capsys):
    import table1

    args = ["--envs", "point", "--algos", "btd3", "--out", str(tmp_path / "t"), "seeds=2",
            "total_steps=4000", "eval_every=1000", "warmup_steps=500", "progress=off",
            "time_limit=0.001"]
    assert table1.main(args) == 0
    assert not logio.read_summary(tmp_path / "t" / "point-btd3")["complete"]
    assert table1.main(args) == 0  # resumed, and stopped again by the same time_limit
    out = capsys.readouterr().out
    assert "resume=" in out and "time_limit=0.001" in out.split("resume=")[1].splitlines()[0]
    assert not logio.read_summary(tmp_path / "t" / "point-btd3")["complete"]
    # other learning keys: refused, the stopped cell left as it is
    assert table1.main([*args, "eval_episodes=3"]) == 2
    assert "eval_episodes=10 (asked: 3)" in capsys.readouterr().err
    assert table1.main(["--aggregate-only", *args[:-6]]) == 0  # the cell is there
    assert table1.main(["--aggregate-only", "--out", str(tmp_path / "none")]) == 2
    assert "no cells" in capsys.readouterr().err
    assert table1.main(["--aggregate-only", *args[:-6], "bogus=1"]) == 2  # a typo: refused
    assert "bogus" in capsys.readouterr().err


def test_table1_shows_a_cell_stopped_before_its_first_evaluation(tmp_path, capsys):
    """A cell whose run stopped before any evaluation finished has a folder, an empty
    metrics.jsonl and no summary: the table says so, the figures leave it out."""
    import table1

    cell = tmp_path / "t" / "point-btd3"
    cell.mkdir(parents=True)
    (cell / "metrics.jsonl").write_text("")
    assert table1.main(["--envs", "point", "--algos", "btd3,td3", "--out",
                        str(tmp_path / "t"), "--aggregate-only"]) == 0
    io = capsys.readouterr()
    assert "| point | no evaluation yet | not run |" in io.out
    assert "the figures leave out" in io.err and "metrics.jsonl has no rows" in io.err
    assert not (tmp_path / "t" / "fig3.png").exists()


@pytest.mark.parametrize("args, msg", [
    (["--chunks", "0"], "--chunks: '0': expected a positive count"),
    (["--seeds", "x"], "expected positive counts"),
    (["--out", "results"], "expected a .json file in an existing folder"),
    (["--nope"], "expected key=value"),
])
def test_bench_refuses_bad_input_in_one_line(tmp_path, capsys, args, msg):
    try:
        code = bench.main(["env=point", *args])
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0], err


def test_physics_check_refuses_what_it_cannot_check_in_one_line(tmp_path, capsys):
    import physics_check

    from jbtd3 import resolve

    toy = tmp_path / "toy"
    toy.mkdir()
    logio.write_config(toy, resolve({"env": "point"}))
    group = tmp_path / "group"
    (group / "btd3").mkdir(parents=True)
    for f in (group, group / "btd3"):
        logio.write_config(f, resolve({"env": "hopper"}), group=["btd3"])
    for folder, msg in ((tmp_path / "nope", "not a run folder"), (toy, "Brax envs only"),
                        (group, "holds a group run (btd3): name one of")):
        assert physics_check.main([str(folder)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


@pytest.mark.slow
def test_physics_check_of_a_group_runs_algorithm(tmp_path, capsys):
    """physics_check reads an algorithm's actors from its group's checkpoint."""
    import physics_check
    from helpers import fake_group_run

    from jbtd3 import envs, resolve

    over = {"env": "hopper", "seeds": 2, "arch": "tiny", "buffer_size": 5000,
            "warmup_steps": 1000, "episode_length": 20}
    cfgs = {a: resolve({**over, "algo": a}) for a in ("btd3", "td3")}
    fake_group_run(tmp_path / "g", cfgs, envs.make_env("hopper", "fast"))
    out = tmp_path / "check.json"
    assert physics_check.main([str(tmp_path / "g" / "td3"), "--batch", "4", "--steps", "5",
                               "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert len(res["returns_fast"]) == len(res["returns_accurate"]) == 2
    assert np.all(np.isfinite(res["returns_fast"] + res["returns_accurate"]))
    assert res["faults_fast"] == res["faults_accurate"] == [0, 0]
    assert res["random_fast"]["all_finite"] and res["random_accurate"]["all_finite"]
    assert res["complete"] is True
    said = [ln.split(":")[1].strip() for ln in capsys.readouterr().out.splitlines()
            if ln.startswith("physics_check.py: ")]
    assert said == ["returns_fast", "returns_accurate", "random_fast", "random_accurate"]


@pytest.mark.slow
def test_physics_check_cut_short_keeps_the_parts_it_measured(tmp_path, monkeypatch):
    """A check stopped during its random rollouts (a time limit's kill, here an
    exception from the second rollout) has already written both solvers' returns of
    the policies and the first rollout to --out, marked incomplete."""
    import physics_check
    from helpers import fake_group_run

    from jbtd3 import envs, resolve

    over = {"env": "hopper", "seeds": 2, "arch": "tiny", "buffer_size": 5000,
            "warmup_steps": 1000, "episode_length": 20}
    cfgs = {a: resolve({**over, "algo": a}) for a in ("btd3", "td3")}
    fake_group_run(tmp_path / "g", cfgs, envs.make_env("hopper", "fast"))
    rollout, calls = physics_check.random_rollout_finite, []

    def cut(*a):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # (a stand-in for `timeout`'s SIGTERM, which ends it here)
        return rollout(*a)

    monkeypatch.setattr(physics_check, "random_rollout_finite", cut)
    out = tmp_path / "check.json"
    with pytest.raises(KeyboardInterrupt):
        physics_check.main([str(tmp_path / "g" / "btd3"), "--batch", "4", "--steps", "5",
                            "--out", str(out)])
    res = json.loads(out.read_text())
    assert res["complete"] is False and "random_accurate" not in res
    assert len(res["returns_fast"]) == len(res["returns_accurate"]) == 2
    assert res["random_fast"]["batch"] == 4 and np.isfinite(res["mean_abs_diff"])
    assert not list(tmp_path.glob("*.tmp"))


def test_random_rollout_counts_the_envs_that_blow_up():
    """An env whose state doubles per step where its reset drew a positive value:
    those envs pass the bound 1e3 within 20 steps (2**10 > 1e3) and stay finite, so
    without a bound none counts; the others stay at 0. A reward beyond the bound
    counts as well, as in training (`envs.sound`)."""
    import jax
    import jax.numpy as jnp
    import physics_check

    from jbtd3 import envs

    def reset(key):
        s = jnp.where(jax.random.uniform(key) < 0.5, 1.0, 0.0) * jnp.ones(2)
        return s, s

    def step(s, a):
        s = 2.0 * s
        return s, s, jnp.float32(0), jnp.float32(0)

    env = envs.Env("double", 2, 1, reset, step)
    keys = jax.random.split(jax.random.PRNGKey(7), 64)
    expect = int(sum(jax.random.uniform(k) < 0.5 for k in keys))
    res = physics_check.random_rollout_finite(env, 64, 20, jax.random.PRNGKey(7), 1e3)
    assert res["envs_blown_up"] == expect and 0 < expect < 64 and res["all_finite"]
    assert res["fault_bound"] == 1e3 and res["mean_reward"] == 0.0
    res = physics_check.random_rollout_finite(env, 64, 20, jax.random.PRNGKey(7), 0.0)
    assert res["envs_blown_up"] == 0 and res["all_finite"]

    def step_paid(s, a):  # the same growth in the reward only: the obs stay at 0
        s = 2.0 * s
        return s, jnp.zeros(2), s[0], jnp.float32(0)

    paid = envs.Env("double_reward", 2, 1, reset, step_paid)
    res = physics_check.random_rollout_finite(paid, 64, 20, jax.random.PRNGKey(7), 1e3)
    assert res["envs_blown_up"] == expect and res["all_finite"]


def test_solver_probe_refuses_bad_input_in_one_line(capsys):
    """Each refusal names the argument that is wrong."""
    import solver_probe

    s = ["hopper", "--solver"]
    for args, msg in ((["point", "--solver", "1/4"], "'point': needs a Brax env"),
                      (s + ["1-4"], "--solver '1-4': expected ITERATIONS/LS_ITERATIONS"),
                      (s + ["0/4"], "--solver '0/4'"),
                      (s + ["99999999999999999999/1"], "(1 to 9999 each)"),
                      (s + ["1/4", "--batch", "0"], "--batch and --steps: expected positive"),
                      (s + ["1/4", "--steps", "-1"], "--batch and --steps"),
                      (s + ["1/4", "--fault-bound", "-1"], "--fault-bound -1: expected"),
                      (s + ["1/4", "--fault-bound", "nan"], "--fault-bound nan: expected")):
        assert solver_probe.main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("solver_probe.py: error: ") \
            and msg in err[0], (args, err)


def test_figure_scripts_and_table1_take_your_own_env(tmp_path, capsys):
    """env=path/to/file.py:factory in --envs: each script writes under --out, in a
    folder named after the env (envs.short_name), never beside the user's file; a
    discrete own env gets the bdqn settings; two specs of one folder name, or one
    spec twice, are refused in one line."""
    import table1

    from jbtd3 import envs, grid

    user = tmp_path / "user"
    user.mkdir()
    (user / "mine.py").write_text("from jbtd3 import envs\n\ndef point():\n"
                                  "    return envs.point_env()\n\ndef cart():\n"
                                  "    return envs.gymnax_env('cartpole')\n")
    spec = f"{user / 'mine.py'}:point"
    out = tmp_path / "bs"
    assert beta_step.main(["--envs", spec, *TINY, "arch=tiny", "episode_length=50",
                           "--out", str(out)]) == 0
    rec = json.loads((out / "mine.point" / "results.json").read_text())
    assert rec["env"] == spec and set(rec["settings"]) == {"literal step", "normalized step"}
    assert [p.name for p in user.iterdir() if p.name != "__pycache__"] == ["mine.py"]
    assert grid.family(f"{user / 'mine.py'}:cart") == {"algo": "bdqn"}
    assert grid.family(spec) == {}
    t = tmp_path / "t1"
    assert table1.plan(t, spec, ["btd3", "td3", "sac"], ["btd3", "td3"]) == [
        ("mine.point-btd3+td3", "btd3,td3"), ("mine.point-sac", "sac")]
    assert table1.cell_folder(t, spec, "sac") == t / "mine.point-sac"
    (t / "mine.point-btd3+td3" / "btd3").mkdir(parents=True)
    assert table1.groups(t, spec) == {"mine.point-btd3+td3": ["btd3", "td3"]}
    assert table1.cell_folder(t, spec, "btd3") == t / "mine.point-btd3+td3" / "btd3"
    # an own env named like a built-in one and a dash: its group is not the built-in's
    (t / "point-2d.line-btd3+td3" / "td3").mkdir(parents=True)
    (t / "point-btd3+td3" / "btd3").mkdir(parents=True)
    assert table1.groups(t, "point") == {"point-btd3+td3": ["btd3", "td3"]}
    assert table1.groups(t, "point-2d.py:line") == {"point-2d.line-btd3+td3": ["btd3", "td3"]}
    assert table1.cell_folder(t, "point", "td3") == t / "point-td3"
    with pytest.raises(ValueError, match=r"^'a:f' given twice$"):
        envs.distinct_short_names(["a:f", "b:f", "a:f"])
    clash = f"'{spec}' and 'mine:point' would share the results folder 'mine.point'"
    both = ["--envs", f"{spec},mine:point", "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit) as e:
        beta_step.main(both)
    assert e.value.code == 2
    assert table1.main([*both, "--algos", "btd3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(f"error: --envs: {clash}" in x for x in err), err
    with pytest.raises(SystemExit):  # a folder where the script's summary.md goes
        beta_step.main(["--envs", "summary.py:md", "--out", str(tmp_path / "x")])
    assert capsys.readouterr().err.strip().endswith(
        "--envs: 'summary.py:md': its results folder 'summary.md' could take the name of a "
        "file the script writes; rename the factory")
    assert not (tmp_path / "x").exists()
    # --aggregate-only reads the folders: the own env is not imported (no such file here)
    assert table1.main(["--envs", "elsewhere/mine.py:point", "--algos", "btd3",
                        "--aggregate-only", "--out", str(t)]) == 0
    assert "| elsewhere/mine.py:point | no evaluation yet |" in (t / "table1.md").read_text()
    assert table1.main(["--envs", "mine:point", "--algos", "btd4", "--aggregate-only",
                        "--out", str(t)]) == 2
    assert "algo='btd4': unknown" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_table1_names_a_cell_it_cannot_resume(tmp_path, capsys, monkeypatch):
    """A cell killed (-9, out of memory) while it compiled left only config.json (a
    group: one in each folder), which a run compiling now in another process holds
    too: one line naming the folder to remove, nothing removed (before: jbtd3.run's
    "already exists" and a failed cell, with no hint). A stopped run without a
    checkpoint to resume from (killed later, or its checkpoint removed) likewise."""
    import table1

    ran = []
    monkeypatch.setattr(table1, "call", lambda cmd: ran.append(cmd) or 0)
    group = tmp_path / "point-btd3+td3"
    for f in (group, group / "btd3", group / "td3"):
        f.mkdir(parents=True, exist_ok=True)
        (f / "config.json").write_text("{}")
    assert table1.run_cell(group, "point", "btd3,td3", ["seeds=2"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"table1.py: error: {group} holds only the config of a run that left no "
                   "results (killed while it compiled, or still compiling elsewhere): once "
                   "no run uses it, remove that folder to rerun the cell"]
    assert (group / "td3" / "config.json").is_file()
    cell = tmp_path / "point-btd3"
    cell.mkdir()
    (cell / "config.json").write_text("{}")
    (cell / "metrics.jsonl").write_text('{"step": 1000}\n')
    assert table1.run_cell(cell, "point", "btd3", ["seeds=2"]) == 1 and not ran
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"table1.py: error: {cell} holds a stopped run without a checkpoint to "
                   "resume from (killed, or its checkpoint removed): remove that folder to "
                   "rerun the cell"]
    assert (cell / "metrics.jsonl").read_text() == '{"step": 1000}\n'
    assert table1.run_cell(tmp_path / "point-td3", "point", "td3", ["seeds=2"]) == 0
    assert ran[0][-1] == f"out={tmp_path / 'point-td3'}"  # a new cell runs


CHILD = """
import signal, sys, time
from pathlib import Path
out = Path(sys.argv[1])
def stop(signum, frame):
    out.with_suffix(".got").open("a").write("INT\\n")
    if out.with_suffix(".got").read_text().count("INT") == 1:
        time.sleep(1.0)  # a chunk and a checkpoint: longer than subprocess.call's 0.25 s
        out.write_text("checkpoint")
        sys.exit(130)
signal.signal(signal.SIGINT, stop)
out.with_suffix(".ready").write_text("")
time.sleep(60)
"""


def test_table1_lets_its_cell_finish_a_ctrl_c(tmp_path):
    """A Ctrl-C at the terminal (SIGINT to the whole foreground group) reaches the
    cell's run once, and table1 waits while the run checkpoints, then says so in one
    line and exits 130; before, subprocess.call killed the run 0.25 s after the
    Ctrl-C and the parent printed a KeyboardInterrupt traceback."""
    import signal
    import subprocess
    import time

    child = tmp_path / "child.py"
    child.write_text(CHILD)
    mark = tmp_path / "cell.txt"
    parent = (f"import sys; sys.path.insert(0, {str(Path(table1_dir()))!r}); import table1; "
              f"sys.exit(table1.call([sys.executable, {str(child)!r}, {str(mark)!r}]))")
    p = subprocess.Popen([sys.executable, "-c", parent], start_new_session=True,
                         stderr=subprocess.PIPE, text=True)
    for _ in range(600):
        if mark.with_suffix(".ready").exists():
            break
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)  # as the terminal does: to the parent's whole group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err
    assert mark.read_text() == "checkpoint"  # the child finished its stop
    assert mark.with_suffix(".got").read_text() == "INT\n"  # once, from the parent


def table1_dir() -> Path:
    return Path(__file__).resolve().parents[1] / "experiments"


def test_tool_scripts_check_their_out_file_before_the_work(tmp_path, capsys):
    """physics_check, solver_probe and kernels refuse an --out they could not write
    (a missing folder, a folder, another suffix) or would replace (without --force)
    in one line before their minutes of work; physics_check a --batch of 0."""
    import kernels
    import physics_check
    import solver_probe

    kept = tmp_path / "kept.json"
    kept.write_text("{}")
    (tmp_path / "kept.md").write_text("mine")
    missing = str(tmp_path / "nodir" / "x.json")
    cases = [
        (physics_check, [str(tmp_path), "--out", missing], "expected a .json file in an "),
        (physics_check, [str(tmp_path), "--out", str(kept)], "exists (use --force to replace it)"),
        (physics_check, [str(tmp_path), "--batch", "0"], "--batch and --steps: expected positive"),
        (solver_probe, ["hopper", "--solver", "1/4", "--out", missing], "expected a .json file"),
        (solver_probe, ["hopper", "--solver", "1/4", "--out", str(kept)], "exists (use --force"),
        (kernels, [str(tmp_path), "--out", str(tmp_path / "no" / "k.md")], "expected a .md"),
        (kernels, [str(tmp_path), "--out", str(tmp_path)], "expected a .md file"),
        (kernels, [str(tmp_path), "--out", str(tmp_path / "kept.md")], "exists (use --force"),
        (kernels, [str(tmp_path / "kept.md")], "a file, not a folder"),
        (kernels, [str(tmp_path / "nothing")], "no such folder"),
    ]
    for script, args, msg in cases:
        assert script.main(args) == 2, (script, args)
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (args, err)
    assert kept.read_text() == "{}" and (tmp_path / "kept.md").read_text() == "mine"
    # a .json whose .md beside it exists (bench writes both)
    assert logio.out_file_problem(str(kept.with_name("new.json")), ".json") == ""
    assert logio.out_file_problem(str(tmp_path / "kept2.json"), ".json",
                                  beside=(".md",)) == ""
    (tmp_path / "b.md").write_text("")
    assert logio.out_file_problem(str(tmp_path / "b.json"), ".json", beside=(".md",)) == (
        f"--out {str(tmp_path / 'b.json')!r}: b.md beside it exists (use --force to replace it)")
    assert logio.out_file_problem(str(tmp_path / "b.json"), ".json", True, (".md",)) == ""


def test_rejax_peer_refuses_bad_input_in_one_line(tmp_path, capsys):
    """The peer timing script: bad counts, an --out it could not write, and rejax
    missing (as on this machine) are one line and exit 2, before any compile."""
    sys.path.insert(0, str(table1_dir() / "peers"))
    import rejax_td3

    cases = [(["--seeds", "x"], "--seeds 'x': expected positive counts"),
             (["--steps", "0"], "--steps '0': expected positive counts"),
             (["--seeds", "1,10", "--steps", "1,2,3"], "--steps needs one value or one per"),
             (["--out", str(tmp_path / "no" / "r.json")], "expected a .json file in an")]
    try:
        import rejax  # noqa: F401
    except ImportError:
        cases.append(([], "rejax: not installed (needs rejax==0.1.3"))
    for args, msg in cases:
        assert rejax_td3.main(args) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (args, err)


RESULTS = Path(__file__).resolve().parents[1] / "experiments" / "results"


def test_committed_result_links_resolve_to_run_folders():
    """Every symlink under experiments/results (the tables joined from several device
    calls' cells) points at a run folder that is there, inside the repository."""
    links = [p for p in RESULTS.rglob("*") if p.is_symlink()]
    assert links
    for p in links:
        target = p.resolve()
        assert target.is_dir() and RESULTS in target.parents, p
        assert (target / "summary.json").exists() or (target / "config.json").exists(), p


def test_committed_gpu_table1_rebuilds_from_its_cells(tmp_path):
    """experiments/results/gpu/table1 is what `--aggregate-only` makes of the cells it
    links (its CALL.md's command): rebuilt from the same cells elsewhere, table1.md is
    the committed one, byte for byte."""
    import table1

    done = RESULTS / "gpu" / "table1"
    for cell in done.iterdir():
        if cell.is_symlink():
            (tmp_path / cell.name).symlink_to(cell.resolve())
    envs = re.search(r"--envs (\S+) --aggregate-only", (done / "CALL.md").read_text()).group(1)
    assert set(envs.split(",")) == {c.name.split("-")[0] for c in tmp_path.iterdir()}
    assert table1.main(["--envs", envs, "--aggregate-only", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "table1.md").read_text() == (done / "table1.md").read_text()


def test_readme_table1_summary_is_the_committed_cells():
    """The README's "Table 1 on MJX so far" table states each committed cell's paper
    statistic (table1.headline of experiments/results/gpu/table1/table1.json, to one
    decimal) and "not run" for each cell that is not there."""
    import table1

    readme = (RESULTS.parents[1] / "README.md").read_text()
    part = readme.split("### Table 1 on MJX so far (GPU)\n", 1)[1].split("\n### ", 1)[0]
    rows = [line.split("|")[1:-1] for line in part.splitlines() if line.startswith("| ")]
    algos = [a.strip().lower() for a in rows[0][1:]]
    cells = json.loads((RESULTS / "gpu" / "table1" / "table1.json").read_text())
    envs = {c.split("-")[0] for c in cells if "-" in c}
    seen = set()
    for row in rows[1:]:
        env = row[0].split()[0]
        seen.add(env)
        for algo, text in zip(algos, row[1:]):
            cell = cells.get(f"{env}-{algo}")
            if cell is None:
                assert text.strip() == "not run", (env, algo, text)
                continue
            mean, std = table1.headline(cell)
            got = re.search(r"(-?[\d.]+) \+- ([\d.]+)", text).groups()
            assert got == (f"{mean:.1f}", f"{std:.1f}"), (env, algo, text)
    assert seen == envs


def test_probe_scripts_refuse_bad_input_in_one_line(capsys):
    """obs_range.py and blowup_probe.py: an unknown env or a non-positive count is one
    line, exit 2, before any rollout."""
    import blowup_probe
    import obs_range

    for main, args in ((obs_range.main, ["--envs", "nonexist"]),
                       (obs_range.main, ["--envs", ","]),
                       (obs_range.main, ["--envs", "hopper", "--batch", "0"]),
                       (obs_range.main, ["--envs", "hopper", "--steps", "-1"]),
                       (obs_range.main, ["--steps", "abc"]),
                       (blowup_probe.main, ["--env", "pendulum"]),
                       (blowup_probe.main, ["--batch", "0"]),
                       (blowup_probe.main, ["--timestep-scale", "nan"]),
                       (blowup_probe.main, ["--timestep-scale", "-1"]),
                       (blowup_probe.main, ["--show", "-1"])):
        with pytest.raises(SystemExit) as e:
            main(args)
        err = capsys.readouterr().err.strip().splitlines()
        assert e.value.code == 2 and len(err) == 1 and ": error: " in err[0], (args, err)


def test_bench_refuses_a_dump_it_would_overwrite_and_a_bad_seed_count(tmp_path, capsys,
                                                                      monkeypatch):
    """--dump naming a file, or a folder holding these seeds' dump (unless --force),
    and a seed count the config refuses: one line, exit 2, before any compile."""
    def compiles(*a, **k):
        raise AssertionError("compiled before the check")

    monkeypatch.setattr(bench, "bench_one", compiles)
    afile = tmp_path / "afile"
    afile.write_text("x")
    dump = tmp_path / "dump"
    dump.mkdir()
    (dump / "chunk_s1.hlo.txt.gz").write_text("kept")
    for args, msg in ((["--dump", str(afile)], "not a folder"),
                      (["--dump", str(dump)], "holds chunk_s1.hlo.txt.gz already (use --force"),
                      (["--seeds", "99999999999999999999"], "too large")):
        assert bench.main(["env=point", "--seeds", "1", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (args, err)
    assert (dump / "chunk_s1.hlo.txt.gz").read_text() == "kept" and afile.read_text() == "x"
    assert bench.dump_problem(str(dump), [1], True) == ""
    assert bench.dump_problem(str(dump), [10], False) == ""


def test_physics_check_refuses_a_config_it_cannot_rebuild_in_one_line(tmp_path, capsys):
    import physics_check

    from jbtd3 import resolve

    run = tmp_path / "run"
    run.mkdir()
    logio.write_config(run, resolve({"env": "hopper"}))
    record = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**record, "seeds": "abc"}))
    assert physics_check.main([str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("physics_check.py: error: ") \
        and "not a run's config" in err[0], err


def test_kernels_refuses_a_damaged_dump_and_a_folder_beside_its_out(tmp_path, capsys):
    """A dump whose files are not what bench.py --dump writes (not gzip, not JSON, a
    JSON list), and an --out whose .json companion is a folder even with --force:
    one line each, exit 2."""
    import gzip

    import kernels

    d = tmp_path / "dump"
    (d / "profile_s1" / "x").mkdir(parents=True)
    trace = d / "profile_s1" / "x" / "a.trace.json.gz"
    (d / "chunk_s1.hlo.txt.gz").write_text("not gzip")
    trace.write_text("not gzip")
    def gz(path, text):
        with gzip.open(path, "wt") as f:
            f.write(text)

    for write in (lambda: None,  # the HLO not gzip, then the trace not gzip
                  lambda: gz(d / "chunk_s1.hlo.txt.gz", HLO),
                  lambda: gz(trace, "{"),
                  lambda: gz(trace, "[1, 2]"),
                  lambda: gz(trace, "{}"),  # a JSON object without traceEvents
                  lambda: gz(trace, json.dumps({"traceEvents": [  # a duration not a number
                      {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "GPU"}},
                      {"ph": "X", "pid": 1, "name": "fusion", "dur": "x"}]}))):
        write()
        assert kernels.main([str(d)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "kernels: error: cannot read the dump" in err[0], err
    (tmp_path / "k.json").mkdir()
    assert kernels.main([str(d), "--out", str(tmp_path / "k.md"), "--force"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "k.json beside it is a folder, not a file" in err[0], err
    assert kernels.main([str(tmp_path / "k.json" / ".." / "dump" / "chunk_s1.hlo.txt.gz")]) == 2
    assert "a file, not a folder" in capsys.readouterr().err


def test_grid_scripts_refuse_a_grid_beyond_memory_before_compiling(tmp_path, capsys,
                                                                   monkeypatch):
    """fig1_bias, beta_ablation and beta_step ask jbtd3.memory's check, jbtd3.run's
    (here a device of 1 MiB), for every grid before any compiles: one line, exit 2, no results;
    and fig1_bias refuses --pairs beyond 100,000."""
    import fig1_bias

    from jbtd3 import grid, memory

    def compiles(*a, **k):
        raise AssertionError("compiled before the check")

    monkeypatch.setattr(memory, "device_memory_limit", lambda: (2**20, "a device has"))
    monkeypatch.setattr(grid, "run_grid", compiles)
    for script, main in (("fig1_bias.py", fig1_bias.main), ("beta_ablation.py",
                                                             beta_ablation.main),
                         ("beta_step.py", beta_step.main)):
        out = tmp_path / script
        assert main(["--envs", "point", *TINY, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"{script}: error: replay buffers and env "
                                                   "states need"), err
        assert "but a device has 0.0 GiB" in err[0], err
        assert not out.exists() or not any(out.iterdir())  # (nothing written)
    monkeypatch.undo()
    assert fig1_bias.main(["--envs", "point", *TINY, "--pairs", "3000000000",
                           "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--pairs at most 100,000" in err[0], err
