"""`vptwin index`, `vptwin sql`, `vptwin import aloha-hdf5 / lerobot` and `vptwin export lerobot`'s configs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from evaluator.sql import FORMATS
from schemas.records import FAMILIES, SPLITS
from vptwin_rt.config import opt
from vptwin_rt.config.common import named_files


@dataclass(frozen=True, kw_only=True)
class IndexConfig:
    """The DuckDB index of some logs, built or refreshed from their MCAP summaries."""

    logs: tuple[str, ...] = opt("logs", nargs="+", help=".mcap logs, or directories searched recursively for *.mcap")
    db: str = opt("--db", help="DuckDB file to create or refresh")
    json: bool = opt("--json", default=False, action="store_true", help="print the report as JSON", how=True)


@dataclass(frozen=True, kw_only=True)
class SqlConfig:
    """One read-only SQL query on the index / metrics database (`evaluator.sql` checks it)."""

    query: str = opt("query",
                     help='SQL to run (read-only), e.g. "SELECT family, count(*) FROM episodes GROUP BY 1"')
    db: str = opt("--db", help="DuckDB file (from `vptwin index`)")
    format: str = opt("--format", choices=FORMATS, default="table", help="output format (default: table)")
    allow_files: bool = opt("--allow-files", default=False, action="store_true",
                            help="let the query read and write files (COPY, ATTACH, read_csv...); off by default")


@dataclass(frozen=True, kw_only=True)
class ImportAlohaHdf5Config:
    """ALOHA/ACT HDF5 episodes converted into VPTwin episode logs (the importer checks the rates)."""

    files: tuple[str, ...] = opt("files", nargs="+", help="ALOHA/ACT episode .hdf5 files, or directories holding them")
    out: str = opt("--out", help="folder for the .mcap logs (one per episode, same stem)")
    family: str = opt("--family", choices=FAMILIES, help="task family recorded in the metadata")
    camera: str | None = opt("--camera", default=None,
                             help="camera under /observations/images (default: the first, alphabetically)")
    fps: float | None = opt("--fps", type=float, default=None,
                            help="target rate; frames are picked (default: keep the source rate)")
    source_fps: float = opt("--source-fps", type=float, default=50.0,
                            help="rate the file was recorded at (ALOHA: 50)")
    size: str | None = opt("--size", default=None,
                           help="target frame size WxH or N for NxN, cv2 INTER_AREA (default: keep)")
    split: str = opt("--split", default="", choices=SPLITS, help="dataset split recorded in the metadata")
    overwrite: bool = opt("--overwrite", default=False, action="store_true", help="replace existing output logs")

    def __post_init__(self) -> None:
        self.frame_size()  # a bad --size is one line when the config is made

    def frame_size(self) -> tuple[int, int] | None:
        """`--size` as (width, height); None: keep the source size."""
        from recorder.importers import parse_size  # lazy: cv2, h5py

        return parse_size(self.size)

    def paths(self) -> list[Path]:
        """The episode files named (directories searched for *.hdf5); VPTwinError when there is none."""
        return named_files(self.files, "*.hdf5")


@dataclass(frozen=True, kw_only=True)
class ImportLerobotConfig:
    """A local LeRobot dataset converted into VPTwin episode logs (the importer checks the keys)."""

    dataset: str = opt("dataset", help="a local LeRobot dataset folder (v2.0, v2.1 or v3.0; nothing is downloaded)")
    out: str = opt("--out", help="folder for the .mcap logs (one per episode)")
    family: str = opt("--family", choices=FAMILIES, help="task family recorded in the metadata")
    camera: str | None = opt("--camera", default=None,
                             help="video feature to import, e.g. observation.images.top or top "
                                  "(default: the first in info.json)")
    action_key: str | None = opt("--action-key", default=None,
                                 help="14-D feature to log as /robot/action (default: action)")
    state_key: str | None = opt("--state-key", default=None,
                                help="14-D feature to log as /robot/joint_state (default: observation.state)")
    split: str = opt("--split", default="", choices=SPLITS, help="dataset split recorded in the metadata")
    overwrite: bool = opt("--overwrite", default=False, action="store_true", help="replace existing output logs")


@dataclass(frozen=True, kw_only=True)
class ExportLerobotConfig:
    """VPTwin episode logs written as a LeRobot dataset (v3.0 or v2.1)."""

    logs: tuple[str, ...] = opt("logs", nargs="+",
                                help="episode logs, with their rollout banks and prediction logs where "
                                     "wanted as extra cameras (files or directories)")
    out: str = opt("--out", help="dataset folder to create (absent or empty)")
    format: str = opt("--format", default="v3.0", choices=("v3.0", "v2.1"), help="LeRobot codebase version")
    overwrite: bool = opt("--overwrite", default=False, action="store_true",
                          help="replace --out when it holds a previous export")
