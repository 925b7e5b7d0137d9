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
    assert plot.main([str(a), str(b), "--out", str(out), "--smooth", "2"]) == 0
    text = capsys.readouterr()
    assert "returns.png" in text.out and text.err == ""  # 2 < a's 3 evaluations: no note
    for name in ("returns.png", "beta.png", "q_estimate.png"):
        image_ok(out / name)
    data = json.loads((out / "plot_data.json").read_text())
    assert data["smooth"] == 2
    ra, rb = data["runs"]
    assert ra["label"] == "btd3 hopper" and rb["label"] == "td3 hopper beta=0"
    assert ra["steps"] == [0, 1000, 2000] and rb["steps"] == [0, 1000, 2000, 3000]
    # returns of run a: seed means 1, 11, 21 (std sqrt(2/3)), smoothed with width 2
    np.testing.assert_allclose(ra["eval_return"]["mean"], [1, 6, 16])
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
    ("smooth0", "--smooth 0: must be at least 1"),
    ("smooth_text", "--smooth"),
    ("no_args", "required"),
    ("bad_band", "--band: invalid choice: 'half'"),
    ("out_under_a_file", "cannot make or write the folder (Not a directory)"),
    ("read_only", "cannot make or write the folder (Permission denied)"),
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
            "smooth_text": [str(good), "--smooth", "x"],
            "no_args": [],
            "bad_band": [str(good), "--band", "half"],
            "out_under_a_file": [str(good), "--out", str(good / "config.json" / "x")],
            "read_only": [str(good)]}[case]
    assert plot.main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jbtd3.plot: error: ") and needle in lines[0]
    assert "Traceback" not in err
    assert not (good / "returns.png").exists()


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
    assert plot.main([str(a), "--out", str(tmp_path / "f2"), "--smooth", "2"]) == 0
    assert titles[0] == "Evaluation return (moving average 2), mean +- std over seeds"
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
    assert plot.main([str(a)]) == 0 and plot.main([str(a), "--smooth", "2"]) == 0
    assert json.loads((a / "plot_data.json").read_text())["smooth"] == 2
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
