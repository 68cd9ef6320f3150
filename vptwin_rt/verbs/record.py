"""`vptwin record`: scripted demonstrations from the proxy-real world, or episodes on any robot (scripted or
teleoperated), into typed MCAP logs."""

from __future__ import annotations

import json

from recorder.signals import graceful_termination
from vptwin_rt.cli import verb
from vptwin_rt.config.record import RecordConfig


@verb("record", help="Record scripted demonstrations from the proxy-real world (kept = verified successes), or "
                     "episodes on a robot (--robot, --teleop leader)",
      config=RecordConfig)
def record_cmd(c: RecordConfig) -> int:
    from vptwin_rt.world.families import parse_families  # lazy: mujoco

    if c.on_robot:
        from vptwin_rt.world.rig_record import record_rig  # lazy: mujoco, pinocchio, scipy

        c.robot.check()
        with graceful_termination():  # SIGTERM like Ctrl-C: the episode kept, flagged; the robot held, disabled
            summary = record_rig(c.robot, parse_families(c.family), c.episodes, c.out, teleop=bool(c.teleop.teleop),
                                 leader_log=c.teleop.leader_log, labeller_for=c.label.labeller,
                                 placement=c.placement, variant=c.variant,
                                 seed=c.seed, size=c.size, seconds=c.teleop.seconds)
        if c.json:
            print(json.dumps(summary.as_dict(), indent=2))
        else:
            outcomes = ", ".join(f"{n} {what}" for what, n in sorted(summary.outcomes.items())) or "none"
            print(f"kept {len(summary.kept)} episodes in {c.out} ({outcomes})"
                  + (f"; {summary.empty} recorded nothing" if summary.empty else ""))
        return 0

    from vptwin_rt.world.record import record  # lazy: mujoco, pinocchio, scipy

    summary = record(
        parse_families(c.family),
        c.episodes,
        c.out,
        placement=c.placement,
        variant=c.variant,
        seed=c.seed,
        size=c.size,
        progress=True,
        gap=c.gap,
    )
    if c.json:
        print(json.dumps(summary.as_dict(), indent=2))
    else:
        print(f"kept {len(summary.kept)} of {summary.attempts} episodes in {c.out}")
        for reason, n in sorted(summary.rejected.items()):
            print(f"  rejected {n}: {reason}")
    return 0
