"""Which torch device a step runs its networks on (`--device cpu|cuda[:N]|auto`) and in which precision
(`--precision float32|bf16`), resolved here and nowhere else.

Every verb defaults to the CPU, so a result does not change with the machine it is computed on; `auto` is the
first CUDA device when torch sees one, else the CPU. Random numbers are drawn from CPU generators whatever the
device and then moved to it, so a CPU run is bit for bit what it was before the option existed. Checkpoints are
written from CPU copies of the weights (float32 whatever the device or precision) and read onto the CPU before
they are moved, so a checkpoint trained on one device loads on any. Outputs name the device and precision
they were made with only when these are not the defaults (`recorded`): a CPU float32 run writes the bytes it
always wrote.
"""

from __future__ import annotations

import re
from contextlib import nullcontext
from typing import TYPE_CHECKING

from vptwin_rt.errors import VPTwinError

if TYPE_CHECKING:
    import torch

CPU = "cpu"
FLOAT32 = "float32"
PRECISIONS = (FLOAT32, "bf16")
DEVICE_NAMES = "cpu, cuda, cuda:N or auto"
_NAME = re.compile(r"(cpu|auto|cuda(:\d+)?)")


def check_device(text: str) -> str:
    """`text` when it names a device this module resolves (no torch needed: a config checks it when made)."""
    if not isinstance(text, str) or not _NAME.fullmatch(text):
        raise VPTwinError(f"--device {text!r}: expected {DEVICE_NAMES}")
    return text


def check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise VPTwinError(f"--precision {precision!r}: expected {' or '.join(PRECISIONS)}")
    return precision


def resolve_device(text: str) -> torch.device:
    """The torch device `--device text` names; one line when it is not on this machine."""
    import torch  # lazy: torch

    if check_device(text) == CPU:
        return torch.device(CPU)
    available = torch.cuda.is_available()
    if text == "auto":
        return torch.device("cuda", torch.cuda.current_device()) if available else torch.device(CPU)
    if not available:
        built = f"CUDA {torch.version.cuda}" if torch.version.cuda else "without CUDA"
        raise VPTwinError(f"--device {text}: no CUDA device on this machine (torch {torch.__version__}, built "
                          f"{built}); use --device cpu or auto")
    count = torch.cuda.device_count()
    index = int(text.partition(":")[2] or torch.cuda.current_device())
    if index >= count:
        raise VPTwinError(f"--device {text}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
    return torch.device("cuda", index)


def autocast(device: torch.device, precision: str):
    """The context a forward pass runs in: bf16 autocast (convolutions, linear layers and attention in bf16; on
    CUDA norms, softmax and losses in float32; the weights float32) or nothing at all for float32. Allowed on the
    CPU too: one with bf16 instructions (AVX512-BF16, AMX) runs it faster (docs/predictor.md)."""
    if check_precision(precision) == FLOAT32:
        return nullcontext()
    import torch  # lazy: torch

    return torch.autocast(device.type, dtype=torch.bfloat16)


def to_device(tensor: torch.Tensor, device: torch.device) -> torch.Tensor:
    """A CPU tensor (a batch) on `device`: itself on the CPU; on CUDA copied from pinned memory without waiting,
    so the next batch is assembled while this one's copy and compute run."""
    if device.type == CPU:
        return tensor
    return tensor.pin_memory().to(device, non_blocking=True)


def recorded(device: torch.device | str | None, precision: str = FLOAT32, prefix: str = "") -> dict[str, str]:
    """What an output's provenance says about how it was computed: {prefix + "device": ..., prefix + "precision":
    ...}, each only when it is not the default (so a CPU float32 run's files stay byte for byte what they were)."""
    out = {}
    if device is not None and str(device) != CPU:
        out[prefix + "device"] = str(device)
    if precision != FLOAT32:
        out[prefix + "precision"] = precision
    return out


def recorded_of(model, prefix: str = "") -> dict[str, str]:
    """`recorded` of a predictor or a policy, from its `device` and `precision` where it has them (copy-last,
    sim-seed0 and a plugin have neither, so nothing is recorded of them; a remote one has them from its node)."""
    return recorded(getattr(model, "device", None), getattr(model, "precision", FLOAT32), prefix)


def key_mark(device: torch.device, precision: str = FLOAT32) -> str:
    """What a content key (a cache's) adds for numbers computed off the CPU or in bf16, which differ in their last
    bits: "" for the CPU's float32, so the keys made before devices were told apart stay valid."""
    return "".join(f"|{k}={v}" for k, v in recorded(device.type, precision).items())
