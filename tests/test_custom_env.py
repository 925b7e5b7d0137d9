"""The user's own env (env=module:factory or env=path/to/file.py:factory): one that
wraps a built-in env trains exactly as the built-in one; Brax and gymnax envs are
adapted as the built-in ones are; every way a spec can fail is a one-line
ConfigError (and a one-line CLI error); the run folder, resume and compare work."""

import hashlib
import json
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import cli, with_keys

from jbtd3 import config, envs
from jbtd3.train import make_train

MODULE = textwrap.dedent('''
    import jax
    import jax.numpy as jnp
    from jbtd3 import envs

    def point():
        """The built-in point env, as a user would hand it over."""
        return envs.point_env()

    POINT = envs.point_env()

    def line():
        """A 1-D point that should stay at 0."""
        def reset(key):
            x = jax.random.uniform(key, (1,), minval=-1.0, maxval=1.0)
            return x, x
        def step(x, a):
            x = jnp.clip(x + 0.1 * jnp.clip(a, -1.0, 1.0), -2.0, 2.0)
            return x, x, -jnp.abs(x[0]), jnp.float32(0.0)
        return envs.Env("line", 1, 1, reset, step)

    def hopper():
        return envs.raw_brax_env("hopper")

    def hopper_wrapped():
        from brax.envs.wrappers.training import EpisodeWrapper
        return EpisodeWrapper(envs.raw_brax_env("hopper"), 1000, 1)

    def cartpole():
        import gymnax
        return gymnax.make("CartPole-v1")

    def cartpole_alone():
        import gymnax
        return gymnax.make("CartPole-v1")[0]

    def pendulum_box():
        import gymnax
        return gymnax.make("Pendulum-v1")

    def number():
        return 3

    def raises():
        raise RuntimeError("no such robot")

    def wrong_size():
        return line()._replace(obs_size=2)

    def vector_reward():
        e = line()
        return e._replace(step=lambda s, a: (*e.step(s, a)[:2], jnp.zeros(2), jnp.float32(0)))

    def growing_state():
        e = line()
        return e._replace(step=lambda s, a: (jnp.concatenate([s, s]), *e.step(s, a)[1:]))

    def numbers_of_other_types():
        """numpy int sizes (np.prod's), an int reward and a bool termination."""
        import numpy as np
        e = line()
        def step(s, a):
            s, obs, r, _ = e.step(s, a)
            return s, obs, jnp.int32(-1), jnp.bool_(False)
        return e._replace(obs_size=np.int64(1), action_size=np.prod((1,)), step=step)

    def traced_branch():
        e = line()
        def reset(key):
            s, obs = e.reset(key)
            if s[0] > 0:  # Python control flow on a traced value
                s = -s
            return s, obs
        return e._replace(reset=reset)

    def three_values():
        e = line()
        return e._replace(step=lambda s, a: e.step(s, a)[:3])

    def obs_dtype_changes():
        e = line()
        return e._replace(step=lambda s, a: (lambda o: (o[0], o[1].astype(jnp.float16),
                                                        *o[2:]))(e.step(s, a)))

    def scalar_sim_state():
        return envs.point_env()._replace(sim_state=lambda s: s[0][0])

    def restore_of_another_shape():
        e = envs.point_env()
        return e._replace(restore=lambda sim: ((sim[:2], sim[:3]), sim))

    def exits():
        raise SystemExit(5)

    def gymnax_wrapped():
        import gymnax
        from gymnax.wrappers.purerl import GymnaxWrapper
        genv, params = gymnax.make("CartPole-v1")
        return GymnaxWrapper(genv), params
''')

# the point env's preset, spelled out: a custom env gets no preset
POINT = {"arch": "tiny", "total_steps": 600, "eval_every": 200, "episode_length": 50,
         "warmup_steps": 100, "eval_episodes": 2}


@pytest.fixture(scope="module")
def user_module(tmp_path_factory):
    folder = tmp_path_factory.mktemp("user")
    (folder / "user_envs.py").write_text(MODULE)
    (folder / "broken_envs.py").write_text("import no_such_package\n")
    # a file that defines a dataclass (it looks its module up in sys.modules) and
    # imports its neighbour
    (folder / "dataclass_envs.py").write_text(textwrap.dedent('''
        import dataclasses
        import user_envs

        @dataclasses.dataclass
        class Settings:
            speed: float = 0.1

        def line():
            return user_envs.line()
    '''))
    return folder


@pytest.fixture
def on_path(user_module, monkeypatch):
    monkeypatch.syspath_prepend(str(user_module))
    return user_module


def test_wrapped_builtin_trains_exactly_as_the_builtin(user_module):
    """The oracle: env=<file>:point is the point env, so the whole training program
    (2 seeds under jit(vmap)) gives bitwise the built-in run's outputs."""
    spec = f"{user_module / 'user_envs.py'}:point"
    outs = []
    for name in ("point", spec):
        cfg = config.resolve({"env": name, **POINT})
        trainer = make_train(cfg)
        _, out = jax.jit(jax.vmap(trainer.train))(jax.random.split(jax.random.PRNGKey(0), 2))
        outs.append(out)
    assert outs[0]["eval_returns"].shape == (2, 4, 2)
    for a, b in zip(jax.tree_util.tree_leaves(outs[0]), jax.tree_util.tree_leaves(outs[1])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_module_form_object_and_no_preset(on_path):
    """module:attr through the import path; an attribute that is an Env (not a
    factory) is taken as is; no env preset applies."""
    env = envs.make_env("user_envs:POINT")
    assert (env.obs_size, env.action_size) == (4, 2)
    cfg = config.resolve({"env": "user_envs:line"})
    assert (cfg.arch, cfg.total_steps, cfg.episode_length) == ("paper", 1_000_000, 1000)
    assert envs.short_name("user_envs:line") == "user_envs.line"
    assert envs.short_name("some/dir/user_envs.py:line") == "user_envs.line"
    assert envs.short_name("hopper") == "hopper"


def test_brax_env_adapted_as_the_builtin(on_path):
    """A raw Brax env from a factory steps as the built-in env at Brax's own solver
    settings (physics=accurate), bias probe included; a wrapped one is refused."""
    mine, builtin = envs.make_env("user_envs:hopper"), envs.make_env("hopper", "accurate")
    assert mine.solver == builtin.solver and mine.restore is not None
    key, action = jax.random.PRNGKey(3), jnp.full(builtin.action_size, 0.3)
    outs = []
    for env in (mine, builtin):
        s, obs = env.reset(key)
        s, obs2, r, term = jax.jit(env.step)(s, action)
        outs.append((obs, obs2, r, term, env.sim_state(s)))
    for a, b in zip(*outs):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(config.ConfigError, match="a wrapped Brax env .*pass the unwrapped"):
        config.resolve({"env": "user_envs:hopper_wrapped"})


@pytest.mark.parametrize("factory", ["cartpole", "cartpole_alone"])
def test_gymnax_env_adapted_as_the_builtin(on_path, factory):
    """gymnax's (env, params) pair or the env alone (its default params) is the
    built-in cartpole: same obs, reward and termination over 30 steps; the dqn
    family only."""
    mine, builtin = envs.make_env(f"user_envs:{factory}"), envs.make_env("cartpole")
    assert mine.discrete and (mine.obs_size, mine.action_size) == (4, 2)
    rows = []
    for env in (mine, builtin):
        s, obs = env.reset(jax.random.PRNGKey(1))
        out = [obs]
        for t in range(30):
            s, obs, r, term = env.step(s, jnp.array([t % 3 == 0, t % 3 != 0], jnp.float32))
            out += [obs, r, term]
        rows.append(out)
    for a, b in zip(*rows):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert config.resolve({"env": f"user_envs:{factory}", "algo": "bdqn"}).algo == "bdqn"
    with pytest.raises(config.ConfigError, match="does not fit .*discrete actions"):
        config.resolve({"env": f"user_envs:{factory}", "algo": "btd3"})


@pytest.mark.parametrize("spec, message", [
    ("user_envs:", "expected module:factory or path/to/file.py:factory"),
    (":line", "expected module:factory"),
    ("no_such_module:f", "importing no_such_module failed .ModuleNotFoundError"),
    ("broken_envs:f", "importing broken_envs failed .ModuleNotFoundError: No module named "
                      "'no_such_package'"),
    ("no_file.py:f", "no file 'no_file.py'"),
    ("user_envs:missing", "user_envs has no 'missing'"),
    ("user_envs:number", "the factory gave a value of type int; expected a jbtd3.envs.Env"),
    ("user_envs:raises", "RuntimeError: no such robot"),
    ("user_envs:wrong_size", r"reset's obs has shape \(1,\) float32; expected \[2\]"),
    ("user_envs:vector_reward", r"step's reward has shape \(2,\) float32; expected a scalar"),
    ("user_envs:growing_state", "step returns a state of another structure, shape or dtype"),
    ("user_envs:traced_branch", "TracerBoolConversionError: Attempted boolean conversion"),
    ("user_envs:exits", "SystemExit: 5"),
    ("user_envs:obs_dtype_changes", "step's obs is float16, reset's float32: they must match"),
    ("user_envs:scalar_sim_state", r"sim_state gives shape \(\) float32; expected one flat"),
    ("user_envs:restore_of_another_shape", "restore gives a state or obs of another"),
    ("user_envs:three_values", r"step returns 3 values; expected \(state, obs, reward, "
                               r"terminated\)"),
    ("user_envs:gymnax_wrapped", "a gymnax wrapper .GymnaxWrapper.; pass the env itself"),
    ("user_envs:pendulum_box", "actions are Box, not Discrete"),
])
def test_bad_specs_are_one_line_config_errors(on_path, spec, message):
    with pytest.raises(config.ConfigError, match=message) as e:
        config.resolve({"env": spec})
    assert "\n" not in str(e.value) and str(e.value).startswith(f"env={spec!r}: ")


def test_accepted_as_the_trainer_takes_them(user_module):
    """No false refusals: numpy int sizes, an int reward, a bool termination; a file
    with a dataclass that imports its neighbour (its folder goes on the path)."""
    env = envs.make_env(f"{user_module / 'user_envs.py'}:numbers_of_other_types")
    assert (type(env.obs_size), type(env.action_size)) == (int, int)
    cfg = config.resolve({"env": f"{user_module / 'user_envs.py'}:numbers_of_other_types",
                          **POINT, "total_steps": 300})
    _, out = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(0))
    assert np.isfinite(np.asarray(out["eval_returns"])).all()
    assert envs.make_env(f"{user_module / 'dataclass_envs.py'}:line").obs_size == 1


def test_file_envs_rebuilt_when_the_file_changes(tmp_path):
    """A relative path names the file of the current folder, and an edited file is
    built again (the cache is keyed by absolute path and modification time)."""
    import os

    src = "from jbtd3 import envs\ndef point():\n    return envs.{}()\n"
    for name, made in (("a", "point_env"), ("b", "pendulum_env")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "e.py").write_text(src.format(made))
    here = os.getcwd()
    try:
        for name, size in (("a", 4), ("b", 3)):
            os.chdir(tmp_path / name)
            assert envs.make_env("e.py:point").obs_size == size
        (tmp_path / "b" / "e.py").write_text(src.format("point_env"))
        os.utime(tmp_path / "b" / "e.py", ns=(0, 10**18))
        assert envs.make_env("e.py:point").obs_size == 4
    finally:
        os.chdir(here)


def test_traits_checks_on_own_env(on_path):
    with pytest.raises(config.ConfigError, match="conv=16 needs grid observations"):
        config.resolve({"env": "user_envs:line", "conv": 16})
    with pytest.raises(config.ConfigError, match="reset_pool=4 with env='user_envs:cartpole'"):
        config.resolve({"env": "user_envs:cartpole", "algo": "dqn", "reset_pool": 4})
    with pytest.raises(config.ConfigError, match="store_sim_state=true with "
                                                 "env='user_envs:line': the env has no"):
        config.resolve({"env": "user_envs:line", "store_sim_state": True})
    assert config.resolve({"env": "user_envs:point", "store_sim_state": True,
                           "reset_pool": 4}).reset_pool == 4
    with pytest.raises(config.ConfigError, match="unknown; allowed: .*or your own env as "
                                                 "module:factory"):
        config.resolve({"env": "hoper"})


def test_cli_run_resume_and_errors(user_module, tmp_path):
    """The way a researcher uses it: a run of the file's env on the CLI (default
    folder named after it, the spec in config.json), extended by resume; a bad
    spec is one line on stderr and exit 2."""
    spec = f"{user_module / 'user_envs.py'}:line"
    args = ("seeds=2", "total_steps=400", "eval_every=200", "episode_length=50",
            "warmup_steps=100", "arch=tiny", "progress=off", "eval_episodes=2")
    r = cli(f"env={spec}", *args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (folder,) = (tmp_path / "runs").iterdir()
    assert folder.name.startswith("user_envs.line-btd3-")
    assert json.loads((folder / "config.json").read_text())["env"] == spec
    source = {"file": str(user_module / "user_envs.py"),
              "sha256": hashlib.sha256((user_module / "user_envs.py").read_bytes()).hexdigest()}
    assert json.loads((folder / "config.json").read_text())["env_source"] == source
    r = cli(f"resume={folder}", "total_steps=800", "progress=off", cwd=tmp_path)
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["env"] == spec and summary["env_steps_per_seed"] == 800
    assert json.loads((folder / "config.json").read_text())["env_source"] == source
    with open(user_module / "user_envs.py", "a") as f:  # the env edited between sessions
        f.write("\nEDITED = True\n")
    now = hashlib.sha256((user_module / "user_envs.py").read_bytes()).hexdigest()
    r = cli(f"resume={folder}", "total_steps=1000", "progress=off", cwd=tmp_path)
    assert r.returncode == 0 and [line for line in r.stderr.splitlines() if "warning" in line] == [
        f"jbtd3: warning: {user_module / 'user_envs.py'} has changed since {folder} started "
        f"(sha256 {source['sha256'][:12]} then, {now[:12]} now), so the resumed part trains "
        "on another env than the one before"], r.stderr
    (user_module / "user_envs.py").write_text(MODULE)  # (the module's other tests)
    assert json.loads((folder / "config.json").read_text())["env_source"] == source
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (user_module / "user_envs_moved.py").write_text(MODULE)
    r = cli("env=user_envs_moved:line", *args, "out=runs/moved", cwd=user_module)
    assert r.returncode == 0, r.stderr
    moved = user_module / "runs" / "moved"
    assert json.loads((moved / "config.json").read_text())["env_source"]["file"] == str(
        user_module / "user_envs_moved.py")  # a module's file
    missing = ("the run's own env does not build here: env='user_envs_moved:line': importing "
               "user_envs_moved failed (ModuleNotFoundError: No module named "
               "'user_envs_moved') ({} from the folder the run started in, or put its module "
               "on PYTHONPATH)")
    r = cli(f"resume={moved}", "total_steps=800", cwd=elsewhere)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"jbtd3: error: resume='{moved}': " + missing.format("run")]
    r = cli(moved, module="jbtd3.render", cwd=elsewhere)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "jbtd3.render: error: " + missing.format("render")]
    r = cli(moved, module="jbtd3.render", cwd=user_module)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "jbtd3.render: error: env='user_envs_moved:line' is your own env but not a Brax env: "
        "render draws MuJoCo models (Brax envs) only"]
    r = cli(f"env={user_module / 'user_envs.py'}:raises", *args, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"jbtd3: error: env='{user_module / 'user_envs.py'}:raises': RuntimeError: "
        "no such robot"]


def test_readme_example_runs(tmp_path):
    """The README's "Your own env" example, as written there: its my_env.py and its
    command (fewer steps), from the folder holding the file."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("### Your own env", 1)[1].split("\n### ", 1)[0]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert code.startswith("# my_env.py")
    (tmp_path / "my_env.py").write_text(code)
    command = section.split("```\npython -m jbtd3.run ", 1)[1].split("\n", 1)[0].split()
    r = cli(*with_keys(command, "total_steps=2000", "seeds=2", "progress=off"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (folder,) = (tmp_path / "runs").iterdir()
    assert folder.name.startswith("my_env.line-btd3-")
    assert json.loads((folder / "summary.json").read_text())["env_steps_per_seed"] == 2000
