import ctypes.util
import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
os.environ.setdefault("JAX_PLATFORMS", "cpu")


def software_gl() -> str | None:
    """The MuJoCo GL backend for the render tests, chosen only where its library is
    found: osmesa (Debian's libosmesa6) on a CPU. None: leave MUJOCO_GL unset, so
    `import mujoco` (and so brax) never depends on an OpenGL library; the render
    tests then skip, naming what is missing."""
    return "osmesa" if ctypes.util.find_library("OSMesa") else None


# MuJoCo's renderer reads MUJOCO_GL when mujoco is first imported (tests/test_render.py).
if "MUJOCO_GL" not in os.environ and software_gl():
    os.environ["MUJOCO_GL"] = software_gl()
