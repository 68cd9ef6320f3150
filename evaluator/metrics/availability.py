"""Which metrics can run here, and the skip-unavailable policy.

Pixel metrics always run. LPIPS, FID and FVD need a pretrained-weight file each (see `weights`). A caller
asks for a plan before scoring anything: by default a missing file stops the run with one message listing
every missing file; with `skip_unavailable=True` the other metrics run and the missing ones come back as
`SkippedMetric` records, to be stored as skipped (a NULL value with its reason), never as zeros.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from evaluator.metrics import weights
from vptwin_rt.errors import MissingWeightsError, VPTwinError

PIXEL_METRICS = ("mse", "psnr", "ssim", "uiqi")
NETWORK_METRICS = ("lpips", "fid", "fvd")
ALL_METRICS = PIXEL_METRICS + NETWORK_METRICS


@dataclass(frozen=True)
class SkippedMetric:
    metric: str
    reason: str


@dataclass(frozen=True)
class MetricPlan:
    run: tuple[str, ...]  # metrics to compute, in ALL_METRICS order
    skipped: tuple[SkippedMetric, ...]
    weight_files: Mapping[str, Path]  # metric -> weights file it will load


def available_metrics(config: weights.WeightsConfig | None = None) -> dict[str, bool]:
    """metric name -> whether it can run on this machine now."""
    return {
        name: name in PIXEL_METRICS or weights.find(weights.SPEC_FOR_METRIC[name], config) is not None
        for name in ALL_METRICS
    }


def plan_metrics(
    requested: Iterable[str] = ALL_METRICS,
    config: weights.WeightsConfig | None = None,
    *,
    skip_unavailable: bool = False,
) -> MetricPlan:
    """Decide what runs; raise MissingWeightsError (all missing files in one message) unless skipping."""
    wanted = list(dict.fromkeys(requested))
    unknown = [name for name in wanted if name not in ALL_METRICS]
    if unknown:
        raise VPTwinError(f"unknown metric(s) {', '.join(unknown)}; known: {', '.join(ALL_METRICS)}")
    files: dict[str, Path] = {}
    missing: list[weights.WeightSpec] = []
    for name in wanted:
        if name in NETWORK_METRICS:
            spec = weights.SPEC_FOR_METRIC[name]
            path = weights.find(spec, config)
            if path is None:
                missing.append(spec)
            else:
                files[name] = path
    if missing and not skip_unavailable:
        raise MissingWeightsError(weights.missing_message(missing, config))
    skipped = tuple(SkippedMetric(spec.metric, weights.missing_message([spec], config)) for spec in missing)
    skipped_names = {item.metric for item in skipped}
    run = tuple(name for name in ALL_METRICS if name in wanted and name not in skipped_names)
    return MetricPlan(run=run, skipped=skipped, weight_files=files)
