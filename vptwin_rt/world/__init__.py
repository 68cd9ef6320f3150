"""The rig and the proxy-real world: MuJoCo bimanual Piper tabletop, six task families, scripted demos.

Modules: rig (workspace + arms + camera), objects (catalog), families (placements, layouts, splits), sim
(Simulator), ik (Pinocchio DLS), outcomes (success checks), driver (RobotDriver protocol), proxy_real
(ProxyRealWorld), demos (scripted operators), record (episodes -> MCAP logs).
"""

import os

# Offscreen rendering needs the GL backend chosen before mujoco is first imported; EGL runs on CPU llvmpipe.
os.environ.setdefault("MUJOCO_GL", "egl")
