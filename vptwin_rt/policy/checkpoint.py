"""Policy checkpoint directories written by `vptwin train-policy` and read by `vptwin plan --planner open-loop`.

    DIR/config.json            format, family, PolicyConfig, training record (steps, seed, losses, data hashes)
    DIR/policy.safetensors     weights and the action / joint-state normalisation (model buffers)

Both are published by rename (`files.atomic_path`), the weights first, so a reader never sees a torn file and a
directory whose config.json exists names weights that were completely written. Loading never runs code from
the files (safetensors + JSON only).
"""

from __future__ import annotations

import json
from pathlib import Path

from vptwin_rt.errors import VPTwinError
from vptwin_rt.files import atomic_path, atomic_write_text, file_sha256
from vptwin_rt.weights_io import read_safetensors

FORMAT = "vptwin-policy/1"
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "policy.safetensors"


def read_manifest(directory: str | Path) -> dict:
    directory = Path(directory)
    path = directory / CONFIG_FILE
    if not path.is_file():
        raise VPTwinError(f"{directory}: not a policy checkpoint directory (no {CONFIG_FILE}; train one with "
                          "`vptwin train-policy`)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VPTwinError(f"{path}: unreadable policy config ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else None
        raise VPTwinError(f"{path}: format {found!r} is not {FORMAT!r}")
    return manifest


def save(directory: str | Path, model, manifest: dict) -> None:
    """Weights (with normalisation buffers), then the manifest."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}  # loads on any device
    with atomic_path(directory / WEIGHTS_FILE) as tmp:
        save_file(tensors, str(tmp))
    atomic_write_text(directory / CONFIG_FILE, json.dumps(manifest, indent=2, sort_keys=True))


def load(directory: str | Path, device=None):
    """(ChunkPolicy in eval mode on `device`, default the CPU, manifest) from a checkpoint directory, or
    VPTwinError with one line."""
    from vptwin_rt.policy.model import ChunkPolicy, PolicyConfig  # lazy: torch

    directory = Path(directory)
    manifest = read_manifest(directory)
    try:
        config = PolicyConfig.from_dict(manifest["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise VPTwinError(f"{directory / CONFIG_FILE}: bad policy config ({exc})") from None
    path = directory / WEIGHTS_FILE
    tensors = read_safetensors(path, f"vptwin train-policy --out {directory}")
    model = ChunkPolicy(config)
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise VPTwinError(f"{path}: weights do not match the config in {CONFIG_FILE} ({first})") from exc
    return model.to(device or "cpu").eval(), manifest


def policy_id(directory: str | Path) -> str:
    """`policy@<first 12 hex of the weights' sha256>`: names the exact policy in trial provenance."""
    return f"policy@{file_sha256(Path(directory) / WEIGHTS_FILE)[:12]}"
