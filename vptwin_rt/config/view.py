"""`vptwin view`'s config."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vptwin_rt.bus.session import DEFAULT_ENDPOINT
from vptwin_rt.config import opt
from vptwin_rt.config.common import named_files
from vptwin_rt.errors import VPTwinError


@dataclass(frozen=True, kw_only=True)
class ViewConfig:
    """Logs, or the live bus, shown in Rerun: written to an .rrd file, in a spawned viewer or a running one."""

    logs: tuple[str, ...] = opt("logs", nargs="*", default=[],
                                help="episode / rollout / prediction logs or directories")
    save: Path | None = opt("--save", type=Path, default=None,
                            help="write an .rrd file instead of streaming to a viewer")
    spawn: bool = opt("--spawn", default=False, action="store_true",
                      help="start a native Rerun viewer (needs a display)")
    connect: str | None = opt("--connect", metavar="URL", default=None,
                              help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    bus: str | None = opt("--bus", metavar="ENDPOINT", nargs="?", const=DEFAULT_ENDPOINT, default=None,
                          help=f"view the live Zenoh bus instead of logs (default endpoint {DEFAULT_ENDPOINT})")
    session: str = opt("--session", default="default", help="bus session name")
    duration: float | None = opt("--duration", type=float, default=None,
                                 help="stop viewing the bus after this many seconds")
    sources: tuple[Path, ...] = opt("--sources", type=Path, action="append", default=[], metavar="DIR",
                                    help="where to find the source episodes of prediction logs that moved (by "
                                         "episode id; repeatable)")

    def __post_init__(self) -> None:
        if not (self.save or self.spawn or self.connect):
            raise VPTwinError("say where to show it: --save FILE.rrd, --spawn or --connect URL")
        if not self.logs and self.bus is None:
            raise VPTwinError("give logs to view, or --bus to watch the live bus")
        if self.logs and self.bus is not None:
            raise VPTwinError("view logs or the live bus, not both in one recording")

    def paths(self) -> list[Path]:
        """The logs named (directories searched for *.mcap); VPTwinError when logs were named but none found."""
        return named_files(self.logs)
