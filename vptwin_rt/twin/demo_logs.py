"""Write scripted proxy-real demonstrations as episode logs (tests, benchmarks and first-time users of the bank)."""

from __future__ import annotations

from pathlib import Path

from recorder import EpisodeWriter
from schemas.records import EpisodeMeta


def record_demo(path: Path, family: str, placement: str, variant: str | None = None, seed: int = 0,
                size: int = 64) -> Path:
    """Run `world.demos.run_demo` and write it like `vptwin record` does (frames, actions, joints, poses), whatever
    its outcome."""
    from vptwin_rt.world.demos import run_demo  # lazy: mujoco, pinocchio, scipy
    from vptwin_rt.world.record import write_episode  # lazy: mujoco, pinocchio, scipy

    ep = run_demo(family, placement, variant, seed=seed, size=size)
    meta = EpisodeMeta(episode_id=Path(path).name.removesuffix(".mcap"), family=family, variant=ep.variant,
                       placement=placement, split="train", outcome="success" if ep.outcome.success else "failure",
                       failure_mode=ep.outcome.failure_mode, world_seed=seed,
                       provenance={"source": "proxy-real scripted demo", "outcome.reason": ep.outcome.reason})
    return write_episode(Path(path), ep, meta)


def record_still(path: Path, family: str, placement: str, variant: str | None = None, seed: int = 0,
                 size: int = 64, frames: int = 8, split: str = "") -> Path:
    """An episode log of the proxy-real world holding the arms at home (families without a scripted demo)."""
    from vptwin_rt.world.families import get_family, make_layout  # lazy: mujoco
    from vptwin_rt.world.proxy_real import ProxyRealWorld  # lazy: mujoco
    from vptwin_rt.world.rig import home_q14  # lazy: mujoco

    variant = variant or get_family(family).variants[0]
    world = ProxyRealWorld(size=(size, size))
    try:
        obs = world.reset(make_layout(family, placement, variant), seed=seed)
        meta = EpisodeMeta(episode_id=Path(path).name.removesuffix(".mcap"), family=family, variant=variant,
                           placement=placement, split=split, world_seed=seed,
                           provenance={"source": "proxy-real, arms at home"})
        with EpisodeWriter(path, meta, overwrite=True) as w:
            for _ in range(frames):
                w.add_step(obs.time_ns, frame=obs.frame, action=home_q14(), joint_state=obs.joint_state)
                obs = world.step(home_q14())
    finally:
        world.close()
    return Path(path)
