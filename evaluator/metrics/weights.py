"""The one place that knows every pretrained-weight file: its name, where it is looked for, how it is loaded.

Weights are never downloaded. For each file the search order is:

1. an explicit path for that file (`WeightsConfig.paths[key]`); if given, it is the only place looked at;
2. `WeightsConfig.weights_dir / <file name>`;
3. `$VPTWIN_WEIGHTS_DIR / <file name>`;
4. `torch.hub.get_dir() / "checkpoints" / <file name>` (honours `$TORCH_HOME`; the standard torch hub cache,
   where torchvision and torch-fidelity would have put the file themselves).

When files are missing, `require()` raises one MissingWeightsError naming each missing file, the metric
that needs it, where to put it and where it is published.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import torch

from vptwin_rt.errors import MissingWeightsError

WEIGHTS_DIR_ENV = "VPTWIN_WEIGHTS_DIR"


@dataclass(frozen=True)
class WeightSpec:
    """A pretrained-weight file one metric needs."""

    key: str  # identifier used in WeightsConfig.paths
    metric: str  # the metric that needs it
    file_name: str  # name in the torch hub cache (the name the upstream loader itself uses)
    description: str
    published_at: str  # where a user can fetch it by hand; this tool never does


FID_INCEPTION = WeightSpec(
    key="fid_inception",
    metric="fid",
    file_name="weights-inception-2015-12-05-6726825d.pth",
    description="Inception-v3 (TF 2015-12-05 port) used by torch-fidelity / TorchMetrics FID",
    published_at="https://github.com/toshas/torch-fidelity/releases/download/v0.2.0/"
    "weights-inception-2015-12-05-6726825d.pth",
)
LPIPS_ALEXNET = WeightSpec(
    key="lpips_alexnet",
    metric="lpips",
    file_name="alexnet-owt-7be5be79.pth",
    description="torchvision AlexNet (ImageNet) backbone of TorchMetrics LPIPS 'alex'",
    published_at="https://download.pytorch.org/models/alexnet-owt-7be5be79.pth",
)
FVD_I3D = WeightSpec(
    key="fvd_i3d",
    metric="fvd",
    file_name="i3d_torchscript.pt",
    description="Kinetics-400 I3D TorchScript detector distributed with StyleGAN-V",
    published_at="https://www.dropbox.com/s/ge9e5ujwgetktms/i3d_torchscript.pt?dl=1",
)
WEIGHT_SPECS: dict[str, WeightSpec] = {spec.key: spec for spec in (FID_INCEPTION, LPIPS_ALEXNET, FVD_I3D)}
SPEC_FOR_METRIC: dict[str, WeightSpec] = {spec.metric: spec for spec in WEIGHT_SPECS.values()}


@dataclass(frozen=True)
class WeightsConfig:
    """Where the user keeps weights, beyond the torch hub cache (both fields optional)."""

    weights_dir: Path | None = None
    paths: Mapping[str, Path] = field(default_factory=dict)  # WeightSpec.key -> file


def hub_checkpoints_dir() -> Path:
    return Path(torch.hub.get_dir()) / "checkpoints"


def candidate_paths(spec: WeightSpec, config: WeightsConfig | None = None) -> list[Path]:
    """Every place `spec` is looked for, in search order."""
    config = config or WeightsConfig()
    if spec.key in config.paths:
        return [Path(config.paths[spec.key]).expanduser()]
    folders = []
    if config.weights_dir is not None:
        folders.append(Path(config.weights_dir).expanduser())
    if os.environ.get(WEIGHTS_DIR_ENV):
        folders.append(Path(os.environ[WEIGHTS_DIR_ENV]).expanduser())
    folders.append(hub_checkpoints_dir())
    return [folder / spec.file_name for folder in folders]


def find(spec: WeightSpec, config: WeightsConfig | None = None) -> Path | None:
    """The first existing candidate file, or None."""
    return next((path for path in candidate_paths(spec, config) if path.is_file()), None)


def require(specs: Iterable[WeightSpec], config: WeightsConfig | None = None) -> dict[str, Path]:
    """Paths of all `specs` (by key), or one MissingWeightsError listing every missing file."""
    specs = list(specs)
    found = {spec.key: find(spec, config) for spec in specs}
    missing = [spec for spec in specs if found[spec.key] is None]
    if missing:
        raise MissingWeightsError(missing_message(missing, config))
    return {key: path for key, path in found.items() if path is not None}


def missing_message(missing: Iterable[WeightSpec], config: WeightsConfig | None = None) -> str:
    """One line: for each missing file, which metric needs it, where it goes, where it is published."""
    parts = []
    for spec in missing:
        where = candidate_paths(spec, config)
        if spec.key in (config or WeightsConfig()).paths:
            place = f"expected at {where[0]} (the path given for it)"
        else:
            place = f"put it at {where[-1]}"
            if len(where) > 1:
                place += " (also looked in " + ", ".join(str(path.parent) for path in where[:-1]) + ")"
        parts.append(f"{spec.metric.upper()} needs {spec.file_name} [{spec.description}]: {place};"
                     f" published at {spec.published_at}")
    return (
        "missing pretrained weights (never downloaded): " + " | ".join(parts)
        + f" | or set ${WEIGHTS_DIR_ENV} to a folder holding them, or skip these metrics (skip_unavailable)"
    )



@contextmanager
def weights_only_loads() -> Iterator[None]:
    """Make every torch.load inside the block weights_only=True, including third-party loaders.

    torch-fidelity and torchvision call torch.load(..., weights_only=False) on the files we hand them; this
    torch switch (TORCH_FORCE_WEIGHTS_ONLY_LOAD, read at each call) overrides that, so a file can only ever
    deserialize tensors and plain containers, never run pickled code.
    """
    name = "TORCH_FORCE_WEIGHTS_ONLY_LOAD"
    previous = os.environ.get(name)
    os.environ[name] = "1"
    try:
        yield
    finally:
        if previous is None:
            del os.environ[name]
        else:
            os.environ[name] = previous
