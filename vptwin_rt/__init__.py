"""vptwin_rt."""

import os

# Offscreen rendering needs the GL backend chosen before mujoco is first imported (whichever module imports
# it first, in this process or a spawned worker); EGL runs on CPU llvmpipe. A user's own choice wins.
os.environ.setdefault("MUJOCO_GL", "egl")
