"""Record scripted demonstrations from the proxy-real world into typed MCAP logs (one per kept episode).

Only verified successes are kept, like the paper's teleoperation set; rejected attempts are counted with their
failure mode. Every episode's randomness (hidden physics, sensor noise, operator variation) derives from
(`seed`, family, attempt index), and time stamps start at a fixed epoch, so the same arguments give the same
bytes.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter, partial_path
from schemas.records import EpisodeMeta
from vptwin_rt.errors import VPTwinError
from vptwin_rt.progress import progress_bar
from vptwin_rt.world.demos import DemoEpisode, run_demo
from vptwin_rt.world.families import FAMILIES, assign_splits, episode_schedule
from vptwin_rt.world.proxy_real import REALITY

SOURCE = "proxy-real"


@dataclass
class RecordSummary:
    kept: list[str] = field(default_factory=list)  # written log paths
    rejected: Counter = field(default_factory=Counter)  # "family: failure_mode" -> count
    attempts: int = 0

    def as_dict(self) -> dict:
        return {"attempts": self.attempts, "kept": len(self.kept), "rejected": sum(self.rejected.values()),
                "rejected_by_reason": dict(sorted(self.rejected.items())), "logs": self.kept}


def episode_seed(seed: int, family: str, index: int) -> int:
    """The world/operator seed of attempt `index` of `family` in a recording run seeded with `seed`."""
    fam_index = list(FAMILIES).index(family)
    return int(np.random.SeedSequence([seed, fam_index, index]).generate_state(1)[0])


def write_episode(path: Path, ep: DemoEpisode, meta: EpisodeMeta) -> Path:
    """Frames, actions, joint states and object poses of one demo, aligned on the frame time stamps."""
    with EpisodeWriter(path, meta, overwrite=True) as w:
        for i, t_ns in enumerate(ep.times_ns.tolist()):
            w.add_step(t_ns, frame=ep.frames[i], action=ep.actions[i], joint_state=ep.joint_states[i],
                       object_poses=(ep.poses.names, ep.poses.pos[i], ep.poses.quat[i]))
    return path


def record_attempt(path: Path, meta: EpisodeMeta, run) -> DemoEpisode:
    """Run one attempt (`run(on_step)`) with every step streamed into `path`'s `.partial` as it happens, so a
    killed recording loses at most the open chunk (`vptwin log recover` rebuilds the rest). Only a verified
    success is published; a failed attempt's partial is removed, an interrupted one stays for inspection."""
    with EpisodeWriter(path, meta, overwrite=True, derived=True) as w:
        ep = run(lambda t_ns, frame, action, joint_state, poses: w.add_step(
            t_ns, frame=frame, action=action, joint_state=joint_state, object_poses=poses))
        if not ep.outcome.success:
            w.abort()
            partial_path(path).unlink()
            return ep
        meta.outcome = "success"
    return ep


def check_recording(episodes: int, size: int, out_dir: str | Path) -> Path:
    """The output folder of a recording (scripted here, or on a robot: `world.rig_record`); one line for a bad
    episode count, frame size or folder."""
    if episodes < 1:
        raise VPTwinError(f"--episodes must be at least 1 (got {episodes})")
    if not 16 <= size <= 1024:
        raise VPTwinError(f"--size must be between 16 and 1024 pixels (got {size})")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise VPTwinError(f"{out}: exists and is not a directory")
    return out


def record(families: list[str], episodes: int, out_dir: str | Path, placement: str | None = None,
           seed: int = 0, size: int = 128, progress: bool = True, gap: float = 1.0,
           variant: str | None = None) -> RecordSummary:
    """`episodes` attempts per family (cycling through its placements and variants, or the one given); keeps the
    successes. `gap` scales the proxy-real world's sim-to-real gap (`RealityDistribution.with_gap`; 1: as
    designed)."""
    out = check_recording(episodes, size, out_dir)
    plans = []
    for family in families:
        if placement is not None and placement not in FAMILIES[family].placements:
            raise VPTwinError(f"{family}: placement {placement!r} is not listed; expected one of "
                              f"{', '.join(FAMILIES[family].placements)}")
        if variant is not None and variant not in FAMILIES[family].variants:
            raise VPTwinError(f"{family}: variant {variant!r} is not listed; expected one of "
                              f"{', '.join(FAMILIES[family].variants)}")
        schedule = episode_schedule(family, episodes, placement, variant)
        for i, ((pl, var), split) in enumerate(zip(schedule, assign_splits(family, schedule))):
            plans.append((family, i, pl, var, split))
    REALITY.with_gap(gap)  # a bad gap is refused before anything is written
    out.mkdir(parents=True, exist_ok=True)
    summary = RecordSummary()
    bar = None
    if progress:
        bar = progress_bar(total=len(plans), desc="record", unit="ep")
    try:
        for family, i, pl, var, split in plans:
            ep_seed = episode_seed(seed, family, i)
            episode_id = f"{family}-{pl}-{var}-{seed}-{i:04d}"
            meta = EpisodeMeta(
                episode_id=episode_id, family=family, variant=var, placement=pl, split=split, setting="",
                outcome="", failure_mode="", fps=15.0, width=size, height=size, world_seed=ep_seed,
                provenance={"source": SOURCE, "controller": "scripted DLS-IK demonstration",
                            "recording_seed": str(seed), "attempt": str(i),
                            **({} if gap == 1.0 else {"reality_gap": f"{gap:g}"})})
            ep = record_attempt(out / f"{episode_id}.mcap", meta,
                                lambda on_step, s=ep_seed, f=family, p=pl, v=var: run_demo(
                                    f, p, v, seed=s, size=(size, size), on_step=on_step, gap=gap))
            summary.attempts += 1
            if ep.outcome.success:
                summary.kept.append(str(out / f"{episode_id}.mcap"))
            else:
                summary.rejected[f"{family}: {ep.outcome.failure_mode}"] += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(kept=len(summary.kept), rejected=sum(summary.rejected.values()))
    finally:
        if bar is not None:
            bar.close()
    return summary
