"""`vptwin replay`, `vptwin eval` and `vptwin report`'s configs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.records import SETTINGS, parse_seed_list
from vptwin_rt.config import opt
from vptwin_rt.config.common import check_devices, device, latent_cache, predictor_options, ray
from vptwin_rt.errors import VPTwinError

START_MODES = ("first", "perturbed")
FAILED_POOL = "failed"  # --context-seeds: each episode's failed rollouts, as its bank records them


@dataclass(frozen=True, kw_only=True)
class ReplayConfig:
    """A predictor run over episode logs, each episode's predictions written as a new log (`replay.runner`
    checks the predictor, name, start and context frames)."""

    logs: tuple[str, ...] = opt("logs", nargs="+",
                                help="episode logs, rollout banks or failure logs (.mcap), or folders")
    predictor: str = opt("--predictor",
                         help="copy-last | sim-seed0 | a checkpoint dir from `vptwin train` | package.module:factory")
    name: str = opt("--name", help="prediction stream name (letters, digits, _ - .)")
    out: str = opt("--out", help="folder for <episode_id>.pred-<NAME>.mcap")
    context_k: int | None = opt("--context-k", default=None, type=int,
                                help="distinct simulation rollouts shown (default: all; 0: none)")
    context_seeds: str | None = opt("--context-seeds", default=None,
                                    help="restrict the rollout pool to these seeds, e.g. 0,1,2; 'failed': each "
                                         "bank's failed rollouts (with --context-k K: the K lowest-index ones, the "
                                         "fail-context ablation)")
    context_label: str = opt("--context-label", default="", help="name of that pool in reports, e.g. fail")
    context_frames: int = opt("--context-frames", default=1, type=int,
                              help="observed frames given to the predictor (1)")
    start: str = opt("--start", default="first", choices=START_MODES,
                     help="first frame (default) or the perturbation onset of failure episodes")
    rollouts: str | None = opt("--rollouts", default=None,
                               help="folder holding <episode>.rollouts-<setting>.mcap (default: next to it)")
    setting: str | None = opt("--setting", default=None, choices=SETTINGS, help="which rollout bank to use")
    split: str | None = opt("--split", default=None, help="only episodes of this split, e.g. test (default: all given)")
    seed: int = opt("--seed", default=0, type=int,
                    help="evaluation seed: context draw and predictor noise (0)")
    model: str = opt("--model", default="",
                     help="model group (several training seeds of one model); default NAME")
    predictor_option: tuple[str, ...] = opt("--predictor-option", default=(), action="append", metavar="KEY=VALUE",
                                            help="keyword for a checkpoint predictor (e.g. decoder_steps=1) or a "
                                                 "plugin factory (JSON value), repeatable")
    overwrite: bool = opt("--overwrite", default=False, action="store_true",
                          help="replace prediction logs made with other settings")
    latent_cache: str | None = latent_cache()
    ray: str | None = ray()
    device: str = device("a checkpoint predictor's networks run")
    json: bool = opt("--json", default=False, action="store_true", help="print one JSON object per episode",
                     how=True)

    def __post_init__(self) -> None:
        check_devices(self)
        self.seed_pool  # noqa: B018 - a bad list is one line when the config is made
        self.predictor_options  # noqa: B018

    @property
    def out_dir(self) -> Path:
        return Path(self.out)

    @property
    def rollouts_dir(self) -> Path | None:
        return Path(self.rollouts) if self.rollouts else None

    @property
    def latent_cache_dir(self) -> Path | None:
        return Path(self.latent_cache) if self.latent_cache else None

    @property
    def model_group(self) -> str:
        """The model this run belongs to (several training seeds share one); default: the stream name."""
        return self.model or self.name

    @property
    def seed_pool(self) -> list[int] | str | None:
        """--context-seeds parsed: the seeds the rollout pool is restricted to, FAILED_POOL (each bank's failed
        rollouts) or None (no restriction)."""
        text = self.context_seeds
        if not text:
            return None
        if text.strip() == FAILED_POOL:
            return FAILED_POOL
        try:
            return parse_seed_list(text)
        except ValueError:
            raise VPTwinError(f"--context-seeds: expected a comma list of seed numbers or 'failed', got {text!r}"
                              ) from None

    @property
    def failed_pool(self) -> bool:
        """Whether the context comes from each bank's failed rollouts (`--context-seeds failed`)."""
        return self.seed_pool == FAILED_POOL

    @property
    def predictor_options(self) -> dict[str, Any]:
        """--predictor-option KEY=VALUE pairs as keywords (a JSON value where it parses, else the string)."""
        return predictor_options(self.predictor_option)


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """Predictions (pixel, LPIPS, FID, FVD) and planner critics scored into DuckDB tables."""

    logs: tuple[str, ...] = opt("logs", nargs="+",
                                help="prediction logs, planning-trial logs (and source episodes), or folders")
    db: str = opt("--db", help="DuckDB file for the metric tables (created if absent)")
    skip_unavailable: bool = opt("--skip-unavailable", default=False, action="store_true",
                                 help="run without metrics whose weights are missing (recorded as skipped, never "
                                      "as zeros)")
    weights_dir: str | None = opt("--weights-dir", default=None,
                                  help="folder holding the pretrained-weight files (also $VPTWIN_WEIGHTS_DIR)")
    no_fid_fvd: bool = opt("--no-fid-fvd", default=False, action="store_true",
                           help="skip the pooled FID / FVD (slow on a CPU)")
    size: int = opt("--size", default=128, type=int,
                    help="evaluate at SIZE x SIZE (default 128; 0: native size)")
    force: bool = opt("--force", default=False, action="store_true",
                      help="rescore prediction logs that did not change")
    cache: str | None = opt("--cache", default=None,
                            help="folder for cached real-data features (default: DB.features/)", how=True)
    ray: str | None = ray()
    device: str = device("the LPIPS, FID and FVD networks run")
    json: bool = opt("--json", default=False, action="store_true", help="print the run report as JSON", how=True)

    def __post_init__(self) -> None:
        check_devices(self)


@dataclass(frozen=True, kw_only=True)
class ReportConfig:
    """Markdown tables laid out like the paper's and PNG plots, from the metric tables."""

    db: str | None = opt("--db", default=None, help="DuckDB file written by `vptwin eval`")
    shards: tuple[str, ...] = opt("--shards", default=(), nargs="+", metavar="DIR",
                                  help="instead of --db: bench shards (`vptwin shard` folders, one family each) "
                                       "assembled into one report that names each shard's code version")
    out: str = opt("--out", help="folder for report.md and the PNG plots")
    baseline: str | None = opt("--baseline", default=None,
                               help="model shown first / as Baseline (default: the action-only model if known)")
    ours: str | None = opt("--ours", default=None,
                           help="model shown as Ours (default: the simulation-conditioned model if known)")
    no_plots: bool = opt("--no-plots", default=False, action="store_true", help="Markdown tables only")
    steps: str | None = opt("--steps", default=None,
                            help="a `vptwin bench` step list (JSON) whose wall times the report lists")

    def __post_init__(self) -> None:
        if (self.db is None) == (not self.shards):
            raise VPTwinError("give --db DB or --shards DIR [DIR ...], not both and not neither")
        if self.shards and self.steps:
            raise VPTwinError("--steps goes with --db; a shard carries its own steps")
