import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# MuJoCo's renderer reads MUJOCO_GL when mujoco is first imported (tests/test_render.py):
# software OpenGL (Debian's libosmesa6) on the CPU.
os.environ.setdefault("MUJOCO_GL", "osmesa")
