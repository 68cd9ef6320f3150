"""Recording on a robot driver by name (`vptwin record --robot replay|piper`, and `--teleop leader` on any robot):
one episode log per layout of the schedule, each step streamed through the crash-safe writer as it happens.

`vptwin record` on the proxy-real world without `--teleop` stays `world/record.py`'s scripted, verified path
(its bytes are pinned). Here, per episode: the robot is reset to the layout (a rig homes its arms and waits for
the operator to set the layout out and confirm it; the layout, slot and variant, goes into the metadata, so
`vptwin rollouts` builds the twin from it and `planner.derive` places the object at its slot). Then each
1/15 s tick records the observation (camera frame, the follower's joint state, object poses where the driver
measures them) with the action:

* scripted (no `--teleop`): the family's scripted demonstration, planned from the layout's nominal object
  poses (nothing on a rig measures where they are), executed through the safety layer; the action logged is
  the command the driver got;
* `--teleop leader` on a Piper rig: the leader arms' joint state (`PiperLeader`: each leader sits on its
  follower's CAN bus in AgileX's master-slave linkage, and the follower follows it by itself; the driver
  commands nothing and only observes);
* `--teleop leader --leader-log LOG`: a recorded episode's actions (a teleoperated one's: its leader arms'
  joint states) stand in for the leader arms (`ReplayLeader`); the follower (any robot: the replay driver for
  a dry run without one) is commanded with them.

A teleoperated episode ends when the leader log does, after `--seconds`, or when the operator presses Enter;
Ctrl-C / SIGTERM keeps what was recorded (flagged interrupted) and stops the robot (held, then disabled). Every
episode is kept: its outcome is measured where the driver has object poses, else labelled (`world.label`:
the operator at its end, or `vptwin label` later).
"""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter, partial_path
from replay import open_log
from schemas import topics
from schemas.records import EpisodeMeta
from vptwin_rt.errors import VPTwinError
from vptwin_rt.progress import progress_bar
from vptwin_rt.world.demos import plan_demo
from vptwin_rt.world.drivers import Robot
from vptwin_rt.world.families import Layout, assign_splits, episode_schedule, make_layout
from vptwin_rt.world.label import Labeller, Terminal, label_unmeasured, write_measured
from vptwin_rt.world.outcomes import PoseTrajectory, check_outcome
from vptwin_rt.world.record import check_recording, episode_seed
from vptwin_rt.world.sim import nominal_poses


class PiperLeader:
    """The Piper leader arms, read off their followers' CAN buses (`Robot.leader`)."""

    live = True  # an operator moves it: Enter on the terminal ends the episode
    what = "teleop: the Piper leader arms' joint states"

    def __init__(self, robot: Robot) -> None:
        self.robot = robot

    def start(self, layout: Layout) -> None:
        pass

    def read(self) -> np.ndarray | None:
        return self.robot.leader()


class ReplayLeader:
    """A recorded episode played back as the leader arms: its actions (a teleoperated one's are its leader arms'
    joint states), one per tick, until the log ends; a log of another family than the episode's is refused."""

    live = False

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        with open_log(self.path) as log:
            self.family = log.meta.family
            _, self.actions = log.actions()
        if not len(self.actions):
            raise VPTwinError(f"--leader-log {self.path}: no actions to play as the leader arms")
        self.what = f"teleop: the actions of {self.path.name} (standing in for the leader arms)"
        self.i = 0

    def start(self, layout: Layout) -> None:
        if layout.family != self.family:
            raise VPTwinError(f"--leader-log {self.path.name} is a {self.family} episode; this one is {layout.family}")
        self.i = 0

    def read(self) -> np.ndarray | None:
        if self.i >= len(self.actions):
            return None
        self.i += 1
        return self.actions[self.i - 1].astype(float)


@dataclass
class RigSummary:
    kept: list[str] = field(default_factory=list)  # written log paths
    outcomes: Counter = field(default_factory=Counter)  # success / failure / unlabelled -> count
    empty: int = 0  # episodes that recorded nothing (ended before their first step), not kept

    def as_dict(self) -> dict:
        return {"kept": len(self.kept), "outcomes": dict(sorted(self.outcomes.items())), "empty": self.empty,
                "logs": self.kept}


def free_episode_id(out: Path, stem: str) -> str:
    """`<stem>-NNNN`, the first number whose log (and `.partial`) is free: a rig's recording never replaces
    another's."""
    n = 0
    while (out / f"{stem}-{n:04d}.mcap").exists() or partial_path(out / f"{stem}-{n:04d}.mcap").exists():
        n += 1
    return f"{stem}-{n:04d}"


def record_on_robot(robot: Robot, robot_name: str, families: list[str], episodes: int, out_dir: str | Path, *,
                    placement: str | None = None, variant: str | None = None, seed: int = 0, size: int = 128,
                    leader=None, seconds: float | None = None, labeller: Labeller | None = None,
                    terminal: Terminal | None = None, progress: bool = True) -> RigSummary:
    """`episodes` episodes per family on `robot` (see the module doc); `leader`: a `PiperLeader` or a
    `ReplayLeader` (teleoperation), else scripted."""
    out = check_recording(episodes, size, out_dir)
    plans = []
    for family in families:
        schedule = episode_schedule(family, episodes, placement, variant)
        plans += [(make_layout(family, pl, var), i, split)  # a layout the family lacks: one line, before any step
                  for i, ((pl, var), split) in enumerate(zip(schedule, assign_splits(family, schedule)))]
    out.mkdir(parents=True, exist_ok=True)
    max_steps = None if seconds is None else max(1, round(seconds * topics.FPS))
    summary = RigSummary()
    for layout, i, split in progress_bar(plans, desc=f"record ({robot_name})", unit="ep", disable=not progress):
        family, pl, var = layout.family, layout.placement, layout.variant
        ep_seed = episode_seed(seed, family, i)
        episode_id = free_episode_id(out, f"{family}-{pl}-{var}-{robot_name}")
        controller = leader.what if leader is not None else "scripted demonstration (the layout's nominal poses)"
        meta = EpisodeMeta(episode_id=episode_id, family=family, variant=var, placement=pl, split=split, fps=topics.FPS,
                           width=size, height=size, world_seed=ep_seed if robot.spec.simulated else 0,
                           provenance={"source": robot_name, "controller": controller, "recording_seed": str(seed),
                                       "attempt": str(i)})
        outcome = _record_episode(robot, out / f"{episode_id}.mcap", meta, layout, ep_seed, size, leader,
                                  max_steps, labeller, terminal)
        if outcome is None:
            summary.empty += 1
            continue
        summary.kept.append(str(out / f"{episode_id}.mcap"))
        summary.outcomes[outcome] += 1
    return summary


def _record_episode(robot: Robot, path: Path, meta: EpisodeMeta, layout: Layout, seed: int, size: int, leader,
                    max_steps: int | None, labeller: Labeller | None, terminal: Terminal | None) -> str | None:
    """One episode into `path`; its outcome (success / failure / unlabelled), or None when nothing was recorded."""
    obs = robot.reset(layout, seed=seed, size=(size, size))
    if leader is None:
        names, pos, quat = nominal_poses(layout.objects)
        actions, _ = plan_demo(layout, PoseTrajectory.from_samples([(names, pos, quat)]), obs.joint_state, seed)
        source = iter(actions)
        read = lambda: next(source, None)  # noqa: E731
    else:
        leader.start(layout)
        read = leader.read
    if leader is not None and leader.live and terminal is not None:
        terminal.discard()
        print("robot: recording; press Enter to end the episode", file=sys.stderr, flush=True)
    frames, samples = [], []
    writer = EpisodeWriter(path, meta)  # a live recording: an interrupt keeps what was recorded, flagged
    try:
        while max_steps is None or len(frames) < max_steps:
            if leader is not None and leader.live and terminal is not None and terminal.line(0) is not None:
                break
            action = read()
            if action is None:
                break
            if robot.linked:  # the follower moves with its leader: this tick's observation and leader state
                after, logged = robot.observe(), action
            else:
                after = robot.step(action)
                logged = action if leader is not None or robot.sent is None else robot.sent
            writer.add_step(obs.time_ns, frame=obs.frame, action=logged, joint_state=obs.joint_state,
                            object_poses=obs.object_poses)
            frames.append(obs.frame)
            samples.append(obs.object_poses)
            obs = after
    except KeyboardInterrupt:
        robot.halt("the recording was interrupted")
        writer.close(interrupted="SIGINT/SIGTERM")
        raise
    except BaseException:
        writer.abort()
        raise
    if not frames:
        writer.abort()
        partial_path(path).unlink(missing_ok=True)
        return None
    samples.append(obs.object_poses)  # the state after the last action decides the outcome too
    if any(poses is None for poses in samples):
        label = label_unmeasured(writer, "", meta.family, meta.variant, frames, obs.time_ns, labeller)
        writer.close()
        return label.outcome if label is not None else "unlabelled"
    outcome = check_outcome(meta.family, meta.variant, PoseTrajectory.from_samples(samples))
    write_measured(writer.meta, outcome)
    writer.close()
    return writer.meta.outcome


def record_rig(options, families: list[str], episodes: int, out_dir: str | Path, *, leader_log: str | None = None,
               teleop: bool = False, labeller_for=lambda terminal: None, **kwargs) -> RigSummary:
    """`vptwin record` on the robot `options` names (`config.common.RobotOptions`): connected first (a rig that
    does not answer stops here), teleoperated by its leader arms (`teleop`, no `leader_log`) or by a recorded
    log's joint states, else scripted; `labeller_for(terminal)`: who labels what it does not measure, on the
    terminal the operator confirms layouts on; `kwargs`: `record_on_robot`'s."""
    leader = ReplayLeader(leader_log) if teleop and leader_log else None
    robot = Robot(options, linked=teleop and leader is None)
    try:
        if teleop and leader is None:
            leader = PiperLeader(robot)
        return record_on_robot(robot, options.robot, families, episodes, out_dir, leader=leader,
                               labeller=labeller_for(robot.terminal), terminal=robot.terminal, **kwargs)
    finally:
        robot.close()
