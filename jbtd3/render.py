"""`python -m jbtd3.render <run folder>`: a rollout of a trained policy, as a video
drawn by MuJoCo's renderer and as Brax's interactive HTML viewer.

The actor of one seed is read from the run folder's orbax checkpoint (only its
leaves), the env is built as training builds it (a built-in Brax env or your own,
whose Env.brax holds the System drawn), and one deterministic episode is
rolled out in one jitted `lax.scan` (cut at the first `done`, at most
`episode_length` or `--steps` steps). Written to `<run>/render/` (or `--out`):

  seed<k>.gif / .mp4   MuJoCo's renderer (MUJOCO_GL: egl with a GPU, osmesa on a CPU),
                       the model's tracking camera; MP4 needs an ffmpeg binary
  seed<k>.html         Brax's viewer (brax.io.json scene) in jbtd3's own page, whose
                       import map points at ./js/: Brax's viewer scripts (from the
                       installed brax package) and three.js 0.150.1, lil-gui 0.18.0 and
                       pako 2.1.0 (from `make viewer-assets`); without those the page
                       loads them from Brax's CDN. Serve the folder over http
                       (`python -m http.server -d <run>/render`): module scripts do not
                       load from file://.

Nothing already there is overwritten without `--force` (identical script copies are
left as they are). Bad input gets one line on stderr and exit status 2. Only
`main` prints or touches disk.
"""

from __future__ import annotations

import argparse
import base64
import functools
import html
import json
import math
import os
import re
import shutil
import subprocess
import sys
import zlib
from pathlib import Path
from typing import NamedTuple

ASSETS_ENV = "JBTD3_VIEWER_ASSETS"  # an npm prefix holding node_modules/{three,lil-gui,pako}
TEMPLATE = Path(__file__).with_name("viewer.html")
# Module files that Brax's page (brax/visualizer/index.html) loads, and their CDN URLs.
NPM_FILES = {
    "three": "three/build/three.module.js",
    "three/addons/": "three/examples/jsm/",
    "lilgui": "lil-gui/dist/lil-gui.esm.js",
    "pako": "pako/dist/pako.min.js",
}
CDN = {
    "three": "https://unpkg.com/three@0.150.1/build/three.module.js",
    "three/addons/": "https://unpkg.com/three@0.150.1/examples/jsm/",
    "lilgui": "https://cdn.jsdelivr.net/npm/lil-gui@0.18.0/+esm",
    "pako": "https://unpkg.com/pako@2.1.0/dist/pako.min.js",
}
LICENSES = ("three/LICENSE", "lil-gui/LICENSE.md", "pako/LICENSE")
USAGE_EXAMPLES = """examples:
  python -m jbtd3.render runs/hopper                     # seed0.gif (or .mp4) and seed0.html
  python -m jbtd3.render runs/hopper --seed-index best --format mp4 --steps 500
  python -m http.server -d runs/hopper/render            # then open localhost:8000/seed0.html
"""


class RenderError(Exception):
    """Bad input or a missing prerequisite: a one-line message, exit status 2."""


# ------------------------------------------------------------------ GL backend
GL_BACKENDS = ("egl", "osmesa", "glfw", "glx")


def choose_gl(environ=os.environ) -> str:
    """MUJOCO_GL as set, else `egl` where an NVIDIA GPU is visible and `osmesa`
    otherwise. Sets it in `environ`; must run before mujoco is first imported."""
    gl = environ.get("MUJOCO_GL", "").strip().lower()
    if not gl:
        gpu = os.path.exists("/dev/nvidiactl") and environ.get("CUDA_VISIBLE_DEVICES") != ""
        gl = "egl" if gpu else "osmesa"
        environ["MUJOCO_GL"] = gl
    if gl not in GL_BACKENDS:
        raise RenderError(f"MUJOCO_GL={gl!r}: allowed: {', '.join(GL_BACKENDS)}")
    return gl


def check_gl(gl: str) -> None:
    """Draw one tiny frame with MuJoCo's `gl` backend in a child process (a
    backend without its display or driver may abort the process); RenderError
    with a hint if that fails."""
    probe = ("import mujoco; m = mujoco.MjModel.from_xml_string("
             "'<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>'); "
             "r = mujoco.Renderer(m, 16, 16); r.update_scene(mujoco.MjData(m)); "
             "assert r.render().shape == (16, 16, 3); r.close()")
    try:
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                              env={**os.environ, "MUJOCO_GL": gl}, timeout=120)
        lines = done.stderr.strip().splitlines()
        reason = lines[-1] if done.returncode and lines else f"exit status {done.returncode}"
    except (OSError, subprocess.TimeoutExpired) as e:
        done, reason = None, str(e)
    if done is None or done.returncode != 0:
        hint = {"osmesa": "install Debian's libosmesa6 (apt-get install libosmesa6)",
                "egl": "needs a GPU driver with EGL; on a CPU use MUJOCO_GL=osmesa",
                "glfw": "needs a display; headless use MUJOCO_GL=egl or osmesa"}
        raise RenderError(f"MuJoCo's {gl} renderer could not be loaded ({reason}); "
                          f"{hint.get(gl, 'try MUJOCO_GL=osmesa or egl')}")


# ------------------------------------------------------------------ run folder
def read_config(folder: Path):
    """The run's Config; RenderError unless `folder` is a run folder with a
    checkpoint of a MuJoCo (Brax) env: a built-in one, or your own Brax env
    (env=module:factory, imported again here)."""
    from jbtd3 import config, envs, logio

    try:
        rec = logio.read_config(folder)
    except logio.RunFolderError as e:
        raise RenderError(str(e)) from None
    hint = logio.group_folder_hint(folder)
    if hint:
        raise RenderError(hint)
    env = rec.get("env") if isinstance(rec, dict) else None
    own = isinstance(env, str) and envs.is_custom(env)
    if isinstance(env, str) and not own and env not in config.BRAX_ENVS:  # (before building)
        raise RenderError(f"env={env!r} has no MuJoCo model to render; only "
                          f"{', '.join(config.BRAX_ENVS)} or your own Brax env")
    try:
        cfg = config.from_record(rec)
    except (ValueError, KeyError, TypeError) as e:  # (ConfigError is a ValueError)
        raise RenderError(envs.not_built_here(env, e, "render")
                          or f"{folder / logio.CONFIG}: unreadable config ({e})") from None
    if own and getattr(envs.make_env(cfg.env).brax, "sys", None) is None:  # (built once)
        raise RenderError(f"env={env!r} is your own env but not a Brax env: render draws "
                          "MuJoCo models (Brax envs) only")
    if not logio.has_checkpoint(logio.checkpoint_home(folder)[0]):
        raise RenderError(f"{str(folder)!r}: no checkpoint (checkpoint/state) to render")
    return cfg


def best_seed(rows: list[dict], seeds: int, diverged=()) -> int:
    """The seed with the highest evaluation return at the last evaluation that
    every seed reached (rows as in metrics.jsonl), of those not `diverged` (the
    summary's non_finite_seeds: their returns may look finite)."""
    from jbtd3 import logio

    ev = logio.eval_table([r for r in rows if "eval_return" in r], seeds)
    if not len(ev.steps):
        raise RenderError("no evaluation of every seed in metrics*.jsonl to pick the best seed")
    last = ev.metrics["eval_return"][:, -1]
    finite = [s for s in range(seeds) if math.isfinite(last[s]) and s not in diverged]
    if not finite:
        raise RenderError("every seed diverged (a non-finite last evaluation, or named in "
                          "summary.json's non_finite_seeds); pick one with --seed-index")
    return max(finite, key=lambda s: last[s])


def pick_seed(folder: Path, seeds: int, choice: str) -> int:
    """`choice`: a seed index, or `best` (by the run's metrics*.jsonl)."""
    from jbtd3 import logio

    if choice == "best":
        try:
            summary = logio.read_summary(folder) if logio.has_summary(folder) else {}
            diverged = set(logio.diverged_seeds(summary))
            return best_seed(logio.read_metrics(folder), seeds, diverged)
        except logio.RunFolderError as e:
            raise RenderError(str(e)) from None
    if choice.isdigit() and int(choice) < seeds:
        return int(choice)
    raise RenderError(f"--seed-index {choice}: allowed: 0..{seeds - 1} or best")


def load_actor(folder: Path, cfg, env, seed_index: int):
    """Seed `seed_index`'s actor parameters (numpy) from the run's checkpoint (a
    group run's, for one of its algorithms), restoring only the actor's leaves
    (not the replay buffers), whatever devices the run was sharded over."""
    import jax

    from jbtd3 import logio
    from jbtd3.train import make_train

    abstract = jax.eval_shape(make_train(cfg, env).init, jax.random.PRNGKey(0))
    try:
        actors = logio.load_actors(folder, abstract, cfg.seeds)
    except logio.RunFolderError as e:
        raise RenderError(str(e)) from None
    return jax.tree_util.tree_map(lambda a: a[seed_index], actors)


# ------------------------------------------------------------------ rollout
class Rollout(NamedTuple):
    """One episode's states (T + 1, the reset state first) and rewards (T)."""

    qpos: object  # [T+1, nq]
    qvel: object  # [T+1, nv]
    xpos: object  # [T+1, bodies, 3], Brax's x (bodies without the world)
    xrot: object  # [T+1, bodies, 4]
    reward: object  # [T]
    cut_non_finite: bool = False  # cut before a step into non-finite physics (or a
    # reward beyond +-fault_bound)

    @property
    def steps(self) -> int:
        return len(self.reward)


@functools.lru_cache(maxsize=None)
def _rollout_program(env, length: int):
    """jit of (actor, key) -> (poses [T+1], rewards [T], terminated [T])."""
    import jax
    import jax.numpy as jnp

    from jbtd3 import networks

    def pose(state):
        p = state.pipeline_state
        return p.q, p.qd, p.x.pos, p.x.rot

    def run(actor, key):
        state, obs = env.reset(key)

        def body(carry, _):
            state, obs = carry
            state, obs, reward, terminated = env.step(state, networks.actor_apply(actor, obs))
            return (state, obs), (pose(state), reward, terminated)

        _, (poses, reward, terminated) = jax.lax.scan(body, (state, obs), None, length=length)
        poses = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]),
                                       pose(state), poses)
        return poses, reward, terminated

    return jax.jit(run)


def rollout(env, actor, key, length: int, bound: float = 0.0) -> Rollout:
    """Deterministic policy pi(s) from `env.reset(key)` for at most `length`
    steps, cut after the first termination (numpy arrays), or before the first
    step into a non-finite state or reward, or (`bound` > 0: the run's
    fault_bound) a reward beyond +-bound (a diverged policy: NaN physics never
    terminates; a blown-up state's reward can be finite and huge; RenderError if
    that is the first step). `env` is a jbtd3 Brax env (its states carry Brax's
    `pipeline_state`)."""
    import jax
    import numpy as np

    out = _rollout_program(env, length)(actor, key)
    (q, qd, xpos, xrot), reward, terminated = jax.tree_util.tree_map(np.asarray, out)
    ended = np.flatnonzero(terminated > 0)
    t = int(ended[0]) + 1 if len(ended) else length
    finite = [np.isfinite(x.reshape(len(x), -1)).all(axis=1) for x in (q, qd, xpos, xrot)]
    ok = np.logical_and.reduce(finite)[1:] & np.isfinite(reward)
    if bound > 0:
        ok &= np.abs(reward) <= bound
    bad = np.flatnonzero(~ok)
    cut = len(bad) > 0 and int(bad[0]) < t
    if cut and bad[0] == 0:
        raise RenderError("the policy drives the physics to non-finite values (or a reward "
                          "beyond +-fault_bound) at its first step (a diverged seed); pick "
                          "another with --seed-index")
    t = int(bad[0]) if cut else t
    return Rollout(q[: t + 1], qd[: t + 1], xpos[: t + 1], xrot[: t + 1], reward[:t], cut)


def brax_scene(env):
    """(Brax System, env dt) of a jbtd3 Env adapted from a Brax env (Env.brax):
    the MuJoCo model and geoms to draw."""
    return env.brax.sys, float(env.brax.dt)


# ------------------------------------------------------------------ video
def frame_stride(dt: float, fps: float) -> int:
    """Env steps per video frame, so the video plays at about real time."""
    return max(1, round(1.0 / (dt * fps)))


def make_camera(model, camera: str | None):
    """`camera`: a camera name or id of the model, or None: the model's first
    camera if it has one (Brax's models have a tracking one), else a free camera
    tracking body 1."""
    import mujoco

    if camera is not None:
        if camera.lstrip("-").isdigit():
            cid = int(camera)
        else:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if not 0 <= cid < model.ncam:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i)
                     for i in range(model.ncam)]
            raise RenderError(f"--camera {camera!r}: the model's cameras are "
                              f"{names or 'none'} (ids 0..{model.ncam - 1})")
        return cid
    if model.ncam > 0:
        return 0
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = min(1, model.nbody - 1)
    cam.distance = 2.0 * float(model.stat.extent)
    cam.elevation, cam.azimuth = -15.0, 90.0
    return cam


def render_frames(model, qpos, qvel, width: int, height: int, camera=None):
    """RGB frames [N, height, width, 3] uint8 of the states (qpos [N, nq], qvel
    [N, nv]) from `camera` (see make_camera). Needs a working MUJOCO_GL; raises
    the model's offscreen buffer size to width x height if it is smaller."""
    import mujoco
    import numpy as np

    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    cam = make_camera(model, camera)
    data = mujoco.MjData(model)
    frames = np.empty((len(qpos), height, width, 3), np.uint8)
    with mujoco.Renderer(model, height, width) as renderer:
        for i, (q, qd) in enumerate(zip(qpos, qvel)):
            data.qpos[:], data.qvel[:] = q, qd
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            frames[i] = renderer.render()
    return frames


def find_ffmpeg() -> str | None:
    """An ffmpeg binary: on PATH, or the one the imageio-ffmpeg package ships."""
    exe = shutil.which("ffmpeg")
    if exe:
        return exe
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:
        return None


def write_gif(path: Path, frames, fps: float) -> None:
    """Looping GIF with Pillow (frame times are whole centiseconds in GIF)."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:],
                   duration=max(20, round(1000 / fps)), loop=0)


def write_mp4(path: Path, frames, fps: float, ffmpeg: str) -> None:
    """H.264 MP4 (yuv420p, plays in browsers) by piping raw RGB frames to ffmpeg."""
    n, h, w, _ = frames.shape
    cmd = [ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
           "-pix_fmt", "yuv420p", "-vcodec", "libx264", "-movflags", "+faststart", str(path)]
    done = subprocess.run(cmd, input=frames.tobytes(), capture_output=True)
    if done.returncode != 0:
        msg = done.stderr.decode(errors="replace").strip().splitlines()
        raise RenderError(f"ffmpeg failed: {msg[-1] if msg else done.returncode}")


# ------------------------------------------------------------------ html page
def find_assets(environ=os.environ) -> Path | None:
    """The npm prefix of `make viewer-assets` (node_modules/ with three, lil-gui
    and pako): $JBTD3_VIEWER_ASSETS if set, else ./.viewer-assets or the one beside
    the package's source folder; None if it does not hold every file."""
    if environ.get(ASSETS_ENV):
        candidates = [Path(environ[ASSETS_ENV])]
    else:
        candidates = [Path(".viewer-assets"),
                      Path(__file__).resolve().parent.parent / ".viewer-assets"]
    for c in candidates:
        if all((c / "node_modules" / f).exists() for f in NPM_FILES.values()):
            return c
    return None


def _module_imports(text: str) -> list[str]:
    return re.findall(r"""(?:from|import)\s*['"]([^'"]+)['"]""", text)


def viewer_files(assets: Path | None) -> dict[str, Path]:
    """{path under js/: source file}: Brax's viewer scripts, and with `assets` the
    npm files its page loads (three.js addons: those the scripts import, with
    their relative imports), plus the packages' licences."""
    from jbtd3 import envs

    with envs.brax_notes_filtered():  # (brax imports MJX, which prints about Warp)
        import brax

    brax_js = Path(brax.__file__).parent / "visualizer" / "js"
    files = {f"brax/{p.name}": p for p in sorted(brax_js.glob("*.js"))}
    if assets is None:
        return files
    root = assets / "node_modules"
    for rel in NPM_FILES.values():
        if not rel.endswith("/"):
            files[rel] = root / rel
    addons = NPM_FILES["three/addons/"]
    todo = [addons + m[len("three/addons/"):] for p in list(files.values())
            for m in _module_imports(p.read_text()) if m.startswith("three/addons/")]
    while todo:
        rel = todo.pop()
        if rel in files:
            continue
        files[rel] = root / rel
        base = Path(rel).parent
        for m in _module_imports(files[rel].read_text()):
            if m.startswith("."):
                todo.append(os.path.normpath(base / m))
    for rel in LICENSES:
        if (root / rel).exists():
            files[rel] = root / rel
    return files


def import_map(local: bool) -> tuple[str, str]:
    """(the page's import map JSON, pako's script URL): ./js/ copies if `local`,
    else Brax's CDN for the npm files."""
    urls = {k: f"./js/{v}" for k, v in NPM_FILES.items()} if local else dict(CDN)
    pako = urls.pop("pako")
    urls["viewer"] = "./js/brax/viewer.js"
    return json.dumps({"imports": urls}, indent=2), pako


def scene_json(sys, dt: float, roll: Rollout) -> str:
    """brax.io.json of the system and every state of the rollout (the viewer
    plays a state per `opt.timestep`, so that is set to the env step `dt`)."""
    from types import SimpleNamespace

    from brax.base import Transform
    from brax.io import json as brax_json

    states = [SimpleNamespace(x=Transform(pos=p, rot=r)) for p, r in zip(roll.xpos, roll.xrot)]
    return brax_json.dumps(sys.tree_replace({"opt.timestep": dt}), states)


def page_html(scene: str, title: str, local: bool) -> str:
    """jbtd3's viewer page (viewer.html) for a brax.io.json scene."""
    imports, pako = import_map(local)
    b64 = base64.b64encode(zlib.compress(scene.encode("utf-8"))).decode("ascii")
    values = {"import_map": imports, "pako_src": pako, "system_json_b64": b64,
              "title": html.escape(title)}
    page = TEMPLATE.read_text()
    for key, value in values.items():
        page = page.replace("{{ %s }}" % key, value)
    return page


# ------------------------------------------------------------------ CLI
def parse_args(argv):
    from jbtd3 import logio

    p = logio.OneLineParser(
        prog="python -m jbtd3.render", name="jbtd3.render", epilog=USAGE_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Roll out a run's trained policy; write a video and Brax's HTML viewer.")
    p.add_argument("run", type=Path, help="a run folder (python -m jbtd3.run ... out=FOLDER)")
    p.add_argument("--seed-index", default="0",
                   help="which seed's policy: an index, or 'best' (last evaluation); default 0")
    p.add_argument("--steps", type=int, default=0,
                   help="at most this many env steps (default: the episode length)")
    p.add_argument("--only", choices=("video", "html"), help="write only the video or the page")
    p.add_argument("--format", choices=("auto", "gif", "mp4"), default="auto",
                   help="video format; auto: mp4 if an ffmpeg binary is found, else gif")
    p.add_argument("--fps", type=float, default=30.0, help="video frame rate (about real time)")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--camera", help="camera name or id (default: the model's first camera)")
    p.add_argument("--reset-seed", type=int, default=0, help="PRNG seed of the episode's reset")
    p.add_argument("--out", type=Path, help="output folder (default <run>/render)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    return p.parse_args(argv)


def check_args(args) -> None:
    if (args.steps < 0 or not 0 < args.fps < float("inf")
            or not (16 <= args.width <= 8192 and 16 <= args.height <= 8192)):
        raise RenderError("--steps must be >= 0, --fps > 0 (finite), --width and --height "
                          "from 16 to 8192")


def write_plan(out: Path, outputs: list[str], copies: dict[str, Path], force: bool) -> dict:
    """Script copies still to make ({dest: src}); RenderError if an output file or
    a differing copy is already there and not `force`, or `out` is not a folder."""
    if out.exists() and not out.is_dir():
        raise RenderError(f"--out {str(out)!r} is a file, not a folder")
    todo = {}
    for name in outputs:
        if (out / name).exists() and not force:
            raise RenderError(f"{out / name} already exists; pass --force or choose --out")
    for rel, src in copies.items():
        dest = out / "js" / rel
        if dest.exists() and dest.read_bytes() == src.read_bytes():
            continue
        if dest.exists() and not force:
            raise RenderError(f"{dest} already exists and differs; pass --force or choose --out")
        todo[dest] = src
    return todo


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return render(args)
    except RenderError as e:
        print(f"jbtd3.render: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # e.g. --out names a file, a disk full, a missing asset file
        print(f"jbtd3.render: error: {e.strerror or e}: {e.filename or ''}".rstrip(": "),
              file=sys.stderr)
        return 2


def render(args) -> int:
    check_args(args)
    video, page = args.only in (None, "video"), args.only in (None, "html")
    gl = choose_gl() if video else None  # before mujoco is imported
    folder = args.run
    cfg = read_config(folder)
    fmt = args.format
    ffmpeg = find_ffmpeg() if video and fmt != "gif" else None
    if fmt == "mp4" and ffmpeg is None:
        raise RenderError("--format mp4 needs an ffmpeg binary (apt-get install ffmpeg, or "
                          "pip install imageio-ffmpeg); --format gif needs none")
    fmt = "mp4" if ffmpeg else "gif"

    seed = pick_seed(folder, cfg.seeds, args.seed_index)
    out = args.out or folder / "render"
    stem = f"seed{seed}"
    outputs = ([f"{stem}.{fmt}"] if video else []) + ([f"{stem}.html"] if page else [])
    assets = find_assets() if page else None
    copies = write_plan(out, outputs, viewer_files(assets) if page else {}, args.force)
    if video:
        check_gl(gl)

    import jax

    from jbtd3 import envs

    env = envs.make_env(cfg.env, cfg.physics)
    actor = load_actor(folder, cfg, env, seed)
    length = min(args.steps or cfg.episode_length, cfg.episode_length)
    print(f"jbtd3.render: {cfg.algo} on {cfg.env}, seed {seed}: rolling out up to "
          f"{length} steps", flush=True)
    roll = rollout(env, actor, jax.random.PRNGKey(args.reset_seed), length, cfg.fault_bound)
    ret = float(roll.reward.sum())
    sys_, dt = brax_scene(env)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if video:
        stride = frame_stride(dt, args.fps)
        frames = render_frames(sys_.mj_model, roll.qpos[::stride], roll.qvel[::stride],
                               args.width, args.height, args.camera)
        path, fps = out / f"{stem}.{fmt}", 1.0 / (dt * stride)
        if fmt == "mp4":
            write_mp4(path, frames, fps, ffmpeg)
        else:
            write_gif(path, frames, fps)
        written.append(f"{path} ({len(frames)} frames, {fps:.0f} fps, MUJOCO_GL={gl})")
    if page:
        for dest, src in copies.items():
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dest)
        title = f"{cfg.algo} on {cfg.env}, seed {seed}: return {ret:.1f} in {roll.steps} steps"
        path = out / f"{stem}.html"
        path.write_text(page_html(scene_json(sys_, dt, roll), title, local=assets is not None))
        written.append(str(path))
    print(f"jbtd3.render: episode return {ret:.1f} over {roll.steps} steps; wrote "
          + "; ".join(written))
    if roll.cut_non_finite:
        print(f"jbtd3.render: note: the episode is cut after step {roll.steps}: the policy "
              "drove the physics to non-finite values (or a reward beyond +-fault_bound) "
              "there (a diverged seed, or a simulator fault)")
    if page:
        print(f"jbtd3.render: view it with `python -m http.server -d {out}` and "
              f"http://localhost:8000/{stem}.html")
        if assets is None:
            print("jbtd3.render: note: no local three.js/lil-gui/pako (run `make viewer-assets`, "
                  f"or set {ASSETS_ENV}), so the page loads them from a CDN and needs a network; "
                  "render again with --force for an offline page")
    return 0


if __name__ == "__main__":
    from jbtd3 import logio as _logio

    _logio.cli_exit(main)
