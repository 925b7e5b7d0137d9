"""algo=btd3,td3: algorithms of one code path as one program (members = algorithms
x seeds). Oracle: each algorithm's rows equal those of a run of that algorithm
alone (same seed keys, same data), and a stopped group resumes as if run straight."""

import json
import os
import sys

import pytest
from helpers import cli
from helpers import sorted_rows as rows

from jbtd3 import config, logio

ARGS = ["env=point", "seeds=2", "total_steps=3000", "eval_every=500", "warmup_steps=500",
        "progress=off"]



def test_group_configs_and_refusals():
    cfgs = config.resolve_group({"algo": "btd3,td3", "env": "point"})
    assert [c.algo for c in cfgs] == ["btd3", "td3"]
    assert config.program_config(cfgs).algo == "btd3"  # the one that learns beta
    assert config.program_config(config.resolve_group({"algo": "td3,btd3"})).algo == "btd3"
    assert [c.algo for c in config.resolve_group({"algo": "td3"})] == ["td3"]
    with pytest.raises(config.ConfigError, match=r"policy_delay \(2 vs 1\), n_critics"):
        config.resolve_group({"algo": "btd3,ddpg"})
    with pytest.raises(config.ConfigError, match="btd3 and sac cannot share one program"):
        config.resolve_group({"algo": "btd3,sac"})
    with pytest.raises(config.ConfigError, match="different agents"):  # same settings
        config.resolve_group({"algo": "td3,sac", "env": "point", "policy_noise": 0.0,
                              "policy_delay": 1, "tau": 0.005})
    with pytest.raises(config.ConfigError, match="distinct algorithms"):
        config.resolve_group({"algo": "btd3,btd3"})
    with pytest.raises(config.ConfigError, match="'ppo'"):
        config.resolve_group({"algo": "btd3,ppo"})


@pytest.mark.parametrize("algo,needle", [
    ("btd3,ddpg", "btd3 and ddpg cannot share one program"),
    ("btd3,", "distinct algorithms"),
])
def test_bad_group_one_line_exit_2_no_folder(tmp_path, algo, needle):
    out = tmp_path / "run"
    r = cli("env=point", f"algo={algo}", f"out={out}")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert not out.exists()


def test_group_equals_each_algorithm_alone(tmp_path):
    group = tmp_path / "group"
    r = cli(*ARGS, "algo=btd3,td3", f"out={group}")
    assert r.returncode == 0, r.stderr
    assert "2 algorithms in one program" in r.stdout
    assert sorted(p.name for p in group.iterdir()) == ["btd3", "checkpoint", "config.json",
                                                       "td3"]
    assert logio.read_config(group)["group"] == ["btd3", "td3"]
    for algo in ("btd3", "td3"):
        alone = tmp_path / algo
        assert cli(*ARGS, f"algo={algo}", f"out={alone}").returncode == 0
        mine, theirs = rows(group / algo), rows(alone)
        assert [(x["seed"], x["env_step"]) for x in mine] == [
            (s, t) for s in (0, 1) for t in range(0, 3001, 500)]
        for a, b in zip(mine, theirs):
            assert sorted(a) == sorted(b)
            for k in ("eval_return", "beta", "beta_updates", "critic_loss", "q_mean"):
                if k in b:  # training metrics: rows after the first evaluation
                    assert a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-6), (algo, k, a, b)
        s = logio.read_summary(group / algo)
        assert s["algo"] == algo and s["group"] == ["btd3", "td3"] and s["complete"]
        assert s["per_seed_max"] == pytest.approx(logio.read_summary(alone)["per_seed_max"])
        assert logio.read_config(group / algo)["algo"] == algo
    # the members really are different algorithms: only BTD3 moved its beta
    assert max(x.get("beta_updates", 0) for x in rows(group / "btd3")) > 0
    assert all(x.get("beta", 0.0) == 0.0 for x in rows(group / "td3"))


def test_group_extended_equals_straight_and_refusals(tmp_path):
    straight, ext = tmp_path / "straight", tmp_path / "ext"
    assert cli(*ARGS, "algo=btd3,td3", f"out={straight}").returncode == 0
    short = [a if not a.startswith("total_steps") else "total_steps=1500" for a in ARGS]
    assert cli(*short, "algo=btd3,td3", f"out={ext}").returncode == 0
    assert logio.read_summary(ext / "btd3")["env_steps_per_seed"] == 1500
    r = cli(f"resume={ext}", "total_steps=3000", "progress=off")
    assert r.returncode == 0, r.stderr
    for algo in ("btd3", "td3"):
        assert json.dumps(rows(ext / algo)) == json.dumps(rows(straight / algo))
        assert logio.read_config(ext / algo)["extended_from"] == [1500]
    r = cli(f"resume={ext}")
    assert r.returncode == 0 and "already complete" in r.stdout
    # killed between the two summaries: resuming writes the missing one and keeps the other
    kept = (ext / "btd3" / "summary.json").read_bytes()
    lost = logio.read_summary(ext / "td3")
    (ext / "td3" / "summary.json").unlink()
    r = cli(f"resume={ext}", "progress=off")
    assert r.returncode == 0 and "has no summary in" in r.stdout, r.stderr
    assert (ext / "btd3" / "summary.json").read_bytes() == kept
    back = logio.read_summary(ext / "td3")
    for k in ("per_seed_max", "per_seed_final", "table1_mean", "final_beta", "complete"):
        assert back[k] == lost[k], k
    assert "already complete" in cli(f"resume={ext}").stdout
    # killed between the algorithms' rows of the last evaluation: td3 lacks them, btd3
    # has them; the resume writes td3's and no second copy of btd3's
    td3 = ext / "td3" / "metrics.jsonl"
    td3.write_text("".join(td3.read_text().splitlines(keepends=True)[:-2]))
    r = cli(f"resume={ext}", "progress=off")
    assert r.returncode == 0, r.stderr
    for algo in ("btd3", "td3"):
        assert json.dumps(rows(ext / algo)) == json.dumps(rows(straight / algo))
    # td3's metrics lost: evaluations the calls cannot recompute; refused, nothing touched
    before = {p: p.read_bytes() for p in ext.rglob("*") if p.is_file()}
    saved = td3.read_bytes()
    td3.unlink()
    r = cli(f"resume={ext}", "progress=off")
    assert r.returncode == 2 and "metrics.jsonl holds 0 of the" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert {p: p.read_bytes() for p in ext.rglob("*") if p.is_file()} == {
        p: b for p, b in before.items() if p != td3}
    td3.write_bytes(saved)
    # the group's own folder, where an algorithm's is wanted, and the reverse: a hint
    from jbtd3 import compare, plot

    with pytest.raises(compare.CompareError, match="holds a group run .*btd3"):
        compare.load(ext)
    with pytest.raises(plot.PlotError, match="holds a group run"):
        plot.load_run(ext)
    r = cli(f"resume={ext / 'td3'}")
    assert r.returncode == 2 and f"resume the group: resume={ext}" in r.stderr, r.stderr
    r = cli(f"resume={ext}", "beta=0.3")
    assert r.returncode == 2 and "only resume" in r.stderr.strip().splitlines()[0]
    r = cli(*ARGS, "algo=btd3,td3", "wandb=true", f"out={tmp_path / 'w'}")
    assert r.returncode == 2 and "one algorithm per run" in r.stderr


def test_table1_runs_btd3_and_td3_together(tmp_path, capsys):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
    import table1

    out = tmp_path / "t1"
    args = ["--envs", "point", "--algos", "btd3,td3,ddpg", "--together", "btd3,td3",
            "--out", str(out), "seeds=2",
            "total_steps=1000", "eval_every=500", "warmup_steps=500", "progress=off"]
    assert table1.main(args) == 0
    started = [x for x in capsys.readouterr().out.splitlines() if x.startswith("+ ")]
    assert len(started) == 2 and "algo=btd3,td3" in started[0]  # the group, ddpg alone
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["point-btd3+td3",
                                                                  "point-ddpg"]
    assert table1.cell_folder(out, "point", "td3") == out / "point-btd3+td3" / "td3"
    assert table1.cell_folder(out, "point", "ddpg") == out / "point-ddpg"
    cells = json.loads((out / "table1.json").read_text())
    assert {"point-btd3", "point-td3", "point-ddpg"} <= set(cells)
    assert cells["point-td3"]["algo"] == "td3" and cells["point-td3"]["seeds"] == 2
    assert (out / "fig3.png").is_file()
    assert table1.main(args) == 0  # finished cells are skipped
    assert not [x for x in capsys.readouterr().out.splitlines() if x.startswith("+ ")]
    # ... whatever --together and --algos say now: the group folder is the cells' home
    alone = [a if a != "btd3,td3" else "" for a in args]
    assert table1.main(alone) == 0
    assert table1.main([a if a != "btd3,td3,ddpg" else "btd3" for a in args]) == 0
    assert not [x for x in capsys.readouterr().out.splitlines() if x.startswith("+ ")]
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["point-btd3+td3",
                                                                  "point-ddpg"]
    # a finished cell run with other keys is not passed off as the table asked for:
    # refused before any cell runs, the table left as it was
    table = (out / "table1.json").read_bytes()
    assert table1.main([a if a != "seeds=2" else "seeds=3" for a in args]) == 2
    captured = capsys.readouterr()
    assert not [x for x in captured.out.splitlines() if x.startswith("+ ")]
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "point-btd3+td3 was run with seeds=2 (asked: 3)" in err[0], err
    assert (out / "table1.json").read_bytes() == table


def test_group_sharded_over_devices_equals_one_device(tmp_path):
    """3 seeds x 2 algorithms = 6 members on 4 (fake CPU) devices: padded to 8, the
    padding dropped, each algorithm's rows those of the one-device program."""
    args = ["env=point", "seeds=3", "total_steps=1000", "eval_every=500", "warmup_steps=500",
            "algo=btd3,td3", "progress=off", "tensorboard=false"]
    one, four = tmp_path / "one", tmp_path / "four"
    assert cli(*args, f"out={one}").returncode == 0
    r = cli(*args, f"out={four}", env={"XLA_FLAGS": "--xla_force_host_platform_device_count=4"})
    assert r.returncode == 0, r.stderr
    assert "on 4 x cpu (8 members run, padded)" in r.stdout
    for algo in ("btd3", "td3"):
        a, b = rows(one / algo), rows(four / algo)
        assert [(x["seed"], x["env_step"]) for x in b] == [
            (s, t) for s in range(3) for t in (0, 500, 1000)]
        # untrained evaluations exactly; after 500 updates, float rounding of differently
        # batched programs (6 vs 2 members per program; 2.5e-4 seen); a wrong
        # member-to-shard mapping would swap whole seeds or algorithms
        assert [x["eval_return"] for x in a if x["env_step"] == 0] == [
            x["eval_return"] for x in b if x["env_step"] == 0]
        assert [x["eval_return"] for x in a] == pytest.approx([x["eval_return"] for x in b],
                                                              rel=1e-2)
        assert len({round(x["eval_return"], 1) for x in b if x["env_step"] == 1000}) == 3


def test_group_trainer_as_a_library_equals_each_trainer():
    """train.make_group_train's whole-run `train` on members (key, algorithm index)
    returns, per member, what make_train(cfg).train returns for its key."""
    import jax
    import numpy as np

    from jbtd3 import parallel
    from jbtd3.train import make_group_train, make_train

    over = {"env": "point", "seeds": 2, "total_steps": 600, "eval_every": 300,
            "warmup_steps": 500, "algo": "btd3,td3"}
    cfgs = config.resolve_group(over)
    layout = parallel.make_layout(4, 1)
    members = parallel.member_inputs(cfgs, layout)
    _, out = jax.jit(jax.vmap(make_group_train(cfgs).train))(members)
    keys = parallel.seed_keys(0, 2)
    for a, cfg in enumerate(cfgs):
        _, alone = jax.jit(jax.vmap(make_train(cfg).train))(keys)
        mine = np.asarray(out["eval_returns"][2 * a: 2 * a + 2])
        theirs = np.asarray(alone["eval_returns"])
        # before learning (steps 0, 300) exactly; after 100 updates up to the rounding of
        # differently batched programs (4 vs 2 members)
        np.testing.assert_array_equal(mine[:, :2], theirs[:, :2])
        np.testing.assert_allclose(mine, theirs, rtol=1e-2)
        np.testing.assert_allclose(np.asarray(out["chunks"].beta[2 * a: 2 * a + 2]),
                                   np.asarray(alone["chunks"].beta), rtol=1e-2, atol=1e-4)
