"""`vptwin up`'s config, and that of each node process it starts (`vptwin_rt.runtime.node`)."""

from __future__ import annotations

from dataclasses import dataclass

from schemas import topics
from vptwin_rt.bus.session import DEFAULT_ENDPOINT, check_endpoint, check_wire_name
from vptwin_rt.config import group, opt
from vptwin_rt.config.common import BackendOptions, check_devices, device
from vptwin_rt.errors import VPTwinError
from vptwin_rt.world import safety

KINDS = ("predictor", "sim", "robot", "judge", "camera")
ROBOTS = ("proxy-real", "piper", "replay")  # the robot drivers, by name (`vptwin_rt/runtime/drivers.py`)


@dataclass(frozen=True, kw_only=True)
class RobotOptions:
    """Which driver the robot node runs (docs/rig.md) and what it needs."""

    robot: str = opt("--robot", default="proxy-real", choices=ROBOTS,
                     help="robot: the driver: proxy-real (the embedded simulated rig, default), piper (the two "
                          "AgileX Piper arms over CAN; the camera node's frames), replay (a recorded episode "
                          "played back, for dry runs)")
    can_left: str = opt("--can-left", default="can0", metavar="IFACE", help="robot piper: the left arm's CAN interface")
    can_right: str = opt("--can-right", default="can1", metavar="IFACE",
                         help="robot piper: the right arm's CAN interface")
    piper_speed: int = opt("--piper-speed", type=int, default=100, metavar="PCT",
                           help="robot piper: the arms' own speed percentage for each command (1-100; the safety "
                                "layer's --max-joint-speed paces the commands themselves)")
    piper_old_zero: bool = opt("--piper-old-zero", action="store_true", default=False,
                                help="robot piper: the arms' firmware counts joints 2 and 3 from the rig model's "
                                     "zero (before S-V1.6-3; `python -m vptwin_rt.world.piper check` tells)")
    replay_log: str | None = opt("--replay-log", default=None, metavar="LOG",
                                 help="robot replay: the episode log to play back")

    def __post_init__(self) -> None:
        if self.robot == "replay" and not self.replay_log:
            raise VPTwinError("--robot replay needs --replay-log LOG (the episode to play back)")
        if not 1 <= self.piper_speed <= 100:
            raise VPTwinError(f"--piper-speed is a percentage from 1 to 100, not {self.piper_speed}")
        if self.robot == "piper" and self.can_left == self.can_right:
            raise VPTwinError(f"--can-left and --can-right name two interfaces, not {self.can_left!r} twice")


@dataclass(frozen=True, kw_only=True)
class SafetyOptions:
    """The robot node's safety layer (`vptwin_rt/world/safety.py`, docs/rig.md); joint limits and the
    workspace box come from the rig's model."""

    max_joint_speed: float = opt("--max-joint-speed", type=float, default=safety.MAX_JOINT_SPEED, metavar="RAD_S",
                                 help="robot: fastest an arm joint's command may move, rad/s (default pi per 1/15 s "
                                      "tick, wide enough for the scripted demos' wrist flips; a real Piper wants "
                                      "about 3); a faster command is clipped")
    max_joint_jump: float = opt("--max-joint-jump", type=float, default=safety.MAX_JOINT_JUMP, metavar="RAD",
                                help="robot: farthest an arm joint's command may be from its measured position, rad "
                                     "(default pi); a farther one is clipped")
    watchdog: float = opt("--watchdog", type=float, default=safety.WATCHDOG_S, metavar="S",
                          help="robot: hold the measured position when commands stop for this many seconds "
                               "mid-chunk (0: no watchdog)")

    def __post_init__(self) -> None:
        if not (self.max_joint_speed > 0 and self.max_joint_jump > 0 and self.watchdog >= 0):
            raise VPTwinError("--max-joint-speed and --max-joint-jump must be positive, --watchdog at least 0")

    def limits(self) -> safety.SafetyLimits:
        return safety.rig_limits(self.max_joint_speed, self.max_joint_jump, self.watchdog or None)


@dataclass(frozen=True, kw_only=True)
class UpConfig:
    """Runtime nodes started on the bus around a hub, each node that dies reported by name."""

    nodes: str = opt("--nodes", default="robot,sim,predictor,judge",
                     help="comma list of node kinds (robot, sim, predictor, judge, camera), optionally name=kind "
                          "(default: the first four)")
    listen: tuple[str, ...] | None = opt("--listen", action="append", default=None, metavar="ENDPOINT",
                                         help=f"where the hub listens (default {DEFAULT_ENDPOINT}, loopback only; "
                                              "e.g. unixsock-stream/PATH, or tcp/0.0.0.0:7447 to accept other "
                                              "machines)")
    connect: str | None = opt("--connect", default=None, metavar="ENDPOINT",
                              help="start no hub here: the nodes join the hub at ENDPOINT, another machine's "
                                   "`vptwin up --listen tcp/0.0.0.0:7447` (e.g. tcp/10.0.0.5:7447; a GPU machine's "
                                   "predictor node for the rest of the runtime)")
    session: str = opt("--session", default="default", help="bus session name (key prefix vptwin/<session>/)")
    predictor: str = opt("--predictor", default="copy-last",
                         help="predictor spec of predictor nodes: copy-last, sim-seed0, a checkpoint dir, "
                              "module:factory")
    device: str = device("predictor nodes run a checkpoint's networks")
    workers: int = opt("--workers", type=int, default=1, help="worker processes of each sim node")
    vlm: BackendOptions = group(BackendOptions, what="judge nodes' verdicts")
    robot: RobotOptions = group(RobotOptions)
    safety: SafetyOptions = group(SafetyOptions)
    camera: str = opt("--camera", default="0",
                      help="camera nodes' source: a device index, a video file or a stream URL (default 0)")
    duration: float | None = opt("--duration", type=float, default=None,
                                 help="stop after this many seconds (default: never)")
    ready_timeout: float = opt("--ready-timeout", type=float, default=300.0,
                               help="seconds to wait for every node")

    def __post_init__(self) -> None:
        check_devices(self)
        if self.connect is not None:
            check_endpoint(self.connect)
            if self.listen:
                raise VPTwinError("--listen starts a hub here and --connect joins one elsewhere: give one of them")

    def listen_endpoints(self) -> list[str]:
        """Where the hub listens: as given (checked), else the loopback default."""
        return [check_endpoint(e) for e in (self.listen or [DEFAULT_ENDPOINT])]


@dataclass(frozen=True, kw_only=True)
class NodeConfig:
    """One runtime node serving on the bus: its kind, its name, the hub it joins and its service's options."""

    kind: str = opt("kind", choices=KINDS)
    name: str = opt("--name")
    connect: str = opt("--connect", help="the hub's endpoint")
    session: str = opt("--session", default="default", help="bus session name")
    predictor: str = opt("--predictor", default="copy-last", help="predictor spec (predictor nodes)")
    device: str = device("the predictor node runs a checkpoint's networks")
    workers: int = opt("--workers", type=int, default=1, help="worker processes (sim nodes)")
    vlm: BackendOptions = group(BackendOptions, what="the judge node's verdicts")
    robot: RobotOptions = group(RobotOptions)
    safety: SafetyOptions = group(SafetyOptions)
    camera: str = opt("--camera", default="0", help="the source (camera nodes)")

    def __post_init__(self) -> None:
        check_devices(self)
        topics.check_name(check_wire_name(self.name, "node name"))
        check_wire_name(self.session, "bus session name")
