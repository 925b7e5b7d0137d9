import json
import os
import subprocess
import sys

import pytest

from jbtd3 import ConfigError, parse_overrides, resolve


def cli(*args, cwd=None):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.run([sys.executable, "-m", "jbtd3.run", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=600)


@pytest.mark.parametrize("args,needle", [
    (["env=cartpole"], "env='cartpole'"),
    (["colour=red"], "unknown key 'colour'"),
    (["seeds=three"], "seeds='three': expected int"),
    (["seeds=0"], "seeds=0: must be positive"),
    (["num_envs=-2"], "num_envs=-2: must be positive"),
    (["total_steps=1.5"], "expected int"),
    (["batch_size=5000", "buffer_size=4000"], "batch_size=5000 is larger than buffer_size"),
    (["algo=ppo"], "algo='ppo'"),
    (["seeds"], "expected key=value"),
    (["beta=1.5"], "beta=1.5"),
    (["progress=fancy"], "progress='fancy': allowed: auto, bar, lines, off"),
])
def test_bad_input_one_line_exit_2_no_folder(tmp_path, args, needle):
    out = tmp_path / "run"
    r = cli(*args, f"out={out}")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_existing_folder_is_not_overwritten(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    r = cli("env=point", f"out={out}")
    assert r.returncode == 2 and "already exists" in r.stderr
    assert (out / "keep.txt").read_text() == "precious"
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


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
