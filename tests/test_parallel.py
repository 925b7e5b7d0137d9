import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import cli

HERE = Path(__file__).parent


def four_devices(*args):
    # PYTHONPATH: a script's own folder comes first on sys.path, so without it
    # sharded_check.py would import an installed jbtd3 rather than this checkout's
    path = os.pathsep.join(p for p in (str(HERE.parent), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": path,
           "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env,
                       timeout=900, cwd=HERE.parent)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.mark.parametrize("seeds,per_device", [(4, 1), (6, 2)])
def test_sharded_run_matches_unsharded(seeds, per_device):
    """Seed i gets the same key on any layout; with the same per-device batch
    the sharded run reproduces the unsharded one up to float rounding (the two
    programs are compiled apart, so fusion can differ; over long runs training
    amplifies such differences, hence the short run: 200 gradient steps).
    seeds=6 on 4 devices runs 8 (padded), 2 per device."""
    out = json.loads(four_devices(str(HERE / "sharded_check.py"), str(seeds),
                                  str(per_device)).stdout.strip().splitlines()[-1])
    assert out["n_devices"] == 4 and out["devices"] == [0, 1, 2, 3]
    assert out["padded"] == (4 if seeds == 4 else 8)
    rets = np.asarray(out["rets"])
    np.testing.assert_array_equal(rets[:, 0], np.asarray(out["ref_rets"])[:, 0])  # untrained
    np.testing.assert_allclose(rets, out["ref_rets"], rtol=1e-4)
    # rounding differences grow over the 200 updates (1.1e-4 seen); a wrong seed-to-shard
    # mapping would differ by the size of the weights themselves (~0.1)
    assert out["actor_max_diff"] < 1e-3
    assert len({tuple(r) for r in rets.round(3)}) == rets.shape[0]  # seeds differ


def test_grid_shards_its_members():
    """jbtd3.grid builds its program through parallel.programs: 6 members on 4
    devices (padded to 8) give the one-device grid's results; every setting gets
    the same seed keys, so the untrained evaluations agree across settings."""
    out = json.loads(four_devices(str(HERE / "sharded_check.py"), "grid")
                     .stdout.strip().splitlines()[-1])
    sharded, alone = (np.asarray(out[k]["eval"]) for k in ("sharded", "alone"))
    assert sharded.shape == (2, 3, 2)  # settings, seeds, evaluations (steps 0 and 500)
    np.testing.assert_array_equal(sharded[:, :, 0], alone[:, :, 0])
    np.testing.assert_array_equal(sharded[0, :, 0], sharded[1, :, 0])
    # after 200 updates: float rounding of differently batched programs (2 vs 8
    # members per program; 3e-3 seen); a wrong member-to-shard mapping would swap
    # whole seeds, whose returns differ by 10-50%
    np.testing.assert_allclose(sharded, alone, rtol=1e-2)
    assert len({round(x) for x in sharded[0, :, 1]}) == 3
    beta = np.asarray(out["sharded"]["beta"])
    assert np.all(beta[0] == 0.25)


def test_cli_pads_and_drops_seeds(tmp_path):
    r = four_devices("-m", "jbtd3.run", "env=point", "seeds=6", "total_steps=1000",
                     "eval_every=500", "warmup_steps=300", f"out={tmp_path / 'r'}")
    assert "8 seeds run, padded" in r.stdout
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["devices"] == 4 and summary["seeds_run"] == 8
    assert len(summary["per_seed_max"]) == 6
    rows = [json.loads(x) for x in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    assert sorted({r["seed"] for r in rows}) == list(range(6))


def test_devices_count_checked(tmp_path):
    r = cli("env=point", "devices=3", f"out={tmp_path / 'r'}")
    assert r.returncode == 2 and "devices=3: must be between 1 and 1" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_sharded_stop_and_resume_equals_straight(tmp_path):
    """Checkpoints hold seed-sharded arrays: a 4-device run stopped by time_limit
    and resumed ends with the metrics of a 4-device run that went straight."""
    args = ["-m", "jbtd3.run", "env=point", "seeds=6", "total_steps=1500", "eval_every=500",
            "warmup_steps=300"]
    four_devices(*args, f"out={tmp_path / 'a'}")
    r = four_devices(*args, "time_limit=0.001", f"out={tmp_path / 'b'}")
    assert "time_limit" in r.stdout
    four_devices("-m", "jbtd3.run", f"resume={tmp_path / 'b'}")
    rows = [sorted((json.loads(x) for x in (tmp_path / n / "metrics.jsonl").read_text()
                    .splitlines()), key=lambda d: (d["seed"], d["env_step"]))
            for n in ("a", "b")]
    assert json.dumps(rows[0]) == json.dumps(rows[1])
    assert len(rows[0]) == 6 * 4


@pytest.mark.parametrize("eval_every,slots", [(500, 1), (30, 2), (20, 3)])
def test_eval_index_maps_calls_to_evaluations(eval_every, slots):
    """Oracle: evaluation e starts at call e and is read out slots - 1 calls
    later; every evaluation 0 .. num_chunks comes out exactly once, in order."""
    from jbtd3 import parallel, resolve

    cfg = resolve({"env": "point", "total_steps": 300, "eval_every": eval_every,
                   "warmup_steps": 100})
    assert cfg.eval_slots == slots
    got = [parallel.eval_index(cfg, c) for c in range(cfg.num_calls)]
    assert got == [None] * (slots - 1) + list(range(cfg.num_chunks + 1))


def test_resolve_devices_accepts_every_device():
    import jax

    from jbtd3 import parallel

    n = jax.device_count()
    assert parallel.resolve_devices(str(n)) == n == parallel.resolve_devices("auto")
    assert parallel.resolve_devices("1") == 1
    for bad in ("0", str(n + 1)):
        with pytest.raises(ValueError, match=f"devices={bad}: must be between 1 and {n}"):
            parallel.resolve_devices(bad)


def test_seed_keys_fold_the_seed_index_into_the_base_key():
    """Seed i's key is fold_in(PRNGKey(base), i) (the module doc): seed 0 included,
    and the first n keys are the same whatever n (padding only appends)."""
    import jax

    from jbtd3 import parallel

    keys = np.asarray(parallel.seed_keys(5, 3))
    for i in range(3):
        np.testing.assert_array_equal(keys[i], jax.random.fold_in(jax.random.PRNGKey(5), i))
    np.testing.assert_array_equal(np.asarray(parallel.seed_keys(5, 8))[:3], keys)


def test_own_seeds_of_a_process_drop_the_padding(monkeypatch):
    """Two processes, 4 devices [p0, p0, p1, p1], 6 seeds padded to 8 (2 per
    device): process 0 owns seeds 0-3, process 1 owns 4 and 5 (6, 7 are padding)."""
    from types import SimpleNamespace

    import jax

    from jbtd3 import parallel

    devices = np.array([SimpleNamespace(process_index=p) for p in (0, 0, 1, 1)], dtype=object)
    layout = parallel.Layout(SimpleNamespace(devices=devices, size=4), seeds=6, padded=8)
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    for me, want in ((0, [0, 1, 2, 3]), (1, [4, 5])):
        monkeypatch.setattr(jax, "process_index", lambda me=me: me)
        assert parallel.own_seeds(layout) == want
    monkeypatch.setattr(jax, "process_count", lambda: 1)
    assert parallel.own_seeds(layout) == list(range(6))


def test_distributed_init_needs_all_three_variables(monkeypatch):
    import jax

    from jbtd3 import parallel

    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(kw))
    full = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "2",
            "JAX_PROCESS_ID": "1"}
    for present in (["JAX_COORDINATOR_ADDRESS"], ["JAX_NUM_PROCESSES", "JAX_PROCESS_ID"], []):
        for k, v in full.items():
            if k in present:
                monkeypatch.setenv(k, v)
            else:
                monkeypatch.delenv(k, raising=False)
        assert parallel.maybe_initialize_distributed() is False
    assert calls == []
    for k, v in full.items():
        monkeypatch.setenv(k, v)
    assert parallel.maybe_initialize_distributed() is True
    assert calls == [{"coordinator_address": "10.0.0.1:1234", "num_processes": 2,
                      "process_id": 1}]
