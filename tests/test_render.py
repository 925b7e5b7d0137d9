"""`python -m jbtd3.render`: rollout, MuJoCo video, Brax viewer page (offline), CLI.

The MJX tests share one run folder: a hopper train state of 2 seeds with randomly
initialized actors, written by `logio.save_checkpoint` as a run writes it (the rest of
the state is zeros: rendering reads only the actor). The rollout program compiles
once for the tests' env (`hopper_env`) and once for the CLI's. The browser test
drives Debian's headless Chromium against the page served from localhost with
the local script copies of `make viewer-assets`; it skips where Chromium or those
copies are missing.
"""

import functools
import http.server
import json
import math
import os
import shutil
import subprocess
import threading

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from jbtd3 import envs, logio, networks, render, resolve
from jbtd3.train import make_train

EPISODE = 120  # the run's episode_length: the rollout's cap


# ---------------------------------------------------------------- fast checks
def test_choose_gl():
    env = {}
    gl = render.choose_gl(env)
    assert gl == env["MUJOCO_GL"] == ("egl" if os.path.exists("/dev/nvidiactl") else "osmesa")
    assert render.choose_gl({"MUJOCO_GL": " EGL "}) == "egl"
    with pytest.raises(render.RenderError, match="MUJOCO_GL='vulkan'"):
        render.choose_gl({"MUJOCO_GL": "vulkan"})


def test_frame_stride_and_best_seed():
    assert render.frame_stride(0.008, 30) == 4  # hopper: 125 steps/s -> 31 fps
    assert render.frame_stride(0.05, 30) == 1
    rows = [{"seed": s, "env_step": step, "eval_return": r}
            for step, rs in ((0, (5, 1, 0)), (100, (1, 3, 2)), (200, (9, 0)))
            for s, r in enumerate(rs)]
    assert render.best_seed(rows, 3) == 1  # step 200 lacks seed 2: step 100 decides
    with pytest.raises(render.RenderError):
        render.best_seed([], 2)
    diverged = [{"seed": 0, "env_step": 0, "eval_return": float("nan")},
                {"seed": 1, "env_step": 0, "eval_return": -5.0}]
    assert render.best_seed(diverged, 2) == 1  # a NaN seed is never "best"
    with pytest.raises(render.RenderError, match="non-finite"):
        render.best_seed(diverged[:1], 1)
    # seed 1 named in summary.json's non_finite_seeds: its 3.0 at step 100 may be a
    # NaN policy's return in an env that never ends; seed 2 is the best of the rest
    assert render.best_seed(rows, 3, diverged={1}) == 2
    with pytest.raises(render.RenderError, match="every seed diverged"):
        render.best_seed(rows, 3, diverged={0, 1, 2})


def test_out_that_is_a_file_is_refused_before_the_rollout(tmp_path):
    (tmp_path / "afile").write_text("mine")
    with pytest.raises(render.RenderError, match="is a file, not a folder"):
        render.write_plan(tmp_path / "afile", ["seed0.gif"], {}, force=True)
    assert (tmp_path / "afile").read_text() == "mine"


def test_page_template_and_import_map():
    scene = json.dumps({"geoms": {}, "states": {"x": []}})
    for local in (True, False):
        page = render.page_html(scene, "a <b> title", local)
        assert "{{" not in page and "a &lt;b&gt; title" in page
        imports = json.loads(page.split('type="importmap">')[1].split("</script>")[0])["imports"]
        assert set(imports) == {"three", "three/addons/", "lilgui", "viewer"}
        assert imports["viewer"] == "./js/brax/viewer.js"
        urls = list(imports.values()) + [page.split('<script src="')[1].split('"')[0]]
        assert all(u.startswith("./js/") for u in urls) == local
        assert any("three@0.150.1" in u for u in urls) != local


def test_viewer_files():
    brax_only = render.viewer_files(None)
    assert set(brax_only) >= {"brax/viewer.js", "brax/system.js", "brax/animator.js"}
    assets = render.find_assets()
    if assets is None:
        pytest.skip("no viewer assets: run `make viewer-assets`")
    files = render.viewer_files(assets)
    assert "three/examples/jsm/controls/OrbitControls.js" in files
    for rel in render.NPM_FILES.values():
        assert rel.endswith("/") or rel in files
    assert all(p.is_file() for p in files.values())


def test_write_mp4(tmp_path):
    ffmpeg = render.find_ffmpeg()
    if ffmpeg is None:
        pytest.skip("no ffmpeg binary (apt-get install ffmpeg or pip install imageio-ffmpeg)")
    frames = np.random.default_rng(0).integers(0, 255, (10, 48, 64, 3), dtype=np.uint8)
    render.write_mp4(tmp_path / "a.mp4", frames, 25.0, ffmpeg)
    assert (tmp_path / "a.mp4").read_bytes()[4:8] == b"ftyp"


def cli(*args):
    return helpers.cli(*args, module="jbtd3.render", timeout=300)


def test_cli_errors(tmp_path, capsys):
    r = cli(tmp_path / "nothing")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "not a run folder" in r.stderr
    toy = tmp_path / "point"
    toy.mkdir()
    logio.write_config(toy, resolve({"env": "point"}))
    (toy / "checkpoint" / "state").mkdir(parents=True)
    assert render.main([str(toy)]) == 2
    assert "env='point' has no MuJoCo model" in capsys.readouterr().err
    assert render.main([str(toy), "--width", "0"]) == 2
    for bad in (["--fps", "nan"], ["--fps", "inf"], ["--width", "100000"],
                ["--height", "100000"]):  # (refused before any rollout)
        with pytest.raises(render.RenderError, match=r"--fps > 0 \(finite\)"):
            render.check_args(render.parse_args([str(toy), *bad]))


# ---------------------------------------------------------------- MJX hopper
@functools.lru_cache(maxsize=None)
def gl_error() -> str | None:
    """Why MuJoCo's renderer cannot start here (None if it can)."""
    try:
        render.check_gl(os.environ.get("MUJOCO_GL", "osmesa"))
    except render.RenderError as e:
        return str(e)
    return None


def need_gl():
    if gl_error():
        pytest.skip(gl_error())


@pytest.fixture(scope="module")
def hopper_env():
    """One env object for the tests, so that their rollouts share one program."""
    return envs.make_env("hopper", "fast")


@pytest.fixture(scope="module")
def hopper_run(tmp_path_factory, hopper_env):
    """(folder, cfg, actors [2 seeds]): a run folder as `jbtd3.run` leaves it."""
    folder = tmp_path_factory.mktemp("run") / "hopper"
    folder.mkdir()
    cfg = resolve({"env": "hopper", "seeds": 2, "arch": "tiny", "buffer_size": 5000,
                   "warmup_steps": 1000, "episode_length": EPISODE, "out": str(folder)})
    assert cfg.physics == "fast"
    env = hopper_env
    keys = jax.random.split(jax.random.PRNGKey(0), cfg.seeds)
    abstract = jax.eval_shape(jax.vmap(make_train(cfg, env).init), keys)
    state = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), abstract)
    actors = jax.vmap(lambda k: networks.actor_init(
        k, env.obs_size, env.action_size, cfg.hidden))(jax.random.split(jax.random.PRNGKey(7), 2))
    state = state._replace(agent=state.agent._replace(actor=actors))
    logio.write_config(folder, cfg)
    logio.save_checkpoint(folder, state, {"next_call": 1})
    writer = logio.MetricsWriter(folder)
    writer.write([{"seed": s, "env_step": 0, "eval_return": r} for s, r in enumerate((10.0, 20.0))])
    writer.close()
    return folder, cfg, actors


@pytest.mark.slow
def test_load_actor_of_one_seed(hopper_run, hopper_env):
    folder, cfg, actors = hopper_run
    env = hopper_env
    got = render.load_actor(folder, cfg, env, 1)
    want = jax.tree_util.tree_map(lambda x: x[1], actors)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_rollout_and_video(hopper_run, hopper_env, tmp_path):
    need_gl()
    folder, cfg, actors = hopper_run
    env = hopper_env
    actor = jax.tree_util.tree_map(lambda x: x[0], actors)
    roll = render.rollout(env, actor, jax.random.PRNGKey(0), EPISODE)
    t = roll.steps
    assert 0 < t <= EPISODE and roll.qpos.shape == (t + 1, 6) and roll.xpos.shape == (t + 1, 4, 3)
    assert np.all(np.isfinite(roll.qpos)) and np.abs(np.diff(roll.qpos[:, 0])).sum() > 0
    sys_, dt = render.brax_scene(env)
    stride = render.frame_stride(dt, 30)
    frames = render.render_frames(sys_.mj_model, roll.qpos[::stride], roll.qvel[::stride],
                                  160, 120)
    assert frames.shape == (math.ceil((t + 1) / stride), 120, 160, 3)
    assert frames.dtype == np.uint8 and min(f.std() for f in frames) > 10  # not blank
    assert np.abs(frames[0].astype(int) - frames[-1]).mean() > 0.5  # the hopper moved
    render.write_gif(tmp_path / "a.gif", frames, 30)
    with Image.open(tmp_path / "a.gif") as gif:
        assert gif.n_frames == len(frames) and gif.size == (160, 120)


@pytest.mark.slow
def test_a_diverged_policy_is_refused_not_drawn(hopper_run, hopper_env):
    """A NaN actor makes the physics NaN at the first step (the episode would never
    terminate): one RenderError, no frames of NaN poses."""
    _, _, actors = hopper_run
    nan_actor = jax.tree_util.tree_map(lambda x: np.full_like(x[0], np.nan), actors)
    with pytest.raises(render.RenderError, match=r"non-finite values .* at its first step"):
        render.rollout(hopper_env, nan_actor, jax.random.PRNGKey(0), EPISODE)


@pytest.mark.slow
def test_a_reward_beyond_the_runs_fault_bound_cuts_the_rollout(hopper_run, hopper_env):
    """A finite actor whose hopper rewards (about 1 a step) are all beyond a bound
    of 1e-6 is refused at the first step; at the bound of 0 (off) it rolls out;
    with a bound between its first and later rewards it is cut where one passes."""
    _, _, actors = hopper_run
    actor = jax.tree_util.tree_map(lambda x: x[0], actors)
    with pytest.raises(render.RenderError, match=r"fault_bound\) at its first step"):
        render.rollout(hopper_env, actor, jax.random.PRNGKey(0), EPISODE, 1e-6)
    full = render.rollout(hopper_env, actor, jax.random.PRNGKey(0), EPISODE)
    assert not full.cut_non_finite and full.steps > 1
    first = abs(float(full.reward[0]))
    over = np.flatnonzero(np.abs(full.reward) > first)
    assert len(over) > 0  # (hopper's rewards vary from step to step)
    cut = render.rollout(hopper_env, actor, jax.random.PRNGKey(0), EPISODE, first)
    assert cut.cut_non_finite and cut.steps == int(over[0])  # before the first larger one


@pytest.fixture(scope="module")
def rendered(hopper_run):
    """The CLI on the run folder (in-process, so the rollout program is reused);
    only the page where MuJoCo's renderer cannot start."""
    folder, cfg, _ = hopper_run
    only = ["--only", "html"] if gl_error() else []
    code = render.main([str(folder), "--seed-index", "best", "--format", "gif",
                        "--width", "320", "--height", "240", *only])
    assert code == 0
    return folder / "render"


@pytest.mark.slow
def test_cli_page_of_the_best_seed(rendered):
    """Runs without a GL library too: the page of seed 1 (the best last evaluation),
    its actor read from the checkpoint through logio."""
    page = (rendered / "seed1.html").read_text()
    assert "btd3 on hopper, seed 1: return" in page
    assert (rendered / "js" / "brax" / "viewer.js").is_file()


@pytest.mark.slow
def test_cli_writes_video_and_page(hopper_run, hopper_env, rendered, capsys, monkeypatch,
                                   tmp_path):
    need_gl()
    folder, cfg, actors = hopper_run
    env = hopper_env
    roll = render.rollout(env, jax.tree_util.tree_map(lambda x: x[1], actors),
                          jax.random.PRNGKey(0), EPISODE)  # seed 1 is the best
    stride = render.frame_stride(render.brax_scene(env)[1], 30)
    with Image.open(rendered / "seed1.gif") as gif:
        assert gif.n_frames == math.ceil((roll.steps + 1) / stride) and gif.size == (320, 240)
        gif.seek(gif.n_frames // 2)
        assert np.asarray(gif.convert("RGB")).std() > 10
    page = (rendered / "seed1.html").read_text()
    assert f"in {roll.steps} steps" in page
    assert (rendered / "js" / "brax" / "viewer.js").is_file()
    # nothing is overwritten without --force
    before = (rendered / "seed1.gif").stat().st_mtime_ns
    assert render.main([str(folder), "--seed-index", "1", "--format", "gif"]) == 2
    assert "already exists; pass --force" in capsys.readouterr().err
    assert (rendered / "seed1.gif").stat().st_mtime_ns == before
    assert render.main([str(folder), "--seed-index", "1", "--only", "html", "--force"]) == 0
    # without the npm copies: the page loads them from Brax's CDN, and the CLI says so
    monkeypatch.setenv(render.ASSETS_ENV, str(tmp_path / "none"))
    capsys.readouterr()
    assert render.main([str(folder), "--only", "html", "--out", str(tmp_path)]) == 0
    assert "make viewer-assets" in capsys.readouterr().out
    assert "https://unpkg.com/three@0.150.1/" in (tmp_path / "seed0.html").read_text()
    assert sorted(p.name for p in (tmp_path / "js").iterdir()) == ["brax"]


class QuietHandler(http.server.SimpleHTTPRequestHandler):
    seen: list = []

    def log_message(self, *args):
        pass

    def log_request(self, code="-", size="-"):
        self.seen.append((self.path, int(code)))


def screenshot(folder, page, out, user_data):
    """Serve `folder` on a free localhost port; headless Chromium's screenshot of
    `page` as an RGB array, and the (path, status) of every request."""
    seen = []
    handler = type("Handler", (QuietHandler,), {"seen": seen})
    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(handler, directory=str(folder)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        port = server.server_address[1]
        subprocess.run([
            BROWSER, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            f"--user-data-dir={user_data}", "--window-size=800,600",
            "--virtual-time-budget=10000", f"--screenshot={out}",
            f"http://127.0.0.1:{port}/{page}"], capture_output=True, timeout=120)
    finally:
        server.shutdown()
        server.server_close()
    with Image.open(out) as im:
        return np.asarray(im.convert("RGB")).astype(int), seen


BROWSER = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.slow
def test_page_draws_in_chromium(rendered, tmp_path):
    if BROWSER is None:
        pytest.skip("no Chromium (Debian: apt-get install chromium)")
    if render.find_assets() is None:
        pytest.skip("no local three.js/lil-gui/pako: run `make viewer-assets` (npm)")
    page = (rendered / "seed1.html").read_text()
    assert "https://" not in page.split("<body>")[0]  # every script is local
    shot, seen = screenshot(rendered, "seed1.html", tmp_path / "page.png", tmp_path / "ud1")
    assert ("/js/three/build/three.module.js", 200) in seen
    assert all(code == 200 for _, code in seen), seen
    # The same page without its scripts: no scene is drawn.
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(rendered / "seed1.html", bare)
    empty, _ = screenshot(bare, "seed1.html", tmp_path / "empty.png", tmp_path / "ud2")
    top = slice(0, 500)  # above the caption
    colours = len(np.unique(shot[top].reshape(-1, 3), axis=0))
    assert shot[top].std() > 10 and colours > 50, (shot[top].std(), colours)
    assert empty[top].std() < 1
    assert np.abs(shot[top] - empty[top]).mean() > 20


@pytest.mark.slow
def test_load_actor_of_a_group_runs_algorithm(hopper_env, tmp_path):
    """An algorithm of a group run (algo=btd3,td3: <out>/<algo>, the checkpoint in
    <out>, members algorithm-major) renders its own seeds' actors."""
    env, folder = hopper_env, tmp_path / "group"
    over = {"env": "hopper", "seeds": 2, "arch": "tiny", "buffer_size": 5000,
            "warmup_steps": 1000, "episode_length": EPISODE}
    cfgs = {a: resolve({**over, "algo": a}) for a in ("btd3", "td3")}
    actors = helpers.fake_group_run(folder, cfgs, env)
    assert logio.checkpoint_home(folder / "td3") == (folder, 2)
    with pytest.raises(render.RenderError, match="holds a group run"):
        render.read_config(folder)
    assert render.read_config(folder / "td3").algo == "td3"
    got = render.load_actor(folder / "td3", cfgs["td3"], env, 1)
    for a, b in zip(jax.tree_util.tree_leaves(got),
                    jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[3], actors))):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_cli_renders_your_own_brax_env(hopper_run, tmp_path, capsys):
    """A run of env=path/to/file.py:factory on a Brax env renders as a built-in one
    (its System from Env.brax); the page names the spec."""
    folder, cfg, _ = hopper_run
    (tmp_path / "mine.py").write_text("from jbtd3 import envs\n\ndef hopper():\n"
                                      "    return envs.raw_brax_env('hopper')\n")
    spec = f"{tmp_path / 'mine.py'}:hopper"
    run = tmp_path / "run"
    shutil.copytree(folder, run, ignore=shutil.ignore_patterns("render"))
    rec = json.loads((run / logio.CONFIG).read_text())
    (run / logio.CONFIG).write_text(json.dumps({**rec, "env": spec}))
    only = ["--only", "html"] if gl_error() else []
    assert render.main([str(run), "--seed-index", "1", "--format", "gif", "--width", "160",
                        "--height", "120", *only]) == 0
    page = (run / "render" / "seed1.html").read_text()
    assert f"btd3 on {spec}, seed 1: return" in page
    if not only:
        with Image.open(run / "render" / "seed1.gif") as gif:
            assert gif.n_frames > 1 and gif.size == (160, 120)
    assert "episode return" in capsys.readouterr().out
