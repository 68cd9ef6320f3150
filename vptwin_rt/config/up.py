"""`vptwin up`'s config, and that of each node process it starts (`vptwin_rt.runtime.node`)."""

from __future__ import annotations

from dataclasses import dataclass

from schemas import topics
from vptwin_rt.bus.session import DEFAULT_ENDPOINT, check_endpoint, check_wire_name
from vptwin_rt.config import group, opt
from vptwin_rt.config.common import BackendOptions, RobotOptions, check_devices, device
from vptwin_rt.errors import VPTwinError

KINDS = ("predictor", "sim", "robot", "judge", "camera", "policy")


@dataclass(frozen=True, kw_only=True)
class UpConfig:
    """Runtime nodes started on the bus around a hub, each node that dies reported by name."""

    nodes: str = opt("--nodes", default="robot,sim,predictor,judge",
                     help="comma list of node kinds (robot, sim, predictor, judge, camera, policy), optionally "
                          "name=kind (default: the first four)")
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
    device: str = device("predictor nodes run a checkpoint's networks and policy nodes the policy")
    workers: int = opt("--workers", type=int, default=1, help="worker processes of each sim node")
    vlm: BackendOptions = group(BackendOptions, what="judge nodes' verdicts")
    robot: RobotOptions = group(RobotOptions, camera="camera nodes' source")
    policy: str | None = opt("--policy", default=None, metavar="DIR",
                             help="policy nodes' open-loop policy: a `vptwin train-policy` checkpoint directory")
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
    device: str = device("the predictor node runs a checkpoint's networks, or the policy node the policy")
    workers: int = opt("--workers", type=int, default=1, help="worker processes (sim nodes)")
    vlm: BackendOptions = group(BackendOptions, what="the judge node's verdicts")
    robot: RobotOptions = group(RobotOptions, camera="the source (camera nodes)")
    policy: str | None = opt("--policy", default=None, metavar="DIR", help="the checkpoint (policy nodes)")

    def __post_init__(self) -> None:
        check_devices(self)
        topics.check_name(check_wire_name(self.name, "node name"))
        check_wire_name(self.session, "bus session name")
