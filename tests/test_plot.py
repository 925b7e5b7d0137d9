import json
import math
from pathlib import Path

import numpy as np
import pytest

from jbtd3 import logio, plot

PNG = b"\x89PNG\r\n\x1a\n"


def fake_run(folder, algo="btd3", env="hopper", beta=0.5, beta_lr=0.05, seeds=3, evals=4,
             offset=0.0):
    """Seeds x evals rows at steps 0, 1000, ...; the last seed lacks its last row, seed 1 has a
    NaN q_mean at step 2000 and step-0 rows carry only the returns (like jbtd3.run)."""
    folder.mkdir(parents=True)
    cfg = {"env": env, "algo": algo, "seeds": seeds, "beta": beta, "beta_lr": beta_lr,
           "out": str(folder)}
    (folder / "config.json").write_text(json.dumps(cfg))
    lines = []
    for t in range(evals):
        for s in range(seeds):
            if s == seeds - 1 and t == evals - 1:
                continue
            row = {"seed": s, "env_step": 1000 * t, "eval_return": offset + 10 * t + s,
                   "eval_return_std": 1.0}
            if t > 0:
                row.update(beta=beta - 0.01 * t * s, beta_g=-1.0, beta_updates=t,
                           q_mean=float("nan") if (s, t) == (1, 2) else 2.0 * t + s,
                           critic_loss=1.0, actor_loss=-1.0, train_return=5.0,
                           train_episodes=t)
            lines.append(json.dumps(row))
    (folder / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def test_load_run_keeps_shared_steps(tmp_path):
    run = plot.load_run(fake_run(tmp_path / "a"))
    np.testing.assert_array_equal(run["steps"], [0, 1000, 2000])
    np.testing.assert_array_equal(run["seeds"], [0, 1, 2])
    m = run["metrics"]
    np.testing.assert_array_equal(m["eval_return"], [[0, 10, 20], [1, 11, 21], [2, 12, 22]])
    q = m["q_mean"]
    assert q.shape == (3, 3) and np.isnan(q[:, 0]).all() and np.isnan(q[1, 2])
    np.testing.assert_array_equal(q[[0, 2], 1:], [[2, 4], [4, 6]])
    np.testing.assert_allclose(m["beta"][:, 1:], [[0.5, 0.5], [0.49, 0.48], [0.48, 0.46]])
    assert run["config"]["algo"] == "btd3"


def test_load_run_ignores_cut_last_line(tmp_path):
    f = fake_run(tmp_path / "a")
    with open(f / "metrics.jsonl", "a") as fh:
        fh.write('{"seed": 2, "env_st')
    np.testing.assert_array_equal(plot.load_run(f)["steps"], [0, 1000, 2000])


def test_seed_stats_match_numpy():
    x = np.array([[1.0, 2.0, np.nan], [3.0, np.nan, np.nan], [8.0, 4.0, np.nan]])
    mean, std = plot.seed_stats(x)
    np.testing.assert_allclose(mean[:2], [4.0, 3.0])
    np.testing.assert_allclose(std[:2], [np.std([1, 3, 8]), 1.0])
    assert np.isnan(mean[2]) and np.isnan(std[2])
    y = np.arange(12.0).reshape(3, 4) ** 2
    np.testing.assert_allclose(plot.seed_stats(y)[0], y.mean(0))
    np.testing.assert_allclose(plot.seed_stats(y)[1], y.std(0))


def test_smooth_by_hand():
    x = np.array([1.0, 2.0, 4.0, 8.0, 16.0])
    # width 3, edges repeated: [1,1,2], [1,2,4], [2,4,8], [4,8,16], [8,16,16]
    np.testing.assert_allclose(plot.smooth(x, 3), [4 / 3, 7 / 3, 14 / 3, 28 / 3, 40 / 3])
    # width 2 (scipy's even window): [x[i-1], x[i]]
    np.testing.assert_allclose(plot.smooth(x, 2), [1.0, 1.5, 3.0, 6.0, 12.0])
    np.testing.assert_array_equal(plot.smooth(x, 1), x)
    # NaN entries are left out of the window average
    y = np.array([1.0, np.nan, 3.0, 5.0])
    np.testing.assert_allclose(plot.smooth(y, 3), [1.0, 2.0, 4.0, 13 / 3])


def test_labels_fixed_beta_and_duplicates(tmp_path):
    runs = [plot.load_run(fake_run(tmp_path / n, **kw)) for n, kw in [
        ("r1", {}), ("r2", {}), ("t", dict(algo="td3", beta=0.0, beta_lr=0.0))]]
    labels = [d["label"] for d in plot.curves(runs)]
    assert labels == ["btd3 hopper (r1)", "btd3 hopper (r2)", "td3 hopper beta=0"]


def image_ok(path):
    import matplotlib.image

    assert path.read_bytes()[:8] == PNG
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img[..., :3].var() > 0


def test_main_two_runs_writes_figures_and_data(tmp_path, capsys):
    a = fake_run(tmp_path / "a")
    b = fake_run(tmp_path / "b", algo="td3", beta=0.0, beta_lr=0.0, seeds=2, evals=5,
                 offset=100.0)
    out = tmp_path / "figs"
    assert plot.main([str(a), str(b), "--out", str(out), "--smooth", "3"]) == 0
    text = capsys.readouterr()
    assert "returns.png" in text.out and text.err == (  # 3: as wide as a's 3 evaluations
        f"jbtd3.plot: note: --smooth 3 is as wide as the 3 evaluations of {a}: its return "
        "curve is close to flat\n")
    for name in ("returns.png", "beta.png", "q_estimate.png"):
        image_ok(out / name)
    data = json.loads((out / "plot_data.json").read_text())
    assert data["smooth"] == 3
    ra, rb = data["runs"]
    assert ra["label"] == "btd3 hopper" and rb["label"] == "td3 hopper beta=0"
    assert ra["steps"] == [0, 1000, 2000] and rb["steps"] == [0, 1000, 2000, 3000]
    # returns of run a: seed means 1, 11, 21 (std sqrt(2/3)), smoothed with width 3, the
    # ends repeated: [1, 1, 11], [1, 11, 21], [11, 21, 21]
    np.testing.assert_allclose(ra["eval_return"]["mean"], [13 / 3, 11, 53 / 3])
    np.testing.assert_allclose(ra["eval_return"]["std"], [math.sqrt(2 / 3)] * 3)
    # q of run a: step 0 has none (null), step 2000 has seeds 0 and 2 only (4 and 6)
    assert ra["q_mean"]["mean"] == [None, 3.0, 5.0] and ra["q_mean"]["std"][2] == 1.0
    assert rb["beta"]["mean"][1:] == [pytest.approx(-0.005), pytest.approx(-0.01),
                                      pytest.approx(-0.015)]


def test_band_half_std_shades_half_the_std(tmp_path, monkeypatch):
    # the paper's Fig. 3 band: mean +- std / 2 (run a's returns: means 1, 11, 21, std
    # sqrt(2/3) at every step, unsmoothed)
    import matplotlib.axes

    shaded = []
    real = matplotlib.axes.Axes.fill_between

    def spy(self, x, lo, hi, **kw):
        shaded.append((np.asarray(lo), np.asarray(hi)))
        return real(self, x, lo, hi, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "fill_between", spy)
    out = tmp_path / "figs"
    assert plot.main([str(fake_run(tmp_path / "a")), "--out", str(out), "--band", "half-std"]) == 0
    lo, hi = shaded[0]  # returns.png's band, drawn first
    half = math.sqrt(2 / 3) / 2
    np.testing.assert_allclose(lo, np.array([1, 11, 21]) - half)
    np.testing.assert_allclose(hi, np.array([1, 11, 21]) + half)
    assert json.loads((out / "plot_data.json").read_text())["band"] == "half-std"


def test_main_default_out_is_first_run(tmp_path):
    a = fake_run(tmp_path / "a")
    assert plot.main([str(a)]) == 0
    assert {"returns.png", "beta.png", "q_estimate.png", "plot_data.json"} <= {
        p.name for p in a.iterdir()}


@pytest.mark.parametrize("case,needle", [
    ("missing", "is not a folder"),
    ("no_metrics", "has no metrics.jsonl"),
    ("smooth0", "--smooth 0: must be from 1 to 999,999"),
    ("smooth_huge", "--smooth 99999999999999999999: must be from 1 to 999,999"),
    ("smooth_even", "--smooth 4: must be odd (a centred window): 3 or 5"),
    ("smooth_two", "--smooth 2: must be odd (a centred window): 1 or 3"),
    ("smooth_text", "--smooth"),
    ("no_args", "required"),
    ("bad_band", "--band: invalid choice: 'half'"),
    ("out_under_a_file", "cannot make or write the folder (Not a directory)"),
    ("read_only", "cannot make or write the folder (Permission denied)"),
    ("out_an_image", "the folder for returns.png, beta.png, q_estimate.png and "
                     "plot_data.json, not an image file's name"),
])
def test_bad_input_one_line_exit_2(tmp_path, capsys, monkeypatch, case, needle):
    good = fake_run(tmp_path / "good")
    if case == "read_only":  # simulated (root writes anywhere)
        def denied(folder):
            raise PermissionError(13, "Permission denied", str(folder))
        monkeypatch.setattr(logio, "check_writable", denied)
    (tmp_path / "empty").mkdir()
    argv = {"missing": [str(good), str(tmp_path / "nope")],
            "no_metrics": [str(tmp_path / "empty")],
            "smooth0": [str(good), "--smooth", "0"],
            "smooth_huge": [str(good), "--smooth", "99999999999999999999"],
            "smooth_even": [str(good), "--smooth", "4"],
            "smooth_two": [str(good), "--smooth", "2"],
            "smooth_text": [str(good), "--smooth", "x"],
            "no_args": [],
            "bad_band": [str(good), "--band", "half"],
            "out_under_a_file": [str(good), "--out", str(good / "config.json" / "x")],
            "read_only": [str(good)],
            "out_an_image": [str(good), "--out", str(tmp_path / "fig.png")]}[case]
    assert plot.main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jbtd3.plot: error: ") and needle in lines[0]
    assert "Traceback" not in err
    assert not (good / "returns.png").exists() and not (tmp_path / "fig.png").exists()


def test_smoothing_as_wide_as_a_curve_is_noted(tmp_path, capsys):
    a = fake_run(tmp_path / "a")  # 3 evaluations
    assert plot.main([str(a), "--smooth", "3"]) == 0
    assert capsys.readouterr().err == (f"jbtd3.plot: note: --smooth 3 is as wide as the 3 "
                                       f"evaluations of {a}: its return curve is close to "
                                       "flat\n")


def test_smooth_wide_window_repeats_the_ends_and_a_lone_value_fills_its_windows():
    x = np.array([1.0, 2.0, 4.0, 8.0, 16.0])
    # width 5, edges repeated (not reflected): [1,1,1,2,4], [1,1,2,4,8], ..., [4,8,16,16,16]
    np.testing.assert_allclose(plot.smooth(x, 5), [9 / 5, 16 / 5, 31 / 5, 46 / 5, 60 / 5])
    # one finite value in a width-3 window is that window's average; none gives NaN
    got = plot.smooth(np.array([np.nan, np.nan, 3.0, np.nan, np.nan]), 3)
    assert np.isnan(got[[0, 4]]).all()
    np.testing.assert_allclose(got[1:4], [3.0, 3.0, 3.0])


def hand_run(returns, name="h"):
    """A run dict as load_run returns it, from eval returns [seeds, evals]."""
    returns = np.asarray(returns, float)
    return {"steps": np.arange(returns.shape[1]) * 1000, "seeds": np.arange(returns.shape[0]),
            "metrics": {"eval_return": returns}, "config": {}, "folder": Path(name)}


def test_curves_smooth_the_return_std_too():
    # seeds 0 and 2*t: mean t, std t (ddof 0); width 2 averages [x[i-1], x[i]]
    (d,) = plot.curves([hand_run([[0, 0, 0, 0], [0, 2, 4, 6]])], 2)
    mean, std = d["stats"]["eval_return"]
    np.testing.assert_allclose(mean, [0, 0.5, 1.5, 2.5])
    np.testing.assert_allclose(std, [0, 0.5, 1.5, 2.5])
    assert d["seeds"] == 2 and d["label"] == "h"
    # without smoothing: the per-step values
    np.testing.assert_allclose(plot.curves([hand_run([[0, 0, 0, 0], [0, 2, 4, 6]])])[0]
                               ["stats"]["eval_return"][1], [0, 1, 2, 3])


def test_titles_name_the_moving_average_only_when_smoothing(tmp_path, monkeypatch):
    import matplotlib.axes

    titles = []
    real = matplotlib.axes.Axes.set_title

    def spy(self, label, *a, **kw):
        titles.append(label)
        return real(self, label, *a, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "set_title", spy)
    a = fake_run(tmp_path / "a")
    assert plot.main([str(a), "--out", str(tmp_path / "f1")]) == 0
    assert titles == ["Evaluation return, mean +- std over seeds",
                      "beta (eq. 4), mean +- std over seeds",
                      "Critic estimate on training batches, mean +- std over seeds"]
    titles.clear()
    assert plot.main([str(a), "--out", str(tmp_path / "f2"), "--smooth", "3"]) == 0
    assert titles[0] == "Evaluation return (moving average 3), mean +- std over seeds"
    assert "moving average" not in titles[1] + titles[2]


def test_default_out_of_two_runs_is_the_first(tmp_path):
    a, b = fake_run(tmp_path / "a"), fake_run(tmp_path / "b")
    assert plot.main([str(a), str(b)]) == 0
    assert (a / "plot_data.json").is_file() and not (b / "plot_data.json").exists()
    data = json.loads((a / "plot_data.json").read_text())
    assert [r["seeds"] for r in data["runs"]] == [3, 3]


def test_plot_data_records_the_seed_count(tmp_path):
    a = fake_run(tmp_path / "a", seeds=2, evals=4)  # 2 seeds, 3 shared steps
    assert plot.main([str(a), "--out", str(tmp_path / "f")]) == 0
    (ra,) = json.loads((tmp_path / "f" / "plot_data.json").read_text())["runs"]
    assert ra["seeds"] == 2 and ra["steps"] == [0, 1000, 2000]


def test_no_note_without_smoothing_even_for_one_evaluation(tmp_path, capsys):
    a = fake_run(tmp_path / "a", seeds=2, evals=2)  # 1 shared step
    assert plot.main([str(a)]) == 0
    assert capsys.readouterr().err == ""


def test_seeds_sharing_no_step_and_out_a_file_are_one_line_errors(tmp_path, capsys):
    f = tmp_path / "disjoint"
    f.mkdir()
    (f / "metrics.jsonl").write_text('{"seed": 0, "env_step": 0, "eval_return": 1.0}\n'
                                     '{"seed": 1, "env_step": 1000, "eval_return": 2.0}\n')
    assert plot.main([str(f)]) == 2
    assert capsys.readouterr().err == (
        f"jbtd3.plot: error: {str(f)!r}: the seeds share no env step\n")
    a = fake_run(tmp_path / "a")
    assert plot.main([str(a), "--out", str(a / "config.json")]) == 2
    assert capsys.readouterr().err == (
        f"jbtd3.plot: error: --out {str(a / 'config.json')!r} is not a folder\n")
    assert not (a / "returns.png").exists()


def test_figures_replace_a_previous_plots_only_or_with_force(tmp_path, capsys):
    """plot redraws its own files in a folder (its plot_data.json there) but refuses,
    in one line and touching nothing, a folder whose returns.png or plot_data.json it
    did not write; --force replaces them."""
    a = fake_run(tmp_path / "a")
    assert plot.main([str(a)]) == 0 and plot.main([str(a), "--smooth", "3"]) == 0
    assert json.loads((a / "plot_data.json").read_text())["smooth"] == 3
    for name in ("returns.png", "plot_data.json"):
        mine = tmp_path / f"mine_{name}"
        mine.mkdir()
        (mine / name).write_text("my own figure")
        capsys.readouterr()
        assert plot.main([str(a), "--out", str(mine)]) == 2
        assert capsys.readouterr().err == (f"jbtd3.plot: error: {mine / name} exists and is "
                                           "not a previous plot's; pass --force or choose --out\n")
        assert [p.name for p in mine.iterdir()] == [name]
        assert (mine / name).read_text() == "my own figure"
        assert plot.main([str(a), "--out", str(mine), "--force"]) == 0
        assert (mine / name).read_bytes() != b"my own figure"
    old = tmp_path / "old"  # a plot of a version before --band: its record has no band
    old.mkdir()
    (old / "returns.png").write_text("an old plot's")
    (old / "plot_data.json").write_text(json.dumps({"smooth": 1, "runs": []}))
    assert plot.main([str(a), "--out", str(old)]) == 0
    assert json.loads((old / "plot_data.json").read_text())["band"] == "std"


def test_runs_of_different_tasks_are_drawn_with_a_note(tmp_path, capsys):
    a, b, c = (fake_run(tmp_path / n, env=e) for n, e in zip("abc", ("hopper", "walker2d",
                                                                      "hopper")))
    for f, length in ((a, 1000), (b, 1000), (c, 500)):
        cfg = json.loads((f / "config.json").read_text())
        (f / "config.json").write_text(json.dumps({**cfg, "episode_length": length}))
    assert plot.main([str(a), str(tmp_path / "a"), "--out", str(tmp_path / "f")]) == 0
    assert capsys.readouterr().err == ""
    assert plot.main([str(a), str(b), str(c), "--out", str(tmp_path / "g")]) == 0
    assert capsys.readouterr().err == ("jbtd3.plot: note: the runs are of different tasks "
                                       "(env hopper vs walker2d vs hopper; "
                                       "episode_length 1000 vs 1000 vs 500)\n")
    (b / "config.json").unlink()  # a run without config.json: nothing known to differ
    assert plot.main([str(a), str(b), "--out", str(tmp_path / "h")]) == 0
    assert capsys.readouterr().err == ""


def write_rows(folder, rows, cfg=None, summary=None):
    """A run folder from metrics rows (dicts; json.dumps writes NaN, Infinity, -Infinity
    literals and None as null)."""
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(cfg or {"env": "hopper", "algo": "btd3"}))
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if summary is not None:
        (folder / "summary.json").write_text(json.dumps(summary))
    return folder


@pytest.fixture
def lines(monkeypatch):
    """Records each Axes.plot call as (axes, label, colour, line style), and each
    Axes.legend call's keywords."""
    import matplotlib.axes

    seen = {"plot": [], "legend": []}
    real_plot, real_legend = matplotlib.axes.Axes.plot, matplotlib.axes.Axes.legend

    def plot_spy(self, *a, **kw):
        seen["plot"].append((id(self), kw.get("label"), kw.get("color"), kw.get("linestyle")))
        return real_plot(self, *a, **kw)

    def legend_spy(self, *a, **kw):
        seen["legend"].append(kw)
        return real_legend(self, *a, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", plot_spy)
    monkeypatch.setattr(matplotlib.axes.Axes, "legend", legend_spy)
    return seen


def per_figure(seen):
    """The recorded plot labels grouped by axes, in drawing order (returns, beta, q)."""
    axes = list(dict.fromkeys(a for a, *_ in seen["plot"]))
    return [[lab for a, lab, *_ in seen["plot"] if a == ax] for ax in axes]


def test_same_named_folders_get_the_shortest_path_suffix_that_tells_them_apart(tmp_path):
    # g1/btd3 vs g2/btd3: one trailing part is not enough, two are
    runs = [plot.load_run(fake_run(tmp_path / g / "btd3")) for g in ("g1", "g2")]
    assert [d["label"] for d in plot.curves(runs)] == ["btd3 hopper (g1/btd3)",
                                                       "btd3 hopper (g2/btd3)"]
    # p/x/btd3 and q/x/btd3 need three parts, y/btd3 two; a folder given twice gets #2
    f = [fake_run(tmp_path / p) for p in ("p/x/btd3", "q/x/btd3", "y/btd3")]
    runs = [plot.load_run(x) for x in (*f, f[2])]
    assert [d["label"] for d in plot.curves(runs)] == [
        "btd3 hopper (p/x/btd3)", "btd3 hopper (q/x/btd3)", "btd3 hopper (y/btd3)",
        "btd3 hopper (y/btd3) #2"]


def test_non_finite_values_are_missing_and_a_diverged_seed_is_counted(tmp_path, capsys,
                                                                         lines):
    inf, nan = float("inf"), float("nan")
    ret = {0: [1.0, 2.0, 3.0, 4.0], 1: [5.0, 6.0, -inf, nan], 2: [9.0, 10.0, 11.0, 12.0]}
    q = {0: [1.0, 1.0, 1.0, 1.0], 1: [3.0, 3.0, 3.0, 3.0], 2: [5.0, inf, 5.0, 5.0]}
    rows = [{"seed": s, "env_step": 1000 * t, "eval_return": ret[s][t], "q_mean": q[s][t]}
            for t in range(4) for s in range(3)]
    a = write_rows(tmp_path / "a", rows)
    out = tmp_path / "f"
    assert plot.main([str(a), "--out", str(out)]) == 0
    assert capsys.readouterr().err == (
        f"jbtd3.plot: note: {a}: seed 1 of 3 diverged (from env step 2,000): its curve "
        "points after that average the other seeds\n")
    (r,) = json.loads((out / "plot_data.json").read_text())["runs"]
    # by hand: seed 1 is left out from step 2000 on (its -inf and NaN returns, and its
    # finite q there); seed 2's inf q at step 1000 is missing, not a divergence
    np.testing.assert_allclose(r["eval_return"]["mean"], [5, 6, 7, 8])
    np.testing.assert_allclose(r["eval_return"]["std"], [np.std([1, 5, 9]),
                                                         np.std([2, 6, 10]), 4, 4])
    np.testing.assert_allclose(r["q_mean"]["mean"], [3, 2, 3, 3])
    np.testing.assert_allclose(r["q_mean"]["std"], [np.std([1, 3, 5]), 1, 2, 2])
    assert r["diverged_seeds"] == {"1": 2000}
    assert per_figure(lines)[0] == ["btd3 hopper (3 seeds, 1 diverged)"]


def test_a_non_finite_evaluation_of_finite_training_is_a_fault_not_a_divergence(
        tmp_path, capsys, lines):
    # seed 1's evaluation at step 1000 is NaN while its row trained finitely (a simulator
    # fault, as in a legacy halfcheetah cell): only that point is missing, and seed 1 counts
    # again after it; seed 2's NaN evaluation at 2000 comes with a NaN critic loss: diverged
    nan = float("nan")
    ret = {0: [1.0, 2.0, 3.0, 4.0], 1: [5.0, nan, 7.0, 8.0], 2: [9.0, 10.0, nan, nan]}
    loss = {0: [0.5] * 4, 1: [0.5] * 4, 2: [0.5, 0.5, nan, nan]}
    rows = [{"seed": s, "env_step": 1000 * t, "eval_return": ret[s][t],
             "critic_loss": loss[s][t], "actor_loss": -1.0, "q_mean": 2.0}
            for t in range(4) for s in range(3)]
    a = write_rows(tmp_path / "a", rows, summary={"non_finite_seeds": {}})
    out = tmp_path / "f"
    assert plot.main([str(a), "--out", str(out)]) == 0
    assert capsys.readouterr().err == (
        f"jbtd3.plot: note: {a}: non-finite evaluation return with finite training (seed 1 "
        "at env step 1,000): the simulator's, not a divergence; that point averages the "
        "other seeds\n"
        f"jbtd3.plot: note: {a}: seed 2 of 3 diverged (from env step 2,000): its curve "
        "points after that average the other seeds\n")
    (r,) = json.loads((out / "plot_data.json").read_text())["runs"]
    # by hand: step 0 (1, 5, 9), 1000 (2, 10), 2000 (3, 7), 3000 (4, 8)
    np.testing.assert_allclose(r["eval_return"]["mean"], [5, 6, 5, 6])
    assert r["diverged_seeds"] == {"2": 2000}
    assert per_figure(lines)[0] == ["btd3 hopper (3 seeds, 1 diverged)"]
    # a row without its training values: at step 0 the initial policy's, a fault;
    # later (a hand-made row) a divergence
    b = plot.load_run(write_rows(tmp_path / "b", [
        {"seed": 0, "env_step": 0, "eval_return": nan},
        {"seed": 1, "env_step": 0, "eval_return": 1.0},
        {"seed": 1, "env_step": 1000, "eval_return": nan}]))
    assert (b["diverged"], b["faulted"]) == ({1: 1000}, {0: [0]})


def test_rows_of_seeds_beyond_the_config_are_left_out_with_a_note(tmp_path, capsys):
    # fake_run's returns: seed s at step t is 10 t + s; config.json says 2 seeds
    a = fake_run(tmp_path / "a")
    (a / "config.json").write_text(json.dumps({"env": "hopper", "algo": "btd3", "seeds": 2}))
    assert plot.main([str(a), "--out", str(tmp_path / "f")]) == 0
    assert capsys.readouterr().err == (
        f"jbtd3.plot: note: {a}: metrics*.jsonl has rows of seed 2, beyond the 2 seeds of "
        "its config.json: left out\n")
    (r,) = json.loads((tmp_path / "f" / "plot_data.json").read_text())["runs"]
    np.testing.assert_allclose(r["eval_return"]["mean"], [0.5, 10.5, 20.5, 30.5])
    assert r["seeds"] == 2


def test_seeds_named_in_summary_non_finite_seeds_are_diverged(tmp_path, capsys, lines):
    # fake_run's returns: seed s at step t is 10 t + s (steps 0, 1000, 2000 shared)
    a = fake_run(tmp_path / "a")
    (a / "summary.json").write_text(json.dumps({"non_finite_seeds": {"0": 1000}}))
    assert plot.main([str(a), "--out", str(tmp_path / "f")]) == 0
    assert capsys.readouterr().err == (
        f"jbtd3.plot: note: {a}: seed 0 of 3 diverged (from env step 1,000): its curve "
        "points after that average the other seeds\n")
    (r,) = json.loads((tmp_path / "f" / "plot_data.json").read_text())["runs"]
    np.testing.assert_allclose(r["eval_return"]["mean"], [1, 11.5, 21.5])
    assert per_figure(lines)[0] == ["btd3 hopper (3 seeds, 1 diverged)"]
    # two seeds, and every seed
    (a / "summary.json").write_text(json.dumps({"non_finite_seeds": {"0": 2000, "2": 1000}}))
    assert plot.main([str(a), "--out", str(tmp_path / "g")]) == 0
    assert capsys.readouterr().err == (
        f"jbtd3.plot: note: {a}: seeds 0, 2 of 3 diverged (from env steps 2,000, 1,000): "
        "their curve points after that average the other seeds\n")
    (a / "summary.json").write_text(json.dumps({"non_finite_seeds": {"0": 0, "1": 0,
                                                                     "2": 1000}}))
    assert plot.main([str(a), "--out", str(tmp_path / "h")]) == 0
    assert capsys.readouterr().err == (
        f"jbtd3.plot: note: {a}: seeds 0, 1, 2 of 3 diverged (from env steps 0, 0, 1,000): "
        "the curve ends where the last of them diverged\n")
    (r,) = json.loads((tmp_path / "h" / "plot_data.json").read_text())["runs"]
    assert r["eval_return"]["mean"] == [2.0, None, None]


def test_a_run_without_finite_returns_is_left_out_or_an_error(tmp_path, capsys, lines):
    none = write_rows(tmp_path / "none", [{"seed": s, "env_step": t, "eval_return": None}
                                          for t in (0, 1000) for s in (0, 1)])
    assert plot.main([str(none)]) == 2
    assert capsys.readouterr().err == (f"jbtd3.plot: error: {str(none)!r} has no finite "
                                       "eval_return: nothing to draw\n")
    noeval = write_rows(tmp_path / "noeval", [{"seed": s, "env_step": t, "beta": 0.5}
                                              for t in (0, 1000) for s in (0, 1)])
    assert plot.main([str(none), str(noeval), "--out", str(tmp_path / "f")]) == 2
    assert capsys.readouterr().err == ("jbtd3.plot: error: no run has a finite eval_return: "
                                       "nothing to draw\n")
    assert not (tmp_path / "f").exists() and not (none / "returns.png").exists()
    a = fake_run(tmp_path / "a", algo="td3")
    assert plot.main([str(a), str(noeval), "--out", str(tmp_path / "g")]) == 0
    assert capsys.readouterr().err == (f"jbtd3.plot: note: {noeval}: no finite eval_return, "
                                       "left out of returns.png\n")
    returns, beta, q = per_figure(lines)
    assert returns == ["td3 hopper (3 seeds)"] and q == ["td3 hopper (3 seeds)"]
    assert beta == ["td3 hopper (3 seeds)", "btd3 hopper (2 seeds)"]


def test_one_seed_is_one_seed(tmp_path, lines):
    assert plot.main([str(fake_run(tmp_path / "a", seeds=1))]) == 0
    assert per_figure(lines)[0] == ["btd3 hopper (1 seed)"]


@pytest.mark.parametrize("n", [7, 12, 23])
def test_many_runs_legend_beside_the_axes_and_distinct_colours(tmp_path, lines, n):
    import matplotlib.colors
    import matplotlib.image

    folders = [str(fake_run(tmp_path / f"run{i:02d}_with_a_long_name", seeds=2, evals=3))
               for i in range(n)]
    assert plot.main([folders[0], "--out", str(tmp_path / "one")]) == 0
    assert plot.main([*folders, "--out", str(tmp_path / "many")]) == 0
    kw = lines["legend"][-1]  # q_estimate.png's
    assert kw["loc"] == "upper left" and kw["bbox_to_anchor"] == (1.02, 1.0)
    assert kw["fontsize"] == "x-small" and lines["legend"][0] == {}  # one run: inside
    drawn = [(c, ls) for _, lab, c, ls in lines["plot"][-n:]]
    colours = {matplotlib.colors.to_rgba(c) for c, _ in drawn}
    assert len(colours) == n  # the default cycle has 10
    assert len(set(drawn)) == n
    # the saved image holds the legend: wider than the one-run figure by the legend's width
    wide = matplotlib.image.imread(tmp_path / "many" / "returns.png").shape[1]
    narrow = matplotlib.image.imread(tmp_path / "one" / "returns.png").shape[1]
    assert wide > narrow + 200
    img = matplotlib.image.imread(tmp_path / "many" / "returns.png")
    assert img[:, narrow:, :3].var() > 0  # (not blank)
