"""What a wrong, torn or corrupt weights file raises when torch or safetensors loads it, and one line saying so.

Every loader of weights (checkpoints, the FID / LPIPS / FVD networks) catches exactly `LOAD_ERRORS`, so a bug
elsewhere is never reported as a bad file, and words the error with `load_error_line`: the reason only, never
torch's advice to retry with `weights_only=False` (which would let the file run code; the toolkit never does).
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

from safetensors import SafetensorError

from vptwin_rt.errors import MissingWeightsError, VPTwinError

# torch.load: zip/stream errors and state-dict mismatches (RuntimeError), the weights-only unpickler's refusals
# (UnpicklingError) and its stack running dry on garbage (IndexError), a cut file (EOFError); safetensors:
# SafetensorError; the OS: OSError.
LOAD_ERRORS: tuple[type[BaseException], ...] = (
    RuntimeError, pickle.UnpicklingError, EOFError, ValueError, OSError, KeyError, IndexError, zipfile.BadZipFile,
    SafetensorError,
)

_WEIGHTS_ONLY_DETAIL = "WeightsUnpickler error:"


def load_error_line(exc: BaseException) -> str:
    """The reason a weights file did not load, in one line and without torch's advice."""
    text = str(exc).strip()
    if isinstance(exc, pickle.UnpicklingError) or "weights_only" in text:
        detail = next((line.split(_WEIGHTS_ONLY_DETAIL, 1)[1].strip() for line in text.splitlines()
                       if _WEIGHTS_ONLY_DETAIL in line), "")
        return "not a plain tensor file (the weights-only loader refused it" + (f": {detail})" if detail else ")")
    first = text.splitlines()[0] if text else type(exc).__name__
    # torch's zip reader explains its own message at length after the first sentence
    return first.split(". ", 1)[0].rstrip(".")


def read_safetensors(path: Path, train_hint: str) -> dict:
    """The tensors of a checkpoint's weights file, or one line: missing (with `train_hint`, the command that
    writes it) or unreadable (a torn or foreign file)."""
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise MissingWeightsError(f"{path.parent}: missing {path.name} (train it with `{train_hint}`)")
    try:
        return load_file(str(path))
    except LOAD_ERRORS as exc:
        raise VPTwinError(f"{path}: unreadable weights ({load_error_line(exc)})") from exc
