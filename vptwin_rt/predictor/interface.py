"""The predictor plugin interface the replay tool calls, and `load_predictor` to get one from a spec.

A spec is a built-in name (`copy-last`, `sim-seed0`), a checkpoint directory written by `vptwin train` (its
networks on the `device` asked for), or `package.module:factory` (a callable taking the options as keywords and
returning a Predictor; a plugin picks its own device, and the built-ins run no network). The
contract itself (`PredictionRequest`, `Predictor`, the model-id prefixes) is `request`'s, re-exported here.
"""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor.request import (  # noqa: F401  (re-exported: the contract, importable from here)
    ACTION_ONLY,
    VPTWIN_CORE,
    PredictionRequest,
    Predictor,
)

BUILTIN = ("copy-last", "sim-seed0")


def load_predictor(spec: str, *, device: str = "cpu", **options) -> Predictor:
    """Predictor from a built-in name, a checkpoint directory (on `device`, `--device`'s names), or
    `package.module:factory`."""
    from vptwin_rt.predictor.predictors import (  # lazy: torch (the CLI and the runtime's clients start without it)
        CopyLastPredictor,
        LearnedPredictor,
        SimSeed0Predictor,
    )

    if spec == "copy-last":
        return CopyLastPredictor(**_checked(spec, CopyLastPredictor, options))
    if spec == "sim-seed0":
        return SimSeed0Predictor(**_checked(spec, SimSeed0Predictor, options))
    if Path(spec).is_dir():  # options go to __init__ after what the checkpoint fixes
        fixed = ("model", "model_id", "checkpoint_hash")
        return LearnedPredictor.from_checkpoint(Path(spec), device=device,
                                                **_checked(spec, LearnedPredictor, options, fixed))
    if ":" in spec and not Path(spec).exists():
        module_name, _, factory_name = spec.partition(":")
        try:
            factory = getattr(importlib.import_module(module_name), factory_name)
        except (ImportError, AttributeError) as exc:
            raise VPTwinError(f"predictor {spec!r}: cannot import {factory_name} from {module_name} ({exc})") from None
        predictor = factory(**_checked(spec, factory, options))
        if not isinstance(predictor, Predictor):
            raise VPTwinError(f"predictor {spec!r}: the factory returned {type(predictor).__name__}, which lacks "
                              "model_id / checkpoint_hash / uses_seeds / predict")
        return predictor
    raise VPTwinError(f"unknown predictor {spec!r}: expected {' or '.join(BUILTIN)}, a checkpoint directory "
                      "written by `vptwin train`, or package.module:factory")


def _checked(spec: str, target, options: dict, fixed: tuple[str, ...] = ()) -> dict:
    """`options`, once every name is one `target` takes by keyword (a VPTwinError naming the others, not a
    TypeError from deep inside the constructor); a target taking **kwargs checks its own."""
    params = inspect.signature(target).parameters
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return options
    takes = [n for n, p in params.items() if n not in fixed and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    unknown = sorted(set(options) - set(takes))
    if unknown:
        raise VPTwinError(f"predictor {spec!r}: no option {', '.join(unknown)} (it takes "
                          f"{', '.join(takes) or 'no options'})")
    return options
