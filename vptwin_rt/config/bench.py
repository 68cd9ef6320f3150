"""`vptwin bench`'s and `vptwin demo`'s configs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vptwin_rt.bench.plan import SCALE_NAMES
from vptwin_rt.config import group, opt
from vptwin_rt.config.common import JobsOptions
from vptwin_rt.errors import VPTwinError


@dataclass(frozen=True, kw_only=True)
class BenchConfig:
    """The paper's video-prediction protocol at one scale, as one resumable pipeline."""

    scale: str = opt("--scale", default="micro", choices=SCALE_NAMES,
                     help="micro: CI, one family, minutes; small: a 2-core machine, hours; paper: the published "
                          "sizes, for a GPU (default micro)")
    families: str | None = opt("--families", default=None, help="comma list of task families (default: the scale's)")
    out: Path = opt("--out", default=Path("bench_out"), type=Path, help="output folder (default bench_out/)")
    run: JobsOptions = group(JobsOptions)
    planner_trials: int = opt("--planner-trials", default=0, type=int, metavar="N",
                              help="also run N critic-mode planning trials per planner (VPTwin with the failure-aware "
                                   "model, sim-only) and N open-loop policy trials on each planning family of the "
                                   "scale (tab:real_critic; default 0: none)")
    dry_run: bool = opt("--dry-run", default=False, action="store_true",
                        help="print every step's command, then check the scale's predictor config with one training "
                             "step per stage on synthetic data; records nothing")

    def __post_init__(self) -> None:
        if self.planner_trials < 0:
            raise VPTwinError(f"--planner-trials must be 0 or more, got {self.planner_trials}")

    @property
    def family_list(self) -> tuple[str, ...] | None:
        return tuple(f.strip() for f in self.families.split(",") if f.strip()) if self.families else None


@dataclass(frozen=True, kw_only=True)
class DemoConfig:
    """The end-to-end demo: the bench at its smallest real scale on one family, plus planning and a recording."""

    out: Path = opt("--out", default=Path("demo_out"), type=Path, help="directory for every demo output")
    quick: bool = opt("--quick", default=False, action="store_true",
                      help="the bench's micro scale (one family, 32 px, a few training steps) to see every step work")
    run: JobsOptions = group(JobsOptions)


@dataclass(frozen=True, kw_only=True)
class ShardConfig:
    """One bench run's results packed to commit: metric tables, steps, recording hashes, code version."""

    bench: str = opt("bench", help="a `vptwin bench` output folder")
    out: str | None = opt("--out", default=None, help="the shard folder to write (default: BENCH/shard; replaced "
                                                        "whole)")
