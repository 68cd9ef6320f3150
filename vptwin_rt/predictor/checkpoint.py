"""Checkpoint directories written by `vptwin train` and read by `load_predictor`.

    DIR/config.json          model config, family, and per stage: steps done, seed, context mode, data hashes
                             (and the device and precision when they were not the CPU's float32)
    DIR/stage1.safetensors   encoder + decoder weights
    DIR/stage2.safetensors   dynamics weights (with the action normalisation bounds)
    DIR/stage{1,2}_state.pt  optimizer + RNG state for --resume (plain tensors/containers: weights_only=True)
Every file is written to a temporary name and renamed, so an interrupted save never leaves a torn file. Weights
are written from CPU copies, float32 as trained whatever the device, and read onto the CPU, then moved: a
checkpoint loads on any device, whichever trained it.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch
from safetensors.torch import save_file

from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor.config import PredictorConfig, config_from_dict
from vptwin_rt.predictor.model import VPTwinCore
from vptwin_rt.weights_io import LOAD_ERRORS, load_error_line, read_safetensors

FORMAT = "vptwin-predictor/1"
CONFIG_FILE = "config.json"


def weights_file(stage: int) -> str:
    return f"stage{stage}.safetensors"


def state_file(stage: int) -> str:
    return f"stage{stage}_state.pt"


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def read_manifest(directory: Path) -> dict:
    path = Path(directory) / CONFIG_FILE
    if not path.is_file():
        raise VPTwinError(f"{directory}: not a predictor checkpoint directory (no {CONFIG_FILE})")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise VPTwinError(f"{path}: unreadable checkpoint config ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else None
        raise VPTwinError(f"{path}: format {found!r} is not {FORMAT!r}")
    try:  # a bad field is reported here, with the file it is in
        manifest_config(manifest)
    except VPTwinError as exc:
        raise VPTwinError(f"{path}: {exc}") from None
    except (KeyError, TypeError, AttributeError) as exc:
        raise VPTwinError(f"{path}: no usable model config ({exc!r})") from None
    return manifest


def write_manifest(directory: Path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=2, sort_keys=True)
    _atomic(Path(directory) / CONFIG_FILE, lambda p: p.write_text(text))


def new_manifest(config: PredictorConfig, family: str) -> dict:
    return {"format": FORMAT, "family": family, "config": config.to_dict(), "stages": {}}


def manifest_config(manifest: dict) -> PredictorConfig:
    return config_from_dict(manifest["config"])


def module_state(model: VPTwinCore, stage: int) -> dict[str, torch.Tensor]:
    """The stage's tensors by name, on the CPU."""
    modules = {"encoder": model.encoder, "decoder": model.decoder} if stage == 1 else {"dynamics": model.dynamics}
    return {f"{name}.{k}": v.detach().cpu().contiguous() for name, m in modules.items()
            for k, v in m.state_dict().items()}


def save_weights(directory: Path, model: VPTwinCore, stage: int) -> None:
    tensors = module_state(model, stage)
    _atomic(Path(directory) / weights_file(stage), lambda p: save_file(tensors, str(p)))


def load_weights(directory: Path, model: VPTwinCore, stage: int) -> None:
    path = Path(directory) / weights_file(stage)
    tensors = read_safetensors(path, f"vptwin train --stage {stage} --out {directory}")
    modules = {"encoder": model.encoder, "decoder": model.decoder} if stage == 1 else {"dynamics": model.dynamics}
    for name, module in modules.items():
        prefix = name + "."
        part = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
        try:
            module.load_state_dict(part, strict=True)
        except RuntimeError as exc:
            first = str(exc).splitlines()[0]
            raise VPTwinError(f"{path}: weights do not match the config in {CONFIG_FILE} ({first})") from exc


def save_state(directory: Path, stage: int, optimizer: torch.optim.Optimizer, generator: torch.Generator,
               step: int, device: torch.device | None = None) -> None:
    """The optimizer and the generators (a GPU run's generator of that GPU too, for its dropout)."""
    state = {"optimizer": optimizer.state_dict(), "generator": generator.get_state(),
             "torch_rng": torch.get_rng_state(), "step": step}
    if device is not None and device.type == "cuda":
        state["cuda_rng"] = torch.cuda.get_rng_state(device)
    _atomic(Path(directory) / state_file(stage), lambda p: torch.save(state, p))


def load_state(directory: Path, stage: int) -> dict:
    """The training state, on the CPU (a GPU run's optimizer moments go back to its parameters' device when the
    optimizer loads them)."""
    path = Path(directory) / state_file(stage)
    if not path.is_file():
        raise VPTwinError(f"{directory}: nothing to resume for stage {stage} (no {state_file(stage)})")
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except LOAD_ERRORS as exc:
        raise VPTwinError(f"{path}: unreadable training state ({load_error_line(exc)})") from exc


def resumable_steps(directory: Path, stage: int, total_steps: int) -> int:
    """The steps an interrupted `vptwin train` of `stage` toward `total_steps` left in `directory`, to go on
    from with --resume (0: none: no checkpoint, a finished one, or one toward another step count)."""
    try:
        record = read_manifest(directory)["stages"].get(str(stage)) or {}
    except VPTwinError:
        return 0
    done = record.get("steps")
    if (record.get("total_steps") != total_steps or not isinstance(done, int) or not 0 < done < total_steps
            or not (Path(directory) / state_file(stage)).is_file()):
        return 0
    return done


def checkpoint_hash(directory: Path) -> str:
    """sha256 over the weights files (stage 1 then stage 2): identifies the exact predictor."""
    digest = hashlib.sha256()
    for stage in (1, 2):
        path = Path(directory) / weights_file(stage)
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()


def load_model(directory: Path, device: torch.device | None = None) -> tuple[VPTwinCore, dict]:
    """A trained predictor (both stages) from a checkpoint directory, in eval mode, on `device` (default the
    CPU)."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    model = VPTwinCore(manifest_config(manifest), with_dynamics=True)
    load_weights(directory, model, 1)
    load_weights(directory, model, 2)
    return model.to(device or "cpu").eval(), manifest
