"""World speed per task family: simulated seconds per wall second (physics only), rendered frames per second
(128x128, shadows/MSAA off), and a full recorded demo (physics + render + sensor noise) — one process, then two
processes in parallel (aggregate). Printed, never asserted. Run: .venv/bin/python benchmarks/bench_world.py
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("MUJOCO_GL", "egl")

from vptwin_rt.world.demos import plan_demo, run_demo  # noqa: E402
from vptwin_rt.world.families import FAMILIES, make_layout  # noqa: E402
from vptwin_rt.world.outcomes import PoseTrajectory  # noqa: E402
from vptwin_rt.world.proxy_real import ProxyRealWorld  # noqa: E402
from vptwin_rt.world.sim import CONTROL_HZ  # noqa: E402


def measure(family: str) -> dict[str, float]:
    placement = FAMILIES[family].placements[0]
    layout = make_layout(family, placement)
    world = ProxyRealWorld(size=(128, 128))
    obs = world.reset(layout, seed=1)
    actions, _ = plan_demo(layout, PoseTrajectory.from_samples([obs.object_poses]), obs.joint_state, 1)
    sim = world.sim
    t = time.perf_counter()
    for a in actions:
        sim.step(a)
    physics_wall = time.perf_counter() - t
    t = time.perf_counter()
    n_render = 60
    for _ in range(n_render):
        sim.render()
    render_wall = time.perf_counter() - t
    world.close()
    t = time.perf_counter()
    ep = run_demo(family, placement, seed=1, size=128)
    demo_wall = time.perf_counter() - t
    sim_s = len(actions) / CONTROL_HZ
    return {"sim_per_wall": sim_s / physics_wall, "render_fps": n_render / render_wall,
            "demo_sim_per_wall": len(ep.actions) / CONTROL_HZ / demo_wall, "sim_s": sim_s}


def main() -> None:
    families = sys.argv[1].split(",") if len(sys.argv) > 1 else list(FAMILIES)
    print(f"{'family':20s} {'physics sim-s/wall-s':>21s} {'render fps':>11s} {'demo sim-s/wall-s':>18s} "
          f"{'2-proc demo (aggregate)':>24s}")
    for family in families:
        one = measure(family)
        # both cores: the sum of the two processes' rates; spawn, since a forked EGL context hangs
        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
            two = list(pool.map(measure, [family, family]))
        agg_demo = sum(m["demo_sim_per_wall"] for m in two)
        print(f"{family:20s} {one['sim_per_wall']:21.1f} {one['render_fps']:11.0f} {one['demo_sim_per_wall']:18.2f} "
              f"{agg_demo:18.2f} ({agg_demo / one['demo_sim_per_wall']:.2f}x)", flush=True)


if __name__ == "__main__":
    main()
