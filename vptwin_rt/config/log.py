"""`vptwin log info|validate|recover`'s configs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vptwin_rt.config import opt
from vptwin_rt.config.common import named_files


@dataclass(frozen=True, kw_only=True)
class LogInfoConfig:
    """A human (or JSON) summary of one log: channels, counts, duration, metadata."""

    file: str = opt("file", help="an .mcap log")
    json: bool = opt("--json", default=False, action="store_true", help="print machine-readable JSON", how=True)


@dataclass(frozen=True, kw_only=True)
class LogValidateConfig:
    """Every message of some logs checked against its schema and the log invariants."""

    files: tuple[str, ...] = opt("files", nargs="+", help=".mcap logs or directories holding them")
    json: bool = opt("--json", default=False, action="store_true", help="print problems as JSON", how=True)

    def paths(self) -> list[Path]:
        """The logs named (directories searched for *.mcap); VPTwinError when there is none."""
        return named_files(self.files)


@dataclass(frozen=True, kw_only=True)
class LogRecoverConfig:
    """A valid log with every complete chunk of a crashed recording."""

    input: str = opt("input", help="an unfinished or damaged .mcap (e.g. a .mcap.partial left by a crash)")
    output: str = opt("output", help="where to write the recovered log")
    overwrite: bool = opt("--overwrite", default=False, action="store_true")
