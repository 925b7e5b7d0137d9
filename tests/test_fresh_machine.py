"""The suite's import path on a machine without OSMesa, EGL or a display.

A child process hides libOSMesa from ctypes (the way PyOpenGL and MuJoCo load it),
loads tests/conftest.py, then imports brax through jbtd3 and steps MJX hopper. It
fails if conftest (or anything on the training path) asks for a GL backend whose
library is missing, as it once did (MUJOCO_GL=osmesa without libosmesa6 broke every
brax test).
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

TESTS = Path(__file__).parent

HIDE = textwrap.dedent("""
    import ctypes, ctypes.util
    _find, _load = ctypes.util.find_library, ctypes.CDLL.__init__
    def find_library(name):
        return None if "osmesa" in name.lower() else _find(name)
    def cdll(self, name, *a, **k):
        if name and "osmesa" in str(name).lower():
            raise OSError(f"{name}: hidden by the no-OSMesa test")
        _load(self, name, *a, **k)
    ctypes.util.find_library, ctypes.CDLL.__init__ = find_library, cdll
""")

CHILD = textwrap.dedent("""
    import ctypes, ctypes.util, os, runpy, sys
    assert ctypes.util.find_library("OSMesa") is None
    try:
        ctypes.CDLL("libOSMesa.so.8")
        raise SystemExit("libOSMesa still loads: the hiding did not work")
    except OSError:
        pass
    runpy.run_path(sys.argv[1])  # tests/conftest.py, as pytest loads it
    assert os.environ.get("MUJOCO_GL") != "osmesa", os.environ.get("MUJOCO_GL")
    import jax
    from jbtd3 import envs
    env = envs.make_env("hopper", "fast")
    state, obs = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state, obs, reward, terminated = jax.jit(env.step)(state, jax.numpy.zeros(env.action_size))
    assert bool(jax.numpy.all(jax.numpy.isfinite(obs)))
    print("ok", env.obs_size, env.action_size)
""")


@pytest.mark.slow
def test_brax_imports_and_steps_without_osmesa(tmp_path):
    (tmp_path / "sitecustomize.py").write_text(HIDE)
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    root = TESTS.parent
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), str(root), env.get("PYTHONPATH", "")])
    env["JAX_PLATFORMS"] = "cpu"
    r = subprocess.run([sys.executable, "-c", CHILD, str(TESTS / "conftest.py")], env=env,
                       capture_output=True, text=True, timeout=600, cwd=root)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "ok 11 3", r.stdout[-500:]
