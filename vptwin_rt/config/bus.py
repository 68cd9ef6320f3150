"""`vptwin bus play|record|estop|layout-ready`'s configs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vptwin_rt.bus.session import DEFAULT_ENDPOINT
from vptwin_rt.config import opt
from vptwin_rt.errors import VPTwinError


def _endpoint(role: str, default: bool):
    """`--listen` / `--connect ENDPOINT` (repeatable); `default`: this verb's role when neither is given."""
    text = f"endpoint to {'listen on' if role == 'listen' else 'connect to'}"
    return opt(f"--{role}", action="append", default=None, metavar="ENDPOINT",
               help=f"{text} (default for this verb: {DEFAULT_ENDPOINT})" if default else text)


def _session():
    return opt("--session", default="default", help="bus session name (key prefix vptwin/<session>/)")


def _endpoints(listen, connect, default_role: str) -> tuple[list[str], list[str]]:
    listen, connect = list(listen or ()), list(connect or ())
    if not listen and not connect:
        (listen if default_role == "listen" else connect).append(DEFAULT_ENDPOINT)
    return listen, connect


@dataclass(frozen=True, kw_only=True)
class BusPlayConfig:
    """Logged episodes published onto the Zenoh bus at their recorded pace."""

    logs: tuple[str, ...] = opt("logs", nargs="+", help="episode logs or directories")
    rate: float = opt("--rate", type=float, default=1.0, help="1 = recorded pace, 0 = as fast as possible")
    wait: float = opt("--wait", type=float, default=10.0, help="seconds to wait for a subscriber")
    publisher_id: str = opt("--publisher-id", default="bus-play",
                            help="id stamped on every sample (keep it across restarts so a recorder sees the "
                                 "restart)")
    listen: tuple[str, ...] | None = _endpoint("listen", default=True)
    connect: tuple[str, ...] | None = _endpoint("connect", default=False)
    session: str = _session()

    @property
    def endpoints(self) -> tuple[list[str], list[str]]:
        """(listen, connect): as given, else listening on the default endpoint."""
        return _endpoints(self.listen, self.connect, "listen")


@dataclass(frozen=True, kw_only=True)
class BusRecordConfig:
    """Episodes published on the Zenoh bus recorded into typed logs."""

    out: Path = opt("--out", type=Path, help="directory for the recorded episode logs")
    episodes: int | None = opt("--episodes", type=int, default=None,
                               help="stop after this many episodes have ended (a run cut short by a restarted "
                                    "publisher is kept but not counted)")
    idle_timeout: float = opt("--idle-timeout", type=float, default=30.0, help="stop after this many idle seconds")
    overwrite: bool = opt("--overwrite", default=False, action="store_true",
                          help="replace logs of the same episode id that were there before this run (an "
                               "episode that starts again during the run is always a new attempt, "
                               "<episode>.attempt2.mcap ...)")
    listen: tuple[str, ...] | None = _endpoint("listen", default=False)
    connect: tuple[str, ...] | None = _endpoint("connect", default=True)
    session: str = _session()

    def __post_init__(self) -> None:
        if self.episodes is not None and self.episodes < 1:
            raise VPTwinError("--episodes must be at least 1")
        if self.idle_timeout <= 0:
            raise VPTwinError("--idle-timeout must be positive")

    @property
    def endpoints(self) -> tuple[list[str], list[str]]:
        """(listen, connect): as given, else connecting to the default endpoint."""
        return _endpoints(self.listen, self.connect, "connect")


@dataclass(frozen=True, kw_only=True)
class _ToRobotNode:
    """A control message to the robot nodes on the bus (sent once one listens)."""

    wait: float = opt("--wait", type=float, default=5.0, help="seconds to wait for a robot node to hear it")
    listen: tuple[str, ...] | None = _endpoint("listen", default=False)
    connect: tuple[str, ...] | None = _endpoint("connect", default=True)
    session: str = _session()

    @property
    def endpoints(self) -> tuple[list[str], list[str]]:
        """(listen, connect): as given, else connecting to the default endpoint."""
        return _endpoints(self.listen, self.connect, "connect")


@dataclass(frozen=True, kw_only=True)
class BusEstopConfig(_ToRobotNode):
    """An emergency stop sent to the robot nodes on the bus."""

    reason: str = opt("--reason", default="", help="why (shown in the robot's log lines and its error replies)")


@dataclass(frozen=True, kw_only=True)
class BusLayoutReadyConfig(_ToRobotNode):
    """The operator's go after a reset: the layout the robot node asked for is set out."""

    operator: str | None = opt("--operator", default=None, metavar="NAME",
                               help="who set it out (in the message and the robot's log line; default: the login "
                                    "name)")
