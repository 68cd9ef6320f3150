"""`vptwin critic spread|run|choose|report`'s configs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from schemas.records import PLANNING_FAMILIES
from vptwin_rt.config import group, opt
from vptwin_rt.config.common import BackendOptions, check_devices, device
from vptwin_rt.errors import VPTwinError


@dataclass(frozen=True, kw_only=True)
class _CriticWork:
    """The options of every critic step but the report: one family at one gap in a work folder, a split."""

    family: str = opt("--family", choices=PLANNING_FAMILIES)
    gap: float = opt("--gap", default=1.0, type=float,
                     help="sim-to-real gap scale of the proxy-real world (default 1: as designed; docs/world.md)")
    work: str = opt("--work", help="work folder of this family and gap (trial rows, logs, choices)")
    split: str = opt("--split", default="val", help="protocol split: val (default) or test")

    @property
    def work_dir(self) -> Path:
        return Path(self.work)


@dataclass(frozen=True, kw_only=True)
class _CriticPool(_CriticWork):
    """Those of the steps that build candidate pools: the demonstrations, how many trials and candidates."""

    demos: str = opt("--demos",
                     help="recorded demonstrations of the family (`vptwin record`, at the same --gap): the motion note")
    trials: int | None = opt("--trials", default=None, type=int,
                             help="the protocol's first N trials (default: all 30)")
    candidates: int = opt("--candidates", default=4, type=int, help="candidate whole plans per trial (default 4)")
    size: int = opt("--size", default=64, type=int, help="frame and rollout size in pixels (default 64)")

    @property
    def demos_dir(self) -> Path:
        return Path(self.demos)


@dataclass(frozen=True, kw_only=True)
class CriticSpreadConfig(_CriticPool):
    """The proposal spread chosen on val trials so that 30-70 % of the candidate pool fails in the proxy-real world."""


@dataclass(frozen=True, kw_only=True)
class CriticRunConfig(_CriticPool):
    """The protocol's trials of a split run: candidate plans, every critic's verdict, the real outcomes."""

    predictor: str | None = opt("--predictor", default=None,
                                help="the family's stage-2 failure-aware VPTwin-Core checkpoint (what b_vp judges "
                                     "with)")
    reference_predictor: bool = opt("--reference-predictor", default=False, action="store_true",
                                    help="debugging: let --predictor be copy-last, sim-seed0 or module:factory")
    seeds: int = opt("--seeds", default=10, type=int, help="twin rollout seeds per candidate (default 10)")
    spread: float | None = opt("--spread", default=None, type=float,
                               help="val only: the proposal spread (default: the one `vptwin critic spread` chose)")
    threads: int | None = opt("--threads", default=None, type=int, help="torch CPU threads of the predictor",
                              how=True)
    # out of the build record val and test compare (a how): a GPU run continues a work folder the CPU began
    device: str = device("the predictor (the --predictor checkpoint) runs")
    vlm: BackendOptions = group(BackendOptions)

    def __post_init__(self) -> None:
        check_devices(self)
        if self.threads is not None and self.threads < 1:
            raise VPTwinError(f"--threads must be >= 1, got {self.threads}")
        if self.spread is not None and self.split != "val":
            raise VPTwinError("--spread is for val runs; the test trials use the val-chosen spread")
        if self.reference_predictor and self.predictor is None:
            raise VPTwinError("--reference-predictor needs --predictor (copy-last, sim-seed0 or module:factory)")

    @property
    def checkpoint(self) -> str | None:
        """The VPTwin-Core checkpoint folder b_vp judges with (None with --reference-predictor: no checkpoint)."""
        return None if self.reference_predictor else self.predictor


@dataclass(frozen=True, kw_only=True)
class CriticChooseConfig(_CriticWork):
    """The bank vote's m and the graded critics' score thresholds chosen on the val rows."""

    seeds: int = opt("--seeds", default=10, type=int, help="the bank's seeds (default 10)")


@dataclass(frozen=True, kw_only=True)
class CriticReportConfig:
    """Tables, per-candidate CSV and the precision/recall-vs-gap plot of critic work folders."""

    works: tuple[str, ...] = opt("works", nargs="+", help="critic work folders (one family and gap each)")
    out: str = opt("--out", help="folder for report.md, candidates.csv and the plot")
    resamples: int = opt("--resamples", default=2000, type=int, help="bootstrap resamples (default 2000)")

    def __post_init__(self) -> None:
        if self.resamples < 100:
            raise VPTwinError(f"--resamples must be at least 100, got {self.resamples}")

    @property
    def work_dirs(self) -> list[Path]:
        return [Path(w) for w in self.works]

    @property
    def out_dir(self) -> Path:
        return Path(self.out)
