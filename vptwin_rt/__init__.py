"""vptwin_rt."""

import os
import sys

# Offscreen rendering needs the GL backend chosen before mujoco is first imported (whichever module imports
# it first, in this process or a spawned worker); EGL runs on CPU llvmpipe. A user's own choice wins.
os.environ.setdefault("MUJOCO_GL", "egl")

# The same recording on every x86-64 machine: numpy picks its SIMD kernels and OpenBLAS its BLAS kernels by the
# CPU it runs on, and the last bits they differ in grow into other cloth folds and other frames (an AVX-512
# machine recorded other bytes than an AVX2 one). Both are pinned to the AVX2 (x86-64-v3) kernels before numpy
# first loads, in this process and the ones it starts; VPTWIN_NATIVE_NUMERICS=1 keeps the machine's own
# (docs/world.md "Recordings that can be made again").
PINNED_NUMERICS = {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR", "OPENBLAS_CORETYPE": "Haswell"}
if os.environ.get("VPTWIN_NATIVE_NUMERICS") != "1" and "numpy" not in sys.modules:
    for _name, _value in PINNED_NUMERICS.items():
        if not os.environ.get(_name):
            os.environ[_name] = _value
