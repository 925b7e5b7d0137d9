"""Safe failure: one seed's state is made NaN mid-run (by wrapping the compiled
chunk program, no product hook); the CLI names the seed and the env step, the
other seeds go on, the summary covers the finite seeds, and the last checkpoint
written before the failure is kept, untouched, with finite values for that seed."""

import hashlib
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbtd3 import logio, parallel, resolve
from jbtd3 import run as run_mod
from jbtd3.train import make_train

# point env: 500 env steps per chunk, one evaluation slot (no lag), 6 training
# chunks + 1 final evaluation call; evaluations at 0, 500, ..., 3000.
FAST = ["env=point", "total_steps=3000", "eval_every=500", "warmup_steps=500",
        "buffer_size=5000", "tensorboard=false"]
E = 500


def poison(state, seed):
    """Seed `seed`'s critic parameters become NaN."""
    critic = jax.tree_util.tree_map(lambda x: x.at[seed].set(jnp.nan), state.agent.critic)
    return state._replace(agent=state.agent._replace(critic=critic))


def inject_nan(monkeypatch, seed, call, when):
    """Wrap parallel.programs so the compiled chunk poisons `seed` at call
    `call`: 'before' the call runs (its losses go NaN) or in its 'after'put (as
    if the chunk's last gradient step blew up while its losses were finite)."""
    real = parallel.programs

    def programs(trainer, layout):
        init, chunk = real(trainer, layout)

        class Lowered:
            def __init__(self, lowered):
                self.lowered = lowered

            def compile(self):
                compiled = self.lowered.compile()

                def call_chunk(state, index):
                    if when == "before" and int(index) == call:
                        state = poison(state, seed)
                    state, m, ret = compiled(state, index)
                    if when == "after" and int(index) == call:
                        state = poison(state, seed)
                    return state, m, ret

                return call_chunk

        class Chunk:
            def lower(self, *args):
                return Lowered(chunk.lower(*args))

        return init, Chunk()

    monkeypatch.setattr(parallel, "programs", programs)


def file_hashes(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def seed_finite(tree, s):
    return all(np.all(np.isfinite(np.asarray(x)[s])) for x in jax.tree_util.tree_leaves(tree)
               if jnp.issubdtype(x.dtype, jnp.floating))


def float_constant(name):
    raise AssertionError(f"summary.json holds a bare {name}: not strict JSON")


@pytest.mark.parametrize("when,call,ckpt_every,seeds", [
    ("before", 3, 1, 3),   # losses of chunk 3 go NaN; checkpoints after every evaluation
    ("after", 2, 1, 2),    # chunk 2 ends with NaN parameters but finite losses
    ("before", 1, 20, 2),  # no periodic checkpoint yet: the initial one is kept
])
def test_one_seed_goes_nan(tmp_path, monkeypatch, capsys, when, call, ckpt_every, seeds):
    bad, out = 1, tmp_path / "run"
    bad_step = (call + 1) * E  # env steps trained when the chunk that failed ended
    kept_step = call * E if ckpt_every == 1 else 0  # steps of the last checkpoint before
    inject_nan(monkeypatch, bad, call, when)
    snapshot = {}
    real_keep = logio.keep_last_finite

    def keep(folder):  # what the folder held when the failure was noticed
        snapshot.update(file_hashes(folder))
        snapshot["metrics"] = (folder / "metrics.jsonl").read_text()
        return real_keep(folder)

    monkeypatch.setattr(logio, "keep_last_finite", keep)
    rc = run_mod.main([*FAST, f"seeds={seeds}", f"checkpoint_every={ckpt_every}",
                       f"out={out}"])
    text = capsys.readouterr()
    assert rc == 0, text.err

    # the run says which seed and when, once, and names the kept checkpoint
    warnings = [ln for ln in text.err.splitlines() if "warning" in ln]
    assert len(warnings) == 1, text.err
    assert f"seed {bad} " in warnings[0] and f"env step {bad_step}" in warnings[0]
    assert "checkpoint_last_finite" in warnings[0] and f"env step {kept_step})" in warnings[0]
    assert "Traceback" not in text.err
    assert any(ln.startswith("step ") for ln in text.out.splitlines())  # auto, no tty: lines

    # every seed's metrics are complete; the other seeds' stay finite
    rows = logio.read_metrics(out)
    steps = list(range(0, 3000 + 1, E))
    assert sorted((r["seed"], r["env_step"]) for r in rows) == [
        (s, t) for s in range(seeds) for t in steps]
    keys = ("eval_return", "critic_loss", "actor_loss", "q_mean", "beta")
    for r in rows:
        vals = [r[k] for k in keys if k in r]
        assert len(vals) == (1 if r["env_step"] == 0 else len(keys))
        if r["seed"] != bad or r["env_step"] < bad_step:
            assert all(math.isfinite(v) for v in vals), r
    failed = next(r for r in rows if r["seed"] == bad and r["env_step"] == bad_step + E)
    assert not math.isfinite(failed["critic_loss"])

    # summary: the failure recorded, the Table 1 statistic over the finite seeds
    raw = json.loads((out / "summary.json").read_text(), parse_constant=float_constant)
    assert raw["per_seed_final"][bad] is None  # strict JSON: the NaN is written null
    summary = logio.read_summary(out)
    assert math.isnan(summary["per_seed_final"][bad]) and math.isnan(summary["final_mean"])
    assert summary["non_finite_seeds"] == {str(bad): bad_step}
    good = [s for s in range(seeds) if s != bad]
    best = [max(r["eval_return"] for r in rows if r["seed"] == s) for s in good]
    assert summary["table1_mean_finite_seeds"] == pytest.approx(np.mean(best))
    assert summary["table1_std_finite_seeds"] == pytest.approx(np.std(best))
    assert f"over the {len(good)} finite seed{'s' * (len(good) != 1)}: max eval" in text.out

    # the kept checkpoint is the one written before the failure, finite for that
    # seed; the final checkpoint holds the NaN
    cfg = resolve({"env": "point", "seeds": seeds, "total_steps": 3000, "eval_every": E,
                   "warmup_steps": 500, "buffer_size": 5000})
    like = jax.jit(jax.vmap(make_train(cfg).init))(parallel.seed_keys(0, seeds))
    state, progress = logio.load_checkpoint(out, like, "checkpoint_last_finite")
    assert min(progress["next_call"], cfg.num_chunks) * E == kept_step
    assert progress["bad_seeds"] == {}
    for s in range(seeds):
        assert seed_finite(state.agent, s)
    final, _ = logio.load_checkpoint(out, like)
    assert not seed_finite(final.agent.critic, bad)
    assert all(seed_finite(final.agent, s) for s in good)

    # nothing written before the failure was overwritten: metrics only appended,
    # config unchanged, the kept copy byte-identical to the checkpoint of then
    assert (out / "metrics.jsonl").read_text().startswith(snapshot["metrics"])
    assert file_hashes(out)["config.json"] == snapshot["config.json"]
    then = {k[len("checkpoint/"):]: v for k, v in snapshot.items()
            if k.startswith("checkpoint/")}
    assert then and file_hashes(out / "checkpoint_last_finite") == then


FAULTY_ENV = '''
import jax.numpy as jnp
from jbtd3 import envs


def point():
    """point, but a step with action[0] above 0.98 blows the simulator up: the state
    and the observation go NaN (as MJX's does under too coarse a solver)."""
    env = envs.point_env()

    def step(state, action):
        state, obs, reward, terminated = env.step(state, action)
        blown = action[0] > 0.98
        state = tuple(jnp.where(blown, jnp.nan, x) for x in state)
        return state, jnp.where(blown, jnp.nan, obs), reward, terminated

    return env._replace(step=step)


def point_edge():
    """point, but a step that ends with x beyond 0.9 blows up (whatever the policy:
    greedy envs hit it too, at ~5% of their starts)."""
    env = envs.point_env()

    def step(state, action):
        state, obs, reward, terminated = env.step(state, action)
        blown = state[0][0] > 0.9
        state = tuple(jnp.where(blown, jnp.nan, x) for x in state)
        return state, jnp.where(blown, jnp.nan, obs), reward, terminated

    return env._replace(step=step)
'''


def test_a_training_env_of_nan_physics_is_survived_and_counted(tmp_path, capsys, monkeypatch):
    """A training env whose simulator goes NaN (random warm-up actions hit the
    fault, ~1% of steps) ends that episode and stores nothing non-finite: both seeds
    stay finite and learn on, the rows count the faulted steps (train_faults), one
    warning per seed names the first of them, and the summary sums them."""
    (tmp_path / "faulty.py").write_text(FAULTY_ENV)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    rc = run_mod.main(["env=faulty.py:point", "seeds=2", "total_steps=3000", "eval_every=500",
                       "warmup_steps=500", "buffer_size=5000", "tensorboard=false",
                       f"out={out}"])
    text = capsys.readouterr()
    assert rc == 0, text.err
    rows = [r for r in logio.read_metrics(out) if "train_faults" in r]
    faults = {s: sum(r["train_faults"] for r in rows if r["seed"] == s) for s in (0, 1)}
    assert all(n > 0 for n in faults.values()), faults
    summary = logio.read_summary(out)
    assert not summary.get("non_finite_seeds"), summary.get("non_finite_seeds")
    assert "non-finite losses" not in text.err
    assert all(logio.trained_finitely(r) for r in rows if r["env_step"] > 500), rows
    assert all(np.isfinite(x) for x in summary["per_seed_max"] + summary["per_seed_final"])
    warnings = [ln for ln in text.err.splitlines() if "gave non-finite or out-of-bound" in ln]
    assert len(warnings) == 2, text.err
    for s in (0, 1):
        first = next(r for r in rows if r["seed"] == s and r["train_faults"])
        line = next(ln for ln in warnings if f"seed {s}: " in ln)
        assert (f"seed {s}: {first['train_faults']} training env step"
                f"{'s' * (first['train_faults'] != 1)} by env step {first['env_step']} "
                f"gave non-finite or out-of-bound") in line, line
    assert summary["train_faults"] == {str(s): n for s, n in faults.items()}
    assert f"seed 0 {faults[0]}, seed 1 {faults[1]}" in text.out
    assert "Traceback" not in text.err


def test_greedy_probe_faults_are_counted_apart(tmp_path, capsys, monkeypatch):
    """beta_pairs=greedy: the greedy envs' faults are counted in their own rows'
    probe_faults (the training envs' stay train_faults), warned once per seed and
    summed in the summary; a run without greedy envs has no probe_faults at all."""
    (tmp_path / "faulty.py").write_text(FAULTY_ENV)
    monkeypatch.chdir(tmp_path)
    common = ["env=faulty.py:point_edge", "seeds=2", "total_steps=3000", "eval_every=500",
              "warmup_steps=500", "buffer_size=5000", "tensorboard=false"]
    rc = run_mod.main(common + ["beta_pairs=greedy", f"out={tmp_path / 'greedy'}"])
    text = capsys.readouterr()
    assert rc == 0, text.err
    rows = [r for r in logio.read_metrics(tmp_path / "greedy") if "train_faults" in r]
    assert all("probe_faults" in r for r in rows), rows
    probe = {s: sum(r["probe_faults"] for r in rows if r["seed"] == s) for s in (0, 1)}
    assert all(n > 0 for n in probe.values()), probe
    summary = logio.read_summary(tmp_path / "greedy")
    assert summary["probe_faults"] == {str(s): n for s, n in probe.items()}
    warnings = [ln for ln in text.err.splitlines() if "greedy-probe (beta_pairs=greedy) env" in ln]
    assert len(warnings) == 2, text.err
    for s in (0, 1):
        first = next(r for r in rows if r["seed"] == s and r["probe_faults"])
        assert any(f"seed {s}: {first['probe_faults']} greedy-probe" in ln and
                   f"by env step {first['env_step']} " in ln for ln in warnings), warnings
    assert f"(beta_pairs=greedy) with non-finite or out-of-bound (fault_bound) observations or " \
           f"rewards: seed 0 {probe[0]}, seed 1 {probe[1]}\n" in text.out
    assert all(np.isfinite(x) for x in summary["per_seed_max"] + summary["per_seed_final"])
    assert "Traceback" not in text.err

    rc = run_mod.main(common + [f"out={tmp_path / 'replay'}"])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert not any("probe_faults" in r for r in logio.read_metrics(tmp_path / "replay"))
    assert "probe_faults" not in logio.read_summary(tmp_path / "replay")
    assert "greedy-probe" not in text.err + text.out
