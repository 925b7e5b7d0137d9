"""jbtd3.grid's pure pieces (the figure scripts' command line, summary and members),
without training: tests/test_experiments.py runs the scripts end to end."""

import jax
import numpy as np
import pytest

from jbtd3 import grid, parallel, resolve


def parse(*argv, **extra):
    return grid.parse(list(argv), "a grid", "unused-default-out", **extra)


def test_env_key_names_the_env_without_envs(tmp_path):
    args, cfgs = parse("env=point", "seeds=3", "compile_cache=off", "--out", str(tmp_path / "o"))
    assert list(cfgs) == ["point"] and cfgs["point"].env == "point"
    assert cfgs["point"].seeds == 3 and args.overrides["env"] == "point"
    _, cfgs = parse("compile_cache=off", "--out", str(tmp_path / "o"))
    assert list(cfgs) == ["hopper"]  # the default
    with pytest.raises(SystemExit):  # both: refused (before, --envs won silently)
        parse("env=point", "--envs", "pendulum,point", "compile_cache=off",
              "--out", str(tmp_path / "o"))


def test_force_writes_into_a_non_empty_out(tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "results.json").write_text("{}")
    with pytest.raises(SystemExit) as e:
        parse("env=point", "compile_cache=off", "--out", str(out))
    assert e.value.code == 2 and "use --force" in capsys.readouterr().err
    args, cfgs = parse("env=point", "compile_cache=off", "--out", str(out), "--force")
    assert args.force and list(cfgs) == ["point"]
    assert (out / "results.json").read_text() == "{}"


def test_a_compile_cache_that_cannot_be_made(tmp_path, capsys, monkeypatch):
    """An explicit compile_cache folder that cannot be made is refused (one line,
    exit 2); auto's default that cannot be made is a note, and the grid goes on."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(SystemExit) as e:
        parse("env=point", f"compile_cache={afile / 'sub'}", "--out", str(tmp_path / "o1"))
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1, err
    assert f"compile_cache={str(afile / 'sub')!r}: cannot make its folder" in err[0]
    assert not (tmp_path / "o1").exists()  # refused before the output folder is made
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(afile / "sub"))
    _, cfgs = parse("env=point", "--out", str(tmp_path / "o2"))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "note: no compilation cache" in err[0], err
    assert list(cfgs) == ["point"] and (tmp_path / "o2").is_dir()


def test_summary_head_lists_every_env(tmp_path):
    one = {"device": "cpu", "command": "python x.py"}
    records = {"point": {"members": 4, "env_steps": 2000, "wall_s": 3.2, **one},
               "pendulum": {"members": 6, "env_steps": 12000, "wall_s": 41.0, **one}}
    drawn = []
    text = grid.save(tmp_path, "pendulum", records, "A figure", ["| t |"],
                     lambda recs, path: drawn.append((list(recs), path.write_text(path.name))),
                     "fig.png")
    assert text == ("A figure on cpu (point: 4 members, 2,000 steps, 3 s, "
                    "pendulum: 6 members, 12,000 steps, 41 s); `python x.py`\n\n| t |\n")
    assert (tmp_path / "summary.md").read_text() == text
    assert (tmp_path / "pendulum" / "results.json").is_file()
    assert not (tmp_path / "point").exists()  # only the env saved now is written
    assert drawn == [(["point", "pendulum"], len(".fig.png.part.png"))]  # drawn beside it,
    assert (tmp_path / "fig.png").read_text() == ".fig.png.part.png"   # then moved in place
    records["point"]["device"] = "NVIDIA H200"  # joined from two calls: each env its own
    text = grid.save(tmp_path, None, records, "A figure", ["| t |"],
                     lambda recs, path: path.write_text("png"), "fig.png")
    assert text.splitlines()[0] == (
        "A figure (point: 4 members, 2,000 steps, 3 s, on NVIDIA H200, `python x.py`; "
        "pendulum: 6 members, 12,000 steps, 41 s, on cpu, `python x.py`)")


class _Stop(Exception):
    pass


def test_run_grid_members_get_their_setting_and_the_runs_seed_keys(monkeypatch):
    """The members' init input (seed key, beta0, beta_lr, normalized step), caught
    before anything compiles: settings x seeds, setting-major; each setting's seed
    s has the key of seed s of `jbtd3.run` (fold_in(PRNGKey(seed), s)); a setting
    without its own beta_step takes the Config's."""
    seen = {}

    def programs(trainer, layout):
        def init(inputs):
            seen["inputs"] = inputs
            raise _Stop

        return init, None

    monkeypatch.setattr(parallel, "programs", programs)
    settings = [("a", 0.1, 0.0), ("b", 0.2, 1e-3, "normalized"), ("c", 0.3, 2e-3, "literal")]
    for default, norm in (("normalized", [True, True, False]), ("literal", [False, True, False])):
        cfg = resolve({"env": "point", "seed": 3, "seeds": 2, "beta_step": default})
        with pytest.raises(_Stop):
            grid.run_grid(cfg, settings, seeds=2, log=lambda *a: None)
        keys, beta0, lr, nz = (np.asarray(x) for x in seen["inputs"])
        np.testing.assert_array_equal(nz, np.repeat(norm, 2))
        np.testing.assert_allclose(beta0, [0.1, 0.1, 0.2, 0.2, 0.3, 0.3])
        np.testing.assert_allclose(lr, [0.0, 0.0, 1e-3, 1e-3, 2e-3, 2e-3])
        seed_key = [np.asarray(jax.random.fold_in(jax.random.PRNGKey(3), s)) for s in (0, 1)]
        np.testing.assert_array_equal(keys, np.stack(seed_key * 3))
