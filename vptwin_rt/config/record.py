"""`vptwin record`'s config."""

from __future__ import annotations

from dataclasses import dataclass

from vptwin_rt.config import group, opt
from vptwin_rt.config.common import LabelOptions, RobotOptions
from vptwin_rt.errors import VPTwinError


@dataclass(frozen=True, kw_only=True)
class TeleopOptions:
    """A teleoperated demonstration (`world/rig_record.py`, docs/rig.md): the leader arms' joint states are the
    actions, beside the follower's joint state and the camera."""

    teleop: str | None = opt("--teleop", default=None, choices=("leader",),
                             help="record teleoperated demonstrations: the leader arms' joint states are the actions "
                                  "(--robot piper: the Piper leader arms on the followers' CAN buses; or "
                                  "--leader-log)")
    leader_log: str | None = opt("--leader-log", default=None, metavar="LOG",
                                 help="with --teleop leader: a recorded episode whose actions stand in for the leader "
                                      "arms' joint states, commanding the --robot")
    seconds: float | None = opt("--seconds", type=float, default=None,
                                help="with --teleop leader: end each episode after this long (default: when the "
                                     "leader log ends, or when the operator presses Enter)")

    def __post_init__(self) -> None:
        if self.teleop is None and (self.leader_log or self.seconds is not None):
            raise VPTwinError("--leader-log and --seconds are for --teleop leader")
        if self.seconds is not None and not self.seconds > 0:
            raise VPTwinError(f"--seconds must be positive, got {self.seconds}")


@dataclass(frozen=True, kw_only=True)
class RecordConfig:
    """Scripted demonstrations of some families from the proxy-real world (`world.record` checks the values), or
    episodes on any robot, scripted or teleoperated (`world.rig_record`)."""

    family: str = opt("--family", help="a task family, a comma list, or 'all'")
    episodes: int = opt("--episodes", type=int, help="attempts per family (only successes are kept)")
    out: str = opt("--out", help="output directory for the .mcap logs")
    placement: str | None = opt("--placement", default=None,
                                help="one marker slot (center/left/right/far/near); default: all listed")
    variant: str | None = opt("--variant", default=None, keyed_when_set=True,
                              help="one variant of the family (e.g. green-relocate); default: all listed")
    seed: int = opt("--seed", default=0, type=int, help="recording seed (same seed, same bytes)", shown=True)
    size: int = opt("--size", default=128, type=int, help="frame width and height in pixels (default 128)")
    gap: float = opt("--gap", default=1.0, type=float,
                     help="sim-to-real gap scale of the proxy-real world's hidden physics (default 1: as designed; "
                          "2 doubles every hidden range around the twin's nominal value; docs/world.md)")
    robot: RobotOptions = group(RobotOptions, keyed_when_set=True)
    teleop: TeleopOptions = group(TeleopOptions, keyed_when_set=True)
    label: LabelOptions = group(LabelOptions, keyed_when_set=True)
    json: bool = opt("--json", default=False, action="store_true", help="print the summary as JSON", how=True)

    def __post_init__(self) -> None:
        if self.on_robot and self.gap != 1.0:
            raise VPTwinError("--gap scales the proxy-real world's scripted recording, not --robot or --teleop")
        if self.teleop.teleop and not self.teleop.leader_log and self.robot.robot != "piper":
            raise VPTwinError("--teleop leader reads the Piper leader arms (--robot piper) or a recorded episode "
                              "standing in for them (--leader-log LOG)")

    @property
    def on_robot(self) -> bool:
        """Recorded on a driver by name or teleoperated (`world.rig_record`), not the scripted, verified path."""
        return self.robot.robot != "proxy-real" or self.teleop.teleop is not None
