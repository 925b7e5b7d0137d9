"""experiments/table1.py's summary (table1.md, table1.json) on cells written by logio."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import table1  # noqa: E402

from jbtd3 import logio, stats  # noqa: E402


def cell(out, env, algo, best, final):
    folder = out / f"{env}-{algo}"
    folder.mkdir(parents=True)
    best, final = np.asarray(best, float), np.asarray(final, float)
    logio.write_summary(folder, {
        "per_seed_max": best.tolist(), "per_seed_final": final.tolist(),
        "table1_mean": float(best.mean()), "table1_std": float(best.std()),
        "max_of_mean": float(best.mean()), "final_mean": float(final.mean()),
        "final_std": float(final.std()), "env": env, "algo": algo, "seeds": len(best),
        "env_steps_per_seed": 1000})


def hand_iqm(x):
    x = sorted(x)
    return float(np.mean(x[len(x) // 4: len(x) - len(x) // 4]))


def hand_poi(x, y):
    return sum((a > b) + 0.5 * (a == b) for a in x for b in y) / (len(x) * len(y))


def test_table_reports_iqm_and_improvement(tmp_path):
    h_b, h_t = [5.0, 7.0, 9.0, 1.0, 8.0], [4.0, 6.0, 6.0, 2.0, 3.0]
    w_b, w_t = [100.0, 300.0, 250.0, np.nan], [200.0, 150.0, 260.0, 120.0]
    cell(tmp_path, "hopper", "btd3", h_b, h_b)
    cell(tmp_path, "hopper", "td3", h_t, [x - 1 for x in h_t])
    cell(tmp_path, "walker2d", "btd3", w_b, w_b)
    cell(tmp_path, "walker2d", "td3", w_t, w_t)
    md, data = table1.table(tmp_path, ["hopper", "walker2d"], ["btd3", "td3", "sac"], reps=400)
    iqm = stats.iqm_with_ci(h_b, reps=400, seed=0)
    assert f"IQM max {hand_iqm(h_b):.1f} [{iqm['low']:.1f}, {iqm['high']:.1f}]" in md
    assert "3 seeds" not in md and "4 seeds (3 finite)" in md  # walker2d btd3's NaN seed
    assert data["walker2d-btd3"]["iqm"]["iqm_max"]["value"] == pytest.approx(
        hand_iqm([100.0, 300.0, 250.0]))
    assert "| hopper | " in md and "not run" in md  # sac
    over = data["probability_of_improvement"]["over"]
    assert list(over) == ["td3"]  # sac has no cell
    hop = over["td3"]["hopper"]
    assert hop["max"]["value"] == pytest.approx(hand_poi(h_b, h_t))
    assert hop["final"]["value"] == pytest.approx(hand_poi(h_b, [x - 1 for x in h_t]))
    w_low = [100.0, 300.0, 250.0, -np.inf]  # the diverged seed: below every finite one
    walk = hand_poi(w_low, w_t)
    assert walk < hand_poi([100.0, 300.0, 250.0], w_t)  # (the survivors alone score higher)
    assert over["td3"]["walker2d"]["final"]["value"] == pytest.approx(walk)
    both = over["td3"]["all_envs"]
    assert both["envs"] == ["hopper", "walker2d"]
    assert both["max"]["value"] == pytest.approx((hand_poi(h_b, h_t) + walk) / 2)
    assert both["max"] == stats.improvement_with_ci([h_b, w_low], [h_t, w_t], reps=400, seed=0)
    assert f"| all envs | {both['final']['value']:.2f} [" in md


def test_a_seed_the_run_named_non_finite_counts_as_diverged(tmp_path):
    """A seed in summary.json's non_finite_seeds (its losses diverged) whose returns
    look finite: out of the IQM, the lowest in P(BTD3 > baseline)."""
    cell(tmp_path, "hopper", "btd3", [5.0, 9.0, 7.0], [5.0, 9.0, 7.0])
    cell(tmp_path, "hopper", "td3", [6.0, 6.0, 6.0], [6.0, 6.0, 6.0])
    folder = tmp_path / "hopper-btd3"
    logio.write_summary(folder, dict(logio.read_summary(folder), non_finite_seeds={"1": 800}))
    md, data = table1.table(tmp_path, ["hopper"], ["btd3", "td3"], reps=100)
    assert "3 seeds (2 finite)" in md
    assert data["hopper-btd3"]["iqm"]["iqm_final"]["value"] == pytest.approx(6.0)
    p = data["probability_of_improvement"]["over"]["td3"]["hopper"]["final"]["value"]
    assert p == pytest.approx(hand_poi([5.0, -np.inf, 7.0], [6.0] * 3)) == pytest.approx(1 / 3)


def test_table_without_btd3_has_no_improvement(tmp_path):
    cell(tmp_path, "hopper", "td3", [1.0, 2.0], [1.0, 2.0])
    md, data = table1.table(tmp_path, ["hopper"], ["td3"], reps=100)
    assert "P(BTD3 > baseline)" not in md and "probability_of_improvement" not in data


def test_table_notes_cells_of_unequal_training(tmp_path):
    """A cell stopped before its total_steps (time_limit, Ctrl-C) is marked, loses
    the bold to a cell that ended, and its env gets a note; an env whose cells
    ended at equal steps gets none."""
    cell(tmp_path, "hopper", "btd3", [9.0, 9.0], [9.0, 9.0])
    cell(tmp_path, "hopper", "td3", [5.0, 6.0], [5.0, 6.0])
    cell(tmp_path, "walker2d", "btd3", [1.0, 2.0], [1.0, 2.0])
    cell(tmp_path, "walker2d", "td3", [3.0, 2.0], [3.0, 2.0])
    for env, algo, steps, complete in (("hopper", "btd3", 600, False),
                                       ("hopper", "td3", 1000, True),
                                       ("walker2d", "btd3", 1000, True),
                                       ("walker2d", "td3", 1000, True)):
        folder = tmp_path / f"{env}-{algo}"
        s = dict(logio.read_summary(folder), env_steps_per_seed=steps, complete=complete)
        logio.write_summary(folder, s)
    md, _ = table1.table(tmp_path, ["hopper", "walker2d"], ["btd3", "td3"], reps=50)
    hopper = next(line for line in md.splitlines() if line.startswith("| hopper |"))
    assert "2 seeds x 600 steps (stopped)" in hopper and "x 1,000 steps |" in hopper
    assert "**9.0" not in hopper and "**5.5 +- 0.5**" in hopper  # the bold: the cell that ended
    notes = [line for line in md.splitlines() if line.startswith("Note: ")]
    assert notes == ["Note: hopper: unequal training, env steps per seed: btd3 600 (stopped), "
                     "td3 1,000; its numbers and P(BTD3 > baseline) do not compare like with "
                     "like (the same command resumes a stopped cell)."]
    walker = next(line for line in md.splitlines() if line.startswith("| walker2d |"))
    assert "**2.5 +- 0.5**" in walker and "(stopped)" not in walker


def test_table_notes_cells_of_different_devices(tmp_path):
    for algo, device in [("btd3", "NVIDIA H100 80GB HBM3"), ("td3", "NVIDIA H100 80GB HBM3"),
                         ("sac", "NVIDIA H200")]:
        cell(tmp_path, "hopper", algo, [1.0, 2.0], [1.0, 2.0])
        s = logio.read_summary(tmp_path / f"hopper-{algo}")
        logio.write_summary(tmp_path / f"hopper-{algo}", {**s, "device": device})
    md, _ = table1.table(tmp_path, ["hopper"], ["btd3", "td3", "sac"], reps=50)
    assert ("Note: the cells ran on different devices (NVIDIA H100 80GB HBM3: hopper btd3, "
            "hopper td3; NVIDIA H200: hopper sac); returns compare, wall times do not.") in md
    logio.write_summary(tmp_path / "hopper-sac",
                        {**logio.read_summary(tmp_path / "hopper-sac"),
                         "device": "NVIDIA H100 80GB HBM3"})
    md, _ = table1.table(tmp_path, ["hopper"], ["btd3", "td3", "sac"], reps=50)
    assert "different devices" not in md  # one device: no note


def test_a_cell_with_a_diverged_seed_shows_its_finite_seeds_statistic(tmp_path):
    """summary.json's table1_mean is NaN once a seed diverged; the cell shows the run's
    table1_mean_finite_seeds and can still be the bold one (max over NaN was order-bound)."""
    cell(tmp_path, "hopper", "btd3", [5.0, np.nan, 9.0], [5.0, np.nan, 9.0])
    cell(tmp_path, "hopper", "td3", [6.0, 6.0, 6.0], [6.0, 6.0, 6.0])
    folder = tmp_path / "hopper-btd3"
    logio.write_summary(folder, dict(logio.read_summary(folder), non_finite_seeds={"1": 500},
                                     table1_mean_finite_seeds=7.0, table1_std_finite_seeds=2.0))
    md, _ = table1.table(tmp_path, ["hopper"], ["btd3", "td3"], reps=50)
    row = next(line for line in md.splitlines() if line.startswith("| hopper |"))
    assert "**7.0 +- 2.0**" in row and "nan +- nan" not in row and "6.0 +- 0.0<br>" in row


def test_a_cell_killed_while_it_replaced_its_checkpoint_is_resumed(tmp_path, monkeypatch):
    """No checkpoint/, a checkpoint.old and a complete checkpoint.tmp (a kill between
    save_checkpoint's two renames): the cell is resumed (which mends it), not named
    as a folder to remove."""
    folder = tmp_path / "hopper-btd3"
    (folder / "checkpoint.old" / "state").mkdir(parents=True)
    (folder / "checkpoint.tmp" / "state").mkdir(parents=True)
    (folder / "checkpoint.tmp" / "progress.json").write_text('{"next_call": 3}')
    (folder / "config.json").write_text("{}")
    calls = []
    monkeypatch.setattr(table1, "call", lambda cmd: calls.append(cmd) or 0)
    assert table1.run_cell(folder, "hopper", "btd3", ["time_limit=60", "seeds=3"]) == 0
    assert calls == [[sys.executable, "-m", "jbtd3.run", f"resume={folder}", "time_limit=60"]]
