"""`python -m jbtd3.compare` on synthetic run folders written through logio's writers."""

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import cli

from jbtd3 import compare, logio, resolve, stats


def fake_run(folder, algo, finals, env="pendulum", steps=3, nan_seed=None, over=None,
             **record):
    """A run folder whose seed s returns finals[s] * (t + 1) / steps at eval t, so each
    seed's max and final evaluation are finals[s] (for finals >= 0); `over`: config
    keys, `record`: more config.json fields (a solver record)."""
    folder.mkdir(parents=True)
    logio.write_config(folder, resolve({"env": env, "algo": algo, "seeds": len(finals),
                                        **(over or {})}), **record)
    writer = logio.MetricsWriter(folder)
    for t in range(steps):
        writer.write([{"seed": s, "env_step": 1000 * t,
                       "eval_return": float("nan") if s == nan_seed and t == steps - 1
                       else f * (t + 1) / steps, "beta": 0.5}
                      for s, f in enumerate(finals)])
    writer.close()
    return folder


def curve_run(folder, algo, curves, env="pendulum"):
    """A run folder whose seed s returns curves[s][t] at eval t (env step 1000 t)."""
    folder.mkdir(parents=True)
    logio.write_config(folder, resolve({"env": env, "algo": algo, "seeds": len(curves)}))
    writer = logio.MetricsWriter(folder)
    for t in range(len(curves[0])):
        writer.write([{"seed": s, "env_step": 1000 * t, "eval_return": c[t], "beta": 0.5}
                      for s, c in enumerate(curves)])
    writer.close()
    return folder


A = [10.0, 12.0, 9.0, 15.0, 11.0, 30.0, 10.0, 13.0, 0.0, 12.0]
B = [9.0, 10.0, 8.0, 12.0, 11.0, 9.0, 10.0, 7.0, 14.0, 10.0]


def hand_iqm(x):
    x = sorted(x)
    return float(np.mean(x[len(x) // 4: len(x) - len(x) // 4]))


def hand_poi(x, y):
    return sum((a > b) + 0.5 * (a == b) for a in x for b in y) / (len(x) * len(y))


def test_cli_prints_the_statistics(tmp_path, capsys):
    a, b = fake_run(tmp_path / "a", "btd3", A), fake_run(tmp_path / "b", "td3", B)
    assert compare.main([str(a), str(b), "--reps", "500"]) == 0
    out = capsys.readouterr().out
    assert f"A: {a}  btd3 on pendulum, 10 seeds, 2,000 env steps per seed" in out
    assert f"{np.mean(A):.1f} +- {np.std(A):.1f}" in out  # the paper's statistic
    iqm = stats.iqm_with_ci(A, reps=500, seed=0)
    assert f"{hand_iqm(A):.1f} [{iqm['low']:.1f}, {iqm['high']:.1f}]" in out
    p = stats.improvement_with_ci(A, B, reps=500, seed=0)
    assert f"P(A > B), final returns [95% CI]  {hand_poi(A, B):.2f} [{p['low']:.2f}, " \
           f"{p['high']:.2f}]" in out
    assert "500 resamples" in out and "note:" not in out


def test_json_record(tmp_path, capsys):
    a, b = fake_run(tmp_path / "a", "btd3", A), fake_run(tmp_path / "b", "td3", B, nan_seed=8)
    assert compare.main([str(a), str(b), "--json", "--reps", "300", "--seed", "4"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["bootstrap"] == {"reps": 300, "seed": 4, "level": 0.95, "method": "percentile",
                                "iqm_trim": 0.25}
    ra, rb = rec["a"], rec["b"]
    assert ra["paper"]["table1_mean"] == pytest.approx(np.mean(A))
    assert ra["paper"]["table1_std"] == pytest.approx(np.std(A))
    assert ra["iqm_max"]["value"] == pytest.approx(hand_iqm(A))
    assert ra["iqm_final"] == stats.iqm_with_ci(A, reps=300, seed=4)
    b_ok = B[:8] + B[9:]  # seed 8's last evaluation is NaN: left out of the IQM
    b_low = B[:8] + [-np.inf] + B[9:]  # and the lowest in P(A > B)
    assert rb["seeds"] == 10 and rb["seeds_used"] == 9 and rb["diverged_seeds"] == [8]
    assert rb["iqm_final"]["value"] == pytest.approx(hand_iqm(b_ok))
    assert rb["per_seed_final"] == B[:8] + [None] + B[9:]
    assert rec["p_a_over_b"]["final"] == stats.improvement_with_ci(A, b_low, reps=300, seed=4)
    assert rec["p_a_over_b"]["final"]["value"] == pytest.approx(hand_poi(A, b_low))
    assert hand_poi(A, b_low) > hand_poi(A, b_ok)
    assert rec["notes"] == ["B: seed 8 of 10 diverged (non-finite returns or losses): left "
                            "out of the mean +- std and the IQM, ranked below every finite "
                            "seed in P(A > B)"]


def test_a_non_finite_evaluation_of_finite_training_is_named_a_fault(tmp_path):
    """Seed 8's last evaluation is NaN while its row trained finitely (a simulator fault):
    the statistics treat it as a diverged seed's, the note says what it is."""
    b = fake_run(tmp_path / "b", "td3", B, nan_seed=8)
    rows = [{**r, "critic_loss": 1.0, "actor_loss": -1.0, "q_mean": 2.0}
            for r in logio.read_metrics(b)]
    (b / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    rec = compare.compare(compare.load(fake_run(tmp_path / "a", "btd3", A)), compare.load(b))
    assert rec["b"]["diverged_seeds"] == [] and rec["b"]["faulted_seeds"] == [8]
    assert rec["b"]["seeds_used"] == 9 and np.isnan(rec["b"]["per_seed_final"][8])
    assert rec["notes"] == ["B: seed 8 of 10 has a non-finite evaluation with finite training "
                            "(a simulator fault, not a divergence): left out of the mean +- "
                            "std and the IQM, ranked below every finite seed in P(A > B), "
                            "as a diverged seed"]
    # the summary naming seed 8 makes it a divergence again
    (b / "summary.json").write_text(json.dumps({"non_finite_seeds": {"8": 2000}}))
    rec = compare.compare(compare.load(fake_run(tmp_path / "c", "btd3", A)), compare.load(b))
    assert rec["b"]["diverged_seeds"] == [8] and rec["b"]["faulted_seeds"] == []


def test_module_runs_as_a_command(tmp_path):
    a = fake_run(tmp_path / "a", "btd3", A[:4], steps=2)
    b = fake_run(tmp_path / "b", "td3", B[:3], steps=3)
    r = cli(a, b, "--reps", "100", module="jbtd3.compare", timeout=120)
    assert r.returncode == 0, r.stderr
    assert "P(A > B), max returns" in r.stdout
    assert "note: A reached 1,000 env steps per seed, B 2,000" in r.stdout


@pytest.mark.parametrize("case,needle", [
    ("missing", "not a run folder"),
    ("no_config", "not a run folder (no config.json)"),
    ("no_rows", "no evaluation that every seed reached"),
    ("bad_json", "line 1 is not JSON"),
    ("bad_number", "line 2: eval_return='bad' is not a number"),
    ("envs", "runs of different envs (pendulum and point)"),
    ("lengths", "runs of different episode lengths (200 vs 100): their returns sum over"),
    ("reps", "--reps 0: must be from 10 to 1,000,000"),
    ("reps_huge", "--reps 1000000000000: must be from 10"),
    ("a_file", "not a run folder (a file, not a folder)"),
    ("reps_text", "--reps"),
    ("one_arg", "required"),
    ("seed", "--seed -1: must be >= 0"),
    ("no_algo", "config.json: no env or algo: not a jbtd3 run"),
    ("disjoint", "no evaluation that every seed reached"),
    ("newline", "unrecognized arguments: x y"),  # whitespace collapsed: still one line
])
def test_bad_input_one_line_exit_2(tmp_path, capsys, case, needle):
    good = fake_run(tmp_path / "good", "btd3", A)
    (tmp_path / "empty").mkdir()
    other = tmp_path / "other"
    if case == "envs":
        fake_run(other, "td3", B, env="point")
    elif case == "lengths":
        fake_run(other, "td3", B, over={"episode_length": 100})
    elif case == "no_algo":
        other.mkdir()
        (other / "config.json").write_text(json.dumps({"env": "pendulum", "seeds": 1}))
        (other / "metrics.jsonl").write_text('{"seed": 0, "env_step": 0, "eval_return": 1.0}\n')
    elif case == "disjoint":  # seed 0 evaluated at step 0 only, seed 1 at 1000 only
        other.mkdir()
        logio.write_config(other, resolve({"env": "pendulum", "seeds": 2}))
        (other / "metrics.jsonl").write_text(
            '{"seed": 0, "env_step": 0, "eval_return": 1.0}\n'
            '{"seed": 1, "env_step": 1000, "eval_return": 2.0}\n')
    elif case in ("no_rows", "bad_json", "bad_number"):
        other.mkdir()
        logio.write_config(other, resolve({"env": "pendulum"}))
        (other / "metrics.jsonl").write_text({
            "no_rows": "", "bad_json": "{oops\n{}\n",
            "bad_number": '{"seed": 0, "env_step": 0, "eval_return": 1.0}\n'
                          '{"seed": 0, "env_step": 1, "eval_return": "bad"}\n'}[case])
    argv = {"missing": [str(good), str(tmp_path / "nope")],
            "no_config": [str(tmp_path / "empty"), str(good)],
            "reps": [str(good), str(good), "--reps", "0"],
            "reps_text": [str(good), str(good), "--reps", "x"],
            "reps_huge": [str(good), str(good), "--reps", "1000000000000"],
            "a_file": [str(good), str(good / "config.json")],
            "one_arg": [str(good)],
            "seed": [str(good), str(good), "--seed", "-1"],
            "newline": [str(good), str(good), "x\ny"]}.get(case, [str(good), str(other)])
    assert compare.main(argv) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jbtd3.compare: error: ")
    assert needle in lines[0], lines[0]
    assert "Traceback" not in cap.err and cap.out == ""


def test_seeds_without_rows_are_named_and_left_out(tmp_path):
    """A run whose config.json has more seeds than its metrics files (a multi-host
    run missing a process's file) is compared over the seeds present, with a note."""
    a = fake_run(tmp_path / "a", "btd3", A[:8])
    logio.write_config(a, resolve({"env": "pendulum", "algo": "btd3", "seeds": 10}))
    b = fake_run(tmp_path / "b", "td3", B)
    rec = compare.compare(compare.load(a), compare.load(b))
    assert rec["a"]["missing_seeds"] == [8, 9] and rec["b"]["missing_seeds"] == []
    assert rec["a"]["seeds_used"] == 8
    assert rec["notes"] == ["A: seeds 8, 9 of 10 have no rows in metrics*.jsonl (a process's "
                            "metrics file missing?) and are left out"]
    assert rec["a"]["paper"]["table1_mean"] == pytest.approx(np.mean(A[:8]))
    logio.write_config(a, resolve({"env": "pendulum", "algo": "btd3", "seeds": 9}))
    assert compare.compare(compare.load(a), compare.load(b))["notes"] == [
        "A: seed 8 of 9 has no rows in metrics*.jsonl (a process's metrics file missing?) "
        "and is left out"]


def test_rows_of_seeds_beyond_the_config_are_named_and_left_out(tmp_path):
    """Rows of seeds the run's config.json does not have (metrics files joined from
    another run) are not compared, with a note; without a seed count all rows count."""
    a = fake_run(tmp_path / "a", "btd3", A)
    logio.write_config(a, resolve({"env": "pendulum", "algo": "btd3", "seeds": 8}))
    b = fake_run(tmp_path / "b", "td3", B)
    rec = compare.compare(compare.load(a), compare.load(b))
    assert rec["a"]["extra_seeds"] == [8, 9] and rec["a"]["seeds_used"] == 8
    assert rec["a"]["paper"]["table1_mean"] == pytest.approx(np.mean(A[:8]))
    assert rec["notes"] == ["A: metrics*.jsonl has rows of seeds 8, 9, beyond the 8 seeds "
                            "of its config.json: left out"]
    # with a missing seed too: 0..8 configured, 0..9 written minus seed 3
    c = fake_run(tmp_path / "c", "btd3", A)
    rows = [r for r in logio.read_metrics(c) if r["seed"] != 3]
    (c / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    logio.write_config(c, resolve({"env": "pendulum", "algo": "btd3", "seeds": 9}))
    assert compare.compare(compare.load(c), compare.load(b))["notes"] == [
        "A: seed 3 of 9 has no rows in metrics*.jsonl (a process's metrics file missing?) "
        "and is left out",
        "A: metrics*.jsonl has rows of seed 9, beyond the 9 seeds of its config.json: "
        "left out"]


def text_rows(out):
    """The text output's table rows: {label: the cells after it, single-spaced}."""
    rows = {}
    for line in out.splitlines():
        label, _, cells = line.partition("  ")
        rows[label] = " ".join(cells.split())
    return rows


# per seed: [0, max, final], final < max (fake_run's seeds peak at their final evaluation)
A_MAX, A_FINAL = [10.0, 20.0, 30.0, 100.0], [1.0, 2.0, 3.0, 10.0]
B_MAX, B_FINAL = [12.0, 12.0, 50.0, 8.0], [2.5, 2.5, 0.5, 8.0]


def test_max_and_final_returns_are_kept_apart(tmp_path, capsys):
    """Seeds that peak before the end: the paper's statistic, the IQMs and P(A > B)
    of the max returns differ from those of the final returns, by hand."""
    a = curve_run(tmp_path / "a", "btd3", [[0.0, m, f] for m, f in zip(A_MAX, A_FINAL)])
    b = curve_run(tmp_path / "b", "td3", [[0.0, m, f] for m, f in zip(B_MAX, B_FINAL)])
    assert compare.main([str(a), str(b), "--json", "--reps", "200"]) == 0
    rec = json.loads(capsys.readouterr().out)
    ra = rec["a"]
    assert ra["paper"]["table1_mean"] == pytest.approx(np.mean(A_MAX))  # 40
    assert ra["paper"]["table1_std"] == pytest.approx(np.std(A_MAX))
    assert ra["paper"]["final_mean"] == pytest.approx(np.mean(A_FINAL))  # 4
    assert ra["paper"]["final_std"] == pytest.approx(np.std(A_FINAL))
    assert ra["per_seed_max"] == A_MAX and ra["per_seed_final"] == A_FINAL
    assert ra["iqm_max"]["value"] == pytest.approx(hand_iqm(A_MAX))  # 25
    assert ra["iqm_final"]["value"] == pytest.approx(hand_iqm(A_FINAL))  # 2.5
    assert ra["iqm_max"] == stats.iqm_with_ci(A_MAX, reps=200, seed=0)
    assert ra["iqm_final"] == stats.iqm_with_ci(A_FINAL, reps=200, seed=0)
    p = rec["p_a_over_b"]
    assert hand_poi(A_MAX, B_MAX) != hand_poi(A_FINAL, B_FINAL)
    assert p["max"]["value"] == pytest.approx(hand_poi(A_MAX, B_MAX))
    assert p["final"]["value"] == pytest.approx(hand_poi(A_FINAL, B_FINAL))
    assert p["max"] == stats.improvement_with_ci(A_MAX, B_MAX, reps=200, seed=0)
    assert compare.main([str(a), str(b), "--reps", "200"]) == 0
    rows = text_rows(capsys.readouterr().out)
    assert rows["paper: max eval, mean +- std"] == \
        f"{np.mean(A_MAX):.1f} +- {np.std(A_MAX):.1f} {np.mean(B_MAX):.1f} +- {np.std(B_MAX):.1f}"
    assert rows["final eval, mean +- std"] == f"{np.mean(A_FINAL):.1f} +- " \
        f"{np.std(A_FINAL):.1f} {np.mean(B_FINAL):.1f} +- {np.std(B_FINAL):.1f}"
    assert rows["IQM of max returns [95% CI]"].startswith(f"{hand_iqm(A_MAX):.1f} [")
    assert rows["IQM of final returns [95% CI]"].startswith(f"{hand_iqm(A_FINAL):.1f} [")
    assert rows["P(A > B), max returns [95% CI]"].startswith(f"{hand_poi(A_MAX, B_MAX):.2f} [")
    assert rows["P(A > B), final returns [95% CI]"].startswith(
        f"{hand_poi(A_FINAL, B_FINAL):.2f} [")


def test_a_seed_nan_before_its_final_evaluation_is_left_out(tmp_path, capsys):
    """Seed 3 of B diverged mid-run (NaN at the middle evaluation) but ends finite:
    its max is not finite (as in the run's summary), so it is left out of the
    statistics and ranked lowest in P(A > B), and the header says so."""
    a = fake_run(tmp_path / "a", "btd3", A)
    curves = [[0.0, f / 2, f] for f in B]
    curves[3][1] = float("nan")
    b = curve_run(tmp_path / "b", "td3", curves)
    b_ok = B[:3] + B[4:]
    assert compare.main([str(a), str(b), "--json", "--reps", "200"]) == 0
    rb = json.loads(capsys.readouterr().out)
    rec = rb
    assert rb["notes"][0].startswith("B: seed 3 of 10 diverged")
    rb = rb["b"]
    assert rb["seeds"] == 10 and rb["seeds_used"] == 9 and rb["diverged_seeds"] == [3]
    assert rb["paper"]["table1_mean"] == pytest.approx(np.mean(b_ok))
    assert rb["paper"]["final_mean"] == pytest.approx(np.mean(b_ok))
    assert rb["per_seed_final"] == B[:3] + [None] + B[4:]
    assert rec["p_a_over_b"]["max"]["value"] == pytest.approx(
        hand_poi(A, B[:3] + [-np.inf] + B[4:]))
    assert compare.main([str(a), str(b), "--reps", "200"]) == 0
    out = capsys.readouterr().out
    assert f"B: {b}  td3 on pendulum, 10 seeds (1 diverged), 2,000 env steps per seed" in out
    assert f"A: {a}  btd3 on pendulum, 10 seeds," in out
    assert text_rows(out)["paper: max eval, mean +- std"].endswith(
        f"{np.mean(b_ok):.1f} +- {np.std(b_ok):.1f}")


def test_a_run_with_more_steps_than_b_is_noted(tmp_path, capsys):
    a = fake_run(tmp_path / "a", "btd3", A[:4], steps=3)
    b = fake_run(tmp_path / "b", "td3", B[:4], steps=2)
    assert compare.main([str(a), str(b), "--reps", "10"]) == 0  # 10: the least allowed
    out = capsys.readouterr().out
    assert "note: A reached 2,000 env steps per seed, B 1,000: unequal training" in out
    assert "10 resamples" in out


def test_one_seed_per_run_has_no_interval(tmp_path, capsys):
    """One seed: the bootstrap has nothing to resample, so the bounds are n/a."""
    a, b = fake_run(tmp_path / "a", "btd3", [10.0]), fake_run(tmp_path / "b", "td3", [9.0])
    assert compare.main([str(a), str(b), "--reps", "100"]) == 0
    out = capsys.readouterr().out
    rows = text_rows(out)
    assert rows["IQM of max returns [95% CI]"] == "10.0 [n/a, n/a] 9.0 [n/a, n/a]", out
    assert rows["IQM of final returns [95% CI]"] == "10.0 [n/a, n/a] 9.0 [n/a, n/a]"
    assert "P(A > B), max returns [95% CI]    1.00 [n/a, n/a]" in out
    assert "P(A > B), final returns [95% CI]  1.00 [n/a, n/a]" in out
    assert "nan" not in out.split("\n", 2)[2].lower()  # below the header's folders


def test_runs_under_other_physics_are_compared_with_a_note(tmp_path, capsys):
    """One env under physics=fast and =accurate (or one physics= whose recorded MJX
    solver settings differ, another version's): compared, with a note saying so."""
    a = fake_run(tmp_path / "a", "btd3", A, solver={"iterations": 1})
    b = fake_run(tmp_path / "b", "td3", B, over={"physics": "accurate"},
                 solver={"iterations": 4})
    c = fake_run(tmp_path / "c", "td3", B, solver={"iterations": 2})
    d = fake_run(tmp_path / "d", "td3", B, solver={"iterations": 1})
    assert compare.main([str(a), str(b), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["notes"] == [
        "A and B differ in physics (fast vs accurate): not quite one task"]
    assert compare.main([str(a), str(c), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["notes"] == [
        "A and B differ in physics (fast, with the MJX solver settings of two versions): "
        "not quite one task"]
    assert compare.main([str(a), str(d), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["notes"] == []


def test_a_seed_whose_rows_end_early_is_named(tmp_path, capsys):
    """Seed 2 of A has rows to env step 1,000 only, the others to 2,000: A's curves
    stop at 1,000 (the last step every seed reached), and the note names seed 2."""
    a = fake_run(tmp_path / "a", "btd3", A[:4])
    rows = [json.loads(x) for x in (a / "metrics.jsonl").read_text().splitlines()]
    (a / "metrics.jsonl").write_text("".join(
        json.dumps(r) + "\n" for r in rows if not (r["seed"] == 2 and r["env_step"] == 2000)))
    b = fake_run(tmp_path / "b", "td3", B[:4])
    rec = compare.compare(compare.load(a), compare.load(b), reps=50)
    assert rec["a"]["env_steps"] == 1000
    assert ("A: 1 of 4 seeds ends early (seed 2 at 1,000; the others at 2,000): the curves "
            "stop at env step 1,000, the last that every seed reached") in rec["notes"]
    assert not any(n.startswith("B:") for n in rec["notes"])


def test_seeds_the_run_named_non_finite_and_a_stopped_run_are_noted(tmp_path):
    """summary.json names seed 1 in non_finite_seeds (its losses diverged; its returns
    look finite): left out of the IQM, the lowest in P(A > B); complete false: noted."""
    a = fake_run(tmp_path / "a", "btd3", A[:4])
    logio.write_summary(a, {"non_finite_seeds": {"1": 2000}, "complete": False})
    b = fake_run(tmp_path / "b", "td3", B[:4])
    rec = compare.compare(compare.load(a), compare.load(b), reps=50)
    ra = rec["a"]
    assert ra["diverged_seeds"] == [1] and ra["seeds_used"] == 3
    assert ra["iqm_final"]["value"] == pytest.approx(hand_iqm([A[0], A[2], A[3]]))
    low = [A[0], -np.inf, A[2], A[3]]
    assert rec["p_a_over_b"]["final"]["value"] == pytest.approx(hand_poi(low, B[:4]))
    assert "A: stopped before its total_steps (summary.json)" in rec["notes"]
    assert rec["notes"][0].startswith("A: seed 1 of 4 diverged")


def test_many_resamples_are_scored_in_batches(monkeypatch):
    """The bootstrap is drawn in batches once a batch of comparisons would hold
    more than BATCH_CELLS values: the same statistic, an interval of the same
    distribution (to Monte-Carlo error), and reproducible; small samples keep one
    batch (the same draws as before)."""
    rng = np.random.default_rng(1)
    x, y = rng.normal(0.3, 1, 40), rng.normal(0, 1, 40)
    whole = stats.improvement_with_ci(x, y, reps=4000, seed=3)
    monkeypatch.setattr(stats, "BATCH_CELLS", 40 * 40 * 100)  # batches of 100 resamples
    batched = stats.improvement_with_ci(x, y, reps=4000, seed=3)
    assert batched["value"] == whole["value"] == pytest.approx(hand_poi(x, y))
    assert batched != whole  # other draws ...
    assert batched["low"] == pytest.approx(whole["low"], abs=0.03)  # ... one distribution
    assert batched["high"] == pytest.approx(whole["high"], abs=0.03)
    assert stats.improvement_with_ci(x, y, reps=4000, seed=3) == batched
    monkeypatch.undo()
    small = scipy_interval(x[:5], y[:5], 300, 3)
    assert stats.improvement_with_ci(x[:5], y[:5], reps=300, seed=3)["low"] == small[0]


def scipy_interval(x, y, reps, seed):
    import scipy.stats

    res = scipy.stats.bootstrap((x, y), lambda a, b, axis: stats.probability_of_improvement(
        a, b, axis), n_resamples=reps, vectorized=True, paired=False, axis=-1,
        method="percentile", **stats._rng_arg(seed))
    return res.confidence_interval.low, res.confidence_interval.high


def test_out_of_memory_is_one_line(tmp_path, capsys, monkeypatch):
    a, b = fake_run(tmp_path / "a", "btd3", A), fake_run(tmp_path / "b", "td3", B)

    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(stats, "improvement_with_ci", no_memory)
    assert compare.main([str(a), str(b), "--reps", "900000"]) == 2
    err = capsys.readouterr().err
    assert err == "jbtd3.compare: error: out of memory for --reps 900,000: pass fewer\n"


def test_compare_and_plot_start_without_jax(tmp_path):
    """jbtd3's names are imported on first use: the tools that need no JAX do not
    import it (about 3 s of a 2-core CPU's start), and every exported name still
    resolves."""
    a, b = fake_run(tmp_path / "a", "btd3", A[:3]), fake_run(tmp_path / "b", "td3", B[:3])
    code = (f"import sys; from jbtd3 import compare, plot; "
            f"assert compare.main([{str(a)!r}, {str(b)!r}, '--reps', '10']) == 0; "
            f"assert plot.main([{str(a)!r}, '--out', {str(tmp_path / 'figs')!r}]) == 0; "
            "assert 'jax' not in sys.modules, 'jax imported'; "
            "import jbtd3; assert all(getattr(jbtd3, n) for n in jbtd3.__all__); "
            "assert jbtd3.resolve is jbtd3.config.resolve; "
            "assert jbtd3.envs.make_env and jbtd3.stats.iqm  # submodules, as before")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
